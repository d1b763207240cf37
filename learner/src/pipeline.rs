//! The learner's threads: sampler threads pull batches from replay and turn them into
//! host tensors (pinned on CUDA) off the training thread; the training thread owns the
//! model and only ever takes ready batches from a bounded prefetch queue; a priority
//! thread sends priorities back; a publisher thread encodes weights; a writer thread
//! writes checkpoints. Bounded crossbeam channels connect them.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender, TrySendError, bounded};
use tch::{Device, Kind};
use warpzone_common::batch::SampledBatch;

use crate::checkpoint::{CheckpointData, CheckpointDir, CheckpointError};
use crate::config::LearnerConfig;
use crate::metrics::Metrics;
use crate::trainer::{HostBatch, TrainError, Trainer};
use warpzone_policy::model::{HostTensor, encode_weights};
use warpzone_policy::weights::{StatsTracker, WeightStore, WeightsSnapshot};
use warpzone_telemetry::EventWriter;

/// Why a batch source or priority sink failed.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// Transient: the replay is unreachable, empty or rate-limited; retried.
    #[error("replay unavailable: {0}")]
    Unavailable(String),
    /// The replay answered with something this learner cannot use.
    #[error("replay protocol error: {0}")]
    Protocol(String),
}

/// A stream of sampled batches; each sampler thread owns one.
pub trait BatchSource: Send {
    /// Blocks until the next batch; `Ok(None)` when the source is finished.
    fn next_batch(&mut self) -> Result<Option<SampledBatch>, SourceError>;
    /// The importance-sampling exponent changed (annealing); sources may reopen streams.
    fn set_beta(&mut self, _beta: f64) {}
    /// A batch the learner is done with: sources may reuse its buffers.
    fn recycle(&mut self, _batch: SampledBatch) {}
}

/// Where priorities go.
pub trait PrioritySink: Send {
    fn update_priorities(&mut self, keys: &[u64], priorities: &[f32]) -> Result<(), SourceError>;
}

/// Creates sources and sinks for the learner's threads (one replay connection each).
pub trait ReplayConnector: Send + Sync {
    fn batch_source(&self, sampler: usize) -> Result<Box<dyn BatchSource>, SourceError>;
    fn priority_sink(&self) -> Result<Box<dyn PrioritySink>, SourceError>;
}

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Train(#[from] TrainError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    Source(#[from] SourceError),
    #[error(transparent)]
    Metrics(#[from] warpzone_telemetry::TensorboardError),
    #[error("could not start learner thread {name}: {source}")]
    Spawn {
        name: &'static str,
        source: std::io::Error,
    },
    #[error("learner thread {0} panicked")]
    Panicked(&'static str),
}

/// What a finished run reports.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RunSummary {
    pub updates: u64,
    pub samples: u64,
    pub weights_version: u64,
    pub resumed_from: Option<u64>,
}

/// Shared state between the training loop and the services.
#[derive(Debug, Clone)]
pub struct Shared {
    pub metrics: Arc<Metrics>,
    pub weights: WeightStore,
    pub stats: StatsTracker,
    pub stop: Arc<AtomicBool>,
}

impl Shared {
    pub fn new() -> Self {
        let metrics = Arc::new(Metrics::default());
        Self {
            weights: WeightStore::new(),
            stats: StatsTracker::new(metrics.clone()),
            metrics,
            stop: Arc::new(AtomicBool::new(false)),
        }
    }
}

impl Default for Shared {
    fn default() -> Self {
        Self::new()
    }
}

fn spawn<F: FnOnce() + Send + 'static>(
    name: &'static str,
    f: F,
) -> Result<JoinHandle<()>, PipelineError> {
    std::thread::Builder::new()
        .name(format!("learner-{name}"))
        .spawn(f)
        .map_err(|source| PipelineError::Spawn { name, source })
}

