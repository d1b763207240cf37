//! The Super Mario Bros environment with the semantics of gym-super-mario-bros 7.4.0.
//!
//! One `step` is one NES step of the peer (29,781 CPU cycles with the pad byte set before),
//! followed by the peer's hidden frames. Reward, `done` and `info` are computed exactly as
//! the peer computes them, from RAM, before the hidden frames run (the peer reads them in
//! that order too); the screen is the one after the hidden frames, since the peer hands out
//! a view of its screen buffer.

use crate::EnvError;
use crate::config::Game;
use crate::peer_v9::{self, V9Step};
use crate::ram::{self, Info, Ram, Stage};
use warpzone_emu::{Nes, Rom, Snapshot};

/// CPU cycles of one peer step (nes-py 8.2.1 runs exactly this many per `Step`).
pub const CYCLES_PER_STEP: u64 = 29_781;
/// Reward range of the peer.
pub const REWARD_MIN: f32 = -15.0;
/// Upper end of the peer's reward range.
pub const REWARD_MAX: f32 = 15.0;
/// Start-screen skip gives up after this many frames (a wrong ROM never starts the timer).
const START_SKIP_LIMIT: u64 = 5_000;
/// A hidden no-op loop longer than this means the game is stuck in a state the peer
/// would spin in forever; we stop and report instead.
const HIDDEN_FRAME_LIMIT: u64 = 20_000;

/// What one step returns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// Peer reward, clipped to [-15, 15].
    pub reward: f32,
    /// The peer's `done`: death, or flag in a stage env; game over in a full-game env.
    pub done: bool,
    /// The peer's `info`, read before the hidden frames.
    pub info: Info,
    /// NES frames this step ran, hidden frames included.
    pub frames: u32,
}

/// A single Super Mario Bros game: a stage env (`Some(stage)`) or the full game (`None`).
pub struct SmbEnv {
    nes: Nes,
    target: Option<Stage>,
    start: Snapshot,
    time_last: u32,
    x_last: u32,
    done: bool,
    frames: u64,
    game: Game,
    /// 9.1's reward state, tracked beside 7.4's (a few RAM reads a step).
    v9: peer_v9::Tracker,
    /// 9.1's report of the last step (or reset).
    last_v9: V9Step,
}

impl std::fmt::Debug for SmbEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SmbEnv")
            .field("target", &self.target)
            .field("done", &self.done)
            .field("frames", &self.frames)
            .finish_non_exhaustive()
    }
}

impl SmbEnv {
    /// Builds the env the way the peer's constructor does: hard reset, start-screen skip,
    /// then an in-memory snapshot that every `reset` restores.
    pub fn new(rom: &Rom, target: Option<Stage>) -> Result<Self, EnvError> {
        Self::for_game(rom, target, Game::Smb1)
    }

    /// Like [`SmbEnv::new`] for `game`, whose stage-to-area map the start-screen skip uses
    /// (`rom` must be that game's ROM).
    pub fn for_game(rom: &Rom, target: Option<Stage>, game: Game) -> Result<Self, EnvError> {
        let mut nes = Nes::new(rom)?;
        nes.power_on();
        let start = nes.snapshot();
        let v9 = peer_v9::Tracker::at(nes.ram());
        let last_v9 = V9Step::at_reset(nes.ram(), &v9);
        let mut env = Self {
            nes,
            target,
            start,
            time_last: 0,
            x_last: 0,
            done: true,
            frames: 0,
            game,
            v9,
            last_v9,
        };
        // The peer's constructor calls reset() before it has a backup: a hard reset, then
        // `_did_reset` reads time and x from RAM.
        env.did_reset();
        env.skip_start_screen()?;
        env.start = env.nes.snapshot();
        Ok(env)
    }

    /// Restores the start snapshot (the peer's `reset`). The observation is `frame()`.
    pub fn reset(&mut self) {
        self.nes.restore(&self.start);
        self.did_reset();
        self.done = false;
    }

    fn did_reset(&mut self) {
        let r = self.nes.ram();
        self.time_last = ram::time(r);
        self.x_last = ram::x_pos(r);
        self.v9 = peer_v9::Tracker::at(r);
        self.last_v9 = V9Step::at_reset(r, &self.v9);
    }

    fn frame_advance(&mut self, pad: u8, render: bool) -> Result<(), EnvError> {
        self.nes.set_pad(0, pad);
        self.nes.run_cycles(CYCLES_PER_STEP, render);
        self.frames += 1;
        if let Some(e) = self.nes.cpu_error() {
            return Err(EnvError::CpuHalted(e.to_string()));
        }
        Ok(())
    }

