//! The replay server's configuration: one serde struct (unknown keys rejected) with
//! cross-field rules in [`ReplayConfig::validate`].

use std::net::SocketAddr;
use std::path::PathBuf;

use warpzone_common::batch::ObsShape;

use crate::rate_limiter::{RateLimiterConfig, RateLimiterError};
use crate::selector::SelectorKind;

/// The replay server's settings; [`ReplayConfig::validate`] checks them.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReplayConfig {
    /// Most transitions the table holds; the oldest is evicted first (FIFO) beyond it.
    pub capacity: usize,
    /// Most bytes the table may use for frames and item bookkeeping; the oldest transitions
    /// are evicted beyond it. 8 GB holds 1 M Mario transitions with room to spare.
    pub byte_budget: u64,
    /// How samples pick items: `prioritized`, `uniform` or `fifo`.
    pub selector: SelectorKind,
    /// Priority exponent: items are picked with probability proportional to
    /// `(priority + priority_epsilon)^alpha`.
    pub alpha: f64,
    /// Added to every priority, so an item whose |TD| reached 0 is still sampled now and
    /// then (otherwise it would never be corrected again).
    pub priority_epsilon: f64,
    /// Remove an item after this many samples; 0 never removes.
    pub max_times_sampled: u32,
    /// Reverb-style rate limiter between inserts and samples.
    pub rate_limiter: RateLimiterConfig,
    /// n of the n-step returns the server builds from per-step rewards.
    pub n_step: u32,
    /// Discount of the n-step returns.
    pub gamma: f64,
    /// Stack depth and frame size of observations; chunks with other frame sizes are refused.
    pub obs: ObsShape,
    /// Where and how often the table is checkpointed.
    pub checkpoint: CheckpointConfig,
    /// Where to serve Prometheus `/metrics`; none serves no metrics.
    pub metrics_addr: Option<SocketAddr>,
    /// Largest gRPC message the server accepts (inserts, priority updates), in bytes.
    pub max_message_bytes: usize,
    /// Most steps one chunk may carry.
    pub max_chunk_steps: usize,
    /// Sample streams open at once, over all learners; one more is refused with
    /// RESOURCE_EXHAUSTED. A learner opens one per sampling thread.
    pub max_sample_streams: usize,
    /// Env streams with an episode open at once, over all actors (an actor opens one per
    /// env). An open episode holds its last `obs.stack + n_step` frames, which count toward
    /// `byte_budget` and cannot be evicted, so this is capped against the budget. When all
    /// are taken, the longest-detached one (its actor disconnected) makes room; without one,
    /// a new episode is refused with RESOURCE_EXHAUSTED.
    pub max_open_streams: usize,
    /// Env streams one insert stream (one actor connection) may send; one more is refused
    /// with RESOURCE_EXHAUSTED.
    pub max_streams_per_connection: usize,
    /// Seconds an open episode outlives the insert stream that sent it, waiting for its
    /// actor to reconnect and continue it; then it is dropped (its stored transitions stay).
    pub detached_stream_ttl_s: u64,
    /// Seconds an insert stream may take to deliver its next complete chunk; then it is
    /// ended with DEADLINE_EXCEEDED and what it had half sent is dropped (its actor
    /// reconnects). Time the server itself holds a chunk back (the rate limiter) does not
    /// count.
    pub message_timeout_s: u64,
    /// Seconds a unary request (sample set-up, priority update, checkpoint, health check)
    /// may take from its headers to its answer, reading the request included.
    pub request_timeout_s: u64,
    /// Actions in the run's action set: chunks with other actions are refused. Derived
    /// from `env.actions` when a run config is resolved; `None` accepts any action.
    pub num_actions: Option<u32>,
    /// Seed of the sampling RNG.
    pub seed: u64,
}

/// Replay checkpoint settings (`checkpoint` in the replay config).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckpointConfig {
    /// Folder of `replay.ckpt`; none disables checkpoints.
    pub dir: Option<PathBuf>,
    /// Seconds between periodic checkpoints (with a `dir`); 0 checkpoints only on request
    /// and at shutdown. What a hard kill (SIGKILL, power loss) can lose is what arrived
    /// since the last one, so the default bounds it to 5 minutes of experience.
    pub period_s: u64,
    /// Restore `replay.ckpt` from `dir` at start when it exists.
    pub restore: bool,
}

