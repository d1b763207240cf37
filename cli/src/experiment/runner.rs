//! Executing an experiment: the plan (arm x seed, in seed order so that an interrupted
//! experiment already compares every arm on the first seeds), resuming, and the child
//! processes: `warpzone train` then `warpzone eval` of the best checkpoint per trained run,
//! `warpzone eval --policy random` per random run. Children are this same binary, with
//! their output in the run folder's train.log / eval.log.
//!
//! Resuming: a run whose evaluation report exists is skipped; a run whose training
//! finished (its record says so and a checkpoint is there) is only evaluated; any other
//! run folder is an interrupted training and is removed and trained again from scratch,
//! because a minute budget cannot be topped up exactly.

use super::ExperimentError;
use super::report::command_line;
use super::results::{self, Machine, RunRecord, StepRecord};
use super::spec::{ArmPolicy, ArmSpec, Budget, ExperimentSpec, check_arm};
use super::stats;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

/// How `warpzone experiment run` was asked to run.
#[derive(Debug, Clone)]
pub struct Options {
    pub out: PathBuf,
    /// Arms to run now (all when empty); the others keep what the folder holds.
    pub only: Vec<String>,
    pub dry_run: bool,
    pub rom: Option<PathBuf>,
}

/// What a run still needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Status {
    Done,
    EvalOnly,
    Fresh,
    /// A run folder without finished training: removed and trained again.
    Stale,
}

#[derive(Debug, Clone)]
struct Planned {
    arm: ArmSpec,
    seed: u64,
    dir: PathBuf,
    status: Status,
}

fn exe() -> Result<PathBuf, ExperimentError> {
    crate::self_exe::warpzone_exe().map_err(|source| ExperimentError::Spawn {
        what: "the warpzone binary (current_exe)".into(),
        source,
    })
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// Keys the experiment sets on a run, as `--set` arguments. `run.seed` derives every
/// component's seed, the evaluation's included, so both kinds of arm evaluate alike.
fn run_keys(arm: &ArmSpec, seed: u64, budget: Budget) -> Vec<String> {
    let mut v = vec![format!("run.seed={seed}")];
    if let (ArmPolicy::Train, Budget::AgentSteps { steps, .. }) = (arm.policy, budget) {
        v.push(format!("run.max_agent_steps={steps}"));
    }
    v
}

fn train_command(exe: &Path, p: &Planned, runs: &Path, budget: Budget) -> Vec<String> {
    let mut v = vec![
        s(exe),
        "train".into(),
        "--preset".into(),
        p.arm.preset.clone(),
    ];
    let name = results::run_name(&p.arm.name, p.seed);
    let ours = [format!("run.dir={}", s(runs)), format!("run.name={name}")];
    // The arm's overrides first, the experiment's after: later wins.
    for k in p.arm.set.iter().chain(&ours).cloned() {
        v.extend(["--set".into(), k]);
    }
    for k in run_keys(&p.arm, p.seed, budget) {
        v.extend(["--set".into(), k]);
    }
    let minutes = match budget {
        Budget::Minutes(m) => m,
        Budget::AgentSteps {
            timeout_minutes, ..
        } => timeout_minutes,
    };
    v.extend(["--minutes".into(), minutes.to_string()]);
    v
}

fn eval_command(
    exe: &Path,
    p: &Planned,
    spec: &ExperimentSpec,
    checkpoint: Option<&Path>,
) -> Vec<String> {
    let mut v = vec![s(exe), "eval".into()];
    match checkpoint {
        Some(ck) => {
            v.extend([
                "--config".into(),
                s(&p.dir.join("config.toml")),
                "--checkpoint".into(),
                s(ck),
            ]);
        }
        None => {
            v.extend(["--preset".into(), p.arm.preset.clone()]);
            for k in p
                .arm
                .set
                .iter()
                .cloned()
                .chain(run_keys(&p.arm, p.seed, Budget::Minutes(1.0)))
            {
                v.extend(["--set".into(), k]);
            }
            v.extend(["--policy".into(), "random".into()]);
        }
    }
    // The experiment compares arms itself; eval's own random baseline would double the work.
    v.extend([
        "--set".into(),
        "eval.baseline.kind=none".into(),
        "--episodes".into(),
        spec.eval.episodes.to_string(),
        "--epsilon".into(),
        spec.eval.epsilon.to_string(),
        "--out".into(),
        s(&p.dir.join(results::EVAL_DIR)),
    ]);
    v
}

/// The checkpoint to evaluate: a NEAT run's `neat/best-genome.json` (noted when no
/// selection chose it), else the weights the continuous evaluator scored best
/// (`eval/best.safetensors`), else the learner's `best.safetensors` (runs without an
/// evaluator), else the newest `ckpt-*` (their names carry the zero-padded update count),
/// with a note saying why.
pub fn pick_checkpoint(run: &Path) -> Option<(PathBuf, Option<String>)> {
    // A NEAT run's best genome is its only policy.
    let neat = run.join("neat");
    let genome = neat.join(warpzone_learner::neat::recorder::BEST_FILE);
    if genome.is_file() {
        let selected = neat
            .join(warpzone_learner::neat::recorder::SELECTION_FILE)
            .is_file();
        let note = (!selected).then(|| {
            "no neat/selection.json: the genome of the fittest single training game (a run \
             scored without noise, or stopped before its last generation)"
                .to_owned()
        });
        return Some((genome, note));
    }
    let eval = run.join("eval");
    let selected = eval.join(warpzone_actor::eval::select::SELECTED_FILE);
    if selected.is_file() {
        return Some((selected, None));
    }
    let evaluated = eval.join("best.safetensors");
    if evaluated.is_file() {
        return Some((evaluated, None));
    }
    let dir = run.join("checkpoints");
    let best = dir.join("best.safetensors");
    if best.is_file() {
        return Some((
            best,
            Some("no eval/best.safetensors: the learner's best checkpoint".into()),
        ));
    }
    let mut ckpts: Vec<PathBuf> = std::fs::read_dir(&dir)
        .into_iter()
        .flatten()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "safetensors"))
        .collect();
    ckpts.sort();
    ckpts.pop().map(|p| {
        (
            p,
            Some("no best.safetensors: the continuous evaluator had not reported; the newest checkpoint".into()),
        )
    })
}

