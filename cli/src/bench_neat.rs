//! `warpzone bench neat`: genome evaluations per second of one actor thread on a generation
//! file, the same file `scripts/bench/neat_peer.py` scores with neat-python on
//! gym-super-mario-bros 7.4.0; with `--out`, one JSON line per genome so the two runs'
//! fitnesses can be compared genome by genome.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;

use crate::config::{ConfigArgs, RunConfig};
use crate::env_cmd::load_rom;

#[derive(Args, Debug)]
pub struct BenchNeatArgs {
    #[command(flatten)]
    config: ConfigArgs,
    /// A generation to score: a NEAT pool as JSON (a run's checkpoints/neat-pool.json, or
    /// `cargo run -p warpzone-neat --example generation -- FILE`).
    #[arg(long, value_name = "FILE")]
    generation: PathBuf,
    /// Score only the first N genomes.
    #[arg(long)]
    limit: Option<usize>,
    /// Envs played side by side on the one thread (default: the config's actor.num_envs).
    #[arg(long)]
    envs: Option<usize>,
    /// Write one JSON line per genome here: genome_id, fitness, max_x, frames, flag, steps.
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Print a JSON object as the last line.
    #[arg(long)]
    json: bool,
}

pub fn bench_neat(rom: Option<&Path>, a: &BenchNeatArgs) -> Result<()> {
    let cfg = RunConfig::load(&a.config, Some("neat-1-1"))?;
    let text = std::fs::read_to_string(&a.generation)
        .with_context(|| format!("cannot read --generation {}", a.generation.display()))?;
    let pool = warpzone_neat::Pool::from_json(&text).with_context(|| {
        format!(
            "--generation {} is not a NEAT pool: pass a neat-pool.json or the generation example's output",
            a.generation.display()
        )
    })?;
    let inputs = cfg.learner.model.obs.len();
    if pool.num_inputs() != inputs || pool.num_outputs() != cfg.learner.model.num_actions {
        bail!(
            "the pool's genomes have {} inputs and {} outputs, the env gives {inputs} and {}: score it with the preset it was evolved for",
            pool.num_inputs(),
            pool.num_outputs(),
            cfg.learner.model.num_actions
        );
    }
    let mut genomes: Vec<(u64, warpzone_neat::Genome)> = pool
        .genomes()
        .iter()
        .map(|m| (m.id, m.genome.clone()))
        .collect();
    genomes.truncate(a.limit.unwrap_or(usize::MAX));
    let n = genomes.len();
    let mut actor = cfg.actor.clone();
    if let Some(e) = a.envs {
        actor.num_envs = e;
    }
    // The peer script plays each genome's own actions, and the comparison is genome by
    // genome: no exploration noise here, whatever the preset trains with.
    let acting = warpzone_actor::NeatActing {
        rules: warpzone_policy::neat::EvaluationRules {
            epsilon: 0.0,
            ..cfg.learner.neat.evaluation.clone()
        },
        encoding: cfg.learner.neat.encoding,
    };
    let rom = load_rom(rom)?;
    eprintln!(
        "scoring {n} genomes of generation {} on one thread, {} envs side by side",
        pool.generation(),
        actor.num_envs
    );
    let t = Instant::now();
    let results = warpzone_actor::neat::score_genomes(&actor, acting, &rom, genomes)?;
    let secs = t.elapsed().as_secs_f64().max(1e-9);
    let frames: u64 = results.iter().map(|r| r.frames).sum();
    let mut fit: Vec<f64> = results.iter().map(|r| r.fitness).collect();
    fit.sort_by(f64::total_cmp);
    let flags = results.iter().filter(|r| r.flag).count();
    println!(
        "{n} genomes in {secs:.2} s: {:.1} genome evaluations/s, {:.0} env frames/s; fitness min {:.1}, median {:.1}, max {:.1}; {} above 0, {flags} flags",
        n as f64 / secs,
        frames as f64 / secs,
        fit.first().copied().unwrap_or(0.0),
        fit.get(fit.len() / 2).copied().unwrap_or(0.0),
        fit.last().copied().unwrap_or(0.0),
        fit.iter().filter(|&&f| f > 0.0).count()
    );
    if let Some(path) = &a.out {
        let mut f = std::io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("cannot create --out {}", path.display()))?,
        );
        for r in &results {
            let line = serde_json::json!({
                "genome_id": r.genome_id,
                "fitness": r.fitness,
                "max_x": r.max_x,
                "frames": r.frames,
                "flag": r.flag,
                "steps": r.steps,
            });
            writeln!(f, "{line}")?;
        }
        f.flush()?;
    }
    if a.json {
        let line = serde_json::json!({
            "evals_per_s": n as f64 / secs,
            "frames_per_s": frames as f64 / secs,
            "genomes": n,
            "seconds": secs,
        });
        println!("{line}");
    }
    Ok(())
}
