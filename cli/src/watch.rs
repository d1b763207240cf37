//! Watching a trained agent without repeating its preset by hand: `eval --run RUN_DIR` and
//! `play --run RUN_DIR` read the run's own config.toml and pick the weights it scored best
//! (the same choice the experiment runner makes, [`pick_checkpoint`]).

use crate::config::RunConfig;
use crate::env_cmd::load_rom;
use crate::experiment::runner::pick_checkpoint;
use crate::rt::{runtime, shutdown_signal};
use anyhow::{Context, Result, bail};
use clap::Args;
use std::path::{Path, PathBuf};
use warpzone_actor::eval::{Baseline, EvalConfig, PolicySource, parse_stages};

/// The resolved config.toml of the run directory `run`.
pub fn read_run_config(run: &Path) -> Result<RunConfig> {
    let config = run.join("config.toml");
    if !config.is_file() {
        bail!(
            "{} is not a run directory (no config.toml): pass a folder that `warpzone train` or `warpzone experiment run` made, e.g. runs/<name>",
            run.display()
        );
    }
    RunConfig::read(&config).with_context(|| format!("cannot read the run's {}", config.display()))
}

/// A run's evaluation config with the weights it scored best: the run's own env, model and
/// epsilon; nothing sent to a learner, no continuous mode.
pub fn run_eval_config(run: &Path) -> Result<EvalConfig> {
    let cfg = read_run_config(run)?;
    let Some((path, note)) = pick_checkpoint(run) else {
        bail!(
            "{} has no weights yet (no eval/best.safetensors and nothing in checkpoints/): train it longer, or continue it with `warpzone train --resume {}`",
            run.display(),
            run.display()
        );
    };
    if let Some(n) = note {
        eprintln!("{n}: {}", path.display());
    }
    let mut e = cfg.eval;
    e.policy = PolicySource::Checkpoint { path };
    e.report_to_learner = false;
    e.continuous = None;
    Ok(e)
}

#[derive(Args, Debug)]
pub struct PlayArgs {
    /// The run to watch: a folder made by `warpzone train` or `warpzone experiment run`.
    #[arg(long, value_name = "RUN_DIR")]
    run: PathBuf,
    /// GIF to write (default: play.gif, unless only --mp4 is given).
    #[arg(long)]
    gif: Option<PathBuf>,
    /// MP4 to write as well, with ffmpeg (it must be on the PATH; Debian: apt-get install ffmpeg).
    #[arg(long)]
    mp4: Option<PathBuf>,
    /// Episodes to play; the recording shows the one with the highest return.
    #[arg(long, default_value_t = 1)]
    episodes: usize,
    /// Probability of a random action (default: the run's eval.epsilon).
    #[arg(long)]
    epsilon: Option<f64>,
    /// Stage to play instead of the run's, e.g. 1-2.
    #[arg(long)]
    stage: Option<String>,
}

/// `warpzone play`: plays the run's best weights and writes the best episode as GIF / MP4.
pub fn play(rom: Option<&Path>, a: &PlayArgs) -> Result<()> {
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if a.mp4.is_some() && !has_ffmpeg() {
        bail!(
            "--mp4 needs ffmpeg on the PATH: install it (Debian: apt-get install ffmpeg), or write only a GIF with --gif"
        );
    }
    let gif = match (&a.gif, &a.mp4) {
        (Some(g), _) => Some(g.clone()),
        (None, None) => Some(PathBuf::from("play.gif")),
        (None, Some(_)) => None,
    };
    let mut e = run_eval_config(&a.run)?;
    e.episodes = a.episodes;
    e.record = true;
    e.baseline = Baseline::None;
    if let Some(x) = a.epsilon {
        e.epsilon = x;
    }
    if let Some(s) = &a.stage {
        e.stages = parse_stages(s)?;
    }
    let out = a.run.join("play");
    e.out_dir = Some(out.clone());
    let rom = load_rom(rom)?;
    let r = runtime()?
        .block_on(async { warpzone_actor::eval::run_eval(e, rom, shutdown_signal()).await })?;
    let best = out.join("best.gif");
    if let Some(g) = &gif {
        std::fs::copy(&best, g)
            .with_context(|| format!("cannot copy {} to {}", best.display(), g.display()))?;
    }
    if let Some(m) = &a.mp4 {
        gif_to_mp4(&best, m)?;
    }
    let written: Vec<String> = gif
        .iter()
        .chain(a.mp4.iter())
        .map(|p| p.display().to_string())
        .collect();
    println!(
        "{} episodes: max x {:.0}, flags {} of {}; wrote {} (report in {})",
        r.episodes,
        r.max_x.mean,
        r.flags,
        r.episodes,
        written.join(" and "),
        out.display()
    );
    Ok(())
}

fn has_ffmpeg() -> bool {
    std::process::Command::new("ffmpeg")
        .arg("-version")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// H.264 in yuv420p, which every player takes; that needs even dimensions.
fn gif_to_mp4(gif: &Path, mp4: &Path) -> Result<()> {
    let out = std::process::Command::new("ffmpeg")
        .args(["-y", "-loglevel", "error", "-i"])
        .arg(gif)
        .args([
            "-movflags",
            "+faststart",
            "-pix_fmt",
            "yuv420p",
            "-vf",
            "scale=trunc(iw/2)*2:trunc(ih/2)*2",
        ])
        .arg(mp4)
        .output()
        .context("cannot run ffmpeg")?;
    if !out.status.success() {
        bail!(
            "ffmpeg could not convert {} to {}: {}",
            gif.display(),
            mp4.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(())
}