fn status(run: &Path, arm: &ArmSpec) -> Result<Status, ExperimentError> {
    if results::eval_report_path(run).is_file() {
        return Ok(Status::Done);
    }
    if !run.exists() {
        return Ok(Status::Fresh);
    }
    if arm.policy == ArmPolicy::Random {
        // Nothing to keep from an evaluation that did not finish.
        return Ok(Status::Fresh);
    }
    let trained = results::read_record(run)
        .ok()
        .flatten()
        .is_some_and(|r| r.train.is_some());
    Ok(if trained && pick_checkpoint(run).is_some() {
        Status::EvalOnly
    } else {
        Status::Stale
    })
}

fn plan(
    spec: &ExperimentSpec,
    dir: &Path,
    only: &[String],
) -> Result<Vec<Planned>, ExperimentError> {
    for o in only {
        if spec.arm(o).is_none() {
            let known: Vec<&str> = spec.arms.iter().map(|a| a.name.as_str()).collect();
            return Err(ExperimentError::UnknownArm {
                arm: o.clone(),
                known: known.join(", "),
            });
        }
    }
    let mut out = Vec::new();
    for &seed in &spec.seeds {
        for arm in &spec.arms {
            if !only.is_empty() && !only.contains(&arm.name) {
                continue;
            }
            let run = results::run_dir(dir, &arm.name, seed);
            out.push(Planned {
                arm: arm.clone(),
                seed,
                status: status(&run, arm)?,
                dir: run,
            });
        }
    }
    Ok(out)
}

/// Problems of each arm that would make its runs fail, checked before anything starts.
fn arm_problems(spec: &ExperimentSpec, budget: Budget, only: &[String]) -> Vec<String> {
    spec.arms
        .iter()
        .filter(|a| only.is_empty() || only.contains(&a.name))
        .filter_map(|a| {
            let mut extra = run_keys(a, spec.seeds[0], budget);
            if a.policy == ArmPolicy::Random {
                extra.push("eval.baseline.kind=none".into());
            }
            check_arm(a, &extra).err().map(|e| e.to_string())
        })
        .collect()
}

