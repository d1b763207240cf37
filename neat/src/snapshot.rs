//! The pool's whole state as plain data ([`PoolSnapshot`]) for checkpoints, and the checks a
//! snapshot passes before it becomes a [`crate::Pool`] again: counts, ids, counters and
//! cross-references, on top of each genome's own checks.

use std::collections::{BTreeMap, BTreeSet};

use serde::{Deserialize, Serialize};

use crate::config::NeatConfig;
use crate::error::NeatError;
use crate::genome::{Genome, Innovation, NodeId, check_shape};
use crate::species::{Species, SpeciesId};

/// A genome's id, unique over the life of a pool.
pub type GenomeId = u64;

/// The snapshot layout this crate writes and reads.
pub const SNAPSHOT_VERSION: u32 = 1;

/// A genome of the current generation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Member {
    /// Its id; ids of one generation are ascending.
    pub id: GenomeId,
    /// The species it was put in.
    pub species: SpeciesId,
    /// The fitness the caller reported, if any yet.
    pub fitness: Option<f64>,
    /// The genome.
    pub genome: Genome,
}

/// The best genome the pool has seen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BestGenome {
    /// Its id.
    pub id: GenomeId,
    /// The generation it belonged to.
    pub generation: u64,
    /// Its fitness.
    pub fitness: f64,
    /// The genome.
    pub genome: Genome,
}

impl BestGenome {
    /// Whether this game ranks before `other`: fitter, or as fit with the lower id.
    pub fn ranks_before(&self, other: &BestGenome) -> bool {
        self.fitness > other.fitness || (self.fitness == other.fitness && self.id < other.id)
    }
}

/// Everything a pool is; equal snapshots continue identically.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoolSnapshot {
    /// Layout version, [`SNAPSHOT_VERSION`].
    pub version: u32,
    /// The run's config.
    pub config: NeatConfig,
    /// Inputs of every genome (the bias not counted).
    pub num_inputs: usize,
    /// Outputs of every genome.
    pub num_outputs: usize,
    /// The current generation, 0 for the initial one.
    pub generation: u64,
    /// State of the pool's `warpzone_common::rng::Rng`.
    pub rng_state: u64,
    /// The next innovation number to hand out.
    pub next_innovation: Innovation,
    /// The next hidden-node id to hand out.
    pub next_node_id: NodeId,
    /// The next genome id to hand out.
    pub next_genome_id: GenomeId,
    /// The next species id to hand out.
    pub next_species_id: SpeciesId,
    /// The current generation, ids ascending.
    pub genomes: Vec<Member>,
    /// The current species, each with at least one member.
    pub species: Vec<Species>,
    /// The best genome seen so far.
    pub best: Option<BestGenome>,
    /// The hall of fame ([`crate::Pool::hall_of_fame`]): fittest first, one entry per
    /// distinct genome, at most `config.hall_of_fame`. Absent in checkpoints written before
    /// it existed, which resume with an empty one.
    #[serde(default)]
    pub hall_of_fame: Vec<BestGenome>,
}

fn refuse(message: String) -> NeatError {
    NeatError::Snapshot(message)
}

fn finite(what: &str, v: f64) -> Result<(), NeatError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(refuse(format!("{what} is {v}, must be finite")))
    }
}

impl PoolSnapshot {
    /// Every check a snapshot must pass to become a pool.
    pub(crate) fn validate(&self) -> Result<(), NeatError> {
        if self.version != SNAPSHOT_VERSION {
            return Err(refuse(format!(
                "version is {}, this build reads version {SNAPSHOT_VERSION}",
                self.version
            )));
        }
        self.config.validate()?;
        check_shape(self.num_inputs, self.num_outputs)?;
        let first_hidden = self.num_inputs + 1 + self.num_outputs;
        if first_hidden > self.config.max_nodes {
            return Err(refuse(format!(
                "{first_hidden} input, bias and output nodes exceed config.max_nodes {}",
                self.config.max_nodes
            )));
        }
        if (self.next_node_id as usize) < first_hidden {
            return Err(refuse(format!(
                "next_node_id is {}, must be at least {first_hidden} (the first hidden id)",
                self.next_node_id
            )));
        }
        self.check_members()?;
        self.check_species()?;
        if let Some(best) = &self.best {
            self.check_scored("best genome", best)?;
        }
        self.check_hall_of_fame()?;
        self.check_innovations_agree()
    }

