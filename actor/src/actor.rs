//! The actor: one acting thread owns the policy and the vectorised envs (emulation and
//! inference, no tokio); tokio tasks do the network I/O. Bounded channels connect them:
//! chunks to the replay sender (acting waits when it is full), episode records to the stats
//! reporter (dropped and counted when full), weights through a watch channel (newest only).

use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use warpzone_common::time::unix_ms;
use warpzone_policy::max_row;

use tch::Device;
use tokio::sync::{mpsc, watch};
use tracing::Instrument;
use warpzone_common::nstep::StepEnd;
use warpzone_emu::Rom;
use warpzone_env::VecEnv;
use warpzone_policy::QPolicy;
use warpzone_policy::model::ModelConfig;
use warpzone_policy::weights::{WeightsClient, WeightsSnapshot};
use warpzone_policy::{Exploration, explore};
use warpzone_replay::chunk::{Chunk, ChunkError};
use warpzone_telemetry::metrics::timed;

use crate::config::{ActorConfig, WeightSync};
use crate::episode_log::EpisodeLog;
pub use crate::error::ActorError;
use crate::net::{self, NetError, ReplayExpect, StreamHealth};
use crate::stats::{ActorStats, ActorSummary, EpisodeRecord};
use crate::transitions::{EnvTrack, PendingStep, ReadyStep, StreamChunker};
use warpzone_common::rng::Rng;

/// Runs one actor until `shutdown` resolves, `config.max_steps` is reached or a fatal error.
/// Waits (with backoff and a log line) for the learner and the replay server to come up.
pub async fn run_actor(
    config: ActorConfig,
    rom: Rom,
    shutdown: impl Future<Output = ()>,
) -> Result<ActorSummary, ActorError> {
    run_actor_with(config, rom, Arc::new(ActorStats::default()), shutdown).await
}

/// How often an actor logs the weights version it acts with.
const VERSION_LOG_EVERY: Duration = Duration::from_secs(10);

/// Stream id of env `env` of the actor whose [`ActorConfig::stream_base`] is `base`:
/// unique across the actors of a run.
pub fn stream_id(base: u64, env: usize) -> u64 {
    (base << 32) | env as u64
}

/// [`run_actor`] with caller-owned live counters (tests and the bench poll them).
pub async fn run_actor_with(
    config: ActorConfig,
    rom: Rom,
    stats: Arc<ActorStats>,
    shutdown: impl Future<Output = ()>,
) -> Result<ActorSummary, ActorError> {
    config.validate()?;
    let start = Instant::now();
    tokio::pin!(shutdown);
    // Weights first: the model they are for decides whether this actor can run at all, and
    // which kind of actor it is. (The select below handles shutdown; `_keep` holds the
    // backoff's stop signal open meanwhile.)
    let (_keep, idle) = watch::channel(false);
    let (client, snap) = tokio::select! {
        r = net::first_weights(&config.learner_addr, &config.backoff, idle) => r?,
        _ = &mut shutdown => return Ok(ActorSummary::from_stats(config.actor_id(), &stats, start.elapsed().as_secs_f64())),
    };
    check_model(&config, &snap.model_config)?;
    if snap.model_config.head.actor_critic {
        // A PPO learner: act with the actor-critic and stream segments to it instead.
        crate::ppo::run_ppo_actor(config, rom, stats, client, snap, shutdown).await
    } else {
        run_dqn_actor(config, rom, stats, client, snap, start, shutdown).await
    }
}

