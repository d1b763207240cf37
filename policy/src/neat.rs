//! NEAT genomes as one more [`Policy`]: how an observation becomes a genome's inputs
//! ([`InputEncoding`]), the exported genome file ([`GenomeFile`], what `warpzone eval` plays
//! and MarI/O users inspect), and [`NeatPolicy`], a compiled genome acting on uint8
//! observations without libtorch.

use std::cell::RefCell;

use serde::{Deserialize, Serialize};
use warpzone_common::batch::ObsShape;
use warpzone_common::rng::Rng;
use warpzone_neat::{Genome, Network};

use crate::inference::Policy;
use crate::model::ModelError;

/// The `format` field of every genome file.
pub const GENOME_FORMAT: &str = "warpzone-neat-genome";
/// The genome file layout this build writes and reads.
pub const GENOME_FILE_VERSION: u32 = 1;

/// How the bytes of an observation become a genome's inputs, one input per byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InputEncoding {
    /// The tiles grid, MarI/O's values: empty 0, solid 1, enemy -1, and Mario 0.5 (MarI/O
    /// centres its box on Mario; a screen-wide grid has to say where he is).
    Tiles,
    /// Gray-scale pixels scaled to [0, 1] (the seed's input).
    Pixels,
}

impl InputEncoding {
    /// Writes one input per byte of `obs` into `out` (equal lengths).
    pub fn encode(self, obs: &[u8], out: &mut [f32]) {
        match self {
            InputEncoding::Tiles => {
                for (o, &b) in out.iter_mut().zip(obs) {
                    *o = tile_input(b);
                }
            }
            InputEncoding::Pixels => {
                for (o, &b) in out.iter_mut().zip(obs) {
                    *o = f32::from(b) / 255.0;
                }
            }
        }
    }
}

/// The env's tiles codes (0 empty, 85 solid, 170 enemy, 255 Mario) as MarI/O's inputs;
/// any other byte counts as solid.
fn tile_input(code: u8) -> f32 {
    match code {
        0 => 0.0,
        170 => -1.0,
        255 => 0.5,
        _ => 1.0,
    }
}

/// How a genome is scored, after seed 002 and MarI/O: the game runs until Mario has not
/// advanced for `timeout_frames + frames / timeout_growth` frames (or the episode ends:
/// a life lost, the flag, the clock); fitness is the distance travelled right minus
/// `frame_penalty` per frame, plus `flag_bonus` at the flag.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvaluationRules {
    /// Frames without progress allowed at the start (MarI/O `TimeoutConstant` = 20).
    pub timeout_frames: u32,
    /// The allowance grows by the frames played divided by this (the seed's and MarI/O's 4).
    pub timeout_growth: f64,
    /// Fitness lost per frame played (the seed's and MarI/O's 1/2).
    pub frame_penalty: f64,
    /// Fitness added for reaching the flag (MarI/O's 1000; the seed is silent).
    pub flag_bonus: f64,
    /// Chance that an agent step plays a uniformly random action instead of the genome's
    /// (0, the default, plays the seed's deterministic games). Every game of a
    /// deterministic genome from the same start is the same game, so without noise
    /// evolution can reward a memorised run that one stray action ends; scoring under the
    /// evaluation protocol's noise (`warpzone eval`: 0.05) measures fitness the way the
    /// genome will be judged.
    /// The draws depend only on the generation and the genome id, so a re-leased genome
    /// scores the same on any actor.
    pub epsilon: f64,
}

impl Default for EvaluationRules {
    fn default() -> Self {
        EvaluationRules {
            timeout_frames: 20,
            timeout_growth: 4.0,
            frame_penalty: 0.5,
            flag_bonus: 1000.0,
            epsilon: 0.0,
        }
    }
}