fn sampler_loop(
    mut src: Box<dyn BatchSource>,
    tx: Sender<HostBatch>,
    cfg: LearnerConfig,
    pin: bool,
    beta: Arc<AtomicU64>,
    shared: Shared,
) {
    let shape = cfg.model.obs;
    let actions = cfg.model.num_actions;
    let mut last_beta = f64::NAN;
    let mut backoff = Duration::from_millis(10);
    while !shared.stop.load(Ordering::Relaxed) {
        let b = f64::from_bits(beta.load(Ordering::Relaxed));
        if !(b - last_beta).abs().le(&0.005) {
            src.set_beta(b);
            last_beta = b;
        }
        match src.next_batch() {
            Ok(Some(batch)) => {
                backoff = Duration::from_millis(10);
                let host = HostBatch::from_sampled(&batch, shape, actions, pin);
                // The tensors own copies now: the stack buffers can serve the next batch.
                src.recycle(batch);
                match host {
                    Ok(hb) => {
                        if tx.send(hb).is_err() {
                            return;
                        }
                    }
                    Err(e) => {
                        shared.metrics.bad_batches.add(1);
                        tracing::warn!(error = %e, "refused batch");
                    }
                }
            }
            Ok(None) => return,
            Err(e) => {
                tracing::warn!(error = %e, retry_in_ms = backoff.as_millis() as u64, "sampling failed");
                // Retry backoff for a transient replay outage, not synchronisation.
                std::thread::sleep(backoff);
                backoff = (backoff * 2).min(Duration::from_secs(2));
            }
        }
    }
}

fn priority_loop(mut sink: Box<dyn PrioritySink>, rx: Receiver<(Vec<u64>, Vec<f32>)>) {
    for (keys, prios) in rx {
        if let Err(e) = sink.update_priorities(&keys, &prios) {
            tracing::warn!(error = %e, "priority update failed");
        }
    }
}

struct Publish {
    tensors: Vec<HostTensor>,
    version: u64,
    updates: u64,
}

fn publisher_loop(rx: Receiver<Publish>, cfg: LearnerConfig, shared: Shared) {
    for p in rx {
        match encode_weights(&p.tensors, &cfg.model, p.version) {
            Ok(bytes) => {
                shared.weights.publish(WeightsSnapshot::new(
                    p.version,
                    p.updates,
                    cfg.model.clone(),
                    bytes,
                ));
                shared.metrics.weights_version.set(p.version as f64);
            }
            Err(e) => tracing::error!(error = %e, "encoding weights failed"),
        }
    }
}

fn writer_loop(rx: Receiver<(CheckpointData, bool)>, dir: CheckpointDir) {
    for (data, best) in rx {
        let r = if best {
            dir.save_best(&data)
        } else {
            dir.save(&data)
        };
        if let Err(e) = r {
            tracing::error!(error = %e, "checkpoint failed");
        }
    }
}

