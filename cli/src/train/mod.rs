//! `warpzone train`: the main job on one machine. Starts a replay server, a learner, K actor
//! processes and an evaluator as child processes of this binary, talking real gRPC over
//! loopback; shows progress; on Ctrl-C, SIGTERM or the time limit stops them in order
//! (evaluator and actors, then the learner and the replay server, which checkpoint).
//!
//! This module owns the command line, the run directory and the resolved config written into
//! it, and the plan of which children run with which arguments; [`supervisor`] owns the
//! child processes, [`progress`] the progress lines, [`summary`] summary.json and
//! [`run_record`] run.json (build, command line, one entry per start).

mod progress;
mod run_record;
mod summary;
mod supervisor;

use crate::config::{ConfigArgs, RunConfig};
use crate::env_cmd::load_rom;
use anyhow::{Context, Result, bail};
use clap::Args;
use progress::Progress;
use std::path::{Path, PathBuf};
use summary::summarise;
use supervisor::{Addrs, Role, Supervisor};
use warpzone_learner::config::Algorithm;

#[derive(Args, Debug)]
pub struct TrainArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// Continue a run: its resolved config, learner checkpoint and replay checkpoint.
    #[arg(long, value_name = "RUN_DIR")]
    resume: Option<PathBuf>,
    /// Stop after this many minutes (default: the config's run.minutes; 0 runs until Ctrl-C).
    #[arg(long)]
    minutes: Option<f64>,
    /// Actor processes (default: the config's run.actors; 0 means one per core).
    #[arg(long)]
    actors: Option<usize>,
}

pub fn train(rom_arg: Option<&Path>, a: &TrainArgs) -> Result<()> {
    let (cfg, run_dir) = resolve_run(a)?;
    let rom = verify_rom(rom_arg)?;
    let plan = plan_processes(cfg, run_dir, a.resume.is_some())?;
    run_record::RunRecord::append(
        &plan.run_dir,
        run_record::Start::now(a.config.preset.as_deref(), a.resume.is_some()),
    )?;
    eprintln!(
        "warpzone train: run directory {} ({} actors, stage {}, device {})",
        plan.run_dir.display(),
        plan.actors,
        plan.cfg.env.stage,
        plan.cfg.learner.device
    );

    // Handlers first: a Ctrl-C during start-up then stops the children started so far.
    let stop = supervisor::stop_on_signals()?;
    let mut sup = Supervisor::start(&plan, &rom, stop.flag())?;
    let replay = if plan.uses_replay() {
        format!("replay server {}, ", sup.addrs.replay)
    } else if plan.neat() {
        "no replay server (neat: the learner leases genomes), ".to_owned()
    } else {
        "no replay server (ppo), ".to_owned()
    };
    eprintln!(
        "{replay}learner {}; logs in {}",
        sup.addrs.learner,
        plan.logs.display()
    );
    let mut progress = Progress::new(&plan, &sup.addrs)?;
    let failed = sup.watch(stop.flag(), &mut progress, &plan, &rom);
    progress.end_line();

    eprintln!("stopping: evaluator and actors, then learner and replay server (they checkpoint)");
    let summary = sup.stop(|| {
        // With the actors stopped and flushed, replay and the learner hold the run's totals.
        let s = summarise(
            &mut progress,
            failed.is_some(),
            supervisor::stopped(stop.flag()),
        );
        s.print_replay();
        s
    });
    summary.write(&plan.run_dir);
    // The weights to export are chosen once nothing else needs the cores; a run stopped
    // by hand is left for `warpzone select`, so Ctrl-C means stop now.
    if failed.is_none() && plan.uses_evaluator() && plan.cfg.eval.selection.candidates > 0 {
        if supervisor::stopped(stop.flag()) {
            eprintln!(
                "selection skipped (stopped by a signal): run `warpzone select --run {}` to export eval/selected.safetensors",
                plan.run_dir.display()
            );
        } else {
            let rom = load_rom(Some(&rom))?;
            crate::select_cmd::select_run(&plan.run_dir, &plan.cfg.eval, &rom, stop.flag())?;
        }
    }
    eprintln!(
        "run directory {}: config.toml, run.json, logs/, checkpoints/, tensorboard/, eval/; continue with `warpzone train --resume {}`",
        plan.run_dir.display(),
        plan.run_dir.display()
    );
    if plan.neat() {
        eprintln!(
            "the best genome: {0}/neat/best-genome.json (and .png, .svg); play it with `warpzone eval --config {0}/config.toml --checkpoint {0}/neat/best-genome.json`",
            plan.run_dir.display()
        );
    }
    match failed {
        Some(f) => bail!("a component stopped unexpectedly: {f}"),
        None => Ok(()),
    }
}

