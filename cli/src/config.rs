//! The run configuration: one TOML document with a section per component. `warpzone train`
//! resolves it once and writes it into the run directory; every component process reads
//! its own section from that file, so all of them agree on shapes, n-step and gamma.
//!
//! Sources, later wins: a preset from `configs/` (embedded), a `--config FILE`, `--set
//! key=value` overrides, then environment variables for addresses and secrets.

use crate::overrides;
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use warpzone_actor::ActorConfig;
use warpzone_actor::eval::EvalConfig;
use warpzone_common::batch::ObsShape;
use warpzone_env::EnvConfig;
use warpzone_learner::LearnerConfig;
use warpzone_replay::ReplayConfig;

/// Presets shipped in `configs/`, embedded so the binary works from any directory.
pub const PRESETS: &[(&str, &str)] = &[
    ("smoke", include_str!("../../configs/smoke.toml")),
    ("ddqn-1-1", include_str!("../../configs/ddqn-1-1.toml")),
    (
        "rainbow-1-1",
        include_str!("../../configs/rainbow-1-1.toml"),
    ),
    ("tiles-1-1", include_str!("../../configs/tiles-1-1.toml")),
    ("ppo-1-1", include_str!("../../configs/ppo-1-1.toml")),
    (
        "ppo-tiles-1-1",
        include_str!("../../configs/ppo-tiles-1-1.toml"),
    ),
    (
        "ppo-001-custom",
        include_str!("../../configs/ppo-001-custom.toml"),
    ),
    ("ddqn-blog", include_str!("../../configs/ddqn-blog.toml")),
    (
        "ddqn-tutorial",
        include_str!("../../configs/ddqn-tutorial.toml"),
    ),
    ("dqn-neat", include_str!("../../configs/dqn-neat.toml")),
    ("neat-1-1", include_str!("../../configs/neat-1-1.toml")),
    ("dqn-001", include_str!("../../configs/dqn-001.toml")),
    (
        "dqn-001-custom",
        include_str!("../../configs/dqn-001-custom.toml"),
    ),
    (
        "rainbow-001",
        include_str!("../../configs/rainbow-001.toml"),
    ),
    (
        "rainbow-001-custom",
        include_str!("../../configs/rainbow-001-custom.toml"),
    ),
];

/// Settings of the run as a whole.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunSection {
    /// Folder that holds run directories.
    pub dir: PathBuf,
    /// Name of this run's directory (default: the preset and a timestamp).
    pub name: Option<String>,
    /// Actor processes `train` starts (0: one per core, at least one).
    pub actors: usize,
    /// Stop after this many minutes (0: until Ctrl-C or SIGTERM).
    pub minutes: f64,
    /// Learner device: auto, cpu, cuda or cuda:N.
    pub device: String,
    /// Seconds between progress lines.
    pub progress_every_s: f64,
    /// Start an evaluator that evaluates new weight versions as they appear (it also picks
    /// `checkpoints/best.safetensors`).
    pub evaluator: bool,
    /// Seed of the whole run: when set, every component's seed derives from it (learner
    /// init and draws, actors' exploration, env seeds, replay sampling, evaluation).
    pub seed: Option<u64>,
    /// Stop once the actors have taken this many agent steps in all (`None`: no limit).
    /// Each actor stops after its share; with `minutes`, whichever comes first.
    pub max_agent_steps: Option<u64>,
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("runs"),
            name: None,
            actors: 0,
            minutes: 0.0,
            device: "auto".into(),
            progress_every_s: 5.0,
            evaluator: true,
            seed: None,
            max_agent_steps: None,
        }
    }
}

/// How replay is sampled: the one authority for the settings that the replay server, the
/// learner and the actors must agree on. Resolving copies it into the replay server's
/// selector and rate limiter, the learner's `replay.prioritized` and the actors'
/// `priorities`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SamplingSection {
    /// Transitions sampled per transition inserted (the replay ratio). DQN's classic 8 is
    /// a batch of 32 every 4 agent steps. The replay server enforces it: actors wait when
    /// the learner falls behind, the learner waits when the actors do, so what an agent
    /// learns from a given amount of experience does not depend on the hardware.
    pub samples_per_insert: f64,
    /// Burn-in: transitions in replay before the first sample.
    pub min_size: u64,
    /// Prioritised replay (the learner sends |TD| back, actors send initial priorities,
    /// batches carry importance weights). Off: uniform sampling without weights.
    pub prioritized: bool,
    /// How many samples the learner may run ahead of (or behind) the ratio, in sampled
    /// transitions. `None` derives it: enough for the learner's prefetched batches and an
    /// actor chunk, a few seconds of slack, never loose enough to let the ratio drift.
    pub error_buffer: Option<f64>,
}

