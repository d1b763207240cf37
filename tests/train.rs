//! `warpzone train` end to end: the real binary starts the replay server, the learner, the
//! actors and the evaluator over loopback, stops after an agent-step budget, leaves no
//! process behind, writes checkpoints, evaluation reports and its summary, holds the replay
//! ratio with a learner slower than its actors, and `--resume` continues the same run.

use std::path::Path;

#[path = "bin_support.rs"]
mod bin_support;
use bin_support::warpzone;

fn summary(run: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(run.join("summary.json")).expect("summary.json written");
    serde_json::from_str(&text).unwrap()
}

/// Processes whose command line names `needle` (the run's config path), other than us.
fn survivors(needle: &str) -> Vec<String> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if pid == std::process::id() {
            continue;
        }
        if let Ok(cmd) = std::fs::read(e.path().join("cmdline")) {
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            if cmd.contains(needle) {
                out.push(format!("{pid}: {cmd}"));
            }
        }
    }
    out
}

/// Runs `warpzone ARGS` to the end and asserts it succeeded, showing its stderr if not.
fn run_ok(args: &[&str]) -> std::process::Output {
    let out = warpzone().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "warpzone {} failed: {}",
        args.first().copied().unwrap_or_default(),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn train(args: &[&str]) -> std::process::Output {
    let mut all = vec!["train"];
    all.extend_from_slice(args);
    run_ok(&all)
}

/// Episodes the actors of a run logged, all actors together.
fn logged_episodes(run: &Path) -> usize {
    std::fs::read_dir(run.join("logs"))
        .unwrap()
        .flatten()
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with("episodes-actor-")
        })
        .map(|e| std::fs::read_to_string(e.path()).unwrap().lines().count())
        .sum()
}

fn checkpoints(run: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(run.join("checkpoints"))
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("ckpt-"))
        .collect();
    v.sort();
    v
}

#[test]
fn train_runs_a_budget_holds_the_ratio_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().display().to_string();
    // 64 samples per insert in batches of 32: two updates per agent step, more than one
    // learner thread keeps up with (even with the batches its sample streams buffer), so
    // the limiter holds the actors back.
    let common = [
        "--preset",
        "smoke",
        "--set",
        &format!("run.dir={runs}"),
        "--set",
        "run.name=e2e",
        "--set",
        "sampling.samples_per_insert=64",
        "--set",
        "learner.threads=1",
        "--set",
        "learner.checkpoint.every_updates=500",
        "--minutes",
        "5",
    ];
    let mut first: Vec<&str> = common.to_vec();
    first.extend(["--set", "run.max_agent_steps=4000"]);
    train(&first);
    let run = dir.path().join("e2e");
    let config = run.join("config.toml").display().to_string();
    assert_eq!(
        survivors(&config),
        Vec::<String>::new(),
        "processes left behind"
    );

    let s = summary(&run);
    assert_eq!(s["ended"], "agent_steps", "{s}");
    let r = &s["replay"];
    let inserts = r["inserts_total"].as_f64().unwrap();
    // No more than the budget; what the actors still held when they stopped may be left
    // out (they wait shutdown_timeout_s for the limiter to let it in).
    assert!((1000.0..=4000.0).contains(&inserts), "{s}");
    // A learner this slow held the actors back.
    assert!(r["insert_blocked_s"].as_f64().unwrap() > 0.0, "{s}");
    // The limiter keeps inserts * 64 - samples within the error buffer of its target, so
    // the realised ratio is off by at most buffer / (inserts - burn-in).
    let realised = r["samples_per_insert"].as_f64().unwrap();
    let slack = r["error_buffer"].as_f64().unwrap() / (inserts - r["min_size"].as_f64().unwrap());
    assert!(
        (realised - 64.0).abs() <= slack * (1.0 + 1e-9),
        "realised ratio {realised}, allowed 64 +- {slack}: {s}"
    );
    // The episode logs' agent steps: at most the budget, and short of it by no more than
    // each actor's unfinished episodes (the smoke env cuts them at 400 steps, 2 envs each).
    let steps = s["agent_steps"].as_f64().unwrap();
    assert!((500.0..=4000.0).contains(&steps), "{s}");
    let skip = 4.0; // the smoke preset's frame skip, the peer's
    assert_eq!(s["env_frames"].as_f64().unwrap(), steps * skip, "{s}");
    let elapsed = s["elapsed_s"].as_f64().unwrap();
    let fps = s["env_frames_per_s"].as_f64().unwrap();
    assert!((fps - steps * skip / elapsed).abs() < 1e-6 * fps, "{s}");
    let ups = s["learner_updates_per_s"].as_f64().unwrap();
    let updates = s["learner_updates"].as_f64().unwrap();
    assert!(
        updates > 0.0 && (ups - updates / elapsed).abs() < 1e-6 * ups,
        "{s}"
    );
    let ckpts = checkpoints(&run);
    assert!(!ckpts.is_empty(), "no learner checkpoint");
    let reports: Vec<_> = std::fs::read_dir(run.join("eval"))
        .unwrap()
        .flatten()
        .filter(|e| e.path().join("report.json").exists())
        .collect();
    assert!(!reports.is_empty(), "the evaluator wrote no report");
    // The final selection: the best-screened versions replayed, the best exported.
    let eval_dir = run.join("eval");
    let candidates: serde_json::Value =
        serde_json::from_slice(&std::fs::read(eval_dir.join("candidates.json")).unwrap()).unwrap();
    let kept: Vec<u64> = candidates
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["version"].as_u64().unwrap())
        .collect();
    assert!((1..=3).contains(&kept.len()), "{candidates}");
    let selection: serde_json::Value =
        serde_json::from_slice(&std::fs::read(eval_dir.join("selection.json")).unwrap()).unwrap();
    assert_eq!(selection["episodes"], 2, "{selection}");
    assert_eq!(
        selection["candidates"].as_array().unwrap().len(),
        kept.len(),
        "{selection}"
    );
    let chosen = selection["chosen"].as_u64().unwrap();
    assert!(kept.contains(&chosen), "{selection}");
    assert_eq!(
        std::fs::read(eval_dir.join("selected.safetensors")).unwrap(),
        std::fs::read(eval_dir.join(format!("candidates/v{chosen:06}.safetensors"))).unwrap(),
        "the export is not the chosen candidate"
    );
    let episodes_before = std::fs::read_to_string(run.join("logs/episodes-actor-0.jsonl"))
        .unwrap()
        .lines()
        .count();

    // TensorBoard as the real tensorboard package reads it: CleanRL's tag groups, one point
    // per training episode, every step in agent steps (no more than the budget).
    let venv_python =
        std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
    let check = r#"