    fn skip_start_screen(&mut self) -> Result<(), EnvError> {
        let stage_name = self
            .target
            .map(|s| s.to_string())
            .unwrap_or_else(|| "1-1".to_owned());
        let give_up = |frames| EnvError::StartScreenSkip {
            stage: stage_name.clone(),
            frames,
        };
        let start_frames = self.frames;
        self.frame_advance(0x08, false)?;
        self.frame_advance(0, false)?;
        while ram::time(self.nes.ram()) == 0 {
            self.frame_advance(0x08, false)?;
            if let Some(stage) = self.target {
                let area = self.game.area(stage);
                ram::write_stage(self.nes.ram_mut(), stage);
                self.nes.ram_mut()[0x0760] = area - 1;
            }
            self.frame_advance(0, false)?;
            self.nes.ram_mut()[0x07A0] = 0;
            if self.frames - start_frames > START_SKIP_LIMIT {
                return Err(give_up(self.frames - start_frames));
            }
        }
        self.time_last = ram::time(self.nes.ram());
        loop {
            let t = ram::time(self.nes.ram());
            if t < self.time_last {
                break;
            }
            self.time_last = t;
            self.frame_advance(0x08, false)?;
            // Render the last frames so the start snapshot carries a real screen.
            self.frame_advance(0, true)?;
            if self.frames - start_frames > START_SKIP_LIMIT {
                return Err(give_up(self.frames - start_frames));
            }
        }
        Ok(())
    }

    fn reward(&mut self) -> f32 {
        let r = self.nes.ram();
        let x = ram::x_pos(r) as i64;
        let mut dx = x - self.x_last as i64;
        self.x_last = x as u32;
        if !(-5..=5).contains(&dx) {
            dx = 0;
        }
        let t = ram::time(r) as i64;
        let mut dt = t - self.time_last as i64;
        self.time_last = t as u32;
        if dt > 0 {
            dt = 0;
        }
        let death = if ram::is_dying(r) || ram::is_dead(r) {
            -25
        } else {
            0
        };
        ((dx + dt + death) as f32).clamp(REWARD_MIN, REWARD_MAX)
    }

    fn episode_over(&self) -> bool {
        let r = self.nes.ram();
        if self.target.is_some() {
            ram::is_dying(r) || ram::is_dead(r) || ram::flag_get(r)
        } else {
            ram::is_game_over(r)
        }
    }

    /// The peer's hidden frames after a step that did not end the episode.
    fn hidden_frames(&mut self, render: bool) -> Result<(), EnvError> {
        let begin = self.frames;
        let r = self.nes.ram();
        if ram::is_dying(r) || ram::is_dead(r) {
            self.nes.ram_mut()[0x000E] = 0x06;
            self.frame_advance(0, render)?;
        }
        if self.target.is_none() && ram::is_world_over(self.nes.ram()) {
            let t = ram::time(self.nes.ram());
            while ram::time(self.nes.ram()) == t {
                self.frame_advance(0, render)?;
                self.check_hidden(begin)?;
            }
        }
        let timer = self.nes.ram()[0x06DE];
        if timer > 1 && timer < 255 {
            self.nes.ram_mut()[0x06DE] = 1;
        }
        while ram::is_busy(self.nes.ram()) || ram::is_world_over(self.nes.ram()) {
            self.nes.ram_mut()[0x07A0] = 0;
            self.frame_advance(0, render)?;
            self.check_hidden(begin)?;
        }
        Ok(())
    }

    fn check_hidden(&self, begin: u64) -> Result<(), EnvError> {
        if self.frames - begin > HIDDEN_FRAME_LIMIT {
            return Err(EnvError::CpuHalted(format!(
                "the game stayed in a hidden transition for {HIDDEN_FRAME_LIMIT} frames"
            )));
        }
        Ok(())
    }

    /// One peer step with pad byte `pad`. `render` draws the frames whose pixels someone
    /// will look at; without it `frame()` keeps the last drawn screen.
    pub fn step(&mut self, pad: u8, render: bool) -> Result<StepOutcome, EnvError> {
        if self.done {
            return Err(EnvError::StepAfterDone);
        }
        let before = self.frames;
        self.frame_advance(pad, render)?;
        let reward = self.reward();
        let components = self.v9.step(self.nes.ram());
        self.last_v9 = V9Step {
            components,
            extra: peer_v9::ExtraInfo::read(self.nes.ram(), self.v9.x_max()),
        };
        self.done = self.episode_over();
        let info = ram::info(self.nes.ram());
        if !self.done {
            self.hidden_frames(render)?;
        }
        Ok(StepOutcome {
            reward,
            done: self.done,
            info,
            frames: (self.frames - before) as u32,
        })
    }