/// The DQN family's actor: epsilon-greedy (or noisy) acting, n-step chunks to replay.
async fn run_dqn_actor(
    config: ActorConfig,
    rom: Rom,
    stats: Arc<ActorStats>,
    client: WeightsClient,
    snap: WeightsSnapshot,
    start: Instant,
    shutdown: impl Future<Output = ()>,
) -> Result<ActorSummary, ActorError> {
    let actor_id = config.actor_id();
    let span = tracing::info_span!("actor", actor = %actor_id);
    let (stop_tx, stop_rx) = watch::channel(false);
    tokio::pin!(shutdown);
    let model = snap.model_config.clone();
    tracing::info!(parent: &span, version = snap.version, model = %model.to_json(), "first weights received");

    let health = Arc::new(StreamHealth::new(
        config.num_envs,
        stream_id(config.stream_base(), 0),
    ));
    let (chunk_tx, chunk_rx) = mpsc::channel::<Chunk>(config.queue_chunks);
    let (ep_tx, ep_rx) = mpsc::channel::<EpisodeRecord>(1024);
    let (pull_tx, pull_rx) = mpsc::channel::<()>(1);
    let (w_tx, w_rx) = watch::channel::<Option<Arc<WeightsSnapshot>>>(None);
    let (hard_tx, hard_rx) = watch::channel(false);

    let sender = tokio::spawn(
        net::replay_sender(
            config.clone(),
            replay_expect(&config),
            chunk_rx,
            health.clone(),
            stats.clone(),
            hard_rx,
        )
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

    let stop_flag = Arc::new(AtomicBool::new(false));
    // Dropping this future (a killed actor) must stop everything it started, not leave an
    // acting thread and network tasks running detached.
    let _guard = AbortOnDrop {
        tasks: vec![
            sender.abort_handle(),
            weights.abort_handle(),
            reporter.abort_handle(),
        ],
        stop: stop_flag.clone(),
    };
    let done_rx = {
        let ctx = Acting {
            cfg: config.clone(),
            rom,
            first: snap,
            model,
            weights: w_rx,
            pull: pull_tx,
            chunks: chunk_tx,
            episodes: ep_tx,
            health,
            stats: stats.clone(),
            stop: stop_flag.clone(),
        };
        spawn_acting(ctx, format!("{actor_id}-act"), span.clone())?
    };

    tokio::pin!(done_rx);
    let mut sender = sender;
    let mut sender_result = None;
    let acting = tokio::select! {
        r = &mut done_rx => r,
        _ = &mut shutdown => {
            tracing::info!(parent: &span, "shutting down");
            stop_flag.store(true, Ordering::Relaxed);
            (&mut done_rx).await
        }
        r = &mut sender => {
            // The sender only ends early on a fatal error: stop acting and report it.
            stop_flag.store(true, Ordering::Relaxed);
            sender_result = Some(r);
            (&mut done_rx).await
        }
    };
    let _ = stop_tx.send(true);
    // Acting has stopped and dropped its chunk sender: the sender drains, flushes and returns.
    let sender_result = match sender_result {
        Some(r) => r,
        None => drain_sender(sender, config.shutdown_timeout_s, hard_tx, &span).await,
    };
    let _ = weights.await;
    let _ = tokio::time::timeout(Duration::from_secs(2), reporter).await;
    let summary = ActorSummary::from_stats(actor_id, &stats, start.elapsed().as_secs_f64());
    sender_result.map_err(|_| ActorError::Panicked)??;
    acting.map_err(|_| ActorError::Panicked)??;
    tracing::info!(parent: &span, steps = summary.agent_steps, acked = summary.steps_acked, dropped = summary.dropped_steps, resent = summary.resent_chunks, unconfirmed = summary.unconfirmed_steps, "actor finished");
    Ok(summary)
}

/// Refuses weights for a network this actor's envs cannot feed.
fn check_model(config: &ActorConfig, model: &ModelConfig) -> Result<(), ActorError> {
    let (fh, fw) = config.env.frame_hw();
    let actions = config.env.actions.build()?.len();
    net::check_model(
        &config.learner_addr,
        model,
        config.model.as_ref(),
        (config.env.stack, fh, fw),
        actions,
    )?;
    Ok(())
}

/// What the replay server must agree with before this actor streams to it.
fn replay_expect(config: &ActorConfig) -> ReplayExpect {
    let (fh, fw) = config.env.frame_hw();
    ReplayExpect {
        stack: config.env.stack as u32,
        height: fh as u32,
        width: fw as u32,
        n_step: config.n_step,
        gamma: config.gamma,
    }
}

/// Starts the acting thread; its result arrives on the returned channel.
fn spawn_acting(
    ctx: Acting,
    name: String,
    span: tracing::Span,
) -> Result<tokio::sync::oneshot::Receiver<Result<(), ActorError>>, ActorError> {
    let (done_tx, done_rx) = tokio::sync::oneshot::channel();
    std::thread::Builder::new()
        .name(name)
        .spawn(move || {
            let _e = span.enter();
            let r = acting_loop(ctx);
            let _ = done_tx.send(r);
        })
        .map_err(ActorError::Spawn)?;
    Ok(done_rx)
}

/// Waits for the replay sender to flush what acting handed over, up to `timeout_s`; then
/// tells it to stop waiting for acknowledgements.
async fn drain_sender(
    mut sender: tokio::task::JoinHandle<Result<(), NetError>>,
    timeout_s: f64,
    hard_tx: watch::Sender<bool>,
    span: &tracing::Span,
) -> Result<Result<(), NetError>, tokio::task::JoinError> {
    let limit = Duration::from_secs_f64(timeout_s);
    match tokio::time::timeout(limit, &mut sender).await {
        Ok(r) => r,
        Err(_) => {
            tracing::warn!(parent: span, seconds = timeout_s, "replay flush timed out; unacknowledged chunks are counted as unconfirmed");
            let _ = hard_tx.send(true);
            sender.await
        }
    }
}

struct AbortOnDrop {
    tasks: Vec<tokio::task::AbortHandle>,
    stop: Arc<AtomicBool>,
}

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in &self.tasks {
            t.abort();
        }
    }
}

