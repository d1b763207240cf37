//! Transport security over real sockets: a replay server with TLS and a token, on
//! 127.0.0.1:0. The crate's client (which presents the process's token) works; a client
//! without the token, with a wrong one, or speaking plaintext is refused with a clear reason;
//! the health service answers without the token, so probes need no secret.
//!
//! Security is process-wide, so this file is its own test binary and installs it once.

#[path = "replay_support.rs"]
mod replay_support;

use replay_support::{TestServer, small_config};
use tonic::metadata::MetadataValue;
use warpzone_proto::net::{self, Security, Tls};
use warpzone_proto::v1;

const TOKEN: &str = "correct-horse-battery-staple";

/// A self-signed certificate for `localhost`, trusted as the CA by the client side.
fn install_security() {
    let cert = rcgen::generate_simple_self_signed(vec!["localhost".to_owned()]).unwrap();
    let cert_pem = cert.cert.pem().into_bytes();
    let key_pem = cert.signing_key.serialize_pem().into_bytes();
    let sec = Security::none().with_token(TOKEN).unwrap().with_tls(Tls {
        server: Some((cert_pem.clone(), key_pem)),
        ca: Some(cert_pem),
        client: true,
        domain: Some("localhost".to_owned()),
    });
    net::install(sec).unwrap();
}

async fn raw_info(addr: &str, token: Option<&str>) -> Result<v1::InfoResponse, tonic::Status> {
    let ch = net::endpoint(addr).unwrap().connect().await.unwrap();
    let mut req = tonic::Request::new(v1::InfoRequest {});
    req.metadata_mut().insert(
        warpzone_proto::PROTOCOL_HEADER,
        MetadataValue::from(warpzone_proto::PROTOCOL_VERSION),
    );
    if let Some(t) = token {
        req.metadata_mut()
            .insert("authorization", format!("Bearer {t}").parse().unwrap());
    }
    v1::replay_client::ReplayClient::new(ch)
        .info(req)
        .await
        .map(tonic::Response::into_inner)
}

#[tokio::test]
async fn tls_and_token_guard_the_replay_server() {
    install_security();
    let server = TestServer::start(small_config(8, 8)).await;
    // The certificate names localhost; the address stays the bare socket address.
    let addr = server.addr.trim_start_matches("http://").to_owned();

    // The crate's client: TLS (https by default once a CA is installed) and the token.
    let client = warpzone_replay::client::ReplayClient::connect(&addr)
        .await
        .expect("client with the token connects over TLS");
    let info = client.info().await.expect("authorised call");
    assert_eq!(info.size, 0);

    // No token, wrong token: refused, and the message says what to set.
    let e = raw_info(&addr, None).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unauthenticated);
    assert!(e.message().contains("WARPZONE_TOKEN"), "{}", e.message());
    let e = raw_info(&addr, Some("guess")).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unauthenticated);
    assert!(e.message().contains("wrong token"), "{}", e.message());
    // The right token on a raw request works: the check is the token, not the client.
    raw_info(&addr, Some(TOKEN)).await.unwrap();

    // Plaintext to a TLS server gets no answer from it.
    let plain = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect()
        .await;
    if let Ok(ch) = plain {
        let mut req = tonic::Request::new(v1::InfoRequest {});
        req.metadata_mut()
            .insert("authorization", format!("Bearer {TOKEN}").parse().unwrap());
        assert!(
            v1::replay_client::ReplayClient::new(ch)
                .info(req)
                .await
                .is_err(),
            "a plaintext request must not be served"
        );
    }

    // Health answers without a token.
    let ch = net::endpoint(&addr).unwrap().connect().await.unwrap();
    let r = tonic_health::pb::health_client::HealthClient::new(ch)
        .check(tonic_health::pb::HealthCheckRequest {
            service: String::new(),
        })
        .await
        .expect("health needs no token")
        .into_inner();
    assert_eq!(
        r.status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );

    // The server is still fine after the refusals.
    assert_eq!(client.info().await.unwrap().size, 0);
    server.stop().await;
}
