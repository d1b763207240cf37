//! The unit actors send: consecutive steps of one env stream within one episode, with each
//! new frame lz4-compressed once. Owns the chunk's wire codec and every check a chunk from
//! the network must pass before the table sees it.
//!
//! Frame layout: step `first_step + i` has action `actions[i]`, reward `rewards[i]`, and
//! `frames[i]` is the frame observed *after* it (on the final step, the real last frame). The
//! first chunk of an episode (`first_step == 0`) also carries the reset frame, which pads the
//! stacks of the episode's first steps, so stacks never reach into a previous episode.

use bytes::Bytes;
use prost::Message;
use warpzone_proto::v1;

use crate::frames::{self, FrameError};

/// Why a chunk was rejected: by the decoder for bytes from the network, or by
/// [`Chunk::set_reset_frame`] / [`Chunk::push_step`] while an actor builds one.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ChunkError {
    /// The bytes are not a protobuf `ReplayChunk`; carries prost's message.
    #[error("chunk is not a valid protobuf ReplayChunk: {0}")]
    Decode(String),
    /// The frame dtype is not `FRAME_DTYPE_UINT8`; carries the dtype sent.
    #[error(
        "frames must be uint8 (FRAME_DTYPE_UINT8), got dtype {0}; convert frames to uint8 grey-scale"
    )]
    WrongDtype(i32),
    /// The chunk's frame shape differs from the server's configured one.
    #[error(
        "frames are {got_h}x{got_w} but the server stores {want_h}x{want_w}; resize frames to the configured obs shape"
    )]
    WrongShape {
        /// Frame height the chunk declares, in pixels.
        got_h: u32,
        /// Frame width the chunk declares, in pixels.
        got_w: u32,
        /// Frame height the server stores, in pixels.
        want_h: u32,
        /// Frame width the server stores, in pixels.
        want_w: u32,
    },
    /// The chunk has no steps.
    #[error("chunk has no steps; send at least one step per chunk")]
    Empty,
    /// The chunk has more steps than [`ChunkLimits::max_steps`].
    #[error("chunk has {got} steps, above the limit of {max}; send smaller chunks")]
    TooManySteps {
        /// Steps in the chunk.
        got: usize,
        /// The server's limit, in steps.
        max: usize,
    },
    /// A per-step field has a different number of entries than `actions`.
    #[error("chunk field {field} has {got} entries but there are {steps} steps; send one per step")]
    LengthMismatch {
        /// Name of the offending field (`"frames"`, `"rewards"`, ...).
        field: &'static str,
        /// Entries that field has.
        got: usize,
        /// Steps in the chunk (the length of `actions`).
        steps: usize,
    },
    /// A reset frame is missing on a chunk with `first_step == 0`, or present on a later one.
    #[error("the first chunk of an episode (first_step 0) must carry the reset frame, and only it; got first_step {first_step} with{} a reset frame", if *.has_reset { "" } else { "out" })]
    ResetFrame {
        /// The chunk's first step.
        first_step: u64,
        /// Whether the chunk carried a reset frame.
        has_reset: bool,
    },
    /// A step other than the chunk's last is terminated or truncated.
    #[error(
        "step {step} ends the episode but more steps follow in the same chunk; start a new episode with a new chunk"
    )]
    StepsAfterEnd {
        /// Episode step index of the step that ends the episode.
        step: u64,
    },
    /// A reward is NaN, infinite or beyond [`MAX_ABS_REWARD`].
    #[error(
        "reward of step {step} is {value}; rewards must be finite and within +-{MAX_ABS_REWARD:e} (scale the reward down)"
    )]
    BadReward {
        /// Episode step index of the step.
        step: u64,
        /// The reward sent.
        value: f32,
    },
    /// An initial priority is NaN, infinite, negative or above [`MAX_PRIORITY`].
    #[error(
        "initial priority of step {step} is {value}; priorities must be finite, >= 0 and <= {MAX_PRIORITY:e}"
    )]
    BadPriority {
        /// Episode step index of the step.
        step: u64,
        /// The priority sent.
        value: f32,
    },
    /// An action is not an index into the run's action set.
    #[error(
        "action of step {step} is {action}, but the run's action set has {num_actions} actions: the actor runs another env.actions than the replay server"
    )]
    BadAction {
        /// Episode step index of the step.
        step: u64,
        /// The action sent.
        action: u32,
        /// Actions in the set.
        num_actions: u32,
    },
    /// A step's frame does not decompress to H x W bytes.
    #[error("frame of step {step}: {source}")]
    Frame {
        /// Episode step index of the step.
        step: u64,
        /// What is wrong with the frame.
        source: FrameError,
    },
    /// The reset frame does not decompress to H x W bytes.
    #[error("reset frame: {0}")]
    ResetFrameData(FrameError),
    /// `first_step` plus the number of steps overflows `u64`; carries `first_step`.
    #[error("first_step {0} plus the chunk's steps overflows u64")]
    StepOverflow(u64),
    /// A raw frame passed to [`Chunk::set_reset_frame`] or [`Chunk::push_step`] is not
    /// `h * w` bytes.
    #[error(
        "frame has {got} bytes but the chunk is {h}x{w}; pass one uint8 frame of height x width"
    )]
    RawFrameSize {
        /// Bytes passed.
        got: usize,
        /// The chunk's frame height, in pixels.
        h: u32,
        /// The chunk's frame width, in pixels.
        w: u32,
    },
    /// Some steps of a chunk have an initial priority and others do not.
    #[error("either every step of a chunk has an initial priority or none has")]
    MixedPriorities,
}