/// This machine and checkout, recorded with each run.
pub fn machine() -> Machine {
    let cpu_model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_owned())
        })
        .unwrap_or_else(|| "unknown cpu".into());
    // The checkout the binary was built from; absent when it runs elsewhere (a container).
    let ws = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let git = |args: &[&str]| -> Option<String> {
        let o = Command::new("git")
            .arg("-C")
            .arg(&ws)
            .args(args)
            .stdin(Stdio::null())
            .stderr(Stdio::null())
            .output()
            .ok()?;
        o.status
            .success()
            .then(|| String::from_utf8_lossy(&o.stdout).trim().to_owned())
    };
    let git_commit = git(&["rev-parse", "HEAD"]).filter(|c| !c.is_empty());
    let git_dirty = git_commit
        .as_ref()
        .and_then(|_| git(&["status", "--porcelain", "--untracked-files=no"]))
        .map(|o| !o.is_empty());
    Machine {
        nproc: std::thread::available_parallelism().map_or(1, |n| n.get()),
        cpu_model,
        git_commit,
        git_dirty,
    }
}

fn last_line(log: &Path) -> String {
    std::fs::read_to_string(log)
        .ok()
        .and_then(|t| {
            t.lines()
                .rev()
                .find(|l| !l.trim().is_empty())
                .map(str::to_owned)
        })
        .unwrap_or_default()
}

/// Runs `argv` (argv[0] is this binary) with stdout and stderr appended to `log`; returns
/// the seconds it took.
fn child(
    what: &str,
    argv: &[String],
    log: &Path,
    rom: Option<&Path>,
) -> Result<f64, ExperimentError> {
    let file = std::fs::File::create(log).map_err(|source| ExperimentError::Write {
        path: log.to_owned(),
        source,
    })?;
    let spawn_err = |source| ExperimentError::Spawn {
        what: what.to_owned(),
        source,
    };
    let mut cmd = Command::new(&argv[0]);
    cmd.args(&argv[1..])
        .stdin(Stdio::null())
        .stdout(file.try_clone().map_err(spawn_err)?)
        .stderr(file);
    if let Some(r) = rom {
        cmd.env("WARPZONE_ROM", r);
    }
    let t0 = Instant::now();
    let status = cmd.status().map_err(spawn_err)?;
    if !status.success() {
        return Err(ExperimentError::ChildFailed {
            what: what.to_owned(),
            status: status.to_string(),
            log: log.to_owned(),
            last: last_line(log),
        });
    }
    Ok(t0.elapsed().as_secs_f64())
}

fn clock(secs: f64) -> String {
    let s = secs.max(0.0).round() as u64;
    if s >= 3600 {
        format!("{}h{:02}m{:02}s", s / 3600, s / 60 % 60, s % 60)
    } else {
        format!("{}m{:02}s", s / 60, s % 60)
    }
}

fn rel(dir: &Path, p: &Path) -> String {
    p.strip_prefix(dir).map_or_else(|_| s(p), s)
}

/// Trains (unless done) and evaluates one run; returns its one-line result.
fn execute(
    p: &Planned,
    spec: &ExperimentSpec,
    dir: &Path,
    opts: &Options,
    tag: &str,
) -> Result<String, ExperimentError> {
    let budget = spec.budget()?;
    let exe = exe()?;
    let rom = opts.rom.as_deref();
    let t0 = Instant::now();
    let mut record = RunRecord {
        arm: p.arm.name.clone(),
        seed: p.seed,
        budget: budget.to_string(),
        train: None,
        eval: None,
        checkpoint: None,
        checkpoint_note: None,
        machine: machine(),
    };
    let mut checkpoint = None;
    if p.arm.policy == ArmPolicy::Train {
        if p.status == Status::EvalOnly {
            record = results::read_record(&p.dir)?.unwrap_or(record);
        } else {
            if p.status == Status::Stale {
                println!(
                    "{tag}: removing {}: it holds an unfinished training; training again from scratch",
                    rel(dir, &p.dir)
                );
                std::fs::remove_dir_all(&p.dir).map_err(|source| ExperimentError::Write {
                    path: p.dir.clone(),
                    source,
                })?;
            }
            mkdir(&p.dir)?;
            let log = p.dir.join("train.log");
            println!("{tag}: training for {budget} (log {})", rel(dir, &log));
            let argv = train_command(&exe, p, &results::runs_dir(dir), budget);
            let elapsed = child("warpzone train", &argv, &log, rom)?;
            // Stopped early, it holds neither its budget's training nor the final
            // selection; without a record the next invocation trains it again.
            if results::train_ended(&p.dir)?.as_deref() == Some(crate::run_files::ENDED_BY_SIGNAL) {
                return Err(ExperimentError::Interrupted {
                    run: rel(dir, &p.dir),
                });
            }
            record.train = Some(StepRecord {
                command: argv,
                elapsed_s: elapsed,
            });
            results::write_record(&p.dir, &record)?;
        }
        let (ck, note) = pick_checkpoint(&p.dir).ok_or_else(|| ExperimentError::NoCheckpoint {
            run: rel(dir, &p.dir),
            log: p.dir.join("train.log"),
        })?;
        record.checkpoint = Some(rel(&p.dir, &ck));
        record.checkpoint_note = note;
        println!(
            "{tag}: evaluating {} ({} episodes)",
            rel(&p.dir, &ck),
            spec.eval.episodes
        );
        checkpoint = Some(ck);
    } else {
        mkdir(&p.dir)?;
        println!(
            "{tag}: evaluating the random policy ({} episodes)",
            spec.eval.episodes
        );
    }
    let argv = eval_command(&exe, p, spec, checkpoint.as_deref());
    let elapsed = child("warpzone eval", &argv, &p.dir.join("eval.log"), rom)?;
    record.eval = Some(StepRecord {
        command: argv,
        elapsed_s: elapsed,
    });
    results::write_record(&p.dir, &record)?;
    let e = results::read_eval(&results::eval_report_path(&p.dir))?;
    let sm = stats::summarise(&e.per_episode);
    Ok(format!(
        "done in {}: max x {:.0} ± {:.0}, flags {}/{} ({:.1}%)",
        clock(t0.elapsed().as_secs_f64()),
        sm.max_x.mean,
        sm.max_x.std,
        sm.flags,
        sm.episodes,
        100.0 * sm.flag_rate
    ))
}

