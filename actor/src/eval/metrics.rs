//! The evaluator's Prometheus metrics (`warpzone_evaluator_*`): evaluations done and what
//! the last one found.

use std::time::Duration;

use warpzone_telemetry::metrics::{Counter, FloatGauge, Histogram, IntGauge, Registry};

use super::report::EvalReport;

/// What the evaluator counts; [`EvalMetrics::registry`] exposes every field.
#[derive(Debug, Clone)]
pub struct EvalMetrics {
    /// Evaluations finished (each one report).
    pub evaluations: Counter,
    /// Episodes of the evaluated policy played, over all evaluations.
    pub episodes: Counter,
    /// Weights version of the last evaluation (0 for the random policy).
    pub weights_version: IntGauge,
    /// Mean furthest x of the last evaluation's episodes.
    pub max_x_mean: FloatGauge,
    /// Share of the last evaluation's episodes that reached the flag, in [0, 1].
    pub flag_rate: FloatGauge,
    /// Mean return of the last evaluation's episodes.
    pub reward_mean: FloatGauge,
    /// Wall time of one evaluation: its episodes, the baseline's and the report's files.
    pub evaluation_seconds: Histogram,
}

impl Default for EvalMetrics {
    fn default() -> Self {
        EvalMetrics {
            evaluations: Counter::default(),
            episodes: Counter::default(),
            weights_version: IntGauge::default(),
            max_x_mean: FloatGauge::default(),
            flag_rate: FloatGauge::default(),
            reward_mean: FloatGauge::default(),
            evaluation_seconds: warpzone_telemetry::metrics::duration_histogram(),
        }
    }
}

impl EvalMetrics {
    /// A registry of every field, exposed as `warpzone_evaluator_<name>`.
    pub fn registry(&self) -> Registry {
        let mut r = warpzone_telemetry::metrics::registry("evaluator");
        // Help texts without a final full stop: the registry appends one.
        r.register(
            "evaluations",
            "Evaluations finished",
            self.evaluations.clone(),
        );
        r.register(
            "episodes",
            "Episodes of the evaluated policy played",
            self.episodes.clone(),
        );
        r.register(
            "weights_version",
            "Weights version of the last evaluation",
            self.weights_version.clone(),
        );
        r.register(
            "max_x_mean",
            "Mean furthest x of the last evaluation's episodes",
            self.max_x_mean.clone(),
        );
        r.register(
            "flag_rate",
            "Share of the last evaluation's episodes that reached the flag",
            self.flag_rate.clone(),
        );
        r.register(
            "reward_mean",
            "Mean return of the last evaluation's episodes",
            self.reward_mean.clone(),
        );
        r.register(
            "evaluation_seconds",
            "Wall time of one evaluation, report included",
            self.evaluation_seconds.clone(),
        );
        r
    }

    /// Records one finished evaluation that took `took`.
    pub(super) fn record(&self, r: &EvalReport, took: Duration) {
        self.evaluations.inc();
        self.episodes.inc_by(r.episodes as u64);
        self.weights_version.set(r.version.unwrap_or(0));
        self.max_x_mean.set(r.max_x.mean);
        self.flag_rate.set(r.win_rate);
        self.reward_mean.set(r.reward.mean);
        self.evaluation_seconds.observe(took.as_secs_f64());
    }
}
