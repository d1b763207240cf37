//! Telemetry shared by every service: TensorBoard event files ([`tensorboard`]), the
//! Prometheus counters and gauges services expose ([`prometheus`]), and the `/metrics` HTTP
//! endpoint that serves their rendered text ([`metrics_http`]). The first two are plain,
//! blocking code; only the endpoint needs tokio.

#![warn(missing_docs)]

pub mod metrics_http;
pub mod prometheus;
pub mod tensorboard;

pub use tensorboard::{EventWriter, TensorboardError, read_events};
