//! PPO on loopback with real gRPC: a PPO learner and two actors (tiles, a small MLP
//! actor-critic). Actors find out from the weights that the learner runs PPO and stream
//! rollout segments to it; the learner updates and publishes, actors follow the versions;
//! a malformed segment is refused with a reason on a stream that stays open; a killed
//! actor does not stop training; a client that never hangs up does not stop the learner
//! from shutting down.

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use tokio::net::TcpListener;
use tokio::sync::watch;
use warpzone_actor::{ActorConfig, ActorStats, Backoff, WeightSync};
use warpzone_learner::LearnerConfig;
use warpzone_learner::config::{Algorithm, PpoConfig};
use warpzone_policy::rollout::{RolloutClient, Segment};

#[path = "rom_support.rs"]
mod rom_support;
use rom_support::rom;

#[path = "tiles_support.rs"]
mod tiles_support;

const SEGMENT: usize = 16;

fn learner_cfg(tb: std::path::PathBuf) -> LearnerConfig {
    let mut c = LearnerConfig::preset("ppo").expect("preset");
    c.algorithm = Algorithm::Ppo;
    c.model = tiles_support::tiles_mlp(5, 32).into_actor_critic(0);
    c.device = "cpu".into();
    c.threads = Some(1);
    c.ppo = PpoConfig {
        segment_len: SEGMENT,
        segments_per_update: 4,
        epochs: 2,
        minibatch_size: 32,
        ..PpoConfig::default()
    };
    c.metrics.log_dir = Some(tb);
    c.metrics.log_every = 1;
    c
}

fn actor_cfg(index: usize, learner: SocketAddr) -> ActorConfig {
    ActorConfig {
        actor_index: index,
        actors: 2,
        num_envs: 2,
        env_threads: 1,
        learner_addr: learner.to_string(),
        // Never dialled: a PPO actor talks to the learner only.
        replay_addr: "127.0.0.1:9".into(),
        weight_sync: WeightSync::Watch,
        ppo_segment_len: SEGMENT,
        backoff: Backoff {
            initial_ms: 20,
            max_ms: 200,
            max_attempts: None,
        },
        seed: index as u64,
        env: tiles_support::tiles_env(60),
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

fn stop_future(rx: &watch::Receiver<bool>) -> impl Future<Output = ()> + Send + 'static {
    let mut rx = rx.clone();
    async move {
        let _ = rx.wait_for(|s| *s).await;
    }
}

const LIMIT: Duration = Duration::from_secs(90);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ppo_learner_and_two_actors_on_loopback() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let rom = rom();
    let (stop_tx, stop_rx) = watch::channel(false);
    let listener = TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?;
    let shared = warpzone_learner::Shared::new();
    let tb = dir.path().join("tb");
    let lcfg = learner_cfg(tb.clone());
    let model = lcfg.model.clone();
    let learner = tokio::spawn(warpzone_learner::run_ppo(
        lcfg,
        warpzone_learner::Listeners {
            weights: listener,
            metrics: None,
        },
        shared.clone(),
        stop_future(&stop_rx),
    ));

    let stats: Vec<Arc<ActorStats>> = (0..2).map(|_| Arc::new(ActorStats::default())).collect();
    let (kill_tx, kill_rx) = watch::channel(false);
    let mut actors = Vec::new();
    for (i, st) in stats.iter().enumerate() {
        let stop = if i == 1 { &kill_rx } else { &stop_rx };
        actors.push(tokio::spawn(warpzone_actor::run_actor_with(
            actor_cfg(i, addr),
            rom.clone(),
            st.clone(),
            stop_future(stop),
        )));
    }
    wait_for("ppo updates", LIMIT, || async {
        shared.metrics.updates.get() >= 4
    })
    .await?;
    wait_for("both actors on newer weights", LIMIT, || async {
        stats
            .iter()
            .all(|s| ActorStats::get(&s.weights_version) > 0)
    })
    .await?;
    // Acks are read as later segments go out, so they trail the sends a little.
    wait_for("acknowledged segments from both actors", LIMIT, || async {
        stats
            .iter()
            .all(|s| ActorStats::get(&s.steps_acked) >= 2 * SEGMENT as u64)
    })
    .await?;
    for s in &stats {
        assert_eq!(ActorStats::get(&s.segments_refused), 0);
    }
    // A malformed segment is refused with the reason; the same stream then carries a good one.
    let mut raw = RolloutClient::connect(&addr.to_string(), 1).await?;
    let shape = model.obs;
    let good = Segment {
        obs: vec![0u8; 3 * shape.len()],
        actions: vec![1, 2],
        log_probs: vec![-1.6, -1.6],
        rewards: vec![0.0, 1.0],
        terminated: vec![false, false],
        truncated: vec![false, false],
        truncation_values: vec![0.0, 0.0],
        policy_version: 0,
    };
    let mut bad = good.clone();
    bad.actions[1] = 99;
    raw.send(bad.encode(shape, 77, 0, 1)).await?;
    let acks = raw.send(good.encode(shape, 77, 0, 2)).await?;
    assert_eq!(acks.len(), 1);
    let refused = acks[0].refused.as_deref().unwrap_or("");
    assert!(refused.contains("action 99"), "{acks:?}");
    let acks = raw.flush().await?;
    assert_eq!(acks.len(), 1);
    assert_eq!(acks[0].refused, None, "{acks:?}");
    // Kill actor 1; training goes on with actor 0 alone.
    let _ = kill_tx.send(true);
    let killed = actors.pop().expect("actor 1");
    killed.await??;
    let after_kill = shared.metrics.updates.get();
    wait_for("updates after an actor left", LIMIT, || async {
        shared.metrics.updates.get() >= after_kill + 2
    })
    .await?;
    let _ = stop_tx.send(true);
    for a in actors {
        a.await??;
    }
    // `raw` still holds its stream open: the learner stops anyway, after its grace period.
    let summary = tokio::time::timeout(Duration::from_secs(30), learner)
        .await
        .expect("the learner stops with a client still connected")??;
    assert!(summary.updates >= after_kill + 2, "{summary:?}");
    assert!(summary.weights_version >= summary.updates);
    let file = std::fs::read_dir(&tb)?
        .next()
        .expect("an event file")?
        .path();
    let events = warpzone_telemetry::read_events(&file)?;
    // The x axis is agent steps learned from: monotone, ending at the run's samples.
    let steps: Vec<i64> = events
        .iter()
        .filter(|e| e.summary.is_some())
        .map(|e| e.step)
        .collect();
    assert!(steps.windows(2).all(|w| w[0] <= w[1]), "{steps:?}");
    assert_eq!(steps.last().copied(), Some(summary.samples as i64));
    let tags: Vec<String> = events
        .iter()
        .flat_map(|e| {
            e.summary
                .iter()
                .flat_map(|s| s.value.iter().map(|v| v.tag.clone()))
        })
        .collect();
    for tag in [
        "losses/policy_loss",
        "losses/value_loss",
        "losses/entropy",
        "losses/approx_kl",
        "losses/clipfrac",
        "losses/explained_variance",
        "charts/policy_lag",
        "charts/updates",
    ] {
        assert!(
            tags.iter().any(|t| t == tag),
            "no {tag} in tensorboard: {tags:?}"
        );
    }
    Ok(())
}

