//! The experiment folder on disk: where each run lives, the record the runner leaves in it,
//! and reading back what a report needs (evaluation episodes, training-episode logs).
//!
//! ```text
//! <dir>/experiment.toml              the experiment as run (seeds, budget, arms, reference)
//! <dir>/runs/<arm>-s<seed>/          `warpzone train`'s run folder (trained arms) plus
//!     experiment-run.json            commands, elapsed times, checkpoint, machine
//!     train.log, eval.log            the children's output
//!     final-eval/report.json         `warpzone eval`'s report
//! <dir>/report.md, report.json, curves.png, curves-flags.png, histogram.png
//! ```

use super::ExperimentError;
use super::spec::ExperimentSpec;
use super::stats::{EvalEpisode, TrainPoint, train_points};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub const SPEC_FILE: &str = "experiment.toml";
pub const RECORD_FILE: &str = "experiment-run.json";
pub const EVAL_DIR: &str = "final-eval";

pub fn run_name(arm: &str, seed: u64) -> String {
    format!("{arm}-s{seed}")
}

pub fn runs_dir(dir: &Path) -> PathBuf {
    dir.join("runs")
}

pub fn run_dir(dir: &Path, arm: &str, seed: u64) -> PathBuf {
    runs_dir(dir).join(run_name(arm, seed))
}

pub fn eval_report_path(run: &Path) -> PathBuf {
    run.join(EVAL_DIR).join("report.json")
}

/// One child command and how long it took.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    pub command: Vec<String>,
    pub elapsed_s: f64,
}

/// Where a run was made.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Machine {
    pub nproc: usize,
    pub cpu_model: String,
    /// `git rev-parse HEAD` of the warpzone checkout, when there is one.
    pub git_commit: Option<String>,
    /// Whether that checkout had uncommitted changes.
    pub git_dirty: Option<bool>,
}

/// What the runner writes into a run folder: after training, then after evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    pub arm: String,
    pub seed: u64,
    /// The budget the run trained for, in words.
    pub budget: String,
    pub train: Option<StepRecord>,
    pub eval: Option<StepRecord>,
    /// The evaluated checkpoint, relative to the run folder.
    pub checkpoint: Option<String>,
    /// Why the checkpoint is not `eval/best.safetensors` (the evaluator's pick), if it is not.
    pub checkpoint_note: Option<String>,
    pub machine: Machine,
}

fn read(path: &Path) -> Result<String, ExperimentError> {
    std::fs::read_to_string(path).map_err(|source| ExperimentError::Read {
        path: path.to_owned(),
        source,
    })
}

pub fn write(path: &Path, bytes: &[u8]) -> Result<(), ExperimentError> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes)
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|source| ExperimentError::Write {
            path: path.to_owned(),
            source,
        })
}

fn bad(path: &Path, problem: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::BadFile {
        path: path.to_owned(),
        problem: problem.to_string(),
    }
}

/// The experiment saved in `dir`, if any.
pub fn read_spec(dir: &Path) -> Result<Option<ExperimentSpec>, ExperimentError> {
    let path = dir.join(SPEC_FILE);
    if !path.exists() {
        return Ok(None);
    }
    ExperimentSpec::parse(&read(&path)?, &path.display().to_string()).map(Some)
}

pub fn read_record(run: &Path) -> Result<Option<RunRecord>, ExperimentError> {
    let path = run.join(RECORD_FILE);
    if !path.exists() {
        return Ok(None);
    }
    serde_json::from_str(&read(&path)?)
        .map(Some)
        .map_err(|e| bad(&path, e))
}

pub fn write_record(run: &Path, r: &RunRecord) -> Result<(), ExperimentError> {
    let path = run.join(RECORD_FILE);
    let json = serde_json::to_vec_pretty(r).map_err(|e| bad(&path, e))?;
    write(&path, &json)
}

