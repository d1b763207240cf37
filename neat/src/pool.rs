//! The evolving population ([`Pool`]): the caller reads the current generation's genomes,
//! reports one fitness per genome, and asks for the next generation. Everything random comes
//! from the pool's own seeded generator, so equal seeds and equal fitnesses give equal pools,
//! whatever order the fitnesses arrive in.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use warpzone_common::rng::Rng;

use crate::config::NeatConfig;
use crate::error::NeatError;
use crate::generation::{Breeder, Group, Scored, new_generation};
use crate::genome::{Genome, MutationRates, NodeId, check_shape};
use crate::innovation::Innovations;
use crate::mutation::mutate;
use crate::snapshot::{BestGenome, GenomeId, Member, PoolSnapshot, SNAPSHOT_VERSION};
use crate::species::{Species, SpeciesId, speciate};

/// One species' scores in a finished generation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpeciesStats {
    /// The species.
    pub id: SpeciesId,
    /// Its member count.
    pub size: usize,
    /// Its best fitness.
    pub max_fitness: f64,
    /// Its mean fitness.
    pub mean_fitness: f64,
}

/// Scores of the generation [`Pool::next_generation`] just finished.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenerationStats {
    /// The finished generation's number.
    pub generation: u64,
    /// Its best fitness.
    pub max_fitness: f64,
    /// Its mean fitness.
    pub mean_fitness: f64,
    /// The best fitness of any generation so far.
    pub best_ever_fitness: f64,
    /// How many species it had.
    pub num_species: usize,
    /// Per species, in the pool's species order.
    pub species: Vec<SpeciesStats>,
}

/// A NEAT population with its species, counters, generator and best genome.
///
/// Serialises as its [`PoolSnapshot`]; deserialising checks it like
/// [`Pool::from_snapshot`].
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(try_from = "PoolSnapshot")]
pub struct Pool {
    state: PoolSnapshot,
}

impl Serialize for Pool {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        self.state.serialize(serializer)
    }
}

impl TryFrom<PoolSnapshot> for Pool {
    type Error = NeatError;
    fn try_from(snapshot: PoolSnapshot) -> Result<Self, NeatError> {
        Pool::from_snapshot(snapshot)
    }
}

impl Pool {
    /// The initial generation: `config.population` genomes, each MarI/O's basic genome (no
    /// links) mutated once, then speciated.
    pub fn new(
        config: NeatConfig,
        num_inputs: usize,
        num_outputs: usize,
        seed: u64,
    ) -> Result<Pool, NeatError> {
        config.validate()?;
        check_shape(num_inputs, num_outputs)?;
        let fixed = num_inputs + 1 + num_outputs;
        if fixed > config.max_nodes {
            return Err(NeatError::Shape {
                what: "num_inputs + num_outputs + 1 (the bias)",
                value: fixed,
                fix: format!(
                    "must not exceed neat.max_nodes ({}); raise max_nodes",
                    config.max_nodes
                ),
            });
        }
        let mut rng = Rng::new(seed);
        let mut innovations = Innovations::new(0, fixed as NodeId);
        let basic = Genome::new(num_inputs, num_outputs, MutationRates::from_config(&config))?;
        let genomes: Vec<Genome> = (0..config.population)
            .map(|_| {
                let mut g = basic.clone();
                mutate(&mut g, &config, &mut innovations, &mut rng);
                g
            })
            .collect();
        let mut species = Vec::new();
        let mut next_species_id = 0;
        let assigned = speciate(&genomes, &mut species, &mut next_species_id, &config);
        let members = members(genomes, assigned, 0);
        Ok(Pool {
            state: PoolSnapshot {
                version: SNAPSHOT_VERSION,
                next_genome_id: members.len() as GenomeId,
                config,
                num_inputs,
                num_outputs,
                generation: 0,
                rng_state: rng.0,
                next_innovation: innovations.next_innovation(),
                next_node_id: innovations.next_node(),
                next_species_id,
                genomes: members,
                species,
                best: None,
                hall_of_fame: Vec::new(),
            },
        })
    }

    /// The run's config.
    pub fn config(&self) -> &NeatConfig {
        &self.state.config
    }

    /// Inputs of every genome (the bias not counted).
    pub fn num_inputs(&self) -> usize {
        self.state.num_inputs
    }

    /// Outputs of every genome.
    pub fn num_outputs(&self) -> usize {
        self.state.num_outputs
    }

    /// The current generation, 0 for the initial one.
    pub fn generation(&self) -> u64 {
        self.state.generation
    }

    /// The current generation's genomes, ids ascending, with the fitness reported so far.
    pub fn genomes(&self) -> &[Member] {
        &self.state.genomes
    }

