//! `warpzone env bench`: emulator and pipeline throughput, on one core and on all cores.

use crate::EnvError;
use crate::config::EnvConfig;
use crate::pipeline::MarioEnv;
use crate::smb::{CYCLES_PER_STEP, SmbEnv};
use crate::vec_env::VecEnv;
use std::time::{Duration, Instant};
use warpzone_common::rng::Rng;
use warpzone_emu::Rom;

/// What to measure and for how long.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// Seconds per measurement.
    pub seconds: f64,
    /// Cores for the vectorised run (0: all available).
    pub cores: usize,
    /// Envs per core in the vectorised run.
    pub envs_per_core: usize,
}

impl Default for BenchOptions {
    fn default() -> Self {
        Self {
            seconds: 5.0,
            cores: 0,
            envs_per_core: 2,
        }
    }
}

/// Measured figures; serialises to the JSON line of `--json`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BenchReport {
    /// Raw NES frames/s on one core, drawing every frame (as the peer always does).
    pub frames_per_s: f64,
    /// Raw NES frames/s on one core without drawing (frames a frame skip discards).
    pub frames_per_s_no_render: f64,
    /// Agent steps/s of the default pipeline (skip 4, max-pool, grayscale, 84x84, stack 4)
    /// on one core.
    pub agent_steps_per_s: f64,
    /// NES frames/s inside that pipeline.
    pub pipeline_frames_per_s: f64,
    /// Agent steps/s of the vectorised env on `cores` cores.
    pub agent_steps_per_s_all_cores: f64,
    /// Cores the vectorised run used (all available when the option was 0).
    pub cores: usize,
    /// all-core rate / (one-core rate x cores).
    pub scaling: f64,
}

fn raw(rom: &Rom, seconds: f64, render: bool) -> Result<f64, EnvError> {
    let mut nes = SmbEnv::new(rom, Some("1-1".parse()?))?.into_nes();
    let mut rng = Rng(1);
    let limit = Duration::from_secs_f64(seconds);
    let t0 = Instant::now();
    let mut frames = 0u64;
    while t0.elapsed() < limit {
        for _ in 0..100 {
            nes.set_pad(0, rng.next_u64() as u8);
            nes.run_cycles(CYCLES_PER_STEP, render);
        }
        frames += 100;
    }
    Ok(frames as f64 / t0.elapsed().as_secs_f64())
}

fn pipeline(rom: &Rom, cfg: &EnvConfig, seconds: f64) -> Result<(f64, f64), EnvError> {
    let mut env = MarioEnv::new(rom, cfg.clone())?;
    let n = env.actions().len() as u64;
    let mut rng = Rng(2);
    let limit = Duration::from_secs_f64(seconds);
    let t0 = Instant::now();
    let (mut steps, mut frames) = (0u64, 0u64);
    while t0.elapsed() < limit {
        for _ in 0..25 {
            let s = env.step((rng.next_u64() % n) as usize)?;
            steps += 1;
            if let Some(e) = s.episode {
                frames += e.frames;
                env.reset()?;
            }
        }
    }
    let dt = t0.elapsed().as_secs_f64();
    // Frames of the unfinished episode are not counted; estimate them from the skip.
    let frames = frames.max(steps * cfg.frame_skip as u64);
    Ok((steps as f64 / dt, frames as f64 / dt))
}

fn vectorised(
    rom: &Rom,
    cfg: &EnvConfig,
    cores: usize,
    per_core: usize,
    seconds: f64,
) -> Result<f64, EnvError> {
    let n = cores * per_core.max(1);
    // `cores` threads in all: the caller steps envs too, so none competes for a core.
    let mut venv = VecEnv::new(rom, cfg, n, cores)?;
    let a = venv.action_count() as u64;
    let mut rng = Rng(3);
    let mut actions = vec![0usize; n];
    // The first steps start the helper threads and fault their pages in.
    for _ in 0..10 {
        venv.step(&actions)?;
    }
    let limit = Duration::from_secs_f64(seconds);
    let t0 = Instant::now();
    let mut steps = 0u64;
    while t0.elapsed() < limit {
        for x in actions.iter_mut() {
            *x = (rng.next_u64() % a) as usize;
        }
        venv.step(&actions)?;
        steps += n as u64;
    }
    Ok(steps as f64 / t0.elapsed().as_secs_f64())
}

/// Runs every measurement; `progress` hears a line before each.
pub fn run(
    rom: &Rom,
    opts: &BenchOptions,
    mut progress: impl FnMut(&str),
) -> Result<BenchReport, EnvError> {
    let cores = if opts.cores == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        opts.cores
    };
    let cfg = EnvConfig::default();
    progress("raw emulation, drawing every frame (1 core)");
    let frames_per_s = raw(rom, opts.seconds, true)?;
    progress("raw emulation, no drawing (1 core)");
    let frames_per_s_no_render = raw(rom, opts.seconds, false)?;
    progress("pipeline: skip 4, max-pool, grayscale, 84x84, stack 4 (1 core)");
    let (agent_steps_per_s, pipeline_frames_per_s) = pipeline(rom, &cfg, opts.seconds)?;
    progress(&format!(
        "vectorised pipeline ({cores} cores, {} envs)",
        cores * opts.envs_per_core
    ));
    let all = vectorised(rom, &cfg, cores, opts.envs_per_core, opts.seconds)?;
    Ok(BenchReport {
        frames_per_s,
        frames_per_s_no_render,
        agent_steps_per_s,
        pipeline_frames_per_s,
        agent_steps_per_s_all_cores: all,
        cores,
        scaling: all / (agent_steps_per_s * cores as f64),
    })
}
