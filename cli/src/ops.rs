//! Operator commands against running services: `health` (the gRPC health check, for
//! container health checks and probes) and `status` (what a run is doing, as text or JSON).

use crate::rt::runtime;
use anyhow::{Context, Result, bail};
use clap::Args;
use std::time::Duration;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use warpzone_learner::status::StatusClient;
use warpzone_proto::v1::LearnerStatusReply;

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
        let learner = match StatusClient::connect(&a.learner_addr).await {
            Ok(mut c) => c.status().await.map_err(anyhow::Error::from),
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
            Ok(l) => {
                out.insert("learner".into(), learner_json(l));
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
                Err(_) if learner.as_ref().is_ok_and(|l| l.algorithm != "dqn") => println!(
                    "replay  {}: none (a {} learner uses no replay server)",
                    a.replay_addr,
                    learner.as_ref().map_or("", |l| l.algorithm.as_str())
                ),
                Err(e) => println!("replay  {}: {e:#}", a.replay_addr),
            }
            if let Ok(i) = &replay {
                println!("replay  {}", ratio_line(i));
            }
            match &learner {
                Ok(l) => println!("learner {}: {}", a.learner_addr, learner_line(l)),
                Err(e) => println!("learner {}: {e:#}", a.learner_addr),
            }
        }
        match (replay, learner) {
            (Ok(_), Ok(_)) => Ok(()),
            // PPO and NEAT learners work without a replay server.
            (Err(_), Ok(l)) if l.algorithm != "dqn" => Ok(()),
            _ => bail!("some services did not answer"),
        }
    })
}

/// The learner's status as `warpzone status --json` prints it: non-finite values (a loss
/// before the first update) become null.
fn learner_json(l: &LearnerStatusReply) -> serde_json::Value {
    let f = |v: f64| v.is_finite().then_some(v);
    let mut v = serde_json::json!({
        "algorithm": l.algorithm,
        "updates": l.updates,
        "samples": l.samples,
        "agent_steps": l.agent_steps,
        "episodes": l.episodes,
        "weights_version": l.weights_version,
        "loss": f(l.loss),
        "mean_q": f(l.mean_q),
        "updates_per_s": f(l.updates_per_s),
        "stale_segments": l.stale_segments,
        "episode_return": f(l.episode_return),
        "eval_return": f(l.eval_return),
    });
    if l.algorithm == "neat" {
        v["neat"] = serde_json::json!({
            "generation": l.generation,
            "best_fitness": f(l.best_fitness),
            "species": l.species,
        });
    }
    v
}

/// `dqn, 1200 updates, weights version 40, 35000 agent steps in 212 episodes, loss 0.0123`;
/// NEAT: `neat, generation 12, best fitness 1893.5, 7 species, 840000 game steps`.
fn learner_line(l: &LearnerStatusReply) -> String {
    if l.algorithm == "neat" {
        return format!(
            "neat, generation {}, best fitness {:.1}, {} species, {} game steps",
            l.generation, l.best_fitness, l.species, l.samples
        );
    }
    let mut line = format!(
        "{}, {} updates, weights version {}, {} agent steps in {} episodes",
        l.algorithm, l.updates, l.weights_version, l.agent_steps, l.episodes
    );
    if l.loss.is_finite() {
        line.push_str(&format!(", loss {:.4}", l.loss));
    }
    if l.algorithm == "ppo" {
        line.push_str(&format!(", {} stale segments", l.stale_segments));
    }
    line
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
