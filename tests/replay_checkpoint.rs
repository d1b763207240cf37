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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn open_streams_survive_a_graceful_restart() {
    use std::sync::atomic::AtomicBool;
    use warpzone_replay::table::Table;

    let dir = tempfile::tempdir().unwrap();
    // Two episodes in progress and one finished when the server stops.
    let mut a = episode_chunks(1, 10, 12, 4, StepEnd::Terminated, H, W);
    let mut b = episode_chunks(2, 11, 9, 3, StepEnd::Truncated, H, W);
    let c = episode_chunks(3, 12, 5, 5, StepEnd::Terminated, H, W);
    let after = vec![a.remove(1), b.remove(1), a.remove(1), b.remove(1)];
    let before: Vec<_> = a.into_iter().chain(b).chain(c).collect();
    // What a server that never restarts acknowledges.
    let reference = Table::new(&config(dir.path()));
    let never = AtomicBool::new(false);
    let mut want = Vec::new();
    for ch in before.iter().chain(&after) {
        want.push(reference.insert(ch.clone(), &never).unwrap());
    }

    let server = TestServer::start(config(dir.path())).await;
    let client = ReplayClient::connect(&server.addr).await.unwrap();
    let mut ins = client.insert_stream(2).await.unwrap();
    for ch in &before {
        ins.send(ch.clone()).await.unwrap();
    }
    let acks = ins.finish().await.unwrap();
    assert_eq!(acks, want[..before.len()]);
    let held = client.info().await.unwrap();
    assert_eq!(held.open_streams, 2);
    let summary = server.stop().await;
    let last = summary.final_checkpoint.expect("a final checkpoint");
    assert_eq!((last.streams, last.items), (2, held.size));

    let server = TestServer::start(config(dir.path())).await;
    let client = ReplayClient::connect(&server.addr).await.unwrap();
    let info = client.info().await.unwrap();
    assert_eq!((info.restored_streams, info.open_streams), (2, 2));
    // The windows' frames came back with the items': the same bytes as before the stop.
    assert_eq!((info.restored_items, info.bytes), (held.size, held.bytes));
    let mut ins = client.insert_stream(2).await.unwrap();
    // What was in flight when the connection broke goes first: the last chunk of each
    // stream, already stored, is acknowledged as a duplicate.
    for ch in [&before[0], &before[1], &before[before.len() - 1]] {
        ins.send(ch.clone()).await.unwrap();
    }
    for ch in &after {
        ins.send(ch.clone()).await.unwrap();
    }
    let acks = ins.finish().await.unwrap();
    assert!(acks[..3].iter().all(|a| a.duplicate), "{acks:?}");
    assert_eq!(acks[3..], want[before.len()..], "continuation differs");
    let info = client.info().await.unwrap();
    let r = reference.info();
    assert_eq!((info.size, info.next_key), (r.size, r.next_key));
    assert_eq!((info.open_streams, info.abandoned_steps), (0, 0));
    assert_eq!(info.duplicate_chunks, 3);
    server.stop().await;
}
