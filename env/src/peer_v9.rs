//! The reward of gym-super-mario-bros 9.1 (`[env] reward = "peer-v9"`) and the extra `info`
//! fields that version reports, read from RAM at the same point of a step as the 7.4 reward
//! (after the NES step, before the hidden frames).
//!
//! 9.1's reward is the sum of seven components, each tracked from its own "last seen"
//! value: progress beyond the best x so far (a jump of more than 5 pixels moves the best x
//! but pays nothing, like 7.4's guard against warps), the clock, score / 100, coins x 5
//! (99 -> 0 counts as +1), power-up level changes x 5 (either sign), 50 once per episode
//! for the flag, and -25 while dying or dead. The peer clips the sum to [-15, 15] per NES
//! step; the components and the unclipped sum are reported in `info`.

use crate::ram::{self, Ram};

/// 9.1's reward range (`reward_range`), the same as 7.4's.
pub const REWARD_MIN: f64 = -15.0;
/// Upper end of 9.1's reward range.
pub const REWARD_MAX: f64 = 15.0;

/// One step's reward components, in 9.1's order; as Python floats, so `f64`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RewardComponents {
    /// New best x minus the old best (0 when x did not grow or jumped more than 5).
    pub progress: f64,
    /// Clock delta, never positive.
    pub time: f64,
    /// Score increase / 100.
    pub score: f64,
    /// Coins collected x 5.
    pub coins: f64,
    /// Power-up level change x 5.
    pub powerup: f64,
    /// 50 on the first step of an episode with `flag_get`.
    pub completion: f64,
    /// -25 while dying or dead.
    pub death: f64,
}

impl RewardComponents {
    /// `(name, value)` pairs in the order 9.1 reports them.
    pub fn named(&self) -> [(&'static str, f64); 7] {
        [
            ("progress", self.progress),
            ("time", self.time),
            ("score", self.score),
            ("coins", self.coins),
            ("powerup", self.powerup),
            ("completion", self.completion),
            ("death", self.death),
        ]
    }

    /// The unclipped reward: the components summed in 9.1's order.
    pub fn total(&self) -> f64 {
        self.named().iter().map(|(_, v)| v).sum()
    }

    /// The reward the peer returns: [`RewardComponents::total`] clipped to [-15, 15].
    pub fn clipped(&self) -> f64 {
        self.total().clamp(REWARD_MIN, REWARD_MAX)
    }

    /// Adds `other` component-wise (summing the NES steps of a frame skip).
    pub fn add(&mut self, other: &RewardComponents) {
        self.progress += other.progress;
        self.time += other.time;
        self.score += other.score;
        self.coins += other.coins;
        self.powerup += other.powerup;
        self.completion += other.completion;
        self.death += other.death;
    }
}

/// Mario's power-up level as 9.1 rewards it: the status byte ($0756) capped at 2.
pub fn powerup_level(ram: &Ram) -> u8 {
    ram[0x0756].min(2)
}

/// The "last seen" values 9.1's reward is computed against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Tracker {
    x_max: u32,
    time_last: u32,
    score_last: u32,
    coins_last: u32,
    status_last: u8,
    completion_rewarded: bool,
}

impl Tracker {
    /// The tracker after a reset to the state in `ram` (9.1's `_did_reset`).
    pub fn at(ram: &Ram) -> Self {
        let info = ram::info(ram);
        Self {
            x_max: info.x_pos,
            time_last: info.time,
            score_last: info.score,
            coins_last: info.coins,
            status_last: powerup_level(ram),
            completion_rewarded: false,
        }
    }

    /// Length of [`Tracker::to_bytes`].
    pub const BYTES: usize = 4 * 4 + 2;

    /// Encodes the tracker (for saved states).
    pub fn to_bytes(&self) -> [u8; Self::BYTES] {
        let mut out = [0u8; Self::BYTES];
        for (i, v) in [self.x_max, self.time_last, self.score_last, self.coins_last]
            .into_iter()
            .enumerate()
        {
            out[i * 4..i * 4 + 4].copy_from_slice(&v.to_le_bytes());
        }
        out[16] = self.status_last;
        out[17] = self.completion_rewarded as u8;
        out
    }

    /// Decodes [`Tracker::to_bytes`]; `None` for bytes it cannot have made.
    pub fn from_bytes(b: &[u8]) -> Option<Self> {
        if b.len() != Self::BYTES || b[16] > 2 || b[17] > 1 {
            return None;
        }
        let u = |i: usize| u32::from_le_bytes([b[i * 4], b[i * 4 + 1], b[i * 4 + 2], b[i * 4 + 3]]);
        Some(Self {
            x_max: u(0),
            time_last: u(1),
            score_last: u(2),
            coins_last: u(3),
            status_last: b[16],
            completion_rewarded: b[17] == 1,
        })
    }

    /// The best x position of the episode so far (`info["x_pos_max"]`).
    pub fn x_max(&self) -> u32 {
        self.x_max
    }

