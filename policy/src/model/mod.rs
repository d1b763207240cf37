//! Q-network shapes, networks and their weights files.
//!
//! [`config`] owns the serialisable shape ([`ModelConfig`]) that travels with weights,
//! [`net`] the tch modules built from it ([`actor_critic`] the PPO network), [`tensors`] the safetensors encoding (exported
//! weights, and the online network inside a learner checkpoint).
//!
//! Parameter names follow PyTorch conventions (`torso.conv0.weight`, `head.adv_out.bias`)
//! so exported safetensors load into an equivalent `torch.nn.Module` with
//! `load_state_dict`.

pub mod actor_critic;
pub mod config;
pub mod net;
pub mod tensors;

pub use actor_critic::{ActorCritic, PolicyValue};
pub use config::{C51Config, ConvLayer, HeadConfig, ModelConfig, NoisyConfig, Torso};
pub use net::{INIT_LOCK, NetOutput, NoisyLinear, QNetwork};
pub use tensors::{
    HostTensor, META_CHECKPOINT, META_MODEL_CONFIG, META_VERSION, encode_safetensors,
    encode_weights, load_into, online_weights_from_checkpoint, snapshot, tensor_to_host,
    weights_config,
};

use warpzone_common::batch::ObsShape;

/// Why a model could not be built, loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A [`ModelConfig`] fails validation; carries why.
    #[error("invalid model config: {0}")]
    Invalid(String),
    /// libtorch raised an error while building or running the network.
    #[error("libtorch failed in the model: {0}")]
    Torch(#[from] tch::TchError),
    /// The weights bytes are not a valid safetensors file.
    #[error(
        "weights are not a valid safetensors file: {0}; export them with warpzone or safetensors.torch.save_file"
    )]
    Safetensors(#[from] safetensors::SafeTensorError),
    /// The safetensors metadata lacks the model config.
    #[error(
        "weights carry no model config (metadata key {key:?}): export them with warpzone so the receiver can check shapes"
    )]
    MissingConfig {
        /// The metadata key looked up.
        key: &'static str,
    },
    /// The model config in the metadata is not valid JSON for a [`ModelConfig`].
    #[error("weights' model config does not parse: {0}")]
    BadConfig(serde_json::Error),
    /// The weights are for a different model config than the one expected.
    #[error(
        "weights are for a different model: expected {expected}, got {got}; start this process with the learner's model config"
    )]
    ConfigMismatch {
        /// The expected config, as JSON.
        expected: String,
        /// The weights' config, as JSON.
        got: String,
    },
    /// A parameter the network needs is missing from the weights.
    #[error("weights lack tensor {name:?}: the file was exported from a different network")]
    MissingTensor {
        /// PyTorch-style parameter name (`torso.conv0.weight`).
        name: String,
    },
    /// The weights hold a tensor the network has no parameter for.
    #[error(
        "weights have unexpected tensor {name:?}: the file was exported from a different network"
    )]
    ExtraTensor {
        /// PyTorch-style parameter name.
        name: String,
    },
    /// A tensor's shape differs from its parameter's, or it is not float32.
    #[error(
        "tensor {name:?} has shape {got:?} and dtype {dtype}, the network needs float32 {expected:?}"
    )]
    ShapeMismatch {
        /// PyTorch-style parameter name.
        name: String,
        /// Shape of the network's parameter.
        expected: Vec<i64>,
        /// Shape of the tensor in the weights.
        got: Vec<usize>,
        /// Dtype of the tensor in the weights.
        dtype: String,
    },
    /// An observation batch is not `batch * shape.len()` bytes.
    #[error("observation batch has {got} bytes, expected {batch} x {per_obs} for shape {shape:?}")]
    BadObs {
        /// Bytes passed.
        got: usize,
        /// Observations in the batch.
        batch: usize,
        /// Bytes of one observation.
        per_obs: usize,
        /// The network's observation shape.
        shape: ObsShape,
    },
    /// A NEAT genome file does not parse or does not fit the env.
    #[error("neat genome: {0}")]
    Genome(String),
}
