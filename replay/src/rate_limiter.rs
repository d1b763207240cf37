//! Reverb's rate limiter as a pure state machine: when may a sample or an insert go ahead.
//!
//! Sampling needs at least `min_size` items. With a samples-per-insert ratio `spi` and error
//! buffer `e`, the limiter keeps `diff = inserts * spi - samples` within
//! `[spi * min_size - e, spi * min_size + e]`: inserts wait while they would push `diff`
//! above the top, samples wait while they would push it below the bottom. Without a ratio it
//! is Reverb's `MinSize` limiter. Waiting (with timeouts and cancellation) is the table's job;
//! this module only decides and counts.

/// Settings of the rate limiter (`rate_limiter` in the replay config).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RateLimiterConfig {
    /// Items the table must hold before any sample is served.
    pub min_size: u64,
    /// Target samples per insert; `None` places no ratio limit (Reverb's MinSize limiter).
    pub samples_per_insert: Option<f64>,
    /// How far `inserts * samples_per_insert - samples` may stray from its target, in
    /// samples. Must be at least `max(1, samples_per_insert)` or the limiter can deadlock.
    pub error_buffer: f64,
}

impl Default for RateLimiterConfig {
    fn default() -> Self {
        RateLimiterConfig {
            min_size: 1,
            samples_per_insert: None,
            error_buffer: 100.0,
        }
    }
}

/// Why a [`RateLimiterConfig`] is invalid.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RateLimiterError {
    /// `samples_per_insert` is not finite or not above 0; carries it.
    #[error("rate_limiter.samples_per_insert must be a finite number > 0, got {0}")]
    BadRatio(f64),
    /// `error_buffer` is below `max(1, samples_per_insert)`, which can deadlock the limiter.
    #[error(
        "rate_limiter.error_buffer {buffer} is below max(1, samples_per_insert) = {needed}; \
         raise it or the limiter deadlocks"
    )]
    BufferTooSmall {
        /// The configured error buffer, in samples.
        buffer: f64,
        /// The smallest valid buffer, `max(1, samples_per_insert)`.
        needed: f64,
    },
}

impl RateLimiterConfig {
    /// Checks the ratio is finite and > 0 and the error buffer at least `max(1, ratio)`.
    pub fn validate(&self) -> Result<(), RateLimiterError> {
        if let Some(spi) = self.samples_per_insert {
            if !spi.is_finite() || spi <= 0.0 {
                return Err(RateLimiterError::BadRatio(spi));
            }
            let needed = spi.max(1.0);
            if self.error_buffer.is_nan() || self.error_buffer < needed {
                return Err(RateLimiterError::BufferTooSmall {
                    buffer: self.error_buffer,
                    needed,
                });
            }
        }
        Ok(())
    }
}

/// The limiter: its settings plus counts of inserts, deletes and samples since the table
/// started (or since the counts restored from a checkpoint).
#[derive(Debug, Clone)]
pub struct RateLimiter {
    config: RateLimiterConfig,
    inserts: u64,
    deletes: u64,
    samples: u64,
}

/// The limiter's counters, persisted in checkpoints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RateLimiterCounts {
    /// Items inserted.
    pub inserts: u64,
    /// Items removed (evicted or sampled out).
    pub deletes: u64,
    /// Items sampled, counting each item of a batch.
    pub samples: u64,
}

impl RateLimiter {
    /// A limiter with all counts at 0.
    pub fn new(config: RateLimiterConfig) -> Self {
        RateLimiter {
            config,
            inserts: 0,
            deletes: 0,
            samples: 0,
        }
    }

    /// The limiter's settings.
    pub fn config(&self) -> &RateLimiterConfig {
        &self.config
    }

    /// The current counts, for checkpoints.
    pub fn counts(&self) -> RateLimiterCounts {
        RateLimiterCounts {
            inserts: self.inserts,
            deletes: self.deletes,
            samples: self.samples,
        }
    }

    /// Sets the counts to those of a restored checkpoint.
    pub fn restore(&mut self, c: RateLimiterCounts) {
        self.inserts = c.inserts;
        self.deletes = c.deletes;
        self.samples = c.samples;
    }

    /// Items held: inserts minus deletes.
    pub fn size(&self) -> u64 {
        self.inserts.saturating_sub(self.deletes)
    }

