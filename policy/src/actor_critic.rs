//! Acting with PPO's actor-critic: [`ActorCriticPolicy`] samples actions from the policy's
//! categorical distribution, optionally mixed with uniform random actions at rate epsilon
//! (the policy `(1 - e) pi + e / n` that learner and actors then share), and reports what
//! the learner needs with each step (the behaviour log-probability and the value estimate).
//! Evaluators use it through the [`Policy`] seam, where the logits are the scores and the
//! argmax is the greedy action.

use tch::{Device, nn};
use warpzone_common::rng::Rng;

use crate::inference::{Policy, expected_config, load_checked, obs_tensor};
use crate::model::{ActorCritic, INIT_LOCK, ModelConfig, ModelError};

/// One sampled step of a batch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sampled {
    /// The action drawn from the policy.
    pub action: u32,
    /// Its log-probability under the policy that drew it (the behaviour policy).
    pub log_prob: f32,
    /// The value estimate of the observation.
    pub value: f32,
}

/// Inference-only actor-critic for actors and evaluators. Owned by one thread.
#[derive(Debug)]
pub struct ActorCriticPolicy {
    vs: nn::VarStore,
    net: ActorCritic,
    version: u64,
}

impl ActorCriticPolicy {
    /// A freshly initialised network (version 0).
    pub fn new(config: &ModelConfig, device: Device) -> Result<Self, ModelError> {
        let vs = nn::VarStore::new(device);
        let net = {
            let _guard = INIT_LOCK.lock().unwrap_or_else(|p| p.into_inner());
            ActorCritic::new(&vs.root(), config)?
        };
        Ok(Self {
            vs,
            net,
            version: 0,
        })
    }

    /// Builds a policy from exported weights; with `expected`, weights for any other model
    /// config are refused before any tensor is read.
    pub fn from_safetensors(
        bytes: &[u8],
        expected: Option<&ModelConfig>,
        device: Device,
    ) -> Result<Self, ModelError> {
        let mut p = Self::new(&expected_config(bytes, expected)?, device)?;
        p.load_safetensors(bytes)?;
        Ok(p)
    }

    /// Replaces the parameters in place; returns the new version.
    pub fn load_safetensors(&mut self, bytes: &[u8]) -> Result<u64, ModelError> {
        self.version = load_checked(&self.vs, self.net.config(), bytes)?;
        Ok(self.version)
    }

    /// The shape of the network.
    pub fn config(&self) -> &ModelConfig {
        self.net.config()
    }

    /// The parameters (to export them as weights).
    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }

    /// Logits `[batch * num_actions]` (row-major) and values `[batch]`.
    pub fn evaluate(&self, obs: &[u8], batch: usize) -> Result<(Vec<f32>, Vec<f32>), ModelError> {
        let x = obs_tensor(self.net.config().obs, self.vs.device(), obs, batch)?;
        let out = tch::no_grad(|| self.net.forward(&x));
        let flat = |t: tch::Tensor| -> Result<Vec<f32>, ModelError> {
            let t = t.f_to_device(Device::Cpu)?.f_contiguous()?.f_view([-1])?;
            Ok(Vec::<f32>::try_from(&t)?)
        };
        Ok((flat(out.logits)?, flat(out.value)?))
    }

    /// Draws one action per observation from the epsilon-mixture of the policy (see
    /// [`sample_categorical`]) with `rng` (the caller's generator, so an actor's choices
    /// reproduce from its seed whatever other threads draw).
    pub fn sample(
        &self,
        obs: &[u8],
        batch: usize,
        epsilon: f64,
        rng: &mut Rng,
    ) -> Result<Vec<Sampled>, ModelError> {
        let (logits, values) = self.evaluate(obs, batch)?;
        let n = self.net.config().num_actions;
        Ok(logits
            .chunks(n)
            .zip(values)
            .map(|(row, value)| {
                let (action, log_prob) = sample_categorical(row, epsilon, rng.next_f64());
                Sampled {
                    action,
                    log_prob,
                    value,
                }
            })
            .collect())
    }
}

/// Log-softmax of one row of logits, in f64 for the normaliser.
pub fn log_softmax(row: &[f32]) -> Vec<f32> {
    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let lse = max as f64
        + row
            .iter()
            .map(|&l| ((l - max) as f64).exp())
            .sum::<f64>()
            .ln();
    row.iter().map(|&l| (l as f64 - lse) as f32).collect()
}