    /// One NES step's components, read from `ram` after the step; updates the tracker.
    pub fn step(&mut self, ram: &Ram) -> RewardComponents {
        let info = ram::info(ram);
        let mut progress = 0.0;
        if info.x_pos > self.x_max {
            let dx = info.x_pos - self.x_max;
            self.x_max = info.x_pos;
            if dx <= 5 {
                progress = dx as f64;
            }
        }
        let dt = info.time as i64 - self.time_last as i64;
        self.time_last = info.time;
        let ds = info.score as i64 - self.score_last as i64;
        self.score_last = info.score;
        let mut dc = info.coins as i64 - self.coins_last as i64;
        if dc < -50 {
            dc += 100;
        }
        self.coins_last = info.coins;
        let level = powerup_level(ram);
        let dp = level as i64 - self.status_last as i64;
        self.status_last = level;
        let mut completion = 0.0;
        if info.flag_get && !self.completion_rewarded {
            self.completion_rewarded = true;
            completion = 50.0;
        }
        let dying = ram::is_dying(ram) || ram::is_dead(ram);
        RewardComponents {
            progress,
            time: dt.min(0) as f64,
            score: if ds > 0 { ds as f64 / 100.0 } else { 0.0 },
            coins: if dc > 0 { dc as f64 * 5.0 } else { 0.0 },
            powerup: dp as f64 * 5.0,
            completion,
            death: if dying { -25.0 } else { 0.0 },
        }
    }
}

/// The `info` fields 9.1 adds to 7.4's, read from RAM (the rest are [`ram::Info`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExtraInfo {
    /// Area number, 1-based ($0760 + 1).
    pub area: u8,
    /// Enemy type bytes of the five enemy slots ($16-$1A).
    pub enemy_types: [u8; 5],
    /// Mario is dead ([`ram::is_dead`]).
    pub is_dead: bool,
    /// Mario is dying ([`ram::is_dying`]).
    pub is_dying: bool,
    /// The last life is lost ([`ram::is_game_over`]).
    pub is_game_over: bool,
    /// The stage is cleared ([`ram::is_stage_over`]).
    pub is_stage_over: bool,
    /// The world is cleared ([`ram::is_world_over`]).
    pub is_world_over: bool,
    /// Mario's x on the screen: ($86 - $071C) mod 256.
    pub left_x_pos: u8,
    /// World * 4 + stage, both 0-based.
    pub level: u32,
    /// Mario's state byte ($000E).
    pub player_state: u8,
    /// [`powerup_level`].
    pub powerup_level: u8,
    /// The raw status byte ($0756).
    pub status_value: u8,
    /// Best x of the episode so far.
    pub x_pos_max: u32,
    /// Mario's screen y ($03B8).
    pub y_pixel: u8,
    /// Vertical viewport ($B5): 0 above the screen, 1 on it, more below it.
    pub y_viewport: u8,
}

impl ExtraInfo {
    /// Reads the fields from `ram`, with the tracker's best x.
    pub fn read(ram: &Ram, x_pos_max: u32) -> Self {
        let mut enemy_types = [0u8; 5];
        enemy_types.copy_from_slice(&ram[0x16..=0x1A]);
        Self {
            area: ram[0x0760].wrapping_add(1),
            enemy_types,
            is_dead: ram::is_dead(ram),
            is_dying: ram::is_dying(ram),
            is_game_over: ram::is_game_over(ram),
            is_stage_over: ram::is_stage_over(ram),
            is_world_over: ram::is_world_over(ram),
            left_x_pos: ram[0x86].wrapping_sub(ram[0x071C]),
            level: ram[0x075F] as u32 * 4 + ram[0x075C] as u32,
            player_state: ram::player_state(ram),
            powerup_level: powerup_level(ram),
            status_value: ram[0x0756],
            x_pos_max,
            y_pixel: ram[0x03B8],
            y_viewport: ram[0xB5],
        }
    }
}

/// What 9.1 reports for one NES step: its reward components and its extra `info`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct V9Step {
    /// The step's reward components (all zero after a reset).
    pub components: RewardComponents,
    /// The extra `info` fields at the step's end, before the hidden frames.
    pub extra: ExtraInfo,
}

impl V9Step {
    /// The report right after a reset: zero reward, `info` read from `ram`.
    pub fn at_reset(ram: &Ram, tracker: &Tracker) -> Self {
        Self {
            components: RewardComponents::default(),
            extra: ExtraInfo::read(ram, tracker.x_max()),
        }
    }
}

/// 9.1's reward of an agent step: its NES steps' components, unclipped totals and
/// clipped rewards, each summed.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct V9Sum {
    /// Components summed over the NES steps.
    pub components: RewardComponents,
    /// Unclipped totals summed.
    pub unclipped: f64,
    /// Clipped rewards summed: the agent's reward under `reward = "peer-v9"`.
    pub clipped: f64,
}

