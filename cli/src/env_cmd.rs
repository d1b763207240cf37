//! `warpzone env ...`: environment tools.

use anyhow::{Context, Result};
use clap::Args;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use warpzone_env::{ActionSet, Stage};

/// Loads, verifies and parses the ROM, printing a warning for a foreign dump.
pub fn load_rom(explicit: Option<&Path>) -> Result<warpzone_emu::Rom> {
    let v = warpzone_common::rom::locate(explicit)?;
    if let Some(w) = &v.warning {
        tracing::warn!("{w}");
    }
    warpzone_emu::Rom::from_bytes(&v.bytes)
        .with_context(|| format!("cannot load ROM {}", v.path.display()))
}

/// Parses `--action-set`: a built-in name or a JSON list of button combinations.
pub fn parse_action_set(s: &str) -> Result<ActionSet> {
    if s.trim_start().starts_with('[') {
        let combos: Vec<Vec<String>> = serde_json::from_str(s).with_context(|| {
            format!("--action-set '{s}' is not a JSON list of button lists, e.g. [[\"right\"],[\"right\",\"A\"]]")
        })?;
        Ok(ActionSet::from_combos("custom", &combos)?)
    } else {
        Ok(ActionSet::named(s)?)
    }
}

/// Parses `--stage`: W-S, or `full` for the full game.
pub fn parse_stage(s: &str) -> Result<Option<Stage>> {
    if s == "full" {
        Ok(None)
    } else {
        Ok(Some(s.parse()?))
    }
}

#[derive(Args, Debug)]
pub struct TraceArgs {
    /// Stage as W-S (1-1 .. 8-4), or `full` for the full game.
    #[arg(long, default_value = "1-1")]
    stage: String,
    /// right-only, simple, complex, right-jump, neat-14, or a JSON list of button lists.
    #[arg(long, default_value = "simple")]
    action_set: String,
    /// NES steps per action line (rewards sum, the last step's info is printed).
    #[arg(long, default_value_t = 1)]
    frame_skip: u32,
    /// File of action indices, one per line (default: standard input).
    #[arg(long)]
    input: Option<PathBuf>,
}

pub fn trace(rom: Option<&Path>, a: &TraceArgs) -> Result<()> {
    let rom = load_rom(rom)?;
    let opts = warpzone_env::trace::TraceOptions {
        stage: parse_stage(&a.stage)?,
        actions: parse_action_set(&a.action_set)?,
        frame_skip: a.frame_skip,
    };
    let input: Box<dyn BufRead> = match &a.input {
        Some(p) => Box::new(std::io::BufReader::new(
            std::fs::File::open(p)
                .with_context(|| format!("cannot open --input {}", p.display()))?,
        )),
        None => Box::new(std::io::stdin().lock()),
    };
    let stdout = std::io::stdout().lock();
    warpzone_env::trace::run(&rom, &opts, input, std::io::BufWriter::new(stdout))?;
    Ok(())
}

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Seconds per measurement.
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    /// Cores for the vectorised run (0: all).
    #[arg(long, default_value_t = 0)]
    cores: usize,
    /// Envs per core in the vectorised run.
    #[arg(long, default_value_t = 2)]
    envs_per_core: usize,
    /// Print a JSON object as the last line.
    #[arg(long)]
    json: bool,
}

pub fn bench(rom: Option<&Path>, a: &BenchArgs) -> Result<()> {
    if a.seconds.is_nan() || a.seconds <= 0.0 {
        anyhow::bail!("--seconds must be positive");
    }
    let rom = load_rom(rom)?;
    let opts = warpzone_env::bench::BenchOptions {
        seconds: a.seconds,
        cores: a.cores,
        envs_per_core: a.envs_per_core,
    };
    let r = warpzone_env::bench::run(&rom, &opts, |what| {
        eprintln!("measuring {what} for {}s", a.seconds)
    })?;
    println!(
        "raw emulation, drawing:    {:>10.0} frames/s (1 core)",
        r.frames_per_s
    );
    println!(
        "raw emulation, no drawing: {:>10.0} frames/s (1 core)",
        r.frames_per_s_no_render
    );
    println!(
        "pipeline:                  {:>10.0} agent steps/s ({:.0} frames/s, 1 core)",
        r.agent_steps_per_s, r.pipeline_frames_per_s
    );
    println!(
        "vectorised pipeline:       {:>10.0} agent steps/s ({} cores, scaling {:.2})",
        r.agent_steps_per_s_all_cores, r.cores, r.scaling
    );
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    }
    Ok(())
}