/// The learner stops and a new one resumes from an older checkpoint (as after a crash
/// between checkpoints) on the same address: the actor reconnects, the segments it acted
/// with versions the new learner never published are dropped as stale, the learner
/// publishes past them, and the actor follows it again.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_ppo_learner_resumes_and_the_actors_follow() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let rom = rom();
    let ckpts = dir.path().join("checkpoints");
    let cfg = || {
        let mut c = learner_cfg(dir.path().join("tb"));
        c.checkpoint.dir = Some(ckpts.clone());
        c.checkpoint.resume = true;
        c.checkpoint.every_updates = Some(1);
        c.checkpoint.keep_last = 3;
        c
    };
    let start = |listener: TcpListener, stop: &watch::Receiver<bool>| {
        let shared = warpzone_learner::Shared::new();
        let handle = tokio::spawn(warpzone_learner::run_ppo(
            cfg(),
            warpzone_learner::Listeners {
                weights: listener,
                metrics: None,
            },
            shared.clone(),
            stop_future(stop),
        ));
        (shared, handle)
    };
    let listener = TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?;
    let (stop1_tx, stop1_rx) = watch::channel(false);
    let (first, learner1) = start(listener, &stop1_rx);

    let (stop_tx, stop_rx) = watch::channel(false);
    let stats = Arc::new(ActorStats::default());
    let actor = tokio::spawn(warpzone_actor::run_actor_with(
        actor_cfg(0, addr),
        rom,
        stats.clone(),
        stop_future(&stop_rx),
    ));
    wait_for("updates of the first learner", LIMIT, || async {
        first.metrics.updates.get() >= 4
    })
    .await?;
    let _ = stop1_tx.send(true);
    let s1 = learner1.await??;
    wait_for(
        "the actor on the first learner's last weights",
        LIMIT,
        || async { ActorStats::get(&stats.weights_version) == s1.weights_version },
    )
    .await?;
    // The newest checkpoint is lost, as in a crash before it was written.
    let newest = std::fs::read_dir(&ckpts)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.to_string_lossy().contains("ckpt-"))
        .max()
        .expect("checkpoints were written");
    std::fs::remove_file(&newest)?;

    let (stop2_tx, stop2_rx) = watch::channel(false);
    let (second, learner2) = start(TcpListener::bind(addr).await?, &stop2_rx);
    wait_for(
        "the actor on the second learner's weights",
        LIMIT,
        || async { ActorStats::get(&stats.weights_version) > s1.weights_version },
    )
    .await?;
    wait_for("updates of the second learner", LIMIT, || async {
        second.metrics.updates.get() >= s1.updates + 2
    })
    .await?;
    let _ = stop2_tx.send(true);
    let s2 = learner2.await??;
    let _ = stop_tx.send(true);
    actor.await??;
    assert_eq!(s2.resumed_from, Some(s1.updates - 1), "{s2:?}");
    assert!(
        s2.weights_version > s1.weights_version,
        "{s2:?} after {s1:?}"
    );
    assert!(
        second.metrics.stale_segments.get() >= 1,
        "the segments acted with the lost checkpoint's versions were not counted as stale"
    );
    assert_eq!(
        ActorStats::get(&stats.segments_refused),
        0,
        "segments were refused instead of counted as stale"
    );
    Ok(())
}