impl V9Sum {
    /// Adds one NES step's components.
    pub fn add(&mut self, c: &RewardComponents) {
        self.components.add(c);
        self.unclipped += c.total();
        self.clipped += c.clipped();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ram_at(x: u32, time: [u8; 3], score: [u8; 6], coins: [u8; 2], status: u8) -> Ram {
        let mut r = [0u8; 2048];
        r[0x6D] = (x / 256) as u8;
        r[0x86] = (x % 256) as u8;
        r[0x0E] = 0x08;
        r[0xB5] = 1;
        r[0x07F8..0x07FB].copy_from_slice(&time);
        r[0x07DE..0x07E4].copy_from_slice(&score);
        r[0x07ED..0x07EF].copy_from_slice(&coins);
        r[0x0756] = status;
        r
    }

    #[test]
    fn progress_pays_only_beyond_the_best_x_and_not_for_jumps() {
        let mut t = Tracker::at(&ram_at(100, [4, 0, 0], [0; 6], [0, 0], 0));
        let c = t.step(&ram_at(103, [4, 0, 0], [0; 6], [0, 0], 0));
        assert_eq!(c.progress, 3.0);
        // Walking back and forth below the best x pays nothing.
        assert_eq!(
            t.step(&ram_at(98, [4, 0, 0], [0; 6], [0, 0], 0)).progress,
            0.0
        );
        assert_eq!(
            t.step(&ram_at(103, [4, 0, 0], [0; 6], [0, 0], 0)).progress,
            0.0
        );
        assert_eq!(
            t.step(&ram_at(104, [4, 0, 0], [0; 6], [0, 0], 0)).progress,
            1.0
        );
        // A warp moves the best x but pays nothing.
        assert_eq!(
            t.step(&ram_at(900, [4, 0, 0], [0; 6], [0, 0], 0)).progress,
            0.0
        );
        assert_eq!(t.x_max(), 900);
        assert_eq!(
            t.step(&ram_at(902, [4, 0, 0], [0; 6], [0, 0], 0)).progress,
            2.0
        );
    }

    #[test]
    fn clock_score_coins_powerup_and_completion() {
        let mut t = Tracker::at(&ram_at(40, [4, 0, 0], [0, 0, 0, 1, 0, 0], [0, 9], 0));
        let mut r = ram_at(40, [3, 9, 9], [0, 0, 0, 3, 5, 0], [1, 0], 1);
        let c = t.step(&r);
        assert_eq!(c.time, -1.0);
        assert_eq!(c.score, 2.5);
        assert_eq!(c.coins, 5.0);
        assert_eq!(c.powerup, 5.0);
        assert_eq!(c.completion, 0.0);
        assert_eq!(c.total(), 11.5);
        // The clock going up (a reset) and the score going down pay nothing; losing the
        // power-up costs 5; coins wrapping 99 -> 0 count as one coin.
        let mut t = Tracker::at(&ram_at(40, [1, 0, 0], [0, 0, 1, 0, 0, 0], [9, 9], 2));
        let c = t.step(&ram_at(40, [2, 0, 0], [0, 0, 0, 0, 0, 0], [0, 0], 0));
        assert_eq!(
            (c.time, c.score, c.coins, c.powerup),
            (0.0, 0.0, 5.0, -10.0)
        );
        // The flag pays once per episode.
        r[0x0770] = 2;
        let mut t = Tracker::at(&r);
        assert_eq!(t.step(&r).completion, 50.0);
        assert_eq!(t.step(&r).completion, 0.0);
    }

    #[test]
    fn death_and_clipping() {
        let mut t = Tracker::at(&ram_at(40, [4, 0, 0], [0; 6], [0, 0], 0));
        let mut r = ram_at(40, [4, 0, 0], [0; 6], [0, 0], 0);
        r[0x0E] = 0x0B;
        let c = t.step(&r);
        assert_eq!(c.death, -25.0);
        assert_eq!(c.total(), -25.0);
        assert_eq!(c.clipped(), -15.0);
        let mut sum = RewardComponents::default();
        sum.add(&c);
        sum.add(&c);
        assert_eq!(sum.death, -50.0);
    }

    #[test]
    fn tracker_bytes_round_trip() {
        let mut t = Tracker::at(&ram_at(100, [4, 0, 0], [0, 0, 1, 0, 0, 0], [0, 7], 1));
        t.step(&ram_at(104, [3, 9, 9], [0, 0, 1, 0, 5, 0], [0, 8], 2));
        assert_eq!(Tracker::from_bytes(&t.to_bytes()), Some(t));
        assert_eq!(Tracker::from_bytes(&[0; 3]), None);
    }

    #[test]
    fn extra_info_fields() {
        let mut r = ram_at(300, [4, 0, 0], [0; 6], [0, 0], 2);
        r[0x071C] = 250;
        r[0x0760] = 2;
        r[0x075F] = 3;
        r[0x075C] = 1;
        r[0x18] = 0x31;
        let e = ExtraInfo::read(&r, 320);
        assert_eq!(e.left_x_pos, (300u32 % 256).wrapping_sub(250) as u8);
        assert_eq!(
            (e.area, e.level, e.powerup_level, e.status_value),
            (3, 13, 2, 2)
        );
        assert_eq!(e.enemy_types, [0, 0, 0x31, 0, 0]);
        assert!(!e.is_stage_over && !e.is_dying);
        assert_eq!(e.x_pos_max, 320);
    }
}
