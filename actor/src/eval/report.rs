//! An evaluation's report: statistics over the episodes, the baseline comparison, and the
//! files written (JSON, Markdown, PNG curves, GIFs of the best and the worst episode).

use std::path::Path;

use serde::{Deserialize, Serialize};
use warpzone_common::time::unix_ms;
use warpzone_emu::Rom;
use warpzone_policy::model::ModelConfig;

use super::EvalError;
use super::config::EvalConfig;
use super::curves::read_curves;
use super::play::{EpisodeResult, replay_screens};
use crate::welch::{WelchResult, mean_std};
use warpzone_plot::{self as plot, ChartText};

/// Mean and standard deviation of one statistic.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanStd {
    /// Mean (NaN with no samples).
    pub mean: f64,
    /// Sample standard deviation (n - 1; 0 with one sample, NaN with none).
    pub std: f64,
}

impl MeanStd {
    pub(super) fn of(x: &[f64]) -> Self {
        let (mean, std) = mean_std(x);
        MeanStd { mean, std }
    }
}

/// The baseline a policy's returns are compared with: the random agent, or an earlier report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineSummary {
    /// What it is: `random agent`, or `report <path>`.
    pub source: String,
    /// Episodes played.
    pub episodes: usize,
    /// Episode returns' mean and standard deviation.
    pub reward: MeanStd,
    /// Each episode's return.
    pub returns: Vec<f64>,
}

/// What `warpzone eval` reports (the seeds' statistics plus a significance test).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// What was evaluated: `random`, `checkpoint <path>` or `learner <addr>`.
    pub policy: String,
    /// Weights version evaluated (`None`: the random agent).
    pub version: Option<u64>,
    /// The model config, as JSON (`None`: the random agent).
    pub model: Option<String>,
    /// Episodes played.
    pub episodes: usize,
    /// Stages played, `W-S` or `full-game`, in the order episodes cycle through them.
    pub stages: Vec<String>,
    /// Probability of a uniformly random action at each step.
    pub epsilon: f64,
    /// Episode returns.
    pub reward: MeanStd,
    /// Agent steps, all episodes together.
    pub total_steps: u64,
    /// x position at the end of the episode, in level pixels.
    pub final_x: MeanStd,
    /// Furthest x position reached per episode, in level pixels.
    pub max_x: MeanStd,
    /// Episodes that reached the flag (or axe).
    pub flags: usize,
    /// `flags / episodes`, in [0, 1].
    pub win_rate: f64,
    /// Mean final x position per NES frame.
    pub speed: MeanStd,
    /// Times each action was chosen, by index in the env's action set.
    pub action_histogram: Vec<u64>,
    /// Each episode, in the order they were started.
    pub per_episode: Vec<EpisodeResult>,
    /// The baseline compared with (`None`: none).
    pub baseline: Option<BaselineSummary>,
    /// Welch's t-test of this policy's returns against the baseline's.
    pub welch: Option<WelchResult>,
    /// Files written, relative to the report folder.
    pub files: Vec<String>,
    /// Where the training curves came from.
    pub curves_source: Vec<String>,
    /// When the report was made, in ms since the Unix epoch.
    pub created_unix_ms: i64,
}

pub(super) fn write_file(path: &Path, bytes: &[u8]) -> Result<(), EvalError> {
    std::fs::write(path, bytes).map_err(|source| EvalError::Write {
        path: path.to_owned(),
        source,
    })
}

pub(super) fn summarise(
    policy: String,
    version: Option<u64>,
    model: Option<&ModelConfig>,
    cfg: &EvalConfig,
    eps: Vec<EpisodeResult>,
    hist: Vec<u64>,
) -> EvalReport {
    let col = |f: fn(&EpisodeResult) -> f64| eps.iter().map(f).collect::<Vec<f64>>();
    let flags = eps.iter().filter(|e| e.flag).count();
    EvalReport {
        policy,
        version,
        model: model.map(ModelConfig::to_json),
        episodes: eps.len(),
        stages: cfg
            .stage_list()
            .iter()
            .map(|s| s.map_or_else(|| "full-game".to_owned(), |s| s.to_string()))
            .collect(),
        epsilon: cfg.epsilon,
        reward: MeanStd::of(&col(|e| e.ret)),
        total_steps: eps.iter().map(|e| e.steps).sum(),
        final_x: MeanStd::of(&col(|e| f64::from(e.final_x))),
        max_x: MeanStd::of(&col(|e| f64::from(e.max_x))),
        flags,
        win_rate: flags as f64 / eps.len().max(1) as f64,
        speed: MeanStd::of(&col(|e| e.speed)),
        action_histogram: hist,
        per_episode: eps,
        baseline: None,
        welch: None,
        files: Vec::new(),
        curves_source: Vec::new(),
        created_unix_ms: unix_ms(),
    }
}

