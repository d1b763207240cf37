//! The PPO actor: the same acting thread and tokio tasks as the DQN family's actor, but its
//! policy is an actor-critic that samples actions, and what it sends is fixed-length
//! rollout segments straight to the learner (no replay server).
//!
//! Each step: sample an action per env from one batched forward pass, step the envs,
//! append the step to each env's open segment. Every `ppo_segment_len` steps all envs'
//! segments close together (they step in lockstep), so new weights are taken only then and
//! each segment is acted with one version, the one it reports.

use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use tch::Device;
use tokio::sync::{mpsc, watch};
use tracing::Instrument;
use warpzone_common::batch::ObsShape;
use warpzone_common::rng::Rng;
use warpzone_emu::Rom;
use warpzone_env::VecEnv;
use warpzone_policy::ActorCriticPolicy;
use warpzone_policy::model::ModelConfig;
use warpzone_policy::rollout::{RolloutClient, Segment};
use warpzone_policy::weights::{WeightsClient, WeightsSnapshot};
use warpzone_proto::v1 as pb;
use warpzone_telemetry::metrics::timed;

use crate::config::ActorConfig;
use crate::episode_log::EpisodeLog;
use crate::error::ActorError;
use crate::net;
use crate::stats::{ActorStats, ActorSummary, EpisodeRecord};

/// Segments queued between the acting thread and the sender; when full, acting waits.
const QUEUE_SEGMENTS: usize = 4;

/// Runs the PPO actor after the first weights (`snap`, an actor-critic) have arrived.
pub(crate) async fn run_ppo_actor(
    config: ActorConfig,
    rom: Rom,
    stats: Arc<ActorStats>,
    client: WeightsClient,
    snap: WeightsSnapshot,
    shutdown: impl Future<Output = ()>,
) -> Result<ActorSummary, ActorError> {
    let actor_id = config.actor_id();
    let span = tracing::info_span!("actor", actor = %actor_id);
    let start = Instant::now();
    let model = snap.model_config.clone();
    let (stop_tx, stop_rx) = watch::channel(false);
    let (seg_tx, seg_rx) = mpsc::channel::<pb::RolloutSegment>(QUEUE_SEGMENTS);
    let (ep_tx, ep_rx) = mpsc::channel::<EpisodeRecord>(1024);
    let (pull_tx, pull_rx) = mpsc::channel::<()>(1);
    let (w_tx, w_rx) = watch::channel::<Option<Arc<WeightsSnapshot>>>(None);

    let sender = tokio::spawn(
        rollout_sender(config.clone(), seg_rx, stats.clone(), stop_rx.clone())
            .instrument(span.clone()),
    );
    let weights = tokio::spawn(
        net::weights_task(
            config.clone(),
            client.clone(),
            model.clone(),
            snap.version,
            w_tx,
            pull_rx,
            stats.clone(),
            stop_rx.clone(),
        )
        .instrument(span.clone()),
    );
    let reporter = tokio::spawn(
        net::stats_task(config.clone(), client, ep_rx, stats.clone()).instrument(span.clone()),
    );
    let stop = Arc::new(AtomicBool::new(false));
    let (done_tx, done_rx) = tokio::sync::oneshot::channel();
    {
        let ctx = PpoActing {
            cfg: config.clone(),
            rom,
            first: snap,
            model,
            weights: w_rx,
            pull: pull_tx,
            segments: seg_tx,
            episodes: ep_tx,
            stats: stats.clone(),
            stop: stop.clone(),
        };
        let span = span.clone();
        std::thread::Builder::new()
            .name(format!("{actor_id}-act"))
            .spawn(move || {
                let _e = span.enter();
                let _ = done_tx.send(acting_loop(ctx));
            })
            .map_err(ActorError::Spawn)?;
    }
    tokio::pin!(shutdown);
    tokio::pin!(done_rx);
    let acting = tokio::select! {
        r = &mut done_rx => r,
        _ = &mut shutdown => {
            tracing::info!(parent: &span, "shutting down");
            stop.store(true, Ordering::Relaxed);
            (&mut done_rx).await
        }
    };
    let _ = stop_tx.send(true);
    let sent = sender.await;
    weights.abort();
    let _ = tokio::time::timeout(std::time::Duration::from_secs(2), reporter).await;
    let summary = ActorSummary::from_stats(actor_id, &stats, start.elapsed().as_secs_f64());
    acting.map_err(|_| ActorError::Panicked)??;
    sent.map_err(|_| ActorError::Panicked)?;
    tracing::info!(parent: &span, steps = summary.agent_steps, acked = summary.steps_acked, dropped = summary.dropped_steps, "ppo actor finished");
    Ok(summary)
}

