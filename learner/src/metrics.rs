//! The learner's Prometheus metrics: what its threads count and measure, and the registry
//! (`warpzone_learner_*`) that serves them.

use warpzone_telemetry::metrics::{Counter, FloatCounter, FloatGauge, Histogram, Registry};

/// Learner metrics shared by its threads; each field is registered by [`Metrics::registry`].
/// Handles are cheap clones of shared atomics, so the registry and the threads see the same
/// values.
#[derive(Debug)]
pub struct Metrics {
    /// Gradient updates done, including those restored from a checkpoint (NEAT:
    /// generations done).
    pub updates: Counter,
    /// Transitions sampled from replay and trained on (PPO: steps of the segments trained
    /// on; NEAT: agent steps of the accepted genome results).
    pub samples: Counter,
    /// Batches refused as malformed (see [`crate::trainer::BatchError`]).
    pub bad_batches: Counter,
    /// Priority updates dropped because the sender's queue was full.
    pub priority_updates_dropped: Counter,
    /// Training episodes reported by actors (evaluation episodes not counted).
    pub episodes: Counter,
    /// Agent steps of the training (not evaluation) episodes actors reported: the sum of
    /// their lengths.
    pub agent_steps: Counter,
    /// PPO segments dropped for being too many versions old, or acted with a version this
    /// learner never published (counting those before a resume).
    pub stale_segments: Counter,
    /// Seconds the training thread spent waiting for a batch (0 when replay keeps up).
    pub batch_wait: FloatCounter,
    /// Wall time of one gradient update (DQN family: one trainer step; PPO: one update's
    /// epochs over its segments).
    pub update_seconds: Histogram,
    /// Loss of the last logged update.
    pub loss: FloatGauge,
    /// Mean online Q-value of the last logged batch.
    pub mean_q: FloatGauge,
    /// Mean priority (|TD| or C51 KL) of the last logged batch.
    pub td_error: FloatGauge,
    /// Gradient norm of the last logged update, before clipping (0 when clipping is off).
    pub grad_norm: FloatGauge,
    /// Updates per second over the last log interval.
    pub updates_per_s: FloatGauge,
    /// Transitions sampled per second over the last log interval.
    pub samples_per_s: FloatGauge,
    /// Mean weights versions between acting and learning, over the last logged batch.
    pub policy_lag: FloatGauge,
    /// Latest published weights version (NEAT: the generation being scored).
    pub weights_version: FloatGauge,
    /// Mean return of recently reported actor episodes.
    pub episode_return: FloatGauge,
    /// Mean return of recent evaluation episodes.
    pub eval_return: FloatGauge,
    /// NEAT: the generation being scored.
    pub generation: FloatGauge,
    /// NEAT: the best fitness of any genome so far.
    pub best_fitness: FloatGauge,
    /// NEAT: species of the last finished generation.
    pub species: FloatGauge,
    /// NEAT: genome results accepted from actors.
    pub genome_evaluations: Counter,
}

impl Default for Metrics {
    fn default() -> Self {
        Metrics {
            updates: Counter::default(),
            samples: Counter::default(),
            bad_batches: Counter::default(),
            priority_updates_dropped: Counter::default(),
            episodes: Counter::default(),
            agent_steps: Counter::default(),
            stale_segments: Counter::default(),
            batch_wait: FloatCounter::default(),
            update_seconds: warpzone_telemetry::metrics::latency_histogram(),
            loss: FloatGauge::default(),
            mean_q: FloatGauge::default(),
            td_error: FloatGauge::default(),
            grad_norm: FloatGauge::default(),
            updates_per_s: FloatGauge::default(),
            samples_per_s: FloatGauge::default(),
            policy_lag: FloatGauge::default(),
            weights_version: FloatGauge::default(),
            episode_return: FloatGauge::default(),
            eval_return: FloatGauge::default(),
            generation: FloatGauge::default(),
            best_fitness: FloatGauge::default(),
            species: FloatGauge::default(),
            genome_evaluations: Counter::default(),
        }
    }
}

