//! NEAT's settings (`[learner.neat]`): the evolution's constants (MarI/O's by default, in
//! `warpzone_neat::NeatConfig`), the seed's evaluation rules (shared with the actors that
//! apply them), the generation budget and the leases that hand genomes to actors.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use warpzone_neat::NeatConfig;
use warpzone_policy::neat::{EvaluationRules, InputEncoding};

/// Most genomes one lease may hold: a lease reply stays small and one slow actor cannot sit
/// on a whole generation.
pub const MAX_LEASE_GENOMES: usize = 1024;

/// Most selection games per candidate.
pub const MAX_SELECTION_GAMES: usize = 1000;

/// The NEAT coordinator's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NeatSection {
    /// Stop after this many generations (the seed ran 320); `None` evolves until stopped.
    pub generations: Option<u64>,
    /// Seconds a lease holds before its unscored genomes go to another actor (an actor that
    /// died or hangs). Longer than the slowest batch of evaluations an actor takes.
    pub lease_s: f64,
    /// Most genomes one actor holds at a time; each actor asks for about its env count.
    pub lease_genomes: usize,
    /// The evolution's constants.
    pub evolution: NeatConfig,
    /// When a genome's game ends and what fitness it earns; actors read these.
    pub evaluation: EvaluationRules,
    /// After the last generation, each hall-of-fame genome (`evolution.hall_of_fame`) plays
    /// this many more games under fresh noise and the best mean is the genome exported:
    /// under noise the fittest single game is partly luck. Only with `evaluation.epsilon >
    /// 0` (without noise every game of a genome is the same, so the best single game is
    /// exported as the seed does); 0 turns it off.
    pub selection_games: usize,
    /// How observations become a genome's inputs; `warpzone` sets it from `env.observation`.
    pub encoding: InputEncoding,
    /// The env's action set, named in exported genomes; `warpzone` sets it from `env.actions`.
    pub action_set: String,
    /// Where the best genome (JSON and a drawing) and the fitness charts go; `None` uses
    /// `checkpoint.dir` (`warpzone train`: the run's `neat/`).
    pub out_dir: Option<PathBuf>,
}

impl Default for NeatSection {
    fn default() -> Self {
        NeatSection {
            generations: None,
            lease_s: 60.0,
            lease_genomes: 64,
            evolution: NeatConfig::default(),
            evaluation: EvaluationRules::default(),
            selection_games: 100,
            encoding: InputEncoding::Tiles,
            action_set: "neat-14".into(),
            out_dir: None,
        }
    }
}

impl NeatSection {
    /// Refuses values the coordinator cannot run with; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.generations == Some(0) {
            return Err(
                "generations is 0: evolve at least 1 generation, or leave it unset to run until stopped"
                    .into(),
            );
        }
        if !(self.lease_s.is_finite() && self.lease_s >= 0.1) {
            return Err(format!(
                "lease_s is {}, must be at least 0.1 seconds (the default is 60)",
                self.lease_s
            ));
        }
        if self.lease_genomes == 0 || self.lease_genomes > MAX_LEASE_GENOMES {
            return Err(format!(
                "lease_genomes is {}, must be in 1..={MAX_LEASE_GENOMES}",
                self.lease_genomes
            ));
        }
        if self.selection_games > MAX_SELECTION_GAMES {
            return Err(format!(
                "selection_games is {}, must be at most {MAX_SELECTION_GAMES} (100, the default, ranks 32 candidates well)",
                self.selection_games
            ));
        }
        self.evolution.validate().map_err(|e| e.to_string())?;
        self.evaluation.validate()
    }

    /// Games each hall-of-fame genome plays in the final selection: none without noise.
    pub fn effective_selection_games(&self) -> usize {
        if self.evaluation.epsilon > 0.0 {
            self.selection_games
        } else {
            0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_bad_values_name_their_field() {
        NeatSection::default().validate().unwrap();
        let bad = |edit: fn(&mut NeatSection)| {
            let mut s = NeatSection::default();
            edit(&mut s);
            s.validate().unwrap_err()
        };
        assert!(bad(|s| s.generations = Some(0)).contains("generations is 0"));
        assert!(bad(|s| s.lease_s = f64::NAN).contains("lease_s is NaN"));
        assert!(bad(|s| s.lease_genomes = 0).contains("lease_genomes is 0"));
        assert!(bad(|s| s.selection_games = 5000).contains("selection_games is 5000"));
        let mut s = NeatSection::default();
        assert_eq!(
            s.effective_selection_games(),
            0,
            "no noise: nothing to average"
        );
        s.evaluation.epsilon = 0.05;
        assert_eq!(s.effective_selection_games(), 100);
        assert!(bad(|s| s.evolution.population = 1).contains("neat.population is 1"));
        assert!(bad(|s| s.evaluation.timeout_frames = 0).contains("timeout_frames"));
        let e = toml::from_str::<NeatSection>("generation = 3").unwrap_err();
        assert!(e.to_string().contains("unknown field `generation`"), "{e}");
        let s: NeatSection =
            toml::from_str("generations = 3\n[evolution]\npopulation = 50\n").unwrap();
        assert_eq!((s.generations, s.evolution.population), (Some(3), 50));
        assert_eq!(s.evolution.delta_threshold, 1.0);
    }
}