fn mkdir(d: &Path) -> Result<(), ExperimentError> {
    std::fs::create_dir_all(d).map_err(|source| ExperimentError::Write {
        path: d.to_owned(),
        source,
    })
}

/// The policy file a finished training run of `p` will be evaluated from, the one
/// [`pick_checkpoint`] finds first: a NEAT run's best genome, else the final selection's
/// export, or the best screened version when the arm turns the selection off.
fn planned_policy(p: &Planned, budget: Budget) -> PathBuf {
    use warpzone_learner::config::Algorithm;
    match check_arm(&p.arm, &run_keys(&p.arm, p.seed, budget)) {
        Ok(cfg) if cfg.learner.algorithm == Algorithm::Neat => p
            .dir
            .join("neat")
            .join(warpzone_learner::neat::recorder::BEST_FILE),
        Ok(cfg) if cfg.eval.selection.candidates == 0 => p.dir.join("eval/best.safetensors"),
        _ => p
            .dir
            .join("eval")
            .join(warpzone_actor::eval::select::SELECTED_FILE),
    }
}

fn print_plan(plan: &[Planned], spec: &ExperimentSpec, dir: &Path) -> Result<(), ExperimentError> {
    let exe = exe()?;
    let budget = spec.budget()?;
    for (i, p) in plan.iter().enumerate() {
        let what = match (p.status, p.arm.policy) {
            (Status::Done, _) => "skip: evaluated already",
            (Status::EvalOnly, _) => "evaluate (training finished)",
            (Status::Stale, _) => "remove the unfinished run, train, evaluate",
            (Status::Fresh, ArmPolicy::Train) => "train, evaluate",
            (Status::Fresh, ArmPolicy::Random) => "evaluate the random policy",
        };
        println!(
            "[{}/{}] {} seed {}: {what}",
            i + 1,
            plan.len(),
            p.arm.name,
            p.seed
        );
        if p.status == Status::Done {
            continue;
        }
        let ck = planned_policy(p, budget);
        if p.arm.policy == ArmPolicy::Train {
            if p.status != Status::EvalOnly {
                let argv = train_command(&exe, p, &results::runs_dir(dir), budget);
                println!("    {}", command_line(&argv));
            }
            let argv = eval_command(&exe, p, spec, Some(&ck));
            println!("    {}", command_line(&argv));
        } else {
            println!("    {}", command_line(&eval_command(&exe, p, spec, None)));
        }
    }
    Ok(())
}

