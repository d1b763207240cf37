//! The PPO training thread: resume, then per update gather a batch of segments from the
//! rollout queue, update, publish the new weights, log and checkpoint. Read top to
//! bottom, as CleanRL's loop.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::mpsc;
use warpzone_policy::rollout::{RolloutCounters, Segment};
use warpzone_policy::weights::WeightsSnapshot;
use warpzone_telemetry::EventWriter;

use super::PpoError;
use super::update::{PpoLearner, PpoStats};
use crate::checkpoint::{
    CheckpointData, CheckpointDir, CheckpointError, CheckpointMeta, CheckpointSchedule,
    PPO_RNG_SCHEME, PpoState, open_checked,
};
use crate::config::{LearnerConfig, resolve_device};
use crate::pipeline::{RunSummary, Shared};
use warpzone_common::time::unix_ms;

/// How often a waiting training thread looks at the stop flag.
const STOP_POLL: Duration = Duration::from_millis(200);

/// What the training thread needs from the service around it.
#[derive(Debug)]
pub struct PpoInputs {
    /// Segments the rollout service accepted.
    pub queue: mpsc::Receiver<Segment>,
    /// The weights version the rollout service reports in its acks.
    pub version: Arc<AtomicU64>,
    /// The rollout service's counters.
    pub counters: Arc<RolloutCounters>,
    /// The service's runtime, to wait on the queue from this plain thread.
    pub runtime: tokio::runtime::Handle,
}

/// Trains until `shared.stop` is set or `max_updates` updates are done (counting those
/// before a resume). Blocking.
pub fn train_ppo(
    config: &LearnerConfig,
    shared: &Shared,
    mut inputs: PpoInputs,
) -> Result<RunSummary, PpoError> {
    let device = resolve_device(&config.device).map_err(|e| PpoError::Config(e.to_string()))?;
    if let Some(t) = config.threads {
        tch::set_num_threads(t);
    }
    let mut learner = PpoLearner::new(
        &config.model,
        config.ppo.clone(),
        &config.optimizer,
        config.seed,
        device,
    )?;
    let mut events = match &config.metrics.log_dir {
        Some(d) => Some(EventWriter::create(d)?),
        None => None,
    };
    let mut ckpt = Checkpoints::open(config);
    let mut run = ckpt.resume(&mut learner)?;
    shared.metrics.updates.inc_by(run.updates);
    shared.metrics.stale_segments.inc_by(run.stale);
    publish(&learner, shared, &inputs.version, &run)?;

    let started = Instant::now();
    let first_samples = run.samples;
    while !shared.stop.load(Ordering::Relaxed) && config.max_updates.is_none_or(|m| run.updates < m)
    {
        let Some(batch) = gather(&mut inputs, config.ppo.segments_per_update, shared) else {
            break;
        };
        let update_started = Instant::now();
        let stats = learner.update(&batch, run.version)?;
        let took = update_started.elapsed();
        run.stale += stats.stale_segments as u64;
        shared
            .metrics
            .stale_segments
            .inc_by(stats.stale_segments as u64);
        if let Some(ahead) = stats.ahead_of {
            tracing::warn!(
                ahead,
                version = run.version,
                "segments acted with weights newer than this learner's (a restart from an older checkpoint): dropped; publishing past them"
            );
            run.version = ahead + 1;
            publish(&learner, shared, &inputs.version, &run)?;
        }
        if stats.steps == 0 {
            continue;
        }
        shared.metrics.update_seconds.observe(took.as_secs_f64());
        run.updates += 1;
        run.samples += stats.steps as u64;
        if run.updates.is_multiple_of(config.publish_every.max(1)) {
            run.version += 1;
            publish(&learner, shared, &inputs.version, &run)?;
        }
        record(shared, &stats);
        if let Some(w) = &mut events {
            let rate = (run.samples - first_samples) as f64 / started.elapsed().as_secs_f64();
            log_scalars(w, &run, &stats, rate)?;
        }
        if run.updates.is_multiple_of(config.metrics.log_every.max(1)) {
            tracing::info!(
                updates = run.updates,
                samples = run.samples,
                version = run.version,
                stale_segments = run.stale,
                refused_segments = inputs.counters.refused.load(Ordering::Relaxed),
                policy_loss = stats.policy_loss,
                value_loss = stats.value_loss,
                entropy = stats.entropy,
                approx_kl = stats.approx_kl,
                "ppo progress"
            );
        }
        ckpt.maybe_save(&learner, &run, shared)?;
    }
    run.version += 1;
    publish(&learner, shared, &inputs.version, &run)?;
    ckpt.save(&learner, &run, shared)?;
    if let Some(w) = &mut events {
        w.flush()?;
    }
    Ok(RunSummary {
        updates: run.updates,
        samples: run.samples,
        weights_version: run.version,
        resumed_from: run.resumed_from,
    })
}

/// The counters a checkpoint carries.
#[derive(Debug, Default)]
struct RunState {
    updates: u64,
    samples: u64,
    version: u64,
    stale: u64,
    resumed_from: Option<u64>,
}

/// The run's checkpoint directory and its schedule: every `every_updates`, every
/// `every_seconds`, the best by evaluation return, and a last one when training stops.
/// Checkpoints are written on the training thread: a PPO update takes far longer than
/// writing the network and its moments, so a writer thread would save nothing.
struct Checkpoints<'a> {
    dir: Option<CheckpointDir>,
    config: &'a LearnerConfig,
    schedule: CheckpointSchedule,
}

impl<'a> Checkpoints<'a> {
    fn open(config: &'a LearnerConfig) -> Self {
        Self {
            dir: config
                .checkpoint
                .dir
                .as_ref()
                .map(|d| CheckpointDir::new(d, config.checkpoint.keep_last)),
            config,
            schedule: CheckpointSchedule::new(None, false),
        }
    }