struct Acting {
    cfg: ActorConfig,
    rom: Rom,
    first: WeightsSnapshot,
    model: ModelConfig,
    weights: watch::Receiver<Option<Arc<WeightsSnapshot>>>,
    pull: mpsc::Sender<()>,
    chunks: mpsc::Sender<Chunk>,
    episodes: mpsc::Sender<EpisodeRecord>,
    health: Arc<StreamHealth>,
    stats: Arc<ActorStats>,
    stop: Arc<AtomicBool>,
}

/// What the acting thread owns between steps: the policy, the envs, the per-env n-step
/// tracks and chunkers, and the buffers reused every step.
struct ActingState {
    cfg: ActorConfig,
    policy: QPolicy,
    version: u64,
    noisy: bool,
    venv: VecEnv,
    frame_len: usize,
    num_actions: usize,
    tracks: Vec<EnvTrack>,
    chunkers: Vec<StreamChunker>,
    log: EpisodeLog,
    rng: Rng,
    pull_every: Option<u64>,
    next_pull: u64,
    /// Agent steps of this actor (every env counts).
    steps: u64,
    actions: Vec<usize>,
    q_taken: Vec<f32>,
    ready: Vec<ReadyStep>,
    out: Vec<Chunk>,
    /// The weights version each env's current episode started under.
    ep_versions: Vec<u64>,
    last_version_log: Instant,
}

fn acting_loop(mut a: Acting) -> Result<(), ActorError> {
    let mut s = ActingState::new(&a)?;
    let result = loop {
        if a.stop.load(Ordering::Relaxed) || s.cfg.max_steps.is_some_and(|m| s.steps >= m) {
            break Ok(());
        }
        s.refresh_weights(&mut a);
        s.request_pull(&a);
        if let Err(e) = s.choose_actions(&a) {
            break Err(e);
        }
        if !send_all(&mut s.out, &a.chunks) {
            break Ok(());
        }
        let stepped = timed(&a.stats.times.env_step_seconds, || {
            s.venv.step(&s.actions).cloned()
        });
        let step = match stepped {
            Ok(step) => step,
            Err(e) => break Err(e.into()),
        };
        s.steps += s.cfg.num_envs as u64;
        ActorStats::add(&a.stats.agent_steps, s.cfg.num_envs as u64);
        if let Err(e) = s.record_steps(&step) {
            break Err(e);
        }
        if let Err(e) = s.emit_ready_and_finish_episodes(&a, &step) {
            break Err(e);
        }
        if !send_all(&mut s.out, &a.chunks) {
            break Ok(());
        }
    };
    // Hand over what is complete so far: partial chunks continue validly on the server.
    for c in &mut s.chunkers {
        c.flush(&mut s.out);
    }
    send_all(&mut s.out, &a.chunks);
    result
}

/// Sends the finished chunks; false once the replay sender is gone (shutting down).
fn send_all(out: &mut Vec<Chunk>, chunks: &mpsc::Sender<Chunk>) -> bool {
    for c in out.drain(..) {
        // Blocks while the queue is full: backpressure from a slow replay server.
        if chunks.blocking_send(c).is_err() {
            return false;
        }
    }
    true
}