impl EvaluationRules {
    /// Refuses values no evaluation can run with, naming the field and the fix.
    pub fn validate(&self) -> Result<(), String> {
        if self.timeout_frames == 0 {
            return Err("learner.neat.evaluation.timeout_frames is 0: give Mario at least 1 frame to move (MarI/O: 20)".into());
        }
        if !(self.timeout_growth.is_finite() && self.timeout_growth > 0.0) {
            return Err(format!(
                "learner.neat.evaluation.timeout_growth is {}, must be a number > 0 (MarI/O: 4)",
                self.timeout_growth
            ));
        }
        for (field, v) in [
            ("frame_penalty", self.frame_penalty),
            ("flag_bonus", self.flag_bonus),
        ] {
            if !v.is_finite() {
                return Err(format!(
                    "learner.neat.evaluation.{field} is {v}, must be a finite number"
                ));
            }
        }
        if !(0.0..=1.0).contains(&self.epsilon) {
            return Err(format!(
                "learner.neat.evaluation.epsilon is {}, must be in 0..=1 (0 plays the genome's own actions; the evaluation protocol uses 0.05)",
                self.epsilon
            ));
        }
        Ok(())
    }

    /// The exploration draws of one genome's game: seeded by the generation and the genome
    /// id alone, so that whichever actor plays it (a lapsed lease re-issued) plays the
    /// same game.
    pub fn noise(generation: u64, genome_id: u64) -> Rng {
        let mixed = Rng::new(generation ^ 0x4E45_4154_0000_0000).next_u64()
            ^ genome_id.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        Rng::new(mixed)
    }

    /// The action to play: the genome's `greedy` one, or with chance `epsilon` one drawn
    /// uniformly from `num_actions` (the draws `warpzone eval` makes at its epsilon).
    pub fn act(&self, rng: &mut Rng, greedy: usize, num_actions: usize) -> usize {
        crate::exploration::explore(rng, self.epsilon, num_actions).unwrap_or(greedy)
    }
}

/// One genome's game in progress under [`EvaluationRules`]: fed each agent step's x
/// position and frames, it says when the game is over and what it scored.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    start_x: u32,
    max_x: u32,
    frames: u64,
    steps: u64,
    last_progress: u64,
    flag: bool,
}

/// A finished evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scored {
    /// The fitness.
    pub fitness: f64,
    /// Furthest x position reached.
    pub max_x: u32,
    /// Frames played.
    pub frames: u64,
    /// Agent steps taken.
    pub steps: u64,
    /// The flag was reached.
    pub flag: bool,
}

impl Evaluation {
    /// A game starting at x position `start_x`.
    pub fn new(start_x: u32) -> Evaluation {
        Evaluation {
            start_x,
            max_x: start_x,
            frames: 0,
            steps: 0,
            last_progress: 0,
            flag: false,
        }
    }

    /// Records one agent step that played `frames` game steps (the peer's `env.step` calls;
    /// hidden frames not counted) and left Mario at `x`; true when
    /// the game is over by the stall rule (the caller also ends it when the episode ends).
    pub fn step(&mut self, rules: &EvaluationRules, x: u32, frames: u32, flag: bool) -> bool {
        self.frames += u64::from(frames);
        self.steps += 1;
        self.flag |= flag;
        if x > self.max_x {
            self.max_x = x;
            self.last_progress = self.frames;
        }
        let stalled = (self.frames - self.last_progress) as f64;
        stalled >= f64::from(rules.timeout_frames) + self.frames as f64 / rules.timeout_growth
    }

    /// The score so far.
    pub fn score(&self, rules: &EvaluationRules) -> Scored {
        let distance = f64::from(self.max_x.saturating_sub(self.start_x));
        let bonus = if self.flag { rules.flag_bonus } else { 0.0 };
        Scored {
            fitness: distance - rules.frame_penalty * self.frames as f64 + bonus,
            max_x: self.max_x,
            frames: self.frames,
            steps: self.steps,
            flag: self.flag,
        }
    }
}

/// A genome with what it was evolved for, as JSON: the env observation it reads, its
/// action count and where it came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GenomeFile {
    /// Always [`GENOME_FORMAT`].
    pub format: String,
    /// [`GENOME_FILE_VERSION`].
    pub version: u32,
    /// How observations become inputs.
    pub encoding: InputEncoding,
    /// The observation shape (stack x height x width bytes = the genome's inputs).
    pub obs: ObsShape,
    /// Actions of the env's action set (the genome's outputs).
    pub num_actions: usize,
    /// The action set's name (`neat-14`), for readers.
    pub action_set: String,
    /// Generation it was scored in.
    pub generation: u64,
    /// Its id in the pool.
    pub genome_id: u64,
    /// The fitness it was scored with: its training game's, or for the genome a run's
    /// final selection chose, its mean over the selection's games.
    pub fitness: f64,
    /// The genome.
    pub genome: Genome,
}

