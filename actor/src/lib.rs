//! Actors and evaluators.
//!
//! - [`run_actor`]: N vectorised envs acting with one batched CPU forward pass of the latest
//!   policy, Ape-X exploration and initial priorities, chunks streamed to the replay server
//!   with backpressure and reconnection, weights pulled from the learner, episode stats
//!   reported back.
//! - [`ppo`]: the same actor for a PPO learner (chosen by the weights' model): an
//!   actor-critic samples actions and fixed-length rollout segments go to the learner.
//! - [`neat`]: the actor for a NEAT learner: leases genomes, plays each until the seed's
//!   stall rule ends its game, reports fitnesses.
//! - [`eval`]: greedy evaluation against a learner, a checkpoint or the random baseline,
//!   with a JSON / Markdown / PNG / GIF report and a continuous mode.
//! - [`bench`](mod@bench): agent steps/s per core of the whole actor, streaming included.
//!
//! Layout: [`config`], [`transitions`] (n-step priorities, chunking; sans I/O), [`net`]
//! (tokio tasks), [`actor`] (the acting thread and `run_actor`), [`stats`] and [`metrics`]
//! (the live counters and their `/metrics` registry).

#![warn(missing_docs)]

pub mod actor;
pub mod bench;
pub mod config;
pub mod episode_log;
pub mod error;
pub mod eval;
pub mod metrics;
pub mod neat;
pub mod net;
pub mod ppo;
pub mod stats;
pub mod transitions;
pub mod welch;

pub use actor::{ActorError, run_actor, run_actor_with, stream_id};
pub use config::{ActorConfig, Backoff, ConfigError, WeightSync};
pub use neat::{NeatActing, run_neat_actor};
pub use stats::{ActorStats, ActorSummary, EpisodeRecord};
