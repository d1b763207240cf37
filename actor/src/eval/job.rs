//! One evaluation of fixed weights: play, compare with the baseline, write the report.

use std::path::PathBuf;

use warpzone_emu::Rom;
use warpzone_policy::model::ModelConfig;

use super::EvalError;
use super::config::{Baseline, EvalConfig};
use super::metrics::EvalMetrics;
use super::play::play;
use super::report::{BaselineSummary, EvalReport, MeanStd, load_baseline, summarise, write_report};
use crate::net;
use crate::welch::welch;

/// Everything one evaluation of fixed weights needs.
pub(super) struct Job {
    pub(super) cfg: EvalConfig,
    pub(super) rom: Rom,
    pub(super) weights: Option<Vec<u8>>,
    pub(super) model: Option<ModelConfig>,
    pub(super) policy: String,
    pub(super) version: Option<u64>,
    pub(super) baseline: Option<BaselineSummary>,
    pub(super) out_dir: Option<PathBuf>,
    pub(super) history: Vec<(f64, f64)>,
}

fn run_job(j: Job) -> Result<EvalReport, EvalError> {
    let random = j.weights.is_none();
    let (eps, hist) = play(
        &j.cfg,
        &j.rom,
        j.weights.as_deref(),
        j.model.as_ref(),
        random,
        j.cfg.seed,
    )?;
    let mut report = summarise(j.policy, j.version, j.model.as_ref(), &j.cfg, eps, hist);
    let baseline = match (&j.baseline, &j.cfg.baseline) {
        (Some(b), _) => Some(b.clone()),
        (None, Baseline::Random) if !random => {
            let (b, _) = play(&j.cfg, &j.rom, None, None, true, j.cfg.seed ^ 0xBA5E)?;
            let returns: Vec<f64> = b.iter().map(|e| e.ret).collect();
            Some(BaselineSummary {
                source: "random agent".into(),
                episodes: returns.len(),
                reward: MeanStd::of(&returns),
                returns,
            })
        }
        (None, Baseline::Report { path }) => Some(load_baseline(path)?),
        _ => None,
    };
    if let Some(b) = baseline {
        let mine: Vec<f64> = report.per_episode.iter().map(|e| e.ret).collect();
        report.welch = Some(welch(&mine, &b.returns));
        report.baseline = Some(b);
    }
    if let Some(dir) = &j.out_dir {
        write_report(&j.cfg, &j.rom, dir, &mut report, &j.history)?;
    }
    Ok(report)
}

/// Runs `j` on a blocking thread; a finished evaluation is recorded in `metrics`.
pub(super) async fn run_blocking(j: Job, metrics: &EvalMetrics) -> Result<EvalReport, EvalError> {
    let started = std::time::Instant::now();
    let r = tokio::task::spawn_blocking(move || run_job(j))
        .await
        .map_err(|_| EvalError::Panicked)??;
    metrics.record(&r, started.elapsed());
    Ok(r)
}

pub(super) fn check(cfg: &EvalConfig, addr: &str, m: &ModelConfig) -> Result<(), EvalError> {
    let (h, w) = cfg.env.frame_hw();
    let actions = cfg.env.actions.build()?.len();
    net::check_model(addr, m, cfg.model.as_ref(), (cfg.env.stack, h, w), actions)?;
    Ok(())
}
