//! The actor's Prometheus metrics (`warpzone_actor_*`): its [`ActorStats`] counters,
//! encoded from their atomics at scrape time, and its acting histograms. The same registry
//! serves the DQN family's, PPO's and NEAT's actors; a counter one of them never moves
//! stays 0.

use std::sync::Arc;
use std::sync::atomic::AtomicU64;

use warpzone_telemetry::metrics::prometheus_client::encoding::DescriptorEncoder;
use warpzone_telemetry::metrics::prometheus_client::metrics::counter::ConstCounter;
use warpzone_telemetry::metrics::prometheus_client::metrics::gauge::ConstGauge;
use warpzone_telemetry::metrics::{Collector, Registry, encode_value};

use crate::stats::ActorStats;

/// The actor's registry: `stats`' counters and gauge, read at each scrape, and its
/// histograms (`warpzone_actor_inference_seconds`, `warpzone_actor_env_step_seconds`).
pub fn registry(stats: Arc<ActorStats>) -> Registry {
    let mut r = warpzone_telemetry::metrics::registry("actor");
    r.register(
        "inference_seconds",
        "Wall time of one policy forward pass over the envs' batch",
        stats.times.inference_seconds.clone(),
    );
    r.register(
        "env_step_seconds",
        "Wall time of one vectorised env step",
        stats.times.env_step_seconds.clone(),
    );
    r.register_collector(Box::new(StatsCollector(stats)));
    r
}

/// Encodes an actor's live counters as they are when scraped.
#[derive(Debug)]
struct StatsCollector(Arc<ActorStats>);

/// The counters exposed, by name (without `_total`, which the encoder appends), with help.
type CounterOf = fn(&ActorStats) -> &AtomicU64;
const COUNTERS: [(&str, &str, CounterOf); 18] = [
    (
        "agent_steps",
        "Agent steps taken, all envs together.",
        |s| &s.agent_steps,
    ),
    ("env_frames", "NES frames of the finished episodes.", |s| {
        &s.env_frames
    }),
    ("episodes", "Episodes finished.", |s| &s.episodes),
    ("flags", "Finished episodes that reached the flag.", |s| {
        &s.flags
    }),
    (
        "chunks_sent",
        "Replay chunks (DQN family) or rollout segments (PPO) sent.",
        |s| &s.chunks_sent,
    ),
    ("chunks_acked", "Chunks or segments acknowledged.", |s| {
        &s.chunks_acked
    }),
    (
        "steps_acked",
        "Steps in acknowledged chunks or segments.",
        |s| &s.steps_acked,
    ),
    (
        "items_acked",
        "Replay items created from acknowledged chunks.",
        |s| &s.items_acked,
    ),
    (
        "dropped_steps",
        "Steps dropped without being sent or stored.",
        |s| &s.dropped_steps,
    ),
    (
        "unconfirmed_steps",
        "Steps sent but never acknowledged.",
        |s| &s.unconfirmed_steps,
    ),
    (
        "resent_chunks",
        "Chunks sent again after a broken connection.",
        |s| &s.resent_chunks,
    ),
    ("reconnects", "Reconnections to the replay server.", |s| {
        &s.reconnects
    }),
    (
        "weight_updates",
        "Weight versions loaded after the first.",
        |s| &s.weight_updates,
    ),
    (
        "weights_refused",
        "Weights refused or failing to load.",
        |s| &s.weights_refused,
    ),
    (
        "segments_refused",
        "PPO segments the learner refused.",
        |s| &s.segments_refused,
    ),
    (
        "episodes_reported",
        "Episodes the learner acknowledged.",
        |s| &s.episodes_reported,
    ),
    ("episodes_unreported", "Episode reports dropped.", |s| {
        &s.episodes_unreported
    }),
    ("genomes_scored", "NEAT genomes played and scored.", |s| {
        &s.genomes_scored
    }),
];

impl Collector for StatsCollector {
    fn encode(&self, mut encoder: DescriptorEncoder<'_>) -> Result<(), std::fmt::Error> {
        let s = &*self.0;
        let none: [(&str, &str); 0] = [];
        for (name, help, of) in COUNTERS {
            let v = ConstCounter::new(ActorStats::get(of(s)));
            encode_value(&mut encoder, name, help, &none, &v)?;
        }
        encode_value(
            &mut encoder,
            "weights_version",
            "Weights version acted with (NEAT: the generation played).",
            &none,
            &ConstGauge::new(ActorStats::get(&s.weights_version)),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    /// The registry over a real socket: the values the acting code updates are the ones a
    /// scrape returns.
    #[tokio::test]
    async fn a_scrape_shows_the_live_counters_and_histograms() {
        let stats = Arc::new(ActorStats::default());
        let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = l.local_addr().unwrap();
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(warpzone_telemetry::metrics::serve(
            l,
            Arc::new(registry(stats.clone())),
            async {
                let _ = stop_rx.await;
            },
        ));
        ActorStats::add(&stats.agent_steps, 64);
        ActorStats::add(&stats.genomes_scored, 3);
        stats
            .weights_version
            .store(7, std::sync::atomic::Ordering::Relaxed);
        stats.times.inference_seconds.observe(0.004);
        stats.times.env_step_seconds.observe(0.02);
        stats.times.env_step_seconds.observe(0.03);

        let mut sock = tokio::net::TcpStream::connect(addr).await.unwrap();
        sock.write_all(b"GET /metrics HTTP/1.1\r\nhost: x\r\n\r\n")
            .await
            .unwrap();
        let mut text = String::new();
        tokio::time::timeout(Duration::from_secs(20), sock.read_to_string(&mut text))
            .await
            .unwrap()
            .unwrap();
        for line in [
            "warpzone_actor_agent_steps_total 64",
            "warpzone_actor_genomes_scored_total 3",
            "warpzone_actor_episodes_total 0",
            "warpzone_actor_weights_version 7",
            "warpzone_actor_inference_seconds_count 1",
            "warpzone_actor_env_step_seconds_count 2",
            "warpzone_actor_env_step_seconds_bucket{le=\"0.025\"} 1",
            "# TYPE warpzone_actor_flags counter",
        ] {
            assert!(
                text.contains(&format!("{line}\n")),
                "missing {line:?} in\n{text}"
            );
        }
        let _ = stop_tx.send(());
        server.await.unwrap();
    }
}
