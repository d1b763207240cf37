//! Counters an actor exposes while it runs (tests and the bench poll them, `/metrics`
//! encodes them) and the summary it returns.

use std::sync::atomic::{AtomicU64, Ordering};

use warpzone_telemetry::metrics::Histogram;

/// Live counters; every field only grows except `weights_version`.
#[derive(Debug, Default)]
pub struct ActorStats {
    /// Agent steps taken, all envs together.
    pub agent_steps: AtomicU64,
    /// Episodes finished, all envs together.
    pub episodes: AtomicU64,
    /// Finished episodes that reached the flag (or axe).
    pub flags: AtomicU64,
    /// NES frames of the finished episodes, as their records count them.
    pub env_frames: AtomicU64,
    /// NEAT: genomes played to the end of their game and scored.
    pub genomes_scored: AtomicU64,
    /// Chunks handed to the replay server's insert stream, each counted once (sending one
    /// again after a reconnection counts in `resent_chunks`). Every one of them is either
    /// acknowledged or counted in `unconfirmed_steps`.
    pub chunks_sent: AtomicU64,
    /// Chunks the server acknowledged (stored, or already stored when resent).
    pub chunks_acked: AtomicU64,
    /// Steps in acknowledged chunks.
    pub steps_acked: AtomicU64,
    /// Replay items the server created from our acknowledged chunks: as its acks report,
    /// and for a resend it acknowledged as a duplicate, the items its first send created.
    pub items_acked: AtomicU64,
    /// Steps dropped without being sent: built while the server was unreachable (their
    /// stream then restarts its segment), the rest of such a segment until it restarts, or
    /// the unsent rest of a segment restarted by a reset (`segment_resets`).
    pub dropped_steps: AtomicU64,
    /// Steps sent but never acknowledged: in flight when every segment was reset or when
    /// the actor stopped without a working connection. The server may or may not have
    /// stored them. Chunks in flight when a connection breaks are resent instead, so they
    /// count here only if resending them failed.
    pub unconfirmed_steps: AtomicU64,
    /// Acknowledged steps the server still held back for their n-step return when their
    /// segment was restarted (after a dropped chunk or a reset): they never become items.
    pub abandoned_steps: AtomicU64,
    /// Chunks sent again on a new connection because the previous one broke before their
    /// ack came, oldest first and before any new chunk.
    pub resent_chunks: AtomicU64,
    /// Resent chunks the server acknowledged as duplicates: it had stored them, the ack was
    /// lost with the connection.
    pub duplicate_acks: AtomicU64,
    /// Times every stream's segment was restarted because the server refused a resent or
    /// continuing chunk (it restarted from an older checkpoint or without one) or the
    /// connection broke again before the resent chunks were acknowledged.
    pub segment_resets: AtomicU64,
    /// Items acknowledged on the current replay connection (reset at each connection): what
    /// a freshly restarted server holds from this actor. Duplicates add nothing.
    pub items_acked_connection: AtomicU64,
    /// Successful (re)connections to the replay server after the first.
    pub reconnects: AtomicU64,
    /// Version of the weights the actor acts with.
    pub weights_version: AtomicU64,
    /// Weight versions loaded after the first.
    pub weight_updates: AtomicU64,
    /// Weights refused (another model config) or failing to load.
    pub weights_refused: AtomicU64,
    /// PPO: rollout segments the learner refused as malformed (their steps are lost).
    pub segments_refused: AtomicU64,
    /// Episodes the learner acknowledged in a report.
    pub episodes_reported: AtomicU64,
    /// Episode reports dropped (stats queue full or the learner unreachable too long).
    pub episodes_unreported: AtomicU64,
    /// How long acting's steps take, one observation per batch.
    pub times: ActingTimes,
}

/// Wall times of acting's two halves, observed once per batch of envs (never per frame).
#[derive(Debug, Clone)]
pub struct ActingTimes {
    /// One policy forward pass over the envs' observations (NEAT: the pass's genomes, one
    /// env after the other, summed).
    pub inference_seconds: Histogram,
    /// One vectorised env step (NEAT: each env's step in one pass, summed).
    pub env_step_seconds: Histogram,
}

impl Default for ActingTimes {
    fn default() -> Self {
        ActingTimes {
            inference_seconds: warpzone_telemetry::metrics::latency_histogram(),
            env_step_seconds: warpzone_telemetry::metrics::latency_histogram(),
        }
    }
}

impl ActorStats {
    /// Reads a counter (relaxed).
    pub fn get(c: &AtomicU64) -> u64 {
        c.load(Ordering::Relaxed)
    }

    pub(crate) fn add(c: &AtomicU64, n: u64) {
        c.fetch_add(n, Ordering::Relaxed);
    }

    /// Counts a finished episode: it, its flag and its frames.
    pub(crate) fn count_episode(&self, rec: &EpisodeRecord) {
        Self::add(&self.episodes, 1);
        Self::add(&self.flags, u64::from(rec.flag));
        Self::add(&self.env_frames, rec.frames);
    }
}