impl GenomeFile {
    /// Parses and checks a genome file: its format, version, and that the genome's inputs
    /// and outputs fit the observation and the action count it names.
    pub fn from_json(bytes: &[u8]) -> Result<GenomeFile, ModelError> {
        let f: GenomeFile = serde_json::from_slice(bytes).map_err(|e| {
            ModelError::Genome(format!(
                "not a warpzone genome file ({e}); use a best-genome.json a neat run wrote"
            ))
        })?;
        if f.format != GENOME_FORMAT || f.version != GENOME_FILE_VERSION {
            return Err(ModelError::Genome(format!(
                "format {:?} version {}, this build reads {GENOME_FORMAT:?} version {GENOME_FILE_VERSION}",
                f.format, f.version
            )));
        }
        if f.genome.num_inputs() != f.obs.len() || f.genome.num_outputs() != f.num_actions {
            return Err(ModelError::Genome(format!(
                "the genome has {} inputs and {} outputs, the file names {} observation bytes and {} actions",
                f.genome.num_inputs(),
                f.genome.num_outputs(),
                f.obs.len(),
                f.num_actions
            )));
        }
        Ok(f)
    }

    /// Pretty JSON, as written next to a run's checkpoints.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}

/// Whether `bytes` look like a genome file rather than safetensors (which start with an
/// 8-byte little-endian header length, never with `{`).
pub fn is_genome_file(bytes: &[u8]) -> bool {
    bytes.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'{')
}

/// A compiled genome acting for a batch of observations, one activation each. Scores are
/// the outputs in (-1, 1); the greedy action is their argmax, ties to the lowest index, as
/// MarI/O presses its buttons. Owned by one thread.
#[derive(Debug)]
pub struct NeatPolicy {
    net: RefCell<Network>,
    inputs: RefCell<Vec<f32>>,
    encoding: InputEncoding,
    obs: ObsShape,
    num_actions: usize,
    version: u64,
}

impl NeatPolicy {
    /// Compiles `genome` for observations of `obs` encoded by `encoding`; refused unless its
    /// inputs and outputs fit. `version` is what [`Policy::version`] reports (the genome id).
    pub fn new(
        genome: &Genome,
        encoding: InputEncoding,
        obs: ObsShape,
        num_actions: usize,
        version: u64,
    ) -> Result<NeatPolicy, ModelError> {
        if genome.num_inputs() != obs.len() || genome.num_outputs() != num_actions {
            return Err(ModelError::Genome(format!(
                "the genome has {} inputs and {} outputs, the env gives {} observation bytes ({obs:?}) and {num_actions} actions: evaluate it on the env it was evolved on",
                genome.num_inputs(),
                genome.num_outputs(),
                obs.len()
            )));
        }
        Ok(NeatPolicy {
            net: RefCell::new(Network::from_genome(genome)),
            inputs: RefCell::new(vec![0.0; obs.len()]),
            encoding,
            obs,
            num_actions,
            version,
        })
    }

    /// The policy of a genome file.
    pub fn from_file(file: &GenomeFile) -> Result<NeatPolicy, ModelError> {
        NeatPolicy::new(
            &file.genome,
            file.encoding,
            file.obs,
            file.num_actions,
            file.genome_id,
        )
    }

    /// The greedy action for one observation, without allocating.
    pub fn act_one(&self, obs: &[u8]) -> Result<usize, ModelError> {
        self.check(obs, 1)?;
        let mut inputs = self.inputs.borrow_mut();
        self.encoding.encode(obs, &mut inputs);
        self.net
            .borrow_mut()
            .activate_action(&inputs)
            .map_err(|e| ModelError::Genome(e.to_string()))
    }

    fn check(&self, obs: &[u8], batch: usize) -> Result<(), ModelError> {
        if obs.len() != batch * self.obs.len() {
            return Err(ModelError::BadObs {
                got: obs.len(),
                batch,
                per_obs: self.obs.len(),
                shape: self.obs,
            });
        }
        Ok(())
    }
}

