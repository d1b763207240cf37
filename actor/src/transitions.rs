//! From agent steps to replay chunks, sans I/O.
//!
//! [`EnvTrack`] holds an env's last steps until their n-step return and bootstrap value are
//! known, then computes the Ape-X initial priority `|G_t^(n) + gamma^m max_a Q(s_{t+m}, a) -
//! Q(s_t, a_t)|` from the actor's own Q-values (the same n-step definition the replay server
//! uses, [`warpzone_common::nstep`]). [`StreamChunker`] packs finished steps into chunks of one
//! env stream, cutting at episode ends, at `chunk_len` and whenever the policy version changes
//! (a chunk carries one version, so every transition is tagged with the version it was acted
//! with).

use std::collections::VecDeque;

use warpzone_common::nstep::{StepEnd, n_step_return};
use warpzone_replay::chunk::{Chunk, ChunkError, Step};

/// One agent step waiting for its n-step priority.
#[derive(Debug, Clone)]
pub struct PendingStep {
    /// Index of the action taken in the env's action set.
    pub action: u32,
    /// The step's reward.
    pub reward: f32,
    /// How the step left its episode.
    pub end: StepEnd,
    /// The frame observed after the step (on the final step, the real last frame).
    pub frame: Vec<u8>,
    /// Q(s_t, a_t) under the policy that acted.
    pub q_taken: f32,
    /// max_a Q(s_{t+1}, a), once the next observation has been through the network.
    pub v_next: Option<f32>,
    /// Weights version of the policy that acted.
    pub version: u64,
}

/// A step ready for a chunk.
#[derive(Debug, Clone)]
pub struct ReadyStep {
    /// Index of the action taken in the env's action set.
    pub action: u32,
    /// The step's reward.
    pub reward: f32,
    /// How the step left its episode.
    pub end: StepEnd,
    /// The frame observed after the step.
    pub frame: Vec<u8>,
    /// Ape-X initial priority (`None`: priorities off, the server uses its max).
    pub priority: Option<f32>,
    /// Weights version of the policy that acted.
    pub version: u64,
}

/// Steps of one env whose priorities are not determined yet.
#[derive(Debug, Default)]
pub struct EnvTrack {
    pending: VecDeque<PendingStep>,
}

impl EnvTrack {
    /// Steps held.
    pub fn len(&self) -> usize {
        self.pending.len()
    }

    /// No steps are held.
    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }

    /// The newest step still needs max_a Q of the observation that followed it.
    pub fn needs_bootstrap(&self) -> bool {
        self.pending
            .back()
            .is_some_and(|p| p.v_next.is_none() && p.end != StepEnd::Terminated)
    }

    /// Records max_a Q(s_{t+1}) for the newest step (the forward pass of the next step, or of
    /// the final observation of a truncated episode).
    pub fn set_bootstrap(&mut self, v: f32) {
        if let Some(p) = self.pending.back_mut()
            && p.v_next.is_none()
        {
            p.v_next = Some(v);
        }
    }

    /// Appends the env's newest step (its `v_next` may follow via [`EnvTrack::set_bootstrap`]).
    pub fn push(&mut self, step: PendingStep) {
        self.pending.push_back(step);
    }

    /// Moves every step whose priority is now determined to `out`, oldest first. Without
    /// `priorities`, every step is ready at once.
    pub fn pop_ready(&mut self, priorities: bool, n: usize, gamma: f64, out: &mut Vec<ReadyStep>) {
        let mut window: Vec<(f32, StepEnd)> = Vec::with_capacity(n);
        while let Some(front) = self.pending.front() {
            let priority = if priorities {
                window.clear();
                window.extend(self.pending.iter().take(n).map(|p| (p.reward, p.end)));
                let Some(ns) = n_step_return(&window, n, gamma) else {
                    break;
                };
                let bootstrap = if ns.discount == 0.0 {
                    0.0
                } else {
                    match self.pending.get(ns.steps - 1).and_then(|p| p.v_next) {
                        Some(v) => f64::from(v),
                        None => break,
                    }
                };
                let td = ns.ret + ns.discount * bootstrap - f64::from(front.q_taken);
                // A NaN Q-value must not poison the server's sum tree: fall back to 1.
                let p = td.abs() as f32;
                Some(if p.is_finite() { p } else { 1.0 })
            } else {
                None
            };
            let Some(s) = self.pending.pop_front() else {
                break;
            };
            out.push(ReadyStep {
                action: s.action,
                reward: s.reward,
                end: s.end,
                frame: s.frame,
                priority,
                version: s.version,
            });
        }
    }
}

