//! The crate's one error type: every way a caller, a config or a checkpoint can be refused.
//! Messages are lowercase, name what is wrong and say how to fix it.

use thiserror::Error;

/// Everything the NEAT core refuses. None of these leave a [`crate::Pool`] half-changed.
#[derive(Debug, Error)]
pub enum NeatError {
    /// A [`crate::NeatConfig`] field is out of range.
    #[error("neat.{field} is {value}, {fix}")]
    Config {
        /// The field's name as it is spelt in the config.
        field: &'static str,
        /// The refused value, as written.
        value: String,
        /// What the field must be.
        fix: &'static str,
    },
    /// The network shape given to [`crate::Pool::new`] or a genome constructor is unusable.
    #[error("{what} is {value}, {fix}")]
    Shape {
        /// Which number is wrong (`num_inputs`, `num_outputs`, ...).
        what: &'static str,
        /// The refused value.
        value: usize,
        /// What it must be.
        fix: String,
    },
    /// A genome breaks one of its invariants (built by hand or read from a checkpoint).
    #[error("invalid genome: {0}")]
    Genome(String),
    /// A pool snapshot is inconsistent with itself.
    #[error("invalid pool snapshot: {0}")]
    Snapshot(String),
    /// A fitness was reported for an id that is not in the current generation.
    #[error(
        "genome {id} is not in generation {generation}; report fitness only for ids from pool.genomes()"
    )]
    UnknownGenome {
        /// The unknown id.
        id: u64,
        /// The pool's current generation.
        generation: u64,
    },
    /// A fitness was NaN or infinite.
    #[error("fitness {value} for genome {id} is not finite; report a finite number")]
    NonFiniteFitness {
        /// The genome it was reported for.
        id: u64,
        /// The refused value.
        value: f64,
    },
    /// A second, different fitness was reported for one genome.
    #[error(
        "genome {id} already has fitness {old}, refusing {new}; report one fitness per genome (repeating the same value is fine)"
    )]
    ConflictingFitness {
        /// The genome.
        id: u64,
        /// The fitness it already has.
        old: f64,
        /// The refused second value.
        new: f64,
    },
    /// [`crate::Pool::next_generation`] was called before every genome had a fitness.
    #[error(
        "{missing} of {total} genomes of generation {generation} have no fitness yet; report every genome's fitness before next_generation"
    )]
    GenerationIncomplete {
        /// How many genomes still lack a fitness.
        missing: usize,
        /// The population size.
        total: usize,
        /// The pool's current generation.
        generation: u64,
    },
    /// A slice handed to a [`crate::Network`] has the wrong length.
    #[error("network {what} slice has {got} values, expected {expected}; size it to the network")]
    Length {
        /// `inputs` or `outputs`.
        what: &'static str,
        /// The network's count.
        expected: usize,
        /// The slice's length.
        got: usize,
    },
    /// JSON could not be written or read (a snapshot's own checks arrive here too when it is
    /// read through serde).
    #[error("neat json: {0}")]
    Json(#[from] serde_json::Error),
}
