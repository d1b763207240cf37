//! The pool's contract: exact population sizes, speciation invariants, fitness reporting
//! rules, determinism, best-ever tracking and generation statistics.

use proptest::prelude::*;
use warpzone_neat::{NeatConfig, NeatError, Network, Pool, compatibility_distance};

fn config(population: usize) -> NeatConfig {
    NeatConfig {
        population,
        ..NeatConfig::default()
    }
}

/// A fitness that depends on the genome's content only, so it is reproducible.
fn fitness_of(pool: &Pool, id: u64) -> f64 {
    let g = &pool.genome(id).unwrap().genome;
    let mut net = Network::from_genome(g);
    let mut out = vec![0.0; net.num_outputs()];
    let inputs: Vec<f32> = (0..net.num_inputs())
        .map(|i| i as f32 * 0.25 - 0.5)
        .collect();
    net.activate(&inputs, &mut out).unwrap();
    out.iter().map(|&v| f64::from(v)).sum::<f64>() + g.connections().len() as f64 * 0.01
}

fn score_all(pool: &mut Pool) {
    let ids: Vec<u64> = pool.pending().collect();
    for id in ids {
        let f = fitness_of(pool, id);
        pool.set_fitness(id, f).unwrap();
    }
}

fn check_invariants(pool: &Pool) {
    let c = pool.config();
    assert_eq!(pool.genomes().len(), c.population);
    let ids: Vec<u64> = pool.genomes().iter().map(|m| m.id).collect();
    assert!(
        ids.windows(2).all(|w| w[0] < w[1]),
        "ids unique and ascending"
    );
    for m in pool.genomes() {
        let homes: Vec<_> = pool
            .species()
            .iter()
            .filter(|s| s.id == m.species)
            .collect();
        assert_eq!(homes.len(), 1, "genome {} is in exactly one species", m.id);
        let d = compatibility_distance(&m.genome, &homes[0].representative, c);
        assert!(
            d < c.delta_threshold,
            "genome {} is {d} from its representative",
            m.id
        );
        assert_eq!(m.genome.num_inputs(), pool.num_inputs());
    }
    for s in pool.species() {
        assert!(
            pool.genomes().iter().any(|m| m.species == s.id),
            "species {} empty",
            s.id
        );
    }
}

#[test]
fn population_size_is_exact_every_generation_even_for_tiny_pools() {
    for population in [2, 3, 5, 31] {
        let mut pool = Pool::new(config(population), 3, 2, population as u64).unwrap();
        for generation in 0..12 {
            check_invariants(&pool);
            assert_eq!(pool.generation(), generation);
            score_all(&mut pool);
            let stats = pool.next_generation().unwrap();
            assert_eq!(stats.generation, generation);
            assert_eq!(
                stats.species.iter().map(|s| s.size).sum::<usize>(),
                population
            );
            assert_eq!(stats.num_species, stats.species.len());
        }
        check_invariants(&pool);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]

    #[test]
    fn speciation_invariants_hold_for_any_seed(seed in any::<u64>(), population in 2usize..40) {
        let mut pool = Pool::new(config(population), 4, 3, seed).unwrap();
        for _ in 0..4 {
            check_invariants(&pool);
            score_all(&mut pool);
            pool.next_generation().unwrap();
        }
        check_invariants(&pool);
    }
}

#[test]
fn stats_summarise_the_finished_generation() {
    let mut pool = Pool::new(config(40), 3, 2, 11).unwrap();
    score_all(&mut pool);
    let scores: Vec<f64> = pool.genomes().iter().map(|m| m.fitness.unwrap()).collect();
    let before = pool.clone();
    let stats = pool.next_generation().unwrap();
    let max = scores.iter().copied().fold(f64::MIN, f64::max);
    let mean = scores.iter().sum::<f64>() / scores.len() as f64;
    assert_eq!(stats.max_fitness, max);
    assert!((stats.mean_fitness - mean).abs() < 1e-12);
    assert_eq!(stats.best_ever_fitness, max);
    for s in &stats.species {
        let mine: Vec<f64> = before
            .genomes()
            .iter()
            .filter(|m| m.species == s.id)
            .map(|m| m.fitness.unwrap())
            .collect();
        assert_eq!(s.size, mine.len());
        assert_eq!(s.max_fitness, mine.iter().copied().fold(f64::MIN, f64::max));
    }
}

#[test]
fn fitness_reports_are_checked() {
    let mut pool = Pool::new(config(10), 2, 1, 5).unwrap();
    let id = pool.genomes()[3].id;
    let m = pool.set_fitness(9_999, 1.0).unwrap_err().to_string();
    assert!(m.starts_with("genome 9999 is not in generation 0"), "{m}");
    for bad in [f64::NAN, f64::INFINITY] {
        let e = pool.set_fitness(id, bad).unwrap_err();
        assert!(matches!(e, NeatError::NonFiniteFitness { .. }), "{e}");
    }
    pool.set_fitness(id, 2.5).unwrap();
    pool.set_fitness(id, 2.5).unwrap();
    let m = pool.set_fitness(id, 3.0).unwrap_err().to_string();
    assert!(m.contains("already has fitness 2.5, refusing 3"), "{m}");
    assert!(!pool.is_generation_complete());
    assert_eq!(pool.pending().count(), 9);
    let before = pool.clone();
    let m = pool.next_generation().unwrap_err().to_string();
    assert!(
        m.starts_with("9 of 10 genomes of generation 0 have no fitness"),
        "{m}"
    );
    assert_eq!(pool, before, "a refused step changes nothing");
    score_all(&mut pool);
    assert!(pool.is_generation_complete());
    pool.next_generation().unwrap();
    let m = pool.set_fitness(id, 1.0).unwrap_err().to_string();
    assert!(m.contains("is not in generation 1"), "{m}");
}

