//! The replay service over real gRPC on 127.0.0.1:0: many concurrent actors and one learner,
//! acknowledgements, backpressure, priority updates, health and `/metrics`.

#[path = "replay_support.rs"]
mod support;

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use support::{TestServer, check_stack, episode_chunks, small_config, wait_until};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use warpzone_common::nstep::StepEnd;
use warpzone_replay::client::ReplayClient;
use warpzone_replay::rate_limiter::RateLimiterConfig;

const H: usize = 12;
const W: usize = 10;
const WAIT: Duration = Duration::from_secs(60);

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn many_actors_and_one_learner() {
    let mut config = small_config(H, W);
    config.rate_limiter = RateLimiterConfig {
        min_size: 50,
        ..Default::default()
    };
    let server = TestServer::start(config).await;
    let actors = 8u64;
    let episodes = 4u64;
    let mut tasks = Vec::new();
    for a in 0..actors {
        let addr = server.addr.clone();
        tasks.push(tokio::spawn(async move {
            let client = ReplayClient::connect(&addr).await.unwrap();
            let mut ins = client.insert_stream(4).await.unwrap();
            let mut steps = 0u64;
            for e in 0..episodes {
                let len = 20 + 7 * a + e;
                steps += len;
                let end = if e % 2 == 0 {
                    StepEnd::Terminated
                } else {
                    StepEnd::Truncated
                };
                for c in episode_chunks(a, a * 100 + e, len, 6, end, H, W) {
                    ins.send(c).await.unwrap();
                }
            }
            let acks = ins.finish().await.unwrap();
            // Acks come in order and end at each episode's length.
            let last = acks.last().unwrap();
            assert_eq!(last.stream_id, a);
            assert_eq!(last.next_step, 20 + 7 * a + episodes - 1);
            let items: u64 = acks.iter().map(|k| k.items_created).sum();
            (steps, items)
        }));
    }

    let learner = ReplayClient::connect(&server.addr).await.unwrap();
    let mut batches = learner.sample_stream(32, 0.5, 2).await.unwrap();
    let mut sampled = 0;
    for _ in 0..20 {
        let b = batches.next().await.unwrap().unwrap();
        assert_eq!(b.len(), 32);
        let s = b.shape.unwrap();
        assert_eq!(b.obs.len(), 32 * s.len());
        for i in 0..b.len() {
            check_stack(&b.obs[i * s.len()..], s.frame_len(), s.stack);
            check_stack(&b.next_obs[i * s.len()..], s.frame_len(), s.stack);
            let d = b.discounts[i];
            assert!(
                [0.0f32, 0.9, 0.81, 0.729]
                    .iter()
                    .any(|g| (g - d).abs() < 1e-6),
                "discount {d}"
            );
            assert!(b.weights[i] > 0.0 && b.weights[i] <= 1.0);
        }
        let p: Vec<f64> = b.keys.iter().map(|&k| 1.0 + (k % 5) as f64).collect();
        let out = learner.update_priorities(&b.keys, &p).await.unwrap();
        assert_eq!(out.updated + out.skipped_removed, 32);
        sampled += b.len();
    }
    drop(batches);

    let mut steps = 0;
    for t in tasks {
        let (s, items) = t.await.unwrap();
        // Every step of a finished episode becomes exactly one transition.
        assert_eq!(s, items);
        steps += s;
    }
    let info = learner.info().await.unwrap();
    assert_eq!(info.inserts_total, steps);
    assert_eq!(info.size, steps);
    assert!(info.samples_total >= sampled as u64);
    assert_eq!(info.open_streams, 0);
    assert!(info.priority_max >= 1.0);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn slow_consumer_holds_actors_back() {
    let mut config = small_config(H, W);
    config.rate_limiter = RateLimiterConfig {
        min_size: 4,
        samples_per_insert: Some(1.0),
        error_buffer: 4.0,
    };
    let server = TestServer::start(config).await;
    let client = ReplayClient::connect(&server.addr).await.unwrap();
    let chunks = episode_chunks(0, 0, 300, 1, StepEnd::Terminated, H, W);
    let total = chunks.len();
    let sent = Arc::new(AtomicUsize::new(0));
    let actor = {
        let client = client.clone();
        let sent = sent.clone();
        tokio::spawn(async move {
            let mut ins = client.insert_stream(4).await.unwrap();
            for c in chunks {
                ins.send(c).await.unwrap();
                sent.fetch_add(1, Ordering::SeqCst);
            }
            ins.finish().await.unwrap()
        })
    };
    // With no samples, the limiter stops inserts near min_size + error buffer ...
    wait_until(WAIT, "inserts to block", || {
        let c = client.clone();
        async move { c.info().await.unwrap().inserts_waiting > 0 }
    })
    .await;
    let info = client.info().await.unwrap();
    assert!(
        info.inserts_total <= 12,
        "{} inserts passed a limiter that allows about 8",
        info.inserts_total
    );
    // ... and the actor is held back rather than buffering all its chunks.
    assert!(
        sent.load(Ordering::SeqCst) < total / 2,
        "actor sent {} of {total} chunks",
        sent.load(Ordering::SeqCst)
    );
    // Sampling releases it.
    let mut batches = client.sample_stream(1, 0.0, 1).await.unwrap();
    // Sample until the actor is done; once its last insert is in, the limiter holds the
    // sampler, so waiting on the next batch alone could wait forever.
    let mut actor = actor;
    let acks = loop {
        tokio::select! {
            done = &mut actor => break done.unwrap(),
            b = batches.next() => {
                b.unwrap().unwrap();
            }
        }
    };
    assert_eq!(acks.last().unwrap().next_step, 300);
    drop(batches);
    server.stop().await;
}

/// The value of `series` (name and labels, exactly) in a Prometheus text exposition.
fn sample_value(text: &str, series: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(series)?.strip_prefix(' ')?.parse().ok())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_and_metrics_endpoints() {
    let metrics = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let maddr = metrics.local_addr().unwrap();
    let server = TestServer::start_with_metrics(small_config(H, W), Some(metrics)).await;
    let client = ReplayClient::connect(&server.addr).await.unwrap();
    let mut ins = client.insert_stream(2).await.unwrap();
    for c in episode_chunks(0, 0, 10, 5, StepEnd::Terminated, H, W) {
        ins.send(c).await.unwrap();
    }
    ins.finish().await.unwrap();

    let channel = tonic::transport::Endpoint::from_shared(format!("http://{}", server.addr))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    let resp = health
        .check(tonic_health::pb::HealthCheckRequest {
            service: "warpzone.v1.Replay".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        resp.status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );

    // One sample batch, so the sample histogram has something to count.
    let mut batches = client.sample_stream(4, 0.5, 1).await.unwrap();
    batches.next().await.unwrap().unwrap();
    drop(batches);

    let mut sock = tokio::net::TcpStream::connect(maddr).await.unwrap();
    sock.write_all(b"GET /metrics HTTP/1.1\r\nhost: x\r\n\r\n")
        .await
        .unwrap();
    let mut body = String::new();
    sock.read_to_string(&mut body).await.unwrap();
    assert!(body.starts_with("HTTP/1.1 200"), "{body}");
    assert!(
        body.contains("application/openmetrics-text; version=1.0.0"),
        "{body}"
    );
    assert!(body.ends_with("# EOF\n"), "{body}");
    let value = |series: &str| sample_value(&body, series);
    assert_eq!(
        value("warpzone_replay_size{selector=\"prioritized\"}"),
        Some(10.0),
        "{body}"
    );
    assert_eq!(
        value("warpzone_replay_inserts_total{selector=\"prioritized\"}"),
        Some(10.0),
        "{body}"
    );
    // The episode went in as two chunks: one insert observation each.
    assert_eq!(
        value("warpzone_replay_insert_seconds_count"),
        Some(2.0),
        "{body}"
    );
    assert!(
        value("warpzone_replay_insert_seconds_sum").is_some_and(|s| s > 0.0),
        "{body}"
    );
    // The stream may have drawn a batch ahead before it was dropped: one or two.
    let batches = value("warpzone_replay_sample_seconds_count").unwrap_or(0.0);
    assert!(batches >= 1.0, "{body}");
    assert!(
        value("warpzone_replay_samples_total{selector=\"prioritized\"}")
            .is_some_and(|n| n >= 4.0 && n % 4.0 == 0.0),
        "{body}"
    );
    for name in [
        "inserts_per_second",
        "samples_per_second",
        "bytes",
        "sample_blocked_seconds_total",
        "priority_mean",
        "evictions_total",
        "checkpoints_total",
    ] {
        let series = format!("warpzone_replay_{name}{{selector=\"prioritized\"}}");
        assert!(value(&series).is_some(), "missing {series} in {body}");
    }
    let mut sock = tokio::net::TcpStream::connect(maddr).await.unwrap();
    sock.write_all(b"GET /other HTTP/1.1\r\n\r\n")
        .await
        .unwrap();
    let mut body = String::new();
    sock.read_to_string(&mut body).await.unwrap();
    assert!(body.starts_with("HTTP/1.1 404"), "{body}");
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn resent_chunks_after_a_broken_stream_are_acknowledged_once_stored() {
    let server = TestServer::start(small_config(H, W)).await;
    let client = ReplayClient::connect(&server.addr).await.unwrap();
    let chunks = episode_chunks(3, 7, 12, 4, StepEnd::Terminated, H, W);
    // The first connection stores two chunks; its acks are "lost" with the connection.
    let mut ins = client.insert_stream(4).await.unwrap();
    ins.send(chunks[0].clone()).await.unwrap();
    ins.send(chunks[1].clone()).await.unwrap();
    let first = ins.finish().await.unwrap();
    assert!(first.iter().all(|a| !a.duplicate));
    let before = client.info().await.unwrap();

    // A new connection resends everything, as an actor that cannot know what was stored.
    let mut ins = client.insert_stream(4).await.unwrap();
    for c in &chunks {
        ins.send(c.clone()).await.unwrap();
    }
    let acks = ins.finish().await.unwrap();
    let flags: Vec<bool> = acks.iter().map(|a| a.duplicate).collect();
    assert_eq!(flags, [true, true, false]);
    assert_eq!(
        acks.iter().map(|a| a.next_step).collect::<Vec<_>>(),
        [4, 8, 12]
    );
    assert_eq!(acks[0].items_created + acks[1].items_created, 0);
    let info = client.info().await.unwrap();
    assert_eq!(info.duplicate_chunks, 2);
    assert_eq!(info.size, 12, "each of the 12 steps stored once");
    assert_eq!(info.inserts_total - before.inserts_total, 12 - before.size);
    server.stop().await;
}
