//! The experiment file: which arms, seeds, budget and evaluation protocol make up one
//! comparison. Parsed with unknown keys rejected; cross-field rules in
//! [`ExperimentSpec::validate`]. Whether an arm's preset and overrides resolve is checked
//! separately ([`check_arm`]) because it needs the run configuration of this binary.

use super::ExperimentError;
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;

/// Keys the experiment sets itself on every run; an arm may not set them.
pub const RESERVED_KEYS: &[&str] = &[
    "run.dir",
    "run.name",
    "run.seed",
    "run.minutes",
    "run.max_agent_steps",
    "eval.seed",
    "eval.episodes",
    "eval.epsilon",
    "eval.baseline",
];

/// One experiment: arms x seeds, each run trained for `budget` and evaluated by `eval`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentSpec {
    /// Short name; also the default output folder `runs/experiments/<name>`.
    pub name: String,
    /// What the experiment compares and why (shown by `warpzone experiment list`).
    #[serde(default)]
    pub description: String,
    /// Seeds; every arm runs once per seed (`run.seed`).
    pub seeds: Vec<u64>,
    pub budget: BudgetSpec,
    pub eval: EvalSpec,
    #[serde(default)]
    pub curves: CurveSpec,
    #[serde(rename = "arm")]
    pub arms: Vec<ArmSpec>,
    /// The source study's numbers, printed beside ours.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference: Option<Reference>,
}

/// Training budget of every run: exactly one of `minutes` and `agent_steps`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BudgetSpec {
    /// Wall-clock minutes of training per run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub minutes: Option<f64>,
    /// Agent steps per run, all actors together (`run.max_agent_steps`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agent_steps: Option<u64>,
    /// With `agent_steps`: stop a run anyway after this many minutes (unset: no limit),
    /// so that a slow machine cannot hold an experiment forever.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timeout_minutes: Option<f64>,
}

/// The budget once validated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Budget {
    Minutes(f64),
    AgentSteps { steps: u64, timeout_minutes: f64 },
}

impl std::fmt::Display for Budget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Budget::Minutes(m) => write!(f, "{m} min"),
            Budget::AgentSteps {
                steps,
                timeout_minutes,
            } if *timeout_minutes > 0.0 => {
                write!(f, "{steps} agent steps (at most {timeout_minutes} min)")
            }
            Budget::AgentSteps { steps, .. } => write!(f, "{steps} agent steps"),
        }
    }
}

/// The evaluation protocol, the same for every arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalSpec {
    /// Evaluation episodes per run.
    pub episodes: usize,
    /// Probability of a random action while evaluating (Nature DQN: 0.05).
    #[serde(default = "default_epsilon")]
    pub epsilon: f64,
}

fn default_epsilon() -> f64 {
    0.05
}

/// How the learning curves are binned.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CurveSpec {
    /// Bins of the common agent-step axis; each point is the mean over the episodes that
    /// ended in its bin.
    pub bins: usize,
}

impl Default for CurveSpec {
    fn default() -> Self {
        CurveSpec { bins: 40 }
    }
}

/// How an arm gets its policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArmPolicy {
    /// Train with `warpzone train`, evaluate the best checkpoint.
    #[default]
    Train,
    /// Uniformly random actions on the preset's env: no training.
    Random,
}

/// One arm: a preset with overrides, trained (or played at random) once per seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmSpec {
    /// Name in reports and run folders (`<name>-s<seed>`): letters, digits, `-`, `_`, `.`.
    pub name: String,
    /// Preset from configs/ (for `random`: the env it plays).
    pub preset: String,
    #[serde(default)]
    pub policy: ArmPolicy,
    /// `--set key=value` overrides on top of the preset.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub set: Vec<String>,
}

/// Numbers of the study this experiment reproduces.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Reference {
    /// Where the numbers come from, e.g. "seed 002, Table 1".
    pub source: String,
    #[serde(default, rename = "row")]
    pub rows: Vec<ReferenceRow>,
}

