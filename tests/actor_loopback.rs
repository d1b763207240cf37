//! A replay server, a learner and two actors on loopback, CPU only, tiles observation and a
//! small MLP: replay grows, the learner updates, actors pick up newer weights, an evaluator
//! fetches weights over gRPC and writes its report; a killed actor loses nothing the server
//! acknowledged, and a replay restart is survived without storing anything twice.

use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use tokio::net::TcpListener;
use tokio::sync::watch;
use warpzone_actor::eval::{self, Baseline, CurveSources, EvalConfig, PolicySource};
use warpzone_actor::{ActorConfig, ActorStats, Backoff, WeightSync};
use warpzone_common::batch::ObsShape;
use warpzone_env::EnvConfig;
use warpzone_learner::LearnerConfig;
use warpzone_learner::config::TargetSync;
use warpzone_policy::Exploration;
use warpzone_policy::model::ModelConfig;
use warpzone_policy::weights::{StatsTracker, WeightService, WeightStore};
use warpzone_replay::ReplayConfig;
use warpzone_replay::client::ReplayClient;

#[path = "rom_support.rs"]
mod rom_support;
use rom_support::rom;

#[path = "tiles_support.rs"]
mod tiles_support;

// Short episodes so episode stats and episode-end chunks show up quickly.
fn env_cfg() -> EnvConfig {
    tiles_support::tiles_env(40)
}

fn model(actions: usize) -> ModelConfig {
    tiles_support::tiles_mlp(actions, 32)
}

fn replay_cfg() -> ReplayConfig {
    let mut c = ReplayConfig {
        capacity: 20_000,
        byte_budget: 200_000_000,
        n_step: 3,
        gamma: 0.99,
        ..Default::default()
    };
    c.obs = ObsShape {
        stack: 4,
        height: 13,
        width: 16,
    };
    c.rate_limiter.min_size = 32;
    c
}

fn learner_cfg(tb: PathBuf) -> LearnerConfig {
    let mut c = LearnerConfig::preset("ddqn").expect("preset");
    c.model = model(5);
    c.device = "cpu".into();
    c.threads = Some(1);
    c.algo.n_step = 3;
    c.replay.batch_size = 16;
    c.replay.samplers = 1;
    c.replay.prefetch = 2;
    c.publish_every = 5;
    c.target = TargetSync::Hard { every: 20 };
    c.metrics.log_dir = Some(tb);
    c.metrics.log_every = 5;
    c.checkpoint.dir = None;
    c
}

fn actor_cfg(index: usize, replay: SocketAddr, learner: SocketAddr, log: PathBuf) -> ActorConfig {
    ActorConfig {
        actor_index: index,
        actors: 2,
        num_envs: 2,
        env_threads: 1,
        replay_addr: replay.to_string(),
        learner_addr: learner.to_string(),
        weight_sync: if index == 0 {
            WeightSync::Steps { every: 16 }
        } else {
            WeightSync::Watch
        },
        exploration: Exploration::ApeX {
            base: 0.4,
            alpha: 7.0,
        },
        warmup_steps: 16,
        n_step: 3,
        gamma: 0.99,
        chunk_len: 8,
        max_in_flight: 4,
        queue_chunks: 8,
        backoff: Backoff {
            initial_ms: 20,
            max_ms: 200,
            max_attempts: None,
        },
        episodes_log: Some(log),
        seed: index as u64,
        env: env_cfg(),
        ..ActorConfig::default()
    }
}

