//! The evolution's knobs ([`NeatConfig`]): MarI/O's constants as defaults, and the checks
//! that refuse a value the algorithm cannot run with.

use serde::{Deserialize, Serialize};

use crate::error::NeatError;

/// Most genomes a hall of fame may hold.
pub const MAX_HALL_OF_FAME: usize = 1024;

/// Every constant of the NEAT run. `Default` is SethBling's MarI/O (`neatevolve.lua`); each
/// field names the MarI/O constant it stands for.
///
/// A "chance" above 1 means several attempts, as in MarI/O: while `p > 0`, mutate with
/// probability `p`, then `p -= 1` (so 2.0 is two sure attempts, 2.5 two sure and one at 50%).
/// The per-genome [`crate::MutationRates`] start at these chances and then drift.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NeatConfig {
    /// Genomes per generation, kept exactly every generation (MarI/O `Population` = 300).
    pub population: usize,
    /// Weight of the disjoint-and-excess term of the compatibility distance (MarI/O
    /// `DeltaDisjoint` = 2.0).
    pub delta_disjoint: f64,
    /// Weight of the mean weight difference of matching genes in the compatibility distance
    /// (MarI/O `DeltaWeights` = 0.4).
    pub delta_weights: f64,
    /// A genome joins a species whose representative is closer than this; at or beyond it
    /// against every species it founds a new one (MarI/O `DeltaThreshold` = 1.0).
    pub delta_threshold: f64,
    /// Generations a species may go without raising its top fitness before it is removed
    /// (MarI/O `StaleSpecies` = 15).
    pub stale_species: u32,
    /// Initial per-genome chance of perturbing all weights in one mutation (MarI/O
    /// `MutateConnectionsChance` = 0.25).
    pub mutate_connections_chance: f64,
    /// Chance that a point mutation nudges a weight by a uniform step in `±step` rather than
    /// drawing it anew in `±weight_range` (MarI/O `PerturbChance` = 0.90).
    pub perturb_chance: f64,
    /// Chance that a child is a crossover of two members of its species rather than a copy of
    /// one (MarI/O `CrossoverChance` = 0.75).
    pub crossover_chance: f64,
    /// Initial per-genome link-mutation chance (MarI/O `LinkMutationChance` = 2.0).
    pub link_mutation_chance: f64,
    /// Initial per-genome node-mutation chance (MarI/O `NodeMutationChance` = 0.50).
    pub node_mutation_chance: f64,
    /// Initial per-genome chance of a link from the bias node (MarI/O `BiasMutationChance` =
    /// 0.40).
    pub bias_mutation_chance: f64,
    /// Initial per-genome perturbation step (MarI/O `StepSize` = 0.1).
    pub step_size: f64,
    /// Initial per-genome chance of disabling one enabled gene (MarI/O
    /// `DisableMutationChance` = 0.4).
    pub disable_mutation_chance: f64,
    /// Initial per-genome chance of enabling one disabled gene (MarI/O
    /// `EnableMutationChance` = 0.2).
    pub enable_mutation_chance: f64,
    /// The most nodes (inputs, bias, outputs and hidden) one genome may hold; a node mutation
    /// that would pass it is skipped (MarI/O `MaxNodes` = 1000000, where output neurons are
    /// numbered from `MaxNodes + 1` and so cap the hidden ones the same way).
    pub max_nodes: usize,
    /// New weights (new links, and point mutations that do not perturb) are uniform in
    /// `[-weight_range, weight_range)` (MarI/O's `math.random() * 4 - 2`, so 2.0).
    pub weight_range: f64,
    /// Factor a mutation rate is multiplied by when it drifts down, once per mutation with
    /// probability 1/2 (MarI/O's 0.95).
    pub rate_decrease: f64,
    /// Factor a mutation rate is multiplied by when it drifts up, the other half of the time
    /// (MarI/O's 1.05263, about 1 / 0.95).
    pub rate_increase: f64,
    /// Distinct genomes the pool remembers as its hall of fame: the fittest single games of
    /// the whole run, one entry per distinct genome (MarI/O keeps only the best). Under
    /// noisy scoring the fittest game is partly luck; the learner replays these candidates
    /// to pick the genome it exports. 0 keeps none. Bookkeeping only: evolution is the same.
    pub hall_of_fame: usize,
}

impl Default for NeatConfig {
    fn default() -> Self {
        NeatConfig {
            population: 300,
            delta_disjoint: 2.0,
            delta_weights: 0.4,
            delta_threshold: 1.0,
            stale_species: 15,
            mutate_connections_chance: 0.25,
            perturb_chance: 0.90,
            crossover_chance: 0.75,
            link_mutation_chance: 2.0,
            node_mutation_chance: 0.50,
            bias_mutation_chance: 0.40,
            step_size: 0.1,
            disable_mutation_chance: 0.4,
            enable_mutation_chance: 0.2,
            max_nodes: 1_000_000,
            weight_range: 2.0,
            rate_decrease: 0.95,
            rate_increase: 1.05263,
            hall_of_fame: 32,
        }
    }
}

