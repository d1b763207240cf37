//! NEAT (NeuroEvolution of Augmenting Topologies, Stanley and Miikkulainen 2002) after
//! SethBling's MarI/O, as a sans-IO core: no IO, no clocks, no threads, no global state. The
//! caller owns evaluation (playing the game) and reports fitnesses; the [`Pool`] owns
//! everything else and is one serialisable value.
//!
//! ```
//! use warpzone_neat::{NeatConfig, Network, Pool};
//! let config = NeatConfig { population: 20, ..NeatConfig::default() };
//! let mut pool = Pool::new(config, 4, 2, 7).unwrap();
//! let ids: Vec<u64> = pool.genomes().iter().map(|m| m.id).collect();
//! for id in ids {
//!     let mut net = Network::from_genome(&pool.genome(id).unwrap().genome);
//!     let action = net.activate_action(&[0.0, 1.0, 0.5, -1.0]).unwrap();
//!     pool.set_fitness(id, action as f64).unwrap();
//! }
//! let stats = pool.next_generation().unwrap();
//! assert_eq!(stats.generation, 0);
//! assert_eq!(pool.genomes().len(), 20);
//! ```
//!
//! Design choices (MarI/O where it is specific, the NEAT paper where it is not):
//! - Innovation numbers and hidden-node ids are global, kept by the pool. Within one
//!   generation the same new link `a -> b` gets one innovation, and splitting the same
//!   connection gets one node id and one pair of innovations, in every genome (the paper's
//!   rule); a later generation gets fresh numbers. MarI/O numbers each mutation anew.
//! - Compatibility distance: N is the larger connection-gene count of the two genomes
//!   (MarI/O), disjoint and excess genes count alike, and [`compatibility_distance`] is 0
//!   for two empty genomes.
//! - Genomes are feed-forward: a link mutation that would close a cycle is skipped, and
//!   [`Network`] evaluates in a topological order (lowest ready id first).
//! - Ties: crossover with equal fitness takes the first parent's structure (MarI/O); equal
//!   fitness sorts and ranks the lower genome id first; [`Pool::best`] keeps the lower id;
//!   [`argmax`] picks the lowest index.
//! - Each species' best genome passes into the next generation unchanged but is measured
//!   again (MarI/O keeps its old fitness); see [`Pool::next_generation`].
//!
//! Modules: `config` (the knobs), `genome` (genes and their invariants), `innovation`
//! (historical markings), `mutation`, `crossover`, `species` (distance and assignment),
//! `generation` (MarI/O's `newGeneration`), `snapshot` (checkpoint data and its checks),
//! `pool` (the caller's API), `network` (compiled feed-forward evaluation), `error`.

#![warn(missing_docs)]

mod config;
mod crossover;
mod error;
mod generation;
mod genome;
mod innovation;
mod mutation;
mod network;
mod pool;
mod snapshot;
mod species;

pub use config::NeatConfig;
pub use crossover::crossover;
pub use error::NeatError;
pub use genome::{ConnectionGene, Genome, Innovation, MutationRates, NodeGene, NodeId, NodeKind};
pub use network::{Network, argmax, sigmoid};
pub use pool::{GenerationStats, Pool, SpeciesStats};
pub use snapshot::{BestGenome, GenomeId, Member, PoolSnapshot, SNAPSHOT_VERSION};
pub use species::{Species, SpeciesId, compatibility_distance, same_species};
