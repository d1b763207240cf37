//! PPO for the actor fleet (APPO-style): actors send fixed-length rollout [`Segment`]s
//! acted with a few-versions-old policy, and the learner corrects for that lag with
//! V-trace before the clipped-surrogate epochs.
//!
//! Layout, top to bottom as an update runs: [`config`] (`[learner.ppo]`), [`Segment`]
//! (what one actor env sends), [`advantage`] (lag-corrected GAE, sans-IO), [`loss`] (the
//! loss as a tensor function), [`update`] ([`PpoLearner`]: evaluate the segments, compute
//! advantages, optimise minibatch epochs).

pub mod advantage;
pub mod config;
pub mod loss;
pub mod update;

pub use advantage::{AdvantageError, SegmentView, TraceParams, advantages};
pub use config::PpoConfig;
pub use update::{PpoLearner, PpoStats};

/// One env's fixed-length stretch of experience, as an actor sends it.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// `len + 1` uint8 observations, back to back: one per step and, last, the observation
    /// after the final step (the bootstrap).
    pub obs: Vec<u8>,
    /// Action of each step.
    pub actions: Vec<u32>,
    /// Log-probability of each action under the actor's policy.
    pub log_probs: Vec<f32>,
    /// Reward of each step.
    pub rewards: Vec<f32>,
    /// The step ended its episode in a terminal state.
    pub terminated: Vec<bool>,
    /// The step hit the time limit.
    pub truncated: Vec<bool>,
    /// Where truncated: the actor's value of the observation the episode was cut at (the
    /// next observation is already the new episode's first).
    pub truncation_values: Vec<f32>,
    /// Weights version the actor acted with.
    pub policy_version: u64,
}

/// Why a segment or an update was refused.
#[derive(Debug, thiserror::Error)]
pub enum PpoError {
    /// A segment's arrays do not fit together or the model.
    #[error("bad rollout segment: {0}")]
    BadSegment(String),
    /// The model config is not an actor-critic, or another model problem.
    #[error(transparent)]
    Model(#[from] warpzone_policy::ModelError),
    /// A libtorch operation failed.
    #[error("libtorch failed in the ppo update: {0}")]
    Torch(#[from] tch::TchError),
    /// The optimizer failed.
    #[error(transparent)]
    Optim(#[from] crate::optim::OptimError),
    /// Advantages could not be computed.
    #[error(transparent)]
    Advantage(#[from] AdvantageError),
}

impl Segment {
    /// Steps in the segment.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// True for a segment without steps.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// Checks the arrays agree with each other, with `obs_len` bytes per observation and
    /// with `num_actions`; the message says which field is off.
    pub fn validate(&self, obs_len: usize, num_actions: usize) -> Result<(), PpoError> {
        let n = self.len();
        if n == 0 {
            return Err(PpoError::BadSegment("it has no steps".into()));
        }
        let per_step = [
            ("log_probs", self.log_probs.len()),
            ("rewards", self.rewards.len()),
            ("terminated", self.terminated.len()),
            ("truncated", self.truncated.len()),
            ("truncation_values", self.truncation_values.len()),
        ];
        for (name, len) in per_step {
            if len != n {
                return Err(PpoError::BadSegment(format!(
                    "{name} has {len} entries for {n} actions; send one per step"
                )));
            }
        }
        if self.obs.len() != (n + 1) * obs_len {
            return Err(PpoError::BadSegment(format!(
                "obs has {} bytes, expected {} observations of {obs_len} bytes (one per step and the bootstrap)",
                self.obs.len(),
                n + 1
            )));
        }
        if let Some(a) = self.actions.iter().find(|&&a| a as usize >= num_actions) {
            return Err(PpoError::BadSegment(format!(
                "action {a} is outside the {num_actions}-action set"
            )));
        }
        let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
        if !finite(&self.rewards) || !finite(&self.log_probs) || !finite(&self.truncation_values) {
            return Err(PpoError::BadSegment(
                "a reward, log-probability or truncation value is not finite".into(),
            ));
        }
        if self.log_probs.iter().any(|&l| l > 0.0) {
            return Err(PpoError::BadSegment(
                "a log-probability is above 0; send log pi(a|x), not a probability or logit".into(),
            ));
        }
        Ok(())
    }
}
