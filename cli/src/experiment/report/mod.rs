//! The experiment report: report.json (every number, the binned curves included, so they
//! can be re-plotted), report.md (the tables of the source studies) and the PNGs, all made
//! from what the experiment folder holds, so `warpzone experiment report` can remake them
//! without training or evaluating.
//!
//! This module owns report.json's data and how it is computed from the runs; [`markdown`]
//! renders report.md from it and [`charts`] the PNGs.

mod charts;
mod markdown;

use super::ExperimentError;
use super::results::{Machine, RunResult, write};
use super::spec::{ArmPolicy, ExperimentSpec, ReferenceRow};
use super::stats::{
    self, Comparison, Curves, EvalEpisode, HIST_BIN, HIST_BINS, MeanStd, Summary, TrainPoint,
};
use serde::Serialize;
use std::path::Path;
use warpzone_common::time::unix_ms;

/// report.json.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub experiment: String,
    pub description: String,
    /// The only field that differs when a report is remade from the same folder.
    pub generated_unix_ms: i64,
    pub budget: String,
    /// The experiment as run: seeds, budget, evaluation protocol, arms, reference.
    pub spec: ExperimentSpec,
    /// The machines the runs were made on (one, normally).
    pub machines: Vec<Machine>,
    pub arms: Vec<ArmReport>,
    /// Welch's t-tests between every pair of arms, episodes pooled over seeds.
    pub welch: Vec<Comparison>,
    pub histogram: Histogram,
    pub curves: Curves,
    pub reference: Option<ReferenceReport>,
    pub runs: Vec<RunReport>,
    /// Runs (`<arm>-s<seed>`) with no evaluation yet.
    pub missing: Vec<String>,
    pub files: Vec<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ArmReport {
    pub name: String,
    pub policy: ArmPolicy,
    pub preset: String,
    pub set: Vec<String>,
    /// Every evaluation episode of every seed.
    pub pooled: Summary,
    /// Mean and std across seeds of each seed's mean max x (the spread between seeds).
    pub seed_means_max_x: MeanStd,
    pub per_seed: Vec<SeedReport>,
}

#[derive(Debug, Clone, Serialize)]
pub struct SeedReport {
    pub seed: u64,
    pub summary: Summary,
    /// Flags over episodes, e.g. "19/20".
    pub clears: String,
    pub checkpoint: Option<String>,
    pub train_episodes: usize,
    /// Agent steps trained (all actors), as the episode logs show.
    pub train_agent_steps: f64,
    pub train_best_x: f64,
    pub train_flags: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct Histogram {
    pub bin_width: f64,
    pub labels: Vec<String>,
    pub arms: Vec<HistArm>,
}

#[derive(Debug, Clone, Serialize)]
pub struct HistArm {
    pub arm: String,
    pub counts: Vec<usize>,
    pub fractions: Vec<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ReferenceReport {
    pub source: String,
    pub rows: Vec<ReferenceLine>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ReferenceLine {
    pub source: ReferenceRow,
    /// Our arm's pooled numbers; none when the arm is not run (yet).
    pub ours: Option<Summary>,
}

#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    pub run: String,
    pub arm: String,
    pub seed: u64,
    pub dir: String,
    pub checkpoint: Option<String>,
    pub checkpoint_note: Option<String>,
    pub train_command: Option<String>,
    pub train_elapsed_s: Option<f64>,
    pub eval_command: Option<String>,
    pub eval_elapsed_s: Option<f64>,
    /// The evaluated policy as the eval report names it.
    pub eval_policy: Option<String>,
}

/// Quotes an argument for a POSIX shell when it needs it.
pub fn shell_quote(a: &str) -> String {
    let plain = !a.is_empty()
        && a.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c));
    if plain {
        a.to_owned()
    } else {
        format!("'{}'", a.replace('\'', r"'\''"))
    }
}

pub fn command_line(argv: &[String]) -> String {
    argv.iter()
        .map(|a| shell_quote(a))
        .collect::<Vec<_>>()
        .join(" ")
}

