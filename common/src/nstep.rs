//! n-step returns: the one definition the replay server (which builds n-step transitions from
//! per-step rewards), the actor (Ape-X initial priorities) and the learner's in-process
//! replay share.
//!
//! For a transition starting at step t, the return sums `gamma^k * r_{t+k}` over the next
//! `m = min(n, steps until the episode ends)` steps; it never crosses an episode end. The
//! bootstrap discount is `gamma^m` unless the episode *terminated* within those steps, when
//! it is 0. Truncation (time limit, stuck cut-off) is not a real end of the MDP, so it still
//! bootstraps from the last observation.

/// How a step left its episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepEnd {
    /// The episode goes on after this step.
    Continue,
    /// The MDP reached a terminal state: no bootstrap.
    Terminated,
    /// The episode was cut off (time limit): bootstrap from the last observation.
    Truncated,
}

impl StepEnd {
    /// From the gym-style pair of flags; termination wins when both are set.
    pub fn from_flags(terminated: bool, truncated: bool) -> Self {
        if terminated {
            StepEnd::Terminated
        } else if truncated {
            StepEnd::Truncated
        } else {
            StepEnd::Continue
        }
    }

    /// Whether the episode is over after this step (terminated or truncated).
    pub fn ends_episode(self) -> bool {
        self != StepEnd::Continue
    }
}

/// An n-step target's ingredients: `target = ret + discount * Q(obs_{t+steps})`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NStep {
    /// Discounted sum of the covered rewards, `sum_k gamma^k * r_{t+k}`.
    pub ret: f64,
    /// Bootstrap factor: `gamma^steps`, or 0 when the episode terminated within the steps.
    pub discount: f64,
    /// How many steps the return covers (`m`); the bootstrap observation is `steps` ahead.
    pub steps: usize,
}

/// The n-step return of the transition starting at `steps[0]`, or `None` while it is not yet
/// determined (fewer than `n` steps known and none of them ends the episode).
///
/// `steps` are consecutive `(reward, end)` pairs of one episode starting at step t; extra
/// steps beyond `n` or beyond an episode end are ignored. `n == 0` is treated as 1.
pub fn n_step_return(steps: &[(f32, StepEnd)], n: usize, gamma: f64) -> Option<NStep> {
    let n = n.max(1);
    let mut ret = 0.0f64;
    let mut scale = 1.0f64;
    for (k, &(reward, end)) in steps.iter().take(n).enumerate() {
        ret += scale * f64::from(reward);
        scale *= gamma;
        match end {
            StepEnd::Terminated => {
                return Some(NStep {
                    ret,
                    discount: 0.0,
                    steps: k + 1,
                });
            }
            StepEnd::Truncated => {
                return Some(NStep {
                    ret,
                    discount: scale,
                    steps: k + 1,
                });
            }
            StepEnd::Continue => {}
        }
    }
    if steps.len() >= n {
        Some(NStep {
            ret,
            discount: scale,
            steps: n,
        })
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use StepEnd::*;

    #[test]
    fn full_window_bootstraps_with_gamma_to_the_n() {
        let s = [
            (1.0, Continue),
            (2.0, Continue),
            (4.0, Continue),
            (8.0, Continue),
        ];
        let r = n_step_return(&s, 3, 0.5).unwrap();
        assert_eq!(r.steps, 3);
        assert!((r.ret - (1.0 + 1.0 + 1.0)).abs() < 1e-12);
        assert!((r.discount - 0.125).abs() < 1e-12);
    }

    #[test]
    fn termination_inside_window_stops_and_does_not_bootstrap() {
        let s = [(1.0, Continue), (2.0, Terminated), (100.0, Continue)];
        let r = n_step_return(&s, 5, 0.9).unwrap();
        assert_eq!(r.steps, 2);
        assert!((r.ret - (1.0 + 0.9 * 2.0)).abs() < 1e-12);
        assert_eq!(r.discount, 0.0);
    }

    #[test]
    fn truncation_inside_window_bootstraps_with_gamma_to_the_k() {
        let s = [(1.0, Continue), (1.0, Truncated)];
        let r = n_step_return(&s, 5, 0.9).unwrap();
        assert_eq!(r.steps, 2);
        assert!((r.discount - 0.81).abs() < 1e-12);
    }

    #[test]
    fn undetermined_until_n_steps_or_an_end() {
        let s = [(1.0, Continue), (1.0, Continue)];
        assert!(n_step_return(&s, 3, 0.9).is_none());
        assert!(n_step_return(&s, 2, 0.9).is_some());
        assert!(n_step_return(&[], 1, 0.9).is_none());
    }

    #[test]
    fn n_zero_behaves_as_one_step() {
        let s = [(3.0, Continue)];
        let r = n_step_return(&s, 0, 0.99).unwrap();
        assert_eq!(r.steps, 1);
        assert!((r.discount - 0.99).abs() < 1e-12);
    }
}
