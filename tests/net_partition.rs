//! A network partition between a client and the replay server, made by a TCP proxy that
//! stops forwarding while both sockets stay open (a half-open link: no FIN, no RST).
//! HTTP/2 keepalive pings must notice it and close the connection, so the client's wait
//! ends with an error its reconnect logic handles, and once the partition heals a new
//! connection carries data again. Without keepalive the wait never ends.

#[path = "proxy_support.rs"]
mod proxy_support;
#[path = "replay_support.rs"]
mod support;

use std::time::{Duration, Instant};

use proxy_support::proxy;
use support::{TestServer, episode_chunks, small_config};
use warpzone_common::nstep::StepEnd;
use warpzone_replay::client::ReplayClient;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_half_open_link_is_noticed_and_a_healed_one_carries_data_again() {
    let server = TestServer::start(small_config(8, 8)).await;
    let (via, freeze) = proxy(server.addr.clone()).await;
    let client = ReplayClient::connect(&via).await.unwrap();
    let mut chunks = episode_chunks(0, 0, 40, 10, StepEnd::Terminated, 8, 8).into_iter();
    let mut ins = client.insert_stream(1).await.unwrap();
    ins.send(chunks.next().unwrap()).await.unwrap();
    ins.flush().await.unwrap();

    freeze.send_replace(true);
    let t0 = Instant::now();
    // The chunk goes into the frozen link; its ack can never come back.
    let sent = ins.send(chunks.next().unwrap()).await;
    let waited = match sent {
        Err(_) => Ok(()),
        Ok(()) => tokio::time::timeout(Duration::from_secs(90), ins.flush())
            .await
            .map(|r| assert!(r.is_err(), "an ack came through a frozen link")),
    };
    assert!(
        waited.is_ok(),
        "the client still waits after 90 s on a dead link: no keepalive noticed it"
    );
    let noticed = t0.elapsed();
    assert!(
        noticed < Duration::from_secs(60),
        "noticed only after {noticed:?}"
    );

    freeze.send_replace(false);
    let healed = Instant::now();
    let client = ReplayClient::connect(&via).await.unwrap();
    let mut ins = client.insert_stream(1).await.unwrap();
    for c in episode_chunks(1, 1, 20, 10, StepEnd::Terminated, 8, 8) {
        ins.send(c).await.unwrap();
    }
    ins.finish().await.unwrap();
    let info = ReplayClient::connect(&server.addr)
        .await
        .unwrap()
        .info()
        .await
        .unwrap();
    assert!(info.inserts_total >= 20, "{info:?}");
    eprintln!(
        "dead link noticed after {noticed:?}; data flowing again {:?} after healing",
        healed.elapsed()
    );
    server.stop().await;
}
