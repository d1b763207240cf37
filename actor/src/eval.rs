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

use std::future::Future;
use std::path::{Path, PathBuf};
use warpzone_common::time::unix_ms;

use serde::{Deserialize, Serialize};
use tch::Device;
use tokio::sync::watch;
use warpzone_emu::Rom;
use warpzone_env::config::{GameMode, ObsKind};
use warpzone_env::{EnvConfig, MarioEnv, Stage};
use warpzone_learner::model::{self, HostTensor, ModelConfig, ModelError, Policy};
use warpzone_learner::weights::{WeightsClient, WeightsError, WeightsSnapshot};
use warpzone_proto::v1 as pb;

use crate::config::Backoff;
use crate::net::{self, NetError};
use crate::plot;
use crate::welch::{WelchResult, mean_std, welch};
use warpzone_common::rng::Rng;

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

fn invalid(field: &'static str, problem: impl Into<String>) -> EvalError {
    EvalError::Invalid {
        field,
        problem: problem.into(),
    }
}

/// Where the evaluated policy comes from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum PolicySource {
    /// A running learner's weight service (`http://host:port`); `version` waits for that
    /// version (the learner serves only its latest).
    Learner { addr: String, version: Option<u64> },
    /// Exported weights or a learner checkpoint (`ckpt-*.safetensors`, `best.safetensors`).
    Checkpoint { path: PathBuf },
    /// Uniformly random actions: the baseline.
    Random,
}

/// What the t-test compares against.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Baseline {
    /// The random agent on the same stages and episode count (run alongside).
    Random,
    /// A previous report's per-episode returns.
    Report {
        path: PathBuf,
    },
    None,
}

/// Continuous mode: evaluate every `every_nth` new weight version as it is published.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Continuous {
    pub every_nth: u64,
    /// TensorBoard event files of the evaluation scalars (`eval/*`, step = weights version).
    pub tensorboard_dir: Option<PathBuf>,
    /// Stop after this many evaluations (`None`: until shut down).
    pub max_evaluations: Option<u64>,
}

impl Default for Continuous {
    fn default() -> Self {
        Continuous {
            every_nth: 1,
            tensorboard_dir: None,
            max_evaluations: None,
        }
    }
}

/// Files the training curves are read from.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CurveSources {
    /// Actors' `episodes_log` JSONL files (episode return and length).
    pub episodes: Vec<PathBuf>,
    /// The learner's TensorBoard directory (`loss`, `mean_q`).
    pub tensorboard_dir: Option<PathBuf>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    pub policy: PolicySource,
    /// Episodes M.
    pub episodes: usize,
    /// Stages, cycled over episodes; empty plays the env's stage (or its `stages` in
    /// random-stages mode).
    pub stages: Vec<Stage>,
    /// Probability of a random action (0 is fully greedy; Nature DQN evaluates at 0.05).
    pub epsilon: f64,
    /// Envs played side by side, acted for with one batched forward pass.
    pub num_envs: usize,
    pub torch_threads: i32,
    pub env: EnvConfig,
    pub baseline: Baseline,
    /// Report folder; `None` writes no files.
    pub out_dir: Option<PathBuf>,
    /// GIFs of the best and the worst episode.
    pub record: bool,
    /// Most frames per GIF (longer episodes are subsampled).
    pub gif_max_frames: usize,
    pub curves: CurveSources,
    /// Send the episodes to the learner as evaluation episodes (best-checkpoint selection).
    pub report_to_learner: bool,
    pub continuous: Option<Continuous>,
    /// Expected model; other weights are refused.
    pub model: Option<ModelConfig>,
    pub backoff: Backoff,
    pub seed: u64,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            policy: PolicySource::Random,
            episodes: 10,
            stages: Vec::new(),
            epsilon: 0.05,
            num_envs: 4,
            torch_threads: 1,
            env: EnvConfig::default(),
            baseline: Baseline::Random,
            out_dir: None,
            record: true,
            gif_max_frames: 400,
            curves: CurveSources::default(),
            report_to_learner: false,
            continuous: None,
            model: None,
            backoff: Backoff::default(),
            seed: 0,
        }
    }
}

