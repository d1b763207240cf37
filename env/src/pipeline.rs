//! The agent-facing environment: the peer game plus the composable wrappers of
//! [`EnvConfig`] (frame skip with max-pool, grayscale/RGB, resize, frame stack, tiles,
//! one life, truncation by time limit or stuck detection, reward variants).
//!
//! Pixels are drawn only for the frames that become observations: with skip k and
//! max-pool, the last two of every k; with tiles, none at all.

use crate::actions::{ActionSet, button};
use crate::config::{EnvConfig, GameMode, ObsKind, RewardKind, ShapedReward};
use crate::peer_v9::{ExtraInfo, V9Sum};
use crate::preprocess::{Preprocessor, SRC_H, SRC_W};
use crate::ram::{self, Info, Stage};
use crate::smb::{EnvState, SmbEnv};
use crate::{EnvError, tiles};
use warpzone_common::rng::Rng;
use warpzone_emu::Rom;

/// Statistics of a finished episode.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeStats {
    /// Sum of the agent's (configured) rewards.
    pub ret: f32,
    /// Agent steps.
    pub length: u32,
    /// Furthest `x_pos` reached, in level pixels.
    pub max_x: u32,
    /// The flag (or axe) was reached on the last step.
    pub flag: bool,
    /// World at the end of the episode, 1-based.
    pub world: u8,
    /// Stage at the end of the episode, 1-based.
    pub stage: u8,
    /// NES frames emulated, hidden frames included.
    pub frames: u64,
    /// The episode ended in a terminal state (see [`AgentStep::terminated`]).
    pub terminated: bool,
    /// The episode was cut off (see [`AgentStep::truncated`]).
    pub truncated: bool,
}

/// What one agent step returns; the observation is [`MarioEnv::obs`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentStep {
    /// The step's reward, of the configured [`RewardKind`], summed over the skipped frames.
    pub reward: f32,
    /// The episode ended for good (death, flag, game over): do not bootstrap.
    pub terminated: bool,
    /// The episode was cut off (time limit, stuck): bootstrap from the observation.
    pub truncated: bool,
    /// The game's `info` after the step's last NES step.
    pub info: Info,
    /// Set on the step that ends an episode.
    pub episode: Option<EpisodeStats>,
    /// Game steps played (the peer's `env.step` calls): `frame_skip`, or fewer when the game
    /// ended first. Hidden frames are not counted (see [`EpisodeStats::frames`]).
    pub game_steps: u32,
}

impl AgentStep {
    /// The episode is over (terminated or truncated): call `reset` next.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// Running totals of the episode in progress.
struct Episode {
    ret: f32,
    length: u32,
    max_x: u32,
    best_x_step: u32,
    frames: u64,
    lives: u8,
    last_x: u32,
    stuck: u32,
}

impl Episode {
    fn new(info: &Info) -> Self {
        Self {
            ret: 0.0,
            length: 0,
            max_x: info.x_pos,
            best_x_step: 0,
            frames: 0,
            lives: info.life,
            last_x: info.x_pos,
            stuck: 0,
        }
    }

    /// Counts one agent step of `frames` NES frames ending in `info`; returns whether it
    /// lost a life (the counter went down; 0xFF is one below 0).
    #[inline]
    fn count_step(&mut self, frames: u64, info: &Info) -> bool {
        self.length += 1;
        self.frames += frames;
        let life_lost = info.life != self.lives && (info.life < self.lives || info.life == 0xFF);
        self.lives = info.life;
        life_lost
    }

    /// The shaped reward of a step; advances the stuck counter it is based on, so it is
    /// called once per step, before [`Episode::record_progress`] moves `last_x`.
    #[inline]
    fn shaped_reward(
        &mut self,
        p: &ShapedReward,
        pad: u8,
        peer_reward: f32,
        info: &Info,
        died: bool,
    ) -> f32 {
        let mut dx = info.x_pos as i64 - self.last_x as i64;
        if dx.abs() > 64 {
            dx = 0; // a warp or a respawn, not movement
        }
        let mut r = 0.0f32;
        if dx as f32 >= p.fast_dx {
            r += p.fast_scale * dx as f32;
        } else if dx > 0 {
            r += p.slow_scale * dx as f32;
        }
        self.stuck = if dx > 0 { 0 } else { self.stuck + 1 };
        if self.stuck >= p.stuck_after {
            r += if pad & button::A != 0 {
                p.jump_bonus
            } else {
                p.stuck_penalty
            };
        }
        if info.flag_get {
            r += p.flag_bonus + p.time_bonus * info.time as f32;
        }
        if died {
            r += p.death_penalty;
        }
        if p.add_to_peer {
            r += peer_reward;
        }
        r
    }

