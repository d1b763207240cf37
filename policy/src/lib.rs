//! What actors, evaluators and learners share, so acting never depends on the learner:
//!
//! - [`model`]: the shape of a network ([`model::ModelConfig`]), the tch networks it
//!   builds, and weights files (exported safetensors, the online network of a checkpoint);
//! - [`inference`]: the [`Policy`] seam actors and evaluators act through, and
//!   [`QPolicy`], the DQN family's implementation;
//! - [`actor_critic`]: [`ActorCriticPolicy`], PPO's, which samples actions and reports
//!   their log-probabilities and values;
//! - [`exploration`]: the epsilon schedules of the fleet;
//! - [`weights`]: the gRPC weight service a learner hosts and the client actors use;
//! - [`rollout`]: PPO's segments and the stream that carries them from actors to the learner;
//! - [`neat`]: [`NeatPolicy`], a NEAT genome acting through the same seam, and the genome
//!   files a NEAT run exports.
//!
//! Exported weights are plain safetensors with PyTorch parameter names; in Python:
//!
//! ```text
//! from safetensors.torch import load_file
//! state = load_file("weights.safetensors")   # {"torso.conv0.weight": tensor, ...}
//! net.load_state_dict(state)                 # a module with the same layer names
//! ```

#![warn(missing_docs)]

pub mod actor_critic;
pub mod exploration;
pub mod inference;
pub mod model;
pub mod neat;
pub mod rollout;
pub mod weights;

pub use actor_critic::{ActorCriticPolicy, Sampled};
pub use exploration::{Exploration, explore};
pub use inference::{Policy, QPolicy, argmax_rows, max_row};
pub use model::{ModelConfig, ModelError};
pub use neat::{GenomeFile, InputEncoding, NeatPolicy};

/// A policy for exported weights of either family, chosen by the model config they carry:
/// an [`ActorCriticPolicy`] for PPO's actor-critic, a [`QPolicy`] otherwise. With
/// `expected`, weights for any other model config are refused before any tensor is read.
pub fn policy_from_safetensors(
    bytes: &[u8],
    expected: Option<&ModelConfig>,
    device: tch::Device,
) -> Result<Box<dyn Policy>, ModelError> {
    let (cfg, _) = model::weights_config(bytes)?;
    Ok(if cfg.head.actor_critic {
        Box::new(ActorCriticPolicy::from_safetensors(
            bytes, expected, device,
        )?)
    } else {
        Box::new(QPolicy::from_safetensors(bytes, expected, device)?)
    })
}

/// A policy for the bytes of any file a run exports: a NEAT genome file
/// ([`neat::GenomeFile`], JSON) or safetensors weights ([`policy_from_safetensors`]).
/// `expected` applies to weights only: a genome file names its own shape.
pub fn policy_from_bytes(
    bytes: &[u8],
    expected: Option<&ModelConfig>,
    device: tch::Device,
) -> Result<Box<dyn Policy>, ModelError> {
    if neat::is_genome_file(bytes) {
        let file = GenomeFile::from_json(bytes)?;
        return Ok(Box::new(NeatPolicy::from_file(&file)?));
    }
    policy_from_safetensors(bytes, expected, device)
}
