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
//! Layout: [`config`] (what to evaluate and how), [`play`] (episodes with a fixed policy),
//! [`report`] (summaries, baseline and the files written), [`curves`] (training curves
//! read from the other components' files), `job` (one evaluation of fixed weights),
//! `learner` (weights from and episodes to a running learner), `continuous` (one
//! evaluation per new version, keeping the best).

mod continuous;

mod curves;
mod job;
mod learner;

pub mod config;
pub mod play;
pub mod report;

use std::future::Future;
use std::path::PathBuf;

use tokio::sync::watch;
use warpzone_emu::Rom;
use warpzone_policy::model::ModelError;
use warpzone_policy::weights::WeightsError;

use crate::net::NetError;

pub use config::{Baseline, Continuous, CurveSources, EvalConfig, PolicySource, parse_stages};
pub use continuous::BestRecord;
pub use play::{EpisodeResult, load_checkpoint, play};
pub use report::{BaselineSummary, EvalReport, MeanStd};

use job::{Job, check, run_blocking};
use learner::{learner_weights, report_eval_episodes};

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("invalid eval config: {field} {problem}")]
    Invalid {
        field: &'static str,
        problem: String,
    },
    #[error("environment: {0}")]
    Env(#[from] warpzone_env::EnvError),
    #[error(transparent)]
    Net(#[from] NetError),
    #[error("weights: {0}")]
    Weights(#[from] WeightsError),
    #[error("policy: {0}")]
    Model(#[from] ModelError),
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is neither exported weights nor a learner checkpoint: {problem}")]
    BadCheckpoint { path: PathBuf, problem: String },
    #[error("baseline report {path} does not parse: {problem}")]
    BadBaseline { path: PathBuf, problem: String },
    #[error(
        "the learner is at version {latest}, which is past the requested version {wanted}; the learner serves only its latest weights, evaluate a checkpoint file for older ones"
    )]
    VersionGone { wanted: u64, latest: u64 },
    #[error("media: {0}")]
    Media(String),
    #[error("the evaluation thread panicked")]
    Panicked,
    #[error("shut down before the evaluation finished")]
    Shutdown,
}

/// returns the last report.
pub async fn run_eval(
    config: EvalConfig,
    rom: Rom,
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
                run_blocking(job).await
            }
            PolicySource::Checkpoint { path } => {
                let (w, m, v) = load_checkpoint(&path)?;
                check(&config, &path.display().to_string(), &m)?;
                let job = Job {
                    cfg: config.clone(),
                    rom: rom.clone(),
                    weights: Some(w),
                    model: Some(m),
                    policy: format!("checkpoint {}", path.display()),
                    version: Some(v),
                    baseline: None,
                    out_dir: config.out_dir.clone(),
                    history: Vec::new(),
                };
                run_blocking(job).await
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
                        let r = run_blocking(job).await?;
                        if config.report_to_learner {
                            report_eval_episodes(&mut client, &r).await;
                        }
                        Ok(r)
                    }
                    Some(cont) => {
                        continuous::continuous(&config, cont, &rom, &addr, client, snap).await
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
