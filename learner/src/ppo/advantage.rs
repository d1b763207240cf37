//! Advantages and value targets of one rollout segment, corrected for policy lag.
//!
//! Actors act with weights a few versions behind the learner. The correction is V-trace
//! (Espeholt et al. 2018) with `lambda` folded into its trace coefficients, as IMPALA's
//! paper allows: with `rho_t = min(rho_bar, pi/mu)` and `c_t = lambda * min(c_bar, pi/mu)`,
//!
//! ```text
//! delta_t = rho_t (r_t + gamma V(x_{t+1}) - V(x_t))
//! vs_t - V(x_t) = delta_t + gamma c_t (vs_{t+1} - V(x_{t+1}))
//! ```
//!
//! The advantage is `vs_t - V(x_t)` and the value target `vs_t`. On-policy (`pi = mu`, both
//! clips at least 1) this is exactly GAE(lambda) and its lambda-return, which a test checks.
//!
//! Episode ends inside a segment cut the recursion. A terminated step bootstraps from 0; a
//! truncated one (time limit) from the value of the observation it was cut at, which the
//! actor sends, because the state was not terminal and its return did not end there.

/// Why a segment's advantages cannot be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AdvantageError {
    /// The per-step arrays have different lengths.
    #[error(
        "segment arrays disagree: {rewards} rewards, {values} values, {terminated} terminated, {truncated} truncated, {truncation_values} truncation values, {log_rhos} log-ratios; every array needs one entry per step"
    )]
    Lengths {
        /// Rewards given.
        rewards: usize,
        /// Values given.
        values: usize,
        /// Terminated flags given.
        terminated: usize,
        /// Truncated flags given.
        truncated: usize,
        /// Truncation values given.
        truncation_values: usize,
        /// Log importance ratios given.
        log_rhos: usize,
    },
}

/// One segment's per-step data for [`advantages`].
#[derive(Debug, Clone, Copy)]
pub struct SegmentView<'a> {
    /// Reward of each step.
    pub rewards: &'a [f32],
    /// The learner's value of each step's observation.
    pub values: &'a [f32],
    /// The value of the observation after the last step (0 is fine if it ended the episode).
    pub bootstrap_value: f32,
    /// The step ended the episode in a terminal state.
    pub terminated: &'a [bool],
    /// The step hit the time limit (and was not terminal).
    pub truncated: &'a [bool],
    /// Where `truncated`: the value of the observation the episode was cut at.
    pub truncation_values: &'a [f32],
    /// log(pi(a_t|x_t) / mu(a_t|x_t)): the learner's policy against the actor's.
    pub log_rhos: &'a [f32],
}

/// Discounting and trace settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceParams {
    /// Discount factor.
    pub gamma: f32,
    /// GAE's lambda.
    pub lambda: f32,
    /// Clip of the importance weight in the TD errors (V-trace's rho bar).
    pub rho_bar: f32,
    /// Clip of the importance weight in the traces (V-trace's c bar).
    pub c_bar: f32,
}