/// Polls `cond` until it holds or `limit` passes (waiting on a condition, not a sleep).
async fn wait_for<F, Fut>(what: &str, limit: Duration, mut cond: F) -> Result<()>
where
    F: FnMut() -> Fut,
    Fut: Future<Output = bool>,
{
    let start = Instant::now();
    while !cond().await {
        if start.elapsed() > limit {
            bail!("timed out after {limit:?} waiting for {what}");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    Ok(())
}

async fn replay_info(addr: SocketAddr) -> Option<warpzone_proto::v1::InfoResponse> {
    ReplayClient::connect(addr.to_string())
        .await
        .ok()?
        .info()
        .await
        .ok()
}

fn stop_future(rx: &watch::Receiver<bool>) -> impl Future<Output = ()> + Send + 'static {
    let mut rx = rx.clone();
    async move {
        let _ = rx.wait_for(|s| *s).await;
    }
}

const LIMIT: Duration = Duration::from_secs(60);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_learner_two_actors_and_an_evaluator_on_loopback() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let rom = rom();
    // Reserve the replay port but start the server only after the actors: they must wait
    // for it with backoff instead of failing.
    let replay_addr = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?;
    let (stop_tx, stop_rx) = watch::channel(false);

    let learner_listener = TcpListener::bind("127.0.0.1:0").await?;
    let learner_addr = learner_listener.local_addr()?;
    let shared = warpzone_learner::Shared::new();
    let tb = dir.path().join("tb");
    let lcfg = learner_cfg(tb.clone());
    let connector = warpzone_learner::replay::GrpcReplay::new(
        &replay_addr.to_string(),
        &lcfg,
        tokio::runtime::Handle::current(),
        shared.stop.clone(),
    );
    let learner = tokio::spawn(warpzone_learner::run_with(
        lcfg,
        Arc::new(connector),
        warpzone_learner::Listeners {
            weights: learner_listener,
            metrics: None,
        },
        shared.clone(),
        stop_future(&stop_rx),
    ));

    let logs = [dir.path().join("a0.jsonl"), dir.path().join("a1.jsonl")];
    let stats: Vec<Arc<ActorStats>> = (0..2).map(|_| Arc::new(ActorStats::default())).collect();
    // Actor 0's metrics endpoint, as `warpzone actor --metrics-listen` serves it.
    let metrics_listener = TcpListener::bind("127.0.0.1:0").await?;
    let metrics_addr = metrics_listener.local_addr()?;
    let metrics_server = tokio::spawn(warpzone_telemetry::metrics::serve(
        metrics_listener,
        Arc::new(warpzone_actor::metrics::registry(stats[0].clone())),
        stop_future(&stop_rx),
    ));
    let mut actors = Vec::new();
    for i in 0..2 {
        let cfg = actor_cfg(i, replay_addr, learner_addr, logs[i].clone());
        actors.push(tokio::spawn(warpzone_actor::run_actor_with(
            cfg,
            rom.clone(),
            stats[i].clone(),
            stop_future(&stop_rx),
        )));
    }

    let (rstop_tx, rstop_rx) = watch::channel(false);
    let replay = tokio::spawn(warpzone_replay::server::serve(
        replay_cfg(),
        TcpListener::bind(replay_addr).await?,
        stop_future(&rstop_rx),
    ));

    wait_for("replay to grow", LIMIT, || async {
        replay_info(replay_addr).await.is_some_and(|i| i.size >= 64)
    })
    .await?;
    wait_for("learner updates", LIMIT, || async {
        shared.metrics.updates.get() >= 10
    })
    .await?;
    wait_for("both actors on newer weights", LIMIT, || async {
        stats
            .iter()
            .all(|s| ActorStats::get(&s.weights_version) > 0)
    })
    .await?;
    wait_for("episode reports", LIMIT, || async {
        stats
            .iter()
            .all(|s| ActorStats::get(&s.episodes_reported) > 0)
    })
    .await?;

    // Its /metrics over a real socket: steps taken, forward passes and env steps timed.
    let text = scrape(metrics_addr).await?;
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    assert!(
        sample(&text, "warpzone_actor_agent_steps_total").is_some_and(|n| n > 0.0),
        "{text}"
    );
    assert!(
        sample(&text, "warpzone_actor_inference_seconds_count").is_some_and(|n| n > 0.0),
        "{text}"
    );
    assert!(
        sample(&text, "warpzone_actor_env_step_seconds_count").is_some_and(|n| n > 0.0),
        "{text}"
    );
    assert!(
        sample(&text, "warpzone_actor_episodes_total").is_some_and(|n| n > 0.0),
        "{text}"
    );
    assert!(
        sample(&text, "warpzone_actor_chunks_sent_total").is_some_and(|n| n > 0.0),
        "{text}"
    );
    assert!(
        sample(&text, "warpzone_actor_weights_version").is_some_and(|v| v > 0.0),
        "{text}"
    );

    // Kill actor 1 mid-stream (drop its future: no graceful flush). Everything it saw
    // acknowledged must be in the server's counts; at most its in-flight chunks more.
    let before_kill = replay_info(replay_addr).await.context("info")?;
    actors[1].abort();
    let _ = (&mut actors[1]).await;
    let acked_1 = ActorStats::get(&stats[1].items_acked);
    // Actor 0 keeps streaming: read its acknowledgements before asking the server, so the
    // server's count can only be ahead of them.
    let acked_0 = ActorStats::get(&stats[0].items_acked);
    let after_kill = replay_info(replay_addr).await.context("info")?;
    assert!(after_kill.inserts_total >= before_kill.inserts_total);
    assert!(
        after_kill.inserts_total >= acked_0 + acked_1,
        "server has {} items, actors saw {} + {} acknowledged",
        after_kill.inserts_total,
        acked_0,
        acked_1
    );
    // The survivor keeps streaming.
    let base = after_kill.inserts_total;
    wait_for("actor 0 to keep streaming", LIMIT, || async {
        replay_info(replay_addr)
            .await
            .is_some_and(|i| i.inserts_total > base + 16)
    })
    .await?;

    // The evaluator takes weights from the learner over gRPC and writes its report with the
    // training curves from the actors' episode logs and the learner's event files.
    let out = dir.path().join("eval");
    let ecfg = EvalConfig {
        policy: PolicySource::Learner {
            addr: format!("http://{learner_addr}"),
            version: None,
        },
        episodes: 3,
        num_envs: 3,
        env: env_cfg(),
        baseline: Baseline::Random,
        out_dir: Some(out.clone()),
        gif_max_frames: 20,
        curves: CurveSources {
            episodes: logs.to_vec(),
            tensorboard_dir: Some(tb.clone()),
        },
        report_to_learner: true,
        ..EvalConfig::default()
    };
    let eval_metrics = eval::EvalMetrics::default();
    let report =
        eval::run_eval_with(ecfg, rom.clone(), &eval_metrics, std::future::pending()).await?;
    assert_eq!(report.episodes, 3);
    let text = warpzone_telemetry::metrics::render(&eval_metrics.registry())?;
    assert_eq!(
        sample(&text, "warpzone_evaluator_evaluations_total"),
        Some(1.0),
        "{text}"
    );
    assert_eq!(
        sample(&text, "warpzone_evaluator_episodes_total"),
        Some(3.0),
        "{text}"
    );
    assert_eq!(
        sample(&text, "warpzone_evaluator_weights_version"),
        report.version.map(|v| v as f64),
        "{text}"
    );
    assert_eq!(
        sample(&text, "warpzone_evaluator_reward_mean"),
        Some(report.reward.mean),
        "{text}"
    );
    assert_eq!(
        sample(&text, "warpzone_evaluator_evaluation_seconds_count"),
        Some(1.0),
        "{text}"
    );
    assert!(report.version.is_some());
    assert!(report.welch.is_some() && report.baseline.is_some());
    for f in [
        "report.json",
        "report.md",
        "best.gif",
        "worst.gif",
        "reward.png",
        "length.png",
    ] {
        assert!(
            out.join(f).exists(),
            "{f} missing; files: {:?}",
            report.files
        );
    }
    let md = std::fs::read_to_string(out.join("report.md"))?;
    assert!(md.contains("Welch") && md.contains("win rate"), "{md}");
    assert!(
        shared.stats.eval_summary().count >= 3,
        "evaluation episodes reach the learner"
    );

    // Restart the replay server on the same port: actor 0 reconnects with backoff and the new
    // server fills again, with nothing stored twice.
    let _ = rstop_tx.send(true);
    replay.await??;
    let reconnects = ActorStats::get(&stats[0].reconnects);
    let (rstop_tx, rstop_rx) = watch::channel(false);
    let replay = tokio::spawn(warpzone_replay::server::serve(
        replay_cfg(),
        TcpListener::bind(replay_addr).await?,
        stop_future(&rstop_rx),
    ));
    wait_for("actor 0 to reconnect", LIMIT, || async {
        ActorStats::get(&stats[0].reconnects) > reconnects
    })
    .await?;
    wait_for("the new server to fill", LIMIT, || async {
        replay_info(replay_addr)
            .await
            .is_some_and(|i| i.inserts_total >= 16)
    })
    .await?;

    // Graceful shutdown: the actor flushes, so the new server holds exactly what it acked
    // after the restart.
    let _ = stop_tx.send(true);
    let summary = actors.remove(0).await??;
    let fresh = replay_info(replay_addr).await.context("info")?;
    eprintln!(
        "actor 0: {summary:?}\nnew server: size {} inserts {}; eval reward {:.2} vs random {:?}, welch {:?}",
        fresh.size,
        fresh.inserts_total,
        report.reward.mean,
        report.baseline.as_ref().map(|b| b.reward.mean),
        report.welch
    );
    // The flush at shutdown waits for every ack, so the new server holds exactly what this
    // connection acknowledged: nothing resent twice, nothing acknowledged and lost.
    if summary.reconnects == reconnects + 1 {
        assert_eq!(
            fresh.inserts_total,
            ActorStats::get(&stats[0].items_acked_connection),
            "{summary:?}"
        );
    } else {
        assert!(
            fresh.inserts_total >= ActorStats::get(&stats[0].items_acked_connection),
            "{summary:?}"
        );
    }
    // The actor meets the outage on a send or a flush with chunks in hand, so some chunk
    // either waited for the new server (resent) or was given up and counted. Which one
    // depends on where in an episode the server stopped: a resent chunk that opens a new
    // episode is accepted by the fresh server and nothing is dropped.
    assert!(
        summary.resent_chunks
            + summary.dropped_steps
            + summary.unconfirmed_steps
            + summary.abandoned_steps
            > 0,
        "the outage is accounted for: {summary:?}"
    );
    let _ = rstop_tx.send(true);
    replay.await??;
    let learned = learner.await??;
    assert!(learned.updates >= 10);
    metrics_server.await?;
    Ok(())
}