impl Default for SamplingSection {
    fn default() -> Self {
        Self {
            samples_per_insert: 8.0,
            min_size: 5_000,
            prioritized: false,
            error_buffer: None,
        }
    }
}

impl SamplingSection {
    /// The error buffer in force: the configured one or the derived one.
    pub fn error_buffer_for(
        &self,
        batch_size: usize,
        prefetch: usize,
        samplers: usize,
        chunk_len: usize,
    ) -> f64 {
        self.error_buffer.unwrap_or_else(|| {
            let spi = self.samples_per_insert;
            // A whole prefetch queue of batches, one actor chunk's worth of inserts, or
            // 1,000 inserts' worth of samples, whichever is largest.
            let queued = (batch_size * (prefetch + 1) * samplers) as f64;
            let chunk = 2.0 * chunk_len as f64 * spi;
            queued
                .max(chunk)
                .max(1_000.0 * spi.min(1.0))
                .max(spi.max(1.0))
        })
    }
}

/// The whole configuration. `[env]` is authoritative for the environment: resolving copies
/// it into the actor and evaluator sections, and derives the replay's frame shape and the
/// model's input shape and action count from it; the replay's `n_step` and `gamma` are
/// copied to the actors and the learner.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[derive(Default)]
pub struct RunConfig {
    pub run: RunSection,
    pub sampling: SamplingSection,
    pub env: EnvConfig,
    pub replay: ReplayConfig,
    pub learner: LearnerConfig,
    pub actor: ActorConfig,
    pub eval: EvalConfig,
}

/// How a command names its configuration.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ConfigArgs {
    /// A preset from configs/ (smoke, ddqn-1-1, rainbow-1-1, tiles-1-1, ppo-1-1,
    /// ppo-tiles-1-1, ppo-001-custom, ddqn-blog, ddqn-tutorial, dqn-neat, neat-1-1,
    /// dqn-001, dqn-001-custom, rainbow-001, rainbow-001-custom).
    #[arg(long, env = "WARPZONE_PRESET")]
    pub preset: Option<String>,
    /// A TOML file with [run], [env], [replay], [learner], [actor], [eval] sections
    /// (applied on top of the preset).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one key, e.g. --set learner.optimizer.lr=1e-4 --set env.stage=1-2.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// Deep merge of `top` over `base`. A table naming another `kind` (a tagged enum such as
/// the model torso) replaces the base table instead of merging into it.
fn merge(base: &mut toml::Table, top: toml::Table) {
    for (k, v) in top {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(t))
                if t.get("kind").is_none() || t.get("kind") == b.get("kind") =>
            {
                merge(b, t)
            }
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

const SEED_FROM_RUN: &str = "run.seed (or remove run.seed to seed each part)";

/// Keys that resolving derives from another section; setting them by hand would fork the
/// authority, so they are refused with the key to set instead.
const DERIVED: &[(&[&str], &str)] = &[
    (&["replay", "selector"], "sampling.prioritized"),
    (
        &["replay", "rate_limiter"],
        "sampling.samples_per_insert, sampling.min_size and sampling.error_buffer",
    ),
    (
        &["learner", "replay", "prioritized"],
        "sampling.prioritized",
    ),
    (&["actor", "priorities"], "sampling.prioritized"),
    (&["actor", "max_steps"], "run.max_agent_steps"),
    (&["actor", "ppo_segment_len"], "learner.ppo.segment_len"),
    (&["actor", "ppo_epsilon"], "learner.ppo.epsilon"),
    (&["replay", "num_actions"], "env.actions"),
    // Each derives from run.seed (one set beside it used to be replaced without a word).
    (&["learner", "seed"], SEED_FROM_RUN),
    (&["actor", "seed"], SEED_FROM_RUN),
    (&["env", "seed"], SEED_FROM_RUN),
    (&["replay", "seed"], SEED_FROM_RUN),
    (&["eval", "seed"], SEED_FROM_RUN),
];

fn lookup<'a>(t: &'a toml::Table, path: &[&str]) -> Option<&'a toml::Value> {
    let (last, dirs) = path.split_last()?;
    let mut t = t;
    for k in dirs {
        t = t.get(*k)?.as_table()?;
    }
    t.get(*last)
}