impl Metrics {
    /// A registry of every field, exposed as `warpzone_learner_<name>` (counters with
    /// `_total`). The names are the ones `warpzone train`'s progress line reads.
    pub fn registry(&self) -> Registry {
        let mut r = warpzone_telemetry::metrics::registry("learner");
        // Help texts without a final full stop: the registry appends one.
        r.register("updates", "Gradient updates done", self.updates.clone());
        r.register(
            "samples",
            "Transitions sampled from replay",
            self.samples.clone(),
        );
        r.register(
            "bad_batches",
            "Batches refused as malformed",
            self.bad_batches.clone(),
        );
        r.register(
            "priority_updates_dropped",
            "Priority updates dropped because the sender was behind",
            self.priority_updates_dropped.clone(),
        );
        r.register(
            "episodes",
            "Training episodes reported by actors",
            self.episodes.clone(),
        );
        r.register(
            "agent_steps",
            "Agent steps of the training episodes actors reported",
            self.agent_steps.clone(),
        );
        r.register(
            "stale_segments",
            "PPO segments dropped as stale",
            self.stale_segments.clone(),
        );
        r.register(
            "batch_wait_seconds",
            "Time the training thread waited for batches",
            self.batch_wait.clone(),
        );
        r.register(
            "update_seconds",
            "Wall time of one gradient update",
            self.update_seconds.clone(),
        );
        self.register_gauges(&mut r);
        self.register_neat(&mut r);
        r
    }

    fn register_gauges(&self, r: &mut Registry) {
        let gauges = [
            ("loss", "Loss of the last logged update", &self.loss),
            (
                "mean_q",
                "Mean online Q of the last logged batch",
                &self.mean_q,
            ),
            (
                "td_error",
                "Mean priority (|TD| or KL) of the last logged batch",
                &self.td_error,
            ),
            (
                "grad_norm",
                "Gradient norm before clipping",
                &self.grad_norm,
            ),
            (
                "updates_per_second",
                "Updates per second over the last log interval",
                &self.updates_per_s,
            ),
            (
                "samples_per_second",
                "Samples per second over the last log interval",
                &self.samples_per_s,
            ),
            (
                "policy_lag",
                "Mean weights versions between acting and learning",
                &self.policy_lag,
            ),
            (
                "weights_version",
                "Latest published weights version",
                &self.weights_version,
            ),
            (
                "episode_return",
                "Mean return of recently reported episodes",
                &self.episode_return,
            ),
            (
                "eval_return",
                "Mean return of recent evaluation episodes",
                &self.eval_return,
            ),
        ];
        for (name, help, g) in gauges {
            r.register(name, help, g.clone());
        }
    }

    fn register_neat(&self, r: &mut Registry) {
        r.register(
            "generation",
            "NEAT generation being scored",
            self.generation.clone(),
        );
        r.register(
            "best_fitness",
            "NEAT best fitness of any genome so far",
            self.best_fitness.clone(),
        );
        r.register(
            "species",
            "NEAT species of the last finished generation",
            self.species.clone(),
        );
        r.register(
            "genome_evaluations",
            "NEAT genome results accepted from actors",
            self.genome_evaluations.clone(),
        );
    }
}

/// Episode reports from actors land in the learner's counters and gauges.
impl warpzone_policy::weights::EpisodeSink for Metrics {
    fn episodes(&self, t: warpzone_policy::weights::EpisodeTally) {
        self.episodes.inc_by(t.training);
        self.agent_steps.inc_by(t.training_steps);
        self.episode_return.set(t.mean_return);
        self.eval_return.set(t.mean_eval_return);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use warpzone_policy::weights::{EpisodeSink, EpisodeTally};

    #[test]
    fn every_field_is_exposed_under_todays_names() {
        let m = Metrics::default();
        m.updates.inc_by(5);
        m.batch_wait.inc_by(0.25);
        m.eval_return.set(7.5);
        m.update_seconds.observe(0.02);
        m.episodes(EpisodeTally {
            training: 3,
            training_steps: 120,
            mean_return: 1.5,
            mean_eval_return: 7.5,
        });
        let text = warpzone_telemetry::metrics::render(&m.registry()).unwrap();
        for line in [
            "warpzone_learner_updates_total 5",
            "warpzone_learner_episodes_total 3",
            "warpzone_learner_agent_steps_total 120",
            "warpzone_learner_batch_wait_seconds_total 0.25",
            "warpzone_learner_eval_return 7.5",
            "warpzone_learner_episode_return 1.5",
            "warpzone_learner_update_seconds_count 1",
            "# HELP warpzone_learner_updates Gradient updates done.",
        ] {
            assert!(
                text.contains(&format!("{line}\n")),
                "missing {line:?} in\n{text}"
            );
        }
        for name in [
            "samples_total",
            "bad_batches_total",
            "priority_updates_dropped_total",
            "stale_segments_total",
            "loss",
            "mean_q",
            "td_error",
            "grad_norm",
            "updates_per_second",
            "samples_per_second",
            "policy_lag",
            "weights_version",
            "generation",
            "best_fitness",
            "species",
            "genome_evaluations_total",
        ] {
            assert!(
                text.contains(&format!("\nwarpzone_learner_{name} ")),
                "missing {name} in\n{text}"
            );
        }
    }
}
