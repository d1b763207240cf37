//! `warpzone experiment` as a user meets it: the smoke experiment trains, evaluates and
//! reports through the real binary, `experiment report` remakes the same report from the
//! folder, a second `run` resumes (skips) everything, and bad input fails with the fix.

use std::path::Path;
use std::process::Output;

#[path = "bin_support.rs"]
mod bin_support;
use bin_support::warpzone;

/// Runs `warpzone experiment <args> <out>`; its output and the text of both streams.
fn experiment(args: &[&str], out: &Path) -> (Output, String) {
    let o = warpzone()
        .arg("experiment")
        .args(args)
        .arg(out)
        .output()
        .unwrap();
    let t = text(&o);
    (o, t)
}

fn text(o: &Output) -> String {
    format!(
        "status {}\n--- stdout\n{}\n--- stderr\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn json(path: &Path) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    // The one field that differs between two reports of the same folder.
    v.as_object_mut().unwrap().remove("generated_unix_ms");
    v
}

const REPORT_FILES: [&str; 5] = [
    "report.md",
    "report.json",
    "curves.png",
    "curves-flags.png",
    "histogram.png",
];

#[test]
fn smoke_experiment_runs_reports_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("smoke");
    let (o, t) = experiment(&["run", "smoke", "--out"], &out);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("[1/2] smoke seed 1: done in"), "{t}");
    assert!(t.contains("[2/2] random seed 1: done in"), "{t}");
    for f in REPORT_FILES {
        assert!(out.join(f).is_file(), "{f} missing\n{t}");
    }
    let j = json(&out.join("report.json"));
    let arms = j["arms"].as_array().unwrap();
    let names: Vec<&str> = arms.iter().map(|a| a["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["smoke", "random"]);
    for a in arms {
        assert_eq!(a["pooled"]["episodes"], 2, "{a}");
        assert_eq!(a["per_seed"][0]["seed"], 1, "{a}");
        assert_eq!(a["per_seed"][0]["summary"]["episodes"], 2, "{a}");
    }
    assert!(
        arms[0]["per_seed"][0]["checkpoint"].is_string(),
        "{}",
        arms[0]
    );
    assert!(arms[0]["per_seed"][0]["train_episodes"].as_u64().unwrap() > 0);
    assert_eq!(
        j["curves"]["arms"].as_array().unwrap().len(),
        1,
        "smoke has a curve"
    );
    assert_eq!(j["welch"].as_array().unwrap().len(), 2, "max_x and speed");
    assert_eq!(j["missing"].as_array().unwrap().len(), 0);
    let train = j["runs"][0]["train_command"].as_str().unwrap();
    assert!(
        train.contains(" train --preset smoke ") && train.contains("run.seed=1"),
        "{train}"
    );
    assert!(
        j["runs"][1]["eval_command"]
            .as_str()
            .unwrap()
            .contains("--policy random")
    );
    assert!(j["machines"][0]["nproc"].as_u64().unwrap() >= 1);

    // The report is remade from the folder alone, the same but for its timestamp.
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    let pngs: Vec<Vec<u8>> = REPORT_FILES[2..]
        .iter()
        .map(|f| std::fs::read(out.join(f)).unwrap())
        .collect();
    for f in REPORT_FILES {
        std::fs::remove_file(out.join(f)).unwrap();
    }
    let (o, t) = experiment(&["report"], &out);
    assert!(o.status.success(), "{t}");
    assert_eq!(std::fs::read_to_string(out.join("report.md")).unwrap(), md);
    assert_eq!(json(&out.join("report.json")), j);
    for (f, bytes) in REPORT_FILES[2..].iter().zip(&pngs) {
        assert_eq!(&std::fs::read(out.join(f)).unwrap(), bytes, "{f}");
    }

    // Running again finds every run evaluated and trains nothing.
    let (o, t) = experiment(&["run", "smoke", "--out"], &out);
    assert!(o.status.success(), "{t}");
    assert_eq!(t.matches("skipped, evaluated already").count(), 2, "{t}");
    assert!(!t.contains("training for"), "{t}");
    // Another budget in the same folder would mix incomparable runs.
    let (o, t) = experiment(&["run", "smoke", "--episodes", "3", "--out"], &out);
    assert!(!o.status.success(), "{t}");
    assert!(t.contains("eval differ") && t.contains("--out"), "{t}");
}

#[test]
fn dry_run_prints_the_plan_and_runs_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("tiles");
    let (o, t) = experiment(&["run", "tiles-1-1", "--dry-run", "--out"], &out);
    assert!(o.status.success(), "{t}");
    assert!(
        t.contains("[6/6] random seed 3: evaluate the random policy"),
        "{t}"
    );
    assert!(t.contains(" train --preset tiles-1-1 "), "{t}");
    // The run's time cap is the shipped spec's, whatever it is set to.
    let spec: toml::Value = toml::from_str(
        &std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/experiments/tiles-1-1.toml"),
        )
        .unwrap(),
    )
    .unwrap();
    let minutes = spec["budget"]["timeout_minutes"].as_integer().unwrap();
    assert!(t.contains(&format!("--minutes {minutes}\n")), "{t}");
    assert!(t.contains("--policy random"), "{t}");
    assert!(
        t.contains("runs/tiles-1-1-s1/eval/selected.safetensors"),
        "a DQN arm is evaluated from its final selection's export: {t}"
    );
    assert!(!out.exists(), "a dry run creates nothing");
    // A NEAT arm exports a genome, not weights.
    let (o, t) = experiment(
        &["run", "seed-002", "--dry-run", "--only", "neat", "--out"],
        &tmp.path().join("neat"),
    );
    assert!(o.status.success(), "{t}");
    assert!(t.contains("runs/neat-s1/neat/best-genome.json"), "{t}");
    assert!(!t.contains("neat-s1/eval/selected"), "{t}");
    // Presets that do not exist yet still give a plan, with a warning.
    let (o, t) = experiment(
        &["run", "seed-001", "--dry-run", "--only", "dqn-001", "--out"],
        &out,
    );
    assert!(o.status.success(), "{t}");
    assert!(t.contains("[3/3] dqn-001 seed 3: train, evaluate"), "{t}");
}

