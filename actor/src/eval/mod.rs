//! The evaluator: plays M episodes with a fixed policy (from a running learner, a
//! checkpoint file, or uniformly random) on a list of stages and writes a report: JSON, a
//! Markdown summary, PNG training curves and GIFs of the best and the worst episode.
//!
//! Training curves come from files the other components write: episode return and length
//! from the actors' `episodes_log` JSONL files, loss and mean Q from the learner's
//! TensorBoard event files (`metrics.log_dir`); in continuous mode the evaluation history
//! itself is plotted too.
//!
//! GIFs are made by replaying the recorded actions of the best and the worst episode in a
//! fresh env (the game is deterministic from a stage's start), so no screens are kept while
//! evaluating.
//!
//! Layout: [`config`] (what to evaluate and how), [`play`](mod@play) (episodes with a
//! fixed policy), [`report`] (summaries, baseline and the files written), `curves`
//! (training curves read from the other components' files), `job` (one evaluation of fixed
//! weights), `learner` (weights from and episodes to a running learner), `continuous` (one
//! evaluation per new version, keeping the best), [`select`] (the final selection among
//! the best-screened versions).

mod continuous;

mod curves;
mod job;
mod learner;
mod metrics;

pub mod config;
pub mod play;
pub mod report;
pub mod select;

use std::future::Future;
use std::path::PathBuf;

use tokio::sync::watch;
use warpzone_emu::Rom;
use warpzone_policy::model::ModelError;
use warpzone_policy::weights::WeightsError;

use crate::net::NetError;

pub use config::{
    Baseline, Continuous, CurveSources, EvalConfig, PolicySource, Selection, parse_stages,
};
pub use continuous::BestRecord;
pub use metrics::EvalMetrics;
pub use play::{EpisodeResult, load_checkpoint, play};
pub use report::{BaselineSummary, EvalReport, MeanStd};

use job::{Job, check, run_blocking};
use learner::{learner_weights, report_eval_episodes};

/// Why an evaluation failed.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A config field has an invalid value (see [`EvalConfig::validate`]).
    #[error("invalid eval config: {field} {problem}")]
    Invalid {
        /// The offending field.
        field: &'static str,
        /// What is wrong with it.
        problem: String,
    },
    /// An env could not be built or stepped.
    #[error("environment: {0}")]
    Env(#[from] warpzone_env::EnvError),
    /// The learner could not be reached, or its weights do not fit the config.
    #[error(transparent)]
    Net(#[from] NetError),
    /// Fetching or watching the learner's weights failed.
    #[error("weights: {0}")]
    Weights(#[from] WeightsError),
    /// The policy network could not be built or run.
    #[error("policy: {0}")]
    Model(#[from] ModelError),
    /// A checkpoint or baseline report could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A report file or folder (or the TensorBoard dir) could not be written.
    #[error("cannot write {path}: {source}")]
    Write {
        /// The file or folder.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A checkpoint file holds neither exported weights nor a learner checkpoint.
    #[error("{path} is neither exported weights nor a learner checkpoint: {problem}")]
    BadCheckpoint {
        /// The file.
        path: PathBuf,
        /// Why it does not load.
        problem: String,
    },
    /// A baseline report file is not a JSON eval report.
    #[error("baseline report {path} does not parse: {problem}")]
    BadBaseline {
        /// The file.
        path: PathBuf,
        /// Why it does not parse.
        problem: String,
    },
    /// The learner is already past the requested weights version (it serves only its latest).
    #[error(
        "the learner is at version {latest}, which is past the requested version {wanted}; the learner serves only its latest weights, evaluate a checkpoint file for older ones"
    )]
    VersionGone {
        /// The requested version.
        wanted: u64,
        /// The learner's latest version.
        latest: u64,
    },
    /// A PNG, GIF or report JSON could not be encoded.
    #[error("media: {0}")]
    Media(String),
    /// The blocking evaluation thread panicked.
    #[error("the evaluation thread panicked")]
    Panicked,
    /// `shutdown` resolved before the evaluation finished (in continuous mode, before
    /// `max_evaluations` were done).
    #[error("shut down before the evaluation finished")]
    Shutdown,
}

/// Runs the evaluation `config` describes: one of fixed weights, or in continuous mode one
/// per new learner version until `max_evaluations`, returning the last report. `shutdown`
/// stops it with [`EvalError::Shutdown`].
pub async fn run_eval(
    config: EvalConfig,
    rom: Rom,
    shutdown: impl Future<Output = ()>,
) -> Result<EvalReport, EvalError> {
    run_eval_with(config, rom, &EvalMetrics::default(), shutdown).await
}

/// [`run_eval`] recording each evaluation in `metrics` (which `/metrics` serves).
pub async fn run_eval_with(
    config: EvalConfig,
    rom: Rom,
    metrics: &EvalMetrics,
    shutdown: impl Future<Output = ()>,
) -> Result<EvalReport, EvalError> {
    config.validate()?;
    let (stop_tx, stop_rx) = watch::channel(false);
    tokio::pin!(shutdown);
    let work = async {
        match config.policy.clone() {
            PolicySource::Random => {
                let job = Job {
                    cfg: config.clone(),
                    rom: rom.clone(),
                    weights: None,
                    model: None,
                    policy: "random".into(),
                    version: None,
                    baseline: None,
                    out_dir: config.out_dir.clone(),
                    history: Vec::new(),
                };
                run_blocking(job, metrics).await
            }
            PolicySource::Checkpoint { path } => {
                // A NEAT genome file names its own shape; weights carry a model config.
                let (w, m, v) = match play::load_genome(&config, &path)? {
                    Some((w, v)) => (w, None, v),
                    None => {
                        let (w, m, v) = load_checkpoint(&path)?;
                        check(&config, &path.display().to_string(), &m)?;
                        (w, Some(m), v)
                    }
                };
                let job = Job {
                    cfg: config.clone(),
                    rom: rom.clone(),
                    weights: Some(w),
                    model: m,
                    policy: format!("checkpoint {}", path.display()),
                    version: Some(v),
                    baseline: None,
                    out_dir: config.out_dir.clone(),
                    history: Vec::new(),
                };
                run_blocking(job, metrics).await
            }
            PolicySource::Learner { addr, version } => {
                let (mut client, snap) =
                    learner_weights(&addr, version, &config.backoff, stop_rx.clone()).await?;
                check(&config, &addr, &snap.model_config)?;
                match &config.continuous {
                    None => {
                        let job = Job {
                            cfg: config.clone(),
                            rom: rom.clone(),
                            weights: Some(snap.safetensors.to_vec()),
                            model: Some(snap.model_config.clone()),
                            policy: format!("learner {addr}"),
                            version: Some(snap.version),
                            baseline: None,
                            out_dir: config.out_dir.clone(),
                            history: Vec::new(),
                        };
                        let r = run_blocking(job, metrics).await?;
                        if config.report_to_learner {
                            report_eval_episodes(&mut client, &r).await;
                        }
                        Ok(r)
                    }
                    Some(cont) => {
                        continuous::continuous(&config, cont, &rom, &addr, client, snap, metrics)
                            .await
                    }
                }
            }
        }
    };
    tokio::select! {
        r = work => r,
        _ = &mut shutdown => {
            let _ = stop_tx.send(true);
            Err(EvalError::Shutdown)
        }
    }
}
