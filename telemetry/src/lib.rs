//! Telemetry shared by every service: TensorBoard event files ([`tensorboard`]), and the
//! Prometheus metrics each component registers and serves on `/metrics` ([`metrics`]). The
//! first is plain, blocking code; only the endpoint needs tokio.

#![warn(missing_docs)]

pub mod metrics;
pub mod tensorboard;

pub use tensorboard::{EventWriter, TensorboardError, read_events};