/// What a finished actor run did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ActorSummary {
    /// The actor's id (`ActorConfig::actor_id`).
    pub actor_id: String,
    /// Agent steps taken, all envs together.
    pub agent_steps: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Wall-clock run time, in seconds.
    pub seconds: f64,
    /// `agent_steps / seconds` (0 when `seconds` is 0).
    pub agent_steps_per_s: f64,
    /// See [`ActorStats::chunks_sent`].
    pub chunks_sent: u64,
    /// See [`ActorStats::chunks_acked`].
    pub chunks_acked: u64,
    /// See [`ActorStats::steps_acked`].
    pub steps_acked: u64,
    /// See [`ActorStats::items_acked`].
    pub items_acked: u64,
    /// See [`ActorStats::dropped_steps`].
    pub dropped_steps: u64,
    /// See [`ActorStats::unconfirmed_steps`].
    pub unconfirmed_steps: u64,
    /// See [`ActorStats::abandoned_steps`].
    pub abandoned_steps: u64,
    /// See [`ActorStats::resent_chunks`] (0 in summaries written before it existed).
    #[serde(default)]
    pub resent_chunks: u64,
    /// See [`ActorStats::duplicate_acks`] (0 in summaries written before it existed).
    #[serde(default)]
    pub duplicate_acks: u64,
    /// See [`ActorStats::segment_resets`] (0 in summaries written before it existed).
    #[serde(default)]
    pub segment_resets: u64,
    /// See [`ActorStats::reconnects`].
    pub reconnects: u64,
    /// Version of the weights acted with at the end.
    pub weights_version: u64,
    /// See [`ActorStats::weight_updates`].
    pub weight_updates: u64,
    /// See [`ActorStats::weights_refused`].
    pub weights_refused: u64,
    /// See [`ActorStats::episodes_reported`].
    pub episodes_reported: u64,
    /// See [`ActorStats::episodes_unreported`].
    pub episodes_unreported: u64,
}

impl ActorSummary {
    /// Snapshots `s` after a run of `seconds` seconds.
    pub fn from_stats(actor_id: String, s: &ActorStats, seconds: f64) -> Self {
        let g = ActorStats::get;
        let steps = g(&s.agent_steps);
        ActorSummary {
            actor_id,
            agent_steps: steps,
            episodes: g(&s.episodes),
            seconds,
            agent_steps_per_s: if seconds > 0.0 {
                steps as f64 / seconds
            } else {
                0.0
            },
            chunks_sent: g(&s.chunks_sent),
            chunks_acked: g(&s.chunks_acked),
            steps_acked: g(&s.steps_acked),
            items_acked: g(&s.items_acked),
            dropped_steps: g(&s.dropped_steps),
            unconfirmed_steps: g(&s.unconfirmed_steps),
            abandoned_steps: g(&s.abandoned_steps),
            resent_chunks: g(&s.resent_chunks),
            duplicate_acks: g(&s.duplicate_acks),
            segment_resets: g(&s.segment_resets),
            reconnects: g(&s.reconnects),
            weights_version: g(&s.weights_version),
            weight_updates: g(&s.weight_updates),
            weights_refused: g(&s.weights_refused),
            episodes_reported: g(&s.episodes_reported),
            episodes_unreported: g(&s.episodes_unreported),
        }
    }
}

impl EpisodeRecord {
    /// The record of env `env`'s episode `ep`, which ended at actor step `actor_step` and
    /// started under weights `policy_version`.
    pub fn of(
        cfg: &crate::config::ActorConfig,
        env: usize,
        actor_step: u64,
        ep: warpzone_env::EpisodeStats,
        policy_version: u64,
    ) -> Self {
        Self {
            actor_id: cfg.actor_id(),
            env,
            unix_ms: warpzone_common::time::unix_ms(),
            actor_step,
            ret: f64::from(ep.ret),
            length: u64::from(ep.length),
            max_x: ep.max_x,
            flag: ep.flag,
            world: ep.world,
            stage: ep.stage,
            frames: ep.frames,
            policy_version,
            terminated: ep.terminated,
            truncated: ep.truncated,
        }
    }
}

/// One finished episode as the actor records it (a line of `episodes_log`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeRecord {
    /// The actor's id.
    pub actor_id: String,
    /// Index of the env within the actor's vectorised envs.
    pub env: usize,
    /// Wall-clock time the episode ended, in ms since the Unix epoch.
    pub unix_ms: i64,
    /// Agent steps of the actor when the episode ended.
    pub actor_step: u64,
    /// Sum of the agent's (configured) rewards; `return` in JSON.
    #[serde(rename = "return")]
    pub ret: f64,
    /// Length in agent steps.
    pub length: u64,
    /// Furthest `x_pos` reached, in level pixels.
    pub max_x: u32,
    /// The flag (or axe) was reached on the last step.
    pub flag: bool,
    /// World at the end of the episode, 1-based.
    pub world: u8,
    /// Stage at the end of the episode, 1-based.
    pub stage: u8,
    /// NES frames emulated, hidden frames included.
    pub frames: u64,
    /// Weights version the actor acted with when the episode started.
    pub policy_version: u64,
    /// The episode ended in a terminal state (death, flag, game over).
    pub terminated: bool,
    /// The episode was cut off (time limit, stuck).
    pub truncated: bool,
}