/// Streams segments to the learner's rollout service, reconnecting with backoff; a
/// segment in hand when the connection breaks is dropped and counted (PPO learns from
/// fresh experience, resending an old one would only be stale).
async fn rollout_sender(
    cfg: ActorConfig,
    mut rx: mpsc::Receiver<pb::RolloutSegment>,
    stats: Arc<ActorStats>,
    mut stop: watch::Receiver<bool>,
) {
    let mut attempt = 0u32;
    let mut client: Option<RolloutClient> = None;
    // Steps of each unanswered segment, oldest first (acks come back in order).
    let mut pending = std::collections::VecDeque::new();
    while let Some(seg) = rx.recv().await {
        let steps = seg.actions.len() as u64;
        if client.is_none() {
            loop {
                match RolloutClient::connect(&cfg.learner_addr, 2).await {
                    Ok(c) => {
                        attempt = 0;
                        client = Some(c);
                        break;
                    }
                    Err(e) => {
                        tracing::warn!(error = %e, attempt, "rollout stream not open, retrying");
                        attempt += 1;
                        tokio::select! {
                            _ = tokio::time::sleep(cfg.backoff.delay(attempt)) => {}
                            _ = net::stopped(&mut stop) => return,
                        }
                    }
                }
            }
        }
        let Some(c) = client.as_mut() else { continue };
        match c.send(seg).await {
            Ok(acks) => {
                ActorStats::add(&stats.chunks_sent, 1);
                pending.push_back(steps);
                count_acks(&stats, &acks, &mut pending);
            }
            Err(e) => {
                tracing::warn!(error = %e, "rollout stream broke; reconnecting");
                // This segment and every unanswered one may be lost with the connection.
                let lost = steps + pending.drain(..).sum::<u64>();
                ActorStats::add(&stats.dropped_steps, lost);
                client = None;
            }
        }
    }
    // The acting thread has finished: wait for the last answers.
    if let Some(c) = client.as_mut() {
        match c.flush().await {
            Ok(acks) => count_acks(&stats, &acks, &mut pending),
            Err(_) => ActorStats::add(&stats.unconfirmed_steps, pending.drain(..).sum()),
        }
    }
}

fn count_acks(
    stats: &ActorStats,
    acks: &[warpzone_policy::rollout::Ack],
    pending: &mut std::collections::VecDeque<u64>,
) {
    for a in acks {
        let steps = pending.pop_front().unwrap_or(0);
        match &a.refused {
            None => {
                ActorStats::add(&stats.chunks_acked, 1);
                ActorStats::add(&stats.steps_acked, steps);
            }
            Some(why) => {
                ActorStats::add(&stats.segments_refused, 1);
                ActorStats::add(&stats.dropped_steps, steps);
                tracing::error!(sequence = a.sequence, error = %why, "learner refused a segment");
            }
        }
    }
}

struct PpoActing {
    cfg: ActorConfig,
    rom: Rom,
    first: WeightsSnapshot,
    model: ModelConfig,
    weights: watch::Receiver<Option<Arc<WeightsSnapshot>>>,
    /// Asks the weights task for the newest version (under step-counted sync it only
    /// fetches when asked); sent at every segment boundary.
    pull: mpsc::Sender<()>,
    segments: mpsc::Sender<pb::RolloutSegment>,
    episodes: mpsc::Sender<EpisodeRecord>,
    stats: Arc<ActorStats>,
    stop: Arc<AtomicBool>,
}

/// The acting thread's state between steps.
struct PpoState {
    policy: ActorCriticPolicy,
    version: u64,
    venv: VecEnv,
    shape: ObsShape,
    open: Vec<Segment>,
    rng: Rng,
    steps: u64,
    sequence: u64,
    actions: Vec<usize>,
    log: EpisodeLog,
    ep_versions: Vec<u64>,
}

fn acting_loop(mut a: PpoActing) -> Result<(), ActorError> {
    let mut s = PpoState::new(&a)?;
    loop {
        if a.stop.load(Ordering::Relaxed) || a.cfg.max_steps.is_some_and(|m| s.steps >= m) {
            return Ok(());
        }
        if s.open[0].is_empty() {
            s.refresh_weights(&mut a);
        }
        let obs = s.venv.obs().to_vec();
        let chosen = timed(&a.stats.times.inference_seconds, || {
            s.choose_actions(&obs, a.cfg.ppo_epsilon)
        })?;
        let step = timed(&a.stats.times.env_step_seconds, || {
            s.venv.step(&s.actions).cloned()
        })?;
        s.steps += a.cfg.num_envs as u64;
        ActorStats::add(&a.stats.agent_steps, a.cfg.num_envs as u64);
        s.record_steps(&obs, &chosen, &step)?;
        s.finish_episodes(&a, &step)?;
        if s.open[0].len() >= a.cfg.ppo_segment_len && !s.close_segments(&a) {
            return Ok(());
        }
    }
}

