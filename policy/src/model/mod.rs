//! Q-network shapes, networks and their weights files.
//!
//! [`config`] owns the serialisable shape ([`ModelConfig`]) that travels with weights,
//! [`net`] the tch modules built from it, [`tensors`] the safetensors encoding (exported
//! weights, and the online network inside a learner checkpoint).
//!
//! Parameter names follow PyTorch conventions (`torso.conv0.weight`, `head.adv_out.bias`)
//! so exported safetensors load into an equivalent `torch.nn.Module` with
//! `load_state_dict`.

pub mod config;
pub mod net;
pub mod tensors;

pub use config::{C51Config, ConvLayer, HeadConfig, ModelConfig, NoisyConfig, Torso};
pub use net::{INIT_LOCK, NetOutput, NoisyLinear, QNetwork};
pub use tensors::{
    HostTensor, META_CHECKPOINT, META_MODEL_CONFIG, META_VERSION, encode_safetensors,
    encode_weights, load_into, online_weights_from_checkpoint, snapshot, tensor_to_host,
    weights_config,
};

use warpzone_common::batch::ObsShape;

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("invalid model config: {0}")]
    Invalid(String),
    #[error("libtorch failed in the model: {0}")]
    Torch(#[from] tch::TchError),
    #[error(
        "weights are not a valid safetensors file: {0}; export them with warpzone or safetensors.torch.save_file"
    )]
    Safetensors(#[from] safetensors::SafeTensorError),
    #[error(
        "weights carry no model config (metadata key {key:?}): export them with warpzone so the receiver can check shapes"
    )]
    MissingConfig { key: &'static str },
    #[error("weights' model config does not parse: {0}")]
    BadConfig(serde_json::Error),
    #[error(
        "weights are for a different model: expected {expected}, got {got}; start this process with the learner's model config"
    )]
    ConfigMismatch { expected: String, got: String },
    #[error("weights lack tensor {name:?}: the file was exported from a different network")]
    MissingTensor { name: String },
    #[error(
        "weights have unexpected tensor {name:?}: the file was exported from a different network"
    )]
    ExtraTensor { name: String },
    #[error(
        "tensor {name:?} has shape {got:?} and dtype {dtype}, the network needs float32 {expected:?}"
    )]
    ShapeMismatch {
        name: String,
        expected: Vec<i64>,
        got: Vec<usize>,
        dtype: String,
    },
    #[error("observation batch has {got} bytes, expected {batch} x {per_obs} for shape {shape:?}")]
    BadObs {
        got: usize,
        batch: usize,
        per_obs: usize,
        shape: ObsShape,
    },
}
