//! Learner: DDQN and Rainbow on tch, fed by prioritised replay, publishing versioned
//! weights over gRPC.
//!
//! Layout: [`model`] (networks, [`model::Policy`] for actors), [`targets`] (the learning
//! math as plain tensor functions), [`optim`] (Adam with checkpointable state),
//! [`trainer`] (one update), [`pipeline`] (sampler threads, training thread, publisher),
//! [`weights`] (gRPC weight service and client), [`checkpoint`], [`metrics`]
//! (TensorBoard event files, Prometheus), [`bench`].
//!
//! Exported weights (`checkpoint::export_weights`, or the bytes the weight service sends)
//! are plain safetensors with PyTorch parameter names; in Python:
//!
//! ```text
//! from safetensors.torch import load_file
//! state = load_file("weights.safetensors")   # {"torso.conv0.weight": tensor, ...}
//! net.load_state_dict(state)                 # a module with the same layer names
//! ```
//!
//! It also owns the libtorch facts `warpzone doctor` reports.

pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod memory;
pub mod metrics;
pub mod model;
pub mod optim;
pub mod pipeline;
pub mod replay;
pub mod run;
pub mod targets;
pub mod toy;
pub mod trainer;
pub mod weights;

pub use config::LearnerConfig;
pub use pipeline::{BatchSource, PrioritySink, ReplayConnector, RunSummary, Shared};
pub use replay::run_with_replay;
pub use run::{LearnerError, Listeners, run, run_with};

/// libtorch directory this build linked against (set by `build-support/torch_link.rs`).
pub const LIBTORCH_DIR: &str = env!("WARPZONE_LIBTORCH_DIR");
/// libtorch version this build linked against.
pub const LIBTORCH_VERSION: &str = env!("WARPZONE_LIBTORCH_VERSION");

/// What libtorch reports about the devices it can use.
#[derive(Debug, Clone)]
pub struct TorchInfo {
    pub cuda_available: bool,
    pub cuda_devices: i64,
    pub cudnn_available: bool,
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
