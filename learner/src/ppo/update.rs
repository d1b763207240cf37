//! [`PpoLearner`]: one PPO update over a batch of rollout segments, as named steps:
//! drop stale segments, evaluate them with the current network, compute lag-corrected
//! advantages, then optimise the clipped objective for a few epochs of shuffled minibatches.

use tch::{Device, Kind, Tensor, nn};
use warpzone_common::rng::Rng;
use warpzone_policy::model::{
    ActorCritic, HostTensor, INIT_LOCK, ModelConfig, encode_weights, load_into, snapshot,
    tensor_to_host,
};

use super::advantage::{SegmentView, TraceParams, advantages};
use super::loss::{Minibatch, explained_variance, ppo_loss, taken_log_probs};
use super::{PpoError, Segment};
use crate::config::OptimizerConfig;
use crate::config::PpoConfig;
use crate::optim::Adam;

/// Observations evaluated per forward pass when scoring a whole update's steps.
const EVAL_CHUNK: usize = 1024;

/// What one update did, for logs and TensorBoard.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PpoStats {
    /// Steps learned from.
    pub steps: usize,
    /// Segments dropped for being more than `max_lag` versions old.
    pub stale_segments: usize,
    /// Mean policy (surrogate) loss over the minibatches.
    pub policy_loss: f64,
    /// Mean value loss.
    pub value_loss: f64,
    /// Mean policy entropy.
    pub entropy: f64,
    /// Mean approximate KL between the update's start and each minibatch's policy.
    pub approx_kl: f64,
    /// Mean fraction of clipped ratios.
    pub clip_fraction: f64,
    /// Explained variance of the starting values against the targets.
    pub explained_variance: f64,
    /// Mean versions the learned segments' policies were behind.
    pub policy_lag: f64,
    /// Gradient steps taken.
    pub gradient_steps: u64,
    /// The newest version among segments stamped with a version this learner has not
    /// published: acted by an earlier run of the learner, after its last checkpoint. They
    /// are dropped as stale, and the caller publishes past this version so that actors,
    /// which only take newer versions, follow again.
    pub ahead_of: Option<u64>,
}

/// A PPO learner: the actor-critic, its Adam state and the update loop.
#[derive(Debug)]
pub struct PpoLearner {
    vs: nn::VarStore,
    net: ActorCritic,
    adam: Adam,
    optim: OptimizerConfig,
    cfg: PpoConfig,
    rng: Rng,
}

/// Every step of an update's segments, flattened and evaluated at the update's start.
struct Evaluated {
    obs: Tensor,
    actions: Tensor,
    old_log_probs: Tensor,
    old_values: Tensor,
    advantages: Tensor,
    returns: Tensor,
    explained_variance: f64,
}

impl PpoLearner {
    /// A fresh actor-critic for `model` (which must have an actor-critic head), seeded by
    /// `seed` (initialisation and minibatch shuffling).
    pub fn new(
        model: &ModelConfig,
        cfg: PpoConfig,
        optim: &OptimizerConfig,
        seed: u64,
        device: Device,
    ) -> Result<Self, PpoError> {
        cfg.validate().map_err(PpoError::Config)?;
        let vs = nn::VarStore::new(device);
        let net = {
            let _guard = INIT_LOCK.lock().unwrap_or_else(|p| p.into_inner());
            tch::manual_seed(seed as i64);
            ActorCritic::new(&vs.root(), model)?
        };
        let adam = Adam::new(&vs, optim);
        Ok(Self {
            vs,
            net,
            adam,
            optim: optim.clone(),
            cfg,
            rng: Rng::new(seed ^ 0x9E37_79B9_7F4A_7C15),
        })
    }

