//! Learner: DDQN and Rainbow on tch (and PPO's update, [`ppo`]), fed by prioritised replay, publishing versioned
//! weights over gRPC; in NEAT mode ([`neat`]) it coordinates generations scored by actors.
//!
//! Layout: [`targets`] (the learning math as plain tensor functions), [`optim`] (Adam
//! with checkpointable state), [`trainer`] (one update), [`pipeline`] (sampler threads,
//! training thread, publisher), [`checkpoint`], [`metrics`] (the learner's Prometheus
//! metrics), [`bench`](mod@bench). Networks, weights files and the weight service it hosts
//! come from `warpzone-policy`, shared with actors; TensorBoard files from
//! `warpzone-telemetry`.
//!
//! It also owns the libtorch facts `warpzone doctor` reports.

#![warn(missing_docs)]

pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod memory;
pub mod metrics;
pub mod neat;
pub mod optim;
pub mod pipeline;
pub mod ppo;
pub mod replay;
pub mod run;
pub mod status;
pub mod targets;
pub mod toy;
pub mod trainer;

pub use config::LearnerConfig;
pub use pipeline::{BatchSource, PrioritySink, ReplayConnector, RunSummary, Shared};
pub use replay::run_with_replay;
pub use run::{LearnerError, Listeners, run, run_neat, run_ppo, run_with};

/// libtorch directory this build linked against (set by `build-support/torch_link.rs`).
pub const LIBTORCH_DIR: &str = env!("WARPZONE_LIBTORCH_DIR");
/// libtorch version this build linked against.
pub const LIBTORCH_VERSION: &str = env!("WARPZONE_LIBTORCH_VERSION");

/// What libtorch reports about the devices it can use.
#[derive(Debug, Clone)]
pub struct TorchInfo {
    /// libtorch can use CUDA.
    pub cuda_available: bool,
    /// CUDA devices visible to libtorch.
    pub cuda_devices: i64,
    /// cuDNN is available to libtorch.
    pub cudnn_available: bool,
    /// libtorch intra-op threads currently set.
    pub threads: i32,
}

/// Queries libtorch; cheap, no device memory allocated.
pub fn torch_info() -> TorchInfo {
    TorchInfo {
        cuda_available: tch::Cuda::is_available(),
        cuda_devices: tch::Cuda::device_count(),
        cudnn_available: tch::Cuda::cudnn_is_available(),
        threads: tch::get_num_threads(),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn libtorch_computes_on_cpu() {
        let t = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
        let s: f64 = (&t * &t).sum(tch::Kind::Float).double_value(&[]);
        assert_eq!(s, 14.0);
    }
}