/// Why a finished `warpzone train` ended, from its summary.json (`agent_steps`, `time`,
/// `signal`, `failed`); `None` when it wrote none.
pub fn train_ended(run: &Path) -> Result<Option<String>, ExperimentError> {
    #[derive(Deserialize)]
    struct Ended {
        ended: String,
    }
    let path = run.join(crate::run_files::SUMMARY_FILE);
    if !path.exists() {
        return Ok(None);
    }
    serde_json::from_str::<Ended>(&read(&path)?)
        .map(|e| Some(e.ended))
        .map_err(|e| bad(&path, e))
}

/// The part of `warpzone eval`'s report.json (actor/src/eval.rs `EvalReport`) a report
/// uses; other fields are ignored so the two can evolve separately.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalFile {
    pub policy: String,
    #[serde(default)]
    pub version: Option<u64>,
    pub epsilon: f64,
    #[serde(default)]
    pub stages: Vec<String>,
    pub per_episode: Vec<EvalEpisode>,
}

pub fn read_eval(path: &Path) -> Result<EvalFile, ExperimentError> {
    serde_json::from_str(&read(path)?).map_err(|e| bad(path, e))
}

/// The fields of an actor's episode log line (actor/src/stats.rs `EpisodeRecord`) the
/// curves use.
#[derive(Debug, Deserialize)]
struct EpisodeLine {
    actor_id: String,
    unix_ms: i64,
    actor_step: u64,
    max_x: f64,
    flag: bool,
}

/// The actors' episode logs of a run (`logs/episodes-actor-*.jsonl`), sorted by name.
pub fn episode_logs(run: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(run.join("logs"))
        .into_iter()
        .flatten()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name().is_some_and(|n| {
                let n = n.to_string_lossy();
                n.starts_with("episodes-actor-") && n.ends_with(".jsonl")
            })
        })
        .collect();
    v.sort();
    v
}

/// Training episodes of a run on the agent-step axis. A line that does not parse (the
/// last one of a log whose actor was killed mid-write) is skipped.
pub fn read_training(run: &Path) -> Result<Vec<TrainPoint>, ExperimentError> {
    let mut eps = Vec::new();
    for p in episode_logs(run) {
        for line in read(&p)?.lines().filter(|l| !l.trim().is_empty()) {
            if let Ok(e) = serde_json::from_str::<EpisodeLine>(line) {
                eps.push((e.actor_id, e.unix_ms, e.actor_step, e.max_x, e.flag));
            }
        }
    }
    Ok(train_points(eps))
}

/// Everything a report knows about one (arm, seed).
#[derive(Debug, Clone)]
pub struct RunResult {
    pub arm: String,
    pub seed: u64,
    /// The run folder, relative to the experiment folder.
    pub dir: String,
    pub eval: Option<EvalFile>,
    pub record: Option<RunRecord>,
    pub training: Vec<TrainPoint>,
}

/// Reads every (arm, seed) of `spec` from `dir`; runs not made yet have no `eval`.
pub fn load(dir: &Path, spec: &ExperimentSpec) -> Result<Vec<RunResult>, ExperimentError> {
    let mut out = Vec::new();
    for arm in &spec.arms {
        for &seed in &spec.seeds {
            let run = run_dir(dir, &arm.name, seed);
            let report = eval_report_path(&run);
            let eval = if report.exists() {
                Some(read_eval(&report)?)
            } else {
                None
            };
            out.push(RunResult {
                arm: arm.name.clone(),
                seed,
                dir: format!("runs/{}", run_name(&arm.name, seed)),
                eval,
                record: read_record(&run)?,
                training: read_training(&run)?,
            });
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn train_ended_reads_why_a_run_stopped() {
        let tmp = tempfile::tempdir().unwrap();
        assert_eq!(train_ended(tmp.path()).unwrap(), None, "no summary yet");
        let file = tmp.path().join(crate::run_files::SUMMARY_FILE);
        std::fs::write(&file, r#"{"ended": "signal", "elapsed_s": 3.0}"#).unwrap();
        assert_eq!(
            train_ended(tmp.path()).unwrap().as_deref(),
            Some(crate::run_files::ENDED_BY_SIGNAL)
        );
        std::fs::write(&file, "{").unwrap();
        let e = train_ended(tmp.path()).unwrap_err().to_string();
        assert!(e.contains("summary.json"), "{e}");
    }
}
