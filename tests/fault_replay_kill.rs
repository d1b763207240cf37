//! A replay server process killed outright (SIGKILL) mid-run and started again on its
//! checkpoint folder: what it had acknowledged up to its last periodic checkpoint comes back,
//! the loss is bounded by what arrived after that checkpoint, and chunks an actor resends
//! after reconnecting are recognised, not stored twice. The real binary, real sockets.

#[path = "bin_support.rs"]
mod bin_support;
#[path = "replay_support.rs"]
mod support;

use std::path::Path;
use std::process::Child;
use std::time::Duration;

use bin_support::{spawn_listening, warpzone};
use support::{episode_chunks, wait_until};
use warpzone_common::nstep::StepEnd;
use warpzone_replay::chunk::Chunk;
use warpzone_replay::client::ReplayClient;

/// The smoke preset's frames (tiles) and actions (right-only).
const H: usize = 13;
const W: usize = 16;
const ACTIONS: u32 = 5;

/// A replay server with the smoke preset, checkpointing into `dir` every second; returns it
/// with the address it printed.
fn start(dir: &Path) -> (Child, String) {
    spawn_listening(
        warpzone()
            .args([
                "replay-server",
                "--preset",
                "smoke",
                "--listen",
                "127.0.0.1:0",
            ])
            .arg("--checkpoint-dir")
            .arg(dir)
            .args([
                "--set",
                "replay.checkpoint.period_s=1",
                // Inserts must not wait for samples: this test only inserts.
                "--set",
                "sampling.error_buffer=1e9",
                "--set",
                "sampling.min_size=32",
            ]),
    )
}

/// Whole episodes of 20 steps in chunks of 5 on `streams`, actions within the action set.
fn episodes(streams: std::ops::Range<u64>) -> Vec<Chunk> {
    let mut out = Vec::new();
    for s in streams {
        for mut c in episode_chunks(s, s, 20, 5, StepEnd::Terminated, H, W) {
            for a in c.actions.iter_mut() {
                *a %= ACTIONS;
            }
            out.push(c);
        }
    }
    out
}

async fn send_all(
    client: &ReplayClient,
    chunks: &[Chunk],
) -> Vec<warpzone_replay::table::InsertAck> {
    let mut ins = client.insert_stream(4).await.unwrap();
    for c in chunks {
        ins.send(c.clone()).await.unwrap();
    }
    ins.finish().await.unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_replay_server_restores_its_last_checkpoint_and_stores_nothing_twice() {
    let dir = tempfile::tempdir().unwrap();
    let (mut server, addr) = start(dir.path());
    let client = ReplayClient::connect(&addr).await.unwrap();

    let a = episodes(0..3);
    let acked_a: u64 = send_all(&client, &a)
        .await
        .iter()
        .map(|k| k.items_created)
        .sum();
    assert_eq!(acked_a, 60);
    // Two checkpoints completed after A was acknowledged: the second began after it, so
    // it holds all of A.
    let c0 = client.info().await.unwrap().checkpoints_total;
    wait_until(Duration::from_secs(30), "two periodic checkpoints", || {
        let client = client.clone();
        async move { client.info().await.unwrap().checkpoints_total >= c0 + 2 }
    })
    .await;
    let b = episodes(3..6);
    let acked_b: u64 = send_all(&client, &b)
        .await
        .iter()
        .map(|k| k.items_created)
        .sum();
    assert_eq!(acked_b, 60);
    server.kill().unwrap();
    server.wait().unwrap();

    let (mut server, addr) = start(dir.path());
    let client = ReplayClient::connect(&addr).await.unwrap();
    let info = client.info().await.unwrap();
    assert!(
        info.restored_items >= acked_a && info.restored_items <= acked_a + acked_b,
        "restored {} of {acked_a} checkpointed + {acked_b} later transitions",
        info.restored_items
    );
    assert_eq!(info.size, info.restored_items);
    eprintln!(
        "killed after {} acknowledged transitions: {} restored, {} lost (all arrived after the last checkpoint)",
        acked_a + acked_b,
        info.restored_items,
        acked_a + acked_b - info.restored_items
    );

    // An actor resends what it had in flight once it reconnects: every chunk of A is
    // recognised as stored and nothing is added.
    let acks = send_all(&client, &a).await;
    assert!(
        acks.iter().all(|k| k.duplicate),
        "a resend of A was stored again"
    );
    let after = client.info().await.unwrap();
    assert_eq!(after.size, info.size, "a resend added transitions");
    assert_eq!(after.duplicate_chunks, a.len() as u64);
    server.kill().unwrap();
    server.wait().unwrap();
}