    /// The episode is over: `step` refuses until `reset`.
    pub fn is_done(&self) -> bool {
        self.done
    }
    /// The stage this env plays; `None` for the full game.
    pub fn target(&self) -> Option<Stage> {
        self.target
    }
    /// The game's work RAM now.
    pub fn ram(&self) -> &Ram {
        self.nes.ram()
    }
    /// The peer's `info` for the current RAM.
    pub fn info(&self) -> Info {
        ram::info(self.nes.ram())
    }
    /// gym-super-mario-bros 9.1's reward components and extra `info` of the last step,
    /// read when [`StepOutcome::info`] is (zero reward after a reset).
    pub fn last_v9(&self) -> &V9Step {
        &self.last_v9
    }
    /// The game this env plays.
    pub fn game(&self) -> Game {
        self.game
    }
    /// 256x240 palette indices of the last drawn frame.
    pub fn frame(&self) -> &[u8] {
        self.nes.frame()
    }
    /// NES frames emulated since construction.
    pub fn frames(&self) -> u64 {
        self.frames
    }
    /// The emulator, positioned where the env is.
    pub fn nes(&self) -> &Nes {
        &self.nes
    }
    /// The emulator, positioned where the env is (for benchmarks and tools).
    pub fn into_nes(self) -> Nes {
        self.nes
    }

    /// Whole-env state (emulator plus reward trackers), for branching and tests.
    pub fn save(&self) -> EnvState {
        EnvState {
            nes: self.nes.snapshot(),
            time_last: self.time_last,
            x_last: self.x_last,
            done: self.done,
            frames: self.frames,
            v9: self.v9,
            last_v9: self.last_v9,
        }
    }

    /// Like [`SmbEnv::save`] into an existing state, reusing its buffers (no allocation).
    pub fn save_into(&self, s: &mut EnvState) {
        self.nes.snapshot_into(&mut s.nes);
        s.time_last = self.time_last;
        s.x_last = self.x_last;
        s.done = self.done;
        s.frames = self.frames;
        s.v9 = self.v9;
        s.last_v9 = self.last_v9;
    }

    /// Like [`SmbEnv::load`], but refuses a state saved on another ROM.
    pub fn try_load(&mut self, s: &EnvState) -> Result<(), EnvError> {
        self.nes
            .try_restore(&s.nes)
            .map_err(|e| EnvError::State(e.to_string()))?;
        self.load(s);
        Ok(())
    }

    /// Restores a state from [`SmbEnv::save`]; it must come from an env on the same ROM (unchecked).
    pub fn load(&mut self, s: &EnvState) {
        self.nes.restore(&s.nes);
        self.time_last = s.time_last;
        self.x_last = s.x_last;
        self.done = s.done;
        self.frames = s.frames;
        self.v9 = s.v9;
        self.last_v9 = s.last_v9;
    }
}

/// Leads [`EnvState::to_bytes`]: a name and a format version.
const STATE_MAGIC: &[u8; 8] = b"WZSTATE1";

impl EnvState {
    /// Encodes the state: the emulator's snapshot bytes, then the reward trackers.
    pub fn to_bytes(&self) -> Vec<u8> {
        let nes = self.nes.to_bytes();
        let t = &self.v9;
        let mut out = Vec::with_capacity(nes.len() + 64);
        out.extend_from_slice(STATE_MAGIC);
        for v in [self.time_last, self.x_last] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.push(self.done as u8);
        out.extend_from_slice(&self.frames.to_le_bytes());
        out.extend_from_slice(&t.to_bytes());
        out.extend_from_slice(&nes);
        out
    }

    /// Decodes bytes made by [`EnvState::to_bytes`]; anything else is an error.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, EnvError> {
        let bad = |what: &str| {
            EnvError::State(format!(
                "{what}: pass bytes that save_state() returned, unmodified"
            ))
        };
        let head = STATE_MAGIC.len() + 4 + 4 + 1 + 8 + peer_v9::Tracker::BYTES;
        if bytes.len() < head || &bytes[..STATE_MAGIC.len()] != STATE_MAGIC {
            return Err(bad("not a saved warpzone state"));
        }
        let u32_at =
            |o: usize| u32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
        let o = STATE_MAGIC.len();
        let done = match bytes[o + 8] {
            0 => false,
            1 => true,
            _ => return Err(bad("corrupt saved state (done flag)")),
        };
        let mut frames = [0u8; 8];
        frames.copy_from_slice(&bytes[o + 9..o + 17]);
        let v9 = peer_v9::Tracker::from_bytes(&bytes[o + 17..head])
            .ok_or_else(|| bad("corrupt saved state (reward tracker)"))?;
        let nes = Snapshot::from_bytes(&bytes[head..]).map_err(|e| bad(&e.to_string()))?;
        let last_v9 = V9Step::at_reset(nes.ram(), &v9);
        Ok(Self {
            nes,
            time_last: u32_at(o),
            x_last: u32_at(o + 4),
            done,
            frames: u64::from_le_bytes(frames),
            v9,
            last_v9,
        })
    }
}

/// A saved [`SmbEnv`] state.
#[derive(Clone)]
pub struct EnvState {
    nes: Snapshot,
    time_last: u32,
    x_last: u32,
    done: bool,
    frames: u64,
    v9: peer_v9::Tracker,
    last_v9: V9Step,
}

impl std::fmt::Debug for EnvState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EnvState")
            .field("frames", &self.frames)
            .finish_non_exhaustive()
    }
}