/// Log-probability of an action under the epsilon-mixture `(1 - e) pi + e / n`, from its
/// log-probability `log_pi` under the policy; `epsilon` 0 gives `log_pi` back exactly. The
/// learner's `taken_log_probs` is the same formula on tensors, for batches with gradients.
pub fn mixture_log_prob(log_pi: f32, epsilon: f64, num_actions: usize) -> f32 {
    if epsilon <= 0.0 {
        return log_pi;
    }
    ((1.0 - epsilon) * (log_pi as f64).exp() + epsilon / num_actions.max(1) as f64).ln() as f32
}

/// The action whose cumulative probability under `(1 - epsilon) softmax(row) + epsilon / n`
/// first exceeds `u` (uniform in [0, 1)), and its log-probability under that mixture.
/// Non-finite logits (a diverged network) fall back to the last action rather than panic.
pub fn sample_categorical(row: &[f32], epsilon: f64, u: f64) -> (u32, f32) {
    let lp = log_softmax(row);
    let n = lp.len();
    let mut acc = 0.0f64;
    for (i, &l) in lp.iter().enumerate() {
        acc += (1.0 - epsilon) * (l as f64).exp() + epsilon / n as f64;
        if u < acc {
            return (i as u32, mixture_log_prob(l, epsilon, n));
        }
    }
    let last = n.saturating_sub(1);
    let l = lp.get(last).copied().unwrap_or(0.0);
    (last as u32, mixture_log_prob(l, epsilon, n))
}

impl Policy for ActorCriticPolicy {
    fn num_actions(&self) -> usize {
        self.net.config().num_actions
    }

    fn version(&self) -> u64 {
        self.version
    }

    /// The logits; an actor-critic explores by sampling them, which is the actor's part,
    /// so `explore` changes nothing here.
    fn scores(&self, obs: &[u8], batch: usize, _explore: bool) -> Result<Vec<f32>, ModelError> {
        Ok(self.evaluate(obs, batch)?.0)
    }

