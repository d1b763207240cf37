//! What one client can make a server hold, and for how long, over real sockets with a raw
//! HTTP/2 client that misbehaves on purpose: a half-sent chunk on an insert stream ends
//! with DEADLINE_EXCEEDED, a half-sent unary request (the unauthenticated health check
//! included) is cancelled at the request deadline, an oversized health check is refused,
//! and GetWeights answers that are never read are bounded by `learner.max_weight_watchers`.

#[path = "h2_support.rs"]
mod h2s;
#[path = "replay_support.rs"]
mod support;

use std::sync::Arc;
use std::time::Duration;

use support::{TestServer, episode_chunks, small_config};
use tokio::net::TcpListener;
use warpzone_common::nstep::StepEnd;
use warpzone_policy::model::ModelConfig;
use warpzone_policy::weights::{
    StatsTracker, WeightService, WeightStore, WeightsClient, WeightsError, WeightsSnapshot,
};
use warpzone_replay::ReplayConfig;
use warpzone_replay::client::ReplayClient;

const DEADLINE_EXCEEDED: i32 = tonic::Code::DeadlineExceeded as i32;
const CANCELLED: i32 = tonic::Code::Cancelled as i32;
const OUT_OF_RANGE: i32 = tonic::Code::OutOfRange as i32;

/// The longest any single answer below may take: far above the 1 s deadlines under test, so
/// only a server that never ends the call fails it.
const GUARD: Duration = Duration::from_secs(30);

fn replay_config() -> ReplayConfig {
    ReplayConfig {
        message_timeout_s: 1,
        request_timeout_s: 1,
        ..small_config(8, 8)
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_half_sent_chunk_ends_its_insert_stream_and_others_go_on() {
    let server = TestServer::start(replay_config()).await;
    let mut raw = h2s::connect(&server.addr, 65_535).await;
    let (resp, mut body) = h2s::call(&mut raw, &server.addr, "/warpzone.v1.Replay/Insert").await;
    // A length prefix of 1 MiB followed by 100 bytes, then nothing.
    body.send_data(h2s::frame_claiming(&[7u8; 100], 1 << 20), false)
        .unwrap();
    let resp = tokio::time::timeout(GUARD, resp).await.unwrap().unwrap();
    let (code, msg) = tokio::time::timeout(GUARD, h2s::status(resp))
        .await
        .expect("the stalled insert stream was never ended");
    assert_eq!(code, DEADLINE_EXCEEDED, "{msg}");
    assert!(msg.contains("no complete message"), "{msg}");

    // A well-behaved actor on the same server is unaffected.
    let client = ReplayClient::connect(&server.addr).await.unwrap();
    let chunks = episode_chunks(1, 1, 12, 4, StepEnd::Terminated, 8, 8);
    let mut stream = client.insert_stream(4).await.unwrap();
    for c in chunks {
        stream.send(c).await.unwrap();
    }
    assert_eq!(stream.finish().await.unwrap().len(), 3);
    assert_eq!(client.info().await.unwrap().size, 12);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn half_sent_unary_requests_are_cancelled_at_the_deadline() {
    let server = TestServer::start(replay_config()).await;
    let mut raw = h2s::connect(&server.addr, 65_535).await;
    for path in ["/warpzone.v1.Replay/Info", "/grpc.health.v1.Health/Check"] {
        let (resp, mut body) = h2s::call(&mut raw, &server.addr, path).await;
        body.send_data(h2s::frame_claiming(&[0u8; 3], 200), false)
            .unwrap();
        let resp = tokio::time::timeout(GUARD, resp)
            .await
            .unwrap_or_else(|_| panic!("{path}: the half-sent request was never answered"))
            .unwrap();
        let (code, msg) = h2s::status(resp).await;
        assert_eq!(code, CANCELLED, "{path}: {msg}");
        assert!(msg.contains("Timeout expired"), "{path}: {msg}");
    }
    // The health check reads at most 1 KiB: a bigger one is refused at once.
    let (resp, mut body) = h2s::call(&mut raw, &server.addr, "/grpc.health.v1.Health/Check").await;
    body.send_data(h2s::frame(&[0u8; 4096]), true).unwrap();
    let (code, msg) = h2s::status(resp.await.unwrap()).await;
    assert_eq!(code, OUT_OF_RANGE, "{msg}");
    // Whole requests are still served.
    let client = ReplayClient::connect(&server.addr).await.unwrap();
    assert_eq!(client.info().await.unwrap().size, 0);
    server.stop().await;
}

fn big_snapshot() -> WeightsSnapshot {
    let model = ModelConfig::mlp(
        warpzone_common::batch::ObsShape {
            stack: 1,
            height: 2,
            width: 2,
        },
        2,
        vec![4],
        1.0,
    );
    // The service sends the bytes as they are: only their size matters here.
    WeightsSnapshot::new(1, 10, model, vec![0u8; 1 << 20])
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unread_weight_answers_are_bounded_and_freed_with_their_connection() {
    let store = WeightStore::new();
    store.publish(big_snapshot());
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(warpzone_policy::weights::serve(
        listener,
        WeightService::new(store, StatsTracker::new(Arc::new(()))).with_max_watchers(2),
        async {
            let _ = stop_rx.await;
        },
    ));
    // Two clients ask for the weights with a 16-byte window and never read the answer.
    let request = prost::Message::encode_to_vec(&warpzone_proto::v1::GetWeightsRequest {
        any_version: true,
        ..Default::default()
    });
    let mut stalled = Vec::new();
    for _ in 0..2 {
        let mut raw = h2s::connect(&addr, 16).await;
        let (resp, mut body) =
            h2s::call(&mut raw, &addr, "/warpzone.v1.WeightService/GetWeights").await;
        body.send_data(h2s::frame(&request), true).unwrap();
        let resp = tokio::time::timeout(GUARD, resp).await.unwrap().unwrap();
        assert_eq!(resp.status(), 200);
        assert!(
            resp.headers().get("grpc-status").is_none(),
            "{:?}",
            resp.headers()
        );
        stalled.push((raw, resp));
    }
    let mut client = WeightsClient::connect(&addr).await.unwrap();
    let e = client.latest().await.map(|s| s.version).unwrap_err();
    assert!(
        matches!(&e, WeightsError::Rpc(s) if s.code() == tonic::Code::ResourceExhausted),
        "{e}"
    );
    assert!(e.to_string().contains("max_weight_watchers"), "{e}");

    // One stalled client goes away: its answer is dropped and its slot is free again.
    drop(stalled.pop());
    let start = std::time::Instant::now();
    let answered = loop {
        match client.latest().await {
            Ok(s) => break s,
            Err(e) => assert!(start.elapsed() < GUARD, "no slot was freed: {e}"),
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    };
    assert_eq!(answered.safetensors.len(), 1 << 20);
    // Graceful shutdown waits for open calls: the last stalled client hangs up first.
    drop(stalled);
    let _ = stop_tx.send(());
    server.await.unwrap().unwrap();
}
