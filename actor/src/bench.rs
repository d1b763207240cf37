//! `warpzone bench actor`: agent steps/s of a whole actor (emulation, preprocessing, batched
//! inference, priorities, compression and streaming to an in-process replay server on
//! 127.0.0.1:0, weights from an in-process weight service), per core used.
//!
//! Cores used is the process's CPU affinity (`available_parallelism`), so run it under
//! `taskset -c 0` for the per-core figure the peer comparison uses.

use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use tch::{Device, nn};
use warpzone_common::batch::ObsShape;
use warpzone_emu::Rom;
use warpzone_env::EnvConfig;
use warpzone_env::config::ObsKind;
use warpzone_policy::model::{ModelConfig, QNetwork, encode_weights, snapshot};
use warpzone_policy::weights::{WeightService, WeightStore, WeightsSnapshot};

use crate::config::{ActorConfig, WeightSync};
use crate::stats::ActorStats;

/// Why the bench failed.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// Building the env, model, runtime or in-process services failed.
    #[error("bench setup failed: {0}")]
    Setup(String),
    /// The actor under test failed.
    #[error("actor failed during the bench: {0}")]
    Actor(#[from] crate::actor::ActorError),
}

/// Which network the bench acts with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BenchModel {
    /// Nature CNN on 4x84x84 grayscale pixels (the default).
    Nature,
    /// MLP (256, 256) on the 4x13x16 tiles grid.
    TilesMlp,
}

/// What `warpzone bench actor` measures and for how long.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BenchOptions {
    /// Models to measure, in order; the report's headline is the first.
    pub models: Vec<BenchModel>,
    /// Vectorised envs of the actor under test.
    pub num_envs: usize,
    /// Threads stepping the envs.
    pub env_threads: usize,
    /// libtorch intra-op threads for inference.
    pub torch_threads: i32,
    /// Measured seconds per model (after `warmup_s`).
    pub seconds: f64,
    /// Seconds of unmeasured warm-up per model, after the first agent step.
    pub warmup_s: f64,
}

impl Default for BenchOptions {
    fn default() -> Self {
        BenchOptions {
            models: vec![BenchModel::Nature, BenchModel::TilesMlp],
            num_envs: 16,
            env_threads: 1,
            torch_threads: 1,
            seconds: 10.0,
            warmup_s: 2.0,
        }
    }
}

/// One model's measurement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchResult {
    /// The network acted with.
    pub model: BenchModel,
    /// Vectorised envs of the actor.
    pub num_envs: usize,
    /// Agent steps in the measured window, all envs together.
    pub agent_steps: u64,
    /// Length of the measured window, in seconds.
    pub seconds: f64,
    /// All cores together.
    pub agent_steps_per_s_total: f64,
    /// Agent steps per second per core.
    pub agent_steps_per_s: f64,
    /// NES frames per second, all cores together (`agent_steps_per_s_total * frame_skip`).
    pub frames_per_s: f64,
    /// Steps the replay server acknowledged over the whole run (warm-up included).
    pub steps_acked: u64,
    /// Replay items created over the whole run (warm-up included).
    pub items_acked: u64,
}

/// What `warpzone bench actor` reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchReport {
    /// Agent steps/s per core of the first model (the Nature CNN by default).
    pub agent_steps_per_s: f64,
    /// Cores used: the process's CPU affinity (`available_parallelism`).
    pub cores: usize,
    /// One result per model, in `BenchOptions::models` order.
    pub results: Vec<BenchResult>,
}

fn env_for(model: BenchModel) -> EnvConfig {
    let mut e = EnvConfig::default();
    if model == BenchModel::TilesMlp {
        e.observation = ObsKind::Tiles;
    }
    e
}

fn model_for(model: BenchModel, env: &EnvConfig, actions: usize) -> ModelConfig {
    let (h, w) = env.frame_hw();
    let obs = ObsShape {
        stack: env.stack,
        height: h,
        width: w,
    };
    match model {
        BenchModel::Nature => ModelConfig::nature(obs, actions),
        BenchModel::TilesMlp => ModelConfig::mlp(obs, actions, vec![256, 256], 1.0 / 255.0),
    }
}

/// Version-0 weights of a freshly initialised network.
pub fn initial_weights(model: &ModelConfig) -> Result<WeightsSnapshot, String> {
    let vs = nn::VarStore::new(Device::Cpu);
    let _net = QNetwork::new(&vs.root(), model).map_err(|e| e.to_string())?;
    let tensors = snapshot(&vs, "").map_err(|e| e.to_string())?;
    let bytes = encode_weights(&tensors, model, 0).map_err(|e| e.to_string())?;
    Ok(WeightsSnapshot::new(0, 0, model.clone(), bytes))
}