/// The run's config and directory: a resumed run's own config.toml, or a fresh directory
/// under `run.dir`; then the command line's `--minutes` and `--actors`.
fn resolve_run(a: &TrainArgs) -> Result<(RunConfig, PathBuf)> {
    let (mut cfg, run_dir) = match &a.resume {
        Some(dir) => {
            run_record::check_resume_flags(
                dir,
                a.config.preset.as_deref(),
                a.config.config.as_deref(),
                &a.config.set,
            )?;
            let path = dir.join("config.toml");
            let c = RunConfig::read(&path).with_context(|| {
                format!(
                    "cannot resume {}: no readable config.toml there",
                    dir.display()
                )
            })?;
            (c, dir.clone())
        }
        None => {
            let c = RunConfig::load(&a.config, Some("ddqn-1-1"))?;
            let dir = claim_run_dir(&c.run.dir, c.run.name.as_deref(), &a.config)?;
            (c, dir)
        }
    };
    if let Some(m) = a.minutes {
        cfg.run.minutes = m;
    }
    if let Some(k) = a.actors {
        cfg.run.actors = k;
    }
    Ok((cfg, run_dir))
}

/// The ROM is checked here, once, with the clear errors of `doctor`; the children get its
/// canonical path.
fn verify_rom(rom_arg: Option<&Path>) -> Result<PathBuf> {
    let verified = warpzone_common::rom::locate(rom_arg)?;
    load_rom(Some(&verified.path))?;
    Ok(std::fs::canonicalize(&verified.path)?)
}

/// A run ready to start: its resolved config, saved as config.toml in the run directory, and
/// the command line of each child ([`Plan::command`]).
struct Plan {
    cfg: RunConfig,
    run_dir: PathBuf,
    logs: PathBuf,
    /// config.toml's path, as every child's `--config`.
    config: String,
    /// One per actor: the actors write them, the evaluator's curves and the progress lines
    /// read them.
    episode_logs: Vec<PathBuf>,
    actors: usize,
    resuming: bool,
}

