//! What an evaluation plays and with which policy: the evaluator's config, validated.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use warpzone_env::config::GameMode;
use warpzone_env::{EnvConfig, Stage};
use warpzone_policy::model::ModelConfig;

use super::EvalError;
use crate::config::Backoff;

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
    Learner {
        /// The weight service's address.
        addr: String,
        /// Weights version to evaluate (`None`: the latest).
        version: Option<u64>,
    },
    /// Exported weights or a learner checkpoint (`ckpt-*.safetensors`, `best.safetensors`).
    Checkpoint {
        /// The weights or checkpoint file.
        path: PathBuf,
    },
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
        /// The earlier `report.json`.
        path: PathBuf,
    },
    /// No baseline: no t-test.
    None,
}

/// Continuous mode: evaluate every `every_nth` new weight version as it is published.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Continuous {
    /// Evaluate every Nth new version (1: each; at least 1).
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

/// The final selection among the versions the continuous evaluator scored best.
///
/// A continuous evaluation is a screening: the best of many noisy 20-episode scores
/// overstates the version it picks. So the `candidates` best-screened versions are kept
/// (`candidates/` in the report folder), and after training each plays `episodes` more
/// episodes under exploration noise that no screening and no final evaluation draws; the
/// best of those is exported as `selected.safetensors`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Selection {
    /// Versions kept for the selection (0: none; `best.safetensors` is the export).
    pub candidates: usize,
    /// Episodes each candidate plays in the selection (at least 1 with candidates).
    pub episodes: usize,
}

impl Default for Selection {
    fn default() -> Self {
        Selection {
            candidates: 5,
            episodes: 20,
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

/// The evaluator's config: policy, episodes, stages, baseline and outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Where the evaluated policy comes from.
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
    /// Torch intra-op CPU threads for the forward pass (at least 1).
    pub torch_threads: i32,
    /// The env; its stage (or stages) are played when `stages` is empty.
    pub env: EnvConfig,
    /// What the returns are compared with (Welch's t-test).
    pub baseline: Baseline,
    /// Report folder; `None` writes no files.
    pub out_dir: Option<PathBuf>,
    /// GIFs of the best and the worst episode.
    pub record: bool,
    /// Most frames per GIF (longer episodes are subsampled).
    pub gif_max_frames: usize,
    /// Training curves to plot into the report.
    pub curves: CurveSources,
    /// Send the episodes to the learner as evaluation episodes (best-checkpoint selection).
    pub report_to_learner: bool,
    /// Continuous mode (needs the learner as policy); `None` evaluates once.
    pub continuous: Option<Continuous>,
    /// Expected model; other weights are refused.
    pub model: Option<ModelConfig>,
    /// Retry backoff for the learner connection.
    pub backoff: Backoff,
    /// Seed of the exploration and random-agent action RNG (env seeds come from `env.seed`).
    /// A one-off evaluation draws from it; continuous evaluations and the selection draw
    /// from seeds derived from it, so a final evaluation replays none of their episodes.
    pub seed: u64,
    /// The final selection among the best-screened versions (continuous mode).
    pub selection: Selection,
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
            selection: Selection::default(),
        }
    }
}

/// A seed of its own for (`salt`, `index`): hashed, so that nearby seeds do not give
/// overlapping splitmix streams.
fn derive_seed(seed: u64, salt: u64, index: u64) -> u64 {
    let mut r = warpzone_common::rng::Rng::new(seed ^ salt);
    let a = r.next_u64();
    warpzone_common::rng::Rng::new(a ^ index).next_u64()
}

/// Parses a comma-separated stage list such as `1-1,1-2,4-1`.
pub fn parse_stages(s: &str) -> Result<Vec<Stage>, EvalError> {
    s.split(',')
        .filter(|p| !p.trim().is_empty())
        .map(|p| p.trim().parse::<Stage>().map_err(EvalError::from))
        .collect()
}

impl EvalConfig {
    /// Checks the config (episodes, epsilon, thread and env counts, continuous mode, env).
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
        if self.selection.candidates > 0 && self.selection.episodes == 0 {
            return Err(invalid(
                "selection.episodes",
                "is 0 with selection.candidates > 0: set it to at least 1, or set selection.candidates = 0 to export the best screening score",
            ));
        }
        self.env.validate()?;
        Ok(())
    }

    /// The exploration seed of the continuous (screening) evaluation of `version`.
    pub(super) fn screening_seed(&self, version: u64) -> u64 {
        derive_seed(self.seed, 0x5C8E_E11D, version)
    }

    /// The exploration seed of the selection's episodes, the same for every candidate so
    /// that they are compared on the same draws.
    pub fn selection_seed(&self) -> u64 {
        derive_seed(self.seed, 0x5E1E_C710, 0)
    }

    pub(super) fn stage_list(&self) -> Vec<Option<Stage>> {
        if !self.stages.is_empty() {
            return self.stages.iter().copied().map(Some).collect();
        }
        match self.env.mode {
            GameMode::Stage => vec![Some(self.env.stage)],
            GameMode::RandomStages => self.env.stages.iter().copied().map(Some).collect(),
            GameMode::FullGame => vec![None],
        }
    }

    pub(super) fn env_for(&self, stage: Option<Stage>) -> EnvConfig {
        let mut c = self.env.clone();
        if let Some(s) = stage {
            c.mode = GameMode::Stage;
            c.stage = s;
        }
        c
    }
}
