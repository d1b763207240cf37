//! The actor's configuration: one serde struct (unknown keys rejected) with cross-field
//! rules in [`ActorConfig::validate`].

use std::path::PathBuf;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use warpzone_env::EnvConfig;
use warpzone_env::config::ObsKind;
use warpzone_policy::Exploration;
use warpzone_policy::model::ModelConfig;

/// Why an actor config was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConfigError {
    /// A field has an invalid value, or the TOML does not parse (`field` is then `config`).
    #[error("invalid actor config: {field} {problem}")]
    Invalid {
        /// The offending field, dotted (`weight_sync.every`).
        field: &'static str,
        /// What is wrong with it.
        problem: String,
    },
    /// The env config is invalid (its error, as text).
    #[error("invalid actor config: env: {0}")]
    Env(String),
}

fn invalid(field: &'static str, problem: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        field,
        problem: problem.into(),
    }
}

/// When the actor looks for newer weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum WeightSync {
    /// Poll every `every` agent steps of this actor (all envs together). Ape-X pulls every
    /// 400 frames, i.e. 100 agent steps at frame skip 4.
    Steps {
        /// Agent steps between polls (at least 1).
        every: u64,
    },
    /// Poll every `every` seconds.
    Seconds {
        /// Seconds between polls (positive).
        every: f64,
    },
    /// Subscribe to the learner's watch stream: every published version is pushed.
    Watch,
}

impl Default for WeightSync {
    fn default() -> Self {
        WeightSync::Steps { every: 100 }
    }
}

/// Reconnection backoff: the delay doubles from `initial_ms` to `max_ms`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Backoff {
    /// First retry delay, in ms (at least 1).
    pub initial_ms: u64,
    /// Longest delay, in ms (a value below `initial_ms` counts as `initial_ms`).
    pub max_ms: u64,
    /// Give up after this many consecutive failed attempts (`None`: retry until shut down).
    pub max_attempts: Option<u32>,
}

impl Default for Backoff {
    fn default() -> Self {
        Backoff {
            initial_ms: 100,
            max_ms: 5_000,
            max_attempts: None,
        }
    }
}

impl Backoff {
    /// Delay before retry number `attempt` (0-based).
    pub fn delay(&self, attempt: u32) -> Duration {
        let ms = self
            .initial_ms
            .saturating_mul(1u64 << attempt.min(30))
            .min(self.max_ms.max(self.initial_ms));
        Duration::from_millis(ms)
    }
}

/// Everything one actor process needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActorConfig {
    /// Index i of this actor among `actors` (Ape-X epsilon, stream ids, logs).
    pub actor_index: usize,
    /// Name of this actor process, unique in the run; `None` means `actor-{actor_index}`.
    /// Stream ids derive from it when set, so replicas that share an index (containers
    /// scaled by compose, which numbers nothing) never write into each other's streams.
    pub name: Option<String>,
    /// Number N of actors in the run.
    pub actors: usize,
    /// Vectorised envs this actor steps; one batched forward pass acts for all of them.
    pub num_envs: usize,
    /// Threads stepping the envs.
    pub env_threads: usize,
    /// libtorch intra-op threads for inference. 1 so that many actor processes share a
    /// machine without each spawning a thread per core.
    pub torch_threads: i32,
    /// Replay server, `host:port` or `http://host:port`.
    pub replay_addr: String,
    /// Learner weight and stats service, `host:port` or `http://host:port`.
    pub learner_addr: String,
    /// When to look for newer weights.
    pub weight_sync: WeightSync,
    /// Exploration schedule (the learner presets' settings).
    pub exploration: Exploration,
    /// Spread Ape-X epsilons over all envs of all actors (env j of actor i is slot
    /// `i * num_envs + j` of `actors * num_envs`); off gives one epsilon per actor.
    pub epsilon_per_env: bool,
    /// Agent steps (all envs together) of uniformly random actions before the policy acts.
    pub warmup_steps: u64,
    /// n of the n-step returns the initial priorities use; must match the replay server.
    pub n_step: u32,
    /// Discount of the n-step returns; must match the replay server.
    pub gamma: f64,
    /// Compute Ape-X initial priorities from the actor's own Q-values; off leaves the
    /// server's max priority.
    pub priorities: bool,
    /// Most steps per chunk sent to replay.
    pub chunk_len: usize,
    /// Steps per rollout segment when the learner runs PPO; at most the learner's
    /// `learner.ppo.segment_len`, which refuses longer ones (`warpzone train` sets both).
    pub ppo_segment_len: usize,
    /// Rate of uniformly random actions mixed into the PPO policy the actor samples, the
    /// learner's `learner.ppo.epsilon` (`warpzone train` sets both).
    pub ppo_epsilon: f64,
    /// Chunks sent but not yet acknowledged by the replay server (at most 63); these are
    /// kept and resent after a broken connection.
    pub max_in_flight: usize,
    /// Chunks queued between the acting thread and the network task; when full, acting
    /// waits (backpressure).
    pub queue_chunks: usize,
    /// Reconnection backoff for the replay server and the learner.
    pub backoff: Backoff,
    /// Seconds a graceful shutdown may spend flushing unacknowledged chunks.
    pub shutdown_timeout_s: f64,
    /// Stop after this many agent steps (all envs together); `None` runs until shut down.
    pub max_steps: Option<u64>,
    /// Expected model; weights for any other model are refused. `None` accepts the
    /// learner's model if it fits the env's observation and action set.
    pub model: Option<ModelConfig>,
    /// Append one JSON line per finished episode here (the evaluator's training curves).
    pub episodes_log: Option<PathBuf>,
    /// Seed of exploration draws (mixed with the actor index).
    pub seed: u64,
    /// The environment every env of this actor runs.
    pub env: EnvConfig,
}

