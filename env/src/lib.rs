//! The Super Mario Bros environment: the semantics of gym-super-mario-bros 7.4.0 on
//! warpzone's emulator, the wrappers agents train with, and a vectorised env.
//!
//! A plain library (no tokio): the actor binary drives it from its own threads.
//!
//! - [`smb`]: the peer-exact game (one NES step a `step`, reward, `done`, `info`, hidden
//!   frames, start-screen skip, reset by snapshot restore);
//! - [`pipeline`]: the agent-facing env with wrappers from [`config::EnvConfig`];
//! - [`peer_v9`]: gym-super-mario-bros 9.1's reward and extra `info` fields;
//! - [`vec_env`]: N envs stepped in parallel with one contiguous observation buffer.

#![warn(missing_docs)]

pub mod actions;
pub mod bench;
pub mod config;
mod error;
pub mod media;
pub mod peer_v9;
pub mod pipeline;
pub mod preprocess;
pub mod ram;
pub mod smb;
pub mod tiles;
pub mod trace;
pub mod vec_env;

pub use actions::ActionSet;
pub use config::EnvConfig;
pub use error::EnvError;
pub use pipeline::{AgentStep, EpisodeStats, MarioEnv};
pub use ram::{Info, Stage, Status};
pub use smb::SmbEnv;
pub use vec_env::{VecEnv, VecStep};