/// Splits the machine between actors and learner, makes the run directory and points every
/// component's checkpoints, logs and curves into it; writes the resolved config.toml.
fn plan_processes(mut cfg: RunConfig, run_dir: PathBuf, resuming: bool) -> Result<Plan> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let gpu = cfg.learner.device.starts_with("cuda")
        || (cfg.learner.device == "auto" && warpzone_learner::torch_info().cuda_available);
    let (actors, learner_threads) = if cfg.learner.algorithm == Algorithm::Neat {
        // The coordinator only hands out genomes: every core plays.
        let actors = if cfg.run.actors == 0 {
            cores
        } else {
            cfg.run.actors
        };
        (actors, 1)
    } else {
        split_cores(cores, cfg.run.actors, gpu)
    };
    if cfg.learner.threads.is_none() {
        cfg.learner.threads = Some(learner_threads);
    }
    for d in [
        "logs",
        "checkpoints",
        "tensorboard",
        "replay",
        "eval",
        "neat",
    ] {
        std::fs::create_dir_all(run_dir.join(d))
            .with_context(|| format!("cannot create {}", run_dir.join(d).display()))?;
    }
    let logs = run_dir.join("logs");
    let episode_logs: Vec<PathBuf> = (0..actors)
        .map(|i| logs.join(format!("episodes-actor-{i}.jsonl")))
        .collect();
    cfg.replay.checkpoint.dir = Some(run_dir.join("replay"));
    cfg.replay.checkpoint.restore = true;
    cfg.learner.checkpoint.dir = Some(run_dir.join("checkpoints"));
    cfg.learner.checkpoint.resume = resuming;
    // The evaluator keeps the best version it scored, weights and report, in eval/: the
    // learner would only know a rolling mean of recent evaluation episodes and would save
    // the weights it holds when they arrive, which are newer than the ones evaluated.
    cfg.learner.checkpoint.keep_best = !cfg.run.evaluator;
    // A TensorBoard run of its own: its tags (losses/, perf/) would otherwise share series
    // with train's, at other moments.
    cfg.learner.metrics.log_dir = Some(run_dir.join("tensorboard").join("learner"));
    cfg.learner.neat.out_dir = Some(run_dir.join("neat"));
    cfg.eval.curves.episodes = episode_logs.clone();
    cfg.eval.curves.tensorboard_dir = Some(run_dir.join("tensorboard"));
    cfg.eval.report_to_learner = true;
    cfg.actor.actors = actors;
    cfg.resolve()?;
    let config_path = run_dir.join("config.toml");
    cfg.save(&config_path)?;
    Ok(Plan {
        cfg,
        config: config_path.display().to_string(),
        run_dir,
        logs,
        episode_logs,
        actors,
        resuming,
    })
}

impl Plan {
    /// The DQN family learns from a replay server; PPO's actors stream to the learner and
    /// NEAT's lease genomes from it.
    fn uses_replay(&self) -> bool {
        self.cfg.learner.algorithm == Algorithm::Dqn
    }

    fn neat(&self) -> bool {
        self.cfg.learner.algorithm == Algorithm::Neat
    }

    /// The continuous evaluator follows published weights, which a NEAT run has none of.
    fn uses_evaluator(&self) -> bool {
        self.cfg.run.evaluator && !self.neat()
    }

    /// Actors that exit cleanly are done, not failed: under an agent-step budget, or once
    /// a NEAT learner's generation budget is spent.
    fn has_budget(&self) -> bool {
        self.cfg.run.max_agent_steps.is_some()
            || (self.neat() && self.cfg.learner.neat.generations.is_some())
    }

    /// The `warpzone` arguments of `role`, given the servers started before it.
    fn command(&self, role: Role, addrs: &Addrs) -> Vec<String> {
        let mut args = self.role_command(role, addrs);
        if !self.uses_replay()
            && let Some(i) = args.iter().position(|a| a == "--replay-addr")
        {
            args.drain(i..i + 2);
        }
        args
    }

    fn role_command(&self, role: Role, addrs: &Addrs) -> Vec<String> {
        let c = self.config.as_str();
        match role {
            Role::Replay => ["replay-server", "--config", c, "--listen", "127.0.0.1:0"]
                .map(String::from)
                .to_vec(),
            Role::Learner => {
                let mut args: Vec<String> = [
                    "learner",
                    "--config",
                    c,
                    "--listen",
                    "127.0.0.1:0",
                    "--replay-addr",
                    &format!("http://{}", addrs.replay),
                    "--metrics-listen",
                    &addrs.metrics,
                ]
                .map(String::from)
                .to_vec();
                if self.resuming {
                    args.push("--resume".into());
                }
                args
            }
            Role::Actor(i) => vec![
                "actor".to_owned(),
                "--config".into(),
                c.to_owned(),
                "--replay-addr".into(),
                format!("http://{}", addrs.replay),
                "--learner-addr".into(),
                format!("http://{}", addrs.learner),
                "--index".into(),
                i.to_string(),
                "--actors".into(),
                self.actors.to_string(),
                "--episodes-log".into(),
                self.episode_logs[i].display().to_string(),
            ],
            Role::Evaluator => vec![
                "eval".to_owned(),
                "--config".into(),
                c.to_owned(),
                "--from".into(),
                format!("http://{}", addrs.learner),
                "--continuous".into(),
                "5".into(),
                "--out".into(),
                self.run_dir.join("eval").display().to_string(),
            ],
        }
    }
}