impl Default for CheckpointConfig {
    fn default() -> Self {
        CheckpointConfig {
            dir: None,
            period_s: 300,
            restore: true,
        }
    }
}

impl Default for ReplayConfig {
    fn default() -> Self {
        ReplayConfig {
            capacity: 1_000_000,
            byte_budget: 8_000_000_000,
            selector: SelectorKind::Prioritized,
            alpha: 0.6,
            priority_epsilon: 1e-3,
            max_times_sampled: 0,
            rate_limiter: RateLimiterConfig::default(),
            n_step: 3,
            gamma: 0.99,
            obs: ObsShape {
                stack: 4,
                height: 84,
                width: 84,
            },
            checkpoint: CheckpointConfig::default(),
            metrics_addr: None,
            max_message_bytes: 16 << 20,
            max_chunk_steps: 1024,
            num_actions: None,
            max_sample_streams: 32,
            max_open_streams: 1024,
            max_streams_per_connection: 256,
            detached_stream_ttl_s: 300,
            message_timeout_s: warpzone_proto::limits::MESSAGE_TIMEOUT.as_secs(),
            request_timeout_s: warpzone_proto::limits::REQUEST_TIMEOUT.as_secs(),
            seed: 0x5EED,
        }
    }
}

/// Why a [`ReplayConfig`] is invalid.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConfigError {
    /// `capacity` is 0.
    #[error("capacity must be at least 1")]
    Capacity,
    /// `byte_budget` is 0.
    #[error("byte_budget must be at least 1")]
    ByteBudget,
    /// `alpha` is negative, above 4 or not finite.
    #[error("alpha must be a number in 0..=4 (prioritised replay uses 0.4-0.7), got {0}")]
    Alpha(f64),
    /// `priority_epsilon` is not a finite number above 0.
    #[error("priority_epsilon must be a finite number > 0 (1e-3 is usual), got {0}")]
    PriorityEpsilon(f64),
    /// `gamma` is outside [0, 1].
    #[error("gamma must be in [0, 1], got {0}")]
    Gamma(f64),
    /// `n_step` is outside 1..=64.
    #[error("n_step must be in 1..=64, got {0}")]
    NStep(u32),
    /// `obs` has a stack outside 1..=16 or a height or width outside 1..=1024.
    #[error("obs must have stack in 1..=16 and height, width in 1..=1024, got {0:?}")]
    Obs(ObsShape),
    /// `rate_limiter.min_size` exceeds `capacity`, so sampling could never start.
    #[error(
        "rate_limiter.min_size {min_size} exceeds capacity {capacity}, so sampling could never start; lower min_size"
    )]
    MinSize {
        /// The configured `rate_limiter.min_size`, in items.
        min_size: u64,
        /// The configured `capacity`, in items.
        capacity: usize,
    },
    /// `max_sample_streams` is 0.
    #[error("max_sample_streams is 0: allow at least 1 (a learner opens one per sampler)")]
    SampleStreams,
    /// The rate limiter's settings are invalid.
    #[error(transparent)]
    RateLimiter(#[from] RateLimiterError),
    /// `max_message_bytes` is below 1 MiB.
    #[error("max_message_bytes {got} is below 1 MiB; one chunk of frames needs more")]
    MessageSize {
        /// The configured `max_message_bytes`.
        got: usize,
    },
    /// `max_open_streams` or `max_streams_per_connection` is 0.
    #[error("{0} is 0: allow at least 1 (an actor opens one stream per env)")]
    Streams(&'static str),
    /// Open episodes at `max_open_streams` could hold more than half of `byte_budget`.
    #[error(
        "max_open_streams {streams} open episodes could hold {bytes} bytes of frames, more than \
         half of byte_budget {budget}; lower max_open_streams or raise byte_budget"
    )]
    OpenStreamBytes {
        /// The configured `max_open_streams`.
        streams: usize,
        /// What that many open episodes can hold, in bytes.
        bytes: u64,
        /// The configured `byte_budget`.
        budget: u64,
    },
    /// `detached_stream_ttl_s` is 0.
    #[error(
        "detached_stream_ttl_s is 0: give actors at least a second to reconnect (300 is usual)"
    )]
    DetachedTtl,
    /// `message_timeout_s` or `request_timeout_s` is 0.
    #[error("{0} is 0: give clients at least a second ({1} is usual)")]
    Timeout(&'static str, u64),
    /// `max_chunk_steps` is outside 1..=65536.
    #[error("max_chunk_steps must be in 1..=65536, got {0}")]
    ChunkSteps(usize),
}

