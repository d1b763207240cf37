//! The actor: one acting thread owns the policy and the vectorised envs (emulation and
//! inference, no tokio); tokio tasks do the network I/O. Bounded channels connect them:
//! chunks to the replay sender (acting waits when it is full), episode records to the stats
//! reporter (dropped and counted when full), weights through a watch channel (newest only).

use std::future::Future;
use std::io::Write;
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
use warpzone_policy::Exploration;
use warpzone_policy::QPolicy;
use warpzone_policy::model::{ModelConfig, ModelError};
use warpzone_policy::weights::WeightsSnapshot;
use warpzone_replay::chunk::{Chunk, ChunkError};

use crate::config::{ActorConfig, ConfigError, WeightSync};
use crate::net::{self, NetError, ReplayExpect, StreamHealth};
use crate::stats::{ActorStats, ActorSummary, EpisodeRecord};
use crate::transitions::{EnvTrack, PendingStep, ReadyStep, StreamChunker};
use warpzone_common::rng::Rng;

#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Net(#[from] NetError),
    #[error("environment: {0}")]
    Env(#[from] warpzone_env::EnvError),
    #[error("policy: {0}")]
    Model(#[from] ModelError),
    #[error("building a chunk failed: {0}")]
    Chunk(#[from] ChunkError),
    #[error("cannot write the episode log {path}: {source}")]
    EpisodeLog {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("cannot start the acting thread: {0}")]
    Spawn(std::io::Error),
    #[error("the acting thread panicked: see the log above")]
    Panicked,
}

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
    let actor_id = config.actor_id();
    let span = tracing::info_span!("actor", actor = %actor_id);
    let start = Instant::now();
    let (stop_tx, stop_rx) = watch::channel(false);
    tokio::pin!(shutdown);

    // Weights first: the model they are for decides whether this actor can run at all.
    let (client, snap) = tokio::select! {
        r = net::first_weights(&config.learner_addr, &config.backoff, stop_rx.clone()) => r?,
        _ = &mut shutdown => return Ok(ActorSummary::from_stats(actor_id, &stats, start.elapsed().as_secs_f64())),
    };
    let (fh, fw) = config.env.frame_hw();
    let actions = config.env.actions.build()?.len();
    net::check_model(
        &config.learner_addr,
        &snap.model_config,
        config.model.as_ref(),
        (config.env.stack, fh, fw),
        actions,
    )?;
    let model = snap.model_config.clone();
    tracing::info!(parent: &span, version = snap.version, model = %model.to_json(), "first weights received");

    let expect = ReplayExpect {
        stack: config.env.stack as u32,
        height: fh as u32,
        width: fw as u32,
        n_step: config.n_step,
        gamma: config.gamma,
    };
    let health = Arc::new(StreamHealth::new(
        config.num_envs,
        stream_id(config.stream_base(), 0),
    ));
    let (chunk_tx, chunk_rx) = mpsc::channel::<Chunk>(config.queue_chunks);
    let (ep_tx, ep_rx) = mpsc::channel::<EpisodeRecord>(1024);
    let (pull_tx, pull_rx) = mpsc::channel::<()>(1);
    let first_version = snap.version;
    let (w_tx, w_rx) = watch::channel::<Option<Arc<WeightsSnapshot>>>(None);
    let (hard_tx, hard_rx) = watch::channel(false);

    let sender = tokio::spawn(
        net::replay_sender(
            config.clone(),
            expect,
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
            first_version,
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
    let (done_tx, done_rx) = tokio::sync::oneshot::channel();
    {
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
        let span = span.clone();
        std::thread::Builder::new()
            .name(format!("{actor_id}-act"))
            .spawn(move || {
                let _e = span.enter();
                let r = acting_loop(ctx);
                let _ = done_tx.send(r);
            })
            .map_err(ActorError::Spawn)?;
    }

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
        None => {
            let limit = Duration::from_secs_f64(config.shutdown_timeout_s);
            match tokio::time::timeout(limit, &mut sender).await {
                Ok(r) => r,
                Err(_) => {
                    tracing::warn!(parent: &span, seconds = config.shutdown_timeout_s, "replay flush timed out; unacknowledged chunks are counted as unconfirmed");
                    let _ = hard_tx.send(true);
                    sender.await
                }
            }
        }
    };
    let _ = weights.await;
    let _ = tokio::time::timeout(Duration::from_secs(2), reporter).await;
    let summary = ActorSummary::from_stats(actor_id, &stats, start.elapsed().as_secs_f64());
    match sender_result {
        Ok(Err(e)) => return Err(e.into()),
        Err(_) => return Err(ActorError::Panicked),
        Ok(Ok(())) => {}
    }
    acting.map_err(|_| ActorError::Panicked)??;
    tracing::info!(parent: &span, steps = summary.agent_steps, acked = summary.steps_acked, dropped = summary.dropped_steps, resent = summary.resent_chunks, unconfirmed = summary.unconfirmed_steps, "actor finished");
    Ok(summary)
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

fn acting_loop(mut a: Acting) -> Result<(), ActorError> {
    let cfg = a.cfg.clone();
    tch::set_num_threads(cfg.torch_threads);
    let mut policy = QPolicy::from_safetensors(&a.first.safetensors, Some(&a.model), Device::Cpu)?;
    let mut version = a.first.version;
    policy.seed_noise(cfg.seed ^ (cfg.actor_index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    a.stats.weights_version.store(version, Ordering::Relaxed);
    let noisy = matches!(cfg.exploration, Exploration::Noisy);

    let n = cfg.num_envs;
    let mut env_cfg = cfg.env.clone();
    // Distinct episodes across actors: env j of actor i gets seed base + i * n + j.
    env_cfg.seed = cfg.env.seed.wrapping_add((cfg.actor_index * n) as u64);
    let mut venv = VecEnv::new(&a.rom, &env_cfg, n, cfg.env_threads)?;
    let frame_len = venv.frame_len();
    let num_actions = venv.action_count();
    let (h, w) = cfg.env.frame_hw();
    let mut tracks: Vec<EnvTrack> = (0..n).map(|_| EnvTrack::default()).collect();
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
    let mut log = match &cfg.episodes_log {
        Some(p) => {
            let f = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(p)
                .map_err(|source| ActorError::EpisodeLog {
                    path: p.clone(),
                    source,
                })?;
            Some((p.clone(), std::io::BufWriter::new(f)))
        }
        None => None,
    };
    let mut rng = Rng::new(cfg.seed ^ 0xAC70_0000 ^ cfg.actor_index as u64);
    let nstep = cfg.n_step as usize;
    let pull_every = match cfg.weight_sync {
        WeightSync::Steps { every } => Some(every),
        _ => None,
    };
    let mut next_pull = pull_every.unwrap_or(u64::MAX);
    let mut steps: u64 = 0;
    let mut actions = vec![0usize; n];
    let mut q_taken = vec![0f32; n];
    let mut ready: Vec<ReadyStep> = Vec::new();
    let mut out: Vec<Chunk> = Vec::new();
    let mut ep_versions = vec![version; n];

    let send_all = |out: &mut Vec<Chunk>, chunks: &mpsc::Sender<Chunk>| -> bool {
        for c in out.drain(..) {
            // Blocks while the queue is full: backpressure from a slow replay server.
            if chunks.blocking_send(c).is_err() {
                return false;
            }
        }
        true
    };

    let mut last_version_log = Instant::now();
    let result: Result<(), ActorError> = 'run: loop {
        if a.stop.load(Ordering::Relaxed) || cfg.max_steps.is_some_and(|m| steps >= m) {
            break Ok(());
        }
        if a.weights.has_changed().unwrap_or(false) {
            let latest = a.weights.borrow_and_update().clone();
            if let Some(s) = latest
                && s.version != version
            {
                match policy.load_safetensors(&s.safetensors) {
                    Ok(_) => {
                        version = s.version;
                        a.stats.weights_version.store(version, Ordering::Relaxed);
                        ActorStats::add(&a.stats.weight_updates, 1);
                        // Versions arrive many times a second: log one now and then so an
                        // operator sees the actor follow the learner without a flood.
                        if last_version_log.elapsed() >= VERSION_LOG_EVERY {
                            last_version_log = Instant::now();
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
                        tracing::error!(error = %e, version = s.version, "cannot load weights, keeping version {version}");
                    }
                }
            }
        }
        if steps >= next_pull {
            // A full slot means a pull is already pending.
            let _ = a.pull.try_send(());
            next_pull = steps + pull_every.unwrap_or(u64::MAX);
        }

        let warm = steps < cfg.warmup_steps;
        let need_q = cfg.priorities || !warm;
        let q = if need_q {
            let obs = venv.obs();
            if noisy {
                policy.act_noisy(obs, n)?
            } else {
                policy.act(obs, n)?
            }
        } else {
            Vec::new()
        };
        for i in 0..n {
            let row = if need_q {
                &q[i * num_actions..(i + 1) * num_actions]
            } else {
                &[][..]
            };
            if cfg.priorities && tracks[i].needs_bootstrap() {
                tracks[i].set_bootstrap(max_row(row).1);
                ready.clear();
                tracks[i].pop_ready(true, nstep, cfg.gamma, &mut ready);
                if let Err(e) =
                    push_ready(&mut chunkers[i], &a.health, &a.stats, i, &ready, &mut out)
                {
                    break 'run Err(e.into());
                }
            }
            let eps = if noisy && !warm {
                0.0
            } else {
                cfg.epsilon(steps, i)
            };
            let act = if warm || rng.next_f64() < eps {
                rng.below(num_actions)
            } else {
                max_row(row).0
            };
            actions[i] = act;
            q_taken[i] = row.get(act).copied().unwrap_or(0.0);
        }
        if !send_all(&mut out, &a.chunks) {
            break Ok(());
        }

        let step = match venv.step(&actions) {
            Ok(s) => s.clone(),
            Err(e) => break Err(e.into()),
        };
        steps += n as u64;
        ActorStats::add(&a.stats.agent_steps, n as u64);

        let mut truncated_obs: Vec<u8> = Vec::new();
        let mut truncated_envs: Vec<usize> = Vec::new();
        for i in 0..n {
            let end = StepEnd::from_flags(step.terminated[i], step.truncated[i]);
            let frame = match &step.final_obs[i] {
                Some(f) => f[f.len() - frame_len..].to_vec(),
                None => venv.latest_frame(i).to_vec(),
            };
            if end == StepEnd::Truncated
                && cfg.priorities
                && let Some(f) = &step.final_obs[i]
            {
                truncated_obs.extend_from_slice(f);
                truncated_envs.push(i);
            }
            tracks[i].push(PendingStep {
                action: actions[i] as u32,
                reward: step.rewards[i],
                end,
                frame,
                q_taken: q_taken[i],
                v_next: None,
                version,
            });
        }
        if !truncated_envs.is_empty() {
            // Truncation bootstraps from the real last observation, which the next forward
            // pass never sees (the env has already reset).
            let qt = policy.act(&truncated_obs, truncated_envs.len())?;
            for (k, &i) in truncated_envs.iter().enumerate() {
                tracks[i].set_bootstrap(max_row(&qt[k * num_actions..(k + 1) * num_actions]).1);
            }
        }
        for i in 0..n {
            ready.clear();
            tracks[i].pop_ready(cfg.priorities, nstep, cfg.gamma, &mut ready);
            if let Err(e) = push_ready(&mut chunkers[i], &a.health, &a.stats, i, &ready, &mut out) {
                break 'run Err(e.into());
            }
            if let Some(ep) = step.episodes[i] {
                chunkers[i].start_episode(venv.latest_frame(i));
                ActorStats::add(&a.stats.episodes, 1);
                let rec = EpisodeRecord {
                    actor_id: cfg.actor_id(),
                    env: i,
                    unix_ms: unix_ms(),
                    actor_step: steps,
                    ret: f64::from(ep.ret),
                    length: u64::from(ep.length),
                    max_x: ep.max_x,
                    flag: ep.flag,
                    world: ep.world,
                    stage: ep.stage,
                    frames: ep.frames,
                    policy_version: ep_versions[i],
                    terminated: ep.terminated,
                    truncated: ep.truncated,
                };
                ep_versions[i] = version;
                tracing::debug!(
                    env = i,
                    ret = rec.ret,
                    length = rec.length,
                    max_x = rec.max_x,
                    flag = rec.flag,
                    policy_version = rec.policy_version,
                    "episode finished"
                );
                if let Some((path, f)) = log.as_mut()
                    && let Err(source) = serde_json::to_writer(&mut *f, &rec)
                        .map_err(std::io::Error::from)
                        .and_then(|_| {
                            f.write_all(b"\n")?;
                            f.flush()
                        })
                {
                    break 'run Err(ActorError::EpisodeLog {
                        path: path.clone(),
                        source,
                    });
                }
                if a.episodes.try_send(rec).is_err() {
                    ActorStats::add(&a.stats.episodes_unreported, 1);
                }
            }
        }
        if !send_all(&mut out, &a.chunks) {
            break Ok(());
        }
    };
    // Hand over what is complete so far: partial chunks continue validly on the server.
    for c in &mut chunkers {
        c.flush(&mut out);
    }
    send_all(&mut out, &a.chunks);
    result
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