/// Parses a comma-separated stage list such as `1-1,1-2,4-1`.
pub fn parse_stages(s: &str) -> Result<Vec<Stage>, EvalError> {
    s.split(',')
        .filter(|p| !p.trim().is_empty())
        .map(|p| p.trim().parse::<Stage>().map_err(EvalError::from))
        .collect()
}

impl EvalConfig {
    pub fn validate(&self) -> Result<(), EvalError> {
        if self.episodes == 0 {
            return Err(invalid("episodes", "is 0, must be at least 1"));
        }
        if !(0.0..=1.0).contains(&self.epsilon) {
            return Err(invalid(
                "epsilon",
                format!("is {}, must be in [0, 1]", self.epsilon),
            ));
        }
        if self.num_envs == 0 || self.torch_threads < 1 {
            return Err(invalid("num_envs/torch_threads", "must be at least 1"));
        }
        if self.continuous.as_ref().is_some_and(|c| c.every_nth == 0) {
            return Err(invalid("continuous.every_nth", "is 0, must be at least 1"));
        }
        if self.continuous.is_some() && !matches!(self.policy, PolicySource::Learner { .. }) {
            return Err(invalid(
                "continuous",
                "needs policy = learner (it watches for new versions)",
            ));
        }
        self.env.validate()?;
        Ok(())
    }

    fn stage_list(&self) -> Vec<Option<Stage>> {
        if !self.stages.is_empty() {
            return self.stages.iter().copied().map(Some).collect();
        }
        match self.env.mode {
            GameMode::Stage => vec![Some(self.env.stage)],
            GameMode::RandomStages => self.env.stages.iter().copied().map(Some).collect(),
            GameMode::FullGame => vec![None],
        }
    }

    fn env_for(&self, stage: Option<Stage>) -> EnvConfig {
        let mut c = self.env.clone();
        if let Some(s) = stage {
            c.mode = GameMode::Stage;
            c.stage = s;
        }
        c
    }
}

/// One evaluated episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// `W-S`, or `full-game`.
    pub stage: String,
    #[serde(rename = "return")]
    pub ret: f64,
    pub steps: u64,
    pub final_x: u32,
    pub max_x: u32,
    pub flag: bool,
    pub frames: u64,
    /// Final x position per NES frame.
    pub speed: f64,
    #[serde(skip)]
    pub actions: Vec<u8>,
    #[serde(skip)]
    pub stage_value: Option<Stage>,
}

/// Mean and standard deviation of one statistic.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanStd {
    pub mean: f64,
    pub std: f64,
}