impl PpoState {
    fn new(a: &PpoActing) -> Result<Self, ActorError> {
        let cfg = &a.cfg;
        tch::set_num_threads(cfg.torch_threads);
        let policy =
            ActorCriticPolicy::from_safetensors(&a.first.safetensors, Some(&a.model), Device::Cpu)?;
        let n = cfg.num_envs;
        let mut env_cfg = cfg.env.clone();
        env_cfg.seed = cfg.env.seed.wrapping_add((cfg.actor_index * n) as u64);
        let venv = VecEnv::new(&a.rom, &env_cfg, n, cfg.env_threads)?;
        a.stats
            .weights_version
            .store(a.first.version, Ordering::Relaxed);
        Ok(Self {
            version: a.first.version,
            shape: a.model.obs,
            open: (0..n).map(|_| Segment::empty(a.first.version)).collect(),
            rng: Rng::new(cfg.seed ^ 0x5050_0000 ^ (cfg.actor_index as u64) << 20),
            steps: 0,
            sequence: 0,
            actions: vec![0; n],
            log: EpisodeLog::open(cfg)?,
            ep_versions: vec![a.first.version; n],
            venv,
            policy,
        })
    }

    /// Takes the newest weights, if the watch holds newer ones (between segments only).
    fn refresh_weights(&mut self, a: &mut PpoActing) {
        if !a.weights.has_changed().unwrap_or(false) {
            return;
        }
        let latest = a.weights.borrow_and_update().clone();
        let Some(snap) = latest.filter(|s| s.version != self.version) else {
            return;
        };
        match self.policy.load_safetensors(&snap.safetensors) {
            Ok(v) => {
                self.version = v;
                a.stats.weights_version.store(v, Ordering::Relaxed);
                ActorStats::add(&a.stats.weight_updates, 1);
                for s in &mut self.open {
                    s.policy_version = v;
                }
            }
            Err(e) => {
                ActorStats::add(&a.stats.weights_refused, 1);
                tracing::error!(error = %e, version = snap.version, "cannot load weights, keeping version {}", self.version);
            }
        }
    }

    /// One batched forward pass; each env's action drawn from its row of the policy's
    /// epsilon-mixture, the policy the learner optimises.
    fn choose_actions(
        &mut self,
        obs: &[u8],
        epsilon: f64,
    ) -> Result<Vec<warpzone_policy::Sampled>, ActorError> {
        let chosen = self
            .policy
            .sample(obs, self.actions.len(), epsilon, &mut self.rng)?;
        for (slot, c) in self.actions.iter_mut().zip(&chosen) {
            *slot = c.action as usize;
        }
        Ok(chosen)
    }

    /// Appends each env's step to its open segment; truncated episodes get the value of
    /// the observation they were cut at (the env has already reset past it).
    fn record_steps(
        &mut self,
        obs: &[u8],
        chosen: &[warpzone_policy::Sampled],
        step: &warpzone_env::VecStep,
    ) -> Result<(), ActorError> {
        let obs_len = self.shape.len();
        let cut: Vec<usize> = (0..chosen.len())
            .filter(|&i| step.truncated[i] && !step.terminated[i] && step.final_obs[i].is_some())
            .collect();
        let mut cut_values = vec![0f32; chosen.len()];
        if !cut.is_empty() {
            let batch: Vec<u8> = cut
                .iter()
                .flat_map(|&i| step.final_obs[i].iter().flatten().copied())
                .collect();
            let (_, values) = self.policy.evaluate(&batch, cut.len())?;
            for (&i, v) in cut.iter().zip(values) {
                cut_values[i] = v;
            }
        }
        for (i, c) in chosen.iter().enumerate() {
            let s = &mut self.open[i];
            s.obs
                .extend_from_slice(&obs[i * obs_len..(i + 1) * obs_len]);
            s.actions.push(c.action);
            s.log_probs.push(c.log_prob.min(0.0));
            s.rewards.push(step.rewards[i]);
            s.terminated.push(step.terminated[i]);
            s.truncated.push(step.truncated[i] && !step.terminated[i]);
            s.truncation_values.push(cut_values[i]);
        }
        Ok(())
    }

    fn finish_episodes(
        &mut self,
        a: &PpoActing,
        step: &warpzone_env::VecStep,
    ) -> Result<(), ActorError> {
        for i in 0..self.actions.len() {
            if let Some(ep) = step.episodes[i] {
                let rec = EpisodeRecord::of(&a.cfg, i, self.steps, ep, self.ep_versions[i]);
                self.ep_versions[i] = self.version;
                self.log.write(&rec)?;
                a.stats.count_episode(&rec);
                if a.episodes.try_send(rec).is_err() {
                    ActorStats::add(&a.stats.episodes_unreported, 1);
                }
            }
        }
        Ok(())
    }

    /// Closes every env's segment with its bootstrap observation and hands them to the
    /// sender (waiting while its queue is full); false once the sender is gone.
    fn close_segments(&mut self, a: &PpoActing) -> bool {
        // A full slot means a pull is already pending.
        let _ = a.pull.try_send(());
        let obs_len = self.shape.len();
        let obs = self.venv.obs();
        for i in 0..self.open.len() {
            let mut s = std::mem::replace(&mut self.open[i], Segment::empty(self.version));
            s.obs
                .extend_from_slice(&obs[i * obs_len..(i + 1) * obs_len]);
            self.sequence += 1;
            let msg = s.encode(self.shape, a.cfg.stream_base(), i as u32, self.sequence);
            if a.segments.blocking_send(msg).is_err() {
                return false;
            }
        }
        true
    }
}
