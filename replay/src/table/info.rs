//! What the table's operations report back: the ack of a stored chunk, the outcome of a
//! priority update, and [`TableInfo`], the table's counters and gauges.

use std::time::Duration;

use crate::rate_limiter::RateLimiterConfig;

/// What the table accepted from one chunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InsertAck {
    /// The chunk's stream id.
    pub stream_id: u64,
    /// The chunk's episode id.
    pub episode_id: u64,
    /// Every step of the episode below this index is stored.
    pub next_step: u64,
    /// Transitions (replay items) the chunk completed and the table stored.
    pub items_created: u64,
    /// The chunk was an exact resend of one already stored: acknowledged, not stored again.
    pub duplicate: bool,
}

/// What a priority update did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UpdateOutcome {
    /// Keys whose priority was set.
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

/// The table's counters and gauges, as [`crate::table::Table::info`] reports them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TableInfo {
    /// Items (n-step transitions) stored.
    pub size: u64,
    /// Most items the table holds before FIFO eviction.
    pub capacity: u64,
    /// Bytes held: stored frames plus per-item overhead.
    pub bytes: u64,
    /// Most bytes the table holds before FIFO eviction.
    pub byte_budget: u64,
    /// Distinct frames stored (items share frames).
    pub frames: u64,
    /// Items inserted since start.
    pub inserts_total: u64,
    /// Items sampled since start, counting each item of a batch.
    pub samples_total: u64,
    /// Items evicted (FIFO, over capacity or byte budget) since start.
    pub evictions_total: u64,
    /// Steps dropped because their stream started a new episode before ending the old one.
    pub abandoned_steps: u64,
    /// Open episodes expired since start: their insert stream ended and no actor continued
    /// them in time, or a new episode needed their slot.
    pub expired_streams: u64,
    /// Most transitions one sample picked and copied in one hold of the table lock since
    /// start: at most 1,024, so a giant batch lets inserts and other samplers in between.
    pub sample_longest_hold: u64,
    /// Exact resends of stored chunks, acknowledged without storing them again.
    pub duplicate_chunks: u64,
    /// The key the next inserted item gets; every key issued so far is below it.
    pub next_key: u64,
    /// Streams with an episode open.
    pub open_streams: u64,
    /// Total time insert calls spent blocked on the rate limiter.
    pub insert_blocked: Duration,
    /// Total time sample calls spent blocked on the rate limiter.
    pub sample_blocked: Duration,
    /// Items restored from the checkpoint at start (after eviction).
    pub restored_items: u64,
    /// Open streams restored from the checkpoint at start.
    pub restored_streams: u64,
    /// Largest priority seen; the initial priority of items inserted without one.
    pub priority_max: f64,
    /// Mean priority over stored items; 0 when empty.
    pub priority_mean: f64,
    /// Checkpoints written since start.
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

    /// Mean bytes held per stored item; 0 when empty.
    pub fn bytes_per_transition(&self) -> f64 {
        if self.size == 0 {
            0.0
        } else {
            self.bytes as f64 / self.size as f64
        }
    }
}
