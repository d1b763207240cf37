//! PPO's loss as a plain tensor function of a forward pass and a minibatch: clipped
//! surrogate, (optionally clipped) value loss and entropy bonus, with the diagnostics
//! TensorBoard shows. No optimizer, no data loading, so a test can check each term.

use tch::{Kind, Reduction, Tensor};
use warpzone_policy::model::PolicyValue;

use crate::config::PpoConfig;

/// One minibatch of steps, on the network's device.
#[derive(Debug)]
pub struct Minibatch {
    /// Actions taken `[b]` (int64).
    pub actions: Tensor,
    /// Log-probabilities of those actions under the policy the update started from `[b]`.
    pub old_log_probs: Tensor,
    /// Values of the update's starting network `[b]` (the centre of the value clip).
    pub old_values: Tensor,
    /// Advantages `[b]`, before any normalisation.
    pub advantages: Tensor,
    /// Value targets `[b]`.
    pub returns: Tensor,
}

/// The loss and its parts (scalars; only `total` carries gradients that matter).
#[derive(Debug)]
pub struct LossTerms {
    /// policy + value_coef * value - entropy_coef * entropy.
    pub total: Tensor,
    /// Clipped surrogate loss (negated objective).
    pub policy: Tensor,
    /// Value loss, 0.5 * mean squared error (of the worse of clipped and unclipped).
    pub value: Tensor,
    /// Mean entropy of the policy.
    pub entropy: Tensor,
    /// Estimate of KL(old || new): mean of (r - 1) - log r.
    pub approx_kl: Tensor,
    /// Fraction of steps whose ratio left [1 - clip, 1 + clip].
    pub clip_fraction: Tensor,
}

/// Log-probabilities `[b]` of `actions` under the epsilon-mixture of the policy whose
/// log-softmax is `log_probs` `[b, n]` (`epsilon` 0: the policy's own); the tensor form of
/// the actors' `warpzone_policy::actor_critic::mixture_log_prob`, so both score one policy.
pub fn taken_log_probs(log_probs: &Tensor, actions: &Tensor, epsilon: f64) -> Tensor {
    let taken = log_probs
        .gather(1, &actions.unsqueeze(1), false)
        .squeeze_dim(1);
    if epsilon <= 0.0 {
        return taken;
    }
    let n = log_probs.size()[1].max(1) as f64;
    (taken.exp() * (1.0 - epsilon) + epsilon / n).log()
}

/// PPO's loss for forward pass `out` on the minibatch `mb`. The ratio is that of the
/// epsilon-mixture policy (`cfg.epsilon`); the entropy bonus stays the policy's own.
pub fn ppo_loss(out: &PolicyValue, mb: &Minibatch, cfg: &PpoConfig) -> LossTerms {
    let log_probs = out.logits.log_softmax(-1, Kind::Float);
    let taken = taken_log_probs(&log_probs, &mb.actions, cfg.epsilon);
    let log_ratio = &taken - &mb.old_log_probs;
    let ratio = log_ratio.exp();

    let adv = if cfg.normalize_advantages && mb.advantages.size()[0] > 1 {
        (&mb.advantages - mb.advantages.mean(Kind::Float)) / (mb.advantages.std(true) + 1e-8)
    } else {
        mb.advantages.shallow_clone()
    };
    let unclipped = &adv * &ratio;
    let clipped = &adv * ratio.clamp(1.0 - cfg.clip, 1.0 + cfg.clip);
    let policy = -unclipped.min_other(&clipped).mean(Kind::Float);

    let value = match cfg.value_clip {
        Some(c) => {
            let v_clipped = &mb.old_values + (&out.value - &mb.old_values).clamp(-c, c);
            let a = (&out.value - &mb.returns).square();
            let b = (v_clipped - &mb.returns).square();
            0.5 * a.max_other(&b).mean(Kind::Float)
        }
        None => 0.5 * out.value.mse_loss(&mb.returns, Reduction::Mean),
    };

    let entropy = -(log_probs.exp() * &log_probs)
        .sum_dim_intlist(-1, false, Kind::Float)
        .mean(Kind::Float);
    let total = &policy + cfg.value_coef * &value - cfg.entropy_coef * &entropy;

    let (approx_kl, clip_fraction) = tch::no_grad(|| {
        let kl = ((&ratio - 1.0) - &log_ratio).mean(Kind::Float);
        let frac = (&ratio - 1.0)
            .abs()
            .gt(cfg.clip)
            .to_kind(Kind::Float)
            .mean(Kind::Float);
        (kl, frac)
    });
    LossTerms {
        total,
        policy,
        value,
        entropy,
        approx_kl,
        clip_fraction,
    }
}

