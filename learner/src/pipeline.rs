//! The learner's threads: sampler threads pull batches from replay and turn them into
//! host tensors (pinned on CUDA) off the training thread; the training thread owns the
//! model and only ever takes ready batches from a bounded prefetch queue; a priority
//! thread sends priorities back; a publisher thread encodes weights; a writer thread
//! writes checkpoints. Bounded crossbeam channels connect them.
//!
//! [`train`] reads top to bottom as the training thread's steps: `start` (trainer,
//! resume, threads, version 0), then per update `next_batch`, `update`, `log_progress`,
//! `publish_weights` and `maybe_checkpoint`, and `finish` (last weights and checkpoint,
//! joins, [`RunSummary`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender, TrySendError, bounded};
use tch::{Device, Kind};
use warpzone_common::batch::SampledBatch;

use crate::checkpoint::{CheckpointData, CheckpointDir, CheckpointError, CheckpointSchedule};
use crate::config::LearnerConfig;
use crate::metrics::Metrics;
use crate::trainer::{HostBatch, StepOutput, TrainError, Trainer};
use warpzone_policy::model::{HostTensor, encode_weights};
use warpzone_policy::weights::{EvalSummary, StatsTracker, WeightStore, WeightsSnapshot};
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
    /// Sets the priorities of the items `keys` names, in the same order.
    fn update_priorities(&mut self, keys: &[u64], priorities: &[f32]) -> Result<(), SourceError>;
}

/// Creates sources and sinks for the learner's threads (one replay connection each).
pub trait ReplayConnector: Send + Sync {
    /// The batch source of sampler thread `sampler`.
    fn batch_source(&self, sampler: usize) -> Result<Box<dyn BatchSource>, SourceError>;
    /// The priority thread's sink.
    fn priority_sink(&self) -> Result<Box<dyn PrioritySink>, SourceError>;
}

/// Why a training run failed.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// Building the trainer, an update, or exporting the starting weights failed.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// Resuming or capturing a checkpoint failed.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The replay connector could not open a batch source or priority sink.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// The TensorBoard event file could not be created.
    #[error(transparent)]
    Metrics(#[from] warpzone_telemetry::TensorboardError),
    /// The operating system refused a thread.
    #[error("could not start learner thread {name}: {source}")]
    Spawn {
        /// Which thread.
        name: &'static str,
        /// Why it could not start.
        source: std::io::Error,
    },
    /// A helper thread panicked before it finished.
    #[error("learner thread {0} panicked")]
    Panicked(&'static str),
}

/// What a finished run reports.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RunSummary {
    /// Updates done, counting those before a resume.
    pub updates: u64,
    /// Samples trained on, counting those before a resume.
    pub samples: u64,
    /// The last weights version handed to the publisher.
    pub weights_version: u64,
    /// The update count of the checkpoint the run resumed from; `None` for a fresh run.
    pub resumed_from: Option<u64>,
}

/// Shared state between the training loop and the services.
#[derive(Debug, Clone)]
pub struct Shared {
    /// The learner's Prometheus metrics.
    pub metrics: Arc<Metrics>,
    /// The latest published weights, which the weight service serves.
    pub weights: WeightStore,
    /// Episode statistics from actors, which also pick the best checkpoint.
    pub stats: StatsTracker,
    /// Set to stop the run; the training and sampler threads poll it.
    pub stop: Arc<AtomicBool>,
}

impl Shared {
    /// Fresh metrics, no weights yet, not stopped.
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
                        shared.metrics.bad_batches.inc();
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
    /// Agent steps seen at export, stamped on the snapshot for evaluators.
    agent_steps: u64,
}