fn episodes_of<'a>(runs: &'a [RunResult], arm: &str) -> Vec<&'a RunResult> {
    runs.iter()
        .filter(|r| r.arm == arm && r.eval.is_some())
        .collect()
}

fn pooled_episodes(runs: &[RunResult], arm: &str) -> Vec<EvalEpisode> {
    episodes_of(runs, arm)
        .iter()
        .flat_map(|r| r.eval.iter().flat_map(|e| e.per_episode.iter().cloned()))
        .collect()
}

fn arm_report(spec: &ExperimentSpec, runs: &[RunResult], arm: &str) -> ArmReport {
    let a = spec.arm(arm).cloned();
    let per_seed: Vec<SeedReport> = episodes_of(runs, arm)
        .into_iter()
        .map(|r| {
            let eps = r.eval.as_ref().map_or(&[][..], |e| &e.per_episode[..]);
            let summary = stats::summarise(eps);
            let t: &[TrainPoint] = &r.training;
            SeedReport {
                seed: r.seed,
                clears: format!("{}/{}", summary.flags, summary.episodes),
                summary,
                checkpoint: r.record.as_ref().and_then(|c| c.checkpoint.clone()),
                train_episodes: t.len(),
                train_agent_steps: t.last().map_or(0.0, |p| p.steps),
                train_best_x: t.iter().map(|p| p.max_x).fold(f64::NAN, f64::max),
                train_flags: t.iter().filter(|p| p.flag).count(),
            }
        })
        .collect();
    let means: Vec<f64> = per_seed.iter().map(|s| s.summary.max_x.mean).collect();
    ArmReport {
        name: arm.to_owned(),
        policy: a.as_ref().map_or(ArmPolicy::Train, |a| a.policy),
        preset: a.as_ref().map_or_else(String::new, |a| a.preset.clone()),
        set: a.map_or_else(Vec::new, |a| a.set),
        pooled: stats::summarise(&pooled_episodes(runs, arm)),
        seed_means_max_x: MeanStd::of(&means),
        per_seed,
    }
}

fn run_report(r: &RunResult) -> RunReport {
    let rec = r.record.as_ref();
    RunReport {
        run: super::results::run_name(&r.arm, r.seed),
        arm: r.arm.clone(),
        seed: r.seed,
        dir: r.dir.clone(),
        checkpoint: rec.and_then(|c| c.checkpoint.clone()),
        checkpoint_note: rec.and_then(|c| c.checkpoint_note.clone()),
        train_command: rec.and_then(|c| c.train.as_ref().map(|t| command_line(&t.command))),
        train_elapsed_s: rec.and_then(|c| c.train.as_ref().map(|t| t.elapsed_s)),
        eval_command: rec.and_then(|c| c.eval.as_ref().map(|t| command_line(&t.command))),
        eval_elapsed_s: rec.and_then(|c| c.eval.as_ref().map(|t| t.elapsed_s)),
        eval_policy: r.eval.as_ref().map(|e| e.policy.clone()),
    }
}