impl ActingState {
    fn new(a: &Acting) -> Result<Self, ActorError> {
        let cfg = a.cfg.clone();
        tch::set_num_threads(cfg.torch_threads);
        let policy = QPolicy::from_safetensors(&a.first.safetensors, Some(&a.model), Device::Cpu)?;
        let version = a.first.version;
        policy.seed_noise(cfg.seed ^ (cfg.actor_index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        a.stats.weights_version.store(version, Ordering::Relaxed);
        let n = cfg.num_envs;
        let mut env_cfg = cfg.env.clone();
        // Distinct episodes across actors: env j of actor i gets seed base + i * n + j.
        env_cfg.seed = cfg.env.seed.wrapping_add((cfg.actor_index * n) as u64);
        let venv = VecEnv::new(&a.rom, &env_cfg, n, cfg.env_threads)?;
        let (h, w) = cfg.env.frame_hw();
        // Segment ids start from the clock so a restarted actor never reuses a live id.
        let seg0 = unix_ms() as u64 * 1000;
        let mut chunkers: Vec<StreamChunker> = (0..n)
            .map(|i| {
                StreamChunker::new(
                    stream_id(cfg.stream_base(), i),
                    seg0,
                    h as u32,
                    w as u32,
                    cfg.chunk_len,
                )
            })
            .collect();
        for (i, c) in chunkers.iter_mut().enumerate() {
            c.start_episode(venv.latest_frame(i));
        }
        let pull_every = match cfg.weight_sync {
            WeightSync::Steps { every } => Some(every),
            _ => None,
        };
        Ok(Self {
            noisy: matches!(cfg.exploration, Exploration::Noisy),
            frame_len: venv.frame_len(),
            num_actions: venv.action_count(),
            tracks: (0..n).map(|_| EnvTrack::default()).collect(),
            chunkers,
            log: EpisodeLog::open(&cfg)?,
            rng: Rng::new(cfg.seed ^ 0xAC70_0000 ^ cfg.actor_index as u64),
            pull_every,
            next_pull: pull_every.unwrap_or(u64::MAX),
            steps: 0,
            actions: vec![0usize; n],
            q_taken: vec![0f32; n],
            ready: Vec::new(),
            out: Vec::new(),
            ep_versions: vec![version; n],
            last_version_log: Instant::now(),
            venv,
            policy,
            version,
            cfg,
        })
    }

    /// Swaps in the newest weights the watch channel holds, if any.
    fn refresh_weights(&mut self, a: &mut Acting) {
        if !a.weights.has_changed().unwrap_or(false) {
            return;
        }
        let latest = a.weights.borrow_and_update().clone();
        let Some(snap) = latest.filter(|s| s.version != self.version) else {
            return;
        };
        match self.policy.load_safetensors(&snap.safetensors) {
            Ok(_) => {
                let version = snap.version;
                self.version = version;
                a.stats.weights_version.store(version, Ordering::Relaxed);
                ActorStats::add(&a.stats.weight_updates, 1);
                // Versions arrive many times a second: log one now and then so an operator
                // sees the actor follow the learner without a flood.
                if self.last_version_log.elapsed() >= VERSION_LOG_EVERY {
                    self.last_version_log = Instant::now();
                    tracing::info!(
                        version,
                        updates = a.stats.weight_updates.load(Ordering::Relaxed),
                        "acting with newer weights"
                    );
                } else {
                    tracing::debug!(version, "weights updated");
                }
            }
            Err(e) => {
                ActorStats::add(&a.stats.weights_refused, 1);
                let kept = self.version;
                tracing::error!(error = %e, version = snap.version, "cannot load weights, keeping version {kept}");
            }
        }
    }

    /// Under step-counted weight sync, asks the puller for weights every `every` steps.
    fn request_pull(&mut self, a: &Acting) {
        if self.steps >= self.next_pull {
            // A full slot means a pull is already pending.
            let _ = a.pull.try_send(());
            self.next_pull = self.steps + self.pull_every.unwrap_or(u64::MAX);
        }
    }

    /// Moves env `i`'s completed n-step transitions (with priorities when `priorities`)
    /// into its chunker; full chunks land in `out`.
    fn emit_ready(&mut self, a: &Acting, i: usize, priorities: bool) -> Result<(), ChunkError> {
        self.ready.clear();
        self.tracks[i].pop_ready(
            priorities,
            self.cfg.n_step as usize,
            self.cfg.gamma,
            &mut self.ready,
        );
        push_ready(
            &mut self.chunkers[i],
            &a.health,
            &a.stats,
            i,
            &self.ready,
            &mut self.out,
        )
    }

    /// One batched forward pass, then each env's action (epsilon-greedy, or greedy under
    /// noise); the same Q-values bootstrap the n-step priorities of steps waiting on them.
    fn choose_actions(&mut self, a: &Acting) -> Result<(), ActorError> {
        let (n, num_actions) = (self.cfg.num_envs, self.num_actions);
        let warm = self.steps < self.cfg.warmup_steps;
        let need_q = self.cfg.priorities || !warm;
        let q = if !need_q {
            Vec::new()
        } else {
            timed(&a.stats.times.inference_seconds, || {
                if self.noisy {
                    self.policy.act_noisy(self.venv.obs(), n)
                } else {
                    self.policy.act(self.venv.obs(), n)
                }
            })?
        };
        for i in 0..n {
            let row = if need_q {
                &q[i * num_actions..(i + 1) * num_actions]
            } else {
                &[][..]
            };
            if self.cfg.priorities && self.tracks[i].needs_bootstrap() {
                self.tracks[i].set_bootstrap(max_row(row).1);
                self.emit_ready(a, i, true)?;
            }
            let eps = if self.noisy && !warm {
                0.0
            } else {
                self.cfg.epsilon(self.steps, i)
            };
            let act = if warm {
                self.rng.below(num_actions)
            } else {
                explore(&mut self.rng, eps, num_actions).unwrap_or_else(|| max_row(row).0)
            };
            self.actions[i] = act;
            self.q_taken[i] = row.get(act).copied().unwrap_or(0.0);
        }
        Ok(())
    }

    /// Appends each env's step to its n-step track; truncated episodes bootstrap from
    /// their real last observation.
    fn record_steps(&mut self, step: &warpzone_env::VecStep) -> Result<(), ActorError> {
        let mut truncated_obs: Vec<u8> = Vec::new();
        let mut truncated_envs: Vec<usize> = Vec::new();
        for i in 0..self.cfg.num_envs {
            let end = StepEnd::from_flags(step.terminated[i], step.truncated[i]);
            let frame = match &step.final_obs[i] {
                Some(f) => f[f.len() - self.frame_len..].to_vec(),
                None => self.venv.latest_frame(i).to_vec(),
            };
            if end == StepEnd::Truncated
                && self.cfg.priorities
                && let Some(f) = &step.final_obs[i]
            {
                truncated_obs.extend_from_slice(f);
                truncated_envs.push(i);
            }
            self.tracks[i].push(PendingStep {
                action: self.actions[i] as u32,
                reward: step.rewards[i],
                end,
                frame,
                q_taken: self.q_taken[i],
                v_next: None,
                version: self.version,
            });
        }
        if !truncated_envs.is_empty() {
            // Truncation bootstraps from the real last observation, which the next forward
            // pass never sees (the env has already reset).
            let qt = self.policy.act(&truncated_obs, truncated_envs.len())?;
            let k = self.num_actions;
            for (j, &i) in truncated_envs.iter().enumerate() {
                self.tracks[i].set_bootstrap(max_row(&qt[j * k..(j + 1) * k]).1);
            }
        }
        Ok(())
    }

    /// Moves completed n-step transitions into chunks and records finished episodes.
    fn emit_ready_and_finish_episodes(
        &mut self,
        a: &Acting,
        step: &warpzone_env::VecStep,
    ) -> Result<(), ActorError> {
        for i in 0..self.cfg.num_envs {
            self.emit_ready(a, i, self.cfg.priorities)?;
            if let Some(ep) = step.episodes[i] {
                self.chunkers[i].start_episode(self.venv.latest_frame(i));
                self.finish_episode(a, i, ep)?;
            }
        }
        Ok(())
    }

    fn finish_episode(
        &mut self,
        a: &Acting,
        i: usize,
        ep: warpzone_env::EpisodeStats,
    ) -> Result<(), ActorError> {
        let rec = EpisodeRecord::of(&self.cfg, i, self.steps, ep, self.ep_versions[i]);
        a.stats.count_episode(&rec);
        self.ep_versions[i] = self.version;
        tracing::debug!(
            env = i,
            ret = rec.ret,
            length = rec.length,
            max_x = rec.max_x,
            flag = rec.flag,
            policy_version = rec.policy_version,
            "episode finished"
        );
        self.log.write(&rec)?;
        if a.episodes.try_send(rec).is_err() {
            ActorStats::add(&a.stats.episodes_unreported, 1);
        }
        Ok(())
    }
}

fn push_ready(
    chunker: &mut StreamChunker,
    health: &StreamHealth,
    stats: &ActorStats,
    env: usize,
    ready: &[ReadyStep],
    out: &mut Vec<Chunk>,
) -> Result<(), ChunkError> {
    for s in ready {
        if health.restart[env].swap(false, Ordering::Relaxed) {
            ActorStats::add(&stats.dropped_steps, chunker.restart_segment() as u64);
        }
        chunker.push(s, out)?;
    }
    Ok(())
}
