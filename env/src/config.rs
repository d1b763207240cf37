//! Serde configuration of an environment pipeline: which game, which actions, which
//! wrappers. Unknown keys are rejected; `validate` checks cross-field rules.

use crate::EnvError;
use crate::actions::ActionSet;
use crate::ram::Stage;
use serde::{Deserialize, Serialize};

/// Which part of the game an episode plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum GameMode {
    /// One stage (`stage`); episodes end on death or flag, like `SuperMarioBros-W-S-v0`.
    #[default]
    Stage,
    /// The whole game from 1-1; episodes end on game over, like `SuperMarioBros-v0`.
    FullGame,
    /// A stage drawn per episode from `stages`, like `SuperMarioBrosRandomStages`.
    RandomStages,
}

/// Which cartridge is played: both share the RAM layout the env reads, and differ in the
/// worlds they have and in which stages have an intro area.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Game {
    /// Super Mario Bros: worlds 1-8.
    #[default]
    Smb1,
    /// Super Mario Bros 2 (Japan), "The Lost Levels": worlds 1-9 and A-D (10-13).
    LostLevels,
}

impl Game {
    /// Number of worlds: 8, or 13 for the Lost Levels.
    pub fn worlds(&self) -> u8 {
        match self {
            Game::Smb1 => 8,
            Game::LostLevels => 13,
        }
    }

    /// The area number the game uses for `stage` (one further on after an intro area:
    /// worlds 1, 2, 4 and 7 of Super Mario Bros, worlds 1 and 3 of the Lost Levels).
    pub fn area(&self, stage: Stage) -> u8 {
        let intro = match self {
            Game::Smb1 => matches!(stage.world, 1 | 2 | 4 | 7),
            Game::LostLevels => matches!(stage.world, 1 | 3),
        };
        if intro && stage.stage >= 2 {
            stage.stage + 1
        } else {
            stage.stage
        }
    }
}

/// A built-in action set by name, or a list of button combinations.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ActionSpec {
    /// A built-in set: `right-only`, `simple`, `complex`, `right-jump`, `neat-14`.
    Named(String),
    /// One list of button names per action, e.g. `[["right"], ["right", "A"]]`.
    Custom(Vec<Vec<String>>),
}

impl Default for ActionSpec {
    fn default() -> Self {
        ActionSpec::Named("simple".to_owned())
    }
}

impl ActionSpec {
    /// The action set this names, or an error for an unknown set or button.
    pub fn build(&self) -> Result<ActionSet, EnvError> {
        match self {
            ActionSpec::Named(n) => ActionSet::named(n),
            ActionSpec::Custom(c) => ActionSet::from_combos("custom", c),
        }
    }
}

/// What the agent sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ObsKind {
    /// Screen pixels, max-pooled, grayscale (or RGB), resized, stacked.
    #[default]
    Pixels,
    /// The screen as a 13x16 grid read from RAM: 0 empty, 85 solid tile, 170 enemy,
    /// 255 Mario (uint8 so that pixels and tiles share the replay and the /255 scaling).
    Tiles,
    /// The tiles grid with a 14th row of Mario's state at pixel precision: position in
    /// his cell, speeds, jumping or not, A held or not ([`crate::tiles::tiles_state`]).
    TilesState,
    /// MarI/O's input box: the 13x13 metatiles around Mario, with the same codes (Mario
    /// is the centre and not marked); it follows him up and down.
    MarioBox,
}

/// Reward variants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RewardKind {
    /// The peer's (gym-super-mario-bros 7.4) reward summed over the skipped frames; also
    /// spelled `peer-v7`.
    #[default]
    #[serde(alias = "peer-v7")]
    Peer,
    /// gym-super-mario-bros 9.1's default reward (progress beyond the best x, clock, death,
    /// score / 100, coins x 5, power-up +-5, flag once; the `peer_v9` module), clipped per
    /// NES step and summed over the skipped frames.
    #[serde(rename = "peer-v9")]
    PeerV9,
    /// The clipped table of the DQN-vs-NEAT seed (+2 flag, -3 death, +1/+0.5/-0.1/-1/-1.5
    /// by the summed peer reward).
    Clipped,
    /// The shaped reward of the DQN/Rainbow/PPO seed (speed, stuck penalty with jump
    /// bonus, flag bonus by time left, death penalty).
    Shaped,
}

/// Parameters of the shaped reward.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShapedReward {
    /// x increase per agent step at or above which movement counts as fast.
    pub fast_dx: f32,
    /// Reward per pixel of x increase when fast.
    pub fast_scale: f32,
    /// Reward per pixel of x increase when slow.
    pub slow_scale: f32,
    /// Agent steps without x increase after which Mario counts as stuck.
    pub stuck_after: u32,
    /// Reward per stuck step when not jumping (negative).
    pub stuck_penalty: f32,
    /// Reward per stuck step when the action jumps (A pressed).
    pub jump_bonus: f32,
    /// Flat reward on reaching the flag.
    pub flag_bonus: f32,
    /// Reward per unit of in-game time left on reaching the flag.
    pub time_bonus: f32,
    /// Reward on death (negative).
    pub death_penalty: f32,
    /// Add to the peer's reward (the seed's DQN) instead of replacing it (the seed's PPO).
    pub add_to_peer: bool,
}

