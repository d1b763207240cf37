//! `Game`: the peer-exact game for Python, one NES step a `step` like nes-py's `NESEnv`,
//! observations 240x256x3 RGB, reward 9.1's (default) or 7.4's, `info` with 9.1's keys.

use crate::errors::{self, closed, to_py};
use crate::info::info_dict;
use numpy::{PyArray1, PyArray3, PyArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyTuple};
use warpzone_emu::Rom;
use warpzone_emu::palette::NTSC_RGB;
use warpzone_env::config::Game as GameKind;
use warpzone_env::peer_v9::V9Sum;
use warpzone_env::preprocess::{SRC_H, SRC_W};
use warpzone_env::smb::{EnvState, SmbEnv};
use warpzone_env::{Info, Stage};

/// The reward a `Game` returns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reward {
    /// gym-super-mario-bros 9.1's default reward.
    V9,
    /// gym-super-mario-bros 7.4's reward.
    V7,
}

impl Reward {
    /// `peer-v9` or `peer-v7`.
    pub fn parse(name: &str) -> PyResult<Self> {
        match name {
            "peer-v9" => Ok(Reward::V9),
            "peer-v7" => Ok(Reward::V7),
            other => Err(PyValueError::new_err(format!(
                "unknown reward '{other}': use peer-v9 (gym-super-mario-bros 9.1's default) or peer-v7 (7.4's)"
            ))),
        }
    }
}

/// The RGB of each pair of palette indices `p0 | p1 << 8` as the low six bytes of a
/// little-endian u64. Indexed by two frame bytes as they lie in memory, so a pair costs one
/// load; 127 KiB, of which a frame touches the few hundred pairs its colours make.
static RGB_PAIRS: [u64; 0x3F40] = {
    let mut t = [0u64; 0x3F40];
    let mut i = 0;
    while i < 0x3F40 {
        let ([r0, g0, b0], [r1, g1, b1]) = (NTSC_RGB[i & 63], NTSC_RGB[(i >> 8) & 63]);
        t[i] = u64::from_le_bytes([r0, g0, b0, r1, g1, b1, 0, 0]);
        i += 1;
    }
    t
};

/// Expands palette indices into RGB, like `palette::to_rgb` (which the tests compare
/// with) but four pixels as one 4-byte load, two pair lookups and one 8-byte and one 4-byte
/// store: per-pixel 3-byte copies measured ~100 us a frame from Python, more than emulating
/// it, and a lookup per pixel ~50 us (a quarter of a raw step's instructions).
pub fn expand_rgb(frame: &[u8], out: &mut [u8]) {
    let mut src = frame.chunks_exact(4);
    let mut dst = out.chunks_exact_mut(12);
    for (s, d) in (&mut src).zip(&mut dst) {
        let w = u32::from_le_bytes([s[0], s[1], s[2], s[3]]) & 0x3F3F_3F3F;
        let lo = RGB_PAIRS[(w & 0xFFFF) as usize];
        let hi = RGB_PAIRS[(w >> 16) as usize];
        d[..8].copy_from_slice(&(lo | hi << 48).to_le_bytes());
        d[8..].copy_from_slice(&((hi >> 16) as u32).to_le_bytes());
    }
    let done = frame.len() / 4 * 4;
    for (p, o) in frame[done..]
        .iter()
        .zip(out[done * 3..].chunks_exact_mut(3))
    {
        o.copy_from_slice(&NTSC_RGB[(p & 63) as usize]);
    }
}

/// A 240x256x3 RGB array of a 256x240 palette-index frame.
pub fn rgb_array<'py>(py: Python<'py>, frame: &[u8]) -> Bound<'py, PyArray3<u8>> {
    // SAFETY: the array is new (nobody else sees it) and `expand_rgb` writes every byte.
    unsafe {
        let a = PyArray3::<u8>::new(py, [SRC_H, SRC_W, 3], false);
        if let Ok(out) = a.as_slice_mut() {
            expand_rgb(frame, out);
        }
        a
    }
}

/// One Super Mario Bros game (a stage, the full game, or a stage per episode).
#[pyclass(module = "warpzone._native")]
pub struct Game {
    rom: Rom,
    kind: GameKind,
    stages: Vec<Option<Stage>>,
    /// One game per stage, built on first use (the start-screen skip takes milliseconds).
    envs: Vec<Option<SmbEnv>>,
    current: usize,
    /// Pad byte of each action; `None` takes the pad byte itself as the action.
    pads: Option<Vec<u8>>,
    reward: Reward,
    statics: Py<PyDict>,
    closed: bool,
}

impl Game {
    fn env(&self) -> PyResult<&SmbEnv> {
        if self.closed {
            return Err(closed());
        }
        self.envs[self.current]
            .as_ref()
            .ok_or_else(|| pyo3::exceptions::PyRuntimeError::new_err("call reset first"))
    }

    fn env_mut(&mut self) -> PyResult<&mut SmbEnv> {
        if self.closed {
            return Err(closed());
        }
        self.envs[self.current]
            .as_mut()
            .ok_or_else(|| pyo3::exceptions::PyRuntimeError::new_err("call reset first"))
    }

    fn info<'py>(&self, py: Python<'py>, info: &Info) -> PyResult<Bound<'py, PyDict>> {
        let env = self.env()?;
        let v = env.last_v9();
        let mut sum = V9Sum::default();
        sum.add(&v.components);
        let statics = self.statics.bind(py);
        info_dict(
            py,
            info,
            &v.extra,
            &sum,
            statics,
            self.kind == GameKind::LostLevels,
        )
    }
}

