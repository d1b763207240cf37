//! summary.json: the run's totals and why it ended, taken once the actors have stopped while
//! the learner and the replay server still answer.

use super::progress::Progress;
use crate::run_files::{ENDED_BY_SIGNAL, SUMMARY_FILE};
use std::path::Path;

/// What a run did, written to `summary.json` in its directory when `train` ends (read by
/// `warpzone experiment` and the tests).
#[derive(serde::Serialize)]
pub(super) struct RunSummary {
    /// Why it ended: `agent_steps` (its budget), `time`, `signal` or `failed`.
    ended: &'static str,
    elapsed_s: f64,
    episodes: u64,
    best_x: u64,
    flags: u64,
    learner_updates: Option<f64>,
    replay: Option<ReplaySummary>,
}

#[derive(serde::Serialize)]
struct ReplaySummary {
    inserts_total: u64,
    samples_total: u64,
    /// Realised samples per insert past the burn-in.
    samples_per_insert: Option<f64>,
    target_samples_per_insert: f64,
    error_buffer: f64,
    min_size: u64,
    /// Seconds inserts (actors) waited on the rate limiter: the learner was behind.
    insert_blocked_s: f64,
    /// Seconds samples (the learner) waited: the actors were behind, or the burn-in.
    sample_blocked_s: f64,
    /// Transitions the replay server restored from its checkpoint at start (`--resume`).
    restored_items: u64,
}

/// Why the run ended. A run that neither failed, nor was signalled, nor ran out of time
/// stopped because its actors took their agent-step budget.
fn ended(failed: bool, signalled: bool, timed_out: bool) -> &'static str {
    match (failed, signalled) {
        (true, _) => "failed",
        (false, true) => ENDED_BY_SIGNAL,
        (false, false) if timed_out => "time",
        (false, false) => "agent_steps",
    }
}

/// Takes the run's totals: the episode logs to their end, the learner's update count and
/// the replay server's counters.
pub(super) fn summarise(progress: &mut Progress, failed: bool, signalled: bool) -> RunSummary {
    let tail = progress.episodes();
    let (episodes, best_x, flags) = (tail.episodes, tail.best_x, tail.flags);
    RunSummary {
        ended: ended(failed, signalled, progress.clock.timed_out()),
        elapsed_s: progress.clock.elapsed().as_secs_f64(),
        episodes,
        best_x,
        flags,
        learner_updates: progress.learner_status().map(|s| s.updates as f64),
        replay: progress.replay_info().map(|i| ReplaySummary {
            inserts_total: i.inserts_total,
            samples_total: i.samples_total,
            samples_per_insert: warpzone_replay::table::realised_ratio(
                i.samples_total,
                i.inserts_total,
                i.min_size,
            ),
            target_samples_per_insert: i.target_samples_per_insert,
            error_buffer: i.error_buffer,
            min_size: i.min_size,
            insert_blocked_s: i.insert_blocked_seconds,
            sample_blocked_s: i.sample_blocked_seconds,
            restored_items: i.restored_items,
        }),
    }
}

impl RunSummary {
    /// The replay ratio the run held, on stderr.
    pub(super) fn print_replay(&self) {
        if let Some(r) = &self.replay {
            eprintln!(
                "replay: {} transitions inserted, {} sampled, samples per insert {} (target {})",
                r.inserts_total,
                r.samples_total,
                r.samples_per_insert
                    .map_or_else(|| "-".to_owned(), |x| format!("{x:.3}")),
                r.target_samples_per_insert
            );
        }
    }

    /// A summary that cannot be written is only warned about: the run itself is done.
    pub(super) fn write(&self, run_dir: &Path) {
        let path = run_dir.join(SUMMARY_FILE);
        let text = serde_json::to_string_pretty(self).unwrap_or_default();
        if let Err(e) = std::fs::write(&path, text + "\n") {
            tracing::warn!(path = %path.display(), error = %e, "cannot write the run summary");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failure_outranks_a_signal_which_outranks_the_clock() {
        assert_eq!(ended(true, true, true), "failed");
        assert_eq!(ended(false, true, true), "signal");
        assert_eq!(ended(false, false, true), "time");
        assert_eq!(ended(false, false, false), "agent_steps");
    }
}