/// The derived keys a document sets by hand, with their values.
fn derived_values(doc: &toml::Table) -> Vec<(usize, toml::Value)> {
    DERIVED
        .iter()
        .enumerate()
        .filter_map(|(i, (path, _))| lookup(doc, path).map(|v| (i, v.clone())))
        .collect()
}

/// A derived key set by hand must agree with what resolving derived (as in a resolved
/// file, which holds every key); a different value is refused with the key to set instead.
fn check_derived(cfg: &RunConfig, explicit: &[(usize, toml::Value)]) -> Result<()> {
    if explicit.is_empty() {
        return Ok(());
    }
    let resolved = toml::Table::try_from(cfg).context("cannot serialise the configuration")?;
    for (i, given) in explicit {
        let (path, instead) = DERIVED[*i];
        if lookup(&resolved, path) != Some(given) {
            bail!(
                "{} is derived when the run configuration is resolved: set {instead} instead",
                path.join(".")
            );
        }
    }
    Ok(())
}

pub fn preset_text(name: &str) -> Result<&'static str> {
    PRESETS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| *t)
        .with_context(|| {
            let names: Vec<&str> = PRESETS.iter().map(|(n, _)| *n).collect();
            format!("unknown preset '{name}': use one of {}", names.join(", "))
        })
}

/// `warpzone config show`: the resolved configuration as TOML on stdout.
pub fn show(args: &ConfigArgs) -> Result<()> {
    let cfg = RunConfig::load(args, Some("ddqn-1-1"))?;
    print!("{}", cfg.to_toml()?);
    Ok(())
}

/// `warpzone config presets`: each shipped preset with the first sentence of its comment.
pub fn list_presets() -> Result<()> {
    let width = PRESETS.iter().map(|(n, _)| n.len()).max().unwrap_or(0);
    for (name, text) in PRESETS {
        println!("{name:width$}  {}", preset_summary(text));
    }
    Ok(())
}

/// The first sentence of a preset's leading comment block.
fn preset_summary(text: &str) -> String {
    let block: Vec<&str> = text
        .lines()
        .map_while(|l| l.strip_prefix('#'))
        .map(str::trim)
        .collect();
    let joined = block.join(" ");
    match joined.find(". ") {
        Some(i) => joined[..=i].to_owned(),
        None => joined,
    }
}

impl RunConfig {
    /// Loads preset, file and overrides; `default_preset` applies when neither a preset
    /// nor a file is named.
    pub fn load(args: &ConfigArgs, default_preset: Option<&str>) -> Result<Self> {
        let mut doc = toml::Table::new();
        let preset = args.preset.as_deref().or(if args.config.is_none() {
            default_preset
        } else {
            None
        });
        if let Some(p) = preset {
            doc = toml::from_str(preset_text(p)?).with_context(|| format!("preset {p}"))?;
        }
        if let Some(path) = &args.config {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read --config {}", path.display()))?;
            let t: toml::Table = toml::from_str(&text)
                .with_context(|| format!("{} is not valid TOML", path.display()))?;
            merge(&mut doc, t);
        }
        let sets = args
            .set
            .iter()
            .map(|s| overrides::parse(s))
            .collect::<Result<Vec<_>>>()?;
        // A new run.seed derives every component's seed afresh: a resolved file's go.
        if sets.iter().any(|(path, _)| path == &["run", "seed"]) {
            for (path, _) in DERIVED.iter().filter(|(_, from)| *from == SEED_FROM_RUN) {
                if let Some(toml::Value::Table(t)) = doc.get_mut(path[0]) {
                    t.remove(path[1]);
                }
            }
        }
        for (path, value) in sets {
            overrides::apply(&mut doc, &path, value)?;
        }
        let explicit = derived_values(&doc);
        // `[learner] preset = "rainbow"` starts the learner section from that preset.
        if let Some(toml::Value::Table(learner)) = doc.get_mut("learner")
            && let Some(name) = learner.remove("preset")
        {
            let name = name
                .as_str()
                .context("learner.preset must be a string such as \"ddqn\"")?
                .to_owned();
            let base = LearnerConfig::preset(&name)?;
            let mut table: toml::Table =
                toml::Table::try_from(&base).context("cannot serialise the learner preset")?;
            merge(&mut table, std::mem::take(learner));
            *learner = table;
        }
        // The actors explore as the learner preset says unless [actor.exploration] is set.
        let actor_explores = doc
            .get("actor")
            .and_then(|a| a.get("exploration"))
            .is_some();
        let mut cfg: RunConfig = toml::Value::Table(doc)
            .try_into()
            .context("invalid configuration (fix or remove the key named here)")?;
        if !actor_explores {
            cfg.actor.exploration = cfg.learner.exploration.clone();
        }
        cfg.apply_env()?;
        cfg.resolve()?;
        check_derived(&cfg, &explicit)?;
        Ok(cfg)
    }