/// What the server accepts; the decoder enforces it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChunkLimits {
    /// Frame height, in pixels.
    pub height: u32,
    /// Frame width, in pixels.
    pub width: u32,
    /// Most steps one chunk may carry.
    pub max_steps: usize,
    /// Actions in the run's action set; `None` accepts any action.
    pub num_actions: Option<u32>,
}

/// Largest reward magnitude accepted. Mario's rewards are at most a few thousand a step
/// under any reward variant; the bound keeps every n-step return far from overflowing
/// f32, so a return stored in the table is always finite.
pub const MAX_ABS_REWARD: f32 = 1e6;

/// Largest priority accepted, at insert and in updates. With `alpha` up to 4 and a
/// million items the sum tree's total stays below 1e55, far from f64's overflow, so one
/// huge priority can never make every sample fail.
pub const MAX_PRIORITY: f64 = 1e12;

/// One step as an actor records it.
#[derive(Debug, Clone, Copy)]
pub struct Step<'a> {
    /// Action taken, as an index into the env's action set.
    pub action: u32,
    /// Reward received for the step.
    pub reward: f32,
    /// The raw uint8 H x W frame observed after the step.
    pub next_frame: &'a [u8],
    /// Whether the episode reached a terminal state at the step (no bootstrapping past it).
    pub terminated: bool,
    /// Whether the episode was cut off at the step without reaching a terminal state.
    pub truncated: bool,
    /// Initial priority of the transition starting at this step (Ape-X style), if any.
    pub priority: Option<f32>,
}

/// A chunk as stored and sent: compressed frames plus per-step columns, one entry per step.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Chunk {
    /// Id of the env stream the steps come from.
    pub stream_id: u64,
    /// Episode of the stream the steps belong to.
    pub episode_id: u64,
    /// Episode step index of the chunk's first step (0 = the episode's first chunk).
    pub first_step: u64,
    /// Frame height, in pixels.
    pub height: u32,
    /// Frame width, in pixels.
    pub width: u32,
    /// lz4 block of the reset frame; `Some` exactly when `first_step == 0`.
    pub reset_frame: Option<Bytes>,
    /// lz4 block of the frame after each step.
    pub frames: Vec<Bytes>,
    /// Action of each step.
    pub actions: Vec<u32>,
    /// Reward of each step.
    pub rewards: Vec<f32>,
    /// Whether each step terminated the episode; only the last may be `true`.
    pub terminated: Vec<bool>,
    /// Whether each step truncated the episode; only the last may be `true`.
    pub truncated: Vec<bool>,
    /// Version of the policy weights that chose the actions.
    pub policy_version: u64,
    /// Initial priorities, one per step, or `None` (the server then uses its max priority).
    pub priorities: Option<Vec<f32>>,
}

