//! Learner configuration: serde structs, named presets, validation.
//!
//! Every section has `deny_unknown_fields` so a typo in a TOML file is an error, not a
//! silently ignored setting. Sections default to the `ddqn` preset's values, so a file
//! only needs the fields it changes.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use warpzone_common::batch::ObsShape;

use warpzone_policy::Exploration;

pub mod neat;
pub mod ppo;
pub use neat::NeatSection;
pub use ppo::PpoConfig;
use warpzone_policy::model::{C51Config, HeadConfig, ModelConfig, NoisyConfig};

/// Why a learner config could not be built, parsed or used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// [`LearnerConfig::preset`] got a name not in [`PRESETS`].
    #[error("unknown learner preset {name:?}: use one of {known}")]
    UnknownPreset {
        /// The name asked for.
        name: String,
        /// The known presets, comma-separated.
        known: String,
    },
    /// A field is out of range, or the TOML does not parse (field `config`).
    #[error("invalid learner config: {field} {problem}")]
    Invalid {
        /// Dotted path of the offending field, e.g. `algo.gamma`.
        field: &'static str,
        /// What is wrong and what is allowed.
        problem: String,
    },
    /// The device spec does not parse, or names a CUDA device this machine lacks.
    #[error("invalid device {spec:?}: {problem}")]
    Device {
        /// The spec as given.
        spec: String,
        /// What is wrong and how to fix it.
        problem: String,
    },
}

fn invalid(field: &'static str, problem: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        field,
        problem: problem.into(),
    }
}

/// Names accepted by [`LearnerConfig::preset`].
pub const PRESETS: &[&str] = &[
    "dqn",
    "ddqn",
    "rainbow",
    "ddqn-blog",
    "ddqn-tutorial",
    "dqn-neat",
    "ppo",
    "neat",
];

/// Which family trains the network.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Algorithm {
    /// The DQN family (DQN, DDQN, Rainbow), learning from the replay server.
    #[default]
    Dqn,
    /// PPO, learning from rollout segments actors stream to the learner (no replay).
    Ppo,
    /// NEAT neuroevolution: the learner coordinates generations, actors score genomes (no
    /// replay, no gradients; the model section only names the observation and actions).
    Neat,
}

/// Everything the learner needs to train and serve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerConfig {
    /// Preset this config started from (for logs and checkpoint metadata).
    pub name: String,
    /// `dqn` (the DQN family, from replay), `ppo` (from actors' rollout segments) or
    /// `neat` (genomes scored by actors).
    pub algorithm: Algorithm,
    /// PPO's settings; read with `algorithm = "ppo"` only.
    pub ppo: PpoConfig,
    /// NEAT's settings; read with `algorithm = "neat"` only.
    pub neat: NeatSection,
    /// Network shape; travels with the weights so receivers can refuse mismatches.
    pub model: ModelConfig,
    /// Targets and losses.
    pub algo: AlgoConfig,
    /// Adam and gradient clipping.
    pub optimizer: OptimizerConfig,
    /// How the target network follows the online one.
    pub target: TargetSync,
    /// Batch size, prefetching and the replay settings the learner asks for.
    pub replay: ReplayConfig,
    /// Exploration the actors should use with this learner's weights (the DQN family;
    /// PPO's actors explore by sampling their policy).
    pub exploration: Exploration,
    /// `auto`, `cpu`, `cuda` or `cuda:N`.
    pub device: String,
    /// Mixed precision (autocast) on CUDA; ignored on CPU.
    pub amp: bool,
    /// libtorch intra-op threads; `None` leaves libtorch's default (all cores).
    pub threads: Option<i32>,
    /// Seeds parameter init and every random draw of the learner.
    pub seed: u64,
    /// Stop after this many updates (`None`: run until shut down).
    pub max_updates: Option<u64>,
    /// Publish weights to the weight service every this many updates.
    pub publish_every: u64,
    /// Weight watches (actors and evaluators following new versions) served at once; one
    /// more is refused with RESOURCE_EXHAUSTED. A watcher that stops reading holds one
    /// encoded copy of the weights, so this bounds what slow clients can pin.
    pub max_weight_watchers: usize,
    /// Periodic checkpoints and resume.
    pub checkpoint: CheckpointConfig,
    /// TensorBoard and Prometheus.
    pub metrics: MetricsConfig,
}

