//! The evaluator's link to a running learner: waiting for (a given version of) its
//! weights, and reporting evaluation episodes back for its best-checkpoint choice.

use tokio::sync::watch;
use warpzone_policy::weights::{WeightsClient, WeightsError, WeightsSnapshot};
use warpzone_proto::v1 as pb;

use super::EvalError;
use super::report::EvalReport;
use crate::config::Backoff;
use crate::net;

/// Waits for the learner's weights (a given version, if asked for).
pub(super) async fn learner_weights(
    addr: &str,
    version: Option<u64>,
    backoff: &Backoff,
    stop: watch::Receiver<bool>,
) -> Result<(WeightsClient, WeightsSnapshot), EvalError> {
    let (mut client, snap) = net::first_weights(addr, backoff, stop).await?;
    let Some(v) = version else {
        return Ok((client, snap));
    };
    if snap.version == v {
        return Ok((client, snap));
    }
    if snap.version > v {
        return Err(EvalError::VersionGone {
            wanted: v,
            latest: snap.version,
        });
    }
    use futures::StreamExt;
    let mut w = client.watch(v.saturating_sub(1)).await?;
    while let Some(s) = w.next().await {
        let s = s?;
        if s.version >= v {
            if s.version > v {
                tracing::warn!(
                    wanted = v,
                    got = s.version,
                    "requested version was skipped; evaluating the next one"
                );
            }
            return Ok((client, s));
        }
    }
    Err(EvalError::Weights(WeightsError::BadReply(
        "watch stream ended".into(),
    )))
}

pub(super) async fn report_eval_episodes(client: &mut WeightsClient, r: &EvalReport) {
    let eps: Vec<pb::ActorEpisode> = r
        .per_episode
        .iter()
        .map(|e| pb::ActorEpisode {
            episode_return: e.ret,
            length: e.steps,
            policy_version: r.version.unwrap_or(0),
            evaluation: true,
            max_x: e.max_x,
            flag: e.flag,
            world: e
                .stage
                .split('-')
                .next()
                .and_then(|w| w.parse().ok())
                .unwrap_or(0),
            stage: e
                .stage
                .split('-')
                .nth(1)
                .and_then(|s| s.parse().ok())
                .unwrap_or(0),
            frames: e.frames,
            actor_id: "evaluator".into(),
        })
        .collect();
    if let Err(e) = client.report_episodes("evaluator", eps).await {
        tracing::warn!(error = %e, "reporting evaluation episodes failed");
    }
}
