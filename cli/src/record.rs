//! `warpzone env play` / `env record`: run a policy or an action file and write a GIF of
//! the run and a PNG of its last frame, so a person can look.

use crate::env_cmd::{load_rom, parse_action_set, parse_stage};
use anyhow::{Context, Result};
use clap::Args;
use std::path::{Path, PathBuf};
use warpzone_env::SmbEnv;
use warpzone_env::media;

#[derive(Args, Debug)]
pub struct RecordArgs {
    /// Stage as W-S, or `full`.
    #[arg(long, default_value = "1-1")]
    stage: String,
    /// right-only, simple, complex, right-jump, neat-14, or a JSON list of button lists.
    #[arg(long, default_value = "simple")]
    action_set: String,
    /// NES frames per action.
    #[arg(long, default_value_t = 4)]
    frame_skip: u32,
    /// Action indices, one per line (`record`); `play` without it acts at random.
    #[arg(long)]
    input: Option<PathBuf>,
    /// Stop after this many actions (or at the end of the first episode or the input).
    #[arg(long, default_value_t = 2000)]
    max_steps: u32,
    /// Seed of the random policy.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// GIF to write.
    #[arg(long, default_value = "run.gif")]
    gif: PathBuf,
    /// PNG screenshot of the last frame.
    #[arg(long, default_value = "run.png")]
    png: PathBuf,
    /// Keep one NES frame in this many in the GIF (3: 20 frames/s).
    #[arg(long, default_value_t = 3)]
    every: u32,
}

pub fn run(rom: Option<&Path>, a: &RecordArgs, require_input: bool) -> Result<()> {
    if require_input && a.input.is_none() {
        anyhow::bail!(
            "`env record` needs --input FILE with one action index per line (or use `env play` for a random policy)"
        );
    }
    if a.every == 0 || a.frame_skip == 0 {
        anyhow::bail!("--every and --frame-skip must be at least 1");
    }
    let rom = load_rom(rom)?;
    let actions = parse_action_set(&a.action_set)?;
    let mut env = SmbEnv::new(&rom, parse_stage(&a.stage)?)?;
    env.reset();
    let script: Option<Vec<usize>> = match &a.input {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read --input {}", p.display()))?;
            let mut v = Vec::new();
            for (n, l) in text.lines().enumerate() {
                let l = l.trim();
                if l.is_empty() || l.starts_with('#') {
                    continue;
                }
                v.push(l.parse().with_context(|| {
                    format!("--input line {}: '{l}' is not an action index", n + 1)
                })?);
            }
            Some(v)
        }
        None => None,
    };
    let mut rng = a
        .seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut frames = vec![env.frame().to_vec()];
    let mut nes_frames = 0u64;
    let (mut total, mut steps, mut max_x) = (0.0f32, 0u32, 0u32);
    'outer: for step in 0..a.max_steps as usize {
        let action = match &script {
            Some(s) => match s.get(step) {
                Some(&x) => x,
                None => break,
            },
            None => {
                rng = rng
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((rng >> 33) % actions.len() as u64) as usize
            }
        };
        let pad = actions.pad(action)?;
        for _ in 0..a.frame_skip {
            let o = env.step(pad, true)?;
            total += o.reward;
            max_x = max_x.max(o.info.x_pos);
            nes_frames += 1;
            if nes_frames.is_multiple_of(a.every as u64) {
                frames.push(env.frame().to_vec());
            }
            if o.done {
                steps += 1;
                break 'outer;
            }
        }
        steps += 1;
    }
    let delay = ((a.every as f64 * 100.0 / 60.0).round() as u16).max(2);
    let create = |p: &Path| {
        std::fs::File::create(p)
            .map(std::io::BufWriter::new)
            .with_context(|| format!("cannot create {}", p.display()))
    };
    media::write_gif(create(&a.gif)?, &frames, delay)?;
    media::write_png(create(&a.png)?, env.frame())?;
    println!(
        "{steps} actions, {nes_frames} frames, return {total}, max x_pos {max_x}: wrote {} ({} frames) and {}",
        a.gif.display(),
        frames.len(),
        a.png.display()
    );
    Ok(())
}