impl Default for ActorConfig {
    fn default() -> Self {
        ActorConfig {
            actor_index: 0,
            name: None,
            actors: 1,
            num_envs: 8,
            env_threads: 1,
            torch_threads: 1,
            replay_addr: "127.0.0.1:50051".into(),
            learner_addr: "127.0.0.1:50052".into(),
            weight_sync: WeightSync::default(),
            exploration: Exploration::ApeX {
                base: 0.4,
                alpha: 7.0,
            },
            epsilon_per_env: true,
            warmup_steps: 0,
            n_step: 3,
            gamma: 0.99,
            priorities: true,
            chunk_len: 64,
            ppo_segment_len: 128,
            ppo_epsilon: 0.0,
            max_in_flight: 16,
            queue_chunks: 64,
            backoff: Backoff::default(),
            shutdown_timeout_s: 10.0,
            max_steps: None,
            model: None,
            episodes_log: None,
            seed: 0,
            env: EnvConfig::default(),
        }
    }
}

impl ActorConfig {
    /// Parses a TOML config; missing fields take the defaults.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let c: ActorConfig = toml_from_str(text)?;
        c.validate()?;
        Ok(c)
    }

    /// Checks every field the actor depends on; errors name the field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.actors == 0 {
            return Err(invalid("actors", "is 0, must be at least 1"));
        }
        if self.actor_index >= self.actors {
            return Err(invalid(
                "actor_index",
                format!(
                    "is {}, must be below actors ({})",
                    self.actor_index, self.actors
                ),
            ));
        }
        if self.name.as_deref().is_some_and(|n| n.trim().is_empty()) {
            return Err(invalid("name", "is empty: leave it unset or give a name"));
        }
        if self.num_envs == 0 || self.num_envs > 4096 {
            return Err(invalid(
                "num_envs",
                format!("is {}, must be in 1..=4096", self.num_envs),
            ));
        }
        if self.env_threads == 0 {
            return Err(invalid("env_threads", "is 0, must be at least 1"));
        }
        if self.torch_threads < 1 {
            return Err(invalid(
                "torch_threads",
                format!("is {}, must be at least 1", self.torch_threads),
            ));
        }
        if self.replay_addr.trim().is_empty() {
            return Err(invalid("replay_addr", "is empty"));
        }
        if self.learner_addr.trim().is_empty() {
            return Err(invalid("learner_addr", "is empty"));
        }
        match self.weight_sync {
            WeightSync::Steps { every: 0 } => {
                return Err(invalid("weight_sync.every", "is 0, must be at least 1"));
            }
            WeightSync::Seconds { every } if !(every.is_finite() && every > 0.0) => {
                return Err(invalid(
                    "weight_sync.every",
                    format!("is {every}, must be a positive number of seconds"),
                ));
            }
            _ => {}
        }
        check_exploration(&self.exploration)?;
        if !(1..=64).contains(&self.n_step) {
            return Err(invalid(
                "n_step",
                format!("is {}, must be in 1..=64", self.n_step),
            ));
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(invalid(
                "gamma",
                format!("is {}, must be in [0, 1]", self.gamma),
            ));
        }
        if !(1..=1024).contains(&self.chunk_len) {
            return Err(invalid(
                "chunk_len",
                format!(
                    "is {}, must be in 1..=1024 (the server's default max_chunk_steps)",
                    self.chunk_len
                ),
            ));
        }
        self.validate_ppo()?;
        if self.max_in_flight == 0 || self.queue_chunks == 0 {
            return Err(invalid("max_in_flight/queue_chunks", "must be at least 1"));
        }
        // Resent after a broken connection: the in-flight chunks and the one being sent, all
        // of which the server must still recognise if it had stored them.
        let most = warpzone_replay::table::RECENT_CHUNKS - 1;
        if self.max_in_flight > most {
            return Err(invalid(
                "max_in_flight",
                format!(
                    "is {}, at most {most}: the replay server recognises a resent chunk among a stream's last {} only",
                    self.max_in_flight,
                    warpzone_replay::table::RECENT_CHUNKS
                ),
            ));
        }
        if self.backoff.initial_ms == 0 {
            return Err(invalid("backoff.initial_ms", "is 0, must be at least 1"));
        }
        if !(self.shutdown_timeout_s.is_finite() && self.shutdown_timeout_s >= 0.0) {
            return Err(invalid(
                "shutdown_timeout_s",
                "must be a finite number >= 0",
            ));
        }
        self.env
            .validate()
            .map_err(|e| ConfigError::Env(e.to_string()))?;
        if self.env.observation == ObsKind::Pixels && !self.env.grayscale {
            return Err(invalid(
                "env.grayscale",
                "is false, but replay stores one uint8 plane per frame; use grayscale pixels or tiles",
            ));
        }
        Ok(())
    }

    /// The PPO actor's settings, which `warpzone train` copies from `learner.ppo`.
    fn validate_ppo(&self) -> Result<(), ConfigError> {
        if !(1..=4096).contains(&self.ppo_segment_len) {
            return Err(invalid(
                "ppo_segment_len",
                format!(
                    "is {}, must be in 1..=4096 and at most the learner's learner.ppo.segment_len",
                    self.ppo_segment_len
                ),
            ));
        }
        if !(0.0..1.0).contains(&self.ppo_epsilon) {
            return Err(invalid(
                "ppo_epsilon",
                format!(
                    "is {}, must lie in [0, 1) and match the learner's learner.ppo.epsilon",
                    self.ppo_epsilon
                ),
            ));
        }
        Ok(())
    }

    /// Epsilon of env `env` at this actor's agent step `step` (all envs counted).
    pub fn epsilon(&self, step: u64, env: usize) -> f64 {
        if step < self.warmup_steps {
            return 1.0;
        }
        // Schedules count the fleet's agent steps; this actor's steps times the actor
        // count estimates them without asking anyone.
        let fleet_step = step.saturating_mul(self.actors as u64);
        let (slot, slots) = if self.epsilon_per_env {
            (
                self.actor_index * self.num_envs + env,
                self.actors * self.num_envs,
            )
        } else {
            (self.actor_index, self.actors)
        };
        self.exploration.epsilon(fleet_step, slot, slots)
    }

    /// Identifier used in logs and stats reports.
    pub fn actor_id(&self) -> String {
        match &self.name {
            Some(n) => n.clone(),
            None => format!("actor-{}", self.actor_index),
        }
    }

    /// The high 32 bits of this actor's stream ids: its index, or a hash of its name.
    pub fn stream_base(&self) -> u64 {
        match &self.name {
            Some(n) => name_hash(n) >> 32,
            None => self.actor_index as u64,
        }
    }
}

