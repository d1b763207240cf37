//! The small tiles setup that the actor's tests play: 1-1 with the right-only actions, short
//! episodes, and an MLP over the stacked 13x16 grid. Included with `#[path]`.

use warpzone_common::batch::ObsShape;
use warpzone_env::EnvConfig;
use warpzone_env::config::{ActionSpec, ObsKind};
use warpzone_policy::model::ModelConfig;

/// Tiles observations, right-only actions, episodes cut at `max_episode_steps` so episode
/// ends show up quickly.
pub fn tiles_env(max_episode_steps: u32) -> EnvConfig {
    EnvConfig {
        observation: ObsKind::Tiles,
        actions: ActionSpec::Named("right-only".into()),
        max_episode_steps,
        ..EnvConfig::default()
    }
}

/// An MLP with one hidden layer of `hidden` units over four stacked tiles grids.
pub fn tiles_mlp(actions: usize, hidden: usize) -> ModelConfig {
    ModelConfig::mlp(
        ObsShape {
            stack: 4,
            height: 13,
            width: 16,
        },
        actions,
        vec![hidden],
        1.0 / 255.0,
    )
}
