//! Small deterministic environments for learning tests: a chain with a trap ([`Chain`]) and
//! a cliff walk whose best route depends on how often the agent's actions are random
//! ([`Cliff`]). Both implement [`ToyEnv`], so one rollout helper drives either.
//!
//! The chain:
//! States 0..n, start at 1. Action 0 moves left, 1 moves right. Reaching state 0 ends the
//! episode with reward `trap_reward` (small, immediate); reaching state n-1 ends it with
//! reward 1 (large, delayed). With gamma close enough to 1 the optimal policy is "right"
//! everywhere, but a myopic or badly bootstrapped learner prefers the trap near the
//! start. Episodes are truncated (not terminated) after `max_steps`.

use warpzone_common::batch::ObsShape;

/// What a learning test needs of an environment.
pub trait ToyEnv {
    /// Observation of the current state.
    fn obs(&self) -> Vec<u8>;
    /// Takes `action`; call [`ToyEnv::reset`] once an episode has ended.
    fn step(&mut self, action: u32) -> Step;
    /// Starts a new episode; returns its observation.
    fn reset(&mut self) -> Vec<u8>;
}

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

impl ToyEnv for Chain {
    fn obs(&self) -> Vec<u8> {
        Chain::obs(self)
    }
    fn step(&mut self, action: u32) -> Step {
        Chain::step(self, action)
    }
    fn reset(&mut self) -> Vec<u8> {
        Chain::reset(self)
    }
}

/// A cliff walk: at the start (state 0) action [`Cliff::SAFE`] ends the episode with
/// reward `safe_reward`; [`Cliff::RISKY`] enters a ledge of `ledge` states, each of which
/// [`Cliff::RISKY`] crosses and any other action falls off (reward -1, terminated); the end
/// of the ledge pays 1. An agent whose every action is its own takes the ledge (1 beats
/// `safe_reward`); one whose actions are random at rate epsilon falls with probability
/// `1 - (1 - epsilon / 2)^ledge` and, for epsilon large enough, should take the safe exit.
#[derive(Debug, Clone)]
pub struct Cliff {
    /// States on the ledge.
    pub ledge: usize,
    /// Reward of the safe exit.
    pub safe_reward: f32,
    pos: usize,
}

impl Cliff {
    /// The start's safe exit.
    pub const SAFE: u32 = 0;
    /// The step onto and along the ledge.
    pub const RISKY: u32 = 1;

    /// A cliff with a ledge of `ledge` states (at least 1) and a safe exit worth 0.6.
    pub fn new(ledge: usize) -> Self {
        Self {
            ledge: ledge.max(1),
            safe_reward: 0.6,
            pos: 0,
        }
    }

    /// One-hot observations over the start and the ledge, a 1 x 1 x (ledge + 1) grid.
    pub fn shape(&self) -> ObsShape {
        ObsShape {
            stack: 1,
            height: 1,
            width: self.ledge + 1,
        }
    }

    /// One-hot observation of state `pos` (clamped to the ledge's last state).
    pub fn obs_of(&self, pos: usize) -> Vec<u8> {
        let mut o = vec![0u8; self.ledge + 1];
        o[pos.min(self.ledge)] = 1;
        o
    }
}

impl ToyEnv for Cliff {
    fn obs(&self) -> Vec<u8> {
        self.obs_of(self.pos)
    }

    fn step(&mut self, action: u32) -> Step {
        let (reward, terminated) = match (self.pos, action == Cliff::RISKY) {
            (0, false) => (self.safe_reward, true),
            (_, false) => (-1.0, true),
            (p, true) if p == self.ledge => (1.0, true),
            (_, true) => {
                self.pos += 1;
                (0.0, false)
            }
        };
        Step {
            reward,
            terminated,
            truncated: false,
        }
    }

    fn reset(&mut self) -> Vec<u8> {
        self.pos = 0;
        self.obs()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cliff_pays_the_safe_exit_the_fall_and_the_far_end() {
        let mut c = Cliff::new(2);
        assert_eq!(c.reset(), vec![1, 0, 0]);
        let s = c.step(Cliff::SAFE);
        assert!(s.terminated && (s.reward - 0.6).abs() < 1e-6);
        c.reset();
        assert!(!c.step(Cliff::RISKY).terminated);
        assert_eq!(c.obs(), vec![0, 1, 0]);
        let s = c.step(Cliff::SAFE);
        assert!(s.terminated && s.reward == -1.0);
        c.reset();
        for _ in 0..2 {
            assert!(!c.step(Cliff::RISKY).terminated);
        }
        let s = c.step(Cliff::RISKY);
        assert!(s.terminated && s.reward == 1.0 && !s.truncated);
    }
}