fn refuse(field: &'static str, value: impl ToString, fix: &'static str) -> NeatError {
    NeatError::Config {
        field,
        value: value.to_string(),
        fix,
    }
}

fn non_negative(field: &'static str, v: f64) -> Result<(), NeatError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(refuse(field, v, "must be a finite number >= 0"))
    }
}

fn positive(field: &'static str, v: f64) -> Result<(), NeatError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(refuse(field, v, "must be a finite number > 0"))
    }
}

fn probability(field: &'static str, v: f64) -> Result<(), NeatError> {
    if (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(refuse(field, v, "must be a probability in [0, 1]"))
    }
}

impl NeatConfig {
    /// Refuses any value the algorithm cannot run with, naming the field and the fix.
    pub fn validate(&self) -> Result<(), NeatError> {
        if self.population < 2 {
            return Err(refuse(
                "population",
                self.population,
                "must be at least 2 (crossover and speciation need two genomes)",
            ));
        }
        non_negative("delta_disjoint", self.delta_disjoint)?;
        non_negative("delta_weights", self.delta_weights)?;
        positive("delta_threshold", self.delta_threshold)?;
        if self.stale_species == 0 {
            return Err(refuse("stale_species", 0, "must be at least 1 generation"));
        }
        probability("mutate_connections_chance", self.mutate_connections_chance)?;
        probability("perturb_chance", self.perturb_chance)?;
        probability("crossover_chance", self.crossover_chance)?;
        non_negative("link_mutation_chance", self.link_mutation_chance)?;
        non_negative("node_mutation_chance", self.node_mutation_chance)?;
        non_negative("bias_mutation_chance", self.bias_mutation_chance)?;
        non_negative("step_size", self.step_size)?;
        non_negative("disable_mutation_chance", self.disable_mutation_chance)?;
        non_negative("enable_mutation_chance", self.enable_mutation_chance)?;
        if self.max_nodes < 3 || self.max_nodes > u32::MAX as usize {
            return Err(refuse(
                "max_nodes",
                self.max_nodes,
                "must be at least 3 (an input, the bias and an output) and at most 4294967295",
            ));
        }
        positive("weight_range", self.weight_range)?;
        positive("rate_decrease", self.rate_decrease)?;
        positive("rate_increase", self.rate_increase)?;
        if self.hall_of_fame > MAX_HALL_OF_FAME {
            return Err(refuse(
                "hall_of_fame",
                self.hall_of_fame,
                "must be at most 1024 genomes (each is kept in every checkpoint)",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_mario_and_valid() {
        let c = NeatConfig::default();
        c.validate().unwrap();
        assert_eq!(c.population, 300);
        assert_eq!(c.link_mutation_chance, 2.0);
        assert_eq!(c.max_nodes, 1_000_000);
    }

    fn refused(edit: impl FnOnce(&mut NeatConfig)) -> String {
        let mut c = NeatConfig::default();
        edit(&mut c);
        c.validate().unwrap_err().to_string()
    }

    #[test]
    fn bad_values_are_refused_naming_the_field() {
        let m = refused(|c| c.population = 1);
        assert!(
            m.starts_with("neat.population is 1, must be at least 2"),
            "{m}"
        );
        let m = refused(|c| c.delta_threshold = 0.0);
        assert!(m.contains("delta_threshold is 0"), "{m}");
        let m = refused(|c| c.node_mutation_chance = -0.5);
        assert!(m.contains("node_mutation_chance is -0.5"), "{m}");
        let m = refused(|c| c.perturb_chance = 1.5);
        assert!(
            m.contains("perturb_chance") && m.contains("probability"),
            "{m}"
        );
        let m = refused(|c| c.step_size = f64::NAN);
        assert!(m.contains("step_size is NaN"), "{m}");
        let m = refused(|c| c.stale_species = 0);
        assert!(m.contains("stale_species"), "{m}");
        let m = refused(|c| c.max_nodes = 2);
        assert!(m.contains("max_nodes"), "{m}");
        let m = refused(|c| c.rate_increase = f64::INFINITY);
        assert!(m.contains("rate_increase"), "{m}");
        let m = refused(|c| c.hall_of_fame = 5000);
        assert!(
            m.contains("hall_of_fame is 5000, must be at most 1024"),
            "{m}"
        );
    }

    #[test]
    fn unknown_keys_are_refused_and_missing_keys_default() {
        let err = serde_json::from_str::<NeatConfig>(r#"{"populaton": 10}"#).unwrap_err();
        assert!(
            err.to_string().contains("unknown field `populaton`"),
            "{err}"
        );
        let c: NeatConfig = serde_json::from_str(r#"{"population": 10}"#).unwrap();
        assert_eq!(c.population, 10);
        assert_eq!(c.delta_threshold, 1.0);
    }
}
