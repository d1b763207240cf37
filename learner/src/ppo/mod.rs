//! PPO for the actor fleet (APPO-style): actors send fixed-length rollout [`Segment`]s
//! acted with a few-versions-old policy, and the learner corrects for that lag with
//! V-trace before the clipped-surrogate epochs.
//!
//! Layout, top to bottom as an update runs: [`PpoConfig`] (`[learner.ppo]`, kept with
//! the other sections in `config`), [`Segment`] (what one actor env sends, shared through
//! `warpzone-policy`), [`advantage`] (lag-corrected GAE, sans-IO), [`loss`] (the loss as a
//! tensor function), [`update`] ([`PpoLearner`]: evaluate the segments, compute advantages,
//! optimise minibatch epochs), [`train`] (the training thread around it).

pub mod advantage;
pub mod loss;
pub mod train;
pub mod update;

pub use crate::config::PpoConfig;
pub use advantage::{AdvantageError, SegmentView, TraceParams, advantages};
pub use train::{PpoInputs, train_ppo};
pub use update::{PpoLearner, PpoStats};
pub use warpzone_policy::rollout::Segment;

/// Why a segment or an update was refused.
#[derive(Debug, thiserror::Error)]
pub enum PpoError {
    /// A setting is unusable; the message names it.
    #[error("invalid ppo config: {0}")]
    Config(String),
    /// A segment's arrays do not fit together or the model.
    #[error(transparent)]
    Segment(#[from] warpzone_policy::rollout::RolloutError),
    /// The model config is not an actor-critic, or another model problem.
    #[error(transparent)]
    Model(#[from] warpzone_policy::ModelError),
    /// A libtorch operation failed.
    #[error("libtorch failed in the ppo update: {0}")]
    Torch(#[from] tch::TchError),
    /// The optimizer failed.
    #[error(transparent)]
    Optim(#[from] crate::optim::OptimError),
    /// A TensorBoard event file failed.
    #[error(transparent)]
    Tensorboard(#[from] warpzone_telemetry::TensorboardError),
    /// Advantages could not be computed.
    #[error(transparent)]
    Advantage(#[from] AdvantageError),
    /// Writing a checkpoint, or resuming from one, failed.
    #[error(transparent)]
    Checkpoint(#[from] crate::checkpoint::CheckpointError),
}
