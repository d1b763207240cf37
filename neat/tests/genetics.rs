//! Properties of crossover and the compatibility distance over random genomes drawn from one
//! fixed "history" (each innovation always names the same link, as in a pool).

use std::collections::BTreeMap;

use proptest::prelude::*;
use warpzone_common::rng::Rng;
use warpzone_neat::{
    ConnectionGene, Genome, MutationRates, NeatConfig, NodeGene, NodeKind, compatibility_distance,
    crossover, same_species,
};

const HIDDEN: [u32; 5] = [5, 6, 7, 8, 9];

/// Every acyclic link of a 2-input, 2-output genome with hidden nodes 5..=9: sources are
/// inputs, the bias or hidden nodes, targets hidden nodes above them or outputs.
fn history() -> Vec<(u64, u32, u32)> {
    let order = |n: u32| {
        if n < 3 {
            0
        } else if n < 5 {
            100
        } else {
            n
        }
    };
    let sources = [0, 1, 2].into_iter().chain(HIDDEN);
    let mut links = Vec::new();
    for a in sources {
        for b in HIDDEN.into_iter().chain([3, 4]) {
            if order(a) < order(b) {
                links.push((10 + 3 * links.len() as u64, a, b));
            }
        }
    }
    links
}

fn genome(genes: &[Option<(f64, bool)>]) -> Genome {
    let rates = MutationRates::from_config(&NeatConfig::default());
    let mut nodes = Genome::new(2, 2, rates).unwrap().nodes().to_vec();
    nodes.extend(HIDDEN.map(|id| NodeGene {
        id,
        kind: NodeKind::Hidden,
    }));
    let connections = history()
        .into_iter()
        .zip(genes)
        .filter_map(|((innovation, in_node, out_node), gene)| {
            gene.map(|(weight, enabled)| ConnectionGene {
                innovation,
                in_node,
                out_node,
                weight,
                enabled,
            })
        })
        .collect();
    Genome::from_parts(nodes, connections, rates).unwrap()
}

fn arb_genome() -> impl Strategy<Value = Genome> {
    let gene = prop::option::weighted(0.4, (-3.0f64..3.0, any::<bool>()));
    prop::collection::vec(gene, history().len()).prop_map(|genes| genome(&genes))
}

fn by_innovation(g: &Genome) -> BTreeMap<u64, ConnectionGene> {
    g.connections().iter().map(|c| (c.innovation, *c)).collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn crossover_keeps_the_fitter_structure_and_takes_matching_genes_from_a_parent(
        a in arb_genome(),
        b in arb_genome(),
        fa in -10.0f64..10.0,
        fb in -10.0f64..10.0,
        seed in any::<u64>(),
    ) {
        let child = crossover(&a, fa, &b, fb, &mut Rng::new(seed));
        let (fitter, other) = if fb > fa { (&b, &a) } else { (&a, &b) };
        let (f, o, c) = (by_innovation(fitter), by_innovation(other), by_innovation(&child));
        let innovations: Vec<u64> = child.connections().iter().map(|g| g.innovation).collect();
        prop_assert!(innovations.windows(2).all(|w| w[0] < w[1]), "unique and sorted");
        // Exactly the fitter parent's innovations: all its disjoint and excess genes, none
        // of the other's, so a subset of the union.
        prop_assert_eq!(c.keys().collect::<Vec<_>>(), f.keys().collect::<Vec<_>>());
        for (i, gene) in &c {
            let from_fitter = f.get(i) == Some(gene);
            let from_other = o.get(i) == Some(gene);
            prop_assert!(from_fitter || from_other, "gene {} is from neither parent", i);
            if !o.contains_key(i) {
                prop_assert!(from_fitter, "disjoint or excess gene {} not from the fitter", i);
            }
        }
        prop_assert_eq!(child.nodes(), fitter.nodes());
        prop_assert_eq!(child.mutation_rates(), fitter.mutation_rates());
        let rebuilt = Genome::from_parts(
            child.nodes().to_vec(),
            child.connections().to_vec(),
            *child.mutation_rates(),
        );
        prop_assert!(rebuilt.is_ok(), "the child is a valid genome");
    }

    #[test]
    fn equal_fitness_takes_the_first_parent_s_structure(a in arb_genome(), b in arb_genome()) {
        let child = crossover(&a, 1.0, &b, 1.0, &mut Rng::new(1));
        let keys = |g: &Genome| by_innovation(g).into_keys().collect::<Vec<_>>();
        prop_assert_eq!(keys(&child), keys(&a));
    }

    #[test]
    fn distance_is_symmetric_zero_to_itself_and_matches_the_formula(
        a in arb_genome(),
        b in arb_genome(),
    ) {
        let config = NeatConfig::default();
        let d = compatibility_distance(&a, &b, &config);
        prop_assert_eq!(d, compatibility_distance(&b, &a, &config));
        prop_assert_eq!(compatibility_distance(&a, &a, &config), 0.0);
        prop_assert!(d >= 0.0 && d.is_finite());
        prop_assert_eq!(same_species(&a, &b, &config), same_species(&b, &a, &config));
        let (x, y) = (by_innovation(&a), by_innovation(&b));
        let disjoint = x.keys().filter(|i| !y.contains_key(i)).count()
            + y.keys().filter(|i| !x.contains_key(i)).count();
        let matching: Vec<f64> = x
            .iter()
            .filter_map(|(i, g)| y.get(i).map(|h| (g.weight - h.weight).abs()))
            .collect();
        let n = x.len().max(y.len());
        let dd = if n == 0 { 0.0 } else { disjoint as f64 / n as f64 };
        let dw = if matching.is_empty() {
            0.0
        } else {
            matching.iter().sum::<f64>() / matching.len() as f64
        };
        let expected = config.delta_disjoint * dd + config.delta_weights * dw;
        prop_assert!((d - expected).abs() < 1e-9, "{} vs {}", d, expected);
    }
}
