//! Evaluation reports choose `best.safetensors`, so only evaluators may send them: with a
//! token and an evaluator token installed (this test binary's process-wide security), a
//! report carrying only the general token (what every actor has) is refused and changes
//! nothing; the evaluators' token is accepted; plain episode reports need only the general
//! token. Real gRPC on 127.0.0.1.

use std::sync::Arc;

use tokio::net::TcpListener;
use tonic::metadata::MetadataValue;
use warpzone_policy::weights::{StatsTracker, WeightService, WeightStore, WeightsClient};
use warpzone_proto::net::{self, EVAL_TOKEN_HEADER, Security};
use warpzone_proto::v1 as pb;

fn request(eval: bool, eval_token: Option<&str>) -> tonic::Request<pb::ReportEpisodesRequest> {
    let mut r = tonic::Request::new(pb::ReportEpisodesRequest {
        actor_id: "someone".into(),
        episodes: vec![pb::ActorEpisode {
            episode_return: 1e9,
            length: 10,
            evaluation: eval,
            ..Default::default()
        }],
    });
    let m = r.metadata_mut();
    m.insert(
        warpzone_proto::PROTOCOL_HEADER,
        MetadataValue::from(warpzone_proto::PROTOCOL_VERSION),
    );
    m.insert("authorization", MetadataValue::from_static("Bearer actors"));
    if let Some(t) = eval_token {
        m.insert(EVAL_TOKEN_HEADER, MetadataValue::try_from(t).unwrap());
    }
    r
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_evaluators_report_evaluations() {
    net::install(
        Security::none()
            .with_token("actors")
            .unwrap()
            .with_eval_token("evaluators")
            .unwrap(),
    )
    .unwrap();
    let stats = StatsTracker::new(Arc::new(()));
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(warpzone_policy::weights::serve(
        listener,
        WeightService::new(WeightStore::new(), stats.clone()),
        async {
            let _ = stop_rx.await;
        },
    ));
    let ch = tonic::transport::Channel::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut raw = pb::learner_stats_service_client::LearnerStatsServiceClient::new(ch);

    // An actor's token forges nothing.
    for forged in [None, Some("actors"), Some("evaluators-not")] {
        let s = raw
            .report_episodes(request(true, forged))
            .await
            .unwrap_err();
        assert_eq!(s.code(), tonic::Code::PermissionDenied, "{s:?}");
        assert!(s.message().contains("WARPZONE_EVAL_TOKEN"), "{s:?}");
    }
    assert_eq!(stats.eval_summary().count, 0);
    // Training episodes need no evaluator token.
    raw.report_episodes(request(false, None)).await.unwrap();
    assert_eq!(stats.eval_summary().count, 0);
    // The evaluators' token is taken, and so is the installed client's (it sends it).
    raw.report_episodes(request(true, Some("evaluators")))
        .await
        .unwrap();
    assert_eq!(stats.eval_summary().count, 1);
    let mut client = WeightsClient::connect(&addr).await.unwrap();
    client
        .report_episodes(
            "evaluator",
            vec![pb::ActorEpisode {
                episode_return: 2.0,
                evaluation: true,
                ..Default::default()
            }],
        )
        .await
        .unwrap();
    assert_eq!(stats.eval_summary().count, 2);
    let _ = stop_tx.send(());
    server.await.unwrap().unwrap();
}