    fn check_members(&self) -> Result<(), NeatError> {
        if self.genomes.len() != self.config.population {
            return Err(refuse(format!(
                "it has {} genomes but config.population is {}; a pool always holds exactly one population",
                self.genomes.len(),
                self.config.population
            )));
        }
        let species: BTreeSet<SpeciesId> = self.species.iter().map(|s| s.id).collect();
        for (i, m) in self.genomes.iter().enumerate() {
            if i > 0 && m.id <= self.genomes[i - 1].id {
                return Err(refuse(format!(
                    "genome ids are not strictly ascending ({} after {})",
                    m.id,
                    self.genomes[i - 1].id
                )));
            }
            if m.id >= self.next_genome_id {
                return Err(refuse(format!(
                    "genome {} is not below next_genome_id {}",
                    m.id, self.next_genome_id
                )));
            }
            if let Some(f) = m.fitness {
                finite(&format!("fitness of genome {}", m.id), f)?;
            }
            if !species.contains(&m.species) {
                return Err(refuse(format!(
                    "genome {} is in species {}, which the snapshot does not list",
                    m.id, m.species
                )));
            }
            self.check_genome(&format!("genome {}", m.id), &m.genome)?;
        }
        Ok(())
    }

    /// A remembered genome: finite fitness, not newer than the counters, fits the pool.
    fn check_scored(&self, what: &str, g: &BestGenome) -> Result<(), NeatError> {
        finite(&format!("fitness of {what} {}", g.id), g.fitness)?;
        if g.id >= self.next_genome_id || g.generation > self.generation {
            return Err(refuse(format!(
                "{what} {} of generation {} is newer than the pool's counters",
                g.id, g.generation
            )));
        }
        self.check_genome(&format!("{what} {}", g.id), &g.genome)
    }

    fn check_hall_of_fame(&self) -> Result<(), NeatError> {
        let hall = &self.hall_of_fame;
        if hall.len() > self.config.hall_of_fame {
            return Err(refuse(format!(
                "the hall of fame holds {} genomes, more than config.hall_of_fame {}",
                hall.len(),
                self.config.hall_of_fame
            )));
        }
        for (i, g) in hall.iter().enumerate() {
            self.check_scored("hall-of-fame genome", g)?;
            if i > 0 && !hall[i - 1].ranks_before(g) {
                return Err(refuse(format!(
                    "the hall of fame is not fittest first (genome {} before {})",
                    hall[i - 1].id,
                    g.id
                )));
            }
            if hall[..i].iter().any(|h| h.genome == g.genome) {
                return Err(refuse(format!(
                    "hall-of-fame genome {} repeats an earlier entry's genes; one entry per genome",
                    g.id
                )));
            }
        }
        Ok(())
    }

    fn check_species(&self) -> Result<(), NeatError> {
        let mut ids = BTreeSet::new();
        for s in &self.species {
            if !ids.insert(s.id) {
                return Err(refuse(format!("species {} is listed twice", s.id)));
            }
            if s.id >= self.next_species_id {
                return Err(refuse(format!(
                    "species {} is not below next_species_id {}",
                    s.id, self.next_species_id
                )));
            }
            if !self.genomes.iter().any(|m| m.species == s.id) {
                return Err(refuse(format!(
                    "species {} has no member; drop it or assign genomes to it",
                    s.id
                )));
            }
            if let Some(top) = s.top_fitness {
                finite(&format!("top_fitness of species {}", s.id), top)?;
            }
            self.check_genome(
                &format!("representative of species {}", s.id),
                &s.representative,
            )?;
        }
        Ok(())
    }

    /// The genome fits the pool's shape and counters.
    fn check_genome(&self, what: &str, g: &Genome) -> Result<(), NeatError> {
        if g.num_inputs() != self.num_inputs || g.num_outputs() != self.num_outputs {
            return Err(refuse(format!(
                "{what} has {} inputs and {} outputs, the pool {} and {}",
                g.num_inputs(),
                g.num_outputs(),
                self.num_inputs,
                self.num_outputs
            )));
        }
        if let Some(n) = g.nodes().last().filter(|n| n.id >= self.next_node_id) {
            return Err(refuse(format!(
                "{what} has node {}, not below next_node_id {}",
                n.id, self.next_node_id
            )));
        }
        if let Some(c) = g
            .connections()
            .last()
            .filter(|c| c.innovation >= self.next_innovation)
        {
            return Err(refuse(format!(
                "{what} has innovation {}, not below next_innovation {}",
                c.innovation, self.next_innovation
            )));
        }
        Ok(())
    }

    /// One innovation names one link everywhere, which crossover and distance rely on.
    fn check_innovations_agree(&self) -> Result<(), NeatError> {
        let mut links: BTreeMap<Innovation, (NodeId, NodeId)> = BTreeMap::new();
        let genomes = self
            .genomes
            .iter()
            .map(|m| &m.genome)
            .chain(self.species.iter().map(|s| &s.representative))
            .chain(self.best.iter().map(|b| &b.genome))
            .chain(self.hall_of_fame.iter().map(|b| &b.genome));
        for g in genomes {
            for c in g.connections() {
                let link = *links.entry(c.innovation).or_insert((c.in_node, c.out_node));
                if link != (c.in_node, c.out_node) {
                    return Err(refuse(format!(
                        "innovation {} links {} -> {} in one genome and {} -> {} in another; an innovation must name one link",
                        c.innovation, link.0, link.1, c.in_node, c.out_node
                    )));
                }
            }
        }
        Ok(())
    }
}