impl Default for ShapedReward {
    fn default() -> Self {
        Self {
            fast_dx: 8.0,
            fast_scale: 0.2,
            slow_scale: 0.05,
            stuck_after: 8,
            stuck_penalty: -0.5,
            jump_bonus: 0.2,
            flag_bonus: 50.0,
            time_bonus: 0.1,
            death_penalty: -50.0,
            add_to_peer: true,
        }
    }
}

/// The whole environment pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Which cartridge: `smb1` (default) or `lost-levels` (needs that game's ROM).
    pub game: Game,
    /// Which part of the game an episode plays.
    pub mode: GameMode,
    /// The stage of `mode = "stage"`, as W-S.
    pub stage: Stage,
    /// The stages `mode = "random-stages"` draws from.
    pub stages: Vec<Stage>,
    /// Built-in action set (right-only, simple, complex, right-jump, neat-14) or a list of
    /// button combinations such as [["right"], ["right", "A"]].
    pub actions: ActionSpec,
    /// NES steps per agent step; the action repeats and rewards sum.
    pub frame_skip: u32,
    /// Max-pool the last two frames of each agent step (hides sprite flicker).
    pub max_pool: bool,
    /// What the agent sees.
    pub observation: ObsKind,
    /// Grayscale pixels; false keeps RGB (3 channels a frame).
    pub grayscale: bool,
    /// Observation width after resizing (pixels only).
    pub width: usize,
    /// Observation height after resizing (pixels only).
    pub height: usize,
    /// Source rows dropped at the top and at the bottom of the 240-row screen before
    /// resizing (pixels only); `[8, 8]` keeps the 224 rows a television shows.
    pub crop_rows: [usize; 2],
    /// Frames stacked into one observation.
    pub stack: usize,
    /// Prepend a row to each grayscale pixel frame, 255 across when A was held on the
    /// game's last frame and 0 when not. A jump starts only on a fresh press of A and no
    /// frame shows whether it is held, so after a random action with A an agent on pixels
    /// alone presses jump and nothing happens; the row is its own last input, as R2D2 and
    /// Agent57 feed the previous action to the network (tiles-state has the same bit).
    pub a_held_row: bool,
    /// End the episode at the first life lost (only changes full-game mode; stage episodes
    /// already end on death).
    pub one_life: bool,
    /// Truncate (not terminate) episodes after this many agent steps; 0 = never.
    pub max_episode_steps: u32,
    /// Truncate when the best x position has not grown for this many agent steps; 0 = never.
    pub stuck_steps: u32,
    /// Reward variant.
    pub reward: RewardKind,
    /// Parameters of `reward = "shaped"`.
    pub shaped: ShapedReward,
    /// Seed for random-stage draws.
    pub seed: u64,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            game: Game::Smb1,
            mode: GameMode::Stage,
            stage: Stage { world: 1, stage: 1 },
            stages: vec![],
            actions: ActionSpec::default(),
            frame_skip: 4,
            max_pool: true,
            observation: ObsKind::Pixels,
            grayscale: true,
            width: 84,
            height: 84,
            crop_rows: [0, 0],
            stack: 4,
            a_held_row: false,
            one_life: true,
            max_episode_steps: 0,
            stuck_steps: 0,
            reward: RewardKind::Peer,
            shaped: ShapedReward::default(),
            seed: 0,
        }
    }
}

impl EnvConfig {
    /// Cross-field checks, each naming the key at fault.
    pub fn validate(&self) -> Result<(), EnvError> {
        let bad = |m: String| Err(EnvError::Config(m));
        if self.frame_skip == 0 {
            return bad("frame_skip must be at least 1".into());
        }
        if self.stack == 0 || self.stack > 16 {
            return bad(format!("stack must be 1..=16, got {}", self.stack));
        }
        if self.observation == ObsKind::Pixels
            && (self.width == 0 || self.height == 0 || self.width > 256 || self.height > 240)
        {
            return bad(format!(
                "width x height must be within 1..=256 x 1..=240 (a shrinking resize), got {}x{}",
                self.width, self.height
            ));
        }
        if self.crop_rows[0] + self.crop_rows[1] > 200 {
            return bad(format!(
                "crop_rows {:?} leave fewer than 40 of the 240 rows: crop less",
                self.crop_rows
            ));
        }
        if self.mode == GameMode::RandomStages && self.stages.is_empty() {
            return bad("mode = \"random-stages\" needs a non-empty stages list".into());
        }
        let worlds = self.game.worlds();
        if let Some(s) = std::iter::once(&self.stage)
            .chain(&self.stages)
            .find(|s| s.world == 0 || s.world > worlds || !(1..=4).contains(&s.stage))
        {
            return bad(format!(
                "stage {s} is not in game {:?}: worlds are 1..={worlds}, stages 1..=4",
                self.game
            ));
        }
        if self.observation != ObsKind::Pixels && !self.grayscale {
            return bad(
                "grayscale = false has no meaning for a tiles observation (\"tiles\", \"tiles-state\", \"mario-box\")"
                    .into(),
            );
        }
        if self.a_held_row && (self.observation != ObsKind::Pixels || !self.grayscale) {
            return bad(
                "a_held_row needs observation = \"pixels\" with grayscale = true (tiles-state holds the same bit in its state row): drop a_held_row or observe gray pixels"
                    .into(),
            );
        }
        self.actions.build()?;
        Ok(())
    }