/// Builds the chunks of one env stream.
#[derive(Debug)]
pub struct StreamChunker {
    /// Stream id of the env (see [`crate::stream_id`]).
    pub stream_id: u64,
    /// Episode id sent to the server: one per segment (an env episode, or what is left of
    /// it after a reconnection).
    segment: u64,
    next_step: u64,
    height: u32,
    width: u32,
    chunk_len: usize,
    cur: Option<Chunk>,
    /// The frame before the next step: the reset frame of a segment that starts there.
    prev_frame: Vec<u8>,
}

impl StreamChunker {
    /// A chunker for `stream_id` whose first segment id is `first_segment`; frames are
    /// `height` x `width` bytes, chunks at most `chunk_len` steps (at least 1).
    pub fn new(
        stream_id: u64,
        first_segment: u64,
        height: u32,
        width: u32,
        chunk_len: usize,
    ) -> Self {
        Self {
            stream_id,
            segment: first_segment,
            next_step: 0,
            height,
            width,
            chunk_len: chunk_len.max(1),
            cur: None,
            prev_frame: Vec::new(),
        }
    }

    /// Id of the current segment (the episode id sent to the server).
    pub fn segment(&self) -> u64 {
        self.segment
    }

    /// A new env episode starts from `reset_frame`. Steps of the previous one must all have
    /// been pushed (an episode end flushes its chunk).
    pub fn start_episode(&mut self, reset_frame: &[u8]) {
        if self.next_step > 0 || self.cur.is_some() {
            self.segment += 1;
        }
        self.cur = None;
        self.next_step = 0;
        self.prev_frame.clear();
        self.prev_frame.extend_from_slice(reset_frame);
    }

    /// Drops the unsent steps of the current segment and makes the next step start a new
    /// segment (at step 0, its stack padded with the frame before it). Used after a
    /// reconnection, when the server's view of the stream is unknown. Returns the steps
    /// dropped.
    pub fn restart_segment(&mut self) -> usize {
        let dropped = self.cur.take().map_or(0, |c| c.len());
        if self.next_step > 0 {
            self.segment += 1;
            self.next_step = 0;
        }
        dropped
    }

    /// Appends a step; finished chunks go to `out`.
    pub fn push(&mut self, s: &ReadyStep, out: &mut Vec<Chunk>) -> Result<(), ChunkError> {
        if self
            .cur
            .as_ref()
            .is_some_and(|c| c.policy_version != s.version)
        {
            self.flush(out);
        }
        let chunk = match &mut self.cur {
            Some(c) => c,
            None => {
                let mut c = Chunk::new(
                    self.stream_id,
                    self.segment,
                    self.next_step,
                    self.height,
                    self.width,
                    s.version,
                );
                if self.next_step == 0 {
                    c.set_reset_frame(&self.prev_frame)?;
                }
                self.cur.insert(c)
            }
        };
        chunk.push_step(Step {
            action: s.action,
            reward: s.reward,
            next_frame: &s.frame,
            terminated: s.end == StepEnd::Terminated,
            truncated: s.end == StepEnd::Truncated,
            priority: s.priority,
        })?;
        self.next_step += 1;
        self.prev_frame.clear();
        self.prev_frame.extend_from_slice(&s.frame);
        if s.end.ends_episode() || chunk.len() >= self.chunk_len {
            self.flush(out);
        }
        Ok(())
    }

