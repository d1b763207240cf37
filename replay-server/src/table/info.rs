//! What the table's operations report back: the ack of a stored chunk, the outcome of a
//! priority update, and [`TableInfo`], the table's counters and gauges.

use std::time::Duration;

use crate::rate_limiter::RateLimiterConfig;

/// What the table accepted from one chunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InsertAck {
    pub stream_id: u64,
    pub episode_id: u64,
    /// Every step of the episode below this index is stored.
    pub next_step: u64,
    pub items_created: u64,
    /// The chunk was an exact resend of one already stored: acknowledged, not stored again.
    pub duplicate: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UpdateOutcome {
    pub updated: u64,
    /// Keys issued once but removed since (evicted, sampled out): normal for late updates.
    pub skipped_removed: u64,
}

/// Samples per insert counted from the end of the burn-in, when the rate limiter starts
/// holding the ratio: the figure to compare with `samples_per_insert`.
pub fn realised_ratio(samples: u64, inserts: u64, min_size: u64) -> Option<f64> {
    let counted = inserts.saturating_sub(min_size);
    (counted > 0).then(|| samples as f64 / counted as f64)
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct TableInfo {
    pub size: u64,
    pub capacity: u64,
    pub bytes: u64,
    pub byte_budget: u64,
    pub frames: u64,
    pub inserts_total: u64,
    pub samples_total: u64,
    pub evictions_total: u64,
    pub abandoned_steps: u64,
    /// Exact resends of stored chunks, acknowledged without storing them again.
    pub duplicate_chunks: u64,
    pub next_key: u64,
    pub open_streams: u64,
    pub insert_blocked: Duration,
    pub sample_blocked: Duration,
    pub restored_items: u64,
    /// Open streams restored from the checkpoint at start.
    pub restored_streams: u64,
    pub priority_max: f64,
    pub priority_mean: f64,
    pub checkpoints_total: u64,
    /// Insert calls waiting on the rate limiter right now.
    pub inserts_waiting: u64,
    /// Sample calls waiting on the rate limiter right now.
    pub samples_waiting: u64,
    /// The rate limiter's settings.
    pub rate_limiter: RateLimiterConfig,
}

impl TableInfo {
    /// Samples per insert since sampling could start (inserts beyond the burn-in); `None`
    /// before then.
    pub fn realised_samples_per_insert(&self) -> Option<f64> {
        realised_ratio(
            self.samples_total,
            self.inserts_total,
            self.rate_limiter.min_size,
        )
    }

    pub fn bytes_per_transition(&self) -> f64 {
        if self.size == 0 {
            0.0
        } else {
            self.bytes as f64 / self.size as f64
        }
    }
}