/// Computes the report of `spec` from the runs read from its folder.
pub fn build(spec: &ExperimentSpec, runs: &[RunResult]) -> Result<Report, ExperimentError> {
    let arms: Vec<ArmReport> = spec
        .arms
        .iter()
        .map(|a| arm_report(spec, runs, &a.name))
        .collect();
    let pooled: Vec<(String, Vec<EvalEpisode>)> = spec
        .arms
        .iter()
        .map(|a| (a.name.clone(), pooled_episodes(runs, &a.name)))
        .collect();
    let histogram = Histogram {
        bin_width: HIST_BIN,
        labels: (0..HIST_BINS).map(stats::hist_label).collect(),
        arms: pooled
            .iter()
            .map(|(arm, eps)| {
                let counts = stats::histogram(eps.iter().map(|e| e.max_x));
                let n = eps.len().max(1) as f64;
                HistArm {
                    arm: arm.clone(),
                    fractions: counts.iter().map(|&c| c as f64 / n).collect(),
                    counts,
                }
            })
            .collect(),
    };
    let training: Vec<super::stats::ArmTraining> = spec
        .arms
        .iter()
        .filter(|a| a.policy == ArmPolicy::Train)
        .map(|a| {
            let seeds = runs
                .iter()
                .filter(|r| r.arm == a.name && r.eval.is_some())
                .map(|r| (r.seed, r.training.clone()))
                .collect();
            (a.name.clone(), seeds)
        })
        .collect();
    let mut machines: Vec<Machine> = Vec::new();
    for m in runs
        .iter()
        .filter_map(|r| r.record.as_ref().map(|c| &c.machine))
    {
        if !machines.contains(m) {
            machines.push(m.clone());
        }
    }
    let reference = spec.reference.as_ref().map(|r| ReferenceReport {
        source: r.source.clone(),
        rows: r
            .rows
            .iter()
            .map(|row| ReferenceLine {
                source: row.clone(),
                ours: arms
                    .iter()
                    .find(|a| a.name == row.arm && a.pooled.episodes > 0)
                    .map(|a| a.pooled.clone()),
            })
            .collect(),
    });
    Ok(Report {
        experiment: spec.name.clone(),
        description: spec.description.clone(),
        generated_unix_ms: unix_ms(),
        budget: spec.budget()?.to_string(),
        spec: spec.clone(),
        machines,
        welch: stats::pairwise(&pooled),
        histogram,
        curves: stats::curves(&training, spec.curves.bins),
        reference,
        runs: runs
            .iter()
            .filter(|r| r.eval.is_some())
            .map(run_report)
            .collect(),
        missing: runs
            .iter()
            .filter(|r| r.eval.is_none())
            .map(|r| super::results::run_name(&r.arm, r.seed))
            .collect(),
        arms,
        files: Vec::new(),
    })
}

