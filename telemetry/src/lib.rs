//! Telemetry shared by every service: TensorBoard event files ([`tensorboard`]) and the
//! Prometheus counters and gauges services expose ([`prometheus`]). Plain, blocking code;
//! the `/metrics` HTTP endpoint that serves the rendered text lives with the other network
//! code in `warpzone-proto`.

#![warn(missing_docs)]

pub mod prometheus;
pub mod tensorboard;

pub use tensorboard::{EventWriter, TensorboardError, read_events};