async fn one(
    opts: &BenchOptions,
    model: BenchModel,
    rom: &Rom,
    cores: usize,
) -> Result<BenchResult, BenchError> {
    let setup = |e: &dyn std::fmt::Display| BenchError::Setup(e.to_string());
    let env = env_for(model);
    let actions = env.actions.build().map_err(|e| setup(&e))?.len();
    let mc = model_for(model, &env, actions);

    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let services = BenchServices::start(&env, &mc, stop_rx).await?;
    let replay_cfg = &services.replay_cfg;
    let (raddr, waddr) = (services.replay_addr, services.weights_addr);
    let cfg = ActorConfig {
        num_envs: opts.num_envs,
        env_threads: opts.env_threads,
        torch_threads: opts.torch_threads,
        replay_addr: raddr.to_string(),
        learner_addr: waddr.to_string(),
        weight_sync: WeightSync::Steps { every: 400 },
        n_step: replay_cfg.n_step,
        gamma: replay_cfg.gamma,
        env: env.clone(),
        ..Default::default()
    };
    let stats = Arc::new(ActorStats::default());
    let total = Duration::from_secs_f64(opts.warmup_s + opts.seconds);
    let start = Instant::now();
    let watcher = {
        let stats = stats.clone();
        let warm = Duration::from_secs_f64(opts.warmup_s);
        tokio::spawn(async move {
            // Wait until the actor is stepping, then measure a window of wall time.
            until_stepping(&stats).await;
            tokio::time::sleep(warm).await;
            let (t0, n0) = (Instant::now(), ActorStats::get(&stats.agent_steps));
            (t0, n0)
        })
    };
    let shutdown = {
        let stats = stats.clone();
        async move {
            until_stepping(&stats).await;
            tokio::time::sleep(total).await;
        }
    };
    let measured_end = Arc::new(std::sync::Mutex::new(None::<(Instant, u64)>));
    let end_slot = measured_end.clone();
    let stats2 = stats.clone();
    let shutdown = async move {
        shutdown.await;
        *end_slot.lock().unwrap_or_else(|p| p.into_inner()) =
            Some((Instant::now(), ActorStats::get(&stats2.agent_steps)));
    };
    let summary = crate::actor::run_actor_with(cfg, rom.clone(), stats.clone(), shutdown).await?;
    let _ = stop_tx.send(true);
    let _ = services.replay.await;
    let _ = services.weights.await;
    let (t0, n0) = watcher.await.map_err(|e| setup(&e))?;
    let (t1, n1) = measured_end
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .unwrap_or((Instant::now(), summary.agent_steps));
    let secs = t1.saturating_duration_since(t0).as_secs_f64().max(1e-9);
    let steps = n1.saturating_sub(n0);
    let total_rate = steps as f64 / secs;
    tracing::info!(
        ?model,
        secs = start.elapsed().as_secs_f64(),
        rate = total_rate,
        "bench model done"
    );
    Ok(BenchResult {
        model,
        num_envs: opts.num_envs,
        agent_steps: steps,
        seconds: secs,
        agent_steps_per_s_total: total_rate,
        agent_steps_per_s: total_rate / cores as f64,
        frames_per_s: total_rate * f64::from(env.frame_skip),
        steps_acked: summary.steps_acked,
        items_acked: summary.items_acked,
    })
}

/// Runs the bench on its own tokio runtime (call from a plain thread, not inside tokio).
pub fn run(opts: &BenchOptions, rom: &Rom) -> Result<BenchReport, BenchError> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(|e| BenchError::Setup(e.to_string()))?;
    let mut results = Vec::new();
    for &m in &opts.models {
        results.push(rt.block_on(one(opts, m, rom, cores))?);
    }
    Ok(BenchReport {
        agent_steps_per_s: results.first().map_or(0.0, |r| r.agent_steps_per_s),
        cores,
        results,
    })
}

/// The replay server and weight service an actor under test streams to, on loopback.
struct BenchServices {
    replay_cfg: warpzone_replay::ReplayConfig,
    replay_addr: std::net::SocketAddr,
    weights_addr: std::net::SocketAddr,
    replay: tokio::task::JoinHandle<
        Result<warpzone_replay::server::ServeSummary, warpzone_replay::server::ServerError>,
    >,
    weights: tokio::task::JoinHandle<Result<(), warpzone_policy::weights::WeightsError>>,
}

impl BenchServices {
    async fn start(
        env: &EnvConfig,
        mc: &ModelConfig,
        stop_rx: tokio::sync::watch::Receiver<bool>,
    ) -> Result<Self, BenchError> {
        let setup = |e: &dyn std::fmt::Display| BenchError::Setup(e.to_string());
        let (h, w) = env.frame_hw();
        let mut replay_cfg = warpzone_replay::ReplayConfig {
            capacity: 200_000,
            byte_budget: 2_000_000_000,
            ..Default::default()
        };
        replay_cfg.obs = ObsShape {
            stack: env.stack,
            height: h,
            width: w,
        };
        let rl = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .map_err(|e| setup(&e))?;
        let raddr = rl.local_addr().map_err(|e| setup(&e))?;
        let mut s1 = stop_rx.clone();
        let replay = tokio::spawn(warpzone_replay::server::serve(
            replay_cfg.clone(),
            rl,
            async move {
                let _ = s1.wait_for(|s| *s).await;
            },
        ));
        let store = WeightStore::new();
        store.publish(initial_weights(mc).map_err(|e| setup(&e))?);
        let svc = WeightService::new(
            store,
            warpzone_policy::weights::StatsTracker::new(Arc::new(())),
        );
        let wl = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .map_err(|e| setup(&e))?;
        let waddr = wl.local_addr().map_err(|e| setup(&e))?;
        let mut s2 = stop_rx.clone();
        let weights = tokio::spawn(warpzone_policy::weights::serve(wl, svc, async move {
            let _ = s2.wait_for(|s| *s).await;
        }));
        Ok(Self {
            replay_cfg,
            replay_addr: raddr,
            weights_addr: waddr,
            replay,
            weights,
        })
    }
}

/// Resolves once the actor has taken its first step (setup and first weights are done).
async fn until_stepping(stats: &ActorStats) {
    let mut tick = tokio::time::interval(Duration::from_millis(20));
    loop {
        tick.tick().await;
        if ActorStats::get(&stats.agent_steps) > 0 {
            break;
        }
    }
}