/// Loss on the TD error (ignored for distributional heads, which use cross-entropy).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossKind {
    /// Huber with delta 1 (PyTorch's SmoothL1Loss).
    Huber,
    /// Squared error, halved so its gradient is the TD error.
    Mse,
}

/// Targets and losses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AlgoConfig {
    /// Double Q-learning: the online net picks the next action, the target net scores it.
    pub double: bool,
    /// Loss on the TD error (non-distributional heads only).
    pub loss: LossKind,
    /// Discount; the replay server applies it when it builds n-step returns.
    pub gamma: f32,
    /// n of the n-step returns the replay server should build.
    pub n_step: usize,
    /// Factor on the n-step returns before they enter a target. Replay keeps raw rewards;
    /// a distributional head needs returns inside its `[v_min, v_max]` support.
    pub reward_scale: f32,
    /// Value the next state as an agent acting epsilon-greedily with this epsilon would
    /// (expected SARSA of that policy); 0 is Q-learning's greedy value. Set it to the
    /// evaluation epsilon to learn a policy that survives its own random actions.
    pub target_epsilon: f32,
}

impl Default for AlgoConfig {
    fn default() -> Self {
        Self {
            double: true,
            loss: LossKind::Huber,
            gamma: 0.99,
            n_step: 1,
            reward_scale: 1.0,
            target_epsilon: 0.0,
        }
    }
}

/// Adam, gradient clipping and the learning-rate schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimizerConfig {
    /// Adam learning rate.
    pub lr: f64,
    /// Adam decay rate of the first-moment (gradient mean) estimate, in [0, 1).
    pub beta1: f64,
    /// Adam decay rate of the second-moment (squared gradient) estimate, in [0, 1).
    pub beta2: f64,
    /// Adam epsilon (Rainbow uses 1.5e-4, PyTorch's default is 1e-8).
    pub eps: f64,
    /// Clip the global gradient L2 norm to this (`None`: no clipping).
    pub grad_clip: Option<f64>,
    /// Learning rate reached after `decay_updates` updates, falling linearly from `lr`
    /// (`None`: constant `lr`). A late, smaller step keeps the greedy policy from
    /// oscillating between versions once it plays well.
    pub lr_end: Option<f64>,
    /// Updates over which the rate falls from `lr` to `lr_end`; it stays at `lr_end` after.
    pub decay_updates: u64,
}

impl Default for OptimizerConfig {
    fn default() -> Self {
        Self {
            lr: 1e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1.5e-4,
            grad_clip: Some(10.0),
            lr_end: None,
            decay_updates: 0,
        }
    }
}

impl OptimizerConfig {
    /// The learning rate of update `step` (1 for the first).
    pub fn lr_at(&self, step: u64) -> f64 {
        match self.lr_end {
            Some(end) if step < self.decay_updates => {
                let t = step as f64 / self.decay_updates as f64;
                self.lr + t * (end - self.lr)
            }
            Some(end) => end,
            None => self.lr,
        }
    }
}

/// Target network updates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum TargetSync {
    /// Copy the online weights every `every` updates.
    Hard {
        /// Updates between copies (at least 1).
        every: u64,
    },
    /// target = (1 - tau) target + tau online after every update.
    Polyak {
        /// Weight of the online network in each blend, in (0, 1].
        tau: f64,
    },
}

impl Default for TargetSync {
    fn default() -> Self {
        TargetSync::Hard { every: 2500 }
    }
}

/// Batch size, prefetching and the replay settings the learner asks for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReplayConfig {
    /// Transitions per sampled batch, i.e. per update.
    pub batch_size: usize,
    /// Batches the sampler threads keep ready ahead of the training thread.
    pub prefetch: usize,
    /// Sampler threads (each holds one replay stream).
    pub samplers: usize,
    /// Prioritised replay: the learner sends |TD| (or the C51 KL) back as priorities and
    /// weights its loss by the importance weights. In a run configuration this is derived
    /// from `sampling.prioritized`, which also picks the replay server's selector.
    pub prioritized: bool,
    /// Importance-sampling exponent beta at the start, annealed to `beta_end`.
    pub beta_start: f64,
    /// Importance-sampling exponent beta after `beta_anneal_updates` updates, in [0, 1].
    pub beta_end: f64,
    /// Updates over which beta anneals linearly.
    pub beta_anneal_updates: u64,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            batch_size: 32,
            prefetch: 8,
            samplers: 2,
            prioritized: false,
            beta_start: 0.4,
            beta_end: 1.0,
            beta_anneal_updates: 1_000_000,
        }
    }
}

