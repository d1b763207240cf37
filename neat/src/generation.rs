//! MarI/O's `newGeneration` as a sequence of named steps over one scored generation: cull
//! the weaker half of each species, drop stale species, rank globally, drop weak species,
//! breed by average rank, cull to each species' best, fill up from random species.
//!
//! MarI/O keeps each species' best genome, with its measured fitness, in the next generation.
//! Here that best genome is carried over unchanged as one of the new generation's genomes
//! but is measured again like every other one, so every generation has the same contract
//! (each genome gets one fitness) and a lucky score in a noisy game cannot stick.

use warpzone_common::rng::Rng;

use crate::config::NeatConfig;
use crate::crossover::crossover;
use crate::genome::Genome;
use crate::innovation::Innovations;
use crate::mutation::mutate;
use crate::species::Species;

/// A genome of the finished generation with its fitness.
#[derive(Debug, Clone)]
pub(crate) struct Scored {
    pub id: u64,
    pub fitness: f64,
    pub genome: Genome,
}

/// A species with its scored members.
#[derive(Debug, Clone)]
pub(crate) struct Group {
    pub species: Species,
    pub members: Vec<Scored>,
}

/// What breeding draws on.
pub(crate) struct Breeder<'a> {
    pub config: &'a NeatConfig,
    pub innovations: &'a mut Innovations,
    pub rng: &'a mut Rng,
}

/// The surviving species (each represented by its best genome) and exactly
/// `config.population` genomes for the next generation: the survivors' best genomes first,
/// in species order, then the children. `best_ever` is the best fitness the pool has seen,
/// this generation included. `groups` must not be empty and no group may be empty.
pub(crate) fn new_generation(
    mut groups: Vec<Group>,
    best_ever: f64,
    breeder: &mut Breeder<'_>,
) -> (Vec<Species>, Vec<Genome>) {
    let population = breeder.config.population;
    if groups.is_empty() {
        // The pool never asks with no species; nothing to breed from.
        return (Vec::new(), Vec::new());
    }
    let champion = champion(&groups);
    cull(&mut groups, false);
    remove_stale(
        &mut groups,
        best_ever,
        champion,
        breeder.config.stale_species,
    );
    let mut averages = average_ranks(&groups);
    remove_weak(&mut groups, &mut averages, population);
    let total: f64 = averages.iter().sum();
    let mut children = Vec::with_capacity(population);
    for (group, average) in groups.iter().zip(&averages) {
        // The `- 1` leaves room for the species' best genome, which is carried over.
        let share = (average / total * population as f64).floor() as usize;
        for _ in 0..share.saturating_sub(1) {
            children.push(breed_child(group, breeder));
        }
    }
    cull(&mut groups, true);
    let room = population - groups.len();
    children.truncate(room);
    while children.len() < room {
        let group = &groups[breeder.rng.below(groups.len())];
        children.push(breed_child(group, breeder));
    }
    let mut next = Vec::with_capacity(population);
    let mut species = Vec::with_capacity(groups.len());
    for group in groups {
        let Some(best) = group.members.into_iter().next() else {
            continue;
        };
        species.push(Species {
            representative: best.genome.clone(),
            ..group.species
        });
        next.push(best.genome);
    }
    next.extend(children);
    (species, next)
}

/// Best first; equal fitness puts the lower (older) id first.
fn sort_members(members: &mut [Scored]) {
    members.sort_by(|a, b| b.fitness.total_cmp(&a.fitness).then(a.id.cmp(&b.id)));
}

/// Id of this generation's best genome (ties to the lowest id).
fn champion(groups: &[Group]) -> Option<u64> {
    groups
        .iter()
        .flat_map(|g| &g.members)
        .min_by(|a, b| b.fitness.total_cmp(&a.fitness).then(a.id.cmp(&b.id)))
        .map(|s| s.id)
}

/// MarI/O's `cullSpecies`: keep the best `ceil(n / 2)` of each species, or only the best.
fn cull(groups: &mut [Group], to_one: bool) {
    for group in groups {
        sort_members(&mut group.members);
        let keep = if to_one {
            1
        } else {
            group.members.len().div_ceil(2)
        };
        group.members.truncate(keep);
    }
}

/// MarI/O's `removeStaleSpecies`: a species whose best member does not beat its top fitness
/// ages by one; it is removed once its age reaches `stale_species`, unless its top fitness is
/// the pool's best ever (MarI/O's rule) or it holds this generation's best genome (so that at
/// least one species always survives, which MarI/O does not guarantee).
fn remove_stale(groups: &mut Vec<Group>, best_ever: f64, champion: Option<u64>, stale: u32) {
    groups.retain_mut(|group| {
        let Some(best) = group.members.first() else {
            return false;
        };
        let species = &mut group.species;
        if species.top_fitness.is_none_or(|top| best.fitness > top) {
            species.top_fitness = Some(best.fitness);
            species.staleness = 0;
        } else {
            species.staleness = species.staleness.saturating_add(1);
        }
        let top = species.top_fitness.unwrap_or(best.fitness);
        let holds_champion = group.members.iter().any(|m| Some(m.id) == champion);
        species.staleness < stale || top >= best_ever || holds_champion
    });
}

