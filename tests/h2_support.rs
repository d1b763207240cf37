//! A raw HTTP/2 gRPC client for tests that must misbehave in ways a real gRPC client never
//! does: send half a message and stall, or ask for an answer and never read it.

#![allow(dead_code)]

use bytes::Bytes;
use h2::client::SendRequest;
use h2::{RecvStream, SendStream};

/// One connection to `addr` whose streams start with a receive window of `window` bytes:
/// with a tiny window and no reads, the server cannot finish sending an answer.
pub async fn connect(addr: &str, window: u32) -> SendRequest<Bytes> {
    let tcp = tokio::net::TcpStream::connect(addr).await.unwrap();
    let (client, conn) = h2::client::Builder::new()
        .initial_window_size(window)
        .handshake::<_, Bytes>(tcp)
        .await
        .unwrap();
    tokio::spawn(async move {
        let _ = conn.await;
    });
    client
}

/// A gRPC message frame: the uncompressed flag, the length, then `payload`.
pub fn frame(payload: &[u8]) -> Bytes {
    frame_claiming(payload, payload.len())
}

/// A gRPC message frame whose length prefix claims `claimed` bytes but that carries only
/// `payload`: a half-sent message.
pub fn frame_claiming(payload: &[u8], claimed: usize) -> Bytes {
    let mut b = Vec::with_capacity(5 + payload.len());
    b.push(0);
    b.extend_from_slice(&u32::try_from(claimed).unwrap().to_be_bytes());
    b.extend_from_slice(payload);
    Bytes::from(b)
}

/// Opens a gRPC call of `path` (`/package.Service/Method`) with the protocol header and,
/// when given, a bearer token; the request body stays open for the caller to write.
pub async fn call(
    client: &mut SendRequest<Bytes>,
    addr: &str,
    path: &str,
) -> (h2::client::ResponseFuture, SendStream<Bytes>) {
    let req = http::Request::builder()
        .method("POST")
        .uri(format!("http://{addr}{path}"))
        .header("content-type", "application/grpc")
        .header("te", "trailers")
        .header(
            warpzone_proto::PROTOCOL_HEADER,
            warpzone_proto::PROTOCOL_VERSION.to_string(),
        )
        .body(())
        .unwrap();
    let mut ready = client.clone().ready().await.unwrap();
    ready.send_request(req, false).unwrap()
}

/// The gRPC status code and message a call ended with: from the headers of a
/// trailers-only answer, else from the trailers after the (drained) body.
pub async fn status(resp: http::Response<RecvStream>) -> (i32, String) {
    let (parts, mut body) = resp.into_parts();
    if let Some(s) = read_status(&parts.headers) {
        return s;
    }
    while let Some(chunk) = body.data().await {
        let chunk = chunk.unwrap();
        let _ = body.flow_control().release_capacity(chunk.len());
    }
    let trailers = body
        .trailers()
        .await
        .unwrap()
        .expect("the answer has trailers");
    read_status(&trailers).expect("the trailers carry grpc-status")
}

fn read_status(h: &http::HeaderMap) -> Option<(i32, String)> {
    let code = h.get("grpc-status")?.to_str().ok()?.parse().ok()?;
    let msg = h
        .get("grpc-message")
        .and_then(|m| m.to_str().ok())
        .unwrap_or_default();
    // grpc-message is percent-encoded; the tests only look for plain words in it.
    Some((code, msg.replace("%20", " ").replace("%3A", ":")))
}