impl ReplayConfig {
    /// IS exponent beta after `updates` updates.
    pub fn beta_at(&self, updates: u64) -> f64 {
        if self.beta_anneal_updates == 0 {
            return self.beta_end;
        }
        let f = (updates as f64 / self.beta_anneal_updates as f64).min(1.0);
        self.beta_start + f * (self.beta_end - self.beta_start)
    }
}

/// Periodic checkpoints and resume.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckpointConfig {
    /// Directory for checkpoints (`None`: no checkpoints).
    pub dir: Option<PathBuf>,
    /// Checkpoint every this many updates.
    pub every_updates: Option<u64>,
    /// Checkpoint every this many seconds.
    pub every_seconds: Option<u64>,
    /// Periodic checkpoints kept; older ones are deleted.
    pub keep_last: usize,
    /// Also keep `best.safetensors`, the checkpoint with the best evaluation return.
    pub keep_best: bool,
    /// Continue from the newest checkpoint in `dir` if there is one.
    pub resume: bool,
}

impl Default for CheckpointConfig {
    fn default() -> Self {
        Self {
            dir: None,
            every_updates: Some(10_000),
            every_seconds: Some(900),
            keep_last: 3,
            keep_best: true,
            resume: false,
        }
    }
}

/// Progress logging: TensorBoard event files and how often scalars are read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetricsConfig {
    /// TensorBoard event-file directory (`None`: no event files).
    pub log_dir: Option<PathBuf>,
    /// Write scalars every this many updates.
    pub log_every: u64,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        Self {
            log_dir: None,
            log_every: 100,
        }
    }
}

impl Default for LearnerConfig {
    fn default() -> Self {
        ddqn()
    }
}

fn nature_obs() -> ObsShape {
    ObsShape {
        stack: 4,
        height: 84,
        width: 84,
    }
}

fn base(name: &str, model: ModelConfig) -> LearnerConfig {
    LearnerConfig {
        name: name.to_owned(),
        algorithm: Algorithm::Dqn,
        ppo: PpoConfig::default(),
        neat: NeatSection::default(),
        model,
        algo: AlgoConfig::default(),
        optimizer: OptimizerConfig::default(),
        target: TargetSync::default(),
        replay: ReplayConfig::default(),
        exploration: Exploration::default(),
        device: "auto".to_owned(),
        amp: false,
        threads: None,
        seed: 0,
        max_updates: None,
        publish_every: 100,
        max_weight_watchers: warpzone_policy::weights::DEFAULT_MAX_WATCHERS,
        checkpoint: CheckpointConfig::default(),
        metrics: MetricsConfig::default(),
    }
}

/// Nature DQN (Mnih et al. 2015) with Huber loss and Adam.
fn dqn() -> LearnerConfig {
    let mut c = base("dqn", ModelConfig::nature(nature_obs(), 7));
    c.algo.double = false;
    c
}

/// Double DQN (van Hasselt et al. 2016) on the Nature CNN, uniform replay.
fn ddqn() -> LearnerConfig {
    base("ddqn", ModelConfig::nature(nature_obs(), 7))
}

/// Rainbow (Hessel et al. 2018): double + dueling + noisy + C51 + 3-step + PER.
fn rainbow() -> LearnerConfig {
    let mut model = ModelConfig::nature(nature_obs(), 7);
    model.head = HeadConfig {
        hidden: 512,
        dueling: true,
        noisy: Some(NoisyConfig { sigma0: 0.5 }),
        // Mario's per-step rewards reach +-60 (+-15 a frame over 4 frames, -25 on death)
        // and a run to the flag earns ~10 a step for ~400 steps. Scaled by 0.02, a run's
        // discounted return is ~20 and one step at most +-1.2, so [-5, 25] holds the
        // returns (Rainbow's +-10 was set for clipped Atari rewards).
        distributional: Some(C51Config {
            atoms: 51,
            v_min: -5.0,
            v_max: 25.0,
        }),
        actor_critic: false,
    };
    let mut c = base("rainbow", model);
    c.algo = AlgoConfig {
        double: true,
        loss: LossKind::Huber,
        gamma: 0.99,
        n_step: 3,
        reward_scale: 0.02,
        target_epsilon: 0.0,
    };
    c.optimizer.lr = 6.25e-5;
    c.optimizer.eps = 1.5e-4;
    // 32k frames at 4 frames a step and one update every 4 steps.
    c.target = TargetSync::Hard { every: 2_000 };
    c.replay.prioritized = true;
    c.exploration = Exploration::Noisy;
    c
}

