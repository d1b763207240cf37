//! Speciation: the compatibility distance between genomes, the species record the pool
//! keeps between generations, and the assignment of a new generation to species.

use serde::{Deserialize, Serialize};

use crate::config::NeatConfig;
use crate::genome::Genome;

/// A species' id, unique over the life of a pool.
pub type SpeciesId = u64;

/// A species as the pool keeps it between generations.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Species {
    /// The species' id.
    pub id: SpeciesId,
    /// The genome newcomers are compared with: the species' best genome of the previous
    /// generation (MarI/O's surviving `genomes[1]`), or its founder when it is new.
    pub representative: Genome,
    /// The best fitness any member ever had; `None` until its first generation is scored.
    pub top_fitness: Option<f64>,
    /// Generations since `top_fitness` last rose.
    pub staleness: u32,
}

/// NEAT's compatibility distance δ = δ_D·D/N + δ_W·W̄.
///
/// D counts disjoint and excess genes together (genes, enabled or not, whose innovation is
/// in one genome only). N is the larger of the two genomes' connection-gene counts, as in
/// MarI/O (the NEAT paper's N without its small-genome exception); when both genomes have no
/// genes the term is 0. W̄ is the mean absolute weight difference over matching genes, 0 when
/// none match (MarI/O divides by zero there and so never groups such genomes; here the D
/// term alone decides). The value is symmetric and 0 from a genome to itself.
pub fn compatibility_distance(a: &Genome, b: &Genome, config: &NeatConfig) -> f64 {
    let (x, y) = (&a.connections, &b.connections);
    let (mut i, mut j) = (0, 0);
    let mut disjoint = 0usize;
    let mut matching = 0usize;
    let mut weight_diff = 0.0;
    while i < x.len() && j < y.len() {
        match x[i].innovation.cmp(&y[j].innovation) {
            std::cmp::Ordering::Less => {
                disjoint += 1;
                i += 1;
            }
            std::cmp::Ordering::Greater => {
                disjoint += 1;
                j += 1;
            }
            std::cmp::Ordering::Equal => {
                matching += 1;
                weight_diff += (x[i].weight - y[j].weight).abs();
                i += 1;
                j += 1;
            }
        }
    }
    disjoint += (x.len() - i) + (y.len() - j);
    let n = x.len().max(y.len());
    let d = if n == 0 {
        0.0
    } else {
        disjoint as f64 / n as f64
    };
    let w = if matching == 0 {
        0.0
    } else {
        weight_diff / matching as f64
    };
    config.delta_disjoint * d + config.delta_weights * w
}

/// MarI/O's `sameSpecies`: the distance is below `delta_threshold`.
pub fn same_species(a: &Genome, b: &Genome, config: &NeatConfig) -> bool {
    compatibility_distance(a, b, config) < config.delta_threshold
}

/// Puts each genome, in order, into the first species (in `species` order, the ones founded
/// during this pass last) whose representative it is within the threshold of, founding a new
/// species at `next_id` when there is none. Species left without members are dropped.
/// Returns each genome's species id.
pub(crate) fn speciate(
    genomes: &[Genome],
    species: &mut Vec<Species>,
    next_id: &mut SpeciesId,
    config: &NeatConfig,
) -> Vec<SpeciesId> {
    let mut counts = vec![0usize; species.len()];
    let mut assigned = Vec::with_capacity(genomes.len());
    for genome in genomes {
        let found = species
            .iter()
            .position(|s| same_species(genome, &s.representative, config));
        let at = match found {
            Some(at) => at,
            None => {
                species.push(Species {
                    id: *next_id,
                    representative: genome.clone(),
                    top_fitness: None,
                    staleness: 0,
                });
                *next_id += 1;
                counts.push(0);
                species.len() - 1
            }
        };
        counts[at] += 1;
        assigned.push(species[at].id);
    }
    let mut keep = counts.iter().map(|&c| c > 0);
    species.retain(|_| keep.next().unwrap_or(false));
    assigned
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::genome::{ConnectionGene, MutationRates};

    fn genome(genes: &[(u64, f64)]) -> Genome {
        let rates = MutationRates::from_config(&NeatConfig::default());
        let nodes = Genome::new(3, 1, rates).unwrap().nodes;
        let connections = genes
            .iter()
            .map(|&(innovation, weight)| ConnectionGene {
                innovation,
                in_node: innovation as u32,
                out_node: 4,
                weight,
                enabled: innovation != 2,
            })
            .collect();
        Genome::from_parts(nodes, connections, rates).unwrap()
    }

    #[test]
    fn distance_matches_a_hand_computation() {
        let c = NeatConfig::default();
        let a = genome(&[(0, 1.0), (1, 0.5), (2, 0.0)]);
        let b = genome(&[(1, -0.5), (3, 2.0)]);
        // D = 3 (0, 2 and 3), N = 3, W̄ = |0.5 - -0.5| / 1.
        let expected = 2.0 * 3.0 / 3.0 + 0.4 * 1.0;
        assert!((compatibility_distance(&a, &b, &c) - expected).abs() < 1e-12);
        assert_eq!(compatibility_distance(&a, &a, &c), 0.0);
        let empty = genome(&[]);
        assert_eq!(compatibility_distance(&empty, &empty, &c), 0.0);
        assert_eq!(compatibility_distance(&empty, &a, &c), 2.0);
    }

    #[test]
    fn speciation_groups_close_genomes_and_drops_empty_species() {
        let c = NeatConfig::default();
        let near = genome(&[(0, 1.0), (1, 1.0)]);
        let near2 = genome(&[(0, 1.1), (1, 0.9)]);
        let far = genome(&[(3, 1.0)]);
        let mut species = vec![Species {
            id: 7,
            representative: genome(&[(2, 0.0)]),
            top_fitness: Some(1.0),
            staleness: 3,
        }];
        let mut next = 10;
        let ids = speciate(&[near, far, near2], &mut species, &mut next, &c);
        assert_eq!(ids, vec![10, 11, 10]);
        assert_eq!(
            species.iter().map(|s| s.id).collect::<Vec<_>>(),
            vec![10, 11]
        );
        assert_eq!(next, 12);
    }
}
