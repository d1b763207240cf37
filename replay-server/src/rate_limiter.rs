//! Reverb's rate limiter as a pure state machine: when may a sample or an insert go ahead.
//!
//! Sampling needs at least `min_size` items. With a samples-per-insert ratio `spi` and error
//! buffer `e`, the limiter keeps `diff = inserts * spi - samples` within
//! `[spi * min_size - e, spi * min_size + e]`: inserts wait while they would push `diff`
//! above the top, samples wait while they would push it below the bottom. Without a ratio it
//! is Reverb's `MinSize` limiter. Waiting (with timeouts and cancellation) is the table's job;
//! this module only decides and counts.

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

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RateLimiterError {
    #[error("rate_limiter.samples_per_insert must be a finite number > 0, got {0}")]
    BadRatio(f64),
    #[error(
        "rate_limiter.error_buffer {buffer} is below max(1, samples_per_insert) = {needed}; \
         raise it or the limiter deadlocks"
    )]
    BufferTooSmall { buffer: f64, needed: f64 },
}

impl RateLimiterConfig {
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
    pub inserts: u64,
    pub deletes: u64,
    pub samples: u64,
}

impl RateLimiter {
    pub fn new(config: RateLimiterConfig) -> Self {
        RateLimiter {
            config,
            inserts: 0,
            deletes: 0,
            samples: 0,
        }
    }

    pub fn config(&self) -> &RateLimiterConfig {
        &self.config
    }

    pub fn counts(&self) -> RateLimiterCounts {
        RateLimiterCounts {
            inserts: self.inserts,
            deletes: self.deletes,
            samples: self.samples,
        }
    }

    pub fn restore(&mut self, c: RateLimiterCounts) {
        self.inserts = c.inserts;
        self.deletes = c.deletes;
        self.samples = c.samples;
    }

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

    pub fn can_sample(&self, n: u64) -> bool {
        if self.size() < self.config.min_size.max(1) {
            return false;
        }
        match self.bounds() {
            None => true,
            Some((min, _)) => self.diff() - n as f64 >= min,
        }
    }

    pub fn on_insert(&mut self) {
        self.inserts += 1;
    }

    pub fn on_delete(&mut self) {
        self.deletes += 1;
    }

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