impl Chunk {
    /// An empty chunk for `stream_id`'s episode `episode_id`, starting at `first_step`.
    pub fn new(
        stream_id: u64,
        episode_id: u64,
        first_step: u64,
        height: u32,
        width: u32,
        policy_version: u64,
    ) -> Self {
        Chunk {
            stream_id,
            episode_id,
            first_step,
            height,
            width,
            policy_version,
            ..Default::default()
        }
    }

    /// Number of steps.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// Whether the chunk has no steps.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// Index one past this chunk's last step: where the stream's next chunk starts.
    pub fn end_step(&self) -> u64 {
        self.first_step + self.len() as u64
    }

    /// Whether the chunk's last step ends its episode.
    pub fn ends_episode(&self) -> bool {
        self.terminated.last().copied().unwrap_or(false)
            || self.truncated.last().copied().unwrap_or(false)
    }

    fn frame_len(&self) -> usize {
        self.height as usize * self.width as usize
    }

    /// Compresses and sets the episode's reset frame (for `first_step == 0`).
    pub fn set_reset_frame(&mut self, frame: &[u8]) -> Result<(), ChunkError> {
        if frame.len() != self.frame_len() {
            return Err(ChunkError::RawFrameSize {
                got: frame.len(),
                h: self.height,
                w: self.width,
            });
        }
        self.reset_frame = Some(frames::compress_image(frame, self.width as usize));
        Ok(())
    }

    /// Appends a step, compressing its frame.
    pub fn push_step(&mut self, step: Step<'_>) -> Result<(), ChunkError> {
        if step.next_frame.len() != self.frame_len() {
            return Err(ChunkError::RawFrameSize {
                got: step.next_frame.len(),
                h: self.height,
                w: self.width,
            });
        }
        let empty = self.is_empty();
        match (&mut self.priorities, step.priority) {
            (Some(p), Some(v)) => p.push(v),
            (None, None) => {}
            (None, Some(v)) if empty => self.priorities = Some(vec![v]),
            _ => return Err(ChunkError::MixedPriorities),
        }
        self.frames
            .push(frames::compress_image(step.next_frame, self.width as usize));
        self.actions.push(step.action);
        self.rewards.push(step.reward);
        self.terminated.push(step.terminated);
        self.truncated.push(step.truncated);
        Ok(())
    }

    /// Payload bytes of the compressed frames.
    pub fn frame_bytes(&self) -> usize {
        self.frames.iter().map(Bytes::len).sum::<usize>()
            + self.reset_frame.as_ref().map_or(0, Bytes::len)
    }

    /// CRC-32 of everything the chunk carries: tells an exact resend of a stored chunk from a
    /// different chunk that claims the same steps.
    pub fn fingerprint(&self) -> u32 {
        let mut h = crc32fast::Hasher::new();
        for v in [
            self.stream_id,
            self.episode_id,
            self.first_step,
            self.policy_version,
            u64::from(self.height),
            u64::from(self.width),
            self.len() as u64,
        ] {
            h.update(&v.to_le_bytes());
        }
        // Lengths go in before data so that different splits of the same bytes differ.
        let reset = self.reset_frame.as_deref().unwrap_or(&[]);
        h.update(&(reset.len() as u64).to_le_bytes());
        h.update(reset);
        for f in &self.frames {
            h.update(&(f.len() as u64).to_le_bytes());
            h.update(f);
        }
        for a in &self.actions {
            h.update(&a.to_le_bytes());
        }
        for r in &self.rewards {
            h.update(&r.to_bits().to_le_bytes());
        }
        for (&te, &tr) in self.terminated.iter().zip(&self.truncated) {
            h.update(&[u8::from(te) | (u8::from(tr) << 1)]);
        }
        match &self.priorities {
            Some(p) => {
                h.update(&[1]);
                for v in p {
                    h.update(&v.to_bits().to_le_bytes());
                }
            }
            None => h.update(&[0]),
        }
        h.finalize()
    }

    /// Converts into the protobuf message, unchecked (`None` fields become empty).
    pub fn into_proto(self) -> v1::ReplayChunk {
        v1::ReplayChunk {
            stream_id: self.stream_id,
            episode_id: self.episode_id,
            first_step: self.first_step,
            height: self.height,
            width: self.width,
            dtype: v1::FrameDtype::Uint8 as i32,
            reset_frame: self.reset_frame.unwrap_or_default(),
            frames: self.frames,
            actions: self.actions,
            rewards: self.rewards,
            terminated: self.terminated,
            truncated: self.truncated,
            policy_version: self.policy_version,
            priorities: self.priorities.unwrap_or_default(),
        }
    }

