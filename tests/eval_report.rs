//! The evaluator without a learner: the random baseline, a weights file with a t-test
//! against the random agent, and the bad inputs (unknown stage, weights for another model).

use anyhow::Result;
use warpzone_actor::eval::{self, Baseline, EvalConfig, EvalReport, PolicySource};
use warpzone_env::EnvConfig;
use warpzone_policy::model::ModelConfig;

#[path = "rom_support.rs"]
mod rom_support;
use rom_support::rom;

#[path = "tiles_support.rs"]
mod tiles_support;

fn env_cfg() -> EnvConfig {
    tiles_support::tiles_env(30)
}

fn model(actions: usize) -> ModelConfig {
    tiles_support::tiles_mlp(actions, 16)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn random_baseline_then_a_weights_file_against_it() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let base_dir = dir.path().join("random");
    let cfg = EvalConfig {
        policy: PolicySource::Random,
        episodes: 4,
        stages: eval::parse_stages("1-1,1-2")?,
        env: env_cfg(),
        out_dir: Some(base_dir.clone()),
        gif_max_frames: 10,
        ..EvalConfig::default()
    };
    let r = eval::run_eval(cfg, rom(), std::future::pending()).await?;
    assert_eq!(r.episodes, 4);
    assert_eq!(r.stages, vec!["1-1", "1-2"]);
    assert_eq!(r.action_histogram.iter().sum::<u64>(), r.total_steps);
    assert!(r.per_episode.iter().all(|e| e.speed >= 0.0 && e.frames > 0));
    for f in ["report.json", "report.md", "best.gif", "worst.gif"] {
        assert!(base_dir.join(f).exists(), "{f}");
    }
    let back: EvalReport = serde_json::from_slice(&std::fs::read(base_dir.join("report.json"))?)?;
    assert_eq!(back.per_episode.len(), 4);

    let weights = warpzone_actor::bench::initial_weights(&model(5)).map_err(anyhow::Error::msg)?;
    let wpath = dir.path().join("w.safetensors");
    std::fs::write(&wpath, &weights.safetensors)?;
    let out = dir.path().join("ckpt");
    let cfg = EvalConfig {
        policy: PolicySource::Checkpoint { path: wpath },
        episodes: 4,
        env: env_cfg(),
        baseline: Baseline::Report {
            path: base_dir.join("report.json"),
        },
        out_dir: Some(out.clone()),
        record: false,
        ..EvalConfig::default()
    };
    let r = eval::run_eval(cfg, rom(), std::future::pending()).await?;
    assert_eq!(r.version, Some(0));
    let b = r.baseline.as_ref().expect("baseline");
    assert_eq!(b.episodes, 4);
    assert!(r.welch.is_some());
    assert!(out.join("report.md").exists());
    Ok(())
}

#[tokio::test]
async fn bad_inputs_get_clear_errors() -> Result<()> {
    let e = eval::parse_stages("1-1,9-9").unwrap_err().to_string();
    assert!(e.contains("unknown stage '9-9'"), "{e}");
    let e = toml::from_str::<EvalConfig>("stages = [\"0-1\"]\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("unknown stage"), "{e}");

    let dir = tempfile::tempdir()?;
    let weights = warpzone_actor::bench::initial_weights(&model(2)).map_err(anyhow::Error::msg)?;
    let wpath = dir.path().join("w.safetensors");
    std::fs::write(&wpath, &weights.safetensors)?;
    let cfg = EvalConfig {
        policy: PolicySource::Checkpoint { path: wpath },
        episodes: 1,
        env: env_cfg(),
        ..EvalConfig::default()
    };
    let e = eval::run_eval(cfg, rom(), std::future::pending())
        .await
        .unwrap_err()
        .to_string();
    assert!(e.contains("5 actions") && e.contains("2 actions"), "{e}");

    let garbage = dir.path().join("g.safetensors");
    std::fs::write(&garbage, b"not weights")?;
    let cfg = EvalConfig {
        policy: PolicySource::Checkpoint { path: garbage },
        episodes: 1,
        env: env_cfg(),
        ..EvalConfig::default()
    };
    let e = eval::run_eval(cfg, rom(), std::future::pending())
        .await
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("neither exported weights nor a learner checkpoint"),
        "{e}"
    );
    Ok(())
}

#[test]
fn the_selection_replays_every_candidate_and_exports_the_best() -> Result<()> {
    use eval::select::{Candidates, SELECTED_FILE, Screening, select};
    use std::sync::atomic::AtomicBool;
    let dir = tempfile::tempdir()?;
    let mut c = Candidates::open(dir.path(), 3)?;
    let mut files = Vec::new();
    for v in 1..=4u64 {
        tch::manual_seed(v as i64);
        let w = warpzone_actor::bench::initial_weights(&model(5)).map_err(anyhow::Error::msg)?;
        files.push(w.safetensors.to_vec());
        // Screening scores rise with the version: 2, 3 and 4 are kept, best first.
        let s = Screening {
            win_rate: 0.0,
            reward_mean: v as f64,
            max_x_mean: 0.0,
        };
        c.offer(v, v * 10, &w.safetensors, s)?;
    }
    assert_eq!(c.versions(), [4, 3, 2]);
    let cfg = EvalConfig {
        env: env_cfg(),
        selection: eval::Selection {
            candidates: 3,
            episodes: 3,
        },
        ..EvalConfig::default()
    };
    let no = AtomicBool::new(false);
    let mut heard = Vec::new();
    let r = select(&cfg, &rom(), dir.path(), 2, &no, |done, all, s| {
        heard.push((done, all, s.candidate.version))
    })?
    .expect("candidates were kept");
    assert_eq!(heard.len(), 3);
    assert!(heard.iter().all(|&(_, all, _)| all == 3));
    let order: Vec<u64> = r.candidates.iter().map(|s| s.candidate.version).collect();
    assert_eq!(order, [4, 3, 2], "screening order");
    assert_eq!((r.episodes, r.seed), (3, cfg.selection_seed()));
    let best = r
        .candidates
        .iter()
        .map(|s| (s.win_rate, s.reward.mean))
        .fold((f64::MIN, f64::MIN), |a, b| if b > a { b } else { a });
    let chosen = r
        .candidates
        .iter()
        .find(|s| s.candidate.version == r.chosen)
        .unwrap();
    assert_eq!((chosen.win_rate, chosen.reward.mean), best);
    assert_eq!(
        std::fs::read(dir.path().join(SELECTED_FILE))?,
        files[r.chosen as usize - 1]
    );
    // The same draws for the same candidates: one thread or two, the same report.
    let again = select(&cfg, &rom(), dir.path(), 1, &no, |_, _, _| {})?.unwrap();
    assert_eq!(again, r);
    // Cancelled before a candidate starts: nothing chosen.
    let stop = AtomicBool::new(true);
    let e = select(&cfg, &rom(), dir.path(), 2, &stop, |_, _, _| {});
    assert!(matches!(e, Err(eval::EvalError::Shutdown)), "{e:?}");
    // A folder without candidates has no selection.
    let empty = tempfile::tempdir()?;
    assert!(select(&cfg, &rom(), empty.path(), 2, &no, |_, _, _| {})?.is_none());
    Ok(())
}