#[test]
fn bad_construction_is_refused() {
    let m = Pool::new(config(1), 2, 1, 0).unwrap_err().to_string();
    assert!(m.contains("neat.population is 1"), "{m}");
    let m = Pool::new(config(10), 0, 1, 0).unwrap_err().to_string();
    assert!(m.starts_with("num_inputs is 0"), "{m}");
    let m = Pool::new(config(10), 2, 0, 0).unwrap_err().to_string();
    assert!(m.starts_with("num_outputs is 0"), "{m}");
    let small = NeatConfig {
        max_nodes: 5,
        ..config(10)
    };
    let m = Pool::new(small, 4, 2, 0).unwrap_err().to_string();
    assert!(m.contains("max_nodes"), "{m}");
}

#[test]
fn best_is_the_highest_fitness_ever_with_ties_to_the_lower_id() {
    let mut pool = Pool::new(config(6), 2, 1, 3).unwrap();
    assert!(pool.best().is_none());
    let ids: Vec<u64> = pool.genomes().iter().map(|m| m.id).collect();
    // Reported out of order: the tie at 5.0 goes to the lower id whatever the order.
    for (&id, f) in ids.iter().zip([1.0, 5.0, 0.0, 5.0, 2.0, -1.0]).rev() {
        pool.set_fitness(id, f).unwrap();
    }
    let best = pool.best().unwrap();
    assert_eq!((best.id, best.fitness, best.generation), (ids[1], 5.0, 0));
    assert_eq!(best.genome, pool.genomes()[1].genome);
    pool.next_generation().unwrap();
    for id in pool.genomes().iter().map(|m| m.id).collect::<Vec<_>>() {
        pool.set_fitness(id, 1.0).unwrap();
    }
    assert_eq!(
        pool.best().unwrap().id,
        ids[1],
        "a worse generation keeps the old best"
    );
}

#[test]
fn same_seed_and_fitnesses_give_identical_pools_in_any_report_order() {
    let run = |seed: u64, reverse: bool| {
        let mut pool = Pool::new(config(30), 4, 3, seed).unwrap();
        for _ in 0..8 {
            let mut ids: Vec<u64> = pool.genomes().iter().map(|m| m.id).collect();
            if reverse {
                ids.reverse();
            }
            for id in ids {
                let f = fitness_of(&pool, id);
                pool.set_fitness(id, f).unwrap();
            }
            pool.next_generation().unwrap();
        }
        pool.to_json().unwrap()
    };
    let a = run(42, false);
    assert_eq!(a, run(42, true));
    assert_ne!(a, run(43, false));
}

#[test]
fn every_genome_compiles_and_acts_in_range() {
    let mut pool = Pool::new(config(50), 6, 14, 9).unwrap();
    for _ in 0..10 {
        score_all(&mut pool);
        pool.next_generation().unwrap();
    }
    let inputs = [0.5f32, -1.0, 1.0, 0.0, 0.25, -0.75];
    let mut out = [0.0f32; 14];
    for m in pool.genomes() {
        let mut net = Network::from_genome(&m.genome);
        net.activate(&inputs, &mut out).unwrap();
        assert!(out.iter().all(|v| (-1.0..=1.0).contains(v)), "{out:?}");
        let action = net.activate_action(&inputs).unwrap();
        assert!(action < 14);
        assert!(out.iter().all(|&v| v <= out[action]));
    }
    let grown = pool.genomes().iter().map(|m| m.genome.nodes().len()).max();
    assert!(
        grown.unwrap() > 6 + 1 + 14,
        "node mutations added hidden nodes"
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]
    /// The hall of fame is the `hall_of_fame` distinct genomes with the fittest games,
    /// each with its fittest game (ties: lower id), whatever order the games arrive in:
    /// checked against every game played, under noisy fitnesses that score a carried-over
    /// genome differently each generation.
    #[test]
    fn hall_of_fame_holds_the_fittest_distinct_genomes_in_any_order(
        seed in any::<u64>(),
        capacity in 0usize..12,
        order in any::<u64>(),
    ) {
        let mut pool = Pool::new(NeatConfig { hall_of_fame: capacity, ..config(16) }, 3, 2, seed).unwrap();
        let mut games: Vec<warpzone_neat::BestGenome> = Vec::new();
        let mut shuffle = warpzone_common::rng::Rng::new(order);
        for _ in 0..6 {
            let mut ids: Vec<u64> = pool.genomes().iter().map(|m| m.id).collect();
            for i in (1..ids.len()).rev() {
                ids.swap(i, shuffle.below(i + 1));
            }
            for id in ids {
                // Coarse values make ties between distinct genomes common.
                let f = (fitness_of(&pool, id) * 2.0).round() + (id % 3) as f64;
                let m = pool.genome(id).unwrap();
                games.push(warpzone_neat::BestGenome { id, generation: pool.generation(), fitness: f, genome: m.genome.clone() });
                pool.set_fitness(id, f).unwrap();
            }
            pool.next_generation().unwrap();
        }
        games.sort_by(|a, b| b.fitness.total_cmp(&a.fitness).then(a.id.cmp(&b.id)));
        let mut expected: Vec<warpzone_neat::BestGenome> = Vec::new();
        for g in games {
            if expected.len() < capacity && !expected.iter().any(|e| e.genome == g.genome) {
                expected.push(g);
            }
        }
        prop_assert_eq!(pool.hall_of_fame(), &expected[..]);
        // The checkpoint keeps it.
        let back = Pool::from_json(&pool.to_json().unwrap()).unwrap();
        prop_assert_eq!(back.hall_of_fame(), &expected[..]);
    }
}