    fn diff(&self) -> f64 {
        let spi = self.config.samples_per_insert.unwrap_or(1.0);
        self.inserts as f64 * spi - self.samples as f64
    }

    fn bounds(&self) -> Option<(f64, f64)> {
        self.config.samples_per_insert.map(|spi| {
            let mid = spi * self.config.min_size as f64;
            (
                mid - self.config.error_buffer,
                mid + self.config.error_buffer,
            )
        })
    }

    /// Whether `n` more inserts may go ahead now (always, until the table reaches `min_size`).
    pub fn can_insert(&self, n: u64) -> bool {
        // Until the table could be sampled at all, inserts never wait (as in Reverb).
        if self.size() + n <= self.config.min_size {
            return true;
        }
        match self.bounds() {
            None => true,
            Some((_, max)) => {
                let spi = self.config.samples_per_insert.unwrap_or(1.0);
                self.diff() + n as f64 * spi <= max
            }
        }
    }

    /// Whether `n` more samples may go ahead now (never below `min_size` items, nor below 1).
    pub fn can_sample(&self, n: u64) -> bool {
        if self.size() < self.config.min_size.max(1) {
            return false;
        }
        match self.bounds() {
            None => true,
            Some((min, _)) => self.diff() - n as f64 >= min,
        }
    }

    /// Counts one insert.
    pub fn on_insert(&mut self) {
        self.inserts += 1;
    }

    /// Counts one removed item.
    pub fn on_delete(&mut self) {
        self.deletes += 1;
    }

    /// Counts one sampled item.
    pub fn on_sample(&mut self) {
        self.samples += 1;
    }

    /// Why a sample waits, for error messages.
    pub fn explain_sample_block(&self) -> String {
        if self.size() < self.config.min_size.max(1) {
            format!(
                "the table holds {} items and rate_limiter.min_size is {}; insert more or lower min_size",
                self.size(),
                self.config.min_size
            )
        } else {
            format!(
                "samples are ahead of inserts beyond the error buffer ({} inserts, {} samples, \
                 samples_per_insert {:?}); insert more or raise rate_limiter.error_buffer",
                self.inserts, self.samples, self.config.samples_per_insert
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn min_size_gates_sampling() {
        let mut rl = RateLimiter::new(RateLimiterConfig {
            min_size: 3,
            ..Default::default()
        });
        assert!(!rl.can_sample(1));
        for _ in 0..3 {
            assert!(rl.can_insert(1));
            rl.on_insert();
        }
        assert!(rl.can_sample(1));
        rl.on_delete();
        assert!(!rl.can_sample(1));
        assert!(rl.explain_sample_block().contains("min_size is 3"));
    }

    #[test]
    fn ratio_holds_within_error_buffer() {
        let cfg = RateLimiterConfig {
            min_size: 2,
            samples_per_insert: Some(2.0),
            error_buffer: 4.0,
        };
        cfg.validate().unwrap();
        let mut rl = RateLimiter::new(cfg);
        // diff target is 4, allowed [0, 8].
        rl.on_insert();
        rl.on_insert();
        assert!(rl.can_insert(1)); // diff 4 -> 6
        rl.on_insert();
        assert!(rl.can_insert(1)); // 6 -> 8
        rl.on_insert();
        assert!(!rl.can_insert(1)); // 8 -> 10 > 8
        for _ in 0..8 {
            assert!(rl.can_sample(1));
            rl.on_sample();
        }
        assert!(!rl.can_sample(1)); // diff 0 -> -1 < 0
        assert!(rl.can_insert(1));
    }

    #[test]
    fn validate_rejects_deadlocking_buffers() {
        let cfg = RateLimiterConfig {
            min_size: 1,
            samples_per_insert: Some(8.0),
            error_buffer: 2.0,
        };
        assert!(matches!(
            cfg.validate(),
            Err(RateLimiterError::BufferTooSmall { .. })
        ));
        let cfg = RateLimiterConfig {
            min_size: 1,
            samples_per_insert: Some(f64::NAN),
            error_buffer: 2.0,
        };
        assert!(matches!(cfg.validate(), Err(RateLimiterError::BadRatio(_))));
    }
}
