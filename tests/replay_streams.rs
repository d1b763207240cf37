//! Open episodes are bounded and do not outlive their connection: the table's open-episode
//! cap, detaching and expiry (time passed in), the pruning of chunk records, the config rule
//! that keeps open episodes within half the byte budget, and, over real gRPC, the
//! per-connection cap and the expiry of an episode whose actor went away.

#[path = "replay_support.rs"]
mod support;

use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use support::{TestServer, episode_chunks, small_config, wait_until};
use tonic::Code;
use warpzone_common::nstep::StepEnd;
use warpzone_replay::ReplayConfig;
use warpzone_replay::chunk::Chunk;
use warpzone_replay::client::{ClientError, ReplayClient};
use warpzone_replay::config::ConfigError;
use warpzone_replay::table::{Table, TableError};

const H: usize = 8;
const W: usize = 8;

/// The first chunk (steps 0..4) of a 12-step episode of `stream`: it leaves the episode open.
fn opening(stream: u64) -> Chunk {
    episode_chunks(stream, stream, 12, 4, StepEnd::Terminated, H, W).remove(0)
}

/// The second chunk (steps 4..8) of the same episode.
fn second(stream: u64) -> Chunk {
    episode_chunks(stream, stream, 12, 4, StepEnd::Terminated, H, W).remove(1)
}

fn config(max_open: usize) -> ReplayConfig {
    ReplayConfig {
        max_open_streams: max_open,
        ..small_config(H, W)
    }
}

#[test]
fn open_episodes_are_capped_and_only_detached_ones_make_room() {
    let t = Table::new(&config(4));
    let never = AtomicBool::new(false);
    // Stored transitions an attacker's streams must never cost.
    for c in episode_chunks(100, 100, 40, 8, StepEnd::Terminated, H, W) {
        t.insert(c, &never).unwrap();
    }
    let stored = t.info().size;
    assert_eq!(stored, 40);
    for s in 0..4 {
        t.insert_from(opening(s), 1, &never).unwrap();
    }
    assert_eq!(
        t.insert_from(opening(4), 1, &never),
        Err(TableError::TooManyStreams { max: 4 })
    );
    // A stream that has an episode open may start its next one: it needs no new slot.
    let next = episode_chunks(3, 30, 12, 4, StepEnd::Terminated, H, W).remove(0);
    t.insert_from(next, 1, &never).unwrap();

    // Owner 1's connection ends; stream 1's actor reconnects (owner 2) before anything
    // needs the room.
    let t0 = Instant::now();
    t.detach(1, &[0, 1, 2, 3], t0);
    t.insert_from(second(1), 2, &never).unwrap();
    t.insert_from(opening(4), 3, &never).unwrap();
    t.insert_from(opening(5), 3, &never).unwrap();
    let info = t.info();
    assert_eq!(info.open_streams, 4);
    assert_eq!(info.expired_streams, 2);
    // The two taken were detached ones, and nothing stored was touched: 2 items per
    // opening chunk (n = 3 of 4 steps), 4 for stream 1's second chunk.
    assert_eq!(info.size, stored + 4 * 2 + 2 + 4 + 2 * 2);
    assert_eq!(info.evictions_total, 0);
    let expired: Vec<u64> = (0..4)
        .filter(|&s| {
            matches!(
                t.insert_from(second(s), 4, &never),
                Err(TableError::UnknownStream { .. })
            )
        })
        .collect();
    assert_eq!(
        expired.len(),
        2,
        "two of streams 0, 2, 3 were reclaimed: {expired:?}"
    );
    assert!(
        !expired.contains(&1),
        "stream 1 reconnected and must stay open"
    );
}

#[test]
fn detached_episodes_expire_but_reconnected_ones_stay() {
    // n = 8: an opening chunk of 4 steps makes no item, so its frames are the window's only.
    let t = Table::new(&ReplayConfig {
        n_step: 8,
        ..config(16)
    });
    let never = AtomicBool::new(false);
    for s in 0..4 {
        t.insert_from(opening(s), 1, &never).unwrap();
    }
    let bytes_open = t.info().bytes;
    let t0 = Instant::now();
    // Stream 2 moved to a new connection before the old one was noticed as gone: the old
    // connection's late detach must not touch it.
    t.insert_from(second(2), 2, &never).unwrap();
    t.detach(1, &[0, 1, 2, 3], t0);
    assert_eq!(
        t.expire_detached(t0 - Duration::from_secs(1)),
        0,
        "not detached long enough"
    );
    assert_eq!(t.expire_detached(t0), 3);
    let info = t.info();
    assert_eq!(info.open_streams, 1);
    assert_eq!(info.expired_streams, 3);
    assert!(
        info.bytes < bytes_open,
        "expired windows must release their frames ({} >= {bytes_open})",
        info.bytes
    );
    // Pending steps of the expired episodes are counted as abandoned, like any other.
    assert_eq!(info.abandoned_steps, 3 * 4);
    for s in [0, 1, 3] {
        assert!(matches!(
            t.insert_from(second(s), 3, &never),
            Err(TableError::UnknownStream { .. })
        ));
    }
    let third = episode_chunks(2, 2, 12, 4, StepEnd::Terminated, H, W).remove(2);
    t.insert_from(third, 2, &never).unwrap();
}