/// Runs the learner until `shared.stop` is set or `config.max_updates` is reached. Blocks
/// the calling thread, which becomes the training thread.
pub fn train(
    config: &LearnerConfig,
    connector: Arc<dyn ReplayConnector>,
    shared: Shared,
) -> Result<RunSummary, PipelineError> {
    let _span = tracing::info_span!("learner", preset = %config.name).entered();
    let mut trainer = Trainer::new(config)?;
    let device = trainer.device();
    let pin = device.is_cuda();

    let ckpt_dir = config
        .checkpoint
        .dir
        .as_ref()
        .map(|d| CheckpointDir::new(d, config.checkpoint.keep_last));
    let mut version = 0u64;
    let mut samples = 0u64;
    let mut resumed_from = None;
    if let Some(dir) = &ckpt_dir
        && config.checkpoint.resume
        && let Some(meta) = dir.resume(&mut trainer)?
    {
        version = meta.weights_version;
        samples = meta.samples;
        resumed_from = Some(meta.updates);
    }
    shared.metrics.updates.add(trainer.updates());

    let beta = Arc::new(AtomicU64::new(
        config.replay.beta_at(trainer.updates()).to_bits(),
    ));
    let (batch_tx, batch_rx) = bounded::<HostBatch>(config.replay.prefetch);
    for i in 0..config.replay.samplers {
        let src = connector.batch_source(i)?;
        let (tx, cfg, beta, shared) = (
            batch_tx.clone(),
            config.clone(),
            beta.clone(),
            shared.clone(),
        );
        // Samplers may block inside the network client; they exit when the queue closes.
        spawn("sampler", move || {
            sampler_loop(src, tx, cfg, pin, beta, shared)
        })?;
    }
    drop(batch_tx);
    let (prio_tx, prio_rx) = bounded::<(Vec<u64>, Vec<f32>)>(64);
    let prio_thread = if config.replay.prioritized {
        let sink = connector.priority_sink()?;
        Some(spawn("priorities", move || priority_loop(sink, prio_rx))?)
    } else {
        None
    };
    let (pub_tx, pub_rx) = bounded::<Publish>(1);
    let pub_thread = {
        let (cfg, shared) = (config.clone(), shared.clone());
        spawn("publisher", move || publisher_loop(pub_rx, cfg, shared))?
    };
    let (ck_tx, ck_rx) = bounded::<(CheckpointData, bool)>(2);
    let ck_thread = match &ckpt_dir {
        Some(dir) => {
            let dir = dir.clone();
            Some(spawn("checkpoints", move || writer_loop(ck_rx, dir))?)
        }
        None => None,
    };
    let mut events = match &config.metrics.log_dir {
        Some(d) => Some(EventWriter::create(d)?),
        None => None,
    };

    // Version 0 (or the resumed version) is available before the first update.
    let _ = pub_tx.send(Publish {
        tensors: trainer.export_online()?,
        version,
        updates: trainer.updates(),
    });

    let mut pending: Option<(Vec<u64>, tch::Tensor)> = None;
    let mut last_log = (Instant::now(), trainer.updates(), samples);
    let mut last_ckpt = Instant::now();
    let mut best_eval = f64::NEG_INFINITY;
    let mut seen_evals = 0u64;
    let send_prios = |keys: Vec<u64>, t: tch::Tensor| {
        let v = t.to_device(Device::Cpu).to_kind(Kind::Float);
        match Vec::<f32>::try_from(&v) {
            Ok(p) => match prio_tx.try_send((keys, p)) {
                Ok(()) => {}
                // Never block the training thread on the network: a dropped update only
                // leaves an old priority in place.
                Err(TrySendError::Full(_)) => shared.metrics.priority_updates_dropped.add(1),
                Err(TrySendError::Disconnected(_)) => {}
            },
            Err(e) => tracing::warn!(error = %e, "reading priorities failed"),
        }
    };

    let result: Result<(), PipelineError> = loop {
        if shared.stop.load(Ordering::Relaxed)
            || config.max_updates.is_some_and(|m| trainer.updates() >= m)
        {
            break Ok(());
        }
        let hb = match batch_rx.try_recv() {
            Ok(b) => b,
            Err(_) => {
                let t0 = Instant::now();
                let got = loop {
                    if shared.stop.load(Ordering::Relaxed) {
                        break None;
                    }
                    match batch_rx.recv_timeout(Duration::from_millis(50)) {
                        Ok(b) => break Some(b),
                        Err(crossbeam_channel::RecvTimeoutError::Timeout) => continue,
                        Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break None,
                    }
                };
                shared
                    .metrics
                    .batch_wait_us
                    .add(t0.elapsed().as_micros() as u64);
                match got {
                    Some(b) => b,
                    None => break Ok(()),
                }
            }
        };
        let n = hb.keys.len() as u64;
        let lag = hb
            .policy_versions
            .iter()
            .map(|&v| version.saturating_sub(v) as f64)
            .sum::<f64>()
            / n.max(1) as f64;
        let db = hb.tensors.to_device(device, pin);
        let out = match trainer.step(&db) {
            Ok(o) => o,
            Err(e) => break Err(e.into()),
        };
        samples += n;
        shared.metrics.updates.add(1);
        shared.metrics.samples.add(n);
        let updates = trainer.updates();
        if config.replay.prioritized {
            // Read the previous update's priorities after queuing this one, so on CUDA the
            // device-to-host copy overlaps the next step instead of stalling it.
            if let Some((k, p)) = pending.replace((hb.keys, out.priorities.shallow_clone())) {
                send_prios(k, p);
            }
            beta.store(config.replay.beta_at(updates).to_bits(), Ordering::Relaxed);
        }
        if updates % config.metrics.log_every == 0 {
            let (t, u0, s0) = last_log;
            let dt = t.elapsed().as_secs_f64().max(1e-9);
            let m = &shared.metrics;
            m.loss.set(out.loss.double_value(&[]));
            m.mean_q.set(out.mean_q.double_value(&[]));
            m.td_error
                .set(out.priorities.mean(Kind::Float).double_value(&[]));
            m.grad_norm.set(out.grad_norm.double_value(&[]));
            m.updates_per_s.set((updates - u0) as f64 / dt);
            m.samples_per_s.set((samples - s0) as f64 / dt);
            m.policy_lag.set(lag);
            last_log = (Instant::now(), updates, samples);
            if let Some(w) = events.as_mut() {
                let r = w.scalars(
                    updates,
                    &[
                        ("loss", m.loss.get()),
                        ("mean_q", m.mean_q.get()),
                        ("td_error", m.td_error.get()),
                        ("grad_norm", m.grad_norm.get()),
                        ("updates_per_s", m.updates_per_s.get()),
                        ("samples_per_s", m.samples_per_s.get()),
                        ("policy_lag", lag),
                        ("episode_return", m.episode_return.get()),
                        ("eval_return", m.eval_return.get()),
                    ],
                );
                if let Err(e) = r.and_then(|_| w.flush()) {
                    tracing::warn!(error = %e, "writing event file failed");
                }
            }
            tracing::debug!(
                updates,
                loss = m.loss.get(),
                ups = m.updates_per_s.get(),
                "progress"
            );
        }
        if updates % config.publish_every == 0 {
            match trainer.export_online() {
                Ok(tensors) => {
                    // Skip a version rather than wait when the publisher is still encoding.
                    if pub_tx
                        .try_send(Publish {
                            tensors,
                            version: version + 1,
                            updates,
                        })
                        .is_ok()
                    {
                        version += 1;
                    }
                }
                Err(e) => tracing::warn!(error = %e, "exporting weights failed"),
            }
        }
        if ck_thread.is_some() {
            let by_updates = config
                .checkpoint
                .every_updates
                .is_some_and(|e| e > 0 && updates % e == 0);
            let by_time = config
                .checkpoint
                .every_seconds
                .is_some_and(|s| last_ckpt.elapsed().as_secs() >= s);
            let eval = shared.stats.eval_summary();
            let improved =
                config.checkpoint.keep_best && eval.count > seen_evals && eval.mean > best_eval;
            if by_updates || by_time || improved {
                let data = CheckpointData::capture(
                    &trainer,
                    version,
                    samples,
                    (eval.count > 0).then_some(eval.mean),
                )?;
                if improved {
                    best_eval = eval.mean;
                    seen_evals = eval.count;
                    let _ = ck_tx.send((data.clone(), true));
                }
                if by_updates || by_time {
                    last_ckpt = Instant::now();
                    let _ = ck_tx.send((data, false));
                }
            }
        }
    };
    if let Some((k, p)) = pending.take() {
        send_prios(k, p);
    }
    if result.is_ok() {
        if let Ok(tensors) = trainer.export_online() {
            version += 1;
            let _ = pub_tx.send(Publish {
                tensors,
                version,
                updates: trainer.updates(),
            });
        }
        if ck_thread.is_some() {
            let eval = shared.stats.eval_summary();
            let data = CheckpointData::capture(
                &trainer,
                version,
                samples,
                (eval.count > 0).then_some(eval.mean),
            )?;
            let _ = ck_tx.send((data, false));
        }
    }
    if let Some(w) = events.as_mut() {
        let _ = w.flush();
    }
    drop(batch_rx);
    drop(pub_tx);
    drop(ck_tx);
    drop(prio_tx);
    for (name, h) in [
        ("publisher", Some(pub_thread)),
        ("checkpoints", ck_thread),
        ("priorities", prio_thread),
    ] {
        if let Some(h) = h
            && h.join().is_err()
        {
            return Err(PipelineError::Panicked(name));
        }
    }
    result?;
    Ok(RunSummary {
        updates: trainer.updates(),
        samples,
        weights_version: version,
        resumed_from,
    })
}
