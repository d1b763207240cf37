//! What the game's RAM means: the peer's `info` fields, episode predicates and stages.
//!
//! Addresses and rules follow gym-super-mario-bros 7.4.0 (see the project's
//! smb-env-facts.md); every function here is a pure read of the 2 KiB work RAM.

use crate::EnvError;
use serde::{Deserialize, Serialize};

/// The 2 KiB CPU work RAM ($0000-$07FF).
pub type Ram = [u8; 2048];

/// A stage: world 1..=8, stage 1..=4.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Stage {
    /// World, 1..=8.
    pub world: u8,
    /// Stage within the world, 1..=4.
    pub stage: u8,
}

impl Stage {
    /// `world-stage`, or [`EnvError::UnknownStage`] outside 1..=8 / 1..=4.
    pub fn new(world: u8, stage: u8) -> Result<Self, EnvError> {
        if !(1..=8).contains(&world) || !(1..=4).contains(&stage) {
            return Err(EnvError::UnknownStage(format!("{world}-{stage}")));
        }
        Ok(Self { world, stage })
    }

    /// All 32 stages in order.
    pub fn all() -> Vec<Stage> {
        (1..=8)
            .flat_map(|w| (1..=4).map(move |s| Stage { world: w, stage: s }))
            .collect()
    }

    /// The area number the game uses: worlds 1, 2, 4 and 7 have an intro area before
    /// stage 2, so their later stages are one area further on.
    pub fn area(&self) -> u8 {
        if matches!(self.world, 1 | 2 | 4 | 7) && self.stage >= 2 {
            self.stage + 1
        } else {
            self.stage
        }
    }
}

impl std::str::FromStr for Stage {
    type Err = EnvError;
    fn from_str(s: &str) -> Result<Self, EnvError> {
        let bad = || EnvError::UnknownStage(s.to_owned());
        let (w, st) = s.trim().split_once('-').ok_or_else(bad)?;
        let w: u8 = w.parse().map_err(|_| bad())?;
        let st: u8 = st.parse().map_err(|_| bad())?;
        Stage::new(w, st).map_err(|_| bad())
    }
}

impl TryFrom<String> for Stage {
    type Error = EnvError;
    fn try_from(s: String) -> Result<Self, EnvError> {
        s.parse()
    }
}

impl From<Stage> for String {
    fn from(s: Stage) -> String {
        s.to_string()
    }
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}-{}", self.world, self.stage)
    }
}

/// Mario's power-up state, as the peer names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// Small Mario.
    Small,
    /// Super (big) Mario.
    Tall,
    /// Fire Mario.
    Fireball,
}

impl Status {
    /// The peer's string: `small`, `tall` or `fireball`.
    pub fn as_str(&self) -> &'static str {
        match self {
            Status::Small => "small",
            Status::Tall => "tall",
            Status::Fireball => "fireball",
        }
    }
}

/// The peer's `info` dict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Info {
    /// Coins collected, 0..=99.
    pub coins: u32,
    /// Mario reached the flagpole or the end of the world ([`flag_get`]).
    pub flag_get: bool,
    /// Lives byte ($075A): lives left besides the current one, 0xFF after the last is lost.
    pub life: u8,
    /// Score as the six digits the game keeps.
    pub score: u32,
    /// Stage within the world, 1-based.
    pub stage: u8,
    /// Power-up state.
    pub status: Status,
    /// In-game clock ([`time`]), counting down.
    pub time: u32,
    /// World, 1-based.
    pub world: u8,
    /// Mario's level x in pixels ([`x_pos`]).
    pub x_pos: u32,
    /// Mario's height in the peer's units ([`y_pos`]).
    pub y_pos: u32,
}

/// Reads decimal digits stored one per byte, as the game keeps score, time and coins.
///
/// The peer joins the bytes' decimal strings and parses the result; bytes are 0..=9 in
/// practice, and this reproduces the join for any byte value.
fn digits(ram: &Ram, addr: usize, len: usize) -> u32 {
    let mut v: u64 = 0;
    for &b in &ram[addr..addr + len] {
        let scale = if b >= 100 {
            1000
        } else if b >= 10 {
            100
        } else {
            10
        };
        v = v.saturating_mul(scale).saturating_add(b as u64);
    }
    v.min(u32::MAX as u64) as u32
}

/// Mario's x in the level, in pixels: page ($6D) * 256 + x on the page ($86).
pub fn x_pos(ram: &Ram) -> u32 {
    ram[0x6D] as u32 * 256 + ram[0x86] as u32
}

/// Mario's height as the peer reports it: 255 minus his screen y ($03B8), plus 255 while
/// he is above the screen ($B5 = 0); larger is higher.
pub fn y_pos(ram: &Ram) -> u32 {
    let y_pixel = ram[0x03B8] as u32;
    if ram[0xB5] < 1 {
        255 + (255 - y_pixel)
    } else {
        255 - y_pixel
    }
}

/// The in-game clock, three decimal digits at $07F8; 0 on the title screen.
pub fn time(ram: &Ram) -> u32 {
    digits(ram, 0x07F8, 3)
}

/// The lives byte ($075A): lives left besides the current one, 0xFF once the game is over.
pub fn life(ram: &Ram) -> u8 {
    ram[0x075A]
}

