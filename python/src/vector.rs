//! `Vector`: N pipelines on warpzone's `VecEnv`, stepped on a thread pool with the GIL
//! released. Observations stay in the `VecEnv`'s own contiguous buffer, which NumPy views
//! without a copy; episodes auto-reset on the next step, as Gymnasium's `NEXT_STEP` mode
//! says.

use crate::errors::{self, closed, to_py};
use crate::pipeline::{config, obs_shape};
use numpy::ndarray::ArrayView1;
use numpy::{PyArray1, PyReadonlyArray1};
use pyo3::exceptions::PyValueError;
use pyo3::intern;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use warpzone_env::VecEnv;

/// N envs with one observation buffer.
#[pyclass(module = "warpzone._native")]
pub struct Vector {
    /// Kept until the object is freed even after `close`: NumPy views of its buffer may
    /// outlive the call.
    venv: VecEnv,
    shape: Vec<usize>,
    closed: bool,
}

impl Vector {
    fn live(&mut self) -> PyResult<&mut VecEnv> {
        if self.closed {
            return Err(closed());
        }
        Ok(&mut self.venv)
    }
}

/// An array of `n` values read from each env's step.
fn column<'py, T: numpy::Element + Copy>(
    py: Python<'py>,
    values: impl Iterator<Item = T>,
) -> Bound<'py, PyArray1<T>> {
    PyArray1::from_vec(py, values.collect())
}

