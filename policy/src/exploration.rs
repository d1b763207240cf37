//! Exploration schedules: the epsilon each env of the fleet acts with at a given step.

use serde::{Deserialize, Serialize};
use warpzone_common::rng::Rng;

/// Exploration schedule for the actors using these weights. Steps count agent steps of
/// the whole fleet (every env of every actor), so a schedule means the same amount of
/// experience however many actors and envs produce it. Epsilons that spread over envs give
/// env `j` of actor `i` the slot `i * num_envs + j` of `actors * num_envs`: the envs of a
/// deterministic emulator must not all play one trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Exploration {
    /// Epsilon decays linearly from `start` to `end` over `steps` after `warmup` steps.
    Linear {
        /// Epsilon before and at the end of the warm-up.
        start: f64,
        /// Epsilon once the decay is over.
        end: f64,
        /// Length of the decay, in fleet agent steps (0 = `end` straight after warm-up).
        steps: u64,
        /// Fleet agent steps at `start` before the decay begins.
        warmup: u64,
    },
    /// Epsilon multiplies by `decay` every step, floored at `min`.
    Exponential {
        /// Epsilon at step 0.
        start: f64,
        /// Factor applied per fleet agent step, in (0, 1] for a decay.
        decay: f64,
        /// Floor epsilon never goes below.
        min: f64,
    },
    /// Ape-X: slot k of K uses base^(1 + alpha k / (K - 1)) from the first step.
    ApeX {
        /// Largest epsilon, that of slot 0.
        base: f64,
        /// Spread exponent: the last slot gets `base^(1 + alpha)`.
        alpha: f64,
    },
    /// Linear from `start` over `steps` to each slot's Ape-X epsilon: every env explores
    /// fully at first and the fleet keeps Ape-X's spread (some envs near greedy, some at
    /// `base`) afterwards.
    AnnealedApeX {
        /// Epsilon of every slot at step 0.
        start: f64,
        /// Length of the anneal, in fleet agent steps.
        steps: u64,
        /// Ape-X `base` the slots anneal to.
        base: f64,
        /// Ape-X `alpha` the slots anneal to.
        alpha: f64,
    },
    /// Noisy nets explore: actors act greedily under noise drawn afresh for each env at
    /// each step.
    Noisy,
}

/// The epsilon-greedy draw every acting loop makes (actors, evaluators, NEAT games): with
/// chance `epsilon` an action drawn uniformly from `num_actions`, else `None` (play the
/// greedy one). It always consumes one draw, then one more when it explores, so a stream
/// seeded the same way plays the same game whatever the epsilon schedule did before.
pub fn explore(rng: &mut Rng, epsilon: f64, num_actions: usize) -> Option<usize> {
    (rng.next_f64() < epsilon).then(|| rng.below(num_actions))
}

impl Default for Exploration {
    fn default() -> Self {
        Exploration::AnnealedApeX {
            start: 1.0,
            steps: 250_000,
            base: 0.4,
            alpha: 7.0,
        }
    }
}

impl Exploration {
    /// Epsilon at fleet agent step `step` for slot `slot` of `slots`.
    pub fn epsilon(&self, step: u64, slot: usize, slots: usize) -> f64 {
        let apex = |base: f64, alpha: f64| {
            let k = slot as f64;
            let n = slots.max(2) as f64;
            base.powf(1.0 + alpha * k / (n - 1.0))
        };
        let linear = |start: f64, end: f64, t: u64, steps: u64| {
            if steps == 0 || t >= steps {
                end
            } else {
                start + (end - start) * (t as f64 / steps as f64)
            }
        };
        match *self {
            Exploration::Linear {
                start,
                end,
                steps,
                warmup,
            } => linear(start, end, step.saturating_sub(warmup), steps),
            Exploration::Exponential { start, decay, min } => {
                (start * decay.powf(step as f64)).max(min)
            }
            Exploration::ApeX { base, alpha } => apex(base, alpha),
            Exploration::AnnealedApeX {
                start,
                steps,
                base,
                alpha,
            } => linear(start, apex(base, alpha), step, steps),
            Exploration::Noisy => 0.0,
        }
    }
}
