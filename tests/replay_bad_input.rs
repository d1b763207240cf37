//! Bad input over gRPC: each is refused with a clear status, the server stays up and keeps
//! everything it had accepted.

#[path = "replay_support.rs"]
mod support;

use bytes::Bytes;
use support::{TestServer, episode_chunks, small_config};
use tonic::Code;
use tonic::metadata::MetadataValue;
use warpzone_common::nstep::StepEnd;
use warpzone_proto::v1;
use warpzone_replay::chunk::Chunk;
use warpzone_replay::client::{ClientError, ReplayClient};

const H: usize = 8;
const W: usize = 8;

type Raw = v1::replay_client::ReplayClient<tonic::transport::Channel>;

async fn raw(addr: &str) -> Raw {
    Raw::connect(format!("http://{addr}")).await.unwrap()
}

fn with_version<T>(msg: T, version: Option<&str>) -> tonic::Request<T> {
    let mut req = tonic::Request::new(msg);
    if let Some(v) = version {
        req.metadata_mut().insert(
            warpzone_proto::PROTOCOL_HEADER,
            MetadataValue::try_from(v).unwrap(),
        );
    }
    req
}

/// Sends one chunk on a fresh insert stream and returns the refusal.
async fn refuse(client: &ReplayClient, chunk: Chunk) -> tonic::Status {
    let mut ins = client.insert_stream(1).await.unwrap();
    let err = match ins.send(chunk).await {
        Err(e) => e,
        Ok(()) => ins
            .flush()
            .await
            .expect_err("the server accepted a bad chunk"),
    };
    match err {
        ClientError::Status(s) => s,
        other => panic!("expected a status, got {other}"),
    }
}

/// Sends a raw protobuf chunk (for what the typed client cannot express).
async fn refuse_raw(addr: &str, chunk: v1::ReplayChunk) -> tonic::Status {
    let mut c = raw(addr).await;
    let req = with_version(
        tokio_stream::iter(vec![v1::InsertRequest { chunk: Some(chunk) }]),
        Some(&warpzone_proto::PROTOCOL_VERSION.to_string()),
    );
    let mut acks = match c.insert(req).await {
        Ok(r) => r.into_inner(),
        Err(s) => return s,
    };
    match acks.message().await {
        Err(s) => s,
        Ok(m) => panic!("expected a refusal, got {m:?}"),
    }
}