    /// The network's parameters.
    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }

    /// The network's shape.
    pub fn model(&self) -> &ModelConfig {
        self.net.config()
    }

    /// The PPO settings.
    pub fn config(&self) -> &PpoConfig {
        &self.cfg
    }

    /// Gradient steps taken so far.
    pub fn gradient_steps(&self) -> u64 {
        self.adam.step_count()
    }

    /// Network (`online.`) and Adam moment tensors, host copies, for a checkpoint.
    pub fn checkpoint_tensors(&self) -> Result<Vec<HostTensor>, PpoError> {
        let mut out = snapshot(&self.vs, "online.")?;
        for (name, t) in self.adam.state() {
            out.push(tensor_to_host(&name, t)?);
        }
        Ok(out)
    }

    /// The minibatch shuffler's state, for a checkpoint.
    pub fn rng_state(&self) -> u64 {
        self.rng.0
    }

    /// Restores what [`PpoLearner::checkpoint_tensors`] captured, plus Adam's step count
    /// and the shuffler's state; afterwards updates continue bit for bit on CPU.
    pub fn restore(
        &mut self,
        st: &safetensors::SafeTensors<'_>,
        adam_steps: u64,
        rng_state: u64,
    ) -> Result<(), PpoError> {
        load_into(&self.vs, st, "online.", false)?;
        self.adam.restore(adam_steps, st)?;
        self.rng = Rng(rng_state);
        Ok(())
    }

    /// The current weights as exported safetensors, stamped `version`.
    pub fn weights(&self, version: u64) -> Result<Vec<u8>, PpoError> {
        Ok(encode_weights(
            &snapshot(&self.vs, "")?,
            self.net.config(),
            version,
        )?)
    }

    /// One update on `segments` for weights now at `version`: segments more than
    /// `max_lag` versions behind are dropped (and counted); a batch with none left takes
    /// no gradient step.
    pub fn update(&mut self, segments: &[Segment], version: u64) -> Result<PpoStats, PpoError> {
        let (fresh, stale, ahead_of) = self.drop_stale(segments, version)?;
        let mut stats = PpoStats {
            stale_segments: stale,
            ahead_of,
            ..PpoStats::default()
        };
        if fresh.is_empty() {
            return Ok(stats);
        }
        stats.policy_lag = fresh
            .iter()
            .map(|s| version.saturating_sub(s.policy_version) as f64)
            .sum::<f64>()
            / fresh.len() as f64;
        let data = self.evaluate(&fresh)?;
        stats.steps = data.actions.size()[0] as usize;
        stats.explained_variance = data.explained_variance;
        self.optimise(&data, &mut stats)?;
        Ok(stats)
    }

    fn drop_stale<'a>(
        &self,
        segments: &'a [Segment],
        version: u64,
    ) -> Result<(Vec<&'a Segment>, usize, Option<u64>), PpoError> {
        let (obs_len, n_actions) = (self.net.config().obs.len(), self.net.config().num_actions);
        let mut fresh = Vec::with_capacity(segments.len());
        let mut ahead_of = None;
        for s in segments {
            s.validate(obs_len, n_actions)?;
            if s.policy_version > version {
                ahead_of = ahead_of.max(Some(s.policy_version));
            } else if version - s.policy_version <= self.cfg.max_lag {
                fresh.push(s);
            }
        }
        let stale = segments.len() - fresh.len();
        Ok((fresh, stale, ahead_of))
    }

    /// Scores every step (and each segment's bootstrap observation) with the network as
    /// it is before this update, then computes advantages and targets per segment.
    fn evaluate(&self, segments: &[&Segment]) -> Result<Evaluated, PpoError> {
        let shape = self.net.config().obs;
        let obs_len = shape.len();
        let device = self.vs.device();
        let steps: usize = segments.iter().map(|s| s.len()).sum();
        let mut step_obs = Vec::with_capacity(steps * obs_len);
        let mut boot_obs = Vec::with_capacity(segments.len() * obs_len);
        for s in segments {
            step_obs.extend_from_slice(&s.obs[..s.len() * obs_len]);
            boot_obs.extend_from_slice(&s.obs[s.len() * obs_len..]);
        }
        let dims = |n: usize| {
            [
                n as i64,
                shape.stack as i64,
                shape.height as i64,
                shape.width as i64,
            ]
        };
        let obs = Tensor::f_from_slice(&step_obs)?
            .f_view(dims(steps))?
            .f_to_device(device)?;
        let boot = Tensor::f_from_slice(&boot_obs)?
            .f_view(dims(segments.len()))?
            .f_to_device(device)?;
        let actions: Vec<i64> = segments
            .iter()
            .flat_map(|s| s.actions.iter().map(|&a| a as i64))
            .collect();
        let actions = Tensor::from_slice(&actions).to_device(device);

        let (log_probs, values) = tch::no_grad(|| -> Result<(Tensor, Tensor), PpoError> {
            let mut lps = Vec::new();
            let mut vals = Vec::new();
            for start in (0..steps).step_by(EVAL_CHUNK) {
                let len = EVAL_CHUNK.min(steps - start) as i64;
                let out = self.net.forward(&obs.f_narrow(0, start as i64, len)?);
                lps.push(taken_log_probs(
                    &out.logits.log_softmax(-1, Kind::Float),
                    &actions.narrow(0, start as i64, len),
                    self.cfg.epsilon,
                ));
                vals.push(out.value);
            }
            Ok((Tensor::f_cat(&lps, 0)?, Tensor::f_cat(&vals, 0)?))
        })?;
        let boot_values = tch::no_grad(|| self.net.forward(&boot).value);
        let host = |t: &Tensor| -> Result<Vec<f32>, PpoError> {
            Ok(Vec::<f32>::try_from(
                &t.f_to_device(Device::Cpu)?.f_contiguous()?,
            )?)
        };
        let (lp_h, v_h, boot_h) = (host(&log_probs)?, host(&values)?, host(&boot_values)?);

        let params = TraceParams {
            gamma: self.cfg.gamma,
            lambda: self.cfg.lambda,
            rho_bar: self.cfg.rho_bar,
            c_bar: self.cfg.c_bar,
        };
        let mut adv = Vec::with_capacity(steps);
        let mut ret = Vec::with_capacity(steps);
        let mut at = 0;
        for (i, s) in segments.iter().enumerate() {
            let n = s.len();
            let log_rhos: Vec<f32> = lp_h[at..at + n]
                .iter()
                .zip(&s.log_probs)
                .map(|(pi, mu)| pi - mu)
                .collect();
            let rewards: Vec<f32> = s
                .rewards
                .iter()
                .map(|r| r * self.cfg.reward_scale)
                .collect();
            let (a, r) = advantages(
                &SegmentView {
                    rewards: &rewards,
                    values: &v_h[at..at + n],
                    bootstrap_value: boot_h[i],
                    terminated: &s.terminated,
                    truncated: &s.truncated,
                    truncation_values: &s.truncation_values,
                    log_rhos: &log_rhos,
                },
                params,
            )?;
            adv.extend(a);
            ret.extend(r);
            at += n;
        }
        Ok(Evaluated {
            explained_variance: explained_variance(&v_h, &ret),
            obs,
            actions,
            old_log_probs: log_probs,
            old_values: values,
            advantages: Tensor::from_slice(&adv).to_device(device),
            returns: Tensor::from_slice(&ret).to_device(device),
        })
    }

    /// `epochs` passes of shuffled minibatches over the evaluated steps.
    fn optimise(&mut self, d: &Evaluated, stats: &mut PpoStats) -> Result<(), PpoError> {
        let n = d.actions.size()[0] as usize;
        let mb = self.cfg.minibatch_size.min(n);
        let mut sums = [0f64; 5];
        let mut count = 0u64;
        for _ in 0..self.cfg.epochs {
            let order = self.permutation(n);
            for chunk in order.chunks(mb) {
                let idx = Tensor::from_slice(chunk).to_device(self.vs.device());
                let batch = Minibatch {
                    actions: d.actions.index_select(0, &idx),
                    old_log_probs: d.old_log_probs.index_select(0, &idx),
                    old_values: d.old_values.index_select(0, &idx),
                    advantages: d.advantages.index_select(0, &idx),
                    returns: d.returns.index_select(0, &idx),
                };
                let out = self.net.forward(&d.obs.index_select(0, &idx));
                let terms = ppo_loss(&out, &batch, &self.cfg);
                let mut grads = self.adam.gradients(&terms.total)?;
                if let Some(max) = self.optim.grad_clip {
                    let _ = self.adam.clip_grad_norm(&mut grads, max)?;
                }
                self.adam.step(&grads)?;
                for (s, t) in sums.iter_mut().zip([
                    &terms.policy,
                    &terms.value,
                    &terms.entropy,
                    &terms.approx_kl,
                    &terms.clip_fraction,
                ]) {
                    *s += t.f_double_value(&[])?;
                }
                count += 1;
            }
        }
        let c = count.max(1) as f64;
        stats.policy_loss = sums[0] / c;
        stats.value_loss = sums[1] / c;
        stats.entropy = sums[2] / c;
        stats.approx_kl = sums[3] / c;
        stats.clip_fraction = sums[4] / c;
        stats.gradient_steps = count;
        Ok(())
    }

    /// A Fisher-Yates shuffle of 0..n from the learner's own generator (reproducible from
    /// the seed, untouched by other threads).
    fn permutation(&mut self, n: usize) -> Vec<i64> {
        let mut v: Vec<i64> = (0..n as i64).collect();
        for i in (1..n).rev() {
            let j = self.rng.below(i + 1);
            v.swap(i, j);
        }
        v
    }
}
