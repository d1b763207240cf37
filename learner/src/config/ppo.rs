//! PPO's settings (`[learner.ppo]`). Defaults are Stable-Baselines3's Atari PPO
//! (rl-baselines3-zoo `atari.yml`), which seed 001 ran, where it names a value; CleanRL's
//! `ppo_atari.py` where SB3 is silent. The learning rate, its decay and the gradient-norm
//! clip are the optimizer's (`[learner.optimizer]`), not repeated here.

use serde::{Deserialize, Serialize};

/// Longest segment a learner accepts: the rollout service sizes one message's bound from
/// `segment_len`, so it must not be left unbounded (the actors' cap is the same).
pub const MAX_SEGMENT_LEN: usize = 4096;

/// PPO hyper-parameters and the policy-lag limits of the distributed version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Steps per rollout segment an actor sends (SB3 `n_steps` 128).
    pub segment_len: usize,
    /// Segments gathered into one update (SB3 `n_envs` 8: 1,024 steps per update).
    pub segments_per_update: usize,
    /// Passes over each update's steps (SB3 `n_epochs` 4).
    pub epochs: usize,
    /// Steps per gradient step (SB3 `batch_size` 256).
    pub minibatch_size: usize,
    /// Clip range of the probability ratio (SB3 0.1 for Atari).
    pub clip: f64,
    /// Clip range of the value change per update (`None`: unclipped value loss, SB3's
    /// default; CleanRL clips at the policy's clip, which suits rewards clipped to +-1).
    pub value_clip: Option<f64>,
    /// Factor on rewards before advantages and value targets. Mario's per-step rewards
    /// reach +-60 and returns hundreds; SB3 runs Atari with clipped rewards, so values of
    /// order 1 are what its coefficients were tuned for.
    pub reward_scale: f32,
    /// Weight of the value loss (SB3 `vf_coef` 0.5).
    pub value_coef: f64,
    /// Weight of the entropy bonus (SB3 `ent_coef` 0.01).
    pub entropy_coef: f64,
    /// Discount factor (SB3 0.99).
    pub gamma: f32,
    /// GAE lambda (SB3 `gae_lambda` 0.95).
    pub lambda: f32,
    /// Normalise advantages per minibatch (SB3 `normalize_advantage`).
    pub normalize_advantages: bool,
    /// V-trace clip of the importance weight in TD errors (IMPALA's 1).
    pub rho_bar: f32,
    /// V-trace clip of the importance weight in traces (IMPALA's 1).
    pub c_bar: f32,
    /// Segments acted with weights more than this many versions behind the learner are
    /// dropped and counted, not learned from.
    pub max_lag: u64,
    /// Rate of uniformly random actions in the policy PPO optimises: actors act with
    /// `(1 - epsilon) pi + epsilon / n`, and the learner's ratios, V-trace weights and
    /// surrogate use that mixture's probabilities, so what is learned is the return of the
    /// policy an evaluation at this epsilon plays. 0 is plain PPO (SB3). Actors take it from
    /// here (`warpzone train` copies it); one acting with another value is only off-policy,
    /// which V-trace corrects.
    pub epsilon: f64,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            segment_len: 128,
            segments_per_update: 8,
            epochs: 4,
            minibatch_size: 256,
            clip: 0.1,
            value_clip: None,
            reward_scale: 1.0,
            value_coef: 0.5,
            entropy_coef: 0.01,
            gamma: 0.99,
            lambda: 0.95,
            normalize_advantages: true,
            rho_bar: 1.0,
            c_bar: 1.0,
            max_lag: 4,
            epsilon: 0.0,
        }
    }
}

impl PpoConfig {
    /// Checks every value is usable; the message names the field and a fix.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("segment_len", self.segment_len),
            ("segments_per_update", self.segments_per_update),
            ("epochs", self.epochs),
            ("minibatch_size", self.minibatch_size),
        ];
        for (name, v) in positive {
            if v == 0 {
                return Err(format!("{name} is 0: it must be at least 1"));
            }
        }
        if self.segment_len > MAX_SEGMENT_LEN {
            return Err(format!(
                "segment_len is {}: at most {MAX_SEGMENT_LEN} steps (SB3 uses 128)",
                self.segment_len
            ));
        }
        if !(self.clip.is_finite() && self.clip > 0.0) {
            return Err(format!(
                "clip is {}: use a positive ratio clip such as 0.1 or 0.2",
                self.clip
            ));
        }
        if let Some(v) = self.value_clip
            && !(v.is_finite() && v > 0.0)
        {
            return Err(format!(
                "value_clip is {v}: use a positive clip, or leave it out for an unclipped value loss"
            ));
        }
        for (name, v) in [
            ("value_coef", self.value_coef),
            ("entropy_coef", self.entropy_coef),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!(
                    "{name} is {v}: it must be a finite non-negative weight"
                ));
            }
        }
        for (name, v) in [("gamma", self.gamma), ("lambda", self.lambda)] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("{name} is {v}: it must lie in [0, 1]"));
            }
        }
        if !(self.reward_scale.is_finite() && self.reward_scale > 0.0) {
            return Err(format!(
                "reward_scale is {}: use a positive factor such as 0.05",
                self.reward_scale
            ));
        }
        for (name, v) in [("rho_bar", self.rho_bar), ("c_bar", self.c_bar)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!(
                    "{name} is {v}: it must be positive (1 is IMPALA's choice)"
                ));
            }
        }
        if !(0.0..1.0).contains(&self.epsilon) {
            return Err(format!(
                "epsilon is {}: it must lie in [0, 1), such as the evaluation's 0.05 (0 is plain PPO)",
                self.epsilon
            ));
        }
        Ok(())
    }

    /// Steps in one update.
    pub fn steps_per_update(&self) -> usize {
        self.segment_len * self.segments_per_update
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_bad_values_name_their_field() {
        PpoConfig::default().validate().unwrap();
        let cases = [
            (
                PpoConfig {
                    segment_len: 0,
                    ..PpoConfig::default()
                },
                "segment_len is 0",
            ),
            (
                PpoConfig {
                    segment_len: MAX_SEGMENT_LEN + 1,
                    ..PpoConfig::default()
                },
                "segment_len is 4097",
            ),
            (
                PpoConfig {
                    clip: -0.1,
                    ..PpoConfig::default()
                },
                "clip is -0.1",
            ),
            (
                PpoConfig {
                    lambda: 1.5,
                    ..PpoConfig::default()
                },
                "lambda is 1.5",
            ),
            (
                PpoConfig {
                    reward_scale: 0.0,
                    ..PpoConfig::default()
                },
                "reward_scale is 0",
            ),
            (
                PpoConfig {
                    epsilon: 1.0,
                    ..PpoConfig::default()
                },
                "epsilon is 1",
            ),
        ];
        for (cfg, want) in cases {
            let e = cfg.validate().unwrap_err();
            assert!(e.contains(want), "{want}: {e}");
        }
    }
}