/// The DDQN blog seed (seed 000), its first ("aggressive") run: gamma 0.9, Adam 2.5e-4,
/// batch 32, the 2-action (right, right+jump) model, epsilon decay 0.99999975 a step to
/// 0.1, target sync every 5,000 agent steps with one update every 2 steps (2,500 updates).
/// Burn-in (5,000) and the learn-every ratio are replay settings: see configs/ddqn-blog.toml.
fn ddqn_blog() -> LearnerConfig {
    let mut c = ddqn_tutorial();
    c.name = "ddqn-blog".into();
    c.target = TargetSync::Hard { every: 2_500 };
    c
}

/// The PyTorch Mario tutorial the blog seed starts from: the same network and optimiser,
/// target sync every 1e4 agent steps with one update every 3 steps (3,333 updates).
fn ddqn_tutorial() -> LearnerConfig {
    let mut c = base("ddqn-tutorial", ModelConfig::nature(nature_obs(), 2));
    c.algo = AlgoConfig {
        double: true,
        loss: LossKind::Huber,
        gamma: 0.9,
        n_step: 1,
        reward_scale: 1.0,
        target_epsilon: 0.0,
    };
    c.optimizer = OptimizerConfig {
        lr: 2.5e-4,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
        grad_clip: None,
        ..Default::default()
    };
    // The blog counts agent steps and learns every 3rd: 1e4 steps = 3333 updates.
    c.target = TargetSync::Hard { every: 3_333 };
    c.replay.batch_size = 32;
    c.exploration = Exploration::Exponential {
        start: 1.0,
        decay: 0.999_999_75,
        min: 0.1,
    };
    c
}

/// The DQN-vs-NEAT seed: 32/64/128-filter CNN on 4x84x96, 14 actions, Huber loss,
/// Adam 1e-3, epsilon linear from 1 to 0.15 after a random warm-up.
fn dqn_neat() -> LearnerConfig {
    let obs = ObsShape {
        stack: 4,
        height: 84,
        width: 96,
    };
    let mut c = base("dqn-neat", ModelConfig::seed_cnn(obs, 14));
    c.algo = AlgoConfig {
        double: false,
        loss: LossKind::Huber,
        gamma: 0.99,
        n_step: 1,
        reward_scale: 1.0,
        target_epsilon: 0.0,
    };
    c.optimizer = OptimizerConfig {
        lr: 1e-3,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
        grad_clip: None,
        ..Default::default()
    };
    c.target = TargetSync::Hard { every: 10_000 };
    c.exploration = Exploration::Linear {
        start: 1.0,
        end: 0.15,
        steps: 1_000_000,
        warmup: 10_000,
    };
    c
}

/// PPO on the Nature CNN with Stable-Baselines3's Atari settings (rl-baselines3-zoo):
/// Adam 2.5e-4 (eps 1e-5, SB3's for PPO) falling linearly to 0, gradient norm 0.5;
/// the rest is [`PpoConfig`]'s defaults.
fn ppo_preset() -> LearnerConfig {
    let model = ModelConfig::nature(nature_obs(), 7).into_actor_critic(512);
    let mut c = base("ppo", model);
    c.algorithm = Algorithm::Ppo;
    c.optimizer = OptimizerConfig {
        lr: 2.5e-4,
        eps: 1e-5,
        grad_clip: Some(0.5),
        // SB3's zoo anneals to 0 over the run (10M frames: ~2,400 updates of 1,024 steps x
        // 4 epochs x 4 minibatches); a small floor keeps a longer run learning.
        lr_end: Some(2.5e-6),
        decay_updates: 40_000,
        ..OptimizerConfig::default()
    };
    c.publish_every = 1;
    c
}