fn publisher_loop(rx: Receiver<Publish>, cfg: LearnerConfig, shared: Shared) {
    for p in rx {
        match encode_weights(&p.tensors, &cfg.model, p.version) {
            Ok(bytes) => {
                // The gauge first: whoever has seen a version published (a watcher) must
                // find the status at least at it.
                shared.metrics.weights_version.set(p.version as f64);
                shared.weights.publish(
                    WeightsSnapshot::new(p.version, p.updates, cfg.model.clone(), bytes)
                        .at_agent_steps(p.agent_steps),
                );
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
    let mut run = TrainingThread::start(config, &*connector, shared)?;
    let ended = run.run_updates()?;
    run.finish(ended)
}

/// The channel ends and join handles the training thread holds on its helper threads.
struct Workers {
    batches: Receiver<HostBatch>,
    priorities: Sender<(Vec<u64>, Vec<f32>)>,
    priority_thread: Option<JoinHandle<()>>,
    publish: Sender<Publish>,
    publisher_thread: JoinHandle<()>,
    checkpoints: Sender<(CheckpointData, bool)>,
    checkpoint_thread: Option<JoinHandle<()>>,
}

impl Workers {
    fn spawn(
        config: &LearnerConfig,
        connector: &dyn ReplayConnector,
        shared: &Shared,
        pin: bool,
        beta: &Arc<AtomicU64>,
        ckpt_dir: Option<&CheckpointDir>,
    ) -> Result<Self, PipelineError> {
        let (batch_tx, batches) = bounded::<HostBatch>(config.replay.prefetch);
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
        let (priorities, prio_rx) = bounded::<(Vec<u64>, Vec<f32>)>(64);
        let priority_thread = if config.replay.prioritized {
            let sink = connector.priority_sink()?;
            Some(spawn("priorities", move || priority_loop(sink, prio_rx))?)
        } else {
            None
        };
        let (publish, pub_rx) = bounded::<Publish>(1);
        let publisher_thread = {
            let (cfg, shared) = (config.clone(), shared.clone());
            spawn("publisher", move || publisher_loop(pub_rx, cfg, shared))?
        };
        let (checkpoints, ck_rx) = bounded::<(CheckpointData, bool)>(2);
        let checkpoint_thread = match ckpt_dir {
            Some(dir) => {
                let dir = dir.clone();
                Some(spawn("checkpoints", move || writer_loop(ck_rx, dir))?)
            }
            None => None,
        };
        Ok(Self {
            batches,
            priorities,
            priority_thread,
            publish,
            publisher_thread,
            checkpoints,
            checkpoint_thread,
        })
    }

    /// Closing every channel lets each thread finish what it was sent and exit; the
    /// samplers are not joined, as they may be blocked inside the network client.
    fn close_and_join(self) -> Result<(), PipelineError> {
        let Self {
            batches,
            priorities,
            priority_thread,
            publish,
            publisher_thread,
            checkpoints,
            checkpoint_thread,
        } = self;
        drop(batches);
        drop(publish);
        drop(checkpoints);
        drop(priorities);
        for (name, h) in [
            ("publisher", Some(publisher_thread)),
            ("checkpoints", checkpoint_thread),
            ("priorities", priority_thread),
        ] {
            if let Some(h) = h
                && h.join().is_err()
            {
                return Err(PipelineError::Panicked(name));
            }
        }
        Ok(())
    }
}

/// How the update loop ended, when it did not abandon the run.
enum Ended {
    /// Stopped, `max_updates` reached, or every sampler finished.
    Stopped,
    /// An update failed; the threads are still drained and joined before it is reported.
    UpdateFailed(PipelineError),
}

/// The training thread's state: the model, the counters a checkpoint records, and the
/// bookkeeping behind logging, priorities and checkpoint timing.
struct TrainingThread<'a> {
    config: &'a LearnerConfig,
    shared: Shared,
    trainer: Trainer,
    device: Device,
    pin: bool,
    /// The newest weights version handed to the publisher.
    version: u64,
    samples: u64,
    resumed_from: Option<u64>,
    beta: Arc<AtomicU64>,
    workers: Workers,
    events: Option<EventWriter>,
    /// The previous update's keys and (device) priorities, read one update late.
    pending: Option<(Vec<u64>, tch::Tensor)>,
    /// When the last progress was logged, with the update and sample counts then.
    last_log: (Instant, u64, u64),
    schedule: CheckpointSchedule,
}

impl<'a> TrainingThread<'a> {
    /// Builds the trainer (resuming it when configured), starts the helper threads and
    /// publishes the starting weights.
    fn start(
        config: &'a LearnerConfig,
        connector: &dyn ReplayConnector,
        shared: Shared,
    ) -> Result<Self, PipelineError> {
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
            shared.metrics.agent_steps.inc_by(meta.agent_steps);
            resumed_from = Some(meta.updates);
        }
        shared.metrics.updates.inc_by(trainer.updates());

        let beta = Arc::new(AtomicU64::new(
            config.replay.beta_at(trainer.updates()).to_bits(),
        ));
        let workers = Workers::spawn(config, connector, &shared, pin, &beta, ckpt_dir.as_ref())?;
        let events = match &config.metrics.log_dir {
            Some(d) => Some(EventWriter::create(d)?),
            None => None,
        };

        // Version 0 (or the resumed version) is available before the first update.
        let _ = workers.publish.send(Publish {
            tensors: trainer.export_online()?,
            version,
            updates: trainer.updates(),
            agent_steps: shared.metrics.agent_steps.get(),
        });

        Ok(Self {
            last_log: (Instant::now(), trainer.updates(), samples),
            config,
            shared,
            trainer,
            device,
            pin,
            version,
            samples,
            resumed_from,
            beta,
            workers,
            events,
            pending: None,
            schedule: CheckpointSchedule::new(ckpt_dir.as_ref(), resumed_from.is_some()),
        })
    }

    /// The loop: wait for a batch, update, then log, publish and checkpoint on their
    /// schedules. An `Err` is a checkpoint that could not be captured: it abandons the
    /// run at once, leaving the threads to exit as their channels close.
    fn run_updates(&mut self) -> Result<Ended, PipelineError> {
        while !self.should_stop() {
            let Some(batch) = self.next_batch() else {
                break;
            };
            let (out, lag) = match self.update(batch) {
                Ok(o) => o,
                Err(e) => return Ok(Ended::UpdateFailed(e)),
            };
            let updates = self.trainer.updates();
            if updates.is_multiple_of(self.config.metrics.log_every) {
                self.log_progress(updates, &out, lag);
            }
            if updates.is_multiple_of(self.config.publish_every) {
                self.publish_weights(updates);
            }
            self.maybe_checkpoint(updates)?;
        }
        Ok(Ended::Stopped)
    }

    fn should_stop(&self) -> bool {
        self.shared.stop.load(Ordering::Relaxed)
            || self
                .config
                .max_updates
                .is_some_and(|m| self.trainer.updates() >= m)
    }

    /// The next ready batch; `None` once stopped or every sampler has exited. Only time
    /// spent waiting on an empty queue counts as batch wait.
    fn next_batch(&self) -> Option<HostBatch> {
        let batches = &self.workers.batches;
        if let Ok(b) = batches.try_recv() {
            return Some(b);
        }
        let t0 = Instant::now();
        let got = loop {
            if self.shared.stop.load(Ordering::Relaxed) {
                break None;
            }
            match batches.recv_timeout(Duration::from_millis(50)) {
                Ok(b) => break Some(b),
                Err(crossbeam_channel::RecvTimeoutError::Timeout) => continue,
                Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break None,
            }
        };
        self.shared
            .metrics
            .batch_wait
            .inc_by(t0.elapsed().as_secs_f64());
        got
    }

    /// One gradient update on `hb`, then priority feedback and the annealed beta. Returns
    /// the update's outputs and the batch's mean policy lag in versions.
    fn update(&mut self, hb: HostBatch) -> Result<(StepOutput, f64), PipelineError> {
        let n = hb.keys.len() as u64;
        let lag = hb
            .policy_versions
            .iter()
            .map(|&v| self.version.saturating_sub(v) as f64)
            .sum::<f64>()
            / n.max(1) as f64;
        let db = hb.tensors.to_device(self.device, self.pin);
        // The host's wall time of the step: on CUDA the kernels may still run after it
        // returns, so there this is the launch time until a later sync catches up.
        let started = Instant::now();
        let out = self.trainer.step(&db)?;
        self.shared
            .metrics
            .update_seconds
            .observe(started.elapsed().as_secs_f64());
        self.samples += n;
        self.shared.metrics.updates.inc();
        self.shared.metrics.samples.inc_by(n);
        if self.config.replay.prioritized {
            // Read the previous update's priorities after queuing this one, so on CUDA the
            // device-to-host copy overlaps the next step instead of stalling it.
            if let Some((k, p)) = self
                .pending
                .replace((hb.keys, out.priorities.shallow_clone()))
            {
                self.send_priorities(k, p);
            }
            let beta = self.config.replay.beta_at(self.trainer.updates());
            self.beta.store(beta.to_bits(), Ordering::Relaxed);
        }
        Ok((out, lag))
    }

    fn send_priorities(&self, keys: Vec<u64>, t: tch::Tensor) {
        let v = t.to_device(Device::Cpu).to_kind(Kind::Float);
        match Vec::<f32>::try_from(&v) {
            Ok(p) => match self.workers.priorities.try_send((keys, p)) {
                Ok(()) => {}
                // Never block the training thread on the network: a dropped update only
                // leaves an old priority in place.
                Err(TrySendError::Full(_)) => {
                    self.shared.metrics.priority_updates_dropped.inc();
                }
                Err(TrySendError::Disconnected(_)) => {}
            },
            Err(e) => tracing::warn!(error = %e, "reading priorities failed"),
        }
    }

    /// Reads the update's device scalars (a sync, hence only every `log_every` updates)
    /// into the metrics and the TensorBoard file.
    fn log_progress(&mut self, updates: u64, out: &StepOutput, lag: f64) {
        let (t, u0, s0) = self.last_log;
        let dt = t.elapsed().as_secs_f64().max(1e-9);
        let m = &self.shared.metrics;
        m.loss.set(out.loss.double_value(&[]));
        m.mean_q.set(out.mean_q.double_value(&[]));
        m.td_error
            .set(out.priorities.mean(Kind::Float).double_value(&[]));
        m.grad_norm.set(out.grad_norm.double_value(&[]));
        m.updates_per_s.set((updates - u0) as f64 / dt);
        m.samples_per_s.set((self.samples - s0) as f64 / dt);
        m.policy_lag.set(lag);
        self.last_log = (Instant::now(), updates, self.samples);
        if let Some(w) = self.events.as_mut() {
            // CleanRL's conventions: the step is agent steps (of the episodes actors
            // reported), so runs on other hardware line up; updates are a series.
            let r = w.scalars(
                m.agent_steps.get(),
                &[
                    ("losses/loss", m.loss.get()),
                    ("losses/mean_q", m.mean_q.get()),
                    ("losses/td_error", m.td_error.get()),
                    ("losses/grad_norm", m.grad_norm.get()),
                    ("charts/updates", updates as f64),
                    ("charts/policy_lag", lag),
                    ("charts/episode_return_mean", m.episode_return.get()),
                    ("eval/return_mean", m.eval_return.get()),
                    ("perf/updates_per_s", m.updates_per_s.get()),
                    ("perf/samples_per_s", m.samples_per_s.get()),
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

    fn publish_weights(&mut self, updates: u64) {
        match self.trainer.export_online() {
            Ok(tensors) => {
                // Skip a version rather than wait when the publisher is still encoding.
                if self
                    .workers
                    .publish
                    .try_send(Publish {
                        tensors,
                        version: self.version + 1,
                        updates,
                        agent_steps: self.shared.metrics.agent_steps.get(),
                    })
                    .is_ok()
                {
                    self.version += 1;
                }
            }
            Err(e) => tracing::warn!(error = %e, "exporting weights failed"),
        }
    }

    /// Checkpoints every `every_updates` updates, every `every_seconds`, and (as the best
    /// one) whenever the mean evaluation return improves on the best so far.
    fn maybe_checkpoint(&mut self, updates: u64) -> Result<(), PipelineError> {
        if self.workers.checkpoint_thread.is_none() {
            return Ok(());
        }
        let eval = self.shared.stats.eval_summary();
        let due = self.schedule.due(&self.config.checkpoint, updates, &eval);
        if due.periodic || due.best.is_some() {
            let data = self.capture_checkpoint(&eval)?;
            if due.best.is_some() {
                let _ = self.workers.checkpoints.send((data.clone(), true));
            }
            if due.periodic {
                let _ = self.workers.checkpoints.send((data, false));
            }
        }
        Ok(())
    }

    fn capture_checkpoint(&self, eval: &EvalSummary) -> Result<CheckpointData, CheckpointError> {
        let mut data = CheckpointData::capture(
            &self.trainer,
            self.version,
            self.samples,
            (eval.count > 0).then_some(eval.mean),
        )?;
        data.meta.agent_steps = self.shared.metrics.agent_steps.get();
        Ok(data)
    }

    /// Sends the last priorities; after a clean stop publishes the final weights and
    /// writes a last checkpoint; then joins the threads and reports the run.
    fn finish(mut self, ended: Ended) -> Result<RunSummary, PipelineError> {
        if let Some((k, p)) = self.pending.take() {
            self.send_priorities(k, p);
        }
        if let Ended::Stopped = ended {
            if let Ok(tensors) = self.trainer.export_online() {
                self.version += 1;
                let _ = self.workers.publish.send(Publish {
                    tensors,
                    version: self.version,
                    updates: self.trainer.updates(),
                    agent_steps: self.shared.metrics.agent_steps.get(),
                });
            }
            if self.workers.checkpoint_thread.is_some() {
                let data = self.capture_checkpoint(&self.shared.stats.eval_summary())?;
                let _ = self.workers.checkpoints.send((data, false));
            }
        }
        if let Some(w) = self.events.as_mut() {
            let _ = w.flush();
        }
        self.workers.close_and_join()?;
        if let Ended::UpdateFailed(e) = ended {
            return Err(e);
        }
        Ok(RunSummary {
            updates: self.trainer.updates(),
            samples: self.samples,
            weights_version: self.version,
            resumed_from: self.resumed_from,
        })
    }
}
