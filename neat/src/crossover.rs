//! Crossover by innovation number (MarI/O's `crossover`): the child has the fitter parent's
//! structure, with each matching gene taken from either parent at random.

use warpzone_common::rng::Rng;

use crate::genome::Genome;

/// A child of two genomes.
///
/// The fitter parent gives the child its nodes, its mutation rates and all its disjoint and
/// excess genes; the other parent's disjoint and excess genes are dropped. On equal fitness
/// `first` counts as the fitter, as in MarI/O (which swaps only when the second is strictly
/// fitter). Each matching gene (same innovation) is copied whole, weight and enabled flag,
/// from one parent chosen with probability 1/2 — MarI/O takes the other parent's gene only
/// when it is enabled; this crate does not bias towards enabled genes. A matching gene whose
/// link differs between the parents (genomes from two different pools) is taken from the
/// fitter, so the child is always a valid genome.
pub fn crossover(
    first: &Genome,
    first_fitness: f64,
    second: &Genome,
    second_fitness: f64,
    rng: &mut Rng,
) -> Genome {
    let (fitter, other) = if second_fitness > first_fitness {
        (second, first)
    } else {
        (first, second)
    };
    let mut child = fitter.clone();
    let theirs = &other.connections;
    let mut j = 0;
    for gene in &mut child.connections {
        while j < theirs.len() && theirs[j].innovation < gene.innovation {
            j += 1;
        }
        let Some(&match_) = theirs.get(j).filter(|t| t.innovation == gene.innovation) else {
            continue;
        };
        if rng.below(2) == 1 && match_.in_node == gene.in_node && match_.out_node == gene.out_node {
            *gene = match_;
        }
    }
    child
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::NeatConfig;
    use crate::genome::{ConnectionGene, MutationRates};

    fn genome(genes: &[(u64, f64)]) -> Genome {
        let rates = MutationRates::from_config(&NeatConfig::default());
        let nodes = Genome::new(2, 1, rates).unwrap().nodes;
        let connections = genes
            .iter()
            .map(|&(innovation, weight)| ConnectionGene {
                innovation,
                in_node: innovation as u32,
                out_node: 3,
                weight,
                enabled: true,
            })
            .collect();
        Genome::from_parts(nodes, connections, rates).unwrap()
    }

    #[test]
    fn the_fitter_parent_gives_structure_and_ties_go_to_the_first() {
        let a = genome(&[(0, 1.0), (1, 1.0)]);
        let b = genome(&[(1, -1.0), (2, -1.0)]);
        let mut rng = Rng::new(3);
        let innovations = |g: &Genome| {
            g.connections
                .iter()
                .map(|c| c.innovation)
                .collect::<Vec<_>>()
        };
        assert_eq!(
            innovations(&crossover(&a, 1.0, &b, 2.0, &mut rng)),
            vec![1, 2]
        );
        assert_eq!(
            innovations(&crossover(&a, 2.0, &b, 1.0, &mut rng)),
            vec![0, 1]
        );
        assert_eq!(
            innovations(&crossover(&a, 5.0, &b, 5.0, &mut rng)),
            vec![0, 1]
        );
        let mut from_b = 0;
        for _ in 0..1000 {
            let child = crossover(&a, 2.0, &b, 1.0, &mut rng);
            assert_eq!(child.connections[0].weight, 1.0);
            from_b += usize::from(child.connections[1].weight == -1.0);
        }
        assert!((400..600).contains(&from_b), "{from_b}");
    }
}
