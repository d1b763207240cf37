//! `warpzone bench ppo`: learner samples/s of one PPO epoch pass on the Nature CNN
//! actor-critic (the `ppo` preset's model), on synthetic segments, optionally side by side
//! with the same update written in plain PyTorch (`scripts/bench/ppo_peer.py`) on the
//! same device and thread count.
//!
//! One pass is what [`PpoLearner::update`] does with one epoch: score every step with the
//! current network, lag-corrected advantages, then shuffled minibatches of the clipped
//! objective with gradient clipping and Adam. The peer does the same work in the same
//! order, so the ratio compares the two implementations, not two algorithms.

use std::path::PathBuf;
use std::time::Instant;

use serde::{Deserialize, Serialize};
use warpzone_common::rng::Rng;

use super::{BenchError, bench_script, peer_rate, sync, threads_for};
use crate::config::{LearnerConfig, PpoConfig, resolve_device};
use crate::ppo::{PpoLearner, Segment};

/// Steps per synthetic segment (the `ppo` preset's `segment_len`).
const SEGMENT_LEN: usize = 128;

/// What `warpzone bench ppo` measures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoBenchOptions {
    /// `cpu`, `cuda`, `cuda:N` or `auto`.
    pub device: String,
    /// Steps per pass, in segments of 128 (rounded up); the `ppo` preset's 8 envs x 128.
    pub steps: usize,
    /// Steps per minibatch.
    pub minibatch: usize,
    /// Timed seconds (after warm-up); at least one pass runs.
    pub seconds: f64,
    /// Untimed passes first.
    pub warmup: u64,
    /// libtorch intra-op threads (the peer gets the same); default: available cores.
    pub threads: Option<i32>,
    /// Also run the PyTorch peer with this python (`None`: no peer).
    pub peer_python: Option<PathBuf>,
    /// The peer script (default: the workspace's scripts/bench/ppo_peer.py).
    pub peer_script: Option<PathBuf>,
}

impl Default for PpoBenchOptions {
    fn default() -> Self {
        Self {
            device: "cpu".into(),
            steps: 1024,
            minibatch: 256,
            seconds: 10.0,
            warmup: 1,
            threads: None,
            peer_python: None,
            peer_script: None,
        }
    }
}

/// Result; serialises with `samples_per_s` first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PpoBenchReport {
    /// Steps learned from per second (passes x steps / seconds).
    pub samples_per_s: f64,
    /// Timed passes run (warm-up excluded).
    pub passes: u64,
    /// Wall-clock seconds the timed passes took.
    pub seconds: f64,
    /// Device it ran on, libtorch's name lower-cased.
    pub device: String,
    /// Steps per pass.
    pub steps: usize,
    /// Steps per minibatch.
    pub minibatch: usize,
    /// libtorch intra-op threads used.
    pub threads: i32,
    /// The PyTorch peer's samples/s measured in the same run, if it ran.
    pub peer_samples_per_s: Option<f64>,
    /// ours / peer.
    pub speedup: Option<f64>,
}

/// Segments of random frames and actions, acted (as far as the learner can tell) by the
/// uniform policy at version 0.
fn synthetic_segments(cfg: &LearnerConfig, steps: usize) -> Vec<Segment> {
    let obs_len = cfg.model.obs.len();
    let n_actions = cfg.model.num_actions;
    let mut rng = Rng::new(7);
    let uniform = -(n_actions as f32).ln();
    (0..steps.div_ceil(SEGMENT_LEN).max(1))
        .map(|_| {
            let mut s = Segment::empty(0);
            s.obs = (0..(SEGMENT_LEN + 1) * obs_len)
                .map(|_| rng.next_u64() as u8)
                .collect();
            for t in 0..SEGMENT_LEN {
                s.actions.push(rng.below(n_actions) as u32);
                s.log_probs.push(uniform);
                s.rewards.push(rng.next_f64() as f32 * 2.0 - 1.0);
                let end = t % 97 == 96;
                s.terminated.push(end);
                s.truncated.push(false);
                s.truncation_values.push(0.0);
            }
            s
        })
        .collect()
}

/// Runs the benchmark (and the peer, if configured).
pub fn run(opts: &PpoBenchOptions) -> Result<PpoBenchReport, BenchError> {
    let threads = threads_for(opts.threads);
    tch::set_num_threads(threads);
    let device = resolve_device(&opts.device)?;
    let cfg = LearnerConfig::preset("ppo")?;
    let ppo = PpoConfig {
        segment_len: SEGMENT_LEN,
        epochs: 1,
        minibatch_size: opts.minibatch.max(1),
        ..cfg.ppo.clone()
    };
    let mut learner = PpoLearner::new(&cfg.model, ppo, &cfg.optimizer, 1, device)?;
    let segments = synthetic_segments(&cfg, opts.steps);
    let steps = segments.len() * SEGMENT_LEN;
    for _ in 0..opts.warmup {
        learner.update(&segments, 0)?;
    }
    sync(device);
    let t0 = Instant::now();
    let mut passes = 0u64;
    while passes == 0 || t0.elapsed().as_secs_f64() < opts.seconds {
        // Each pass ends by reading its losses on the host, so it has finished.
        learner.update(&segments, 0)?;
        passes += 1;
    }
    sync(device);
    let secs = t0.elapsed().as_secs_f64().max(1e-9);
    let rate = (passes * steps as u64) as f64 / secs;
    let mut report = PpoBenchReport {
        samples_per_s: rate,
        passes,
        seconds: secs,
        device: format!("{device:?}").to_lowercase(),
        steps,
        minibatch: opts.minibatch.max(1),
        threads,
        peer_samples_per_s: None,
        speedup: None,
    };
    if let Some(py) = &opts.peer_python {
        let script = opts
            .peer_script
            .clone()
            .unwrap_or_else(|| bench_script("ppo_peer.py"));
        let args: Vec<String> = [
            "--device",
            &opts.device,
            "--steps",
            &steps.to_string(),
            "--minibatch",
            &report.minibatch.to_string(),
            "--threads",
            &threads.to_string(),
            "--seconds",
            &format!("{secs:.3}"),
            "--warmup",
            &opts.warmup.to_string(),
            "--json",
        ]
        .map(String::from)
        .to_vec();
        let peer = peer_rate(py, &script, &args, "samples_per_s")?;
        report.peer_samples_per_s = Some(peer);
        report.speedup = Some(rate / peer);
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn synthetic_segments_fit_the_ppo_model() {
        let cfg = LearnerConfig::preset("ppo").unwrap();
        let segs = synthetic_segments(&cfg, 200);
        assert_eq!(segs.len(), 2);
        for s in &segs {
            s.validate(cfg.model.obs.len(), cfg.model.num_actions)
                .unwrap();
            assert_eq!(s.len(), SEGMENT_LEN);
        }
    }
}