/// MarI/O on the fleet: population 300 and its constants, the seed's evaluation rules and
/// the seed's 320 generations; the model section only carries the observation (MarI/O's
/// tiles grid by default) and the seed's 14 actions.
fn neat_preset() -> LearnerConfig {
    let obs = ObsShape {
        stack: 1,
        height: 13,
        width: 16,
    };
    let mut c = base("neat", ModelConfig::mlp(obs, 14, Vec::new(), 1.0));
    c.algorithm = Algorithm::Neat;
    c.neat.generations = Some(320);
    c
}

impl LearnerConfig {
    /// A named preset: one of [`PRESETS`].
    pub fn preset(name: &str) -> Result<Self, ConfigError> {
        let c = match name {
            "dqn" => dqn(),
            "ddqn" => ddqn(),
            "rainbow" => rainbow(),
            "ddqn-blog" => ddqn_blog(),
            "ddqn-tutorial" => ddqn_tutorial(),
            "dqn-neat" => dqn_neat(),
            "ppo" => ppo_preset(),
            "neat" => neat_preset(),
            _ => {
                return Err(ConfigError::UnknownPreset {
                    name: name.to_owned(),
                    known: PRESETS.join(", "),
                });
            }
        };
        c.validate()?;
        Ok(c)
    }

    /// Parses a TOML config; missing sections and fields take the `ddqn` defaults.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let c = toml_like(text)?;
        c.validate()?;
        Ok(c)
    }

    /// Checks every field a run depends on; errors name the field and the fix.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.model
            .validate()
            .map_err(|e| invalid("model", e.to_string()))?;
        match (self.algorithm, self.model.head.actor_critic) {
            (Algorithm::Ppo, false) => {
                return Err(invalid(
                    "model.head.actor_critic",
                    "is false but algorithm = \"ppo\" needs an actor-critic: set it to true (no dueling, noisy or distributional)",
                ));
            }
            (Algorithm::Dqn, true) => {
                return Err(invalid(
                    "model.head.actor_critic",
                    "is true but the dqn family needs Q-values: set algorithm = \"ppo\" or drop actor_critic",
                ));
            }
            _ => {}
        }
        if self.algorithm == Algorithm::Ppo {
            self.ppo.validate().map_err(|e| invalid("ppo", e))?;
        }
        if self.algorithm == Algorithm::Neat {
            self.neat.validate().map_err(|e| invalid("neat", e))?;
        }
        let a = &self.algo;
        if !(a.gamma > 0.0 && a.gamma <= 1.0) {
            return Err(invalid(
                "algo.gamma",
                format!("is {}, must be in (0, 1]", a.gamma),
            ));
        }
        if a.n_step == 0 {
            return Err(invalid("algo.n_step", "is 0, must be at least 1"));
        }
        if !(0.0..1.0).contains(&a.target_epsilon) {
            return Err(invalid(
                "algo.target_epsilon",
                format!("is {}, must be in [0, 1)", a.target_epsilon),
            ));
        }
        if !(a.reward_scale.is_finite() && a.reward_scale > 0.0) {
            return Err(invalid(
                "algo.reward_scale",
                format!("is {}, must be a positive number", a.reward_scale),
            ));
        }
        let o = &self.optimizer;
        if !(o.lr.is_finite() && o.lr > 0.0) {
            return Err(invalid(
                "optimizer.lr",
                format!("is {}, must be positive", o.lr),
            ));
        }
        if let Some(end) = o.lr_end {
            if !(end.is_finite() && end > 0.0) {
                return Err(invalid(
                    "optimizer.lr_end",
                    format!("is {end}, must be positive or absent"),
                ));
            }
            if o.decay_updates == 0 {
                return Err(invalid(
                    "optimizer.decay_updates",
                    "is 0 with lr_end set: give the updates the decay takes",
                ));
            }
        }
        if !(0.0..1.0).contains(&o.beta1) || !(0.0..1.0).contains(&o.beta2) {
            return Err(invalid("optimizer.beta1/beta2", "must be in [0, 1)"));
        }
        if !(o.eps.is_finite() && o.eps > 0.0) {
            return Err(invalid("optimizer.eps", "must be positive"));
        }
        if let Some(g) = o.grad_clip
            && !(g.is_finite() && g > 0.0)
        {
            return Err(invalid(
                "optimizer.grad_clip",
                format!("is {g}, must be positive or absent"),
            ));
        }
        match self.target {
            TargetSync::Hard { every: 0 } => {
                return Err(invalid("target.every", "is 0, must be at least 1"));
            }
            TargetSync::Polyak { tau } if !(tau > 0.0 && tau <= 1.0) => {
                return Err(invalid(
                    "target.tau",
                    format!("is {tau}, must be in (0, 1]"),
                ));
            }
            _ => {}
        }
        let r = &self.replay;
        if r.batch_size == 0 {
            return Err(invalid("replay.batch_size", "is 0, must be at least 1"));
        }
        if r.prefetch == 0 || r.samplers == 0 {
            return Err(invalid("replay.prefetch/samplers", "must be at least 1"));
        }
        if !(0.0..=1.0).contains(&r.beta_start) || !(0.0..=1.0).contains(&r.beta_end) {
            return Err(invalid("replay.beta_start/beta_end", "must be in [0, 1]"));
        }
        self.validate_service()
    }

    /// The settings of what the learner serves and writes: weights, checkpoints, metrics,
    /// threads and device.
    fn validate_service(&self) -> Result<(), ConfigError> {
        if self.publish_every == 0 {
            return Err(invalid("publish_every", "is 0, must be at least 1"));
        }
        if self.max_weight_watchers == 0 {
            return Err(invalid(
                "max_weight_watchers",
                "is 0: allow at least 1 (each actor and evaluator holds one watch)",
            ));
        }
        if let Some(t) = self.threads
            && t < 1
        {
            return Err(invalid("threads", format!("is {t}, must be at least 1")));
        }
        if self.checkpoint.dir.is_some() && self.checkpoint.keep_last == 0 {
            return Err(invalid("checkpoint.keep_last", "is 0, must be at least 1"));
        }
        if self.metrics.log_every == 0 {
            return Err(invalid("metrics.log_every", "is 0, must be at least 1"));
        }
        parse_device_spec(&self.device)?;
        Ok(())
    }
}

