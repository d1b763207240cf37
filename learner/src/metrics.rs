//! The learner's Prometheus metrics: what its threads count and the text they render.

use warpzone_telemetry::prometheus::{Counter, Gauge};

/// Learner metrics shared by its threads; rendered in Prometheus text format.
#[derive(Debug, Default)]
pub struct Metrics {
    /// Gradient updates done, including those restored from a checkpoint.
    pub updates: Counter,
    /// Transitions sampled from replay and trained on.
    pub samples: Counter,
    /// Batches refused as malformed (see [`crate::trainer::BatchError`]).
    pub bad_batches: Counter,
    /// Priority updates dropped because the sender's queue was full.
    pub priority_updates_dropped: Counter,
    /// Training episodes reported by actors (evaluation episodes not counted).
    pub episodes: Counter,
    /// Agent steps of those episodes: the x axis of the learner's TensorBoard scalars.
    pub agent_steps: Counter,
    /// PPO segments dropped for being too many versions old, or acted with a version this
    /// learner never published (counting those before a resume).
    pub stale_segments: Counter,
    /// Microseconds the training thread spent waiting for a batch (0 when replay keeps
    /// up); rendered in seconds.
    pub batch_wait_us: Counter,
    /// Loss of the last logged update.
    pub loss: Gauge,
    /// Mean online Q-value of the last logged batch.
    pub mean_q: Gauge,
    /// Mean priority (|TD| or C51 KL) of the last logged batch.
    pub td_error: Gauge,
    /// Gradient norm of the last logged update, before clipping (0 when clipping is off).
    pub grad_norm: Gauge,
    /// Updates per second over the last log interval.
    pub updates_per_s: Gauge,
    /// Transitions sampled per second over the last log interval.
    pub samples_per_s: Gauge,
    /// Mean weights versions between acting and learning, over the last logged batch.
    pub policy_lag: Gauge,
    /// Latest published weights version.
    pub weights_version: Gauge,
    /// Mean return of recently reported actor episodes.
    pub episode_return: Gauge,
    /// Mean return of recent evaluation episodes.
    pub eval_return: Gauge,
    /// NEAT: the best fitness of any genome so far.
    pub best_fitness: Gauge,
    /// NEAT: species of the last finished generation.
    pub species: Gauge,
}

impl Metrics {
    /// Prometheus text exposition format 0.0.4.
    pub fn render(&self) -> String {
        let mut s = String::new();
        let mut counter = |name: &str, help: &str, v: f64| {
            s.push_str(&format!("# HELP warpzone_learner_{name} {help}\n# TYPE warpzone_learner_{name} counter\nwarpzone_learner_{name} {v}\n"));
        };
        counter(
            "updates_total",
            "Gradient updates done.",
            self.updates.get() as f64,
        );
        counter(
            "samples_total",
            "Transitions sampled from replay.",
            self.samples.get() as f64,
        );
        counter(
            "bad_batches_total",
            "Batches refused as malformed.",
            self.bad_batches.get() as f64,
        );
        counter(
            "priority_updates_dropped_total",
            "Priority updates dropped because the sender was behind.",
            self.priority_updates_dropped.get() as f64,
        );
        counter(
            "episodes_total",
            "Training episodes reported by actors.",
            self.episodes.get() as f64,
        );
        counter(
            "agent_steps_total",
            "Agent steps of the training episodes reported by actors.",
            self.agent_steps.get() as f64,
        );
        counter(
            "stale_segments_total",
            "PPO segments dropped as stale.",
            self.stale_segments.get() as f64,
        );
        counter(
            "batch_wait_seconds_total",
            "Time the training thread waited for batches.",
            self.batch_wait_us.get() as f64 / 1e6,
        );
        let mut gauge = |name: &str, help: &str, v: f64| {
            s.push_str(&format!("# HELP warpzone_learner_{name} {help}\n# TYPE warpzone_learner_{name} gauge\nwarpzone_learner_{name} {v}\n"));
        };
        gauge("loss", "Loss of the last logged update.", self.loss.get());
        gauge(
            "mean_q",
            "Mean online Q of the last logged batch.",
            self.mean_q.get(),
        );
        gauge(
            "td_error",
            "Mean priority (|TD| or KL) of the last logged batch.",
            self.td_error.get(),
        );
        gauge(
            "grad_norm",
            "Gradient norm before clipping.",
            self.grad_norm.get(),
        );
        gauge(
            "updates_per_second",
            "Updates per second over the last log interval.",
            self.updates_per_s.get(),
        );
        gauge(
            "samples_per_second",
            "Samples per second over the last log interval.",
            self.samples_per_s.get(),
        );
        gauge(
            "policy_lag",
            "Mean weights versions between acting and learning.",
            self.policy_lag.get(),
        );
        gauge(
            "weights_version",
            "Latest published weights version.",
            self.weights_version.get(),
        );
        gauge(
            "episode_return",
            "Mean return of recently reported episodes.",
            self.episode_return.get(),
        );
        gauge(
            "eval_return",
            "Mean return of recent evaluation episodes.",
            self.eval_return.get(),
        );
        s
    }
}

/// Episode reports from actors land in the learner's gauges.
impl warpzone_policy::weights::EpisodeSink for Metrics {
    fn episodes(&self, t: warpzone_policy::weights::EpisodeTally) {
        self.episodes.add(t.training);
        self.agent_steps.add(t.training_steps);
        self.episode_return.set(t.mean_return);
        self.eval_return.set(t.mean_eval_return);
    }
}
