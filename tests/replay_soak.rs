//! The soak benchmark at a small scale against an in-process server: structure only (every
//! acknowledged transition counted, every idle connection held, the report filled in), no
//! timing targets; the rate tolerance is the benchmark's verdict, not this test's.

#[path = "replay_support.rs"]
mod replay_support;

use replay_support::{TestServer, small_config};
use warpzone_replay::soak::{self, SoakOptions, SoakTarget};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn small_soak_loses_nothing_and_holds_its_idle_connections() {
    let server = TestServer::start(small_config(84, 84)).await;
    let opts = SoakOptions {
        actors: 8,
        envs_per_actor: 2,
        idle: 50,
        baseline_s: 2.0,
        loaded_s: 2.0,
        warmup_s: 0.5,
        batch_size: 64,
        progress_every_s: 1.0,
        ..Default::default()
    };
    // The server runs in this process, so its memory is this process's.
    let target = SoakTarget {
        addr: server.addr.clone(),
        pid: Some(std::process::id()),
    };
    let r = soak::run_async(&target, &opts).await.expect("soak run");
    eprintln!("{}", serde_json::to_string(&r).unwrap());

    for phase in [&r.unloaded, &r.loaded] {
        assert!(phase.seconds > 0.0, "{r:?}");
        assert!(phase.inserts_per_s > 0.0, "{r:?}");
        assert!(phase.samples_per_s > 0.0, "{r:?}");
        assert!(phase.rss_end_mib.is_some_and(|m| m > 0.0), "{r:?}");
    }
    assert_eq!(r.idle_requested, 50);
    assert_eq!(r.idle_held, 50, "{r:?}");
    assert!(r.pass_idle);
    assert!(r.acked_transitions > 0);
    assert_eq!(r.acked_transitions, r.server_inserts, "{r:?}");
    assert_eq!(r.lost_transitions, 0);
    assert!(r.pass_no_loss);
    assert_eq!(r.pass, r.pass_rates && r.pass_idle && r.pass_no_loss);
    let peak = r.peak_rss_mib.expect("peak rss");
    assert!(peak >= r.unloaded.rss_end_mib.unwrap(), "{r:?}");
    assert!(r.hwm_rss_mib.is_some_and(|m| m > 0.0), "{r:?}");
    assert!(r.insert_ratio > 0.0 && r.sample_ratio > 0.0, "{r:?}");
    assert_eq!((r.actors, r.envs_per_actor, r.batch_size), (8, 2, 64));
    assert_eq!(r.frames, "synthetic");

    // The report is what `--json` prints: every field present.
    let v = serde_json::to_value(&r).unwrap();
    for key in [
        "unloaded",
        "loaded",
        "insert_ratio",
        "sample_ratio",
        "idle_held",
        "peak_rss_mib",
        "hwm_rss_mib",
        "lost_transitions",
        "pass_rates",
        "pass_no_loss",
        "pass",
    ] {
        assert!(v.get(key).is_some(), "report lacks {key}: {v}");
    }
    server.stop().await;
}