fn markdown(r: &EvalReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "# Evaluation: {}\n", r.policy);
    if let Some(v) = r.version {
        let _ = writeln!(s, "Weights version {v}.\n");
    }
    let _ = writeln!(
        s,
        "{} episodes on {} at epsilon {}.\n",
        r.episodes,
        r.stages.join(", "),
        r.epsilon
    );
    let _ = writeln!(s, "| statistic | value |\n|---|---|");
    let _ = writeln!(
        s,
        "| cumulative reward | {:.2} +- {:.2} |",
        r.reward.mean, r.reward.std
    );
    let _ = writeln!(s, "| total steps | {} |", r.total_steps);
    let _ = writeln!(
        s,
        "| final x position | {:.1} +- {:.1} |",
        r.final_x.mean, r.final_x.std
    );
    let _ = writeln!(
        s,
        "| max x position | {:.1} +- {:.1} |",
        r.max_x.mean, r.max_x.std
    );
    let _ = writeln!(
        s,
        "| flag reached (win rate) | {} / {} ({:.1}%) |",
        r.flags,
        r.episodes,
        100.0 * r.win_rate
    );
    let _ = writeln!(
        s,
        "| average speed (x per frame) | {:.3} +- {:.3} |",
        r.speed.mean, r.speed.std
    );
    let _ = writeln!(s, "| action histogram | {:?} |", r.action_histogram);
    if let (Some(b), Some(w)) = (&r.baseline, &r.welch) {
        let _ = writeln!(s, "\n## Against the baseline ({})\n", b.source);
        let _ = writeln!(
            s,
            "Baseline reward {:.2} +- {:.2} over {} episodes.",
            b.reward.mean, b.reward.std, b.episodes
        );
        let _ = writeln!(
            s,
            "Welch's t-test: t = {:.3}, df = {:.1}, p = {:.4} (difference of means {:.2}).",
            w.t, w.df, w.p_value, w.mean_diff
        );
    }
    let _ = writeln!(s, "\n## Files\n");
    for f in &r.files {
        if f.ends_with(".png") || f.ends_with(".gif") {
            let _ = writeln!(s, "![{f}]({f})");
        } else {
            let _ = writeln!(s, "- [{f}]({f})");
        }
    }
    let _ = writeln!(
        s,
        "\nTraining curves from: {}",
        if r.curves_source.is_empty() {
            "none found".to_owned()
        } else {
            r.curves_source.join("; ")
        }
    );
    s
}

/// Writes report.json, report.md, the curve PNGs and the GIFs into `dir`.
pub(super) fn write_report(
    cfg: &EvalConfig,
    rom: &Rom,
    dir: &Path,
    report: &mut EvalReport,
    history: &[(f64, f64)],
) -> Result<(), EvalError> {
    std::fs::create_dir_all(dir).map_err(|source| EvalError::Write {
        path: dir.to_owned(),
        source,
    })?;
    let (series, used) = read_curves(&cfg.curves);
    report.curves_source = used;
    let mut files = Vec::new();
    for (name, pts) in series
        .iter()
        .chain(std::iter::once(&("eval_reward", history.to_vec())))
    {
        if pts.is_empty() {
            continue;
        }
        let chart = plot::line_chart(&curve_text(name), pts, (pts.len() / 20).clamp(1, 100))
            .map_err(|e| EvalError::Media(e.to_string()))?;
        for (file, bytes) in [
            (format!("{name}.png"), chart.png.as_slice()),
            (format!("{name}.svg"), chart.svg.as_bytes()),
        ] {
            write_file(&dir.join(&file), bytes)?;
            files.push(file);
        }
    }
    if cfg.record && !report.per_episode.is_empty() {
        let best = report
            .per_episode
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.ret.total_cmp(&b.1.ret))
            .map(|e| e.0);
        let worst = report
            .per_episode
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.ret.total_cmp(&b.1.ret))
            .map(|e| e.0);
        for (name, idx) in [("best", best), ("worst", worst)] {
            let Some(i) = idx else { continue };
            let (frames, every) = replay_screens(cfg, rom, &report.per_episode[i])?;
            let delay = ((cfg.env.frame_skip * every) as f64 * 100.0 / 60.0)
                .round()
                .clamp(2.0, 1000.0) as u16;
            let mut buf = Vec::new();
            warpzone_env::media::write_gif(&mut buf, &frames, delay)
                .map_err(|e| EvalError::Media(e.to_string()))?;
            let file = format!("{name}.gif");
            write_file(&dir.join(&file), &buf)?;
            files.push(file);
        }
    }
    files.push("report.json".into());
    files.push("report.md".into());
    report.files = files;
    let json = serde_json::to_vec_pretty(report).map_err(|e| EvalError::Media(e.to_string()))?;
    write_file(&dir.join("report.json"), &json)?;
    write_file(&dir.join("report.md"), markdown(report).as_bytes())?;
    Ok(())
}

/// Title and axis names of a training curve of the report.
fn curve_text(name: &str) -> ChartText<'_> {
    let (title, x, y) = match name {
        "reward" => (
            "episode return over training",
            "episode (in time order)",
            "return",
        ),
        "length" => (
            "episode length over training",
            "episode (in time order)",
            "length (agent steps)",
        ),
        "loss" => ("learner loss", "learner step", "loss"),
        "mean_q" => ("mean Q value", "learner step", "mean Q"),
        "eval_reward" => (
            "evaluation return per weights version",
            "weights version",
            "mean evaluation return",
        ),
        other => (other, "x", other),
    };
    ChartText { title, x, y }
}

pub(super) fn load_baseline(path: &Path) -> Result<BaselineSummary, EvalError> {
    let text = std::fs::read_to_string(path).map_err(|source| EvalError::Read {
        path: path.to_owned(),
        source,
    })?;
    let r: EvalReport = serde_json::from_str(&text).map_err(|e| EvalError::BadBaseline {
        path: path.to_owned(),
        problem: e.to_string(),
    })?;
    let returns: Vec<f64> = r.per_episode.iter().map(|e| e.ret).collect();
    Ok(BaselineSummary {
        source: format!("report {}", path.display()),
        episodes: returns.len(),
        reward: MeanStd::of(&returns),
        returns,
    })
}