/// Runs what `spec` still needs in `opts.out`, then writes the report.
pub fn run(mut spec: ExperimentSpec, opts: &Options) -> Result<(), ExperimentError> {
    let dir = std::path::absolute(&opts.out).map_err(|source| ExperimentError::Write {
        path: opts.out.clone(),
        source,
    })?;
    let budget = spec.budget()?;
    // The folder's experiment covers the seeds of every invocation.
    let mut saved = spec.clone();
    if let Some(old) = results::read_spec(&dir)? {
        let diff = spec.differences(&old);
        if !diff.is_empty() {
            return Err(ExperimentError::Mismatch {
                dir: dir.clone(),
                fields: diff.join(", "),
            });
        }
        saved.seeds = old.seeds.clone();
        for s in &spec.seeds {
            if !saved.seeds.contains(s) {
                saved.seeds.push(*s);
            }
        }
    }
    let problems = arm_problems(&spec, budget, &opts.only);
    let plan = plan(&spec, &dir, &opts.only)?;
    let arms: Vec<&str> = spec.arms.iter().map(|a| a.name.as_str()).collect();
    println!(
        "experiment {}: {} arms ({}), seeds {:?}, {budget} per run, {} evaluation episodes at epsilon {}; folder {}",
        spec.name,
        spec.arms.len(),
        arms.join(", "),
        spec.seeds,
        spec.eval.episodes,
        spec.eval.epsilon,
        dir.display()
    );
    if opts.dry_run {
        for p in &problems {
            println!("warning: {p}");
        }
        return print_plan(&plan, &spec, &dir);
    }
    if !problems.is_empty() {
        return Err(ExperimentError::ArmsInvalid {
            problems: problems.join("; "),
        });
    }
    warpzone_common::rom::locate(opts.rom.as_deref())
        .map_err(|e| ExperimentError::Rom(e.to_string()))?;
    mkdir(&dir)?;
    results::write(&dir.join(results::SPEC_FILE), saved.to_toml()?.as_bytes())?;
    spec = saved;
    let t0 = Instant::now();
    let mut failed = Vec::new();
    for (i, p) in plan.iter().enumerate() {
        let tag = format!("[{}/{}] {} seed {}", i + 1, plan.len(), p.arm.name, p.seed);
        if p.status == Status::Done {
            println!(
                "{tag}: skipped, evaluated already ({})",
                rel(&dir, &results::eval_report_path(&p.dir))
            );
            continue;
        }
        match execute(p, &spec, &dir, opts, &tag) {
            Ok(line) => println!("{tag}: {line}"),
            Err(e @ ExperimentError::Interrupted { .. }) => {
                // A signal to a child is meant for the experiment: stop, report what is done.
                println!("{tag}: stopped: {e}");
                failed.push(format!("{} seed {}: {e}", p.arm.name, p.seed));
                break;
            }
            Err(e) => {
                println!("{tag}: failed: {e}");
                failed.push(format!("{} seed {}: {e}", p.arm.name, p.seed));
            }
        }
    }
    let written = super::write_report(&dir, &spec)?;
    println!(
        "experiment {} finished in {}: {}",
        spec.name,
        clock(t0.elapsed().as_secs_f64()),
        written.display()
    );
    if failed.is_empty() {
        Ok(())
    } else {
        Err(ExperimentError::RunsFailed {
            count: failed.len(),
            failed: failed.join("; "),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> ExperimentSpec {
        let text = crate::experiment::spec::tests::TEST_SPEC
            .replace("minutes = 1.5", "agent_steps = 500\ntimeout_minutes = 3")
            .replace("episodes = 3", "episodes = 2");
        ExperimentSpec::parse(&text, "t").unwrap()
    }

    #[test]
    fn commands_carry_the_budget_seed_and_protocol() {
        let sp = spec();
        let tmp = tempfile::tempdir().unwrap();
        let plan = plan(&sp, tmp.path(), &[]).unwrap();
        let order: Vec<(String, u64)> = plan.iter().map(|p| (p.arm.name.clone(), p.seed)).collect();
        assert_eq!(
            order,
            [
                ("ddqn".into(), 1),
                ("random".into(), 1),
                ("ddqn".into(), 2),
                ("random".into(), 2)
            ],
            "seed-major order"
        );
        let exe = Path::new("/bin/warpzone");
        let t = command_line(&train_command(
            exe,
            &plan[0],
            Path::new("/x/runs"),
            sp.budget().unwrap(),
        ));
        assert_eq!(
            t,
            "/bin/warpzone train --preset smoke --set learner.optimizer.lr=1e-3 --set run.dir=/x/runs --set run.name=ddqn-s1 --set run.seed=1 --set run.max_agent_steps=500 --minutes 3"
        );
        let ck = plan[0].dir.join("checkpoints/best.safetensors");
        let e = command_line(&eval_command(exe, &plan[0], &sp, Some(&ck)));
        assert!(e.contains("/ddqn-s1/config.toml --checkpoint "), "{e}");
        assert!(
            e.ends_with(&format!(
                "--set eval.baseline.kind=none --episodes 2 --epsilon 0.05 --out {}",
                plan[0].dir.join("final-eval").display()
            )),
            "{e}"
        );
        let r = command_line(&eval_command(exe, &plan[3], &sp, None));
        assert!(r.starts_with("/bin/warpzone eval --preset smoke --set run.seed=2 --policy random --set eval.baseline.kind=none"), "{r}");
        let mut m = sp.clone();
        m.set_budget(Budget::Minutes(2.5));
        let t = command_line(&train_command(
            exe,
            &plan[0],
            Path::new("/x/runs"),
            m.budget().unwrap(),
        ));
        assert!(t.ends_with("--set run.seed=1 --minutes 2.5"), "{t}");
    }

    #[test]
    fn resume_status_from_what_a_run_folder_holds() {
        let sp = spec();
        let tmp = tempfile::tempdir().unwrap();
        let arm = &sp.arms[0];
        let run = results::run_dir(tmp.path(), "ddqn", 1);
        assert_eq!(status(&run, arm).unwrap(), Status::Fresh);
        std::fs::create_dir_all(run.join("checkpoints")).unwrap();
        assert_eq!(
            status(&run, arm).unwrap(),
            Status::Stale,
            "no finished training"
        );
        std::fs::write(run.join("checkpoints/ckpt-000000000010.safetensors"), b"x").unwrap();
        std::fs::write(run.join("checkpoints/ckpt-000000000200.safetensors"), b"x").unwrap();
        assert_eq!(status(&run, arm).unwrap(), Status::Stale, "no record of it");
        let rec = RunRecord {
            arm: "ddqn".into(),
            seed: 1,
            budget: "b".into(),
            train: Some(StepRecord {
                command: vec![],
                elapsed_s: 1.0,
            }),
            eval: None,
            checkpoint: None,
            checkpoint_note: None,
            machine: Machine::default(),
        };
        results::write_record(&run, &rec).unwrap();
        assert_eq!(status(&run, arm).unwrap(), Status::EvalOnly);
        let (ck, note) = pick_checkpoint(&run).unwrap();
        assert!(ck.ends_with("ckpt-000000000200.safetensors") && note.is_some());
        std::fs::write(run.join("checkpoints/best.safetensors"), b"x").unwrap();
        let (ck, note) = pick_checkpoint(&run).unwrap();
        assert!(ck == run.join("checkpoints/best.safetensors") && note.is_some());
        // The evaluator's pick, the very weights it scored, comes first.
        std::fs::create_dir_all(run.join("eval")).unwrap();
        std::fs::write(run.join("eval/best.safetensors"), b"x").unwrap();
        assert_eq!(
            pick_checkpoint(&run).unwrap(),
            (run.join("eval/best.safetensors"), None)
        );
        std::fs::create_dir_all(run.join("final-eval")).unwrap();
        std::fs::write(results::eval_report_path(&run), b"{}").unwrap();
        assert_eq!(status(&run, arm).unwrap(), Status::Done);
        // A NEAT run's genome comes first; without its selection the note says so.
        std::fs::create_dir_all(run.join("neat")).unwrap();
        std::fs::write(run.join("neat/best-genome.json"), b"{}").unwrap();
        let (ck, note) = pick_checkpoint(&run).unwrap();
        assert_eq!(ck, run.join("neat/best-genome.json"));
        assert!(note.unwrap().contains("fittest single training game"));
        std::fs::write(run.join("neat/selection.json"), b"{}").unwrap();
        assert_eq!(pick_checkpoint(&run).unwrap().1, None);
    }

    #[test]
    fn only_names_known_arms() {
        let sp = spec();
        let tmp = tempfile::tempdir().unwrap();
        assert_eq!(plan(&sp, tmp.path(), &["random".into()]).unwrap().len(), 2);
        let e = plan(&sp, tmp.path(), &["x".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("'x'") && e.contains("ddqn, random"), "{e}");
    }

    #[test]
    fn a_folder_of_another_experiment_is_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let mut sp = spec();
        std::fs::write(tmp.path().join(results::SPEC_FILE), sp.to_toml().unwrap()).unwrap();
        sp.eval.episodes = 5;
        let opts = Options {
            out: tmp.path().to_owned(),
            only: vec![],
            dry_run: true,
            rom: None,
        };
        let e = run(sp, &opts).unwrap_err().to_string();
        assert!(e.contains("eval") && e.contains("--out"), "{e}");
    }
}
