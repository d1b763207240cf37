//! A partition of a running system: a real actor and a real learner reach the replay
//! server only through a TCP proxy, which freezes (a dead link: sockets stay open, nothing
//! flows) for longer than the keepalive timeout, then heals. Both must notice, reconnect on
//! their own and move data again within 30 s of healing, with no process restarted.

#[path = "bin_support.rs"]
mod bin_support;
#[path = "proxy_support.rs"]
mod proxy_support;

use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use bin_support::{spawn_listening, warpzone};
use warpzone_replay::client::ReplayClient;

/// Starts `args`, returns it with the address it listens on.
fn start(args: &[&str]) -> (Child, String) {
    spawn_listening(warpzone().args(args))
}

/// The replay server's insert and sample counters, asked directly (not through the proxy).
async fn counters(replay: &ReplayClient) -> (u64, u64) {
    let i = replay.info().await.unwrap();
    (i.inserts_total, i.samples_total)
}

async fn wait_for_growth(replay: &ReplayClient, from: (u64, u64), within: Duration) -> Duration {
    let start = Instant::now();
    loop {
        let now = counters(replay).await;
        if now.0 > from.0 && now.1 > from.1 {
            return start.elapsed();
        }
        assert!(
            start.elapsed() < within,
            "inserts and samples did not both grow within {within:?}: {from:?} -> {now:?}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn actors_and_learner_recover_from_a_partition_without_restarting() {
    let run = tempfile::tempdir().unwrap();
    let (mut replay_proc, replay_addr) = start(&[
        "replay-server",
        "--preset",
        "smoke",
        "--listen",
        "127.0.0.1:0",
    ]);
    let (proxy_addr, freeze) = proxy_support::proxy(replay_addr.clone()).await;
    let via_proxy = format!("http://{proxy_addr}");
    let run_dir = run.path().display().to_string();
    let (mut learner, learner_addr) = start(&[
        "learner",
        "--preset",
        "smoke",
        "--listen",
        "127.0.0.1:0",
        "--replay-addr",
        &via_proxy,
        "--run-dir",
        &run_dir,
    ]);
    let learner_url = format!("http://{learner_addr}");
    let mut actor = warpzone()
        .args([
            "actor", "--preset", "smoke", "--index", "0", "--actors", "1",
        ])
        .args(["--replay-addr", &via_proxy, "--learner-addr", &learner_url])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let replay = ReplayClient::connect(&replay_addr).await.unwrap();
    wait_for_growth(&replay, (0, 0), Duration::from_secs(120)).await;

    // The partition lasts past the 20 s in which keepalive declares a link dead.
    freeze.send(true).unwrap();
    tokio::time::sleep(Duration::from_secs(10)).await;
    // What was in flight has landed by now; from here on nothing may get through.
    let frozen = counters(&replay).await;
    tokio::time::sleep(Duration::from_secs(15)).await;
    assert_eq!(
        counters(&replay).await,
        frozen,
        "data crossed the frozen proxy"
    );
    freeze.send(false).unwrap();
    let healed = counters(&replay).await;
    let took = wait_for_growth(&replay, healed, Duration::from_secs(30)).await;
    eprintln!("inserts and samples flowing again {took:?} after healing");
    for (name, p) in [("actor", &mut actor), ("learner", &mut learner)] {
        assert!(
            p.try_wait().unwrap().is_none(),
            "the {name} exited during the partition"
        );
    }
    for p in [&mut actor, &mut learner, &mut replay_proc] {
        let _ = p.kill();
        let _ = p.wait();
    }
}