    fn load(&mut self, bytes: &[u8]) -> Result<u64, ModelError> {
        self.load_safetensors(bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::QPolicy;

    #[test]
    fn log_softmax_normalises_and_survives_large_logits() {
        let lp = log_softmax(&[1000.0, 1000.0, 0.0]);
        let total: f64 = lp.iter().map(|&l| (l as f64).exp()).sum();
        assert!((total - 1.0).abs() < 1e-6, "{lp:?}");
        assert!((lp[0] - (0.5f32).ln()).abs() < 1e-6);
    }

    #[test]
    fn sampling_follows_the_probabilities() {
        // p = [0.1, 0.2, 0.7]
        let row: Vec<f32> = [0.1f32, 0.2, 0.7].iter().map(|p| p.ln()).collect();
        assert_eq!(sample_categorical(&row, 0.0, 0.05).0, 0);
        assert_eq!(sample_categorical(&row, 0.0, 0.15).0, 1);
        assert_eq!(sample_categorical(&row, 0.0, 0.31).0, 2);
        let (a, lp) = sample_categorical(&row, 0.0, 0.99);
        assert_eq!(a, 2);
        assert!((lp - 0.7f32.ln()).abs() < 1e-6);
        let mut rng = Rng(3);
        let mut counts = [0usize; 3];
        for _ in 0..20_000 {
            counts[sample_categorical(&row, 0.0, rng.next_f64()).0 as usize] += 1;
        }
        let freq: Vec<f64> = counts.iter().map(|&c| c as f64 / 20_000.0).collect();
        for (f, p) in freq.iter().zip([0.1, 0.2, 0.7]) {
            assert!((f - p).abs() < 0.02, "{freq:?}");
        }
    }

    #[test]
    fn the_epsilon_mixture_samples_and_scores_its_own_probabilities() {
        // pi = [0.1, 0.2, 0.7] mixed at epsilon 0.3 over 3 actions: [0.17, 0.24, 0.59].
        let row: Vec<f32> = [0.1f32, 0.2, 0.7].iter().map(|p| p.ln()).collect();
        let want = [0.17f64, 0.24, 0.59];
        assert_eq!(sample_categorical(&row, 0.3, 0.16).0, 0);
        assert_eq!(sample_categorical(&row, 0.3, 0.18).0, 1);
        assert_eq!(sample_categorical(&row, 0.3, 0.42).0, 2);
        let mut rng = Rng(11);
        let mut counts = [0usize; 3];
        for _ in 0..20_000 {
            let (a, lp) = sample_categorical(&row, 0.3, rng.next_f64());
            assert!(
                ((lp as f64).exp() - want[a as usize]).abs() < 1e-6,
                "{a} {lp}"
            );
            counts[a as usize] += 1;
        }
        for (c, p) in counts.iter().zip(want) {
            assert!((*c as f64 / 20_000.0 - p).abs() < 0.02, "{counts:?}");
        }
        // A deterministic policy still gives every action at least epsilon / n.
        let sure = [0.0f32, -1e9, -1e9];
        let (a, lp) = sample_categorical(&sure, 0.3, 0.99);
        assert_eq!(a, 2);
        assert!(((lp as f64).exp() - 0.1).abs() < 1e-6, "{lp}");
        assert_eq!(mixture_log_prob(-0.5, 0.0, 3), -0.5);
    }

    #[test]
    fn nan_logits_give_an_action_not_a_panic() {
        let (a, _) = sample_categorical(&[f32::NAN, f32::NAN], 0.0, 0.5);
        assert!(a < 2);
    }

    fn tiles_ac() -> ModelConfig {
        let obs = warpzone_common::batch::ObsShape {
            stack: 2,
            height: 3,
            width: 4,
        };
        ModelConfig::mlp(obs, 5, vec![16], 1.0).into_actor_critic(8)
    }

    #[test]
    fn weights_round_trip_through_the_family_dispatch() {
        let cfg = tiles_ac();
        let p = ActorCriticPolicy::new(&cfg, Device::Cpu).unwrap();
        let tensors = crate::model::snapshot(p.var_store(), "").unwrap();
        let names: Vec<&str> = tensors.iter().map(|t| t.name.as_str()).collect();
        assert!(names.contains(&"head.shared.weight") && names.contains(&"head.value.bias"));
        let bytes = crate::model::encode_weights(&tensors, &cfg, 7).unwrap();
        let loaded = crate::policy_from_safetensors(&bytes, Some(&cfg), Device::Cpu).unwrap();
        assert_eq!(loaded.version(), 7);
        let obs: Vec<u8> = (0..2 * 24).map(|i| (i * 7 % 3) as u8).collect();
        assert_eq!(
            loaded.scores(&obs, 2, true).unwrap(),
            p.evaluate(&obs, 2).unwrap().0
        );
        // Q-policies refuse actor-critic weights, and the other way round.
        let e = QPolicy::from_safetensors(&bytes, None, Device::Cpu).unwrap_err();
        assert!(e.to_string().contains("ActorCritic"), "{e}");
        let q_cfg = ModelConfig::mlp(cfg.obs, 5, vec![16], 1.0);
        let e = ActorCriticPolicy::new(&q_cfg, Device::Cpu).unwrap_err();
        assert!(e.to_string().contains("actor_critic"), "{e}");
    }

    #[test]
    fn a_fresh_policy_is_near_uniform_and_q_configs_keep_their_json() {
        let p = ActorCriticPolicy::new(&tiles_ac(), Device::Cpu).unwrap();
        let obs = vec![1u8; 24];
        let (logits, values) = p.evaluate(&obs, 1).unwrap();
        assert_eq!((logits.len(), values.len()), (5, 1));
        // Gain 0.01 on the policy output: every action starts close to 1/5.
        for lp in log_softmax(&logits) {
            assert!((lp.exp() - 0.2).abs() < 0.02, "{logits:?}");
        }
        let q = ModelConfig::mlp(tiles_ac().obs, 5, vec![16], 1.0);
        assert!(!q.to_json().contains("actor_critic"));
        assert!(tiles_ac().to_json().contains("\"actor_critic\":true"));
        let dueling = ModelConfig {
            head: crate::model::HeadConfig {
                dueling: true,
                ..tiles_ac().head
            },
            ..tiles_ac()
        };
        assert!(
            dueling
                .validate()
                .unwrap_err()
                .to_string()
                .contains("dueling")
        );
    }
}