    /// Reads a resolved file as written by [`RunConfig::save`].
    pub fn read(path: &Path) -> Result<Self> {
        Self::load(
            &ConfigArgs {
                config: Some(path.to_owned()),
                ..Default::default()
            },
            None,
        )
    }

    fn apply_env(&mut self) -> Result<()> {
        if let Ok(a) = std::env::var("WARPZONE_REPLAY_ADDR") {
            self.actor.replay_addr = a;
        }
        if let Ok(a) = std::env::var("WARPZONE_LEARNER_ADDR") {
            self.actor.learner_addr = a;
        }
        Ok(())
    }

    /// Derives the fields that must agree across components, then validates each.
    pub fn resolve(&mut self) -> Result<()> {
        self.env.validate().context("invalid [env] section")?;
        let actions = self.env.actions.build()?.len();
        if self.env.channels() != 1 {
            bail!(
                "env.grayscale = false is not supported for training: replay stores one uint8 plane per frame"
            );
        }
        let (height, width) = self.env.frame_hw();
        let obs = ObsShape {
            stack: self.env.stack,
            height,
            width,
        };
        self.replay.obs = obs;
        self.replay.num_actions = Some(actions as u32);
        self.learner.model.obs = obs;
        self.learner.model.num_actions = actions;
        self.learner.neat.encoding = match self.env.observation {
            warpzone_env::config::ObsKind::Tiles | warpzone_env::config::ObsKind::MarioBox => {
                warpzone_policy::neat::InputEncoding::Tiles
            }
            // Its state row holds magnitudes, not tile codes: scaled as pixels are.
            warpzone_env::config::ObsKind::Pixels | warpzone_env::config::ObsKind::TilesState => {
                warpzone_policy::neat::InputEncoding::Pixels
            }
        };
        self.learner.neat.action_set = match &self.env.actions {
            warpzone_env::config::ActionSpec::Named(n) => n.clone(),
            warpzone_env::config::ActionSpec::Custom(_) => "custom".to_owned(),
        };
        self.resolve_sampling()?;
        self.resolve_seeds();
        if let Some(n) = self.run.max_agent_steps {
            if n == 0 {
                bail!(
                    "run.max_agent_steps is 0: give a positive number of agent steps or remove it"
                );
            }
            self.actor.max_steps = Some(n.div_ceil(self.actor.actors.max(1) as u64));
        }
        self.learner.algo.n_step = self.replay.n_step as usize;
        self.learner.algo.gamma = self.replay.gamma as f32;
        if self.run.device != "auto" || self.learner.device.is_empty() {
            self.learner.device = self.run.device.clone();
        }
        self.actor.env = self.env.clone();
        self.actor.ppo_segment_len = self.learner.ppo.segment_len;
        self.actor.ppo_epsilon = self.learner.ppo.epsilon;
        self.actor.n_step = self.replay.n_step;
        self.actor.gamma = self.replay.gamma;
        self.actor.model = Some(self.learner.model.clone());
        self.eval.env = self.env.clone();
        // One protocol for every algorithm: evaluations score the peer's own reward,
        // whatever reward (clipped, shaped) the agent was trained on.
        self.eval.env.reward = warpzone_env::config::RewardKind::Peer;
        // ...and play the peer's episode rules: a stage ends on death or the flag (the game's
        // clock kills a Mario who stands still), so the stuck and step cut-offs, which only
        // shorten training games, do not count a pause the game allows as a loss.
        self.eval.env.stuck_steps = 0;
        self.eval.env.max_episode_steps = 0;
        self.eval.model = Some(self.learner.model.clone());
        self.replay.validate().context("invalid [replay] section")?;
        self.learner
            .validate()
            .context("invalid [learner] section")?;
        self.actor.validate().context("invalid [actor] section")?;
        if self.run.progress_every_s <= 0.0 {
            bail!("run.progress_every_s must be positive");
        }
        Ok(())
    }

