//! The batch the replay server hands the learner: the contract between the two.
//!
//! Observations travel as uint8 stacks (frames rebuilt from deduplicated storage at sample
//! time); the learner converts them on its device. Rewards are already n-step returns and
//! `discounts` already hold gamma^k (0 where the episode terminated inside the n steps), so
//! the learner's target is `returns + discounts * Q_target(next_obs)` whatever n was.

/// Shape of one stacked observation: `stack` frames of `height` x `width` uint8.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ObsShape {
    pub stack: usize,
    pub height: usize,
    pub width: usize,
}

impl ObsShape {
    /// Bytes of one stacked observation.
    pub fn len(&self) -> usize {
        self.stack * self.height * self.width
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Bytes of one frame.
    pub fn frame_len(&self) -> usize {
        self.height * self.width
    }
}

/// A sampled batch of `len()` transitions, row-major: transition i's observation is
/// `obs[i * shape.len()..(i + 1) * shape.len()]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SampledBatch {
    pub shape: Option<ObsShape>,
    /// Replay item keys, for priority updates.
    pub keys: Vec<u64>,
    pub obs: Vec<u8>,
    pub next_obs: Vec<u8>,
    pub actions: Vec<u32>,
    /// n-step discounted return.
    pub returns: Vec<f32>,
    /// gamma^k for bootstrapping from `next_obs`; 0 when the episode terminated.
    pub discounts: Vec<f32>,
    /// Importance-sampling weights, normalised so the largest is 1.
    pub weights: Vec<f32>,
    /// Policy version each transition was acted with (for policy-lag metrics).
    pub policy_versions: Vec<u64>,
}

impl SampledBatch {
    pub fn len(&self) -> usize {
        self.keys.len()
    }
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }
}