    /// Emits the partial chunk, if any (policy change, shutdown).
    pub fn flush(&mut self, out: &mut Vec<Chunk>) {
        if let Some(c) = self.cur.take()
            && !c.is_empty()
        {
            out.push(c);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(reward: f32, end: StepEnd, q: f32, v: Option<f32>, version: u64) -> PendingStep {
        PendingStep {
            action: 1,
            reward,
            end,
            frame: vec![reward as u8; 4],
            q_taken: q,
            v_next: v,
            version,
        }
    }

    #[test]
    fn priorities_wait_for_n_steps_and_the_bootstrap_value() {
        let mut t = EnvTrack::default();
        let mut out = Vec::new();
        t.push(step(1.0, StepEnd::Continue, 0.5, Some(2.0), 0));
        t.push(step(1.0, StepEnd::Continue, 0.5, None, 0));
        t.pop_ready(true, 2, 0.5, &mut out);
        assert!(out.is_empty(), "needs v(s_2)");
        assert!(t.needs_bootstrap());
        t.set_bootstrap(4.0);
        t.pop_ready(true, 2, 0.5, &mut out);
        assert_eq!(out.len(), 1);
        // 1 + 0.5 * 1 + 0.25 * 4 - 0.5 = 2.0
        assert!((out[0].priority.unwrap() - 2.0).abs() < 1e-6);
    }

    #[test]
    fn termination_flushes_without_bootstrap_and_truncation_bootstraps() {
        let mut t = EnvTrack::default();
        let mut out = Vec::new();
        t.push(step(1.0, StepEnd::Continue, 0.0, Some(10.0), 0));
        t.push(step(2.0, StepEnd::Terminated, 0.0, None, 0));
        assert!(!t.needs_bootstrap());
        t.pop_ready(true, 3, 1.0, &mut out);
        assert_eq!(out.len(), 2);
        assert!((out[0].priority.unwrap() - 3.0).abs() < 1e-6);
        assert!((out[1].priority.unwrap() - 2.0).abs() < 1e-6);

        let mut t = EnvTrack::default();
        out.clear();
        t.push(step(1.0, StepEnd::Truncated, 0.0, None, 0));
        t.pop_ready(true, 3, 0.5, &mut out);
        assert!(out.is_empty());
        t.set_bootstrap(2.0);
        t.pop_ready(true, 3, 0.5, &mut out);
        assert!((out[0].priority.unwrap() - 2.0).abs() < 1e-6);
    }

    #[test]
    fn chunks_cut_at_length_version_and_episode_end_and_restart_segments() {
        let mut c = StreamChunker::new(7, 0, 2, 2, 2);
        c.start_episode(&[9; 4]);
        let mut out = Vec::new();
        let r = |v, end| ReadyStep {
            action: 0,
            reward: 0.0,
            end,
            frame: vec![1; 4],
            priority: None,
            version: v,
        };
        c.push(&r(0, StepEnd::Continue), &mut out).unwrap();
        c.push(&r(0, StepEnd::Continue), &mut out).unwrap();
        assert_eq!(out.len(), 1);
        assert!(out[0].reset_frame.is_some());
        c.push(&r(0, StepEnd::Continue), &mut out).unwrap();
        c.push(&r(1, StepEnd::Continue), &mut out).unwrap();
        assert_eq!(out.len(), 2, "version change cuts the chunk");
        assert_eq!((out[1].first_step, out[1].policy_version), (2, 0));
        assert_eq!(c.restart_segment(), 1);
        c.push(&r(1, StepEnd::Terminated), &mut out).unwrap();
        assert_eq!(out.len(), 3);
        assert_eq!((out[2].episode_id, out[2].first_step), (1, 0));
        assert!(out[2].reset_frame.is_some() && out[2].ends_episode());
        c.start_episode(&[9; 4]);
        c.push(&r(1, StepEnd::Continue), &mut out).unwrap();
        c.flush(&mut out);
        assert_eq!((out[3].episode_id, out[3].first_step), (2, 0));
    }
}