/// Actor processes and learner threads for `cores` cores. The learner and the actors share
/// the machine: with a CPU learner, half the cores each (libtorch on every core would
/// starve the actors, and the replay ratio makes each wait for the other); with a GPU
/// learner, two cores for it and the replay server, the rest act.
fn split_cores(cores: usize, actors: usize, gpu: bool) -> (usize, i32) {
    let cores = cores.max(1);
    let auto = if gpu {
        cores.saturating_sub(2).max(1)
    } else {
        (cores / 2).max(1)
    };
    let actors = if actors == 0 { auto } else { actors };
    let learner = if gpu {
        2
    } else {
        cores.saturating_sub(actors).max(1)
    };
    (actors, learner as i32)
}

/// The new run's directory under `runs`, claimed by creating its `config.toml` (atomically,
/// so two runs started at once never share one): the given name, refused when a run is
/// already there, or the preset and the start second, with `-2`, `-3`, ... when taken.
fn claim_run_dir(runs: &Path, name: Option<&str>, args: &ConfigArgs) -> Result<PathBuf> {
    let claim = |dir: &Path| -> Result<bool> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(dir.join("config.toml"))
        {
            Ok(_) => Ok(true),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Ok(false),
            Err(e) => Err(e).with_context(|| format!("cannot create {}", dir.display())),
        }
    };
    if let Some(name) = name {
        let dir = runs.join(name);
        if !claim(&dir)? {
            bail!(
                "{} already holds a run: continue it with --resume {}, or set another run.name",
                dir.display(),
                dir.display()
            );
        }
        return Ok(dir);
    }
    let base = run_name(args);
    for n in 1..=1000 {
        let dir = if n == 1 {
            runs.join(&base)
        } else {
            runs.join(format!("{base}-{n}"))
        };
        if claim(&dir)? {
            return Ok(dir);
        }
    }
    bail!(
        "1000 runs named {base} already exist under {}; set run.name",
        runs.display()
    )
}

fn run_name(args: &ConfigArgs) -> String {
    let base = args
        .preset
        .clone()
        .or_else(|| {
            args.config
                .as_ref()
                .and_then(|p| p.file_stem())
                .map(|s| s.to_string_lossy().into_owned())
        })
        .unwrap_or_else(|| "ddqn-1-1".to_owned());
    let secs = warpzone_common::time::unix_ms() / 1000;
    format!("{base}-{secs}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_started_together_get_their_own_directories() {
        let runs = tempfile::tempdir().unwrap();
        let args = ConfigArgs {
            preset: Some("smoke".into()),
            ..ConfigArgs::default()
        };
        // Started in the same second: the second gets a suffix, not the first's folder.
        let a = claim_run_dir(runs.path(), None, &args).unwrap();
        let b = claim_run_dir(runs.path(), None, &args).unwrap();
        assert_ne!(a, b);
        // A named run that is already there is refused, naming --resume.
        let c = claim_run_dir(runs.path(), Some("mine"), &args).unwrap();
        let e = claim_run_dir(runs.path(), Some("mine"), &args).unwrap_err();
        assert!(e.to_string().contains("--resume"), "{e}");
        // A folder made beforehand without a run in it (an experiment's log folder) is used.
        let pre = runs.path().join("pre");
        std::fs::create_dir_all(&pre).unwrap();
        std::fs::write(pre.join("train.log"), "").unwrap();
        assert_eq!(claim_run_dir(runs.path(), Some("pre"), &args).unwrap(), pre);
        assert!(c.join("config.toml").exists());
    }
}