    /// Channels of one processed frame.
    pub fn channels(&self) -> usize {
        if self.observation == ObsKind::Pixels && !self.grayscale {
            3
        } else {
            1
        }
    }

    /// (height, width) of one processed frame.
    pub fn frame_hw(&self) -> (usize, usize) {
        match self.observation {
            ObsKind::Pixels => (self.height + usize::from(self.a_held_row), self.width),
            ObsKind::Tiles => (crate::tiles::ROWS, crate::tiles::COLS),
            ObsKind::TilesState => (crate::tiles::STATE_ROWS, crate::tiles::COLS),
            ObsKind::MarioBox => (crate::tiles::BOX_SIDE, crate::tiles::BOX_SIDE),
        }
    }

    /// Bytes of one processed frame (all channels).
    pub fn frame_len(&self) -> usize {
        let (h, w) = self.frame_hw();
        self.channels() * h * w
    }

    /// Bytes of one stacked observation.
    pub fn obs_len(&self) -> usize {
        self.stack * self.frame_len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_toml_and_rejects_unknown_keys() {
        let c: EnvConfig = toml::from_str(
            "stage = \"4-2\"\nactions = [[\"right\"], [\"right\", \"A\"]]\nframe_skip = 4\nwidth = 96\n",
        )
        .unwrap();
        assert_eq!(c.stage, Stage { world: 4, stage: 2 });
        assert_eq!(c.actions.build().unwrap().pads(), &[0x80, 0x81]);
        assert_eq!(c.width, 96);
        c.validate().unwrap();
        let err = toml::from_str::<EnvConfig>("framskip = 4\n").unwrap_err();
        assert!(err.to_string().contains("framskip"), "{err}");
        let err = toml::from_str::<EnvConfig>("stage = \"9-9\"\n").unwrap_err();
        assert!(err.to_string().contains("9-9"), "{err}");
    }

    #[test]
    fn reward_names_and_games() {
        let c: EnvConfig = toml::from_str("reward = \"peer-v9\"\n").unwrap();
        assert_eq!(c.reward, RewardKind::PeerV9);
        let c: EnvConfig = toml::from_str("reward = \"peer-v7\"\n").unwrap();
        assert_eq!(c.reward, RewardKind::Peer);
        let c: EnvConfig = toml::from_str("reward = \"peer\"\ngame = \"lost-levels\"\n").unwrap();
        assert_eq!((c.reward, c.game), (RewardKind::Peer, Game::LostLevels));
        assert_eq!(EnvConfig::default().reward, RewardKind::Peer);
        assert!(toml::from_str::<EnvConfig>("reward = \"peer-v8\"\n").is_err());
        let s = |w, st| Stage {
            world: w,
            stage: st,
        };
        assert_eq!(Game::Smb1.area(s(1, 2)), 3);
        assert_eq!(Game::Smb1.area(s(3, 2)), 2);
        assert_eq!(Game::LostLevels.area(s(3, 2)), 3);
        assert_eq!(Game::LostLevels.area(s(2, 2)), 2);
        let c = EnvConfig {
            stage: s(10, 1),
            ..EnvConfig::default()
        };
        assert!(c.validate().unwrap_err().to_string().contains("10-1"));
        let c = EnvConfig {
            game: Game::LostLevels,
            ..c
        };
        c.validate().unwrap();
    }

    #[test]
    fn validate_names_the_key() {
        let c = EnvConfig {
            frame_skip: 0,
            ..EnvConfig::default()
        };
        assert!(c.validate().unwrap_err().to_string().contains("frame_skip"));
        let c = EnvConfig {
            mode: GameMode::RandomStages,
            ..EnvConfig::default()
        };
        assert!(c.validate().unwrap_err().to_string().contains("stages"));
        let c = EnvConfig {
            width: 300,
            ..EnvConfig::default()
        };
        assert!(c.validate().unwrap_err().to_string().contains("width"));
        let held = EnvConfig {
            a_held_row: true,
            height: 52,
            ..EnvConfig::default()
        };
        held.validate().unwrap();
        assert_eq!(
            held.frame_hw(),
            (53, 84),
            "the row is on top of the 52 image rows"
        );
        for c in [
            EnvConfig {
                grayscale: false,
                ..held.clone()
            },
            EnvConfig {
                observation: ObsKind::Tiles,
                ..held.clone()
            },
        ] {
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains("a_held_row"), "{e}");
        }
    }
}
