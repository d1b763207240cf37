//! Operator commands against running services: `health` (the gRPC health check, for
//! container health checks and probes) and `status` (what a run is doing, as text or JSON).

use crate::rt::runtime;
use anyhow::{Context, Result, bail};
use clap::Args;
use std::time::Duration;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

#[derive(Args, Debug)]
pub struct HealthArgs {
    /// Server to check, `host:port` or `http(s)://host:port`.
    addr: String,
    /// Service name to check (default: the server as a whole).
    #[arg(long, default_value = "")]
    service: String,
    /// Seconds to wait for an answer.
    #[arg(long, default_value_t = 3.0)]
    timeout: f64,
}

/// Exits 0 when the server reports SERVING; anything else is an error naming what it said.
pub fn health(a: &HealthArgs) -> Result<()> {
    if !(a.timeout.is_finite() && a.timeout > 0.0) {
        bail!(
            "--timeout {} must be a positive number of seconds",
            a.timeout
        );
    }
    let timeout = Duration::from_secs_f64(a.timeout);
    runtime()?.block_on(async {
        let ep = warpzone_proto::net::endpoint(&a.addr)?
            .connect_timeout(timeout)
            .timeout(timeout);
        let ch = ep
            .connect()
            .await
            .with_context(|| format!("cannot reach {}", a.addr))?;
        let r = HealthClient::new(ch)
            .check(HealthCheckRequest {
                service: a.service.clone(),
            })
            .await
            .with_context(|| format!("health check of {} failed", a.addr))?
            .into_inner();
        match ServingStatus::try_from(r.status) {
            Ok(ServingStatus::Serving) => {
                println!("{} serving", a.addr);
                Ok(())
            }
            Ok(s) => bail!("{} reports {}", a.addr, s.as_str_name()),
            Err(_) => bail!("{} sent an unknown health status {}", a.addr, r.status),
        }
    })
}

#[derive(Args, Debug)]
pub struct StatusArgs {
    /// Replay server.
    #[arg(
        long,
        env = "WARPZONE_REPLAY_ADDR",
        default_value = "http://127.0.0.1:50051"
    )]
    replay_addr: String,
    /// Learner weight service.
    #[arg(
        long,
        env = "WARPZONE_LEARNER_ADDR",
        default_value = "http://127.0.0.1:50052"
    )]
    learner_addr: String,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// Replay size and counters and the learner's weight version. A service that can't be
/// reached is reported as such (and makes the command fail) rather than hiding the other.
pub fn status(a: &StatusArgs) -> Result<()> {
    runtime()?.block_on(async {
        let replay = match warpzone_replay::client::ReplayClient::connect(&a.replay_addr).await {
            Ok(c) => c.info().await.map_err(anyhow::Error::from),
            Err(e) => Err(e.into()),
        };
        let learner = match warpzone_policy::weights::WeightsClient::connect(&a.learner_addr).await
        {
            // An empty report is the cheapest call that answers with the latest version.
            Ok(mut c) => c
                .report_episodes("status", Vec::new())
                .await
                .map_err(anyhow::Error::from),
            Err(e) => Err(e.into()),
        };
        let mut out = serde_json::Map::new();
        match &replay {
            Ok(i) => {
                out.insert(
                    "replay".into(),
                    serde_json::json!({
                        "size": i.size,
                        "capacity": i.capacity,
                        "bytes": i.bytes,
                        "inserts_total": i.inserts_total,
                        "samples_total": i.samples_total,
                        "open_streams": i.open_streams,
                        "restored_items": i.restored_items,
                        "restored_streams": i.restored_streams,
                        "abandoned_steps": i.abandoned_steps,
                        "checkpoints_total": i.checkpoints_total,
                        "samples_per_insert": {
                            "target": i.target_samples_per_insert,
                            "realised": realised(i),
                            "error_buffer": i.error_buffer,
                            "min_size": i.min_size,
                        },
                    }),
                );
            }
            Err(e) => {
                out.insert("replay_error".into(), format!("{e:#}").into());
            }
        }
        match &learner {
            Ok(v) => {
                out.insert("learner".into(), serde_json::json!({ "weights_version": v }));
            }
            Err(e) => {
                out.insert("learner_error".into(), format!("{e:#}").into());
            }
        }
        if a.json {
            println!("{}", serde_json::Value::Object(out));
        } else {
            match &replay {
                Ok(i) => println!(
                    "replay  {}: {} / {} transitions, {} inserted, {} sampled, {} open streams, {} transitions and {} streams restored",
                    a.replay_addr,
                    i.size,
                    i.capacity,
                    i.inserts_total,
                    i.samples_total,
                    i.open_streams,
                    i.restored_items,
                    i.restored_streams
                ),
                Err(e) => println!("replay  {}: {e:#}", a.replay_addr),
            }
            if let Ok(i) = &replay {
                println!("replay  {}", ratio_line(i));
            }
            match &learner {
                Ok(v) => println!("learner {}: weights version {v}", a.learner_addr),
                Err(e) => println!("learner {}: {e:#}", a.learner_addr),
            }
        }
        match (replay, learner) {
            (Ok(_), Ok(_)) => Ok(()),
            _ => bail!("some services did not answer"),
        }
    })
}

/// The realised replay ratio (samples per insert past the burn-in), if sampling started.
fn realised(i: &warpzone_proto::v1::InfoResponse) -> Option<f64> {
    warpzone_replay::table::realised_ratio(i.samples_total, i.inserts_total, i.min_size)
}

/// `samples per insert 7.98 (target 8, error buffer 4096 samples, burn-in 5000)`.
pub fn ratio_line(i: &warpzone_proto::v1::InfoResponse) -> String {
    let got = realised(i).map_or_else(|| "- (burn-in)".to_owned(), |r| format!("{r:.2}"));
    if i.target_samples_per_insert > 0.0 {
        format!(
            "samples per insert {got} (target {}, error buffer {:.0} samples, burn-in {})",
            i.target_samples_per_insert, i.error_buffer, i.min_size
        )
    } else {
        format!(
            "samples per insert {got} (no ratio limit, burn-in {})",
            i.min_size
        )
    }
}