impl ReplayConfig {
    /// Checks every field's range and the rules between fields.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.capacity == 0 {
            return Err(ConfigError::Capacity);
        }
        if self.byte_budget == 0 {
            return Err(ConfigError::ByteBudget);
        }
        // Above 4 the largest accepted priority could overflow the sum tree.
        if !(self.alpha.is_finite() && (0.0..=4.0).contains(&self.alpha)) {
            return Err(ConfigError::Alpha(self.alpha));
        }
        if !(self.priority_epsilon.is_finite() && self.priority_epsilon > 0.0) {
            return Err(ConfigError::PriorityEpsilon(self.priority_epsilon));
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(ConfigError::Gamma(self.gamma));
        }
        if !(1..=64).contains(&self.n_step) {
            return Err(ConfigError::NStep(self.n_step));
        }
        let o = self.obs;
        if !(1..=16).contains(&o.stack)
            || !(1..=1024).contains(&o.height)
            || !(1..=1024).contains(&o.width)
        {
            return Err(ConfigError::Obs(o));
        }
        if self.rate_limiter.min_size > self.capacity as u64 {
            return Err(ConfigError::MinSize {
                min_size: self.rate_limiter.min_size,
                capacity: self.capacity,
            });
        }
        self.rate_limiter.validate()?;
        if self.max_message_bytes < (1 << 20) {
            return Err(ConfigError::MessageSize {
                got: self.max_message_bytes,
            });
        }
        if self.max_sample_streams == 0 {
            return Err(ConfigError::SampleStreams);
        }
        if !(1..=65536).contains(&self.max_chunk_steps) {
            return Err(ConfigError::ChunkSteps(self.max_chunk_steps));
        }
        self.validate_streams()
    }

    fn validate_streams(&self) -> Result<(), ConfigError> {
        if self.max_open_streams == 0 {
            return Err(ConfigError::Streams("max_open_streams"));
        }
        if self.max_streams_per_connection == 0 {
            return Err(ConfigError::Streams("max_streams_per_connection"));
        }
        if self.detached_stream_ttl_s == 0 {
            return Err(ConfigError::DetachedTtl);
        }
        if self.message_timeout_s == 0 {
            let usual = warpzone_proto::limits::MESSAGE_TIMEOUT.as_secs();
            return Err(ConfigError::Timeout("message_timeout_s", usual));
        }
        if self.request_timeout_s == 0 {
            let usual = warpzone_proto::limits::REQUEST_TIMEOUT.as_secs();
            return Err(ConfigError::Timeout("request_timeout_s", usual));
        }
        let bytes = self.max_open_streams as u64 * self.open_stream_bytes();
        if bytes > self.byte_budget / 2 {
            return Err(ConfigError::OpenStreamBytes {
                streams: self.max_open_streams,
                bytes,
                budget: self.byte_budget,
            });
        }
        Ok(())
    }

    /// Most frame bytes one open episode holds: its window of `stack + n_step` frames (a
    /// pending step needs its stack and the frames up to its n-step successor), each at
    /// most a raw frame plus lz4's worst-case growth.
    pub fn open_stream_bytes(&self) -> u64 {
        let raw = (self.obs.height * self.obs.width) as u64;
        let frame = raw + raw / 255 + 16;
        (self.obs.stack as u64 + u64::from(self.n_step)) * frame
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_rules_apply() {
        ReplayConfig::default().validate().unwrap();
        let c = ReplayConfig {
            gamma: 1.5,
            ..Default::default()
        };
        assert_eq!(c.validate(), Err(ConfigError::Gamma(1.5)));
        // Periodic checkpoints are on by default (a hard kill loses at most a period),
        // and a period without a folder is simply unused.
        let c = ReplayConfig::default();
        assert!((1..=900).contains(&c.checkpoint.period_s));
        let mut c = ReplayConfig {
            capacity: 10,
            ..Default::default()
        };
        c.rate_limiter.min_size = 11;
        assert!(matches!(c.validate(), Err(ConfigError::MinSize { .. })));
    }
}