#[pymethods]
impl Vector {
    /// `num_envs` envs of one config (env i's random-stage draws seeded `seed + i`),
    /// stepped by `num_threads` threads.
    #[new]
    #[pyo3(signature = (rom_path, config_json, game, stages, num_envs, num_threads, seed))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        rom_path: &str,
        config_json: &str,
        game: &str,
        stages: Option<Vec<(u8, u8)>>,
        num_envs: usize,
        num_threads: usize,
        seed: u64,
    ) -> PyResult<Self> {
        if num_envs == 0 || num_threads == 0 {
            return Err(PyValueError::new_err(format!(
                "num_envs={num_envs} and num_threads={num_threads} must both be at least 1"
            )));
        }
        let mut cfg = config(config_json, game, stages)?;
        cfg.seed = seed;
        let rom = errors::load_rom(rom_path)?;
        let shape = obs_shape(&cfg);
        let mut venv = py
            .detach(|| VecEnv::new(&rom, &cfg, num_envs, num_threads))
            .map_err(to_py)?;
        venv.set_next_step_autoreset(true);
        Ok(Self {
            venv,
            shape,
            closed: false,
        })
    }

    /// Shape of one env's observation.
    #[getter]
    fn shape(&self) -> Vec<usize> {
        self.shape.clone()
    }

    /// Number of actions of every env.
    #[getter]
    fn action_count(&self) -> usize {
        self.venv.action_count()
    }

    /// Threads that step the envs.
    #[getter]
    fn threads(&self) -> usize {
        self.venv.threads()
    }

    /// A flat uint8 NumPy view of all envs' observations (env-major); `step` and `reset`
    /// rewrite it in place.
    fn buffer(slf: Bound<'_, Self>) -> Bound<'_, PyArray1<u8>> {
        let this = slf.borrow();
        let view = ArrayView1::from(this.venv.obs());
        // SAFETY: the buffer belongs to the VecEnv, which lives as long as this object
        // (the view holds a reference to it) and never reallocates it.
        unsafe { PyArray1::borrow_from_array(&view, slf.clone().into_any()) }
    }

    /// Resets every env (with `seed`, env i's random-stage draws are reseeded `seed + i`).
    #[pyo3(signature = (seed=None))]
    fn reset(&mut self, py: Python<'_>, seed: Option<u64>) -> PyResult<()> {
        let venv = self.live()?;
        py.detach(|| venv.reset_all(seed).map(|_| ()))
            .map_err(to_py)
    }

    /// Steps every env; returns `(rewards, terminated, truncated, info)` with `info` a
    /// dict of arrays (Gymnasium's vector layout, `_key` masks included).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray1<'py, i64>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let venv = self.live()?;
        let n = venv.action_count();
        let acts = actions.as_slice()?;
        if acts.len() != venv.len() {
            return Err(PyValueError::new_err(format!(
                "got {} actions for {} envs: pass one action per env",
                acts.len(),
                venv.len()
            )));
        }
        let mut a = Vec::with_capacity(acts.len());
        for (i, &x) in acts.iter().enumerate() {
            if x < 0 || x as u64 >= n as u64 {
                return Err(PyValueError::new_err(format!(
                    "action {x} of env {i} is out of range: valid actions are 0..{n}"
                )));
            }
            a.push(x as usize);
        }
        let due = venv.reset_due();
        let s = py.detach(|| venv.step(&a).cloned()).map_err(to_py)?;
        let infos: Vec<_> = s
            .infos
            .iter()
            .map(|i| i.unwrap_or_else(unreachable_info))
            .collect();
        let d = PyDict::new(py);
        let mask = column(py, std::iter::repeat_n(true, infos.len()));
        macro_rules! put {
            ($key:literal, $mkey:literal, $f:expr) => {
                d.set_item(intern!(py, $key), column(py, infos.iter().map($f)))?;
                d.set_item(intern!(py, $mkey), &mask)?;
            };
        }
        put!("x_pos", "_x_pos", |i| i.x_pos as i64);
        put!("y_pos", "_y_pos", |i| i.y_pos as i64);
        put!("coins", "_coins", |i| i.coins as i64);
        put!("score", "_score", |i| i.score as i64);
        put!("life", "_life", |i| i.life as i64);
        put!("time", "_time", |i| i.time as i64);
        put!("world", "_world", |i| i.world as i64);
        put!("stage", "_stage", |i| i.stage as i64);
        put!("flag_get", "_flag_get", |i| i.flag_get);
        d.set_item(intern!(py, "reset"), column(py, due.iter().copied()))?;
        d.set_item(intern!(py, "_reset"), &mask)?;
        if s.episodes.iter().any(Option::is_some) {
            let ep = PyDict::new(py);
            let e = &s.episodes;
            ep.set_item(
                "r",
                column(py, e.iter().map(|e| e.map_or(0.0, |e| e.ret as f64))),
            )?;
            ep.set_item(
                "l",
                column(py, e.iter().map(|e| e.map_or(0, |e| e.length as i64))),
            )?;
            ep.set_item(
                "max_x",
                column(py, e.iter().map(|e| e.map_or(0, |e| e.max_x as i64))),
            )?;
            ep.set_item(
                "flag",
                column(py, e.iter().map(|e| e.is_some_and(|e| e.flag))),
            )?;
            d.set_item(intern!(py, "episode"), ep)?;
            d.set_item(
                intern!(py, "_episode"),
                column(py, e.iter().map(Option::is_some)),
            )?;
        }
        let rewards = column(py, s.rewards.iter().map(|&r| r as f64));
        let term = column(py, s.terminated.iter().copied());
        let trunc = column(py, s.truncated.iter().copied());
        (rewards, term, trunc, d).into_pyobject(py)
    }

    /// Stops using the envs; any later call raises. (The threads and the buffer are
    /// freed with the object.)
    fn close(&mut self) {
        self.closed = true;
    }
}

/// A step that succeeded always has its info; this stands in for the impossible case
/// rather than panicking across the FFI boundary.
fn unreachable_info() -> warpzone_env::Info {
    warpzone_env::Info {
        coins: 0,
        flag_get: false,
        life: 0,
        score: 0,
        stage: 0,
        status: warpzone_env::Status::Small,
        time: 0,
        world: 0,
        x_pos: 0,
        y_pos: 0,
    }
}