/// MarI/O's `rankGlobally` + `calculateAverageFitness`: rank every remaining genome by
/// fitness over the whole pool (1 = worst; equal fitness ranks the lower id higher) and
/// average the ranks per species.
fn average_ranks(groups: &[Group]) -> Vec<f64> {
    let mut all: Vec<(f64, u64, usize)> = groups
        .iter()
        .enumerate()
        .flat_map(|(g, group)| group.members.iter().map(move |m| (m.fitness, m.id, g)))
        .collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0).then(b.1.cmp(&a.1)));
    let mut sums = vec![0.0; groups.len()];
    for (rank, &(_, _, g)) in all.iter().enumerate() {
        sums[g] += (rank + 1) as f64;
    }
    sums.iter()
        .zip(groups)
        .map(|(sum, group)| sum / group.members.len().max(1) as f64)
        .collect()
}

/// MarI/O's `removeWeakSpecies`: drop species whose share of the population,
/// `floor(average / total * population)`, is below one child. Should that drop all of them
/// (it cannot in exact arithmetic), the species with the highest average stays.
fn remove_weak(groups: &mut Vec<Group>, averages: &mut Vec<f64>, population: usize) {
    let total: f64 = averages.iter().sum();
    let keep: Vec<bool> = averages
        .iter()
        .map(|a| (a / total * population as f64).floor() >= 1.0)
        .collect();
    if !keep.contains(&true) {
        let best = (0..averages.len())
            .rev()
            .max_by(|&a, &b| averages[a].total_cmp(&averages[b]))
            .unwrap_or(0);
        groups.swap(0, best);
        groups.truncate(1);
        *averages = vec![averages[best]];
        return;
    }
    let mut flags = keep.iter();
    groups.retain(|_| *flags.next().unwrap_or(&false));
    let mut flags = keep.iter();
    averages.retain(|_| *flags.next().unwrap_or(&false));
}

/// MarI/O's `breedChild`: with `crossover_chance` a crossover of two random members (maybe
/// the same one), else a copy of one; then mutated.
fn breed_child(group: &Group, breeder: &mut Breeder<'_>) -> Genome {
    let members = &group.members;
    let rng = &mut *breeder.rng;
    let mut child = if rng.next_f64() < breeder.config.crossover_chance {
        let a = &members[rng.below(members.len())];
        let b = &members[rng.below(members.len())];
        crossover(&a.genome, a.fitness, &b.genome, b.fitness, rng)
    } else {
        members[rng.below(members.len())].genome.clone()
    };
    mutate(&mut child, breeder.config, breeder.innovations, breeder.rng);
    child
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::genome::MutationRates;

    fn group(id: u64, fitnesses: &[(u64, f64)], top: Option<f64>, staleness: u32) -> Group {
        let config = NeatConfig::default();
        let genome = Genome::new(2, 1, MutationRates::from_config(&config)).unwrap();
        Group {
            species: Species {
                id,
                representative: genome.clone(),
                top_fitness: top,
                staleness,
            },
            members: fitnesses
                .iter()
                .map(|&(id, fitness)| Scored {
                    id,
                    fitness,
                    genome: genome.clone(),
                })
                .collect(),
        }
    }

    #[test]
    fn cull_keeps_the_better_half_rounding_up() {
        let mut g = vec![group(
            0,
            &[(1, 1.0), (2, 3.0), (3, 2.0), (4, 3.0), (5, 0.0)],
            None,
            0,
        )];
        cull(&mut g, false);
        let ids: Vec<u64> = g[0].members.iter().map(|m| m.id).collect();
        assert_eq!(ids, vec![2, 4, 3]);
        cull(&mut g, true);
        assert_eq!(g[0].members[0].id, 2);
    }

    #[test]
    fn stale_species_go_unless_they_hold_the_best() {
        let mut g = vec![
            group(0, &[(1, 5.0)], Some(5.0), 14),
            group(1, &[(2, 4.0)], Some(9.0), 14),
            group(2, &[(3, 4.0)], Some(3.0), 14),
            group(3, &[(4, 1.0)], Some(9.0), 3),
        ];
        remove_stale(&mut g, 9.0, Some(1), 15);
        // 0 holds the champion, 1 has the best-ever top, 2 improved, 3 is young.
        assert_eq!(g.len(), 4);
        assert_eq!(g[0].species.staleness, 15);
        assert_eq!(
            (g[2].species.staleness, g[2].species.top_fitness),
            (0, Some(4.0))
        );
        let mut g = vec![
            group(0, &[(1, 5.0)], Some(5.0), 14),
            group(1, &[(2, 6.0)], None, 0),
        ];
        remove_stale(&mut g, 9.0, Some(2), 15);
        assert_eq!(g.len(), 1);
        assert_eq!(g[0].species.id, 1);
    }

    #[test]
    fn ranks_are_global_and_weak_species_go() {
        let g = vec![
            group(0, &[(1, 10.0), (2, 9.0)], None, 0),
            group(1, &[(3, 1.0)], None, 0),
        ];
        let avg = average_ranks(&g);
        assert_eq!(avg, vec![2.5, 1.0]);
        let mut g = g;
        let mut avg = avg;
        remove_weak(&mut g, &mut avg, 2);
        // 1 / 3.5 * 2 < 1: species 1 would breed no child.
        assert_eq!(g.len(), 1);
        assert_eq!(avg, vec![2.5]);
        let tied = vec![
            group(0, &[(5, 1.0)], None, 0),
            group(1, &[(4, 1.0)], None, 0),
        ];
        assert_eq!(
            average_ranks(&tied),
            vec![1.0, 2.0],
            "lower id ranks higher"
        );
    }
}