    /// Restores the newest checkpoint into `learner` when `resume` is set and one exists.
    fn resume(&mut self, learner: &mut PpoLearner) -> Result<RunState, PpoError> {
        let Some(dir) = self.dir.as_ref().filter(|_| self.config.checkpoint.resume) else {
            return Ok(RunState::default());
        };
        let restored = dir.resume_with(|path, bytes| {
            let (meta, st) = open_checked(bytes, path, learner.model())?;
            let Some(ppo) = meta.ppo.clone() else {
                return Err(CheckpointError::Mismatch {
                    path: path.to_owned(),
                    problem: "it holds no ppo state (a dqn-family checkpoint)".into(),
                });
            };
            // The model config matched, so a tensor that does not fit is damage.
            learner
                .restore(&st, meta.adam_steps, ppo.rng_state)
                .map_err(|e| CheckpointError::Damaged {
                    path: path.to_owned(),
                    problem: e.to_string(),
                })?;
            Ok((path.to_owned(), meta, ppo))
        })?;
        let Some((path, meta, ppo)) = restored else {
            return Ok(RunState::default());
        };
        self.schedule = CheckpointSchedule::new(Some(dir), true);
        tracing::info!(path = %path.display(), updates = meta.updates, version = meta.weights_version, "resumed");
        Ok(RunState {
            updates: meta.updates,
            samples: meta.samples,
            version: meta.weights_version,
            stale: ppo.stale_segments,
            resumed_from: Some(meta.updates),
        })
    }

    fn maybe_save(
        &mut self,
        learner: &PpoLearner,
        run: &RunState,
        shared: &Shared,
    ) -> Result<(), PpoError> {
        let Some(dir) = &self.dir else {
            return Ok(());
        };
        let eval = shared.stats.eval_summary();
        let due = self
            .schedule
            .due(&self.config.checkpoint, run.updates, &eval);
        if let Some(best) = due.best {
            dir.save_best(&self.capture(learner, run, Some(best))?)?;
        }
        if due.periodic {
            self.save(learner, run, shared)?;
        }
        Ok(())
    }

    fn save(
        &mut self,
        learner: &PpoLearner,
        run: &RunState,
        shared: &Shared,
    ) -> Result<(), PpoError> {
        let Some(dir) = &self.dir else {
            return Ok(());
        };
        let eval = shared.stats.eval_summary();
        dir.save(&self.capture(learner, run, (eval.count > 0).then_some(eval.mean))?)?;
        self.schedule.wrote();
        Ok(())
    }

    fn capture(
        &self,
        learner: &PpoLearner,
        run: &RunState,
        eval_return: Option<f64>,
    ) -> Result<CheckpointData, PpoError> {
        Ok(CheckpointData {
            tensors: learner.checkpoint_tensors()?,
            meta: CheckpointMeta {
                updates: run.updates,
                adam_steps: learner.gradient_steps(),
                weights_version: run.version,
                samples: run.samples,
                // PPO's x axis is `samples`, the steps learned from.
                agent_steps: run.samples,
                seed: self.config.seed,
                rng: PPO_RNG_SCHEME.to_owned(),
                eval_return,
                created_unix_ms: unix_ms(),
                config: self.config.clone(),
                ppo: Some(PpoState {
                    rng_state: learner.rng_state(),
                    stale_segments: run.stale,
                }),
            },
        })
    }
}

/// Waits for `n` segments; `None` once the run is stopping or the queue has closed.
fn gather(inputs: &mut PpoInputs, n: usize, shared: &Shared) -> Option<Vec<Segment>> {
    let mut batch = Vec::with_capacity(n);
    while batch.len() < n {
        if shared.stop.load(Ordering::Relaxed) {
            return None;
        }
        let next = inputs
            .runtime
            .block_on(async { tokio::time::timeout(STOP_POLL, inputs.queue.recv()).await });
        match next {
            Ok(Some(s)) => batch.push(s),
            Ok(None) => return None,
            Err(_) => {}
        }
    }
    Some(batch)
}

fn publish(
    learner: &PpoLearner,
    shared: &Shared,
    ack_version: &AtomicU64,
    run: &RunState,
) -> Result<(), PpoError> {
    let version = run.version;
    let bytes = learner.weights(version)?;
    shared.weights.publish(
        WeightsSnapshot::new(version, run.updates, learner.model().clone(), bytes)
            .at_agent_steps(run.samples),
    );
    ack_version.store(version, Ordering::Relaxed);
    shared.metrics.weights_version.set(version as f64);
    Ok(())
}

fn record(shared: &Shared, stats: &PpoStats) {
    let m = &shared.metrics;
    m.updates.inc();
    m.samples.inc_by(stats.steps as u64);
    m.loss.set(stats.policy_loss + stats.value_loss);
    m.policy_lag.set(stats.policy_lag);
}

/// CleanRL's PPO tags; the step is the agent steps learned from, so runs on other
/// hardware line up.
fn log_scalars(
    w: &mut EventWriter,
    run: &RunState,
    s: &PpoStats,
    samples_per_s: f64,
) -> Result<(), PpoError> {
    w.scalars(
        run.samples,
        &[
            ("losses/policy_loss", s.policy_loss),
            ("losses/value_loss", s.value_loss),
            ("losses/entropy", s.entropy),
            ("losses/approx_kl", s.approx_kl),
            ("losses/clipfrac", s.clip_fraction),
            ("losses/explained_variance", s.explained_variance),
            ("charts/updates", run.updates as f64),
            ("charts/policy_lag", s.policy_lag),
            ("charts/stale_segments", run.stale as f64),
            ("perf/samples_per_s", samples_per_s),
        ],
    )?;
    Ok(())
}