    /// Copies `[sampling]` to the replay server, the learner and the actors.
    fn resolve_sampling(&mut self) -> Result<()> {
        let s = &self.sampling;
        if !(s.samples_per_insert.is_finite() && s.samples_per_insert > 0.0) {
            bail!(
                "sampling.samples_per_insert is {}: give a positive ratio such as 8 (a batch of 32 every 4 agent steps)",
                s.samples_per_insert
            );
        }
        if s.min_size == 0 {
            bail!("sampling.min_size is 0: give the burn-in in transitions, at least 1");
        }
        let lr = &self.learner.replay;
        if (s.min_size as usize) < lr.batch_size {
            bail!(
                "sampling.min_size {} is below learner.replay.batch_size {}: raise min_size",
                s.min_size,
                lr.batch_size
            );
        }
        let error_buffer = s.error_buffer_for(
            lr.batch_size,
            lr.prefetch,
            lr.samplers,
            self.actor.chunk_len,
        );
        self.replay.rate_limiter = warpzone_replay::rate_limiter::RateLimiterConfig {
            min_size: s.min_size,
            samples_per_insert: Some(s.samples_per_insert),
            error_buffer,
        };
        self.replay.selector = if s.prioritized {
            warpzone_replay::selector::SelectorKind::Prioritized
        } else {
            warpzone_replay::selector::SelectorKind::Uniform
        };
        self.learner.replay.prioritized = s.prioritized;
        self.actor.priorities = s.prioritized;
        Ok(())
    }

