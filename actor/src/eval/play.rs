//! Playing episodes with a fixed policy (or uniformly at random) on the configured
//! stages, and replaying a recorded episode for its screens.

use std::path::Path;

use serde::{Deserialize, Serialize};
use tch::Device;
use warpzone_common::rng::Rng;
use warpzone_emu::Rom;
use warpzone_env::config::ObsKind;
use warpzone_env::{MarioEnv, Stage};
use warpzone_policy::model::{self, ModelConfig};
use warpzone_policy::{Policy, explore, max_row, policy_from_bytes};

use super::EvalError;
use super::config::EvalConfig;

/// One evaluated episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    /// `W-S`, or `full-game`.
    pub stage: String,
    /// Sum of the agent's (configured) rewards; `return` in JSON.
    #[serde(rename = "return")]
    pub ret: f64,
    /// Length in agent steps.
    pub steps: u64,
    /// x position at the end, in level pixels.
    pub final_x: u32,
    /// Furthest x position reached, in level pixels.
    pub max_x: u32,
    /// The flag (or axe) was reached.
    pub flag: bool,
    /// NES frames emulated, hidden frames included.
    pub frames: u64,
    /// Final x position per NES frame.
    pub speed: f64,
    /// Actions taken, by index in the env's action set (not serialized; replayed for GIFs).
    #[serde(skip)]
    pub actions: Vec<u8>,
    /// The stage played (`None`: the full game; not serialized).
    #[serde(skip)]
    pub stage_value: Option<Stage>,
}

/// Loads a policy from exported weights or a learner checkpoint (its online network).
pub fn load_checkpoint(path: &Path) -> Result<(Vec<u8>, ModelConfig, u64), EvalError> {
    let bytes = std::fs::read(path).map_err(|source| EvalError::Read {
        path: path.to_owned(),
        source,
    })?;
    model::online_weights_from_checkpoint(&bytes).map_err(|e| EvalError::BadCheckpoint {
        path: path.to_owned(),
        problem: e.to_string(),
    })
}

/// A NEAT genome file's bytes and genome id, checked against the env it will play; `None`
/// when `path` holds something else (weights, a checkpoint).
pub fn load_genome(cfg: &EvalConfig, path: &Path) -> Result<Option<(Vec<u8>, u64)>, EvalError> {
    let bytes = std::fs::read(path).map_err(|source| EvalError::Read {
        path: path.to_owned(),
        source,
    })?;
    if !warpzone_policy::neat::is_genome_file(&bytes) {
        return Ok(None);
    }
    let bad = |problem: String| EvalError::BadCheckpoint {
        path: path.to_owned(),
        problem,
    };
    let file = warpzone_policy::GenomeFile::from_json(&bytes).map_err(|e| bad(e.to_string()))?;
    let (h, w) = cfg.env.frame_hw();
    let actions = cfg.env.actions.build()?.len();
    let obs = file.obs;
    if (obs.stack, obs.height, obs.width) != (cfg.env.stack, h, w) || file.num_actions != actions {
        return Err(bad(format!(
            "the genome reads {}x{}x{} observations and picks one of {} actions, the env gives {}x{h}x{w} and {actions}: evaluate it with the config of the run that evolved it (warpzone eval --run RUN_DIR)",
            obs.stack, obs.height, obs.width, file.num_actions, cfg.env.stack
        )));
    }
    Ok(Some((bytes, file.genome_id)))
}

struct Slot {
    env: MarioEnv,
    stage: Option<Stage>,
    episode: usize,
    actions: Vec<u8>,
}

