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
    /// The fleet's agent steps up to each actor's newest finished episode (from the episode
    /// logs, so PPO and NEAT runs, which have no replay counters, report them too).
    agent_steps: u64,
    /// Those agent steps in emulator frames (x the frame skip).
    env_frames: u64,
    /// Whole-run rates over `elapsed_s`, the figures a throughput claim is made with.
    env_frames_per_s: f64,
    learner_updates_per_s: Option<f64>,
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
    let agent_steps = tail.agent_steps();
    let env_frames = agent_steps * u64::from(progress.frame_skip);
    let elapsed_s = progress.clock.elapsed().as_secs_f64();
    let learner_updates = progress.learner_status().map(|s| s.updates as f64);
    RunSummary {
        ended: ended(failed, signalled, progress.clock.timed_out()),
        elapsed_s,
        episodes,
        best_x,
        flags,
        learner_updates,
        agent_steps,
        env_frames,
        env_frames_per_s: per_second(env_frames as f64, elapsed_s),
        learner_updates_per_s: learner_updates.map(|u| per_second(u, elapsed_s)),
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

/// A count over a run's wall time; 0 for a run that never started its clock.
fn per_second(count: f64, elapsed_s: f64) -> f64 {
    if elapsed_s > 0.0 {
        count / elapsed_s
    } else {
        0.0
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

    #[test]
    fn rates_are_counts_over_the_wall_time_and_zero_before_it_starts() {
        assert_eq!(per_second(50_000.0, 2.0), 25_000.0);
        assert_eq!(per_second(7.0, 0.0), 0.0);
    }
}