fn good_chunk() -> Chunk {
    episode_chunks(9, 9, 4, 4, StepEnd::Terminated, H, W).remove(0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_is_refused_and_nothing_is_lost() {
    let mut config = small_config(H, W);
    config.max_message_bytes = 1 << 20;
    // The test chunks use actions 0..7; alpha 1 is where one huge priority used to make
    // the sum tree's total infinite and every sample fail.
    config.num_actions = Some(7);
    config.alpha = 1.0;
    config.max_sample_streams = 2;
    let server = TestServer::start(config).await;
    let client = ReplayClient::connect(&server.addr).await.unwrap();
    let mut ins = client.insert_stream(4).await.unwrap();
    for c in episode_chunks(0, 0, 30, 7, StepEnd::Terminated, H, W) {
        ins.send(c).await.unwrap();
    }
    ins.finish().await.unwrap();
    let before = client.info().await.unwrap();
    assert_eq!(before.size, 30);

    // Wrong frame size.
    let wrong = episode_chunks(1, 1, 3, 3, StepEnd::Terminated, H + 1, W).remove(0);
    let s = refuse(&client, wrong).await;
    assert_eq!(s.code(), Code::InvalidArgument);
    assert!(
        s.message().contains("9x8") && s.message().contains("resize"),
        "{}",
        s.message()
    );

    // A frame that decompresses to the wrong number of bytes.
    let mut c = good_chunk();
    c.frames[1] = warpzone_replay::frames::compress(&[1u8; H * W - 3]);
    let s = refuse(&client, c).await;
    assert_eq!(s.code(), Code::InvalidArgument);
    assert!(s.message().contains("frame of step 1"), "{}", s.message());

    // Wrong dtype.
    let mut p = good_chunk().into_proto();
    p.dtype = 0;
    let s = refuse_raw(&server.addr, p).await;
    assert_eq!(s.code(), Code::InvalidArgument);
    assert!(s.message().contains("uint8"), "{}", s.message());

    // NaN and infinite rewards, infinite initial priorities.
    let mut c = good_chunk();
    c.rewards[2] = f32::NAN;
    let s = refuse(&client, c).await;
    assert!(
        s.code() == Code::InvalidArgument && s.message().contains("rewards must be finite"),
        "{}",
        s.message()
    );
    let mut c = good_chunk();
    c.rewards[0] = f32::INFINITY;
    assert_eq!(refuse(&client, c).await.code(), Code::InvalidArgument);
    let mut c = good_chunk();
    c.priorities = Some(vec![1.0, f32::INFINITY, 1.0, 1.0]);
    let s = refuse(&client, c).await;
    assert!(
        s.message().contains("priorities must be finite"),
        "{}",
        s.message()
    );

    // Poisoned data: an action outside the action set, a reward whose n-step return would
    // overflow, an initial priority that would overflow the sum tree.
    let mut c = good_chunk();
    c.actions[1] = 99;
    let s = refuse(&client, c).await;
    assert!(
        s.code() == Code::InvalidArgument
            && s.message().contains("action of step 1 is 99")
            && s.message().contains("7 actions"),
        "{}",
        s.message()
    );
    let mut c = good_chunk();
    c.rewards[1] = 3e38;
    let s = refuse(&client, c).await;
    assert!(s.message().contains("within +-1e6"), "{}", s.message());
    let mut c = good_chunk();
    c.priorities = Some(vec![1.0, 1e30, 1.0, 1.0]);
    assert_eq!(refuse(&client, c).await.code(), Code::InvalidArgument);

    // A chunk continuing an episode the server never saw.
    let c = episode_chunks(5, 5, 10, 5, StepEnd::Terminated, H, W).remove(1);
    let s = refuse(&client, c).await;
    assert_eq!(s.code(), Code::FailedPrecondition);
    assert!(
        s.message().contains("start a new episode"),
        "{}",
        s.message()
    );

    // An oversized message.
    let mut p = good_chunk().into_proto();
    p.frames[0] = Bytes::from(vec![7u8; 2 << 20]);
    let s = refuse_raw(&server.addr, p).await;
    assert!(
        matches!(s.code(), Code::OutOfRange | Code::ResourceExhausted),
        "{s:?}"
    );
    assert!(s.message().contains("too large"), "{}", s.message());

    // Priority updates: NaN, unknown key, length mismatch.
    let e = client
        .update_priorities(&[1, 2], &[1.0, f64::NAN])
        .await
        .unwrap_err();
    let s = e.status().unwrap();
    assert_eq!(s.code(), Code::InvalidArgument);
    assert!(s.message().contains("key 2"), "{}", s.message());
    let e = client
        .update_priorities(&[1, 1_000_000], &[1.0, 1.0])
        .await
        .unwrap_err();
    let s = e.status().unwrap();
    assert_eq!(s.code(), Code::NotFound);
    assert!(s.message().contains("never issued"), "{}", s.message());
    let e = client.update_priorities(&[1], &[]).await.unwrap_err();
    assert_eq!(e.status().unwrap().code(), Code::InvalidArgument);
    // Two priorities of 1e308 would sum to infinity: refused, and sampling goes on.
    let e = client
        .update_priorities(&[1, 2], &[1e308, 1e308])
        .await
        .unwrap_err();
    let s = e.status().unwrap();
    assert!(
        s.code() == Code::InvalidArgument && s.message().contains("0..=1e12"),
        "{}",
        s.message()
    );

    // More sample streams than the server allows: the extra one is refused, and once
    // one closes a new one opens.
    {
        let mut open = Vec::new();
        for _ in 0..2 {
            open.push(client.sample_stream(4, 0.4, 1).await.unwrap());
        }
        let e = client.sample_stream(4, 0.4, 1).await.unwrap_err();
        let s = e.status().unwrap();
        assert!(
            s.code() == Code::ResourceExhausted && s.message().contains("max_sample_streams"),
            "{}",
            s.message()
        );
        drop(open.pop());
        let t0 = std::time::Instant::now();
        loop {
            match client.sample_stream(4, 0.4, 1).await {
                Ok(s) => {
                    open.push(s);
                    break;
                }
                Err(_) if t0.elapsed().as_secs() < 10 => {
                    tokio::time::sleep(std::time::Duration::from_millis(20)).await
                }
                Err(e) => panic!("no stream after one closed: {e}"),
            }
        }
    }

    // Bad sample requests.
    let e = client.sample_stream(0, 0.4, 1).await.unwrap_err();
    assert_eq!(e.status().unwrap().code(), Code::InvalidArgument);
    let e = client.sample_stream(4, f64::NAN, 1).await.unwrap_err();
    assert!(e.status().unwrap().message().contains("beta"));

    // Another protocol version (the one before this build's), and none at all.
    let mut r = raw(&server.addr).await;
    let old = (warpzone_proto::PROTOCOL_VERSION - 1).to_string();
    let s = r
        .info(with_version(v1::InfoRequest {}, Some(&old)))
        .await
        .unwrap_err();
    assert_eq!(s.code(), Code::FailedPrecondition);
    assert!(
        s.message().contains(&format!("protocol {old}"))
            && s.message()
                .contains(&format!("speaks {}", warpzone_proto::PROTOCOL_VERSION)),
        "{}",
        s.message()
    );
    let s = r
        .info(with_version(v1::InfoRequest {}, None))
        .await
        .unwrap_err();
    assert!(
        s.message().contains(warpzone_proto::PROTOCOL_HEADER),
        "{}",
        s.message()
    );

    // Still up, nothing lost, and still accepting good data.
    let after = client.info().await.unwrap();
    assert_eq!(after.size, before.size);
    assert_eq!(after.inserts_total, before.inserts_total);
    let out = client
        .update_priorities(&[0, 29], &[2.0, 3.0])
        .await
        .unwrap();
    assert_eq!(out.updated, 2);
    let mut ins = client.insert_stream(1).await.unwrap();
    ins.send(good_chunk()).await.unwrap();
    ins.finish().await.unwrap();
    let mut batches = client.sample_stream(8, 0.4, 1).await.unwrap();
    assert_eq!(batches.next().await.unwrap().unwrap().len(), 8);
    assert_eq!(client.info().await.unwrap().size, 34);
    drop(batches);
    server.stop().await;
}

/// Passes bytes through unchanged: lets a test put what no typed client can on the wire.
#[derive(Debug, Clone, Default)]
struct RawCodec;

impl tonic::codec::Codec for RawCodec {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = RawCodec;
    type Decoder = RawCodec;
    fn encoder(&mut self) -> Self::Encoder {
        RawCodec
    }
    fn decoder(&mut self) -> Self::Decoder {
        RawCodec
    }
}

impl tonic::codec::Encoder for RawCodec {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn encode(
        &mut self,
        item: Vec<u8>,
        dst: &mut tonic::codec::EncodeBuf<'_>,
    ) -> Result<(), tonic::Status> {
        use bytes::BufMut;
        dst.put_slice(&item);
        Ok(())
    }
}

impl tonic::codec::Decoder for RawCodec {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn decode(
        &mut self,
        src: &mut tonic::codec::DecodeBuf<'_>,
    ) -> Result<Option<Vec<u8>>, tonic::Status> {
        use bytes::Buf;
        let n = src.remaining();
        Ok(Some(src.copy_to_bytes(n).to_vec()))
    }
}

/// Bytes that are no protobuf are refused as INVALID_ARGUMENT (an actor drops what it sent)
/// rather than INTERNAL (which an actor reads as "resend", forever), on a stream and on a
/// unary call, and the server keeps serving.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn undecodable_messages_are_invalid_arguments() {
    let server = TestServer::start(small_config(H, W)).await;
    let channel = tonic::transport::Endpoint::from_shared(format!("http://{}", server.addr))
        .unwrap()
        .connect()
        .await
        .unwrap();
    // Field 1 (the chunk) as a length-delimited value longer than the message.
    let garbage = vec![0x0a, 0xff, 0x01, 0x02];
    let version = warpzone_proto::PROTOCOL_VERSION.to_string();
    let mut grpc = tonic::client::Grpc::new(channel.clone());
    grpc.ready().await.unwrap();
    let req = with_version(tokio_stream::iter(vec![garbage.clone()]), Some(&version));
    let path = tonic::codegen::http::uri::PathAndQuery::from_static("/warpzone.v1.Replay/Insert");
    let status = match grpc.streaming(req, path, RawCodec).await {
        Err(s) => s,
        Ok(r) => r
            .into_inner()
            .message()
            .await
            .expect_err("garbage was acknowledged"),
    };
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(status.message().contains("cannot decode"), "{status:?}");

    let mut grpc = tonic::client::Grpc::new(channel);
    grpc.ready().await.unwrap();
    let path = tonic::codegen::http::uri::PathAndQuery::from_static(
        "/warpzone.v1.Replay/UpdatePriorities",
    );
    let status = grpc
        .unary(with_version(garbage, Some(&version)), path, RawCodec)
        .await
        .expect_err("a garbage update was accepted");
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");

    let client = ReplayClient::connect(&server.addr).await.unwrap();
    assert_eq!(client.info().await.unwrap().size, 0);
    server.stop().await;
}