#[test]
fn bad_input_fails_naming_the_problem_and_the_fix() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| {
        let o = warpzone().args(args).output().unwrap();
        assert!(!o.status.success(), "{}", text(&o));
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let e = run(&["experiment", "run", "nope"]);
    assert!(
        e.contains("'nope'") && e.contains("warpzone experiment list"),
        "{e}"
    );
    let bad = tmp.path().join("bad.toml");
    std::fs::write(
        &bad,
        "name = \"x\"\nseeds = [1]\n[budget]\nminutes = 1\n[eval]\nepisodes = 1\nepsilom = 0\n[[arm]]\nname = \"a\"\npreset = \"smoke\"\n",
    )
    .unwrap();
    let e = run(&["experiment", "run", bad.to_str().unwrap()]);
    assert!(e.contains("bad.toml") && e.contains("epsilom"), "{e}");
    let unknown = tmp.path().join("unknown.toml");
    std::fs::write(
        &unknown,
        "name = \"x\"\nseeds = [1]\n[budget]\nminutes = 1\n[eval]\nepisodes = 1\n[[arm]]\nname = \"a\"\npreset = \"nope\"\n",
    )
    .unwrap();
    let out = tmp.path().join("x");
    let e = run(&[
        "experiment",
        "run",
        unknown.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        e.contains("arm 'a'") && e.contains("unknown preset 'nope'"),
        "{e}"
    );
    assert!(!out.exists(), "nothing starts when an arm cannot run");
    let e = run(&["experiment", "run", "smoke", "--only", "ddqn"]);
    assert!(e.contains("'ddqn'") && e.contains("smoke, random"), "{e}");
    let e = run(&["experiment", "report", tmp.path().to_str().unwrap()]);
    assert!(e.contains("experiment.toml"), "{e}");
}

#[test]
fn list_shows_the_shipped_experiments() {
    let o = warpzone().args(["experiment", "list"]).output().unwrap();
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    for name in [
        "tiles-1-1:",
        "pixels-1-1:",
        "seed-001:",
        "seed-002:",
        "smoke:",
    ] {
        assert!(t.contains(name), "{name}\n{t}");
    }
    assert!(t.contains("arms dqn-neat, neat, random"), "{t}");
}