/// One `GET /metrics`, read until the server closes.
async fn scrape(addr: SocketAddr) -> Result<String> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut sock = tokio::net::TcpStream::connect(addr).await?;
    sock.write_all(b"GET /metrics HTTP/1.1\r\nhost: x\r\n\r\n")
        .await?;
    let mut text = String::new();
    tokio::time::timeout(LIMIT, sock.read_to_string(&mut text)).await??;
    Ok(text)
}

/// The value of `series` (its name and labels, exactly) in a Prometheus exposition.
fn sample(text: &str, series: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(series)?.strip_prefix(' ')?.parse().ok())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn weights_for_another_model_are_refused_naming_both() -> Result<()> {
    // A weight service serving a 2-action model to an actor whose env has 5 actions.
    let store = WeightStore::new();
    let wrong = model(2);
    store.publish(warpzone_actor::bench::initial_weights(&wrong).map_err(anyhow::Error::msg)?);
    let svc = WeightService::new(store, StatsTracker::new(Arc::new(())));
    let l = TcpListener::bind("127.0.0.1:0").await?;
    let addr = l.local_addr()?;
    let (stop_tx, stop_rx) = watch::channel(false);
    let server = tokio::spawn(warpzone_policy::weights::serve(
        l,
        svc,
        stop_future(&stop_rx),
    ));
    let cfg = ActorConfig {
        learner_addr: addr.to_string(),
        replay_addr: "127.0.0.1:1".into(),
        env: env_cfg(),
        num_envs: 1,
        ..ActorConfig::default()
    };
    let err = warpzone_actor::run_actor(cfg, rom(), std::future::pending())
        .await
        .expect_err("must refuse");
    let msg = err.to_string();
    assert!(
        msg.contains("5 actions") && msg.contains("2 actions"),
        "{msg}"
    );
    let _ = stop_tx.send(true);
    server.await??;
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unreachable_learner_is_retried_then_given_up_with_a_clear_error() -> Result<()> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?;
    let cfg = ActorConfig {
        learner_addr: port.to_string(),
        backoff: Backoff {
            initial_ms: 1,
            max_ms: 5,
            max_attempts: Some(3),
        },
        env: env_cfg(),
        num_envs: 1,
        ..ActorConfig::default()
    };
    let err = warpzone_actor::run_actor(cfg, rom(), std::future::pending())
        .await
        .expect_err("gives up");
    assert!(err.to_string().contains("after 3 attempts"), "{err}");
    Ok(())
}

