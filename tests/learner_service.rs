//! The learner over real sockets on 127.0.0.1:0: the weight service (poll, newer-than,
//! watch, protocol check), a full run with metrics, event files and checkpoints, and a
//! run against a real local replay server fed by an actor.

#[path = "replay_support.rs"]
mod support;

use std::sync::Arc;
use std::time::Duration;

use futures::StreamExt;
use tch::Device;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpListener;
use warpzone_common::batch::ObsShape;
use warpzone_learner::config::LearnerConfig;
use warpzone_learner::memory::SyntheticSource;
use warpzone_learner::{Listeners, Shared};
use warpzone_policy::QPolicy;
use warpzone_policy::model::{ModelConfig, encode_weights};
use warpzone_policy::weights::{
    StatsTracker, WeightService, WeightStore, WeightsClient, WeightsError, WeightsSnapshot,
};
use warpzone_proto::v1 as pb;
use warpzone_telemetry::tensorboard::{EventWriter, crc32c, masked_crc32c, read_events};

fn tiny_model() -> ModelConfig {
    ModelConfig::mlp(
        ObsShape {
            stack: 2,
            height: 4,
            width: 4,
        },
        3,
        vec![16],
        1.0 / 255.0,
    )
}

fn snapshot(model: &ModelConfig, version: u64) -> WeightsSnapshot {
    let p = QPolicy::new(model, Device::Cpu).unwrap();
    let vs_tensors = {
        // Policy does not expose its var store; export through a trainer-free path.
        let mut c = LearnerConfig::preset("ddqn").unwrap();
        c.model = model.clone();
        c.device = "cpu".into();
        warpzone_learner::trainer::Trainer::with_device(&c, Device::Cpu)
            .unwrap()
            .export_online()
            .unwrap()
    };
    drop(p);
    WeightsSnapshot::new(
        version,
        version * 10,
        model.clone(),
        encode_weights(&vs_tensors, model, version).unwrap(),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn weight_service_poll_newer_than_and_watch() {
    let model = tiny_model();
    let store = WeightStore::new();
    let stats = StatsTracker::new(Arc::new(()));
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(warpzone_policy::weights::serve(
        listener,
        WeightService::new(store.clone(), stats).with_max_watchers(2),
        async {
            let _ = stop_rx.await;
        },
    ));
    let mut client = WeightsClient::connect(&addr).await.unwrap();
    // Nothing published yet: a clear, retryable error.
    let e = client.latest().await.unwrap_err();
    assert!(
        matches!(&e, WeightsError::Rpc(s) if s.code() == tonic::Code::Unavailable),
        "{e}"
    );

    store.publish(snapshot(&model, 0));
    let v0 = client.latest().await.unwrap();
    assert_eq!((v0.version, v0.model_config.clone()), (0, model.clone()));
    assert!(client.newer_than(0).await.unwrap().is_none());
    let policy = v0.to_policy(Some(&model), Device::Cpu).unwrap();
    assert_eq!(policy.act(&[0u8; 2 * 32], 2).unwrap().len(), 6);
    // A receiver built for another model refuses the weights.
    let mut other = model.clone();
    other.num_actions = 4;
    assert!(
        v0.to_policy(Some(&other), Device::Cpu)
            .unwrap_err()
            .to_string()
            .contains("different model")
    );

    let mut watch = client.watch(0).await.unwrap();
    store.publish(snapshot(&model, 1));
    assert_eq!(watch.next().await.unwrap().unwrap().version, 1);
    assert_eq!(
        client.newer_than(0).await.unwrap().map(|s| s.version),
        Some(1)
    );
    store.publish(snapshot(&model, 2));
    assert_eq!(watch.next().await.unwrap().unwrap().version, 2);
    let latest = client
        .report_episodes(
            "actor-0",
            vec![pb::ActorEpisode {
                episode_return: 3.0,
                length: 10,
                ..Default::default()
            }],
        )
        .await
        .unwrap();
    assert_eq!(latest, 2);
    // A client ahead of the store (its learner restarted from an older checkpoint) is
    // answered with the latest weights, by a poll and by a watch.
    assert_eq!(
        client.newer_than(7).await.unwrap().map(|s| s.version),
        Some(2)
    );
    let mut ahead = client.watch(7).await.unwrap();
    assert_eq!(ahead.next().await.unwrap().unwrap().version, 2);
    // Two watches are open, the most this service allows: a third is refused, and once one
    // ends its slot is free again.
    let e = match client.watch(0).await {
        Err(e) => e.to_string(),
        Ok(mut w) => w.next().await.unwrap().map(|_| ()).unwrap_err().to_string(),
    };
    assert!(e.contains("max_weight_watchers"), "{e}");
    drop(ahead);
    wait_for_watch_slot(&mut client).await;

    // A client without the protocol header is refused with FAILED_PRECONDITION.
    let ch = tonic::transport::Channel::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut raw = pb::weight_service_client::WeightServiceClient::new(ch);
    let s = raw
        .get_weights(pb::GetWeightsRequest::default())
        .await
        .unwrap_err();
    assert_eq!(s.code(), tonic::Code::FailedPrecondition);
    assert!(s.message().contains("protocol"), "{}", s.message());
    let _ = stop_tx.send(());
    server.await.unwrap().unwrap();
}

/// Opens watches until one is accepted (a dropped watch frees its slot once the server sees
/// the stream reset), failing after 10 s.
async fn wait_for_watch_slot(client: &mut WeightsClient) {
    let start = std::time::Instant::now();
    loop {
        if let Ok(mut w) = client.watch(0).await
            && w.next().await.is_some_and(|r| r.is_ok())
        {
            return;
        }
        assert!(
            start.elapsed().as_secs() < 10,
            "a dropped watch never freed its slot"
        );
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
}

async fn scrape(addr: std::net::SocketAddr) -> String {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(b"GET /metrics HTTP/1.1\r\nhost: x\r\n\r\n")
        .await
        .unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).await.unwrap();
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn full_run_publishes_logs_and_checkpoints() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = LearnerConfig::preset("rainbow").unwrap();
    c.device = "cpu".into();
    c.threads = Some(1);
    c.model = tiny_model();
    c.model.head.hidden = 8;
    c.replay.batch_size = 8;
    c.replay.samplers = 2;
    c.publish_every = 5;
    c.metrics.log_dir = Some(dir.path().join("tb"));
    c.metrics.log_every = 5;
    c.checkpoint.dir = Some(dir.path().join("ckpt"));
    c.checkpoint.every_updates = Some(10);
    c.checkpoint.keep_last = 2;
    let source = SyntheticSource::new(c.model.obs, c.model.num_actions, c.replay.batch_size, 3);
    let weights_l = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let metrics_l = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let (waddr, maddr) = (
        weights_l.local_addr().unwrap(),
        metrics_l.local_addr().unwrap(),
    );
    let shared = Shared::new();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let run = tokio::spawn(warpzone_learner::run_with(
        c.clone(),
        Arc::new(source),
        Listeners {
            weights: weights_l,
            metrics: Some(metrics_l),
        },
        shared.clone(),
        async {
            let _ = stop_rx.await;
        },
    ));
    // An actor watches until it has seen a few versions, reports an evaluation, then the
    // learner is shut down: synchronisation by messages, not sleeps.
    let mut client = WeightsClient::connect(&waddr.to_string()).await.unwrap();
    let mut watch = client.watch(0).await.unwrap();
    let mut seen = Vec::new();
    while let Some(s) = watch.next().await {
        let s = s.unwrap();
        let p = s.to_policy(Some(&c.model), Device::Cpu).unwrap();
        assert_eq!(p.version(), s.version);
        seen.push(s.version);
        if s.version >= 3 && s.updates >= 20 {
            break;
        }
    }
    assert!(seen.windows(2).all(|w| w[0] < w[1]), "{seen:?}");
    client
        .report_episodes(
            "eval-0",
            vec![pb::ActorEpisode {
                episode_return: 7.5,
                evaluation: true,
                length: 500,
                ..Default::default()
            }],
        )
        .await
        .unwrap();
    // A training episode's steps are the learner's x axis; the evaluation's are not.
    client
        .report_episodes(
            "actor-0",
            vec![pb::ActorEpisode {
                episode_return: 2.0,
                length: 40,
                ..Default::default()
            }],
        )
        .await
        .unwrap();
    // Weights published from now on carry those agent steps, for the evaluators' curves.
    let stamped = tokio::time::timeout(Duration::from_secs(30), async {
        while let Some(s) = watch.next().await {
            let s = s.unwrap();
            if s.agent_steps > 0 {
                return s;
            }
        }
        panic!("the watch ended");
    })
    .await
    .expect("a version stamped with agent steps");
    assert_eq!(stamped.agent_steps, 40);
    // The typed status RPC on the learner's port: what `warpzone train` and `status` read.
    let status = warpzone_learner::status::StatusClient::connect(&waddr.to_string())
        .await
        .unwrap()
        .status()
        .await
        .unwrap();
    assert_eq!(status.algorithm, "dqn");
    assert_eq!((status.agent_steps, status.episodes), (40, 1), "{status:?}");
    assert!(status.updates >= 20, "{status:?}");
    assert!(status.weights_version >= stamped.version, "{status:?}");
    assert_eq!(status.eval_return, 7.5);
    assert!(
        status.loss.is_finite() && status.mean_q.is_finite(),
        "{status:?}"
    );
    assert!(status.best_fitness.is_nan() && status.generation == 0);
    let text = scrape(maddr).await;
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    assert!(text.ends_with("# EOF\n"), "{text}");
    let value = |series: &str| {
        text.lines().find_map(|l| {
            l.strip_prefix(series)?
                .strip_prefix(' ')?
                .parse::<f64>()
                .ok()
        })
    };
    // The watch above saw 20 updates published, so at least as many were counted and timed.
    assert!(
        value("warpzone_learner_updates_total").is_some_and(|n| n >= 20.0),
        "{text}"
    );
    assert!(
        value("warpzone_learner_update_seconds_count").is_some_and(|n| n >= 20.0),
        "{text}"
    );
    assert_eq!(value("warpzone_learner_eval_return"), Some(7.5), "{text}");
    assert_eq!(
        value("warpzone_learner_episode_return"),
        Some(2.0),
        "{text}"
    );
    // Training episodes only: the evaluation episode counts in eval_return, not here.
    assert_eq!(
        value("warpzone_learner_episodes_total"),
        Some(1.0),
        "{text}"
    );
    // Only the training episode's steps: evaluation episodes are not agent steps of training.
    assert_eq!(
        value("warpzone_learner_agent_steps_total"),
        Some(40.0),
        "{text}"
    );
    let _ = stop_tx.send(());
    let summary = run.await.unwrap().unwrap();
    assert!(
        summary.updates >= 20 && summary.weights_version >= 4,
        "{summary:?}"
    );
    assert_eq!(summary.samples, summary.updates * 8);

    // Event files: valid records, the first is the file version, scalars are tagged.
    let tb: Vec<_> = std::fs::read_dir(dir.path().join("tb"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(tb.len(), 1);
    let events = read_events(&tb[0]).unwrap();
    assert_eq!(events[0].file_version.as_deref(), Some("brain.Event:2"));
    let tags: Vec<String> = events
        .iter()
        .flat_map(|e| {
            e.summary
                .iter()
                .flat_map(|s| s.value.iter().map(|v| v.tag.clone()))
        })
        .collect();
    for t in [
        "losses/loss",
        "losses/mean_q",
        "losses/td_error",
        "charts/updates",
        "perf/updates_per_s",
        "perf/samples_per_s",
        "charts/policy_lag",
    ] {
        assert!(tags.iter().any(|x| x == t), "missing {t} in {tags:?}");
    }
    // Checkpoints: the last two periodic ones and the final one remain; resume continues.
    let ckpts = warpzone_learner::checkpoint::CheckpointDir::new(dir.path().join("ckpt"), 2);
    let list = ckpts.list().unwrap();
    assert!(!list.is_empty() && list.len() <= 2, "{list:?}");
    assert_eq!(list.last().unwrap().0, summary.updates);
    let mut resumed = c.clone();
    resumed.checkpoint.resume = true;
    resumed.max_updates = Some(summary.updates + 5);
    let shared = Shared::new();
    let source = SyntheticSource::new(c.model.obs, c.model.num_actions, c.replay.batch_size, 4);
    let listeners = Listeners {
        weights: TcpListener::bind("127.0.0.1:0").await.unwrap(),
        metrics: None,
    };
    let again = warpzone_learner::run_with(
        resumed,
        Arc::new(source),
        listeners,
        shared,
        std::future::pending(),
    )
    .await
    .unwrap();
    assert_eq!(again.resumed_from, Some(summary.updates));
    assert_eq!(again.updates, summary.updates + 5);
}

#[test]
fn tfevents_records_are_framed_and_checksummed() {
    // The CRC32C check value and TFRecord's mask.
    assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    assert_eq!(masked_crc32c(b""), 0xa282_ead8);
    let dir = tempfile::tempdir().unwrap();
    let mut w = EventWriter::create(dir.path()).unwrap();
    w.scalars(
        7,
        &[
            ("loss", 0.25),
            ("mean_q", f64::NAN),
            ("updates_per_s", 40.0),
        ],
    )
    .unwrap();
    w.flush().unwrap();
    let ev = read_events(w.path()).unwrap();
    assert_eq!(ev.len(), 2);
    assert_eq!(ev[1].step, 7);
    let vals: Vec<(String, Option<f32>)> = ev[1]
        .summary
        .as_ref()
        .unwrap()
        .value
        .iter()
        .map(|v| (v.tag.clone(), v.simple_value))
        .collect();
    // Non-finite values are left out rather than written as NaN.
    assert_eq!(
        vals,
        vec![
            ("loss".into(), Some(0.25)),
            ("updates_per_s".into(), Some(40.0))
        ]
    );
    // Corruption is detected.
    let mut bytes = std::fs::read(w.path()).unwrap();
    let last = bytes.len() - 6;
    bytes[last] ^= 0xff;
    std::fs::write(w.path(), &bytes).unwrap();
    assert!(
        read_events(w.path())
            .unwrap_err()
            .to_string()
            .contains("crc")
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn learns_from_a_real_replay_server() {
    use warpzone_common::nstep::StepEnd;
    use warpzone_replay::client::ReplayClient;
    use warpzone_replay::rate_limiter::RateLimiterConfig;
    let (h, w) = (12, 10);
    let mut rc = support::small_config(h, w);
    rc.rate_limiter = RateLimiterConfig {
        min_size: 50,
        ..Default::default()
    };
    let server = support::TestServer::start(rc.clone()).await;
    // An actor inserts episodes.
    let client = ReplayClient::connect(&server.addr).await.unwrap();
    let mut ins = client.insert_stream(4).await.unwrap();
    for e in 0..6u64 {
        for ch in support::episode_chunks(0, e, 30, 8, StepEnd::Terminated, h, w) {
            ins.send(ch).await.unwrap();
        }
    }
    ins.finish().await.unwrap();

    let mut c = LearnerConfig::preset("rainbow").unwrap();
    c.device = "cpu".into();
    c.threads = Some(1);
    c.model = ModelConfig::mlp(rc.obs, 8, vec![16], 1.0 / 255.0);
    c.model.head.hidden = 8;
    c.replay.batch_size = 16;
    c.replay.samplers = 2;
    c.max_updates = Some(25);
    c.publish_every = 10;
    let listeners = Listeners {
        weights: TcpListener::bind("127.0.0.1:0").await.unwrap(),
        metrics: None,
    };
    let summary =
        warpzone_learner::run_with_replay(c, &server.addr, listeners, std::future::pending())
            .await
            .unwrap();
    assert_eq!(summary.updates, 25);
    assert_eq!(summary.samples, 25 * 16);
    let info = client.info().await.unwrap();
    assert!(info.samples_total >= 25 * 16, "{info:?}");
    server.stop().await;
}