/// One row of the source's table. `arm` names our arm to compare with; an arm this
/// experiment does not run yet (e.g. PPO) is listed with our side empty.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceRow {
    pub arm: String,
    /// What the source calls it (default: `arm`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_x_mean: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_x_std: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reward_mean: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reward_std: Option<f64>,
    /// Fraction of episodes that reached the flag (0.005 is 0.5%).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub flag_rate: Option<f64>,
    /// Best x position the source reports.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub best_x: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

fn path_safe(s: &str) -> bool {
    !s.is_empty()
        && !s.starts_with('.')
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
}

impl ExperimentSpec {
    /// Parses an experiment file; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, ExperimentError> {
        let spec: ExperimentSpec = toml::from_str(text).map_err(|e| ExperimentError::Parse {
            origin: origin.to_owned(),
            problem: e.to_string(),
        })?;
        spec.validate()?;
        Ok(spec)
    }

    fn invalid(&self, field: impl Into<String>, problem: impl Into<String>) -> ExperimentError {
        ExperimentError::Invalid {
            name: self.name.clone(),
            field: field.into(),
            problem: problem.into(),
        }
    }

    /// Cross-field rules; errors name the field and say what it must be.
    pub fn validate(&self) -> Result<(), ExperimentError> {
        if !path_safe(&self.name) {
            return Err(self.invalid(
                "name",
                "must be non-empty letters, digits, '-', '_' or '.' (it names a folder)",
            ));
        }
        if self.seeds.is_empty() {
            return Err(self.invalid("seeds", "is empty: give at least one, e.g. [1, 2, 3]"));
        }
        if self.seeds.iter().collect::<BTreeSet<_>>().len() != self.seeds.len() {
            return Err(self.invalid("seeds", "repeats a seed: each seed once"));
        }
        self.budget()?;
        if self.eval.episodes == 0 {
            return Err(self.invalid("eval.episodes", "is 0, must be at least 1"));
        }
        if !(0.0..=1.0).contains(&self.eval.epsilon) {
            return Err(self.invalid(
                "eval.epsilon",
                format!("is {}, must be in [0, 1]", self.eval.epsilon),
            ));
        }
        if !(1..=1000).contains(&self.curves.bins) {
            return Err(self.invalid(
                "curves.bins",
                format!("is {}, must be in 1..=1000", self.curves.bins),
            ));
        }
        if self.arms.is_empty() {
            return Err(self.invalid("arm", "is missing: add at least one [[arm]]"));
        }
        let mut names = BTreeSet::new();
        for a in &self.arms {
            if !path_safe(&a.name) {
                return Err(self.invalid(
                    format!("arm '{}' name", a.name),
                    "must be non-empty letters, digits, '-', '_' or '.' (it names run folders)",
                ));
            }
            if !names.insert(a.name.as_str()) {
                return Err(self.invalid(
                    format!("arm '{}'", a.name),
                    "appears twice: give each arm its own name",
                ));
            }
            if a.preset.trim().is_empty() {
                return Err(self.invalid(format!("arm '{}' preset", a.name), "is empty"));
            }
            for s in &a.set {
                let key = s.split_once('=').map_or(s.as_str(), |(k, _)| k).trim();
                if RESERVED_KEYS
                    .iter()
                    .any(|r| key == *r || key.starts_with(&format!("{r}.")))
                {
                    return Err(self.invalid(
                        format!("arm '{}' set", a.name),
                        format!(
                            "sets {key}, which the experiment sets for every run: change seeds, [budget] or [eval] instead"
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The validated budget.
    pub fn budget(&self) -> Result<Budget, ExperimentError> {
        let b = &self.budget;
        match (b.minutes, b.agent_steps) {
            (Some(m), None) => {
                if !(m.is_finite() && m > 0.0) {
                    return Err(self.invalid("budget.minutes", format!("is {m}, must be > 0")));
                }
                if b.timeout_minutes.is_some() {
                    return Err(self.invalid(
                        "budget.timeout_minutes",
                        "only goes with budget.agent_steps: remove it",
                    ));
                }
                Ok(Budget::Minutes(m))
            }
            (None, Some(steps)) => {
                if steps == 0 {
                    return Err(self.invalid("budget.agent_steps", "is 0, must be at least 1"));
                }
                let t = b.timeout_minutes.unwrap_or(0.0);
                if !(t.is_finite() && t >= 0.0) {
                    return Err(
                        self.invalid("budget.timeout_minutes", format!("is {t}, must be >= 0"))
                    );
                }
                Ok(Budget::AgentSteps {
                    steps,
                    timeout_minutes: t,
                })
            }
            _ => Err(self.invalid(
                "budget",
                "needs exactly one of minutes and agent_steps, e.g. `minutes = 20`",
            )),
        }
    }

    pub fn set_budget(&mut self, b: Budget) {
        self.budget = match b {
            Budget::Minutes(m) => BudgetSpec {
                minutes: Some(m),
                ..Default::default()
            },
            Budget::AgentSteps {
                steps,
                timeout_minutes,
            } => BudgetSpec {
                agent_steps: Some(steps),
                timeout_minutes: (timeout_minutes > 0.0).then_some(timeout_minutes),
                ..Default::default()
            },
        };
    }

    pub fn arm(&self, name: &str) -> Option<&ArmSpec> {
        self.arms.iter().find(|a| a.name == name)
    }

    pub fn to_toml(&self) -> Result<String, ExperimentError> {
        toml::to_string_pretty(self).map_err(|e| ExperimentError::Parse {
            origin: format!("experiment {}", self.name),
            problem: format!("cannot serialise: {e}"),
        })
    }

    /// What must agree between a directory's saved experiment and this one for their runs
    /// to be compared; seeds and the reference may differ.
    pub fn differences(&self, saved: &ExperimentSpec) -> Vec<&'static str> {
        let mut d = Vec::new();
        if self.name != saved.name {
            d.push("name");
        }
        if self.budget != saved.budget {
            d.push("budget");
        }
        if self.eval != saved.eval {
            d.push("eval");
        }
        if self.arms != saved.arms {
            d.push("arms");
        }
        d
    }
}

/// Checks that an arm's preset exists and its overrides (with `extra`, the keys the
/// experiment adds) resolve to a valid run configuration, and returns it. The error says
/// what to fix.
pub fn check_arm(
    arm: &ArmSpec,
    extra: &[String],
) -> Result<crate::config::RunConfig, ExperimentError> {
    let fail = |problem: String| ExperimentError::Arm {
        arm: arm.name.clone(),
        problem,
    };
    crate::config::preset_text(&arm.preset).map_err(|e| fail(format!("{e:#}")))?;
    let args = crate::config::ConfigArgs {
        preset: Some(arm.preset.clone()),
        config: None,
        set: arm.set.iter().chain(extra).cloned().collect(),
    };
    crate::config::RunConfig::load(&args, None).map_err(|e| fail(format!("{e:#}")))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A valid two-arm spec that the runner's and the report's tests adapt too.
    pub(crate) const TEST_SPEC: &str = r#"
name = "t"
seeds = [1, 2]
[budget]
minutes = 1.5
[eval]
episodes = 3
[[arm]]
name = "ddqn"
preset = "smoke"
set = ["learner.optimizer.lr=1e-3"]
[[arm]]
name = "random"
preset = "smoke"
policy = "random"
[reference]
source = "paper"
[[reference.row]]
arm = "random"
max_x_mean = 293.9
"#;

    fn err(text: &str) -> String {
        ExperimentSpec::parse(text, "x.toml")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn parses_defaults_and_round_trips() {
        let s = ExperimentSpec::parse(TEST_SPEC, "x.toml").unwrap();
        assert_eq!(s.eval.epsilon, 0.05);
        assert_eq!(s.curves.bins, 40);
        assert_eq!(s.arms[0].policy, ArmPolicy::Train);
        assert_eq!(s.arms[1].policy, ArmPolicy::Random);
        assert_eq!(s.budget().unwrap(), Budget::Minutes(1.5));
        let back = ExperimentSpec::parse(&s.to_toml().unwrap(), "back").unwrap();
        assert_eq!(back, s);
        assert!(s.differences(&back).is_empty());
    }

    #[test]
    fn unknown_keys_and_bad_values_are_named() {
        let e = err(&TEST_SPEC.replace("episodes = 3", "episodes = 3\nepisdoes = 4"));
        assert!(e.contains("x.toml") && e.contains("episdoes"), "{e}");
        let e = err(&TEST_SPEC.replace("policy = \"random\"", "policy = \"ppo\""));
        assert!(e.contains("ppo"), "{e}");
        let e = err(&TEST_SPEC.replace("minutes = 1.5", "minutes = 1.5\nagent_steps = 10"));
        assert!(e.contains("exactly one of minutes and agent_steps"), "{e}");
        let e = err(&TEST_SPEC.replace("minutes = 1.5", "minutes = 0"));
        assert!(e.contains("budget.minutes"), "{e}");
        let e = err(&TEST_SPEC.replace("minutes = 1.5", "agent_steps = 5\ntimeout_minutes = -1"));
        assert!(e.contains("budget.timeout_minutes"), "{e}");
        let e = err(&TEST_SPEC.replace("seeds = [1, 2]", "seeds = [1, 1]"));
        assert!(e.contains("seeds") && e.contains("repeats"), "{e}");
        let e = err(&TEST_SPEC.replace("seeds = [1, 2]", "seeds = []"));
        assert!(e.contains("seeds"), "{e}");
        let e = err(&TEST_SPEC.replace("episodes = 3", "episodes = 0"));
        assert!(e.contains("eval.episodes"), "{e}");
        let e = err(&TEST_SPEC.replace("episodes = 3", "episodes = 3\nepsilon = 2"));
        assert!(e.contains("eval.epsilon"), "{e}");
        let e = err(&TEST_SPEC.replace("name = \"ddqn\"", "name = \"random\""));
        assert!(e.contains("appears twice"), "{e}");
        let e = err(&TEST_SPEC.replace("name = \"ddqn\"", "name = \"a/b\""));
        assert!(e.contains("names run folders"), "{e}");
        let e = err(&TEST_SPEC.replace("learner.optimizer.lr=1e-3", "run.seed=4"));
        assert!(e.contains("run.seed") && e.contains("change seeds"), "{e}");
        let e = err(&TEST_SPEC.replace("learner.optimizer.lr=1e-3", "eval.baseline.kind=none"));
        assert!(e.contains("eval.baseline"), "{e}");
    }

    #[test]
    fn budget_replacement_and_differences() {
        let mut s = ExperimentSpec::parse(TEST_SPEC, "x.toml").unwrap();
        let saved = s.clone();
        s.set_budget(Budget::AgentSteps {
            steps: 100,
            timeout_minutes: 2.0,
        });
        assert_eq!(s.budget.minutes, None);
        assert_eq!(s.budget.timeout_minutes, Some(2.0));
        assert_eq!(s.differences(&saved), vec!["budget"]);
        s.seeds = vec![7];
        assert_eq!(s.differences(&saved), vec!["budget"]);
    }

    #[test]
    fn arm_check_names_unknown_presets_and_keys() {
        let mut a = ArmSpec {
            name: "x".into(),
            preset: "nope".into(),
            policy: ArmPolicy::Train,
            set: vec![],
        };
        let e = check_arm(&a, &[]).unwrap_err().to_string();
        assert!(
            e.contains("arm 'x'") && e.contains("unknown preset 'nope'"),
            "{e}"
        );
        a.preset = "smoke".into();
        check_arm(&a, &[]).unwrap();
        a.set = vec!["learner.optimizer.lrate=1".into()];
        let e = check_arm(&a, &[]).unwrap_err().to_string();
        assert!(e.contains("lrate"), "{e}");
    }
}
