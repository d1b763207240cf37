//! The PPO training thread: gather a batch of segments from the rollout queue, update,
//! publish the new weights, log. Read top to bottom, as CleanRL's loop.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::mpsc;
use warpzone_policy::rollout::{RolloutCounters, Segment};
use warpzone_policy::weights::WeightsSnapshot;
use warpzone_telemetry::EventWriter;

use super::PpoError;
use super::update::{PpoLearner, PpoStats};
use crate::config::{LearnerConfig, resolve_device};
use crate::pipeline::{RunSummary, Shared};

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

/// Trains until `shared.stop` is set or `max_updates` updates are done. Blocking.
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
    let mut version = 0;
    publish(&learner, shared, &inputs.version, version, 0)?;

    let (mut updates, mut samples, mut stale) = (0u64, 0u64, 0u64);
    let started = Instant::now();
    while !shared.stop.load(Ordering::Relaxed) && config.max_updates.is_none_or(|m| updates < m) {
        let Some(batch) = gather(&mut inputs, config.ppo.segments_per_update, shared) else {
            break;
        };
        let stats = learner.update(&batch, version)?;
        stale += stats.stale_segments as u64;
        if stats.steps == 0 {
            continue;
        }
        updates += 1;
        samples += stats.steps as u64;
        if updates.is_multiple_of(config.publish_every.max(1)) {
            version += 1;
            publish(&learner, shared, &inputs.version, version, updates)?;
        }
        record(shared, &stats);
        if let Some(w) = &mut events {
            log_scalars(w, updates, &stats, stale, samples, started.elapsed())?;
        }
        if updates.is_multiple_of(config.metrics.log_every.max(1)) {
            tracing::info!(
                updates,
                samples,
                version,
                stale_segments = stale,
                refused_segments = inputs.counters.refused.load(Ordering::Relaxed),
                policy_loss = stats.policy_loss,
                value_loss = stats.value_loss,
                entropy = stats.entropy,
                approx_kl = stats.approx_kl,
                "ppo progress"
            );
        }
    }
    version += 1;
    publish(&learner, shared, &inputs.version, version, updates)?;
    if let Some(w) = &mut events {
        w.flush()?;
    }
    Ok(RunSummary {
        updates,
        samples,
        weights_version: version,
        resumed_from: None,
    })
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
    version: u64,
    updates: u64,
) -> Result<(), PpoError> {
    let bytes = learner.weights(version)?;
    shared.weights.publish(WeightsSnapshot::new(
        version,
        updates,
        learner.model().clone(),
        bytes,
    ));
    ack_version.store(version, Ordering::Relaxed);
    shared.metrics.weights_version.set(version as f64);
    Ok(())
}

fn record(shared: &Shared, stats: &PpoStats) {
    let m = &shared.metrics;
    m.updates.add(1);
    m.samples.add(stats.steps as u64);
    m.loss.set(stats.policy_loss + stats.value_loss);
    m.policy_lag.set(stats.policy_lag);
}

fn log_scalars(
    w: &mut EventWriter,
    updates: u64,
    s: &PpoStats,
    stale: u64,
    samples: u64,
    elapsed: Duration,
) -> Result<(), PpoError> {
    w.scalars(
        updates,
        &[
            ("ppo/policy_loss", s.policy_loss),
            ("ppo/value_loss", s.value_loss),
            ("ppo/entropy", s.entropy),
            ("ppo/approx_kl", s.approx_kl),
            ("ppo/clip_fraction", s.clip_fraction),
            ("ppo/explained_variance", s.explained_variance),
            ("ppo/policy_lag", s.policy_lag),
            ("ppo/stale_segments_total", stale as f64),
            (
                "learner/samples_per_s",
                samples as f64 / elapsed.as_secs_f64().max(1e-9),
            ),
        ],
    )?;
    Ok(())
}