impl Policy for NeatPolicy {
    fn num_actions(&self) -> usize {
        self.num_actions
    }

    fn version(&self) -> u64 {
        self.version
    }

    /// The output activations; a genome has no exploration of its own.
    fn scores(&self, obs: &[u8], batch: usize, _explore: bool) -> Result<Vec<f32>, ModelError> {
        self.check(obs, batch)?;
        let mut scores = vec![0.0; batch * self.num_actions];
        let mut inputs = self.inputs.borrow_mut();
        let mut net = self.net.borrow_mut();
        for (row, out) in obs
            .chunks_exact(self.obs.len())
            .zip(scores.chunks_exact_mut(self.num_actions))
        {
            self.encoding.encode(row, &mut inputs);
            net.activate(&inputs, out)
                .map_err(|e| ModelError::Genome(e.to_string()))?;
        }
        Ok(scores)
    }

    /// Replaces the genome from a genome file's bytes.
    fn load(&mut self, bytes: &[u8]) -> Result<u64, ModelError> {
        let file = GenomeFile::from_json(bytes)?;
        *self = NeatPolicy::from_file(&file)?;
        Ok(self.version)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use warpzone_neat::{NeatConfig, Pool};

    fn shape() -> ObsShape {
        ObsShape {
            stack: 1,
            height: 2,
            width: 3,
        }
    }

    fn file(genome: Genome) -> GenomeFile {
        GenomeFile {
            format: GENOME_FORMAT.into(),
            version: GENOME_FILE_VERSION,
            encoding: InputEncoding::Tiles,
            obs: shape(),
            num_actions: 4,
            action_set: "test".into(),
            generation: 3,
            genome_id: 17,
            fitness: 12.5,
            genome,
        }
    }

    fn genomes() -> Vec<Genome> {
        let config = NeatConfig {
            population: 12,
            ..NeatConfig::default()
        };
        let pool = Pool::new(config, 6, 4, 5).unwrap();
        pool.genomes().iter().map(|m| m.genome.clone()).collect()
    }

    #[test]
    fn the_stall_rule_grows_with_frames_and_fitness_pays_distance_minus_time() {
        let rules = EvaluationRules::default();
        // Standing still from the start: over after 20 frames + frames / 4, i.e. at 28
        // frames (28 >= 20 + 7), the 7th step of 4 frames.
        let mut e = Evaluation::new(40);
        let ends: Vec<bool> = (0..7).map(|_| e.step(&rules, 40, 4, false)).collect();
        assert_eq!(ends, [false, false, false, false, false, false, true]);
        let s = e.score(&rules);
        assert_eq!((s.fitness, s.max_x, s.frames, s.steps), (-14.0, 40, 28, 7));
        // Progress resets the count; after 400 frames the allowance is 20 + 100 frames.
        let mut e = Evaluation::new(40);
        for i in 0..100 {
            assert!(!e.step(&rules, 41 + i, 4, false));
        }
        let mut stalled = 0;
        while !e.step(&rules, 140, 4, false) {
            stalled += 4;
        }
        // Ends once 4k >= 20 + (400 + 4k) / 4, at k = 40 steps (160 >= 20 + 140).
        assert_eq!(stalled + 4, 160);
        let s = e.score(&rules);
        assert_eq!(s.fitness, 100.0 - 0.5 * 560.0);
        let mut e = Evaluation::new(40);
        e.step(&rules, 3200, 4, true);
        assert_eq!(e.score(&rules).fitness, 3160.0 - 2.0 + 1000.0);
        assert!(rules.validate().is_ok());
        let bad = EvaluationRules {
            timeout_growth: 0.0,
            ..rules
        };
        assert!(bad.validate().unwrap_err().contains("timeout_growth"));
    }

    #[test]
    fn noise_is_a_function_of_generation_and_genome_and_epsilon_is_its_rate() {
        let draws = |g, id| {
            let mut r = EvaluationRules::noise(g, id);
            (0..4).map(|_| r.next_u64()).collect::<Vec<_>>()
        };
        assert_eq!(draws(3, 17), draws(3, 17));
        assert_ne!(draws(3, 17), draws(3, 18));
        assert_ne!(draws(3, 17), draws(4, 17));
        let count_random = |epsilon: f64| {
            let rules = EvaluationRules {
                epsilon,
                ..EvaluationRules::default()
            };
            let mut rng = EvaluationRules::noise(1, 1);
            (0..10_000)
                .filter(|_| rules.act(&mut rng, 99, 14) != 99)
                .count()
        };
        assert_eq!(count_random(0.0), 0);
        assert_eq!(count_random(1.0), 10_000);
        // 5% of steps draw, and a draw is any of the 14 actions (so never the greedy 99
        // here): about 500 of 10,000.
        let n = count_random(0.05);
        assert!(
            (400..600).contains(&n),
            "{n} random actions at epsilon 0.05"
        );
        let bad = EvaluationRules {
            epsilon: 1.5,
            ..EvaluationRules::default()
        };
        assert!(bad.validate().unwrap_err().contains("epsilon is 1.5"));
    }

    #[test]
    fn tiles_become_mario_s_values() {
        let mut out = [9.0; 5];
        InputEncoding::Tiles.encode(&[0, 85, 170, 255, 7], &mut out);
        assert_eq!(out, [0.0, 1.0, -1.0, 0.5, 1.0]);
        InputEncoding::Pixels.encode(&[0, 255, 51, 0, 0], &mut out);
        assert_eq!(out[..3], [0.0, 1.0, 0.2]);
    }

    #[test]
    fn scores_match_the_network_and_greedy_is_their_argmax() {
        let obs: Vec<u8> = vec![0, 85, 170, 255, 85, 0, 170, 170, 0, 0, 85, 255];
        for g in genomes() {
            let p = NeatPolicy::new(&g, InputEncoding::Tiles, shape(), 4, 1).unwrap();
            let scores = p.scores(&obs, 2, false).unwrap();
            let mut net = Network::from_genome(&g);
            for (row, s) in obs.chunks(6).zip(scores.chunks(4)) {
                let mut inputs = [0.0; 6];
                InputEncoding::Tiles.encode(row, &mut inputs);
                let mut want = [0.0; 4];
                net.activate(&inputs, &mut want).unwrap();
                assert_eq!(s, want);
            }
            let greedy = p.greedy(&obs, 2).unwrap();
            assert_eq!(greedy[0] as usize, p.act_one(&obs[..6]).unwrap());
            assert_eq!(greedy[1] as usize, p.act_one(&obs[6..]).unwrap());
        }
    }

    #[test]
    fn a_genome_file_round_trips_and_bad_ones_are_refused() {
        let g = genomes().remove(0);
        let f = file(g.clone());
        let json = f.to_json();
        assert!(is_genome_file(json.as_bytes()));
        assert!(!is_genome_file(&[8, 0, 0, 0, 0, 0, 0, 0, b'{']));
        assert_eq!(GenomeFile::from_json(json.as_bytes()).unwrap(), f);
        let mut p = NeatPolicy::from_file(&f).unwrap();
        assert_eq!(p.load(json.as_bytes()).unwrap(), 17);

        let wrong = GenomeFile {
            num_actions: 5,
            ..f.clone()
        };
        let e = GenomeFile::from_json(wrong.to_json().as_bytes()).unwrap_err();
        assert!(e.to_string().contains("4 outputs"), "{e}");
        let old = GenomeFile {
            version: 0,
            ..f.clone()
        };
        let e = GenomeFile::from_json(old.to_json().as_bytes()).unwrap_err();
        assert!(e.to_string().contains("version 0"), "{e}");
        let e = GenomeFile::from_json(b"{\"format\": 1}").unwrap_err();
        assert!(e.to_string().contains("not a warpzone genome file"), "{e}");
        let e = NeatPolicy::new(&g, InputEncoding::Tiles, shape(), 3, 0).unwrap_err();
        assert!(e.to_string().contains("evaluate it on the env"), "{e}");
        let p = NeatPolicy::from_file(&f).unwrap();
        let e = p.scores(&[0; 7], 1, false).unwrap_err();
        assert!(matches!(e, ModelError::BadObs { got: 7, .. }), "{e}");
    }
}
