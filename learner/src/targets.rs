//! The learning math as plain functions on tensors: bootstrap targets, the C51
//! projection and the losses with importance weights. No model, no state: each is
//! testable with hand-computed numbers.
//!
//! Conventions (see `warpzone_common::batch`): `returns` are n-step discounted returns
//! and `discounts` already hold gamma^k, 0 where the episode terminated, so every target
//! is `returns + discounts * bootstrap` whatever n was.

use tch::{Kind, Tensor};

use crate::config::LossKind;
use warpzone_policy::model::C51Config;

/// DQN target: r + d * max_a Q_target(s', a).
pub fn greedy_target(next_q_target: &Tensor, returns: &Tensor, discounts: &Tensor) -> Tensor {
    let (best, _) = next_q_target.max_dim(1, false);
    returns + discounts * best
}

/// Double-Q target: the online net picks a* = argmax Q_online(s', .), the target net
/// scores it: r + d * Q_target(s', a*).
pub fn double_q_target(
    next_q_online: &Tensor,
    next_q_target: &Tensor,
    returns: &Tensor,
    discounts: &Tensor,
) -> Tensor {
    let a_star = next_q_online.argmax(1, true);
    let q = next_q_target.gather(1, &a_star, false).squeeze_dim(1);
    returns + discounts * q
}

/// Target for an agent that will act epsilon-greedily: the online net (or, for plain DQN,
/// the target net itself) picks a* = argmax Q(s', .), and the next state is worth
/// (1 - epsilon) Q_target(s', a*) + epsilon mean_a Q_target(s', a). With epsilon 0 it is the
/// double-Q (or greedy) target. Q-learning values the greedy continuation, so a jump that
/// one random action in twenty ruins looks as good as a safe one; scored with the noise it
/// will be played with, the safer one wins (expected SARSA of the evaluation policy).
pub fn epsilon_greedy_target(
    next_q_select: &Tensor,
    next_q_target: &Tensor,
    returns: &Tensor,
    discounts: &Tensor,
    epsilon: f64,
) -> Tensor {
    let a_star = next_q_select.argmax(1, true);
    let greedy = next_q_target.gather(1, &a_star, false).squeeze_dim(1);
    let mean = next_q_target.mean_dim(1, false, next_q_target.kind());
    let v = greedy * (1.0 - epsilon) + mean * epsilon;
    returns + discounts * v
}

/// Projects the distribution `r + d * z` (probabilities `next_probs` `[B, atoms]` on the
/// support of `c51`) back onto the support (Bellemare et al. 2017, algorithm 1).
pub fn c51_project(
    next_probs: &Tensor,
    returns: &Tensor,
    discounts: &Tensor,
    c51: &C51Config,
) -> Tensor {
    let device = next_probs.device();
    let n = c51.atoms as i64;
    let dz = (c51.v_max - c51.v_min) as f64 / (n - 1) as f64;
    let z = c51.support(device).unsqueeze(0);
    let tz = (returns.unsqueeze(1) + discounts.unsqueeze(1) * z)
        .clamp(c51.v_min as f64, c51.v_max as f64);
    let b = (tz - c51.v_min as f64) / dz;
    let mut l = b.floor();
    let mut u = b.ceil();
    // When b lands exactly on an atom, l == u and both weights (u - b), (b - l) vanish;
    // move one bound so the mass goes to that atom instead of disappearing.
    let same = l.eq_tensor(&u);
    l = &l - same.logical_and(&u.gt(0.0)).to_kind(Kind::Float);
    let same = l.eq_tensor(&u);
    u = &u + same.logical_and(&l.lt((n - 1) as f64)).to_kind(Kind::Float);
    let mut m = Tensor::zeros_like(next_probs);
    let lower = next_probs * (&u - &b);
    let upper = next_probs * (&b - &l);
    let _ = m.scatter_add_(1, &l.to_kind(Kind::Int64), &lower);
    let _ = m.scatter_add_(1, &u.to_kind(Kind::Int64), &upper);
    m
}

/// A loss and the per-transition priorities it implies.
#[derive(Debug)]
pub struct LossOut {
    /// Scalar loss: mean over the batch of IS weight x per-transition loss.
    pub loss: Tensor,
    /// `[B]` detached priorities: |TD error|, or the C51 KL divergence.
    pub priorities: Tensor,
}

/// TD loss on Q(s, a) against a (detached) target, weighted by importance weights.
pub fn td_loss(q_sa: &Tensor, target: &Tensor, weights: &Tensor, kind: LossKind) -> LossOut {
    let td = target.detach() - q_sa;
    let abs = td.abs();
    let per = match kind {
        LossKind::Huber => {
            // Branch-free Huber (delta 1): quadratic inside, linear outside.
            let quad = abs.clamp_max(1.0);
            &quad * &quad * 0.5 + (&abs - &quad)
        }
        LossKind::Mse => &td * &td * 0.5,
    };
    LossOut {
        loss: (weights * per).mean(Kind::Float),
        priorities: abs.detach(),
    }
}

/// C51 loss: cross-entropy of the projected target `m` `[B, atoms]` under the online
/// log-probabilities of the taken actions; priorities are KL(m || p), which has the same
/// gradient and is 0 for a perfect prediction.
pub fn c51_loss(log_p_sa: &Tensor, target_probs: &Tensor, weights: &Tensor) -> LossOut {
    let m = target_probs.detach();
    let ce = -(&m * log_p_sa).sum_dim_intlist(-1, false, Kind::Float);
    let neg_entropy = (&m * m.clamp_min(1e-12).log()).sum_dim_intlist(-1, false, Kind::Float);
    let kl = (&ce + neg_entropy).detach().clamp_min(0.0);
    LossOut {
        loss: (weights * ce).mean(Kind::Float),
        priorities: kl,
    }
}