fn toml_like(text: &str) -> Result<LearnerConfig, ConfigError> {
    toml::from_str(text).map_err(|e| invalid("config", format!("does not parse: {e}")))
}

/// Where the learner runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceSpec {
    /// CUDA device 0 when libtorch sees one, otherwise the CPU.
    Auto,
    /// The CPU.
    Cpu,
    /// The CUDA device with this index.
    Cuda(usize),
}

/// Parses `auto`, `cpu`, `cuda` or `cuda:N` without touching libtorch.
pub fn parse_device_spec(spec: &str) -> Result<DeviceSpec, ConfigError> {
    let bad = |problem: &str| ConfigError::Device {
        spec: spec.to_owned(),
        problem: problem.to_owned(),
    };
    match spec {
        "auto" => Ok(DeviceSpec::Auto),
        "cpu" => Ok(DeviceSpec::Cpu),
        "cuda" => Ok(DeviceSpec::Cuda(0)),
        s => match s.strip_prefix("cuda:") {
            Some(n) => n.parse::<usize>().map(DeviceSpec::Cuda).map_err(|_| {
                bad("the index after cuda: is not a number; use auto, cpu, cuda or cuda:N")
            }),
            None => Err(bad("use auto, cpu, cuda or cuda:N")),
        },
    }
}

/// Resolves a device spec against the machine: `auto` picks CUDA when available.
pub fn resolve_device(spec: &str) -> Result<tch::Device, ConfigError> {
    match parse_device_spec(spec)? {
        DeviceSpec::Auto => Ok(tch::Device::cuda_if_available()),
        DeviceSpec::Cpu => Ok(tch::Device::Cpu),
        DeviceSpec::Cuda(i) => {
            let n = tch::Cuda::device_count();
            if (i as i64) < n {
                Ok(tch::Device::Cuda(i))
            } else {
                Err(ConfigError::Device {
                    spec: spec.to_owned(),
                    problem: format!(
                        "{n} cuda device(s) visible (libtorch {}); pass --device cpu, or run `warpzone doctor` to see why cuda is missing",
                        crate::LIBTORCH_VERSION
                    ),
                })
            }
        }
    }
}
