//! `warpzone._native`: warpzone's Super Mario Bros environment as a Python extension
//! module. The Gymnasium classes (`warpzone.SuperMarioBrosEnv`, `warpzone.make_vec`) are
//! pure Python around the three classes here:
//!
//! - [`game::Game`]: the peer-exact game, one NES step a `step`, 240x256x3 RGB frames;
//! - [`pipeline::Pipeline`]: the same game behind warpzone's wrappers (skip, gray, resize,
//!   stack, tiles), done in Rust;
//! - [`vector::Vector`]: N pipelines stepped on a thread pool with the GIL released, their
//!   observations in one buffer that NumPy views without a copy.
//!
//! Nothing a Python caller passes may panic here: every failure is a Python exception
//! whose message says what is wrong and how to fix it ([`errors`]).

use pyo3::prelude::*;

pub mod errors;
pub mod game;
pub mod info;
pub mod pipeline;
pub mod vector;

/// The extension module.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<game::Game>()?;
    m.add_class::<pipeline::Pipeline>()?;
    m.add_class::<vector::Vector>()?;
    m.add("SCREEN_HEIGHT", warpzone_env::preprocess::SRC_H)?;
    m.add("SCREEN_WIDTH", warpzone_env::preprocess::SRC_W)?;
    Ok(())
}