/// Plays `cfg.episodes` episodes; `weights` None plays uniformly at random. Blocking.
pub fn play(
    cfg: &EvalConfig,
    rom: &Rom,
    weights: Option<&[u8]>,
    expected: Option<&ModelConfig>,
    random: bool,
    seed: u64,
) -> Result<(Vec<EpisodeResult>, Vec<u64>), EvalError> {
    tch::set_num_threads(cfg.torch_threads);
    // The evaluator acts through the `Policy` seam, so any network kind plays the same way.
    // A PPO actor-critic is chosen by the model config its weights carry, a NEAT genome by
    // its file.
    let policy: Option<Box<dyn Policy>> = match weights {
        Some(w) if !random => Some(policy_from_bytes(w, expected, Device::Cpu)?),
        _ => None,
    };
    let stages = cfg.stage_list();
    let m = cfg.episodes;
    let k = cfg.num_envs.min(m);
    let mut rng = Rng::new(seed ^ 0xE7A1);
    let mut slots: Vec<Slot> = Vec::with_capacity(k);
    for e in 0..k {
        let st = stages[e % stages.len()];
        let mut c = cfg.env_for(st);
        c.seed = cfg.env.seed.wrapping_add(e as u64);
        slots.push(Slot {
            env: MarioEnv::new(rom, c)?,
            stage: st,
            episode: e,
            actions: Vec::new(),
        });
    }
    let num_actions = slots[0].env.actions().len();
    let mut hist = vec![0u64; num_actions];
    let mut results: Vec<Option<EpisodeResult>> = vec![None; m];
    let mut next = k;
    let mut active: Vec<usize> = (0..k).collect();
    let mut obs = Vec::new();
    while !active.is_empty() {
        let q = match &policy {
            Some(p) => {
                obs.clear();
                for &s in &active {
                    obs.extend_from_slice(slots[s].env.obs());
                }
                p.scores(&obs, active.len(), false)?
            }
            None => Vec::new(),
        };
        let mut still = Vec::with_capacity(active.len());
        for (j, &s) in active.iter().enumerate() {
            let a = if policy.is_none() {
                rng.below(num_actions)
            } else {
                explore(&mut rng, cfg.epsilon, num_actions)
                    .unwrap_or_else(|| max_row(&q[j * num_actions..(j + 1) * num_actions]).0)
            };
            hist[a] += 1;
            let slot = &mut slots[s];
            slot.actions.push(a as u8);
            let step = slot.env.step(a)?;
            if let Some(ep) = step.episode {
                let frames = ep.frames.max(1);
                results[slot.episode] = Some(EpisodeResult {
                    stage: slot
                        .stage
                        .map_or_else(|| "full-game".to_owned(), |s| s.to_string()),
                    ret: f64::from(ep.ret),
                    steps: u64::from(ep.length),
                    final_x: step.info.x_pos,
                    max_x: ep.max_x,
                    flag: ep.flag,
                    frames: ep.frames,
                    speed: f64::from(step.info.x_pos) / frames as f64,
                    actions: std::mem::take(&mut slot.actions),
                    stage_value: slot.stage,
                });
                if next < m {
                    let st = stages[next % stages.len()];
                    if st != slot.stage {
                        slot.env = MarioEnv::new(rom, cfg.env_for(st))?;
                        slot.stage = st;
                    } else {
                        slot.env.reset()?;
                    }
                    slot.episode = next;
                    next += 1;
                    still.push(s);
                }
            } else {
                still.push(s);
            }
        }
        active = still;
    }
    Ok((results.into_iter().flatten().collect(), hist))
}

/// Replays an episode's actions in a pixel env and returns its 256x240 screens.
pub(super) fn replay_screens(
    cfg: &EvalConfig,
    rom: &Rom,
    ep: &EpisodeResult,
) -> Result<(Vec<Vec<u8>>, u32), EvalError> {
    let mut c = cfg.env_for(ep.stage_value);
    // Tiles envs draw no pixels; the dynamics do not depend on the observation.
    c.observation = ObsKind::Pixels;
    c.grayscale = true;
    c.width = 84;
    c.height = 84;
    let mut env = MarioEnv::new(rom, c)?;
    let every = ep.actions.len().div_ceil(cfg.gif_max_frames.max(1)).max(1);
    let mut frames = vec![env.screen().to_vec()];
    for (i, &a) in ep.actions.iter().enumerate() {
        let s = env.step(a as usize)?;
        if (i + 1) % every == 0 || s.done() {
            frames.push(env.screen().to_vec());
        }
        if s.done() {
            break;
        }
    }
    Ok((frames, every as u32))
}