/// A weight service that serves one fixed set of initial weights (no learner needed).
async fn static_weights(
    stop: &watch::Receiver<bool>,
) -> Result<(
    SocketAddr,
    tokio::task::JoinHandle<Result<(), warpzone_policy::weights::WeightsError>>,
)> {
    let store = WeightStore::new();
    store.publish(warpzone_actor::bench::initial_weights(&model(5)).map_err(anyhow::Error::msg)?);
    let svc = WeightService::new(store, StatsTracker::new(Arc::new(())));
    let l = TcpListener::bind("127.0.0.1:0").await?;
    let addr = l.local_addr()?;
    Ok((
        addr,
        tokio::spawn(warpzone_policy::weights::serve(l, svc, stop_future(stop))),
    ))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replay_restart_from_its_final_checkpoint_loses_nothing_acknowledged() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let ckpt = dir.path().join("replay");
    let (stop_tx, stop_rx) = watch::channel(false);
    let (learner_addr, weights) = static_weights(&stop_rx).await?;

    // The first server holds inserts back once 64 items are in (a samples-per-insert ratio
    // and nobody sampling), so the actor stalls with a full window of chunks in flight and
    // its queue full: when the server stops, exactly that window is unacknowledged, and
    // none of it is stored (the waiting insert is refused with "shutting down", the chunks
    // behind it are never read).
    let mut first_cfg = replay_cfg();
    first_cfg.checkpoint.dir = Some(ckpt.clone());
    first_cfg.rate_limiter.samples_per_insert = Some(1.0);
    first_cfg.rate_limiter.error_buffer = 32.0;
    let listener = TcpListener::bind("127.0.0.1:0").await?;
    let replay_addr = listener.local_addr()?;
    let (rstop_tx, rstop_rx) = watch::channel(false);
    let replay = tokio::spawn(warpzone_replay::server::serve(
        first_cfg,
        listener,
        stop_future(&rstop_rx),
    ));

    let envs = 6;
    let mut cfg = actor_cfg(0, replay_addr, learner_addr, dir.path().join("a0.jsonl"));
    cfg.actors = 1;
    cfg.num_envs = envs;
    cfg.weight_sync = WeightSync::Watch;
    // Longer episodes than the other tests': a stream is between episodes (no open stream
    // on the server) only from an episode's last chunk to the next one's first.
    cfg.env.max_episode_steps = 400;
    let window = cfg.max_in_flight as u64 + 1;
    let stats = Arc::new(ActorStats::default());
    let actor = tokio::spawn(warpzone_actor::run_actor_with(
        cfg,
        rom(),
        stats.clone(),
        stop_future(&stop_rx),
    ));

    wait_for("the actor to stall on the rate limiter", LIMIT, || async {
        // Acks first: a chunk is counted as sent before its ack can be.
        let acked = ActorStats::get(&stats.chunks_acked);
        let in_flight = ActorStats::get(&stats.chunks_sent).saturating_sub(acked);
        in_flight == window
            && replay_info(replay_addr)
                .await
                .is_some_and(|i| i.inserts_waiting == 1)
    })
    .await?;
    let held = replay_info(replay_addr).await.context("info")?;
    assert_eq!(
        held.abandoned_steps, 0,
        "no stream restarted while connected"
    );
    assert_eq!(ActorStats::get(&stats.resent_chunks), 0);

    // Stop it gracefully: its final checkpoint holds the open streams.
    let _ = rstop_tx.send(true);
    let stopped = replay.await??;
    let last = stopped.final_checkpoint.context("a final checkpoint")?;
    assert_eq!(last.items, held.size);
    // Each stream is open unless its last stored chunk ended an episode.
    assert!(last.streams > 0, "no open stream at the stop: {last:?}");

    // A new server on the same port and folder, inserts no longer held back.
    let mut second_cfg = replay_cfg();
    second_cfg.checkpoint.dir = Some(ckpt.clone());
    let (rstop_tx, rstop_rx) = watch::channel(false);
    let replay = tokio::spawn(warpzone_replay::server::serve(
        second_cfg,
        TcpListener::bind(replay_addr).await?,
        stop_future(&rstop_rx),
    ));
    let restored = replay_info(replay_addr).await.context("info")?;
    assert_eq!(restored.restored_streams, last.streams);
    assert_eq!(restored.restored_items, held.size);

    wait_for("the actor to resend and go on", LIMIT, || async {
        ActorStats::get(&stats.reconnects) >= 1
            && replay_info(replay_addr)
                .await
                .is_some_and(|i| i.inserts_total >= 64)
    })
    .await?;

    let _ = stop_tx.send(true);
    let summary = actor.await??;
    let fresh = replay_info(replay_addr).await.context("info")?;
    eprintln!(
        "actor: {summary:?}\nrestored server: restored {} streams, {} inserts, {} abandoned",
        fresh.restored_streams, fresh.inserts_total, fresh.abandoned_steps
    );
    // Every chunk in flight at the stop was resent once, first, and the restored server took
    // each as the continuation of its stream (a server without the streams refuses a
    // continuation as unknown, and the actor then resets every segment).
    assert_eq!(summary.resent_chunks, window, "{summary:?}");
    assert_eq!(summary.segment_resets, 0, "{summary:?}");
    assert_eq!(summary.unconfirmed_steps, 0, "{summary:?}");
    assert_eq!(summary.reconnects, 1, "{summary:?}");
    // None of them had been stored, so none is a duplicate.
    assert_eq!((summary.duplicate_acks, fresh.duplicate_chunks), (0, 0));
    // Every chunk handed over was acknowledged, by one server or the other.
    assert_eq!(summary.chunks_sent, summary.chunks_acked, "{summary:?}");
    assert_eq!(
        fresh.inserts_total,
        ActorStats::get(&stats.items_acked_connection),
        "the restored server holds exactly what it acknowledged"
    );
    // And every item either server made (the restored one's include the steps its restored
    // streams held back) reached the actor as acknowledged.
    assert_eq!(
        summary.items_acked,
        held.inserts_total + fresh.inserts_total,
        "{summary:?}"
    );
    // Loss is confined to what the outage forced: chunks built while no server was up are
    // dropped (acting must not wait), which breaks their stream's continuity, so such a
    // stream restarts its segment and the restored server drops the at most n-1 steps it
    // held back of it. The actor accounts for exactly those, and nothing else was abandoned.
    assert_eq!(
        summary.abandoned_steps, fresh.abandoned_steps,
        "{summary:?}"
    );
    assert!(fresh.abandoned_steps <= 2 * envs as u64, "{summary:?}");
    if summary.dropped_steps == 0 {
        assert_eq!(summary.abandoned_steps, 0, "{summary:?}");
    }
    let _ = rstop_tx.send(true);
    replay.await??;
    weights.await??;
    Ok(())
}