/// Writes report.json, report.md and the charts (PNG and SVG) into `dir`.
pub fn write_all(dir: &Path, r: &mut Report) -> Result<(), ExperimentError> {
    let files = [
        "report.md",
        "report.json",
        "curves.png",
        "curves.svg",
        "curves-flags.png",
        "curves-flags.svg",
        "histogram.png",
        "histogram.svg",
    ];
    r.files = files.iter().map(|f| (*f).to_owned()).collect();
    charts::write_charts(dir, r)?;
    let json = serde_json::to_vec_pretty(r).map_err(|e| ExperimentError::BadFile {
        path: dir.join("report.json"),
        problem: e.to_string(),
    })?;
    write(&dir.join("report.json"), &json)?;
    write(&dir.join("report.md"), markdown::render(r).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::results::{self, RunRecord, StepRecord};

    fn spec_text() -> String {
        crate::experiment::spec::tests::TEST_SPEC
            .replace("minutes = 1.5", "agent_steps = 1000")
            .replace("episodes = 3", "episodes = 2\n[curves]\nbins = 4")
            + "max_x_std = 275.2\n[[reference.row]]\narm = \"ppo\"\nflag_rate = 0.005\n"
    }

    fn eval_json(eps: &[(f64, f64, bool, f64)]) -> String {
        let per: Vec<serde_json::Value> = eps
            .iter()
            .map(|&(x, r, f, sp)| {
                serde_json::json!({"stage": "1-1", "return": r, "steps": 10, "final_x": x,
                    "max_x": x, "flag": f, "frames": 40, "speed": sp})
            })
            .collect();
        serde_json::json!({"policy": "checkpoint x", "version": 3, "episodes": eps.len(),
            "epsilon": 0.05, "stages": ["1-1"], "per_episode": per, "extra": 1})
        .to_string()
    }

    fn episode_line(actor: &str, ms: i64, step: u64, x: u32, flag: bool) -> String {
        serde_json::json!({"actor_id": actor, "env": 0, "unix_ms": ms, "actor_step": step,
            "return": 1.0, "length": 5, "max_x": x, "flag": flag, "world": 1, "stage": 1,
            "frames": 20, "policy_version": 1, "terminated": true, "truncated": false})
        .to_string()
    }

    /// An experiment folder as the runner leaves it: both seeds of `ddqn` trained and
    /// evaluated, seed 1 of `random` evaluated, seed 2 of `random` missing.
    fn fabricate(dir: &Path) -> ExperimentSpec {
        let spec = ExperimentSpec::parse(&spec_text(), "fab").unwrap();
        std::fs::write(dir.join(results::SPEC_FILE), spec.to_toml().unwrap()).unwrap();
        let runs = [
            (
                "ddqn",
                1,
                vec![(1000.0, 900.0, false, 1.0), (3200.0, 3000.0, true, 2.0)],
            ),
            (
                "ddqn",
                2,
                vec![(600.0, 500.0, false, 1.0), (800.0, 700.0, false, 1.0)],
            ),
            (
                "random",
                1,
                vec![(200.0, 150.0, false, 0.5), (300.0, 250.0, false, 0.5)],
            ),
        ];
        for (arm, seed, eps) in runs {
            let run = results::run_dir(dir, arm, seed);
            std::fs::create_dir_all(run.join("final-eval")).unwrap();
            std::fs::write(results::eval_report_path(&run), eval_json(&eps)).unwrap();
            let rec = RunRecord {
                arm: arm.into(),
                seed,
                budget: "1000 agent steps".into(),
                train: (arm == "ddqn").then(|| StepRecord {
                    command: vec![
                        "warpzone".into(),
                        "train".into(),
                        "--set".into(),
                        "a b".into(),
                    ],
                    elapsed_s: 12.0,
                }),
                eval: Some(StepRecord {
                    command: vec!["warpzone".into(), "eval".into()],
                    elapsed_s: 3.0,
                }),
                checkpoint: (arm == "ddqn").then(|| "checkpoints/best.safetensors".into()),
                checkpoint_note: None,
                machine: Machine {
                    nproc: 2,
                    cpu_model: "test cpu".into(),
                    git_commit: Some("abc".into()),
                    git_dirty: Some(false),
                },
            };
            results::write_record(&run, &rec).unwrap();
        }
        // ddqn seed 1: two actors; seed 2: one actor, a torn last line.
        let logs = results::run_dir(dir, "ddqn", 1).join("logs");
        std::fs::create_dir_all(&logs).unwrap();
        std::fs::write(
            logs.join("episodes-actor-0.jsonl"),
            [
                episode_line("a0", 1, 400, 100, false),
                episode_line("a0", 3, 800, 300, false),
            ]
            .join("\n"),
        )
        .unwrap();
        std::fs::write(
            logs.join("episodes-actor-1.jsonl"),
            episode_line("a1", 2, 400, 3200, true) + "\n",
        )
        .unwrap();
        let logs = results::run_dir(dir, "ddqn", 2).join("logs");
        std::fs::create_dir_all(&logs).unwrap();
        std::fs::write(
            logs.join("episodes-actor-0.jsonl"),
            episode_line("a0", 1, 600, 500, false) + "\n{\"actor_id\": \"a0\", \"unix",
        )
        .unwrap();
        spec
    }

    #[test]
    fn report_from_fabricated_runs_has_the_numbers() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        let spec = fabricate(dir);
        let runs = results::load(dir, &spec).unwrap();
        let mut r = build(&spec, &runs).unwrap();
        write_all(dir, &mut r).unwrap();
        let j: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("report.json")).unwrap()).unwrap();
        let ddqn = &j["arms"][0];
        assert_eq!(ddqn["name"], "ddqn");
        assert_eq!(ddqn["pooled"]["episodes"], 4);
        assert_eq!(ddqn["pooled"]["max_x"]["mean"], 1400.0);
        assert_eq!(ddqn["pooled"]["reward"]["mean"], 1275.0);
        assert_eq!(ddqn["pooled"]["flags"], 1);
        assert_eq!(ddqn["pooled"]["flag_rate"], 0.25);
        assert_eq!(ddqn["pooled"]["best_x"], 3200.0);
        assert_eq!(ddqn["per_seed"][0]["clears"], "1/2");
        assert_eq!(ddqn["per_seed"][0]["summary"]["max_x"]["mean"], 2100.0);
        assert_eq!(ddqn["per_seed"][1]["summary"]["max_x"]["mean"], 700.0);
        // Across seed means: (2100, 700) -> 1400 +- 989.95.
        let sd = ddqn["seed_means_max_x"]["std"].as_f64().unwrap();
        assert!((sd - 989.949_5).abs() < 1e-3, "{sd}");
        assert_eq!(ddqn["per_seed"][0]["train_episodes"], 3);
        assert_eq!(ddqn["per_seed"][0]["train_agent_steps"], 1200.0);
        assert_eq!(ddqn["per_seed"][0]["train_flags"], 1);
        assert_eq!(
            ddqn["per_seed"][1]["train_episodes"], 1,
            "torn line skipped"
        );
        let random = &j["arms"][1];
        assert_eq!(random["pooled"]["episodes"], 2);
        assert_eq!(random["per_seed"].as_array().unwrap().len(), 1);
        assert_eq!(j["missing"], serde_json::json!(["random-s2"]));
        // Histogram of ddqn's max x: 600 and 800 in 512-767 / 768-1023, 1000 in 768-1023,
        // 3200 in the last bin.
        let h = &j["histogram"]["arms"][0]["counts"];
        assert_eq!(h[2], 1);
        assert_eq!(h[3], 2);
        assert_eq!(h[12], 1);
        assert_eq!(j["histogram"]["arms"][0]["fractions"][3], 0.5);
        // One pair, two metrics.
        assert_eq!(j["welch"].as_array().unwrap().len(), 2);
        assert_eq!(j["welch"][0]["mean_a"], 1400.0);
        assert_eq!(j["welch"][0]["mean_b"], 250.0);
        // Curves: grid over 1200 steps in 4 bins; seed 1 ends at 1200, seed 2 at 600.
        assert_eq!(j["curves"]["bin_width"], 300.0);
        let c = &j["curves"]["arms"][0];
        assert_eq!(c["arm"], "ddqn");
        assert_eq!(
            c["seeds"][0]["max_x"],
            serde_json::json!([null, 100.0, 3200.0, 300.0])
        );
        assert_eq!(
            c["seeds"][1]["max_x"],
            serde_json::json!([null, 500.0, null, null])
        );
        assert_eq!(
            c["max_x"]["mean"],
            serde_json::json!([null, 300.0, 3200.0, 300.0])
        );
        assert_eq!(c["max_x"]["min"][1], 100.0);
        assert_eq!(c["max_x"]["max"][1], 500.0);
        assert_eq!(c["flag_rate"]["mean"][2], 1.0);
        assert_eq!(j["reference"]["rows"][0]["ours"]["episodes"], 2);
        assert!(j["reference"]["rows"][1]["ours"].is_null());
        assert_eq!(j["machines"].as_array().unwrap().len(), 1);
        assert_eq!(j["runs"][0]["train_command"], "warpzone train --set 'a b'");
        let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
        assert!(md.contains("| ddqn | 4 | 1400 ± 1211 |"), "{md}");
        assert!(md.contains("seed 1: 1/2, seed 2: 0/2"), "{md}");
        assert!(md.contains("| ppo | ppo | – | not run |"), "{md}");
        assert!(
            md.contains("| random | random | 293.9 ± 275.2 | 250.0 ± 70.7 |"),
            "{md}"
        );
        assert!(md.contains("not evaluated yet: random-s2"), "{md}");
        assert!(md.contains("warpzone train --set 'a b'"), "{md}");
        for f in ["curves.png", "curves-flags.png", "histogram.png"] {
            assert_eq!(&std::fs::read(dir.join(f)).unwrap()[1..4], b"PNG", "{f}");
            let svg = std::fs::read_to_string(dir.join(f).with_extension("svg")).unwrap();
            assert!(svg.contains("<svg") && svg.contains("agent steps") || f == "histogram.png");
            assert!(
                svg.contains("random"),
                "{f}: no legend entry for the random arm"
            );
        }
    }

    #[test]
    fn shell_quoting() {
        assert_eq!(shell_quote("run.dir=/tmp/x"), "run.dir=/tmp/x");
        assert_eq!(shell_quote("a b"), "'a b'");
        assert_eq!(shell_quote("it's"), r"'it'\''s'");
        assert_eq!(shell_quote(""), "''");
    }
}
