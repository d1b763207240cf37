//! Writes a NEAT generation file for evaluation benchmarks (scripts/bench/neat_peer.py):
//!
//! `cargo run -p warpzone-neat --example generation -- OUT.json [--population 300]
//! [--generations 5] [--seed 1]`
//!
//! Makes a pool of 208 inputs (the 13x16 tiles grid) and 14 outputs (the `neat-14` action
//! set), then for each of `--generations` generations gives every genome a made-up fitness
//! (a deterministic draw from the seed and the genome id) and breeds the next one, so the
//! genomes carry the links and hidden nodes a few real generations would. The file holds
//! `Pool::to_json()` of the last, unscored generation.

use warpzone_common::rng::Rng;
use warpzone_neat::{NeatConfig, Pool};

const NUM_INPUTS: usize = 208;
const NUM_OUTPUTS: usize = 14;

struct Args {
    out: String,
    population: usize,
    generations: u64,
    seed: u64,
}

fn usage() -> ! {
    eprintln!("usage: generation OUT.json [--population 300] [--generations 5] [--seed 1]");
    std::process::exit(2);
}

fn parse() -> Args {
    let mut out = None;
    let mut population = NeatConfig::default().population;
    let mut generations = 5;
    let mut seed = 1;
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = |name: &str| -> u64 {
            let v = args.next().unwrap_or_else(|| usage());
            v.parse()
                .unwrap_or_else(|_| panic!("{name} takes a whole number, not {v:?}"))
        };
        match arg.as_str() {
            "--population" => population = value("--population") as usize,
            "--generations" => generations = value("--generations"),
            "--seed" => seed = value("--seed"),
            "-h" | "--help" => usage(),
            s if s.starts_with("--") => usage(),
            _ if out.is_none() => out = Some(arg),
            _ => usage(),
        }
    }
    Args {
        out: out.unwrap_or_else(|| usage()),
        population,
        generations,
        seed,
    }
}

/// A fitness in [0, 1000) from the seed, the generation and the genome id alone, so the
/// same arguments always breed the same pool.
fn made_up_fitness(seed: u64, generation: u64, id: u64) -> f64 {
    let mut rng =
        Rng::new(seed ^ generation.wrapping_mul(0xA24B_AED4_963E_E407) ^ id.rotate_left(32));
    rng.next_u64();
    (rng.next_f64() * 1000.0).floor()
}

fn main() {
    let args = parse();
    let config = NeatConfig {
        population: args.population,
        ..NeatConfig::default()
    };
    let mut pool = Pool::new(config, NUM_INPUTS, NUM_OUTPUTS, args.seed)
        .unwrap_or_else(|e| panic!("cannot make the pool: {e}"));
    for _ in 0..args.generations {
        let generation = pool.generation();
        let ids: Vec<u64> = pool.genomes().iter().map(|m| m.id).collect();
        for id in ids {
            pool.set_fitness(id, made_up_fitness(args.seed, generation, id))
                .unwrap_or_else(|e| panic!("cannot score genome {id}: {e}"));
        }
        let stats = pool
            .next_generation()
            .unwrap_or_else(|e| panic!("cannot breed generation {generation}: {e}"));
        eprintln!(
            "generation {}: {} species, max fitness {}",
            stats.generation, stats.num_species, stats.max_fitness
        );
    }
    let (mut links, mut enabled, mut hidden) = (0usize, 0usize, 0usize);
    for m in pool.genomes() {
        links += m.genome.connections().len();
        enabled += m.genome.connections().iter().filter(|c| c.enabled).count();
        hidden += m.genome.nodes().len() - NUM_INPUTS - 1 - NUM_OUTPUTS;
    }
    let n = pool.genomes().len().max(1) as f64;
    let json = pool
        .to_json()
        .unwrap_or_else(|e| panic!("cannot serialise the pool: {e}"));
    std::fs::write(&args.out, json).unwrap_or_else(|e| panic!("cannot write {}: {e}", args.out));
    eprintln!(
        "wrote {}: generation {}, {} genomes, {} species; per genome {:.1} links ({:.1} enabled), {:.2} hidden nodes",
        args.out,
        pool.generation(),
        pool.genomes().len(),
        pool.species().len(),
        links as f64 / n,
        enabled as f64 / n,
        hidden as f64 / n
    );
}
