//! `Pipeline`: the game behind warpzone's wrappers (frame skip with max-pool, grayscale,
//! resize, frame stack, tiles, one life), all in Rust: one `step` is one agent step.

use crate::errors::{self, closed, to_py};
use crate::game::rgb_array;
use crate::info::info_dict;
use numpy::ndarray::IxDyn;
use numpy::{PyArray3, PyArrayDyn, PyArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use warpzone_emu::Rom;
use warpzone_env::config::{Game as GameKind, GameMode};
use warpzone_env::{EnvConfig, Info, MarioEnv, Stage};

/// An [`EnvConfig`] from the JSON of a Python dict plus the game and its stages (passed
/// apart: Lost Levels worlds past 8 have no `W-S` spelling in the config schema).
pub fn config(json: &str, game: &str, stages: Option<Vec<(u8, u8)>>) -> PyResult<EnvConfig> {
    let mut cfg: EnvConfig = serde_json::from_str(json)
        .map_err(|e| PyValueError::new_err(format!("invalid environment options: {e}")))?;
    cfg.game = errors::game(game)?;
    let stages: Vec<Stage> = errors::stages(stages, cfg.game)?
        .into_iter()
        .flatten()
        .collect();
    match stages.as_slice() {
        [] => cfg.mode = GameMode::FullGame,
        [one] => {
            cfg.mode = GameMode::Stage;
            cfg.stage = *one;
        }
        many => {
            cfg.mode = GameMode::RandomStages;
            cfg.stages = many.to_vec();
        }
    }
    cfg.validate().map_err(to_py)?;
    Ok(cfg)
}

/// Shape of one observation: `(stack, [3,] height, width)`.
pub fn obs_shape(cfg: &EnvConfig) -> Vec<usize> {
    let (h, w) = cfg.frame_hw();
    let mut s = vec![cfg.stack];
    if cfg.channels() > 1 {
        s.push(cfg.channels());
    }
    s.extend([h, w]);
    s
}

/// A NumPy array of `shape` holding a copy of `data`.
pub fn array_of<'py>(py: Python<'py>, shape: &[usize], data: &[u8]) -> Bound<'py, PyArrayDyn<u8>> {
    // SAFETY: the array is new and `data` (the env's observation, whose length the shape
    // is computed from) fills it whole.
    unsafe {
        let a = PyArrayDyn::<u8>::new(py, IxDyn(shape), false);
        if let Ok(out) = a.as_slice_mut()
            && out.len() == data.len()
        {
            out.copy_from_slice(data);
        }
        a
    }
}

/// One env with wrappers.
#[pyclass(module = "warpzone._native")]
pub struct Pipeline {
    env: Option<MarioEnv>,
    lost_levels: bool,
    shape: Vec<usize>,
    statics: Py<PyDict>,
}

impl Pipeline {
    fn env(&self) -> PyResult<&MarioEnv> {
        self.env.as_ref().ok_or_else(closed)
    }

    fn info<'py>(&self, py: Python<'py>, info: &Info) -> PyResult<Bound<'py, PyDict>> {
        let env = self.env()?;
        let statics = self.statics.bind(py);
        info_dict(
            py,
            info,
            &env.v9_extra(),
            env.last_v9(),
            statics,
            self.lost_levels,
        )
    }
}

#[pymethods]
impl Pipeline {
    /// `config_json`: the [`EnvConfig`] keys as JSON (without game and stages);
    /// `stages`: `None` for the full game, else `(world, stage)` pairs.
    #[new]
    #[pyo3(signature = (rom_path, config_json, game, stages, statics))]
    fn new(
        py: Python<'_>,
        rom_path: &str,
        config_json: &str,
        game: &str,
        stages: Option<Vec<(u8, u8)>>,
        statics: Bound<'_, PyDict>,
    ) -> PyResult<Self> {
        let cfg = config(config_json, game, stages)?;
        let rom: Rom = errors::load_rom(rom_path)?;
        let shape = obs_shape(&cfg);
        let lost_levels = cfg.game == GameKind::LostLevels;
        let env = py.detach(|| MarioEnv::new(&rom, cfg)).map_err(to_py)?;
        Ok(Self {
            env: Some(env),
            lost_levels,
            shape,
            statics: statics.unbind(),
        })
    }

    /// Shape of one observation.
    #[getter]
    fn shape(&self) -> Vec<usize> {
        self.shape.clone()
    }

    /// Number of actions.
    #[getter]
    fn action_count(&self) -> PyResult<usize> {
        Ok(self.env()?.actions().len())
    }

    /// Starts an episode (with `seed`, the random-stage draws are reseeded first);
    /// returns `(obs, info)`.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> PyResult<Bound<'py, PyTuple>> {
        let env = self.env.as_mut().ok_or_else(closed)?;
        if let Some(s) = seed {
            env.reseed(s);
        }
        py.detach(|| env.reset().map(|_| ())).map_err(to_py)?;
        let info = env.info();
        let obs = array_of(py, &self.shape, self.env()?.obs());
        let info = self.info(py, &info)?;
        PyTuple::new(py, [obs.into_any(), info.into_any()])
    }

    /// One agent step; returns `(obs, reward, terminated, truncated, info)`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let env = self.env.as_mut().ok_or_else(closed)?;
        let a = errors::action(action, env.actions().len())?;
        let s = py.detach(|| env.step(a)).map_err(to_py)?;
        let obs = array_of(py, &self.shape, self.env()?.obs());
        let info = self.info(py, &s.info)?;
        (obs, s.reward as f64, s.terminated, s.truncated, info).into_pyobject(py)
    }

    /// The screen as 240x256x3 RGB.
    fn render<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        Ok(rgb_array(py, self.env()?.screen()))
    }

    /// Frees the emulator; any later call raises.
    fn close(&mut self) {
        self.env = None;
    }
}
