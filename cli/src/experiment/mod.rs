//! `warpzone experiment`: named comparisons in the form of the source studies. An
//! experiment file (configs/experiments/, embedded) lists arms (a preset with overrides, or
//! the random policy on a preset's env), seeds, a training budget and one evaluation
//! protocol; `run` trains and evaluates every arm x seed on this machine, one after the
//! other, and `report` remakes the report from the folder without training.
//!
//! This module owns the experiment file ([`spec`]), the folder layout and run records
//! ([`results`]), the statistics ([`stats`]), the report ([`report`]) and the execution
//! ([`runner`]). Training and evaluation themselves are `warpzone train` and `warpzone
//! eval` child processes, so an experiment runs exactly the commands its report lists.

pub mod report;
pub mod results;
pub mod runner;
pub mod spec;
pub mod stats;

use clap::{Args, Subcommand};
use spec::{Budget, ExperimentSpec};
use std::path::{Path, PathBuf};

/// Experiments shipped in configs/experiments/, embedded so the binary runs them anywhere.
pub const EXPERIMENTS: &[(&str, &str)] = &[
    (
        "tiles-1-1",
        include_str!("../../../configs/experiments/tiles-1-1.toml"),
    ),
    (
        "ppo-tiles-1-1",
        include_str!("../../../configs/experiments/ppo-tiles-1-1.toml"),
    ),
    (
        "pixels-1-1",
        include_str!("../../../configs/experiments/pixels-1-1.toml"),
    ),
    (
        "seed-001",
        include_str!("../../../configs/experiments/seed-001.toml"),
    ),
    (
        "seed-002",
        include_str!("../../../configs/experiments/seed-002.toml"),
    ),
    (
        "neat-inputs",
        include_str!("../../../configs/experiments/neat-inputs.toml"),
    ),
    (
        "smoke",
        include_str!("../../../configs/experiments/smoke.toml"),
    ),
];

#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error(
        "'{name}' is neither an experiment file nor a shipped experiment: give a path to a .toml file or one of {known} (`warpzone experiment list`)"
    )]
    UnknownExperiment { name: String, known: String },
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
    #[error("{origin} is not a valid experiment (fix or remove the key named here): {problem}")]
    Parse { origin: String, problem: String },
    #[error("experiment {name}: {field} {problem}")]
    Invalid {
        name: String,
        field: String,
        problem: String,
    },
    #[error("arm '{arm}': {problem}")]
    Arm { arm: String, problem: String },
    #[error("the experiment cannot run: {problems} (`--dry-run` prints the plan anyway)")]
    ArmsInvalid { problems: String },
    #[error("--only names arm '{arm}', which the experiment does not have: use some of {known}")]
    UnknownArm { arm: String, known: String },
    #[error(
        "{dir} holds an experiment with other settings ({fields} differ), whose runs these would be mixed with: use --out with another folder, or delete {dir}"
    )]
    Mismatch { dir: PathBuf, fields: String },
    #[error(
        "{dir} holds no {file}: point at the folder an experiment ran in (default runs/experiments/<name>)"
    )]
    NotAnExperiment { dir: PathBuf, file: &'static str },
    #[error("ROM: {0}")]
    Rom(String),
    #[error("cannot start {what}: {source}")]
    Spawn {
        what: String,
        source: std::io::Error,
    },
    #[error("{what} failed ({status}); see {log}; its last line: {last}")]
    ChildFailed {
        what: String,
        status: String,
        log: PathBuf,
        last: String,
    },
    #[error(
        "{run}: training was stopped by a signal before its budget, so it is not evaluated and the experiment stops here; run the same `warpzone experiment run` again to train it again from scratch"
    )]
    Interrupted { run: String },
    #[error("{run}: training left no checkpoint in checkpoints/; see {log}")]
    NoCheckpoint { run: String, log: PathBuf },
    #[error("{path} does not parse: {problem}")]
    BadFile { path: PathBuf, problem: String },
    #[error("plot: {0}")]
    Plot(String),
    #[error(
        "{count} runs failed: {failed}; run the same command again to retry them (finished runs are kept)"
    )]
    RunsFailed { count: usize, failed: String },
}

#[derive(Args, Debug)]
pub struct ExperimentArgs {
    #[command(subcommand)]
    command: ExperimentCommand,
}

#[derive(Subcommand, Debug)]
enum ExperimentCommand {
    /// Train and evaluate every arm x seed (resuming what the folder holds), then report.
    Run(RunArgs),
    /// Remake report.md, report.json and the PNGs from an experiment folder.
    Report {
        /// The experiment's folder (default of `run`: runs/experiments/<name>).
        dir: PathBuf,
    },
    /// List the shipped experiments.
    List,
}

#[derive(Args, Debug)]
struct RunArgs {
    /// An experiment file, or the name of a shipped one (`warpzone experiment list`).
    experiment: String,
    /// Folder for the runs and the report (default: runs/experiments/<name>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Seeds instead of the file's, e.g. --seeds 1,2,3.
    #[arg(long, value_delimiter = ',')]
    seeds: Option<Vec<u64>>,
    /// Train each run for this many minutes instead of the file's budget.
    #[arg(long, conflicts_with = "agent_steps")]
    minutes: Option<f64>,
    /// Train each run for this many agent steps (all actors) instead of the file's budget.
    #[arg(long)]
    agent_steps: Option<u64>,
    /// Evaluation episodes per run instead of the file's.
    #[arg(long)]
    episodes: Option<usize>,
    /// Run only these arms now, e.g. --only random,ddqn-1-1 (the report shows all).
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    /// Print the plan and the commands; run nothing.
    #[arg(long)]
    dry_run: bool,
}