/// Mario's state byte ($000E): 0x06 dead, 0x08 normal play, 0x0B dying, others transitions.
pub fn player_state(ram: &Ram) -> u8 {
    ram[0x000E]
}

/// Mario is dying (state 0x0B) or has fallen below the screen ($B5 > 1).
pub fn is_dying(ram: &Ram) -> bool {
    player_state(ram) == 0x0B || ram[0xB5] > 1
}

/// Mario is dead (state 0x06).
pub fn is_dead(ram: &Ram) -> bool {
    player_state(ram) == 0x06
}

/// The last life is lost (lives byte 0xFF).
pub fn is_game_over(ram: &Ram) -> bool {
    life(ram) == 0xFF
}

/// Mario is in a transition the peer fast-forwards with no-op frames.
pub fn is_busy(ram: &Ram) -> bool {
    matches!(player_state(ram), 0x00..=0x05 | 0x07)
}

/// The world's last stage is cleared (game mode $0770 is 2).
pub fn is_world_over(ram: &Ram) -> bool {
    ram[0x0770] == 2
}

/// The stage is cleared: a flagpole (0x31) or Bowser (0x2D) is among the enemy types
/// ($16-$1A) and Mario's float state ($1D) is 3.
pub fn is_stage_over(ram: &Ram) -> bool {
    ram[0x16..=0x1A].iter().any(|&t| t == 0x2D || t == 0x31) && ram[0x1D] == 3
}

/// The peer's `flag_get`: the world or the stage is over.
pub fn flag_get(ram: &Ram) -> bool {
    is_world_over(ram) || is_stage_over(ram)
}

/// Mario's power-up state ($0756: 0 small, 1 tall, otherwise fireball).
pub fn status(ram: &Ram) -> Status {
    match ram[0x0756] {
        0 => Status::Small,
        1 => Status::Tall,
        _ => Status::Fireball,
    }
}

/// The whole `info` dict read from RAM.
pub fn info(ram: &Ram) -> Info {
    Info {
        coins: digits(ram, 0x07ED, 2),
        flag_get: flag_get(ram),
        life: life(ram),
        score: digits(ram, 0x07DE, 6),
        stage: ram[0x075C].wrapping_add(1),
        status: status(ram),
        time: time(ram),
        world: ram[0x075F].wrapping_add(1),
        x_pos: x_pos(ram),
        y_pos: y_pos(ram),
    }
}

/// Writes the target stage the way the peer's stage envs do during the start-screen skip.
pub fn write_stage(ram: &mut Ram, stage: Stage) {
    ram[0x075F] = stage.world - 1;
    ram[0x075C] = stage.stage - 1;
    ram[0x0760] = stage.area() - 1;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_parse_and_map_areas() {
        let s: Stage = "1-2".parse().unwrap();
        assert_eq!((s.world, s.stage, s.area()), (1, 2, 3));
        assert_eq!("3-2".parse::<Stage>().unwrap().area(), 2);
        assert_eq!("7-4".parse::<Stage>().unwrap().area(), 5);
        assert_eq!(Stage::all().len(), 32);
        for bad in ["9-1", "1-5", "0-1", "1_1", "x-y", ""] {
            let e = bad.parse::<Stage>().unwrap_err();
            assert!(e.to_string().contains("W-S"), "{bad}: {e}");
        }
    }

    #[test]
    fn info_fields_follow_peer_rules() {
        let mut ram = [0u8; 2048];
        ram[0x6D] = 2;
        ram[0x86] = 40;
        ram[0x03B8] = 176;
        ram[0xB5] = 1;
        ram[0x07F8..0x07FB].copy_from_slice(&[3, 9, 8]);
        ram[0x07ED..0x07EF].copy_from_slice(&[1, 2]);
        ram[0x07DE..0x07E4].copy_from_slice(&[0, 0, 1, 2, 5, 0]);
        ram[0x075A] = 2;
        ram[0x0756] = 2;
        ram[0x075F] = 0;
        ram[0x075C] = 0;
        let i = info(&ram);
        assert_eq!(i.x_pos, 552);
        assert_eq!(i.y_pos, 79);
        assert_eq!(i.time, 398);
        assert_eq!(i.coins, 12);
        assert_eq!(i.score, 1250);
        assert_eq!(i.status, Status::Fireball);
        assert_eq!((i.world, i.stage, i.life), (1, 1, 2));
        assert!(!i.flag_get);
        ram[0xB5] = 0;
        assert_eq!(y_pos(&ram), 255 + 79);
        ram[0x18] = 0x31;
        ram[0x1D] = 3;
        assert!(flag_get(&ram));
    }

    #[test]
    fn death_and_busy_predicates() {
        let mut ram = [0u8; 2048];
        ram[0x0E] = 0x08;
        ram[0xB5] = 1;
        assert!(!is_dying(&ram) && !is_dead(&ram) && !is_busy(&ram));
        ram[0x0E] = 0x0B;
        assert!(is_dying(&ram));
        ram[0x0E] = 0x06;
        assert!(is_dead(&ram));
        ram[0x0E] = 0x07;
        assert!(is_busy(&ram));
        ram[0x0E] = 0x08;
        ram[0xB5] = 2;
        assert!(is_dying(&ram));
    }
}