import sys
from tensorboard.backend.event_processing import event_accumulator as ea
acc = ea.EventAccumulator(sys.argv[1], size_guidance={ea.SCALARS: 0})
acc.Reload()
tags = set(acc.Tags()["scalars"])
need = {"charts/episodic_return", "charts/episodic_length", "charts/max_x", "charts/flag",
        "charts/env_frames", "perf/agent_steps_per_s", "perf/updates_per_s", "losses/loss",
        "replay/samples_per_insert"}
missing = need - tags
assert not missing, f"missing tags {sorted(missing)} in {sorted(tags)}"
steps = [e.step for e in acc.Scalars("charts/episodic_return")]
assert len(steps) >= 5, steps
assert steps == sorted(steps), "episode steps go back"
assert 0 < steps[-1] <= 4100, steps[-1]
assert len(steps) == int(sys.argv[2]), f"{len(steps)} episodes in tensorboard, {sys.argv[2]} logged"
frames = acc.Scalars("charts/env_frames")
assert all(abs(e.value - 4 * e.step) < 1e-6 for e in frames), "env frames are not 4 x agent steps"
print(len(steps), "episodes up to step", steps[-1])
# The learner's own run: CleanRL's groups, its step the agent steps of reported episodes.
acc = ea.EventAccumulator(sys.argv[1] + "/learner", size_guidance={ea.SCALARS: 0})
acc.Reload()
tags = set(acc.Tags()["scalars"])
need = {"losses/loss", "losses/mean_q", "charts/updates", "perf/updates_per_s"}
missing = need - tags
assert not missing, f"learner: missing tags {sorted(missing)} in {sorted(tags)}"
steps = [e.step for e in acc.Scalars("losses/loss")]
assert steps == sorted(steps), f"learner steps go back: {steps}"
assert 0 <= steps[-1] <= 4100, steps[-1]
updates = [e.value for e in acc.Scalars("charts/updates")]
assert updates == sorted(updates) and updates[-1] > 0, updates
"#;
    let out = std::process::Command::new(&venv_python)
        .args([
            "-c",
            check,
            &run.join("tensorboard").display().to_string(),
            &logged_episodes(&run).to_string(),
        ])
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run {}: {e}; run scripts/test.sh, which makes .venv",
                venv_python.display()
            )
        });
    assert!(
        out.status.success(),
        "tensorboard check failed (no tensorboard in .venv? scripts/test.sh installs it): {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );

    // run.json: the build and the command line of the start.
    let record = |run: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(run.join("run.json")).unwrap()).unwrap()
    };
    let rec = record(&run);
    assert_eq!(rec["starts"].as_array().unwrap().len(), 1, "{rec}");
    assert_eq!(rec["starts"][0]["preset"], "smoke", "{rec}");
    assert!(!rec["starts"][0]["git_commit"].as_str().unwrap().is_empty());
    let cmdline: Vec<&str> = rec["starts"][0]["command_line"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert!(cmdline.contains(&"run.max_agent_steps=4000"), "{rec}");

    // Watching the run: its config and best weights, without naming the preset.
    let run_arg = run.display().to_string();
    run_ok(&["eval", "--run", &run_arg, "--episodes", "2"]);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("eval-report/report.json")).unwrap())
            .unwrap();
    assert_eq!(report["episodes"], 2, "{report}");
    assert!(
        report["policy"]
            .as_str()
            .unwrap()
            .contains("eval/selected.safetensors"),
        "{report}"
    );
    // The selection again, with more episodes, from the files the run left.
    run_ok(&["select", "--run", &run_arg, "--episodes", "3"]);
    let again: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("eval/selection.json")).unwrap()).unwrap();
    assert_eq!(again["episodes"], 3, "{again}");
    let gif = dir.path().join("watch.gif");
    run_ok(&[
        "play",
        "--run",
        &run_arg,
        "--gif",
        &gif.display().to_string(),
    ]);
    assert!(std::fs::read(&gif).unwrap().starts_with(b"GIF89a"));
    // MP4 through a real ffmpeg (the imageio-ffmpeg wheel's, which scripts/test.sh puts in
    // .venv), found on the PATH as `warpzone play` looks for it.
    let ffmpeg = std::process::Command::new(&venv_python)
        .args([
            "-c",
            "import imageio_ffmpeg; print(imageio_ffmpeg.get_ffmpeg_exe())",
        ])
        .output()
        .unwrap();
    assert!(
        ffmpeg.status.success(),
        "no imageio-ffmpeg in .venv (scripts/test.sh installs it): {}",
        String::from_utf8_lossy(&ffmpeg.stderr)
    );
    let bin = dir.path().join("ffmpeg-bin");
    std::fs::create_dir_all(&bin).unwrap();
    std::os::unix::fs::symlink(
        String::from_utf8_lossy(&ffmpeg.stdout).trim(),
        bin.join("ffmpeg"),
    )
    .unwrap();
    let mp4 = dir.path().join("watch.mp4");
    let path = format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let out = warpzone()
        .env("PATH", &path)
        .args(["play", "--run", &run_arg, "--gif"])
        .arg(&gif)
        .arg("--mp4")
        .arg(&mp4)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&mp4).unwrap();
    // An ISO media file: its first box is `ftyp`, and a real video follows.
    assert_eq!(&bytes[4..8], b"ftyp", "not an MP4");
    assert!(bytes.len() > 1000, "{} bytes", bytes.len());
    // Without ffmpeg on the PATH, --mp4 is refused up front with the fix.
    let out = warpzone()
        .env("PATH", dir.path())
        .args(["play", "--run", &run_arg, "--mp4"])
        .arg(dir.path().join("never.mp4"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--mp4 needs ffmpeg on the PATH"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A resumed run keeps its config: flags that would not apply are refused up front.
    let out = warpzone()
        .args(["train", "--resume", &run_arg, "--set", "run.minutes=1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("does not take --set run.minutes=1"), "{err}");
    assert_eq!(record(&run)["starts"].as_array().unwrap().len(), 1);

    // Resume: the same run directory, the learner continues from its newest checkpoint
    // and replay from its checkpoint.
    run_ok(&["train", "--resume", &run_arg, "--minutes", "5"]);
    assert_eq!(
        survivors(&config),
        Vec::<String>::new(),
        "processes left behind"
    );
    let learner_log = std::fs::read_to_string(run.join("logs/learner.log")).unwrap();
    let newest = ckpts.last().unwrap();
    let resumed_at: u64 = newest
        .trim_start_matches("ckpt-")
        .trim_end_matches(".safetensors")
        .parse()
        .unwrap();
    assert!(learner_log.contains("resumed"), "{learner_log}");
    assert!(
        checkpoints(&run).last().unwrap() > newest,
        "no newer checkpoint after resume"
    );
    let s2 = summary(&run);
    assert!(
        s2["learner_updates"].as_f64().unwrap() > resumed_at as f64,
        "updates restarted: {s2}"
    );
    // Replay came back from its checkpoint: the counters restart, the contents do not.
    let restored = s2["replay"]["restored_items"].as_f64().unwrap();
    assert!(
        restored > 0.0 && restored <= inserts,
        "replay restored {restored} of the {inserts} transitions inserted before: {s2}"
    );
    assert_eq!(s["replay"]["restored_items"], 0, "{s}");
    let episodes_after = std::fs::read_to_string(run.join("logs/episodes-actor-0.jsonl"))
        .unwrap()
        .lines()
        .count();
    assert!(episodes_after > episodes_before);
    let rec = record(&run);
    assert_eq!(rec["starts"].as_array().unwrap().len(), 2, "{rec}");
    assert_eq!(rec["starts"][1]["resumed"], true, "{rec}");
}

/// `kill -9` of `warpzone train` leaves nothing behind: its children learn of its death
/// (they run in their own process groups, out of a terminal's reach) and stop.
#[test]
fn killing_train_outright_stops_its_children() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().display().to_string();
    let mut train = warpzone()
        .args(["train", "--preset", "smoke", "--minutes", "0"])
        .args([
            "--set",
            &format!("run.dir={runs}"),
            "--set",
            "run.name=killed",
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let config = dir.path().join("killed/config.toml").display().to_string();
    let wait_until = |what: &str, limit: std::time::Duration, cond: &dyn Fn() -> bool| {
        let t0 = std::time::Instant::now();
        while !cond() {
            assert!(
                t0.elapsed() < limit,
                "timed out after {limit:?} waiting for {what}"
            );
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        t0.elapsed()
    };
    // The replay server, the learner, an actor and the evaluator.
    wait_until(
        "the run's 4 children",
        std::time::Duration::from_secs(120),
        &|| survivors(&config).len() >= 4,
    );
    train.kill().unwrap();
    train.wait().unwrap();
    let took = wait_until(
        "the children to stop after train was killed",
        std::time::Duration::from_secs(30),
        &|| survivors(&config).is_empty(),
    );
    eprintln!("children gone {took:?} after kill -9 of train");
}

/// An actor that dies (here: kill -9) is started again and the run goes on to its budget.
#[test]
fn a_killed_actor_is_restarted_and_the_run_finishes() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().display().to_string();
    let train = warpzone()
        .args(["train", "--preset", "smoke", "--minutes", "5"])
        .args([
            "--set",
            &format!("run.dir={runs}"),
            "--set",
            "run.name=restart",
        ])
        .args(["--set", "run.max_agent_steps=3000"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let config = dir.path().join("restart/config.toml").display().to_string();
    let actor_pids = || -> Vec<u32> {
        survivors(&config)
            .iter()
            .filter(|p| p.contains(" actor "))
            .filter_map(|p| p.split(':').next()?.parse().ok())
            .collect()
    };
    let t0 = std::time::Instant::now();
    let first = loop {
        if let Some(&pid) = actor_pids().first() {
            break pid;
        }
        assert!(t0.elapsed().as_secs() < 120, "no actor started");
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    // SAFETY: kill(2) on a pid read from /proc a moment ago, a child of the run.
    unsafe {
        libc::kill(first as i32, libc::SIGKILL);
    }
    let out = train.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "train failed after an actor was killed: {stderr}"
    );
    assert!(
        stderr.contains("actor-0 exited") && stderr.contains("restarting it (1 of 3)"),
        "{stderr}"
    );
    assert!(stderr.contains("took their 3000 agent steps"), "{stderr}");
    assert!(survivors(&config).is_empty(), "processes left behind");
}
