//! What `warpzone train` leaves in a run directory that other commands read: one home
//! for the names, so the writer and its readers cannot drift apart.

/// The run's totals and why it ended, written by `train` (train/summary.rs) and read by
/// `warpzone experiment`.
pub const SUMMARY_FILE: &str = "summary.json";

/// `summary.json`'s `ended` for a run that a signal stopped.
pub const ENDED_BY_SIGNAL: &str = "signal";
