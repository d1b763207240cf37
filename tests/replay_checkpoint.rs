//! Checkpoints: on request under load, periodic, at shutdown; a restarted server restores the
//! last one and says how much; corrupt files are refused with a clear error.

#[path = "replay_support.rs"]
mod support;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use support::{TestServer, check_stack, episode_chunks, small_config, wait_until};
use tokio::net::TcpListener;
use warpzone_common::nstep::StepEnd;
use warpzone_replay::ReplayConfig;
use warpzone_replay::client::ReplayClient;

const H: usize = 10;
const W: usize = 10;

fn config(dir: &std::path::Path) -> ReplayConfig {
    let mut c = small_config(H, W);
    c.checkpoint.dir = Some(dir.to_path_buf());
    c
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn checkpoint_under_load_and_restore() {
    let dir = tempfile::tempdir().unwrap();
    let server = TestServer::start(config(dir.path())).await;
    let stop = Arc::new(AtomicBool::new(false));
    let mut actors = Vec::new();
    for a in 0..3u64 {
        let addr = server.addr.clone();
        let stop = stop.clone();
        actors.push(tokio::spawn(async move {
            let client = ReplayClient::connect(&addr).await.unwrap();
            let mut ins = client.insert_stream(4).await.unwrap();
            let mut e = 0;
            while !stop.load(Ordering::SeqCst) {
                for c in episode_chunks(a, a * 1000 + e, 25, 5, StepEnd::Truncated, H, W) {
                    ins.send(c).await.unwrap();
                }
                e += 1;
            }
            ins.finish().await.unwrap();
        }));
    }
    let client = ReplayClient::connect(&server.addr).await.unwrap();
    let sampler = {
        let client = client.clone();
        let stop = stop.clone();
        tokio::spawn(async move {
            let mut batches = client.sample_stream(16, 0.4, 2).await.unwrap();
            let mut n = 0;
            while !stop.load(Ordering::SeqCst) {
                assert_eq!(batches.next().await.unwrap().unwrap().len(), 16);
                n += 1;
            }
            n
        })
    };
    wait_until(Duration::from_secs(60), "200 transitions", || {
        let c = client.clone();
        async move { c.info().await.unwrap().size >= 200 }
    })
    .await;
    let first = client.checkpoint().await.unwrap();
    assert!(first.items >= 200, "checkpoint holds {} items", first.items);
    assert!(first.path.ends_with("replay.ckpt"));
    // Traffic goes on after the checkpoint.
    let after = client.info().await.unwrap().inserts_total;
    wait_until(
        Duration::from_secs(60),
        "inserts after the checkpoint",
        || {
            let c = client.clone();
            async move { c.info().await.unwrap().inserts_total > after + 50 }
        },
    )
    .await;
    stop.store(true, Ordering::SeqCst);
    for a in actors {
        a.await.unwrap();
    }
    assert!(sampler.await.unwrap() > 0);
    let before = client.info().await.unwrap();
    let summary = server.stop().await;
    let last = summary
        .final_checkpoint
        .expect("a final checkpoint at shutdown");
    assert_eq!(last.items, before.size);

    let server = TestServer::start(config(dir.path())).await;
    let client = ReplayClient::connect(&server.addr).await.unwrap();
    let info = client.info().await.unwrap();
    assert_eq!(info.restored_items, before.size);
    assert_eq!(info.size, before.size);
    assert_eq!(info.next_key, before.next_key);
    let mut batches = client.sample_stream(64, 0.4, 1).await.unwrap();
    let b = batches.next().await.unwrap().unwrap();
    let s = b.shape.unwrap();
    for i in 0..b.len() {
        check_stack(&b.obs[i * s.len()..], s.frame_len(), s.stack);
        check_stack(&b.next_obs[i * s.len()..], s.frame_len(), s.stack);
        assert!(b.keys[i] < before.next_key);
    }
    drop(batches);
    // New data gets fresh keys.
    let mut ins = client.insert_stream(2).await.unwrap();
    for c in episode_chunks(7, 7, 5, 5, StepEnd::Terminated, H, W) {
        ins.send(c).await.unwrap();
    }
    ins.finish().await.unwrap();
    assert_eq!(client.info().await.unwrap().next_key, before.next_key + 5);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn periodic_checkpoints_and_corrupt_files_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = config(dir.path());
    c.checkpoint.period_s = 1;
    let server = TestServer::start(c.clone()).await;
    let client = ReplayClient::connect(&server.addr).await.unwrap();
    let mut ins = client.insert_stream(2).await.unwrap();
    for ch in episode_chunks(0, 0, 12, 4, StepEnd::Terminated, H, W) {
        ins.send(ch).await.unwrap();
    }
    ins.finish().await.unwrap();
    wait_until(Duration::from_secs(30), "a periodic checkpoint", || {
        let c = client.clone();
        async move { c.info().await.unwrap().checkpoints_total >= 1 }
    })
    .await;
    server.stop().await;

    // Flip a byte: the restarted server refuses to start rather than half-load it.
    let path = dir.path().join("replay.ckpt");
    let mut bytes = std::fs::read(&path).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x10;
    std::fs::write(&path, &bytes).unwrap();
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let err = warpzone_replay::server::serve(c, listener, async {})
        .await
        .unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("replay.ckpt") && (msg.contains("checksum") || msg.contains("corrupt")),
        "{msg}"
    );
    assert!(msg.contains("delete it"), "{msg}");

    // Checkpoints need a folder.
    let server = TestServer::start(small_config(H, W)).await;
    let client = ReplayClient::connect(&server.addr).await.unwrap();
    let e = client.checkpoint().await.unwrap_err();
    assert_eq!(e.status().unwrap().code(), tonic::Code::FailedPrecondition);
    server.stop().await;
}