    /// Records where the step ended and what it earned.
    #[inline]
    fn record_progress(&mut self, info: &Info, reward: f32) {
        self.last_x = info.x_pos;
        if info.x_pos > self.max_x {
            self.max_x = info.x_pos;
            self.best_x_step = self.length;
        }
        self.ret += reward;
    }

    /// Whether the time limit or the stuck detection of `cfg` cuts the episode off now.
    #[inline]
    fn cut_off(&self, cfg: &EnvConfig) -> bool {
        (cfg.max_episode_steps > 0 && self.length >= cfg.max_episode_steps)
            || (cfg.stuck_steps > 0 && self.length - self.best_x_step >= cfg.stuck_steps)
    }

    fn stats(&self, info: &Info, terminated: bool, truncated: bool) -> EpisodeStats {
        EpisodeStats {
            ret: self.ret,
            length: self.length,
            max_x: self.max_x,
            flag: info.flag_get,
            world: info.world,
            stage: info.stage,
            frames: self.frames,
            terminated,
            truncated,
        }
    }
}

/// What the NES steps of one agent step produced.
struct Played {
    /// The peer's reward summed over the NES steps.
    peer_reward: f32,
    /// gym-super-mario-bros 9.1's reward of the NES steps.
    v9: V9Sum,
    /// The game ended on the last of them.
    done: bool,
    /// The game's `info` after the last of them.
    info: Info,
    /// `prev_frame` holds the frame drawn before the last, to max-pool with.
    have_prev: bool,
    /// NES frames emulated, hidden frames included.
    frames: u64,
    /// Game steps played.
    game_steps: u32,
}

/// One environment with its wrappers.
pub struct MarioEnv {
    cfg: EnvConfig,
    rom: Rom,
    actions: ActionSet,
    /// The game being played.
    game: SmbEnv,
    /// Games of the other stages in random-stage mode, built on first use.
    parked: Vec<Option<SmbEnv>>,
    stages: Vec<Option<Stage>>,
    current: usize,
    rng: Rng,
    pre: Preprocessor,
    prev_frame: Vec<u8>,
    /// The state before this step's first undrawn frame; overwritten in place each step
    /// (a fresh snapshot per step would be a 77 KB allocation per step).
    saved: EnvState,
    /// Whether `saved` holds this step's state.
    saved_valid: bool,
    /// The newest processed frame, before it enters the stack.
    frame: Vec<u8>,
    stack: Vec<u8>,
    episode: Episode,
    needs_reset: bool,
    /// 9.1's reward of the last step (zero after a reset).
    last_v9: V9Sum,
}

impl std::fmt::Debug for MarioEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MarioEnv")
            .field("cfg", &self.cfg)
            .field("current", &self.current)
            .finish_non_exhaustive()
    }
}

impl MarioEnv {
    /// Builds the env and resets it; `obs()` holds the first observation.
    pub fn new(rom: &Rom, cfg: EnvConfig) -> Result<Self, EnvError> {
        cfg.validate()?;
        let actions = cfg.actions.build()?;
        let stages: Vec<Option<Stage>> = match cfg.mode {
            GameMode::Stage => vec![Some(cfg.stage)],
            GameMode::FullGame => vec![None],
            GameMode::RandomStages => cfg.stages.iter().copied().map(Some).collect(),
        };
        let game = SmbEnv::for_game(rom, stages[0], cfg.game)?;
        let saved = game.save();
        let mut env = Self {
            game,
            parked: stages.iter().map(|_| None).collect(),
            pre: Preprocessor::cropped(
                cfg.width.max(1),
                cfg.height.max(1),
                cfg.crop_rows[0],
                cfg.crop_rows[1],
            ),
            rom: rom.clone(),
            actions,
            stages,
            current: 0,
            rng: Rng::new(cfg.seed ^ 0x5EED),
            prev_frame: vec![0; SRC_W * SRC_H],
            saved,
            saved_valid: false,
            frame: vec![0; cfg.frame_len()],
            stack: vec![0; cfg.obs_len()],
            episode: Episode::new(&Info {
                coins: 0,
                flag_get: false,
                life: 0,
                score: 0,
                stage: 0,
                status: ram::Status::Small,
                time: 0,
                world: 0,
                x_pos: 0,
                y_pos: 0,
            }),
            needs_reset: true,
            last_v9: V9Sum::default(),
            cfg,
        };
        env.reset()?;
        Ok(env)
    }