#[test]
fn chunk_records_of_finished_episodes_are_pruned_beyond_twice_the_cap() {
    let t = Table::new(&config(4));
    let never = AtomicBool::new(false);
    // 100 stream ids, each one whole episode: no open episode, only records, which used to
    // be kept forever.
    for s in 0..100 {
        for c in episode_chunks(s, 0, 4, 4, StepEnd::Terminated, H, W) {
            t.insert_from(c, 1, &never).unwrap();
        }
    }
    let snap = t.snapshot(1024);
    assert!(
        snap.recent.len() <= 8,
        "{} stream ids still have records",
        snap.recent.len()
    );
    assert_eq!(t.info().size, 400, "pruning records must not drop items");
    // The latest stream's records survive: a resend of its chunk is still recognised.
    let again = episode_chunks(99, 0, 4, 4, StepEnd::Terminated, H, W).remove(0);
    assert!(t.insert_from(again, 1, &never).unwrap().duplicate);
}

#[test]
fn open_episodes_may_hold_at_most_half_the_byte_budget() {
    let c = ReplayConfig {
        byte_budget: 10_000_000,
        max_open_streams: 1024,
        ..ReplayConfig::default()
    };
    let err = c.validate().unwrap_err();
    assert!(matches!(err, ConfigError::OpenStreamBytes { .. }), "{err}");
    assert!(err.to_string().contains("lower max_open_streams"), "{err}");
    let per = c.open_stream_bytes();
    let fits = ReplayConfig {
        max_open_streams: (5_000_000 / per) as usize,
        ..c.clone()
    };
    fits.validate().unwrap();
    for bad in [
        ReplayConfig {
            max_open_streams: 0,
            ..ReplayConfig::default()
        },
        ReplayConfig {
            max_streams_per_connection: 0,
            ..ReplayConfig::default()
        },
        ReplayConfig {
            detached_stream_ttl_s: 0,
            ..ReplayConfig::default()
        },
    ] {
        assert!(bad.validate().is_err());
    }
}

fn status(e: ClientError) -> tonic::Status {
    match e {
        ClientError::Status(s) => s,
        other => panic!("expected a status, got {other}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_connection_may_send_only_so_many_streams() {
    let server = TestServer::start(ReplayConfig {
        max_streams_per_connection: 2,
        ..config(16)
    })
    .await;
    let client = ReplayClient::connect(&server.addr).await.unwrap();
    let mut ins = client.insert_stream(1).await.unwrap();
    ins.send(opening(0)).await.unwrap();
    ins.send(opening(1)).await.unwrap();
    ins.send(second(0)).await.unwrap();
    ins.flush().await.unwrap();
    let err = match ins.send(opening(2)).await {
        Err(e) => e,
        Ok(()) => ins.flush().await.expect_err("a third stream was accepted"),
    };
    let s = status(err);
    assert_eq!(s.code(), Code::ResourceExhausted, "{s:?}");
    assert!(s.message().contains("max_streams_per_connection"), "{s:?}");

    // The server keeps everything and serves the next connection, where stream 2 is new.
    let info = client.info().await.unwrap();
    assert_eq!(info.open_streams, 2);
    let mut ins = client.insert_stream(1).await.unwrap();
    ins.send(opening(2)).await.unwrap();
    ins.send(second(1)).await.unwrap();
    ins.flush().await.unwrap();
    assert_eq!(client.info().await.unwrap().open_streams, 3);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_episode_whose_actor_went_away_expires_and_its_transitions_stay() {
    let server = TestServer::start(ReplayConfig {
        detached_stream_ttl_s: 1,
        ..config(16)
    })
    .await;
    let client = ReplayClient::connect(&server.addr).await.unwrap();
    let mut live = client.insert_stream(1).await.unwrap();
    live.send(opening(7)).await.unwrap();
    live.flush().await.unwrap();
    {
        let mut gone = client.insert_stream(1).await.unwrap();
        gone.send(opening(0)).await.unwrap();
        gone.send(second(0)).await.unwrap();
        gone.flush().await.unwrap();
    }
    let stored = client.info().await.unwrap().size;
    assert!(stored > 0);
    wait_until(
        Duration::from_secs(20),
        "the abandoned episode to expire",
        || {
            let client = client.clone();
            async move { client.info().await.unwrap().open_streams == 1 }
        },
    )
    .await;
    let info = client.info().await.unwrap();
    assert_eq!(info.size, stored, "expiry must not drop stored transitions");
    // The episode of the connection still open is kept, however idle, and continues.
    live.send(second(7)).await.unwrap();
    live.flush().await.unwrap();
    server.stop().await;
}