#[pymethods]
impl Game {
    /// Loads the ROM at `rom_path`. `stages`: `None` for the full game, else one or more
    /// `(world, stage)` pairs (a stage env, or one drawn per episode); `pads`: the pad
    /// byte of each action, or `None` to take the pad byte (0..=255) as the action;
    /// `statics`: the task's fixed `info` keys.
    #[new]
    #[pyo3(signature = (rom_path, game, stages, pads, reward, statics))]
    fn new(
        rom_path: &str,
        game: &str,
        stages: Option<Vec<(u8, u8)>>,
        pads: Option<Vec<u8>>,
        reward: &str,
        statics: Bound<'_, PyDict>,
    ) -> PyResult<Self> {
        let kind = errors::game(game)?;
        let stages = errors::stages(stages, kind)?;
        if pads.as_ref().is_some_and(|p| p.is_empty()) {
            return Err(PyValueError::new_err(
                "actions is empty: pass at least one button combination",
            ));
        }
        Ok(Self {
            rom: errors::load_rom(rom_path)?,
            kind,
            envs: stages.iter().map(|_| None).collect(),
            stages,
            current: 0,
            pads,
            reward: Reward::parse(reward)?,
            statics: statics.unbind(),
            closed: false,
        })
    }

    /// Number of stages an episode is drawn from (1 for a stage or the full game).
    #[getter]
    fn stage_count(&self) -> usize {
        self.stages.len()
    }

    /// Number of actions: the action set's length, or 256 pad bytes.
    #[getter]
    fn action_count(&self) -> usize {
        self.pads.as_ref().map_or(256, Vec::len)
    }

    /// Starts an episode on stage number `index` (of the stages given); returns
    /// `(obs, info)`. Builds that stage's game on first use.
    fn reset<'py>(&mut self, py: Python<'py>, index: usize) -> PyResult<Bound<'py, PyTuple>> {
        if self.closed {
            return Err(closed());
        }
        if index >= self.stages.len() {
            return Err(PyValueError::new_err(format!(
                "stage index {index} is out of range: there are {} stages",
                self.stages.len()
            )));
        }
        if self.envs[index].is_none() {
            let (rom, stage, kind) = (&self.rom, self.stages[index], self.kind);
            let env = py
                .detach(|| SmbEnv::for_game(rom, stage, kind))
                .map_err(to_py)?;
            self.envs[index] = Some(env);
        }
        self.current = index;
        let env = self.env_mut()?;
        env.reset();
        let info = env.info();
        let obs = rgb_array(py, self.env()?.frame());
        let info = self.info(py, &info)?;
        PyTuple::new(py, [obs.into_any(), info.into_any()])
    }

    /// One NES step; returns `(obs, reward, terminated, truncated, info)`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let n = self.action_count();
        let a = errors::action(action, n)?;
        let pad = self.pads.as_ref().map_or(a as u8, |p| p[a]);
        let kind = self.reward;
        let env = self.env_mut()?;
        let out = py.detach(|| env.step(pad, true)).map_err(to_py)?;
        let reward = match kind {
            Reward::V7 => out.reward as f64,
            Reward::V9 => env.last_v9().components.clipped(),
        };
        let obs = rgb_array(py, env.frame());
        let info = self.info(py, &out.info)?;
        (obs, reward, out.done, false, info).into_pyobject(py)
    }

    /// The screen as 240x256x3 RGB.
    fn render<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        Ok(rgb_array(py, self.env()?.frame()))
    }

    /// The 2 KiB work RAM as a NumPy array (a copy).
    fn ram<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<u8>>> {
        Ok(PyArray1::from_slice(py, self.env()?.ram()))
    }

    /// The whole game state (emulator, reward trackers, stage number) as bytes.
    fn save_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let mut bytes = vec![self.current as u8];
        bytes.extend_from_slice(&self.env()?.save().to_bytes());
        Ok(PyBytes::new(py, &bytes))
    }

    /// Restores bytes from `save_state` of a game with the same ROM and stages.
    fn load_state(&mut self, py: Python<'_>, state: &[u8]) -> PyResult<()> {
        let Some((&index, rest)) = state.split_first() else {
            return Err(PyValueError::new_err(
                "saved state is empty: pass bytes that save_state() returned",
            ));
        };
        let s = EnvState::from_bytes(rest).map_err(to_py)?;
        if index as usize >= self.stages.len() {
            return Err(PyValueError::new_err(
                "saved state is from an env with other stages: load it into an env made the same way",
            ));
        }
        if self.envs[index as usize].is_none() {
            self.reset(py, index as usize)?;
        }
        self.current = index as usize;
        self.env_mut()?.try_load(&s).map_err(to_py)
    }

    /// NES frames emulated by the current stage's game, hidden frames included.
    #[getter]
    fn frames(&self) -> PyResult<u64> {
        Ok(self.env()?.frames())
    }

    /// Frees the emulators; any later call raises.
    fn close(&mut self) {
        self.closed = true;
        self.envs.iter_mut().for_each(|e| *e = None);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_rgb_matches_the_palette() {
        // A whole frame, and odd and tiny lengths for the tail paths.
        for len in [SRC_W * SRC_H, 7, 2, 1, 0] {
            let frame: Vec<u8> = (0..len).map(|i| (i * 7 % 256) as u8).collect();
            // `palette::to_rgb` takes whole frames only: the short cases use the table.
            let want: Vec<u8> = if len == SRC_W * SRC_H {
                let mut want = vec![0u8; len * 3];
                warpzone_emu::palette::to_rgb(&frame, &mut want);
                want
            } else {
                frame
                    .iter()
                    .flat_map(|&p| NTSC_RGB[(p & 63) as usize])
                    .collect()
            };
            let mut got = vec![1u8; frame.len() * 3];
            expand_rgb(&frame, &mut got);
            assert_eq!(got, want, "{len} pixels");
        }
    }
}
