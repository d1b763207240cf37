//! The one place environment errors become Python exceptions.
//!
//! Bad input (an action, a config value, a stage, a ROM file, a saved state) raises
//! `ValueError`; a missing ROM file `FileNotFoundError`; using an env out of order (a
//! finished episode, a closed env) or an emulator fault `RuntimeError`. Messages are the
//! env crate's: lowercase, naming what is wrong and how to fix it.

use pyo3::exceptions::{PyFileNotFoundError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use warpzone_emu::Rom;
use warpzone_env::EnvError;

/// The Python exception for an environment error.
pub fn to_py(e: EnvError) -> PyErr {
    let msg = e.to_string();
    match e {
        EnvError::UnknownButton(_)
        | EnvError::EmptyActionSet
        | EnvError::UnknownActionSet(_)
        | EnvError::ActionOutOfRange { .. }
        | EnvError::UnknownStage(_)
        | EnvError::Config(_)
        | EnvError::Rom(_)
        | EnvError::State(_) => PyValueError::new_err(msg),
        EnvError::StartScreenSkip { .. } => PyValueError::new_err(msg),
        _ => PyRuntimeError::new_err(msg),
    }
}

/// The error for a method called after `close()`.
pub fn closed() -> PyErr {
    PyRuntimeError::new_err("the environment is closed: make a new one")
}

/// Reads and parses a ROM image, naming the path in any error.
pub fn load_rom(path: &str) -> PyResult<Rom> {
    let bytes = std::fs::read(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            PyFileNotFoundError::new_err(format!(
                "rom file '{path}' does not exist: run `python -m warpzone.roms` to fetch the roms, or pass rom=PATH to a .nes file"
            ))
        } else {
            PyValueError::new_err(format!("cannot read rom file '{path}': {e}"))
        }
    })?;
    Rom::from_bytes(&bytes).map_err(|e| {
        PyValueError::new_err(format!(
            "'{path}' is not a usable .nes rom ({e}): pass the Super Mario Bros rom, e.g. the one `python -m warpzone.roms` fetches"
        ))
    })
}

/// An action index from a Python int (or NumPy integer), checked against `len` actions.
pub fn action(obj: &Bound<'_, PyAny>, len: usize) -> PyResult<usize> {
    let bad = || {
        PyValueError::new_err(format!(
            "action {} is not valid: pass an integer in 0..{len}",
            obj.repr().map(|r| r.to_string()).unwrap_or_default()
        ))
    };
    let a: i64 = obj.extract().map_err(|_| bad())?;
    if a < 0 || a as u64 >= len as u64 {
        return Err(bad());
    }
    Ok(a as usize)
}

/// The game a name selects: `smb1` or `lost-levels`.
pub fn game(name: &str) -> PyResult<warpzone_env::config::Game> {
    use warpzone_env::config::Game;
    match name {
        "smb1" => Ok(Game::Smb1),
        "lost-levels" | "lost_levels" => Ok(Game::LostLevels),
        other => Err(PyValueError::new_err(format!(
            "unknown game '{other}': use smb1 or lost-levels"
        ))),
    }
}

/// Stages from `(world, stage)` pairs, checked against `game`; `None` for the full game.
pub fn stages(
    pairs: Option<Vec<(u8, u8)>>,
    game: warpzone_env::config::Game,
) -> PyResult<Vec<Option<warpzone_env::Stage>>> {
    let Some(pairs) = pairs else {
        return Ok(vec![None]);
    };
    if pairs.is_empty() {
        return Err(PyValueError::new_err(
            "stages is empty: pass at least one stage such as '1-1'",
        ));
    }
    pairs
        .into_iter()
        .map(|(w, s)| {
            if w == 0 || w > game.worlds() || !(1..=4).contains(&s) {
                return Err(PyValueError::new_err(format!(
                    "stage {w}-{s} does not exist: worlds are 1..={}, stages 1..=4",
                    game.worlds()
                )));
            }
            Ok(Some(warpzone_env::Stage { world: w, stage: s }))
        })
        .collect()
}