/// FNV-1a of an actor name: stable across builds and platforms, unlike std's hasher.
pub fn name_hash(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Epsilon-greedy settings shared with the evaluator's checks.
pub(crate) fn check_exploration(e: &Exploration) -> Result<(), ConfigError> {
    let unit = |f: &'static str, v: f64| {
        if (0.0..=1.0).contains(&v) {
            Ok(())
        } else {
            Err(invalid(f, format!("is {v}, must be in [0, 1]")))
        }
    };
    match *e {
        Exploration::Linear { start, end, .. } => {
            unit("exploration.start", start)?;
            unit("exploration.end", end)
        }
        Exploration::Exponential { start, decay, min } => {
            unit("exploration.start", start)?;
            unit("exploration.decay", decay)?;
            unit("exploration.min", min)
        }
        Exploration::ApeX { base, alpha } => {
            unit("exploration.base", base)?;
            if alpha.is_finite() && alpha >= 0.0 {
                Ok(())
            } else {
                Err(invalid(
                    "exploration.alpha",
                    format!("is {alpha}, must be >= 0"),
                ))
            }
        }
        Exploration::AnnealedApeX {
            start, base, alpha, ..
        } => {
            unit("exploration.start", start)?;
            check_exploration(&Exploration::ApeX { base, alpha })
        }
        Exploration::Noisy => Ok(()),
    }
}