    /// Wire bytes of the chunk (the protobuf `ReplayChunk`).
    pub fn encode(self) -> Vec<u8> {
        self.into_proto().encode_to_vec()
    }

    /// Decodes and validates wire bytes; never panics, whatever the bytes.
    pub fn decode(bytes: &[u8], limits: &ChunkLimits) -> Result<Chunk, ChunkError> {
        let p = v1::ReplayChunk::decode(bytes).map_err(|e| ChunkError::Decode(e.to_string()))?;
        Chunk::from_proto(p, limits)
    }

    /// Validates a received chunk: shape, dtype, lengths, finite numbers, episode framing, and
    /// that every frame really decompresses to H x W bytes.
    pub fn from_proto(p: v1::ReplayChunk, limits: &ChunkLimits) -> Result<Chunk, ChunkError> {
        if p.dtype != v1::FrameDtype::Uint8 as i32 {
            return Err(ChunkError::WrongDtype(p.dtype));
        }
        if p.height != limits.height || p.width != limits.width {
            return Err(ChunkError::WrongShape {
                got_h: p.height,
                got_w: p.width,
                want_h: limits.height,
                want_w: limits.width,
            });
        }
        let steps = p.actions.len();
        if steps == 0 {
            return Err(ChunkError::Empty);
        }
        if steps > limits.max_steps {
            return Err(ChunkError::TooManySteps {
                got: steps,
                max: limits.max_steps,
            });
        }
        for (field, got) in [
            ("frames", p.frames.len()),
            ("rewards", p.rewards.len()),
            ("terminated", p.terminated.len()),
            ("truncated", p.truncated.len()),
        ] {
            if got != steps {
                return Err(ChunkError::LengthMismatch { field, got, steps });
            }
        }
        if !p.priorities.is_empty() && p.priorities.len() != steps {
            return Err(ChunkError::LengthMismatch {
                field: "priorities",
                got: p.priorities.len(),
                steps,
            });
        }
        p.first_step
            .checked_add(steps as u64)
            .ok_or(ChunkError::StepOverflow(p.first_step))?;
        let has_reset = !p.reset_frame.is_empty();
        if has_reset != (p.first_step == 0) {
            return Err(ChunkError::ResetFrame {
                first_step: p.first_step,
                has_reset,
            });
        }
        for i in 0..steps - 1 {
            if p.terminated[i] || p.truncated[i] {
                return Err(ChunkError::StepsAfterEnd {
                    step: p.first_step + i as u64,
                });
            }
        }
        for (i, &r) in p.rewards.iter().enumerate() {
            if !(r.is_finite() && r.abs() <= MAX_ABS_REWARD) {
                return Err(ChunkError::BadReward {
                    step: p.first_step + i as u64,
                    value: r,
                });
            }
        }
        if let Some(n) = limits.num_actions
            && let Some((i, &a)) = p.actions.iter().enumerate().find(|&(_, &a)| a >= n)
        {
            return Err(ChunkError::BadAction {
                step: p.first_step + i as u64,
                action: a,
                num_actions: n,
            });
        }
        for (i, &v) in p.priorities.iter().enumerate() {
            if !(v.is_finite() && v >= 0.0 && f64::from(v) <= MAX_PRIORITY) {
                return Err(ChunkError::BadPriority {
                    step: p.first_step + i as u64,
                    value: v,
                });
            }
        }
        let frame_len = limits.height as usize * limits.width as usize;
        if has_reset {
            frames::validate(&p.reset_frame, frame_len).map_err(ChunkError::ResetFrameData)?;
        }
        for (i, f) in p.frames.iter().enumerate() {
            frames::validate(f, frame_len).map_err(|source| ChunkError::Frame {
                step: p.first_step + i as u64,
                source,
            })?;
        }
        // Copy frames out of the request buffer so a stored frame does not pin the whole
        // message in memory.
        let own = |b: &Bytes| Bytes::copy_from_slice(b);
        Ok(Chunk {
            stream_id: p.stream_id,
            episode_id: p.episode_id,
            first_step: p.first_step,
            height: p.height,
            width: p.width,
            reset_frame: has_reset.then(|| own(&p.reset_frame)),
            frames: p.frames.iter().map(own).collect(),
            actions: p.actions,
            rewards: p.rewards,
            terminated: p.terminated,
            truncated: p.truncated,
            policy_version: p.policy_version,
            priorities: (!p.priorities.is_empty()).then_some(p.priorities),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: ChunkLimits = ChunkLimits {
        height: 4,
        width: 3,
        max_steps: 16,
        num_actions: Some(8),
    };

    fn chunk(first_step: u64, n: usize) -> Chunk {
        let mut c = Chunk::new(1, 2, first_step, 4, 3, 7);
        if first_step == 0 {
            c.set_reset_frame(&[0u8; 12]).unwrap();
        }
        for i in 0..n {
            c.push_step(Step {
                action: i as u32,
                reward: 1.0,
                next_frame: &[i as u8; 12],
                terminated: false,
                truncated: false,
                priority: None,
            })
            .unwrap();
        }
        c
    }

    #[test]
    fn round_trips() {
        let c = chunk(0, 3);
        let back = Chunk::decode(&c.clone().encode(), &LIMITS).unwrap();
        assert_eq!(back, c);
        let c = chunk(5, 2);
        assert_eq!(Chunk::decode(&c.clone().encode(), &LIMITS).unwrap(), c);
    }

    #[test]
    fn rejects_bad_chunks_with_specific_errors() {
        let mut p = chunk(0, 2).into_proto();
        p.dtype = 0;
        assert_eq!(
            Chunk::from_proto(p, &LIMITS),
            Err(ChunkError::WrongDtype(0))
        );

        let p = chunk(0, 2).into_proto();
        let l = ChunkLimits {
            height: 84,
            width: 84,
            max_steps: 16,
            num_actions: None,
        };
        assert!(matches!(
            Chunk::from_proto(p, &l),
            Err(ChunkError::WrongShape { .. })
        ));

        let mut p = chunk(0, 2).into_proto();
        p.rewards[1] = f32::NAN;
        assert!(matches!(
            Chunk::from_proto(p, &LIMITS),
            Err(ChunkError::BadReward { step: 1, .. })
        ));

        let mut p = chunk(0, 2).into_proto();
        p.rewards[0] = 3e38;
        assert!(matches!(
            Chunk::from_proto(p, &LIMITS),
            Err(ChunkError::BadReward { step: 0, .. })
        ));

        for bad in [f32::INFINITY, 1e30] {
            let mut p = chunk(0, 2).into_proto();
            p.priorities = vec![1.0, bad];
            assert!(matches!(
                Chunk::from_proto(p, &LIMITS),
                Err(ChunkError::BadPriority { .. })
            ));
        }

        let mut p = chunk(0, 2).into_proto();
        p.actions[1] = 8;
        let e = Chunk::from_proto(p, &LIMITS).unwrap_err();
        assert!(
            matches!(
                e,
                ChunkError::BadAction {
                    step: 1,
                    action: 8,
                    num_actions: 8
                }
            ),
            "{e}"
        );

        let mut p = chunk(0, 2).into_proto();
        p.terminated[0] = true;
        assert!(matches!(
            Chunk::from_proto(p, &LIMITS),
            Err(ChunkError::StepsAfterEnd { step: 0 })
        ));

        let mut p = chunk(3, 2).into_proto();
        p.reset_frame = frames::compress(&[0u8; 12]);
        assert!(matches!(
            Chunk::from_proto(p, &LIMITS),
            Err(ChunkError::ResetFrame { .. })
        ));

        let mut p = chunk(0, 2).into_proto();
        p.frames[1] = frames::compress(&[0u8; 11]);
        let e = Chunk::from_proto(p, &LIMITS).unwrap_err();
        assert!(e.to_string().contains("frame of step 1"), "{e}");

        let p = chunk(3, 17).into_proto();
        assert!(matches!(
            Chunk::from_proto(p, &LIMITS),
            Err(ChunkError::TooManySteps { .. })
        ));

        let mut c = Chunk::new(1, 1, 0, 4, 3, 0);
        assert!(c.set_reset_frame(&[0u8; 5]).is_err());
    }
}
