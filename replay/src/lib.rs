//! Prioritised experience replay for warpzone.
//!
//! Sans-IO core: [`sumtree`], [`selector`], [`rate_limiter`], [`frames`], [`chunk`],
//! [`batch`], [`table`] and [`checkpoint`] are plain threads-and-locks code with no async
//! runtime. [`server`] puts the table behind tonic; [`client`] is what actors and the learner
//! use; [`bench`](mod@bench) measures both ends, [`soak`] a server under long load beside
//! many idle connections. n-step returns are built on the server (see [`table`]).

#![warn(missing_docs)]

pub mod batch;
pub mod bench;
pub mod checkpoint;
pub mod chunk;
pub mod client;
pub mod config;
pub mod frames;
pub mod ids;
pub mod metrics;
pub mod rate_limiter;
pub mod selector;
pub mod server;
pub mod soak;
pub mod sumtree;
pub mod table;

pub use config::{CheckpointConfig, ReplayConfig};
pub use selector::SelectorKind;
