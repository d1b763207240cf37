//! Evolution works: with MarI/O's constants, NEAT solves XOR (every case within 0.05 of its
//! target, which needs a hidden node), and selection on the XOR fitness does it faster than
//! the same pool fed fitnesses that ignore the task.

use warpzone_neat::{Genome, NeatConfig, Network, NodeKind, Pool};

const CASES: [([f32; 2], f32); 4] = [
    ([0.0, 0.0], 0.0),
    ([0.0, 1.0], 1.0),
    ([1.0, 0.0], 1.0),
    ([1.0, 1.0], 0.0),
];
const POPULATION: usize = 150;
const BUDGET: u64 = 100;

/// Outputs in (-1, 1) are read as (o + 1) / 2; fitness is the classic (4 - total error)^2.
fn score(genome: &Genome) -> (f64, bool) {
    let mut net = Network::from_genome(genome);
    let mut out = [0.0f32];
    let mut error = 0.0f64;
    let mut solved = true;
    for (inputs, target) in CASES {
        net.activate(&inputs, &mut out).unwrap();
        let e = f64::from(((out[0] + 1.0) / 2.0 - target).abs());
        error += e;
        solved &= e < 0.05;
    }
    ((4.0 - error).powi(2), solved)
}

/// The generation and genome that first solve XOR within `BUDGET` generations. `blind`
/// reports a fitness derived from the genome id alone instead of the XOR score.
fn solve(seed: u64, blind: bool) -> Option<(u64, Genome)> {
    let config = NeatConfig {
        population: POPULATION,
        ..NeatConfig::default()
    };
    let mut pool = Pool::new(config, 2, 1, seed).unwrap();
    while pool.generation() < BUDGET {
        let mut scores = Vec::with_capacity(POPULATION);
        for m in pool.genomes() {
            let (fitness, solved) = score(&m.genome);
            if solved {
                return Some((pool.generation(), m.genome.clone()));
            }
            let noise = (m.id.wrapping_mul(2_654_435_761) % 1000) as f64;
            scores.push((m.id, if blind { noise } else { fitness }));
        }
        for (id, fitness) in scores {
            pool.set_fitness(id, fitness).unwrap();
        }
        let stats = pool.next_generation().unwrap();
        assert!(stats.best_ever_fitness >= stats.max_fitness);
    }
    None
}

#[test]
fn xor_is_solved_and_selection_beats_blind_fitness() {
    let mut guided_total = 0;
    let mut blind_total = 0;
    for seed in 0..5 {
        let (generation, genome) = solve(seed, false)
            .unwrap_or_else(|| panic!("seed {seed}: xor unsolved in {BUDGET} generations"));
        let (fitness, _) = score(&genome);
        assert!(fitness > (4.0f64 - 0.2).powi(2), "seed {seed}: {fitness}");
        let hidden = genome.nodes().iter().filter(|n| n.kind == NodeKind::Hidden);
        assert!(hidden.count() > 0, "xor is not linearly separable");
        guided_total += generation;
        blind_total += solve(seed, true).map_or(BUDGET, |(g, _)| g);
    }
    assert!(
        guided_total * 2 < blind_total,
        "selection took {guided_total} generations over 5 seeds, blind search {blind_total}"
    );
}
