//! What actors, evaluators and learners share, so acting never depends on the learner:
//!
//! - [`model`]: the shape of a network ([`model::ModelConfig`]), the tch networks it
//!   builds, and weights files (exported safetensors, the online network of a checkpoint);
//! - [`inference`]: the [`Policy`] seam actors and evaluators act through, and
//!   [`QPolicy`], the DQN family's implementation;
//! - [`exploration`]: the epsilon schedules of the fleet;
//! - [`weights`]: the gRPC weight service a learner hosts and the client actors use.
//!
//! Exported weights are plain safetensors with PyTorch parameter names; in Python:
//!
//! ```text
//! from safetensors.torch import load_file
//! state = load_file("weights.safetensors")   # {"torso.conv0.weight": tensor, ...}
//! net.load_state_dict(state)                 # a module with the same layer names
//! ```

#![warn(missing_docs)]

pub mod exploration;
pub mod inference;
pub mod model;
pub mod weights;

pub use exploration::Exploration;
pub use inference::{Policy, QPolicy, argmax_rows, max_row};
pub use model::{ModelConfig, ModelError};