impl MeanStd {
    fn of(x: &[f64]) -> Self {
        let (mean, std) = mean_std(x);
        MeanStd { mean, std }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineSummary {
    pub source: String,
    pub episodes: usize,
    pub reward: MeanStd,
    pub returns: Vec<f64>,
}

/// What `warpzone eval` reports (the seeds' statistics plus a significance test).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    pub policy: String,
    pub version: Option<u64>,
    pub model: Option<String>,
    pub episodes: usize,
    pub stages: Vec<String>,
    pub epsilon: f64,
    pub reward: MeanStd,
    pub total_steps: u64,
    pub final_x: MeanStd,
    pub max_x: MeanStd,
    pub flags: usize,
    pub win_rate: f64,
    /// Mean final x position per NES frame.
    pub speed: MeanStd,
    pub action_histogram: Vec<u64>,
    pub per_episode: Vec<EpisodeResult>,
    pub baseline: Option<BaselineSummary>,
    /// Welch's t-test of this policy's returns against the baseline's.
    pub welch: Option<WelchResult>,
    /// Files written, relative to the report folder.
    pub files: Vec<String>,
    /// Where the training curves came from.
    pub curves_source: Vec<String>,
    pub created_unix_ms: i64,
}

/// Loads a policy from exported weights or a learner checkpoint (its online network).
pub fn load_checkpoint(path: &Path) -> Result<(Vec<u8>, ModelConfig, u64), EvalError> {
    let bytes = std::fs::read(path).map_err(|source| EvalError::Read {
        path: path.to_owned(),
        source,
    })?;
    if let Ok((cfg, version)) = model::weights_config(&bytes) {
        return Ok((bytes, cfg, version));
    }
    let bad = |problem: String| EvalError::BadCheckpoint {
        path: path.to_owned(),
        problem,
    };
    let meta =
        warpzone_learner::checkpoint::read_meta(&bytes, path).map_err(|e| bad(e.to_string()))?;
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
    let mut tensors = Vec::new();
    for (name, view) in st.tensors() {
        if let Some(local) = name.strip_prefix("online.") {
            tensors.push(HostTensor {
                name: local.to_owned(),
                shape: view.shape().to_vec(),
                data: view.data().to_vec(),
            });
        }
    }
    if tensors.is_empty() {
        return Err(bad("it holds no online.* tensors".into()));
    }
    tensors.sort_by(|a, b| a.name.cmp(&b.name));
    let w = model::encode_weights(&tensors, &meta.config.model, meta.weights_version)?;
    Ok((w, meta.config.model, meta.weights_version))
}

struct Slot {
    env: MarioEnv,
    stage: Option<Stage>,
    episode: usize,
    actions: Vec<u8>,
}

/// Plays `cfg.episodes` episodes; `weights` None plays uniformly at random. Blocking.
pub fn play(
    cfg: &EvalConfig,
    rom: &Rom,
    weights: Option<&[u8]>,
    expected: Option<&ModelConfig>,
    random: bool,
    seed: u64,
) -> Result<(Vec<EpisodeResult>, Vec<u64>), EvalError> {
    tch::set_num_threads(cfg.torch_threads);
    let policy = match weights {
        Some(w) if !random => Some(Policy::from_safetensors(w, expected, Device::Cpu)?),
        _ => None,
    };
    let stages = cfg.stage_list();
    let m = cfg.episodes;
    let k = cfg.num_envs.min(m);
    let mut rng = Rng::new(seed ^ 0xE7A1);
    let mut slots: Vec<Slot> = Vec::with_capacity(k);
    for e in 0..k {
        let st = stages[e % stages.len()];
        let mut c = cfg.env_for(st);
        c.seed = cfg.env.seed.wrapping_add(e as u64);
        slots.push(Slot {
            env: MarioEnv::new(rom, c)?,
            stage: st,
            episode: e,
            actions: Vec::new(),
        });
    }
    let num_actions = slots[0].env.actions().len();
    let mut hist = vec![0u64; num_actions];
    let mut results: Vec<Option<EpisodeResult>> = vec![None; m];
    let mut next = k;
    let mut active: Vec<usize> = (0..k).collect();
    let mut obs = Vec::new();
    while !active.is_empty() {
        let q = match &policy {
            Some(p) => {
                obs.clear();
                for &s in &active {
                    obs.extend_from_slice(slots[s].env.obs());
                }
                p.act(&obs, active.len())?
            }
            None => Vec::new(),
        };
        let mut still = Vec::with_capacity(active.len());
        for (j, &s) in active.iter().enumerate() {
            let a = if policy.is_none() || rng.next_f64() < cfg.epsilon {
                rng.below(num_actions)
            } else {
                let row = &q[j * num_actions..(j + 1) * num_actions];
                let mut best = 0;
                for (i, &v) in row.iter().enumerate() {
                    if v > row[best] {
                        best = i;
                    }
                }
                best
            };
            hist[a] += 1;
            let slot = &mut slots[s];
            slot.actions.push(a as u8);
            let step = slot.env.step(a)?;
            if let Some(ep) = step.episode {
                let frames = ep.frames.max(1);
                results[slot.episode] = Some(EpisodeResult {
                    stage: slot
                        .stage
                        .map_or_else(|| "full-game".to_owned(), |s| s.to_string()),
                    ret: f64::from(ep.ret),
                    steps: u64::from(ep.length),
                    final_x: step.info.x_pos,
                    max_x: ep.max_x,
                    flag: ep.flag,
                    frames: ep.frames,
                    speed: f64::from(step.info.x_pos) / frames as f64,
                    actions: std::mem::take(&mut slot.actions),
                    stage_value: slot.stage,
                });
                if next < m {
                    let st = stages[next % stages.len()];
                    if st != slot.stage {
                        slot.env = MarioEnv::new(rom, cfg.env_for(st))?;
                        slot.stage = st;
                    } else {
                        slot.env.reset()?;
                    }
                    slot.episode = next;
                    next += 1;
                    still.push(s);
                }
            } else {
                still.push(s);
            }
        }
        active = still;
    }
    Ok((results.into_iter().flatten().collect(), hist))
}

/// Replays an episode's actions in a pixel env and returns its 256x240 screens.
fn replay_screens(
    cfg: &EvalConfig,
    rom: &Rom,
    ep: &EpisodeResult,
) -> Result<(Vec<Vec<u8>>, u32), EvalError> {
    let mut c = cfg.env_for(ep.stage_value);
    // Tiles envs draw no pixels; the dynamics do not depend on the observation.
    c.observation = ObsKind::Pixels;
    c.grayscale = true;
    c.width = 84;
    c.height = 84;
    let mut env = MarioEnv::new(rom, c)?;
    let every = ep.actions.len().div_ceil(cfg.gif_max_frames.max(1)).max(1);
    let mut frames = vec![env.screen().to_vec()];
    for (i, &a) in ep.actions.iter().enumerate() {
        let s = env.step(a as usize)?;
        if (i + 1) % every == 0 || s.done() {
            frames.push(env.screen().to_vec());
        }
        if s.done() {
            break;
        }
    }
    Ok((frames, every as u32))
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), EvalError> {
    std::fs::write(path, bytes).map_err(|source| EvalError::Write {
        path: path.to_owned(),
        source,
    })
}

/// Training-curve series: (name, points).
/// Named series of (x, y) points.
type Series = Vec<(&'static str, Vec<(f64, f64)>)>;

fn read_curves(src: &CurveSources) -> (Series, Vec<String>) {
    let mut used = Vec::new();
    let mut reward = Vec::new();
    let mut length = Vec::new();
    let mut recs: Vec<(i64, f64, f64)> = Vec::new();
    for p in &src.episodes {
        match std::fs::read_to_string(p) {
            Ok(text) => {
                used.push(format!("episodes: {}", p.display()));
                for line in text.lines().filter(|l| !l.trim().is_empty()) {
                    // A torn last line (the actor still writing) is skipped, not an error.
                    if let Ok(r) = serde_json::from_str::<crate::stats::EpisodeRecord>(line) {
                        recs.push((r.unix_ms, r.ret, r.length as f64));
                    }
                }
            }
            Err(e) => tracing::warn!(path = %p.display(), error = %e, "cannot read episode log"),
        }
    }
    recs.sort_by_key(|r| r.0);
    for (i, r) in recs.iter().enumerate() {
        reward.push((i as f64, r.1));
        length.push((i as f64, r.2));
    }
    let mut loss = Vec::new();
    let mut q = Vec::new();
    if let Some(dir) = &src.tensorboard_dir
        && let Ok(rd) = std::fs::read_dir(dir)
    {
        {
            let mut files: Vec<PathBuf> = rd
                .filter_map(|e| e.ok())
                .map(|e| e.path())
                .filter(|p| {
                    p.file_name()
                        .is_some_and(|n| n.to_string_lossy().starts_with("events.out.tfevents"))
                })
                .collect();
            files.sort();
            for f in files {
                match warpzone_learner::metrics::read_events(&f) {
                    Ok(events) => {
                        used.push(format!("tensorboard: {}", f.display()));
                        for e in events {
                            for v in e.summary.map(|s| s.value).unwrap_or_default() {
                                let Some(y) = v.simple_value else { continue };
                                match v.tag.as_str() {
                                    "loss" => loss.push((e.step as f64, f64::from(y))),
                                    "mean_q" => q.push((e.step as f64, f64::from(y))),
                                    _ => {}
                                }
                            }
                        }
                    }
                    Err(e) => {
                        tracing::warn!(path = %f.display(), error = %e, "cannot read event file")
                    }
                }
            }
        }
    }
    (
        vec![
            ("reward", reward),
            ("length", length),
            ("loss", loss),
            ("mean_q", q),
        ],
        used,
    )
}

fn summarise(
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
fn write_report(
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
        let file = format!("{name}.png");
        let mut buf = Vec::new();
        plot::line_chart(&mut buf, pts, (pts.len() / 20).clamp(1, 100))
            .map_err(|e| EvalError::Media(e.to_string()))?;
        write_file(&dir.join(&file), &buf)?;
        files.push(file);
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

fn load_baseline(path: &Path) -> Result<BaselineSummary, EvalError> {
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

/// Everything one evaluation of fixed weights needs.
struct Job {
    cfg: EvalConfig,
    rom: Rom,
    weights: Option<Vec<u8>>,
    model: Option<ModelConfig>,
    policy: String,
    version: Option<u64>,
    baseline: Option<BaselineSummary>,
    out_dir: Option<PathBuf>,
    history: Vec<(f64, f64)>,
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

async fn run_blocking(j: Job) -> Result<EvalReport, EvalError> {
    tokio::task::spawn_blocking(move || run_job(j))
        .await
        .map_err(|_| EvalError::Panicked)?
}

fn check(cfg: &EvalConfig, addr: &str, m: &ModelConfig) -> Result<(), EvalError> {
    let (h, w) = cfg.env.frame_hw();
    let actions = cfg.env.actions.build()?.len();
    net::check_model(addr, m, cfg.model.as_ref(), (cfg.env.stack, h, w), actions)?;
    Ok(())
}

/// Waits for the learner's weights (a given version, if asked for).
async fn learner_weights(
    addr: &str,
    version: Option<u64>,
    backoff: &Backoff,
    stop: watch::Receiver<bool>,
) -> Result<(WeightsClient, WeightsSnapshot), EvalError> {
    let (mut client, snap) = net::first_weights(addr, backoff, stop).await?;
    let Some(v) = version else {
        return Ok((client, snap));
    };
    if snap.version == v {
        return Ok((client, snap));
    }
    if snap.version > v {
        return Err(EvalError::VersionGone {
            wanted: v,
            latest: snap.version,
        });
    }
    use futures::StreamExt;
    let mut w = client.watch(v.saturating_sub(1)).await?;
    while let Some(s) = w.next().await {
        let s = s?;
        if s.version >= v {
            if s.version > v {
                tracing::warn!(
                    wanted = v,
                    got = s.version,
                    "requested version was skipped; evaluating the next one"
                );
            }
            return Ok((client, s));
        }
    }
    Err(EvalError::Weights(WeightsError::BadReply(
        "watch stream ended".into(),
    )))
}

async fn report_eval_episodes(client: &mut WeightsClient, r: &EvalReport) {
    let eps: Vec<pb::ActorEpisode> = r
        .per_episode
        .iter()
        .map(|e| pb::ActorEpisode {
            episode_return: e.ret,
            length: e.steps,
            policy_version: r.version.unwrap_or(0),
            evaluation: true,
            max_x: e.max_x,
            flag: e.flag,
            world: e
                .stage
                .split('-')
                .next()
                .and_then(|w| w.parse().ok())
                .unwrap_or(0),
            stage: e
                .stage
                .split('-')
                .nth(1)
                .and_then(|s| s.parse().ok())
                .unwrap_or(0),
            frames: e.frames,
            actor_id: "evaluator".into(),
        })
        .collect();
    if let Err(e) = client.report_episodes("evaluator", eps).await {
        tracing::warn!(error = %e, "reporting evaluation episodes failed");
    }
}

/// Runs an evaluation (or, with `continuous`, one per Nth new version until shut down) and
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
                    Some(cont) => continuous(&config, cont, &rom, &addr, client, snap).await,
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

/// Best evaluation so far (continuous mode), written as `best.json` next to `best.safetensors`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BestRecord {
    pub version: u64,
    pub reward_mean: f64,
    pub win_rate: f64,
    pub report_dir: String,
}

async fn continuous(
    cfg: &EvalConfig,
    cont: &Continuous,
    rom: &Rom,
    addr: &str,
    mut client: WeightsClient,
    first: WeightsSnapshot,
) -> Result<EvalReport, EvalError> {
    use futures::StreamExt;
    let mut tb = match &cont.tensorboard_dir {
        Some(d) => Some(
            warpzone_learner::metrics::EventWriter::create(d).map_err(|e| EvalError::Write {
                path: d.clone(),
                source: std::io::Error::other(e.to_string()),
            })?,
        ),
        None => None,
    };
    let mut baseline: Option<BaselineSummary> = None;
    let mut history: Vec<(f64, f64)> = Vec::new();
    let mut best: Option<BestRecord> = None;
    let mut seen = 0u64;
    let mut done = 0u64;
    let mut last: Option<EvalReport> = None;
    let mut pending = Some(first);
    let mut version = 0;
    let mut attempt = 0u32;
    let mut watch = client.watch(0).await.ok();
    loop {
        let snap = match pending.take() {
            Some(s) => s,
            None => {
                let next = match watch.as_mut() {
                    Some(w) => w.next().await,
                    None => None,
                };
                match next {
                    Some(Ok(s)) => {
                        attempt = 0;
                        s
                    }
                    other => {
                        if let Some(Err(e)) = other {
                            tracing::warn!(error = %e, "weight watch failed, reconnecting");
                        }
                        // Reconnect backoff after the learner went away.
                        tokio::time::sleep(cfg.backoff.delay(attempt)).await;
                        attempt = attempt.saturating_add(1);
                        if let Ok(c) = WeightsClient::connect(addr).await {
                            client = c;
                        }
                        watch = client.watch(version).await.ok();
                        continue;
                    }
                }
            }
        };
        if snap.version <= version && seen > 0 {
            continue;
        }
        version = snap.version;
        seen += 1;
        if !(seen - 1).is_multiple_of(cont.every_nth) {
            continue;
        }
        if snap.model_config != first_model(&last, &snap) {
            tracing::error!(got = %snap.model_config.to_json(), "refusing weights for another model");
            continue;
        }
        let dir = cfg
            .out_dir
            .as_ref()
            .map(|d| d.join(format!("v{:06}", snap.version)));
        let job = Job {
            cfg: cfg.clone(),
            rom: rom.clone(),
            weights: Some(snap.safetensors.to_vec()),
            model: Some(snap.model_config.clone()),
            policy: format!("learner {addr}"),
            version: Some(snap.version),
            baseline: baseline.clone(),
            out_dir: dir.clone(),
            history: history.clone(),
        };
        let r = run_blocking(job).await?;
        baseline = r.baseline.clone();
        history.push((snap.version as f64, r.reward.mean));
        tracing::info!(
            version = snap.version,
            reward = r.reward.mean,
            win_rate = r.win_rate,
            "evaluated"
        );
        if let Some(w) = tb.as_mut() {
            let _ = w.scalars(
                snap.version,
                &[
                    ("eval/reward_mean", r.reward.mean),
                    ("eval/reward_std", r.reward.std),
                    ("eval/win_rate", r.win_rate),
                    ("eval/final_x_mean", r.final_x.mean),
                    ("eval/speed", r.speed.mean),
                ],
            );
            let _ = w.flush();
        }
        // Evaluation episodes drive the learner's best-checkpoint selection.
        report_eval_episodes(&mut client, &r).await;
        // Flags first (the point is to clear the stage), then reward; the weights saved are
        // the very version evaluated, not whatever the learner holds by the time it is done.
        if best
            .as_ref()
            .is_none_or(|b| (r.win_rate, r.reward.mean) > (b.win_rate, b.reward_mean))
            && let Some(out) = &cfg.out_dir
        {
            let b = BestRecord {
                version: snap.version,
                reward_mean: r.reward.mean,
                win_rate: r.win_rate,
                report_dir: dir
                    .as_ref()
                    .map(|d| d.display().to_string())
                    .unwrap_or_default(),
            };
            write_file(&out.join("best.safetensors"), &snap.safetensors)?;
            write_file(
                &out.join("best.json"),
                &serde_json::to_vec_pretty(&b).unwrap_or_default(),
            )?;
            best = Some(b);
        }
        last = Some(r);
        done += 1;
        if cont.max_evaluations.is_some_and(|m| done >= m) {
            break;
        }
    }
    last.ok_or(EvalError::Shutdown)
}

fn first_model(last: &Option<EvalReport>, snap: &WeightsSnapshot) -> ModelConfig {
    // The first evaluated version fixes the model; later versions must keep it.
    last.as_ref()
        .and_then(|r| r.model.as_ref())
        .and_then(|m| serde_json::from_str(m).ok())
        .unwrap_or_else(|| snap.model_config.clone())
}