/// Reads an experiment from a file, or a shipped one by name.
pub fn resolve(name_or_path: &str) -> Result<ExperimentSpec, ExperimentError> {
    let path = Path::new(name_or_path);
    if path.is_file() {
        let text = std::fs::read_to_string(path).map_err(|source| ExperimentError::Read {
            path: path.to_owned(),
            source,
        })?;
        return ExperimentSpec::parse(&text, &path.display().to_string());
    }
    match EXPERIMENTS.iter().find(|(n, _)| *n == name_or_path) {
        Some((n, text)) => ExperimentSpec::parse(text, &format!("configs/experiments/{n}.toml")),
        None => Err(ExperimentError::UnknownExperiment {
            name: name_or_path.to_owned(),
            known: EXPERIMENTS
                .iter()
                .map(|(n, _)| *n)
                .collect::<Vec<_>>()
                .join(", "),
        }),
    }
}

/// Applies the command line's replacements to the file's settings.
fn with_overrides(
    mut spec: ExperimentSpec,
    a: &RunArgs,
) -> Result<ExperimentSpec, ExperimentError> {
    if let Some(s) = &a.seeds {
        spec.seeds = s.clone();
    }
    let timeout = spec.budget.timeout_minutes.unwrap_or(0.0);
    if let Some(m) = a.minutes {
        spec.set_budget(Budget::Minutes(m));
    }
    if let Some(n) = a.agent_steps {
        spec.set_budget(Budget::AgentSteps {
            steps: n,
            timeout_minutes: timeout,
        });
    }
    if let Some(k) = a.episodes {
        spec.eval.episodes = k;
    }
    spec.validate()?;
    Ok(spec)
}

/// Builds and writes the report of the experiment in `dir`; returns report.md's path.
pub fn write_report(dir: &Path, spec: &ExperimentSpec) -> Result<PathBuf, ExperimentError> {
    let runs = results::load(dir, spec)?;
    let mut r = report::build(spec, &runs)?;
    report::write_all(dir, &mut r)?;
    Ok(dir.join("report.md"))
}

fn list() {
    for (name, text) in EXPERIMENTS {
        match ExperimentSpec::parse(text, name) {
            Ok(s) => {
                let arms: Vec<&str> = s.arms.iter().map(|a| a.name.as_str()).collect();
                let budget = s.budget().map_or_else(|e| e.to_string(), |b| b.to_string());
                println!(
                    "{name}: {}\n    arms {}; seeds {:?}; {budget} per run; {} evaluation episodes",
                    s.description.trim(),
                    arms.join(", "),
                    s.seeds,
                    s.eval.episodes
                );
            }
            Err(e) => println!("{name}: {e}"),
        }
    }
}

/// `warpzone experiment ...`.
pub fn main(rom: Option<&Path>, a: &ExperimentArgs) -> anyhow::Result<()> {
    match &a.command {
        ExperimentCommand::List => list(),
        ExperimentCommand::Report { dir } => {
            let spec =
                results::read_spec(dir)?.ok_or_else(|| ExperimentError::NotAnExperiment {
                    dir: dir.clone(),
                    file: results::SPEC_FILE,
                })?;
            println!("{}", write_report(dir, &spec)?.display());
        }
        ExperimentCommand::Run(r) => {
            let spec = with_overrides(resolve(&r.experiment)?, r)?;
            let opts = runner::Options {
                out: r
                    .out
                    .clone()
                    .unwrap_or_else(|| Path::new("runs/experiments").join(&spec.name)),
                only: r.only.clone(),
                dry_run: r.dry_run,
                rom: rom.map(Path::to_owned),
            };
            runner::run(spec, &opts)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_experiments_parse_and_are_named_after_their_file() {
        for (name, text) in EXPERIMENTS {
            let s = ExperimentSpec::parse(text, name).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(s.name, *name);
            assert!(!s.description.trim().is_empty(), "{name}");
        }
        let s = resolve("seed-002").unwrap();
        assert!(s.reference.is_some());
        let e = resolve("seed-999").unwrap_err().to_string();
        assert!(e.contains("seed-999") && e.contains("seed-002"), "{e}");
    }

    #[test]
    fn command_line_replaces_seeds_budget_and_episodes() {
        use clap::Parser;
        #[derive(Parser)]
        struct P {
            #[command(flatten)]
            r: RunArgs,
        }
        let p = P::parse_from([
            "x",
            "smoke",
            "--seeds",
            "4,5",
            "--minutes",
            "0.5",
            "--episodes",
            "3",
        ]);
        let s = with_overrides(resolve("smoke").unwrap(), &p.r).unwrap();
        assert_eq!(s.seeds, vec![4, 5]);
        assert_eq!(s.budget().unwrap(), Budget::Minutes(0.5));
        assert_eq!(s.eval.episodes, 3);
        let p = P::parse_from(["x", "smoke", "--episodes", "0"]);
        let e = with_overrides(resolve("smoke").unwrap(), &p.r)
            .unwrap_err()
            .to_string();
        assert!(e.contains("eval.episodes"), "{e}");
        assert!(P::try_parse_from(["x", "smoke", "--minutes", "1", "--agent-steps", "5"]).is_err());
    }
}