fn toml_from_str(text: &str) -> Result<ActorConfig, ConfigError> {
    toml::from_str(text).map_err(|e| invalid("config", format!("does not parse: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_rules_name_the_field() {
        ActorConfig::default().validate().unwrap();
        let c = ActorConfig {
            actor_index: 3,
            actors: 2,
            ..Default::default()
        };
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("actor_index")
        );
        let c = ActorConfig {
            weight_sync: WeightSync::Seconds { every: -1.0 },
            ..Default::default()
        };
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("weight_sync")
        );
        let mut c = ActorConfig::default();
        c.env.grayscale = false;
        assert!(c.validate().unwrap_err().to_string().contains("grayscale"));
    }

    #[test]
    fn apex_epsilons_follow_the_paper() {
        let mut c = ActorConfig {
            actors: 8,
            epsilon_per_env: false,
            ..Default::default()
        };
        c.actor_index = 0;
        assert!((c.epsilon(0, 0) - 0.4).abs() < 1e-12);
        c.actor_index = 7;
        assert!((c.epsilon(0, 0) - 0.4f64.powf(8.0)).abs() < 1e-12);
        c.warmup_steps = 10;
        assert_eq!(c.epsilon(5, 0), 1.0);
        let c = ActorConfig {
            actors: 2,
            num_envs: 4,
            epsilon_per_env: true,
            ..Default::default()
        };
        assert!((c.epsilon(0, 0) - 0.4).abs() < 1e-12);
        let last = ActorConfig {
            actor_index: 1,
            ..c
        };
        assert!((last.epsilon(0, 3) - 0.4f64.powf(8.0)).abs() < 1e-12);
    }

    #[test]
    fn every_env_of_a_fleet_gets_its_own_epsilon_on_the_fleet_clock() {
        let c = ActorConfig {
            actors: 2,
            num_envs: 8,
            exploration: Exploration::AnnealedApeX {
                start: 1.0,
                steps: 1_000,
                base: 0.4,
                alpha: 7.0,
            },
            ..Default::default()
        };
        assert_eq!(c.epsilon(0, 0), 1.0);
        // 250 steps of each of 2 actors: half way on the fleet's clock.
        let half = c.epsilon(250, 0);
        assert!((half - 0.7).abs() < 1e-12, "{half}");
        let ends: Vec<f64> = (0..8).map(|e| c.epsilon(10_000, e)).collect();
        assert!((ends[0] - 0.4).abs() < 1e-12);
        assert!(ends.windows(2).all(|w| w[1] < w[0]), "{ends:?}");
        let other = ActorConfig {
            actor_index: 1,
            ..c.clone()
        };
        assert!(other.epsilon(10_000, 0) < ends[7]);
        let linear = ActorConfig {
            exploration: Exploration::Linear {
                start: 1.0,
                end: 0.0,
                steps: 1_000,
                warmup: 0,
            },
            ..c
        };
        assert!((linear.epsilon(250, 3) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn unknown_keys_are_rejected() {
        let e = ActorConfig::from_toml("num_env = 4\n").unwrap_err();
        assert!(e.to_string().contains("num_env"), "{e}");
        let c =
            ActorConfig::from_toml("num_envs = 4\nweight_sync = { kind = \"watch\" }\n").unwrap();
        assert_eq!(c.weight_sync, WeightSync::Watch);
    }

    #[test]
    fn backoff_doubles_to_the_cap() {
        let b = Backoff {
            initial_ms: 100,
            max_ms: 1000,
            max_attempts: None,
        };
        assert_eq!(b.delay(0), Duration::from_millis(100));
        assert_eq!(b.delay(2), Duration::from_millis(400));
        assert_eq!(b.delay(40), Duration::from_millis(1000));
    }

    #[test]
    fn named_actors_get_their_own_streams() {
        let mut a = ActorConfig {
            actor_index: 2,
            actors: 4,
            ..ActorConfig::default()
        };
        assert_eq!(a.stream_base(), 2);
        assert_eq!(a.actor_id(), "actor-2");
        a.name = Some("4f1c2ab9e0d3".into());
        let b = ActorConfig {
            name: Some("9a77c0d1e2f4".into()),
            ..a.clone()
        };
        // Same index, different containers: different streams.
        assert_ne!(a.stream_base(), b.stream_base());
        assert_eq!(a.stream_base(), a.clone().stream_base());
        assert!(a.stream_base() <= u64::from(u32::MAX));
        assert_eq!(a.actor_id(), "4f1c2ab9e0d3");
        a.name = Some(" ".into());
        assert!(a.validate().unwrap_err().to_string().contains("name"));
    }
}