    /// One genome of the current generation.
    pub fn genome(&self, id: GenomeId) -> Option<&Member> {
        self.index_of(id).map(|i| &self.state.genomes[i])
    }

    /// The current species.
    pub fn species(&self) -> &[Species] {
        &self.state.species
    }

    /// The best genome seen so far, with its fitness; `None` before any fitness arrived.
    /// Equal fitness keeps the lower id, so the answer does not depend on reporting order.
    pub fn best(&self) -> Option<&BestGenome> {
        self.state.best.as_ref()
    }

    /// The id the next genome will get: no genome of the pool, past or present, has it or
    /// any id above it.
    pub fn next_genome_id(&self) -> GenomeId {
        self.state.next_genome_id
    }

    /// The hall of fame: the fittest single games of the run so far, fittest first (equal
    /// fitness: lower id first), one entry per distinct genome (a genome carried over and
    /// scored again keeps its better game), at most `config.hall_of_fame` entries. Like
    /// [`Pool::best`] it does not depend on the order fitnesses arrive in.
    pub fn hall_of_fame(&self) -> &[BestGenome] {
        &self.state.hall_of_fame
    }

    /// Ids of the current generation that still lack a fitness.
    pub fn pending(&self) -> impl Iterator<Item = GenomeId> + '_ {
        self.state
            .genomes
            .iter()
            .filter(|m| m.fitness.is_none())
            .map(|m| m.id)
    }

    /// Whether every genome of the current generation has a fitness.
    pub fn is_generation_complete(&self) -> bool {
        self.state.genomes.iter().all(|m| m.fitness.is_some())
    }

    fn index_of(&self, id: GenomeId) -> Option<usize> {
        self.state.genomes.binary_search_by_key(&id, |m| m.id).ok()
    }

    /// Records a genome's fitness. Refused for an id outside the current generation, for a
    /// non-finite value, and for a second value that differs from the first (repeating the
    /// same value is accepted, so a retried report is harmless).
    pub fn set_fitness(&mut self, id: GenomeId, fitness: f64) -> Result<(), NeatError> {
        let generation = self.state.generation;
        let i = self
            .index_of(id)
            .ok_or(NeatError::UnknownGenome { id, generation })?;
        if !fitness.is_finite() {
            return Err(NeatError::NonFiniteFitness { id, value: fitness });
        }
        let member = &mut self.state.genomes[i];
        match member.fitness {
            Some(old) if old != fitness => {
                return Err(NeatError::ConflictingFitness {
                    id,
                    old,
                    new: fitness,
                });
            }
            Some(_) => return Ok(()),
            None => member.fitness = Some(fitness),
        }
        let scored = BestGenome {
            id,
            generation,
            fitness,
            genome: member.genome.clone(),
        };
        let capacity = self.state.config.hall_of_fame;
        enter_hall_of_fame(&mut self.state.hall_of_fame, capacity, &scored);
        if self
            .state
            .best
            .as_ref()
            .is_none_or(|b| scored.ranks_before(b))
        {
            self.state.best = Some(scored);
        }
        Ok(())
    }

    /// MarI/O's `newGeneration`, then speciation; returns the finished generation's scores.
    /// Refused, changing nothing, unless every genome has a fitness.
    ///
    /// Steps: keep the better half of each species (rounded up); drop species whose top
    /// fitness has not risen for `stale_species` generations, unless their top is the best
    /// ever or they hold this generation's best genome; rank all remaining genomes globally
    /// (1 = worst, equal fitness ranks the lower id higher); drop species whose
    /// `floor(average rank / sum of averages * population)` is 0, keeping the best one should
    /// all go; breed that share minus one children per species (crossover with
    /// `crossover_chance`, else a copy, then mutation); cut each species to its best genome;
    /// fill up with children of random species. The next generation is each surviving
    /// species' best genome, unchanged, plus the children: exactly `population` genomes with
    /// new ids and no fitness. MarI/O keeps the survivors' measured fitness; here they are
    /// measured again like every genome, so a lucky score in a noisy game cannot stick.
    /// Finally each genome joins the first species (old ones first, in order) whose
    /// representative (its previous best genome, or its founder) is closer than
    /// `delta_threshold`, or founds a new one; species left empty are dropped.
    pub fn next_generation(&mut self) -> Result<GenerationStats, NeatError> {
        let missing = self.pending().count();
        if missing > 0 {
            return Err(NeatError::GenerationIncomplete {
                missing,
                total: self.state.genomes.len(),
                generation: self.state.generation,
            });
        }
        let stats = self.stats();
        let groups = self.take_groups();
        let s = &mut self.state;
        let mut rng = Rng::new(s.rng_state);
        let mut innovations = Innovations::new(s.next_innovation, s.next_node_id);
        let mut breeder = Breeder {
            config: &s.config,
            innovations: &mut innovations,
            rng: &mut rng,
        };
        let (mut species, genomes) = new_generation(groups, stats.best_ever_fitness, &mut breeder);
        let assigned = speciate(&genomes, &mut species, &mut s.next_species_id, &s.config);
        s.genomes = members(genomes, assigned, s.next_genome_id);
        s.next_genome_id += s.genomes.len() as GenomeId;
        s.species = species;
        s.generation += 1;
        s.rng_state = rng.0;
        s.next_innovation = innovations.next_innovation();
        s.next_node_id = innovations.next_node();
        Ok(stats)
    }

    /// Scores of the current, fully scored generation.
    fn stats(&self) -> GenerationStats {
        let fitness = |m: &Member| m.fitness.unwrap_or(0.0);
        let genomes = &self.state.genomes;
        let species = self
            .state
            .species
            .iter()
            .map(|s| {
                let scores: Vec<f64> = genomes
                    .iter()
                    .filter(|m| m.species == s.id)
                    .map(fitness)
                    .collect();
                SpeciesStats {
                    id: s.id,
                    size: scores.len(),
                    max_fitness: scores.iter().copied().fold(f64::MIN, f64::max),
                    mean_fitness: scores.iter().sum::<f64>() / scores.len().max(1) as f64,
                }
            })
            .collect::<Vec<_>>();
        GenerationStats {
            generation: self.state.generation,
            max_fitness: genomes.iter().map(fitness).fold(f64::MIN, f64::max),
            mean_fitness: genomes.iter().map(fitness).sum::<f64>() / genomes.len() as f64,
            best_ever_fitness: self.state.best.as_ref().map_or(f64::MIN, |b| b.fitness),
            num_species: species.len(),
            species,
        }
    }

    /// Moves the scored genomes out into their species, in species order.
    fn take_groups(&mut self) -> Vec<Group> {
        let at: BTreeMap<SpeciesId, usize> = self
            .state
            .species
            .iter()
            .enumerate()
            .map(|(i, s)| (s.id, i))
            .collect();
        let mut groups: Vec<Group> = self
            .state
            .species
            .iter()
            .map(|s| Group {
                species: s.clone(),
                members: Vec::new(),
            })
            .collect();
        for m in std::mem::take(&mut self.state.genomes) {
            if let Some(&i) = at.get(&m.species) {
                groups[i].members.push(Scored {
                    id: m.id,
                    fitness: m.fitness.unwrap_or(0.0),
                    genome: m.genome,
                });
            }
        }
        groups.retain(|g| !g.members.is_empty());
        groups
    }

    /// The whole state, for a checkpoint.
    pub fn to_snapshot(&self) -> PoolSnapshot {
        self.state.clone()
    }

    /// A pool from a checkpoint, refused with what is inconsistent in it.
    pub fn from_snapshot(snapshot: PoolSnapshot) -> Result<Pool, NeatError> {
        snapshot.validate()?;
        Ok(Pool { state: snapshot })
    }

    /// The snapshot as compact JSON.
    pub fn to_json(&self) -> Result<String, NeatError> {
        Ok(serde_json::to_string(&self.state)?)
    }

    /// A pool from [`Pool::to_json`]'s output, with every check.
    pub fn from_json(json: &str) -> Result<Pool, NeatError> {
        Pool::from_snapshot(serde_json::from_str(json)?)
    }
}

/// Puts `scored` in its place in `hall` (kept sorted by [`BestGenome::ranks_before`],
/// `capacity` long, one entry per distinct genome): a genome already there keeps whichever
/// game ranks first.
fn enter_hall_of_fame(hall: &mut Vec<BestGenome>, capacity: usize, scored: &BestGenome) {
    // Most games rank below a full hall's last entry: they cost one comparison.
    if capacity == 0
        || hall.len() == capacity && hall.last().is_some_and(|l| !scored.ranks_before(l))
    {
        return;
    }
    if let Some(i) = hall.iter().position(|h| h.genome == scored.genome) {
        if !scored.ranks_before(&hall[i]) {
            return;
        }
        hall.remove(i);
    }
    let at = hall.partition_point(|h| h.ranks_before(scored));
    hall.insert(at, scored.clone());
    hall.truncate(capacity);
}

fn members(genomes: Vec<Genome>, species: Vec<SpeciesId>, first_id: GenomeId) -> Vec<Member> {
    genomes
        .into_iter()
        .zip(species)
        .zip(first_id..)
        .map(|((genome, species), id)| Member {
            id,
            species,
            fitness: None,
            genome,
        })
        .collect()
}
