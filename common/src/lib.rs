//! Shared pieces every warpzone component needs: where the ROM lives and whether it is the
//! dump the project is built against, and the data contracts between components.

#![warn(missing_docs)]

pub mod batch;
pub mod fp;
pub mod nstep;
pub mod rng;
pub mod rom;
pub mod time;