    /// With `run.seed`, every component's seed derives from it.
    fn resolve_seeds(&mut self) {
        let Some(seed) = self.run.seed else { return };
        // TOML integers are i64: derived seeds keep to 63 bits so the resolved file holds them.
        let mix = |k: u64| (seed ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15)) & i64::MAX as u64;
        self.learner.seed = seed;
        self.actor.seed = mix(1);
        self.env.seed = mix(2);
        self.replay.seed = mix(3);
        self.eval.seed = mix(4);
    }

    pub fn to_toml(&self) -> Result<String> {
        toml::to_string_pretty(self).context("cannot serialise the configuration")
    }

    /// Writes the resolved configuration atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let tmp = path.with_extension("toml.tmp");
        std::fs::write(&tmp, self.to_toml()?)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
        Ok(())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    #[test]
    fn every_preset_has_a_summary_sentence() {
        for (name, text) in PRESETS {
            let s = preset_summary(text);
            assert!(s.len() > 20, "preset {name} has no leading comment: {s:?}");
            assert!(!s.contains('#'), "{name}: {s}");
        }
        assert_eq!(preset_summary("# One. Two\n# three.\n[run]\n"), "One.");
    }

    #[test]
    fn every_preset_resolves() {
        for (name, _) in PRESETS {
            let c = RunConfig::load(
                &ConfigArgs {
                    preset: Some((*name).into()),
                    ..Default::default()
                },
                None,
            )
            .unwrap_or_else(|e| panic!("preset {name}: {e:#}"));
            assert_eq!(c.replay.obs.stack, c.env.stack, "{name}");
            assert_eq!(
                c.learner.model.num_actions,
                c.env.actions.build().unwrap().len()
            );
            // A resolved file reads back to the same thing.
            let dir = tempfile::tempdir().unwrap();
            let p = dir.path().join("config.toml");
            c.save(&p).unwrap();
            let back = RunConfig::read(&p).unwrap();
            assert_eq!(back.to_toml().unwrap(), c.to_toml().unwrap(), "{name}");
        }
    }

    /// A preset resolved with `--set` overrides, as `warpzone train` loads it.
    pub(crate) fn preset(name: &str, set: &[&str]) -> Result<RunConfig> {
        RunConfig::load(
            &ConfigArgs {
                preset: Some(name.into()),
                set: set.iter().map(|s| s.to_string()).collect(),
                ..Default::default()
            },
            None,
        )
    }

    #[test]
    fn sampling_is_the_one_authority_for_ratio_selector_and_priorities() {
        use warpzone_replay::selector::SelectorKind;
        let d = preset("ddqn-1-1", &[]).unwrap();
        assert_eq!(d.replay.selector, SelectorKind::Uniform);
        assert!(!d.learner.replay.prioritized && !d.actor.priorities);
        assert_eq!(d.replay.rate_limiter.samples_per_insert, Some(8.0));
        assert_eq!(d.replay.rate_limiter.min_size, d.sampling.min_size);
        // The buffer holds a prefetch queue of batches and an actor chunk, and the limiter
        // accepts it.
        let e = d.replay.rate_limiter.error_buffer;
        assert!(e >= (d.learner.replay.batch_size * (d.learner.replay.prefetch + 1)) as f64);
        assert!(e >= 2.0 * d.actor.chunk_len as f64 * 8.0, "{e}");
        d.replay.rate_limiter.validate().unwrap();
        let r = preset("rainbow-1-1", &[]).unwrap();
        assert_eq!(r.replay.selector, SelectorKind::Prioritized);
        assert!(r.learner.replay.prioritized && r.actor.priorities);
        // Every replay preset states its ratio; PPO's (no replay) state their segments.
        for (name, text) in PRESETS {
            use warpzone_learner::config::Algorithm;
            let says = match preset(name, &[]).unwrap().learner.algorithm {
                Algorithm::Ppo => "[learner.ppo]",
                Algorithm::Neat => "[learner.neat]",
                Algorithm::Dqn => "samples_per_insert",
            };
            assert!(text.contains(says), "preset {name} does not state {says}");
        }
        // The NEAT preset: its input encoding and action set follow [env].
        let n = preset("neat-1-1", &[]).unwrap();
        assert_eq!(
            n.learner.neat.encoding,
            warpzone_policy::neat::InputEncoding::Tiles
        );
        assert_eq!(n.learner.neat.action_set, "neat-14");
        assert_eq!(n.learner.model.obs.len(), 13 * 16);
        assert!(!n.run.evaluator);
        let n = preset(
            "neat-1-1",
            &[
                "env.observation=\"pixels\"",
                "env.width=16",
                "env.height=15",
            ],
        )
        .unwrap();
        assert_eq!(
            n.learner.neat.encoding,
            warpzone_policy::neat::InputEncoding::Pixels
        );
        assert_eq!(n.learner.model.obs.len(), 16 * 15);
        // MarI/O's box: the same tile codes, 13x13 inputs.
        let n = preset("neat-1-1", &["env.observation=\"mario-box\""]).unwrap();
        assert_eq!(
            n.learner.neat.encoding,
            warpzone_policy::neat::InputEncoding::Tiles
        );
        assert_eq!(n.learner.model.obs.len(), 13 * 13);
        // PPO presets: the actors' segment length is the learner's.
        let p = preset("ppo-tiles-1-1", &[]).unwrap();
        assert!(p.learner.model.head.actor_critic);
        assert_eq!(p.actor.ppo_segment_len, p.learner.ppo.segment_len);
        let mixed = preset("ppo-tiles-1-1", &["learner.ppo.epsilon=0.125"]).unwrap();
        assert_eq!(mixed.actor.ppo_epsilon, 0.125);
        let e = preset("ppo-tiles-1-1", &["actor.ppo_segment_len=7"]).unwrap_err();
        assert!(
            format!("{e:#}").contains("learner.ppo.segment_len"),
            "{e:#}"
        );
        let e = preset("ddqn-1-1", &["sampling.samples_per_insert=0"]).unwrap_err();
        assert!(
            format!("{e:#}").contains("sampling.samples_per_insert"),
            "{e:#}"
        );
    }

    #[test]
    fn derived_keys_set_by_hand_are_refused_unless_they_agree() {
        let e = preset("ddqn-1-1", &["replay.selector=prioritized"]).unwrap_err();
        let msg = format!("{e:#}");
        assert!(
            msg.contains("replay.selector") && msg.contains("sampling.prioritized"),
            "{msg}"
        );
        let e = preset("ddqn-1-1", &["replay.rate_limiter.min_size=7"]).unwrap_err();
        assert!(format!("{e:#}").contains("sampling.min_size"), "{e:#}");
        let e = preset("ddqn-1-1", &["learner.replay.prioritized=true"]).unwrap_err();
        assert!(format!("{e:#}").contains("sampling.prioritized"), "{e:#}");
        // The same value as resolving derives is accepted (a resolved file holds them all).
        preset("ddqn-1-1", &["replay.selector=uniform"]).unwrap();
    }

    #[test]
    fn run_seed_and_agent_step_budget_reach_every_component() {
        let a = preset("smoke", &["run.seed=7", "run.max_agent_steps=1001"]).unwrap();
        let b = preset("smoke", &["run.seed=8"]).unwrap();
        assert_eq!(a.learner.seed, 7);
        for (x, y) in [
            (a.actor.seed, b.actor.seed),
            (a.env.seed, b.env.seed),
            (a.replay.seed, b.replay.seed),
            (a.eval.seed, b.eval.seed),
        ] {
            assert_ne!(x, y);
            assert!(x <= i64::MAX as u64);
        }
        // Two actors: each takes half, rounded up.
        assert_eq!(a.actor.actors, 1);
        let mut c = a.clone();
        c.actor.actors = 2;
        c.resolve().unwrap();
        assert_eq!(c.actor.max_steps, Some(501));
        assert!(preset("smoke", &["run.max_agent_steps=0"]).is_err());
    }

    #[test]
    fn evaluations_score_the_peer_reward_and_rules_whatever_the_training_ones() {
        use warpzone_env::config::RewardKind;
        let c = preset("dqn-neat", &[]).unwrap();
        assert_eq!(c.env.reward, RewardKind::Clipped);
        assert_eq!(c.eval.env.reward, RewardKind::Peer);
        let t = preset("tiles-1-1", &[]).unwrap();
        assert_eq!((t.env.stuck_steps, t.env.max_episode_steps), (80, 1500));
        assert_eq!(
            (t.eval.env.stuck_steps, t.eval.env.max_episode_steps),
            (0, 0)
        );
        assert_eq!(c.env.crop_rows, [8, 8]);
        assert_eq!(c.learner.algo.n_step, 3);
        let c = preset("dqn-001-custom", &[]).unwrap();
        assert_eq!(c.env.reward, RewardKind::Shaped);
        assert!(c.env.shaped.add_to_peer);
    }

    #[test]
    fn c51_supports_cover_the_returns_of_a_run_and_of_a_death() {
        for name in ["rainbow-1-1", "rainbow-001", "rainbow-001-custom"] {
            let c = preset(name, &[]).unwrap();
            let c51 = c
                .learner
                .model
                .head
                .distributional
                .expect("rainbow is distributional");
            let (gamma, scale) = (
                c.learner.algo.gamma as f64,
                c.learner.algo.reward_scale as f64,
            );
            // A run to the flag: ~10 a step (2.5 px a frame over 4 frames) for ~400 steps.
            let run: f64 = (0..400).map(|t| 10.0 * scale * gamma.powi(t)).sum();
            // The worst single step: -15 a frame for 4 frames, then -25 for the death.
            let death = (-60.0 - 25.0) * scale;
            assert!(
                run < c51.v_max as f64,
                "{name}: a run's return {run} is beyond v_max {}",
                c51.v_max
            );
            assert!(
                run > 0.5 * c51.v_max as f64,
                "{name}: returns use little of the support"
            );
            assert!(
                death > c51.v_min as f64,
                "{name}: a death {death} is below v_min {}",
                c51.v_min
            );
        }
    }

    #[test]
    fn overrides_apply_and_unknown_keys_are_named() {
        let c = RunConfig::load(
            &ConfigArgs {
                preset: Some("smoke".into()),
                set: vec!["env.stage=1-2".into(), "replay.n_step=5".into()],
                ..Default::default()
            },
            None,
        )
        .unwrap();
        assert_eq!(c.env.stage.to_string(), "1-2");
        assert_eq!(c.actor.n_step, 5);
        assert_eq!(c.learner.algo.n_step, 5);
        let err = RunConfig::load(
            &ConfigArgs {
                preset: Some("smoke".into()),
                set: vec!["replay.capacty=5".into()],
                ..Default::default()
            },
            None,
        )
        .unwrap_err();
        assert!(format!("{err:#}").contains("capacty"), "{err:#}");
        let err = RunConfig::load(
            &ConfigArgs {
                preset: Some("nope".into()),
                ..Default::default()
            },
            None,
        )
        .unwrap_err();
        assert!(err.to_string().contains("unknown preset 'nope'"));
    }
}