/// 1 - Var(returns - values) / Var(returns): 1 is a perfect critic, 0 no better than a
/// constant, negative worse; NaN-free (0) when the returns do not vary.
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let n = values.len().min(returns.len());
    if n < 2 {
        return 0.0;
    }
    let var = |xs: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = xs.collect();
        let m = v.iter().sum::<f64>() / v.len() as f64;
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64
    };
    let var_r = var(&mut returns[..n].iter().map(|&r| r as f64));
    if var_r == 0.0 {
        return 0.0;
    }
    let var_d = var(&mut (0..n).map(|i| (returns[i] - values[i]) as f64));
    1.0 - var_d / var_r
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(v: &[f32]) -> Tensor {
        Tensor::from_slice(v)
    }

    fn cfg() -> PpoConfig {
        PpoConfig {
            value_clip: Some(0.1),
            normalize_advantages: false,
            entropy_coef: 0.0,
            value_coef: 1.0,
            ..PpoConfig::default()
        }
    }

    #[test]
    fn the_surrogate_clips_in_the_direction_of_the_advantage_only() {
        // Two actions; the new policy puts 0.9 on action 0, the old one put 0.5.
        let logits = t(&[0.9f32.ln(), 0.1f32.ln(), 0.9f32.ln(), 0.1f32.ln()]).view([2, 2]);
        let out = PolicyValue {
            logits,
            value: t(&[0.0, 0.0]),
        };
        let mb = Minibatch {
            actions: Tensor::from_slice(&[0i64, 0]),
            old_log_probs: t(&[0.5f32.ln(), 0.5f32.ln()]),
            old_values: t(&[0.0, 0.0]),
            advantages: t(&[1.0, -1.0]),
            returns: t(&[0.0, 0.0]),
        };
        let terms = ppo_loss(&out, &mb, &cfg());
        // ratio 1.8: positive advantage clipped to 1.1, negative one kept at 1.8.
        // advantages +1 and -1: -(1.1 * 1 + 1.8 * -1) / 2
        let want = -(1.1 - 1.8) / 2.0;
        let got = terms.policy.double_value(&[]);
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
        assert_eq!(terms.clip_fraction.double_value(&[]), 1.0);
        let kl = (1.8 - 1.0) - 1.8f64.ln();
        assert!((terms.approx_kl.double_value(&[]) - kl).abs() < 1e-5);
    }

    #[test]
    fn the_mixture_ratio_uses_the_mixture_probabilities() {
        // pi(0) goes 0.5 -> 0.9 over two actions; at epsilon 0.2 the mixture goes
        // 0.5 -> 0.82, a ratio of 1.64 instead of 1.8.
        let logits = t(&[0.9f32.ln(), 0.1f32.ln()]).view([1, 2]);
        let out = PolicyValue {
            logits,
            value: t(&[0.0]),
        };
        let mb = Minibatch {
            actions: Tensor::from_slice(&[0i64]),
            old_log_probs: t(&[0.5f32.ln()]),
            old_values: t(&[0.0]),
            advantages: t(&[-1.0]),
            returns: t(&[0.0]),
        };
        let mixed = PpoConfig {
            epsilon: 0.2,
            ..cfg()
        };
        // A negative advantage keeps the unclipped ratio: the loss is the ratio itself.
        let got = ppo_loss(&out, &mb, &mixed).policy.double_value(&[]);
        assert!((got - 1.64).abs() < 1e-5, "{got}");
        let plain = ppo_loss(&out, &mb, &cfg()).policy.double_value(&[]);
        assert!((plain - 1.8).abs() < 1e-5, "{plain}");
    }

    #[test]
    fn the_value_loss_takes_the_worse_of_clipped_and_unclipped() {
        let out = PolicyValue {
            logits: Tensor::zeros([1, 2], (Kind::Float, tch::Device::Cpu)),
            value: t(&[1.0]),
        };
        let mb = Minibatch {
            actions: Tensor::from_slice(&[0i64]),
            old_log_probs: t(&[0.5f32.ln()]),
            old_values: t(&[0.0]),
            advantages: t(&[0.0]),
            returns: t(&[1.0]),
        };
        // Unclipped error 0; the clipped value 0.1 misses by 0.9: the loss keeps 0.9.
        let v = ppo_loss(&out, &mb, &cfg()).value.double_value(&[]);
        assert!((v - 0.5 * 0.81).abs() < 1e-5, "{v}");
        let unclipped = PpoConfig {
            value_clip: None,
            ..cfg()
        };
        assert!(
            ppo_loss(&out, &mb, &unclipped)
                .value
                .double_value(&[])
                .abs()
                < 1e-9
        );
    }

    #[test]
    fn entropy_of_a_uniform_policy_is_log_n() {
        let out = PolicyValue {
            logits: Tensor::zeros([3, 4], (Kind::Float, tch::Device::Cpu)),
            value: t(&[0.0, 0.0, 0.0]),
        };
        let mb = Minibatch {
            actions: Tensor::from_slice(&[0i64, 1, 2]),
            old_log_probs: t(&[0.25f32.ln(); 3]),
            old_values: t(&[0.0; 3]),
            advantages: t(&[1.0, 2.0, 3.0]),
            returns: t(&[0.0; 3]),
        };
        let e = ppo_loss(&out, &mb, &cfg()).entropy.double_value(&[]);
        assert!((e - 4f64.ln()).abs() < 1e-6);
    }

    #[test]
    fn explained_variance_is_one_for_a_perfect_critic_and_zero_for_a_constant() {
        let r = [1.0, 2.0, 3.0, 4.0];
        assert!((explained_variance(&r, &r) - 1.0).abs() < 1e-12);
        assert!(explained_variance(&[2.5; 4], &r).abs() < 1e-12);
        assert_eq!(explained_variance(&[0.0; 3], &[1.0; 3]), 0.0);
    }
}