/// Advantages and value targets (`vs`) of a segment, each one per step.
pub fn advantages(
    seg: &SegmentView<'_>,
    p: TraceParams,
) -> Result<(Vec<f32>, Vec<f32>), AdvantageError> {
    let n = seg.rewards.len();
    let lens = [
        seg.values.len(),
        seg.terminated.len(),
        seg.truncated.len(),
        seg.truncation_values.len(),
        seg.log_rhos.len(),
    ];
    if lens.iter().any(|&l| l != n) {
        return Err(AdvantageError::Lengths {
            rewards: n,
            values: lens[0],
            terminated: lens[1],
            truncated: lens[2],
            truncation_values: lens[3],
            log_rhos: lens[4],
        });
    }
    let mut adv = vec![0f32; n];
    // vs_{t+1} - V(x_{t+1}) of the step after t, 0 past the segment or an episode end.
    let mut next_acc = 0f32;
    for t in (0..n).rev() {
        let ratio = seg.log_rhos[t].exp();
        let rho = ratio.min(p.rho_bar);
        let c = p.lambda * ratio.min(p.c_bar);
        let (next_value, cut) = if seg.terminated[t] {
            (0.0, true)
        } else if seg.truncated[t] {
            (seg.truncation_values[t], true)
        } else if t + 1 == n {
            (seg.bootstrap_value, true)
        } else {
            (seg.values[t + 1], false)
        };
        let delta = rho * (seg.rewards[t] + p.gamma * next_value - seg.values[t]);
        let carried = if cut { 0.0 } else { p.gamma * c * next_acc };
        adv[t] = delta + carried;
        next_acc = adv[t];
    }
    let targets = adv.iter().zip(seg.values).map(|(a, v)| a + v).collect();
    Ok((adv, targets))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn on_policy() -> TraceParams {
        TraceParams {
            gamma: 0.9,
            lambda: 0.8,
            rho_bar: 1.0,
            c_bar: 1.0,
        }
    }

    /// Textbook GAE over one segment, written the other way round (forward sums), so the
    /// two implementations share nothing but the definition.
    fn gae_forward(
        r: &[f32],
        v: &[f32],
        next_v: &[f32],
        end: &[bool],
        gamma: f32,
        lambda: f32,
    ) -> Vec<f32> {
        let n = r.len();
        (0..n)
            .map(|t| {
                let mut sum = 0.0;
                let mut w = 1.0;
                for k in t..n {
                    let delta = r[k] + gamma * next_v[k] - v[k];
                    sum += w * delta;
                    if end[k] {
                        break;
                    }
                    w *= gamma * lambda;
                }
                sum
            })
            .collect()
    }

    #[test]
    fn on_policy_it_is_gae_lambda_with_the_right_bootstraps() {
        let r = [1.0, 0.0, 2.0, -1.0, 0.5, 3.0];
        let v = [0.5, 0.2, 1.0, 0.3, -0.4, 0.9];
        let term = [false, true, false, false, false, false];
        let trunc = [false, false, false, true, false, false];
        let tv = [0.0, 0.0, 0.0, 7.0, 0.0, 0.0];
        let boot = 2.5;
        let seg = SegmentView {
            rewards: &r,
            values: &v,
            bootstrap_value: boot,
            terminated: &term,
            truncated: &trunc,
            truncation_values: &tv,
            log_rhos: &[0.0; 6],
        };
        let (adv, targets) = advantages(&seg, on_policy()).unwrap();
        // next-state values: V(x_{t+1}), 0 after termination, the cut-off state's value
        // after truncation, the bootstrap at the segment end.
        let next_v = [0.2, 0.0, 0.3, 7.0, 0.9, boot];
        let end = [false, true, false, true, false, true];
        let want = gae_forward(&r, &v, &next_v, &end, 0.9, 0.8);
        for t in 0..6 {
            assert!(
                (adv[t] - want[t]).abs() < 1e-5,
                "t {t}: {adv:?} vs {want:?}"
            );
            assert!((targets[t] - (want[t] + v[t])).abs() < 1e-5);
        }
        // Truncation bootstraps, termination does not.
        assert!((adv[3] - (-1.0 + 0.9 * 7.0 - 0.3)).abs() < 1e-5);
        assert!((adv[1] - (0.0 - 0.2)).abs() < 1e-5);
    }

    #[test]
    fn stale_actions_are_down_weighted_and_clipped() {
        let r = [1.0, 1.0];
        let v = [0.0, 0.0];
        let base = SegmentView {
            rewards: &r,
            values: &v,
            bootstrap_value: 0.0,
            terminated: &[false, false],
            truncated: &[false, false],
            truncation_values: &[0.0, 0.0],
            log_rhos: &[0.0, 0.0],
        };
        let p = on_policy();
        let (on, _) = advantages(&base, p).unwrap();
        // The learner's policy now gives the last action a quarter of the actor's
        // probability: its TD error counts a quarter; the first step's trace (its own
        // ratio, 1) carries that on.
        let rhos = [0.0, 0.25f32.ln()];
        let (off, _) = advantages(
            &SegmentView {
                log_rhos: &rhos,
                ..base
            },
            p,
        )
        .unwrap();
        assert!((off[1] - 0.25 * on[1]).abs() < 1e-6, "{off:?} {on:?}");
        assert!((off[0] - (1.0 + 0.9 * 0.8 * off[1])).abs() < 1e-6);
        // A stale first action scales its own TD error and its trace to what follows.
        let rhos = [0.25f32.ln(), 0.0];
        let (first, _) = advantages(
            &SegmentView {
                log_rhos: &rhos,
                ..base
            },
            p,
        )
        .unwrap();
        assert!((first[1] - on[1]).abs() < 1e-6);
        assert!((first[0] - (0.25 * 1.0 + 0.9 * (0.8 * 0.25) * on[1])).abs() < 1e-6);
        // A ratio above the clips counts as the clip.
        let rhos = [0.0, 10f32.ln()];
        let (big, _) = advantages(
            &SegmentView {
                log_rhos: &rhos,
                ..base
            },
            p,
        )
        .unwrap();
        assert!((big[1] - on[1]).abs() < 1e-6);
    }

    #[test]
    fn mismatched_lengths_are_refused_with_the_counts() {
        let seg = SegmentView {
            rewards: &[1.0, 2.0],
            values: &[0.0],
            bootstrap_value: 0.0,
            terminated: &[false, false],
            truncated: &[false, false],
            truncation_values: &[0.0, 0.0],
            log_rhos: &[0.0, 0.0],
        };
        let e = advantages(&seg, on_policy()).unwrap_err();
        assert!(e.to_string().contains("1 values"), "{e}");
    }
}
