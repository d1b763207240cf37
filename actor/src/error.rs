//! Why an actor run fails (one enum for the DQN and PPO actors).

use warpzone_policy::model::ModelError;
use warpzone_replay::chunk::ChunkError;

use crate::config::ConfigError;
use crate::net::NetError;

/// Why an actor run failed.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// The config is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The replay server or the learner could not be used (unreachable, or storing or
    /// serving something this actor cannot work with).
    #[error(transparent)]
    Net(#[from] NetError),
    /// An env (or its action set) could not be built or stepped.
    #[error("environment: {0}")]
    Env(#[from] warpzone_env::EnvError),
    /// The policy network could not be built from the weights or run.
    #[error("policy: {0}")]
    Model(#[from] ModelError),
    /// A step could not be packed into a replay chunk.
    #[error("building a chunk failed: {0}")]
    Chunk(#[from] ChunkError),
    /// The `episodes_log` file could not be opened or written.
    #[error("cannot write the episode log {path}: {source}")]
    EpisodeLog {
        /// The file.
        path: std::path::PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The OS refused to start the acting thread.
    #[error("cannot start the acting thread: {0}")]
    Spawn(std::io::Error),
    /// The acting thread or the network sender task panicked.
    #[error("the acting thread panicked: see the log above")]
    Panicked,
}
