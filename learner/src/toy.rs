//! A small deterministic environment for learning tests: a chain with a trap.
//!
//! States 0..n, start at 1. Action 0 moves left, 1 moves right. Reaching state 0 ends the
//! episode with reward `trap_reward` (small, immediate); reaching state n-1 ends it with
//! reward 1 (large, delayed). With gamma close enough to 1 the optimal policy is "right"
//! everywhere, but a myopic or badly bootstrapped learner prefers the trap near the
//! start. Episodes are truncated (not terminated) after `max_steps`.

use warpzone_common::batch::ObsShape;

/// The chain environment and its current episode.
#[derive(Debug, Clone)]
pub struct Chain {
    /// Number of states (at least 3); 0 is the trap, n-1 the goal.
    pub n: usize,
    /// Reward for reaching the trap, state 0.
    pub trap_reward: f32,
    /// Steps after which an episode is truncated.
    pub max_steps: usize,
    pos: usize,
    steps: usize,
}

/// What a step returns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// `trap_reward` at state 0, 1 at state n-1, 0 elsewhere.
    pub reward: f32,
    /// The step reached the trap or the goal.
    pub terminated: bool,
    /// The episode hit `max_steps` without terminating.
    pub truncated: bool,
}

impl Chain {
    /// A chain of `n` states (raised to 3), trap reward 0.1, truncation after `4 * n`
    /// steps, positioned at the start.
    pub fn new(n: usize) -> Self {
        Self {
            n: n.max(3),
            trap_reward: 0.1,
            max_steps: 4 * n,
            pos: 1,
            steps: 0,
        }
    }

    /// One-hot observation as a 1 x 1 x n uint8 grid.
    pub fn shape(&self) -> ObsShape {
        ObsShape {
            stack: 1,
            height: 1,
            width: self.n,
        }
    }

    /// One-hot observation of state `pos` (clamped to n-1).
    pub fn obs_of(&self, pos: usize) -> Vec<u8> {
        let mut o = vec![0u8; self.n];
        o[pos.min(self.n - 1)] = 1;
        o
    }

    /// Observation of the current state.
    pub fn obs(&self) -> Vec<u8> {
        self.obs_of(self.pos)
    }

    /// Starts a new episode at state 1; returns its observation.
    pub fn reset(&mut self) -> Vec<u8> {
        self.pos = 1;
        self.steps = 0;
        self.obs()
    }

    /// Non-terminal states, where the policy is judged.
    pub fn decision_states(&self) -> std::ops::Range<usize> {
        1..self.n - 1
    }

    /// The optimal action in every decision state (right).
    pub const OPTIMAL: u32 = 1;

    /// Moves left on action 0, right on any other; call [`Chain::reset`] once an episode
    /// has ended.
    pub fn step(&mut self, action: u32) -> Step {
        self.steps += 1;
        if action == 0 {
            self.pos -= 1;
        } else {
            self.pos += 1;
        }
        let (reward, terminated) = if self.pos == 0 {
            (self.trap_reward, true)
        } else if self.pos == self.n - 1 {
            (1.0, true)
        } else {
            (0.0, false)
        };
        Step {
            reward,
            terminated,
            truncated: !terminated && self.steps >= self.max_steps,
        }
    }
}
