//! The batch the replay server hands the learner: the contract between the two.
//!
//! Observations travel as uint8 stacks (frames rebuilt from deduplicated storage at sample
//! time); the learner converts them on its device. Rewards are already n-step returns and
//! `discounts` already hold gamma^k (0 where the episode terminated inside the n steps), so
//! the learner's target is `returns + discounts * Q_target(next_obs)` whatever n was.

/// Shape of one stacked observation: `stack` frames of `height` x `width` uint8.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ObsShape {
    /// Frames per observation (the frame-stack depth).
    pub stack: usize,
    /// Frame height in pixels.
    pub height: usize,
    /// Frame width in pixels.
    pub width: usize,
}

impl ObsShape {
    /// Bytes of one stacked observation.
    pub fn len(&self) -> usize {
        self.stack * self.height * self.width
    }
    /// Whether an observation has zero bytes (some dimension is 0).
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
    /// Shape of each observation; `None` only in a `Default` (empty) batch.
    pub shape: Option<ObsShape>,
    /// Replay item keys, for priority updates.
    pub keys: Vec<u64>,
    /// Observations at the transitions' first steps, `len() * shape.len()` bytes.
    pub obs: Vec<u8>,
    /// Bootstrap observations, `NStep::steps` ahead of `obs`; same layout as `obs`.
    pub next_obs: Vec<u8>,
    /// Action index taken at each transition's first step.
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
    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.keys.len()
    }
    /// Whether the batch holds no transitions.
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }
}
