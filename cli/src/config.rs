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
    ("ddqn-blog", include_str!("../../configs/ddqn-blog.toml")),
    ("dqn-neat", include_str!("../../configs/dqn-neat.toml")),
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
    /// Start an evaluator that evaluates new weight versions as they appear.
    pub evaluator: bool,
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
        }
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
    pub env: EnvConfig,
    pub replay: ReplayConfig,
    pub learner: LearnerConfig,
    pub actor: ActorConfig,
    pub eval: EvalConfig,
}

/// How a command names its configuration.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ConfigArgs {
    /// A preset from configs/ (smoke, ddqn-1-1, rainbow-1-1, tiles-1-1, ddqn-blog, dqn-neat).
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
        for s in &args.set {
            let (path, value) = overrides::parse(s)?;
            overrides::apply(&mut doc, &path, value)?;
        }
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
        self.learner.model.obs = obs;
        self.learner.model.num_actions = actions;
        self.learner.algo.n_step = self.replay.n_step as usize;
        self.learner.algo.gamma = self.replay.gamma as f32;
        if self.run.device != "auto" || self.learner.device.is_empty() {
            self.learner.device = self.run.device.clone();
        }
        self.actor.env = self.env.clone();
        self.actor.n_step = self.replay.n_step;
        self.actor.gamma = self.replay.gamma;
        self.actor.model = Some(self.learner.model.clone());
        self.eval.env = self.env.clone();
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
mod tests {
    use super::*;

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
