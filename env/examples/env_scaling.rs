//! `cargo run -p warpzone-env --release --example env_scaling [ROM] [SECONDS] [ROUNDS]`:
//! how the vectorised env scales over the cores, next to the same work done by one
//! process per core, in one run and interleaved so that both see the same machine load.
//!
//! Each round measures the default pipeline (skip 4, max-pool, gray, 84x84, stack 4):
//! one env on one thread (the single-core rate), then one process per core each stepping
//! two envs on its own (the multi-process rate), then one `VecEnv` with two envs per core
//! on all cores (the in-process rate). Scaling is rate / (single-core rate x cores).

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use warpzone_env::{EnvConfig, MarioEnv, VecEnv};

fn mix(x: &mut u64) -> u64 {
    *x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Agent steps/s of `envs` envs stepped in turn on this thread.
fn alone(
    rom: &warpzone_emu::Rom,
    envs: usize,
    secs: f64,
    seed: u64,
) -> Result<f64, Box<dyn std::error::Error>> {
    let mut es = (0..envs)
        .map(|i| {
            MarioEnv::new(
                rom,
                EnvConfig {
                    seed: seed + i as u64,
                    ..EnvConfig::default()
                },
            )
        })
        .collect::<Result<Vec<_>, _>>()?;
    let a = es[0].actions().len() as u64;
    let mut r = seed;
    let t0 = Instant::now();
    let mut n = 0u64;
    while t0.elapsed() < Duration::from_secs_f64(secs) {
        for e in es.iter_mut() {
            if e.step((mix(&mut r) % a) as usize)?.done() {
                e.reset()?;
            }
            n += 1;
        }
    }
    Ok(n as f64 / t0.elapsed().as_secs_f64())
}

fn vectorised(
    rom: &warpzone_emu::Rom,
    cores: usize,
    secs: f64,
) -> Result<f64, Box<dyn std::error::Error>> {
    let n = 2 * cores;
    let mut v = VecEnv::new(rom, &EnvConfig::default(), n, cores)?;
    let a = v.action_count() as u64;
    let mut r = 3;
    let mut actions = vec![0; n];
    let t0 = Instant::now();
    let mut k = 0u64;
    while t0.elapsed() < Duration::from_secs_f64(secs) {
        for x in actions.iter_mut() {
            *x = (mix(&mut r) % a) as usize;
        }
        v.step(&actions)?;
        k += n as u64;
    }
    Ok(k as f64 / t0.elapsed().as_secs_f64())
}

fn spread(xs: &[f64]) -> String {
    let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = xs.iter().copied().fold(0.0, f64::max);
    let mean = xs.iter().sum::<f64>() / xs.len() as f64;
    format!("{mean:.3} (min {lo:.3}, max {hi:.3})")
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().map(String::as_str) == Some("--child") {
        // One process of the multi-process measurement: ROM, seconds, seed.
        let rom = warpzone_emu::Rom::from_bytes(&std::fs::read(&args[1])?)?;
        let rate = alone(&rom, 2, args[2].parse()?, args[3].parse()?)?;
        println!("{rate}");
        return Ok(());
    }
    let path = args
        .first()
        .cloned()
        .unwrap_or_else(|| ".assets/super-mario-bros.nes".to_owned());
    let secs: f64 = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(3.0);
    let rounds: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(3);
    let rom = warpzone_emu::Rom::from_bytes(&std::fs::read(&path)?)?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let exe = std::env::current_exe()?;
    let (mut procs, mut inproc) = (vec![], vec![]);
    for round in 0..rounds {
        let single = alone(&rom, 1, secs, 1)?;
        let children = (0..cores)
            .map(|c| {
                Command::new(&exe)
                    .args([
                        "--child",
                        &path,
                        &secs.to_string(),
                        &(10 * c + 1).to_string(),
                    ])
                    .stdout(Stdio::piped())
                    .spawn()
            })
            .collect::<Result<Vec<_>, _>>()?;
        let mut multi = 0.0;
        for c in children {
            let out = c.wait_with_output()?;
            multi += String::from_utf8_lossy(&out.stdout).trim().parse::<f64>()?;
        }
        let vec = vectorised(&rom, cores, secs)?;
        let (sp, sv) = (
            multi / (single * cores as f64),
            vec / (single * cores as f64),
        );
        println!(
            "round {round}: single {single:.0}/s; {cores} processes {multi:.0}/s (scaling {sp:.3}); \
             VecEnv {cores} threads {vec:.0}/s (scaling {sv:.3}); in-process / processes {:.3}",
            vec / multi
        );
        procs.push(sp);
        inproc.push(sv);
    }
    println!("scaling, {cores} processes: {}", spread(&procs));
    println!("scaling, VecEnv:      {}", spread(&inproc));
    Ok(())
}