    /// The configuration the env was built with.
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }
    /// The action set that `step`'s action index selects from.
    pub fn actions(&self) -> &ActionSet {
        &self.actions
    }
    /// The stacked observation, oldest frame first.
    pub fn obs(&self) -> &[u8] {
        &self.stack
    }
    /// The newest processed frame (what an actor sends to replay each step).
    pub fn latest_frame(&self) -> &[u8] {
        let n = self.cfg.frame_len();
        &self.stack[self.stack.len() - n..]
    }
    /// The raw 256x240 palette indices of the newest drawn frame (for recording).
    pub fn screen(&self) -> &[u8] {
        self.game().frame()
    }
    /// The game's current `info`.
    pub fn info(&self) -> Info {
        self.game().info()
    }
    /// The work RAM of the game being played.
    pub fn ram(&self) -> &ram::Ram {
        self.game().ram()
    }
    /// The stage being played; `None` in full-game mode.
    pub fn stage(&self) -> Option<Stage> {
        self.stages[self.current]
    }

    /// gym-super-mario-bros 9.1's reward of the last step, whatever `reward` is
    /// configured (zero after a reset).
    pub fn last_v9(&self) -> &V9Sum {
        &self.last_v9
    }
    /// The `info` fields 9.1 adds, as of the last step's last NES step (or the reset).
    pub fn v9_extra(&self) -> ExtraInfo {
        self.game.last_v9().extra
    }
    /// Reseeds the random-stage draws, as building with `seed` would have (the next
    /// `reset` draws with the new seed).
    pub fn reseed(&mut self, seed: u64) {
        self.rng = Rng::new(seed ^ 0x5EED);
    }

    fn game(&self) -> &SmbEnv {
        &self.game
    }

    /// Makes stage `i` the one being played, building its game on first use.
    fn switch_to(&mut self, i: usize) -> Result<(), EnvError> {
        if i == self.current {
            return Ok(());
        }
        let next = match self.parked[i].take() {
            Some(g) => g,
            None => SmbEnv::for_game(&self.rom, self.stages[i], self.cfg.game)?,
        };
        let prev = std::mem::replace(&mut self.game, next);
        self.parked[self.current] = Some(prev);
        self.current = i;
        Ok(())
    }

    /// Starts a new episode (a stage drawn at random in random-stage mode).
    pub fn reset(&mut self) -> Result<&[u8], EnvError> {
        if self.stages.len() > 1 {
            let i = self.rng.below(self.stages.len());
            self.switch_to(i)?;
        }
        self.game.reset();
        let info = self.game.info();
        self.episode = Episode::new(&info);
        self.last_v9 = V9Sum::default();
        let n = self.cfg.frame_len();
        let mut first = std::mem::take(&mut self.frame);
        self.process(&mut first, false);
        for chunk in self.stack.chunks_exact_mut(n) {
            chunk.copy_from_slice(&first);
        }
        self.frame = first;
        self.needs_reset = false;
        Ok(&self.stack)
    }

    /// Processes the current screen (and the previous one when `pooled`) into `out`.
    fn process(&mut self, out: &mut [u8], pooled: bool) {
        match self.cfg.observation {
            ObsKind::Tiles => tiles::tiles(self.game().ram(), out),
            ObsKind::TilesState => tiles::tiles_state(self.game().ram(), out),
            ObsKind::MarioBox => tiles::mario_box(self.game().ram(), out),
            ObsKind::Pixels => {
                let out = if self.cfg.a_held_row {
                    let (row, image) = out.split_at_mut(self.cfg.width);
                    row.fill(tiles::a_held_cell(self.game().ram()));
                    image
                } else {
                    out
                };
                let prev = pooled.then_some(self.prev_frame.as_slice());
                let screen = self.game.frame();
                if self.cfg.grayscale {
                    self.pre.gray(screen, prev, out);
                } else {
                    self.pre.rgb_planar(screen, prev, out);
                }
            }
        }
    }

    /// One agent step: `frame_skip` NES steps with the same action.
    pub fn step(&mut self, action: usize) -> Result<AgentStep, EnvError> {
        if self.needs_reset {
            return Err(EnvError::StepAfterDone);
        }
        let pad = self.actions.pad(action)?;
        let played = self.play_frames(pad)?;
        self.push_frame(played.have_prev && self.cfg.max_pool);

        let info = played.info;
        let ep = &mut self.episode;
        let life_lost = ep.count_step(played.frames, &info);
        let died = played.done && !info.flag_get || (self.cfg.one_life && life_lost);
        let terminated = played.done || (self.cfg.one_life && life_lost);
        let reward = match self.cfg.reward {
            RewardKind::Peer => played.peer_reward,
            RewardKind::PeerV9 => played.v9.clipped as f32,
            RewardKind::Clipped => clipped_reward(played.peer_reward, info.flag_get, died),
            RewardKind::Shaped => {
                ep.shaped_reward(&self.cfg.shaped, pad, played.peer_reward, &info, died)
            }
        };
        ep.record_progress(&info, reward);
        self.last_v9 = played.v9;
        let truncated = !terminated && ep.cut_off(&self.cfg);
        let episode = (terminated || truncated).then_some(ep.stats(&info, terminated, truncated));
        if episode.is_some() {
            self.needs_reset = true;
        }
        Ok(AgentStep {
            reward,
            terminated,
            truncated,
            info,
            episode,
            game_steps: played.game_steps,
        })
    }

    /// Plays the step's `frame_skip` NES steps with `pad`, stopping early when the game
    /// ends, and draws only the frames the observation is made of.
    #[inline]
    fn play_frames(&mut self, pad: u8) -> Result<Played, EnvError> {
        let k = self.cfg.frame_skip;
        let pixels = self.cfg.observation == ObsKind::Pixels;
        let render_from = if !pixels {
            k
        } else if self.cfg.max_pool && k >= 2 {
            k - 2
        } else {
            k - 1
        };
        let mut peer_reward = 0.0f32;
        let mut v9 = V9Sum::default();
        let mut done = false;
        let mut info = self.info();
        let mut have_prev = false;
        let mut frames = 0u64;
        let mut game_steps = 0u32;
        for i in 0..k {
            game_steps += 1;
            let render = i >= render_from;
            // An episode can end on a frame we chose not to draw; keep the state before
            // the first undrawn frame so the steps up to the end can be replayed (the
            // game is deterministic) with the last one drawn: the terminal observation
            // is then real.
            if pixels && !render && i == 0 {
                self.game.save_into(&mut self.saved);
                self.saved_valid = true;
            }
            let mut out = self.game.step(pad, render)?;
            if out.done && pixels && !render && self.saved_valid {
                self.saved_valid = false;
                self.game.load(&self.saved);
                for _ in 0..i {
                    self.game.step(pad, false)?;
                }
                out = self.game.step(pad, true)?;
            }
            peer_reward += out.reward;
            v9.add(&self.game.last_v9().components);
            frames += out.frames as u64;
            info = out.info;
            if render && i + 1 < k && !out.done {
                self.prev_frame.copy_from_slice(self.game.frame());
                have_prev = true;
            }
            if out.done {
                done = true;
                if i + 1 < k {
                    have_prev = false;
                }
                break;
            }
        }
        self.saved_valid = false;
        Ok(Played {
            peer_reward,
            v9,
            done,
            info,
            have_prev,
            frames,
            game_steps,
        })
    }

    /// Processes the screen (max-pooled with `prev_frame` when `pooled`) into the newest
    /// frame of the stack, shifting the oldest out.
    #[inline]
    fn push_frame(&mut self, pooled: bool) {
        let n = self.cfg.frame_len();
        let mut frame = std::mem::take(&mut self.frame);
        self.process(&mut frame, pooled);
        let s = self.stack.len();
        self.stack.copy_within(n..s, 0);
        self.stack[s - n..].copy_from_slice(&frame);
        self.frame = frame;
    }
}

/// The DQN-vs-NEAT seed's clipped reward table.
pub fn clipped_reward(r: f32, flag: bool, died: bool) -> f32 {
    if flag {
        2.0
    } else if died {
        -3.0
    } else if r >= 8.0 {
        1.0
    } else if r > 0.0 {
        0.5
    } else if r == 0.0 {
        -0.1
    } else if r > -8.0 {
        -1.0
    } else {
        -1.5
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clipped_table() {
        assert_eq!(clipped_reward(12.0, true, false), 2.0);
        assert_eq!(clipped_reward(12.0, false, true), -3.0);
        assert_eq!(clipped_reward(8.0, false, false), 1.0);
        assert_eq!(clipped_reward(3.0, false, false), 0.5);
        assert_eq!(clipped_reward(0.0, false, false), -0.1);
        assert_eq!(clipped_reward(-2.0, false, false), -1.0);
        assert_eq!(clipped_reward(-8.0, false, false), -1.5);
    }
}
