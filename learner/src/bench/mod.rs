//! `warpzone bench learner`: updates/s of the DDQN step on the Nature CNN with synthetic
//! batches, optionally side by side with the plain PyTorch loop in
//! `scripts/bench/learner_peer.py` on the same device, batch and thread count. [`ppo`]
//! does the same for one PPO epoch pass. Both run their peer through [`peer_rate`].

pub mod ppo;

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use tch::Device;

use crate::config::{ConfigError, LearnerConfig, resolve_device};
use crate::memory::SyntheticSource;
use crate::trainer::{HostBatch, TrainError, Trainer};

/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// The preset is unknown or invalid, or the device is unavailable.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Building the trainer or an update failed.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// The synthetic batch failed validation against the preset's model.
    #[error("synthetic batch refused: {0}")]
    Batch(#[from] crate::trainer::BatchError),
    /// The PPO update failed.
    #[error(transparent)]
    Ppo(#[from] crate::ppo::PpoError),
    /// The PyTorch peer did not start, failed, or printed no JSON line with its rate.
    #[error(
        "could not run the pytorch peer {script}: {problem}; run without --peer-python to skip it"
    )]
    Peer {
        /// The peer script that was run.
        script: PathBuf,
        /// What went wrong (with the peer's stderr when it exited with failure).
        problem: String,
    },
}

/// What `warpzone bench learner` measures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BenchOptions {
    /// `cpu`, `cuda`, `cuda:N` or `auto`.
    pub device: String,
    /// Transitions per update (0 counts as 1).
    pub batch: usize,
    /// Timed seconds (after warm-up), unless `updates` is set.
    pub seconds: f64,
    /// Run exactly this many timed updates instead of `seconds`.
    pub updates: Option<u64>,
    /// Untimed updates first (allocator, cudnn autotune).
    pub warmup: u64,
    /// libtorch intra-op threads (the peer gets the same); default: available cores.
    pub threads: Option<i32>,
    /// Learner preset whose algorithm is benchmarked (its model must be the Nature CNN
    /// for the peer comparison to mean anything).
    pub preset: String,
    /// Also run the PyTorch peer with this python (`None`: no peer).
    pub peer_python: Option<PathBuf>,
    /// The peer script (default: the workspace's scripts/bench/learner_peer.py).
    pub peer_script: Option<PathBuf>,
    /// Mixed precision on CUDA.
    pub amp: bool,
}

impl Default for BenchOptions {
    fn default() -> Self {
        Self {
            device: "cpu".into(),
            batch: 32,
            seconds: 10.0,
            updates: None,
            warmup: 5,
            threads: None,
            preset: "ddqn".into(),
            peer_python: None,
            peer_script: None,
            amp: false,
        }
    }
}

/// Result; serialises with `updates_per_s` first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchReport {
    /// Timed updates per second.
    pub updates_per_s: f64,
    /// Transitions trained on per second (`updates_per_s` times the batch size).
    pub samples_per_s: f64,
    /// Timed updates run (warm-up excluded).
    pub updates: u64,
    /// Wall-clock seconds the timed updates took.
    pub seconds: f64,
    /// Device it ran on, libtorch's name lower-cased (`cpu`, `cuda(0)`).
    pub device: String,
    /// Transitions per update.
    pub batch: usize,
    /// libtorch intra-op threads used.
    pub threads: i32,
    /// Learner preset benchmarked.
    pub preset: String,
    /// The PyTorch peer's updates/s measured in the same run, if it ran.
    pub peer_updates_per_s: Option<f64>,
    /// ours / peer.
    pub speedup: Option<f64>,
}

/// Workspace python with torch, if the set-up created one.
pub fn default_peer_python() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python");
    p.exists().then_some(p)
}

/// `scripts/bench/learner_peer.py` in the workspace this crate was built from.
pub fn default_peer_script() -> PathBuf {
    bench_script("learner_peer.py")
}

/// `scripts/bench/<name>` in the workspace this crate was built from.
pub fn bench_script(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../scripts/bench")
        .join(name)
}

fn threads_for(threads: Option<i32>) -> i32 {
    threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get() as i32))
}

fn sync(device: Device) {
    if let Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
}

/// Runs the benchmark (and the peer, if configured).
pub fn run(opts: &BenchOptions) -> Result<BenchReport, BenchError> {
    let threads = threads_for(opts.threads);
    tch::set_num_threads(threads);
    let device = resolve_device(&opts.device)?;
    let mut cfg = LearnerConfig::preset(&opts.preset)?;
    cfg.replay.batch_size = opts.batch.max(1);
    cfg.threads = Some(threads);
    cfg.amp = opts.amp;
    let mut trainer = Trainer::with_device(&cfg, device)?;
    let src = SyntheticSource::new(
        cfg.model.obs,
        cfg.model.num_actions,
        cfg.replay.batch_size,
        7,
    );
    // One batch resident on the device, as the peer does: this measures the update,
    // not the input pipeline.
    let hb = HostBatch::from_sampled(&src.batch(0), cfg.model.obs, cfg.model.num_actions, false)?;
    let db = hb.tensors.to_device(device, false);
    for _ in 0..opts.warmup {
        trainer.step(&db)?;
    }
    sync(device);
    let t0 = Instant::now();
    let mut n = 0u64;
    let mut last = None;
    loop {
        let done = match opts.updates {
            Some(u) => n >= u,
            None => t0.elapsed().as_secs_f64() >= opts.seconds,
        };
        if done {
            break;
        }
        last = Some(trainer.step(&db)?);
        n += 1;
    }
    if let Some(o) = last {
        // Reading the loss waits for the last update to finish.
        let _ = o.loss.double_value(&[]);
    }
    sync(device);
    let secs = t0.elapsed().as_secs_f64().max(1e-9);
    let ups = n as f64 / secs;
    let mut report = BenchReport {
        updates_per_s: ups,
        samples_per_s: ups * cfg.replay.batch_size as f64,
        updates: n,
        seconds: secs,
        device: format!("{device:?}").to_lowercase(),
        batch: cfg.replay.batch_size,
        threads,
        preset: opts.preset.clone(),
        peer_updates_per_s: None,
        speedup: None,
    };
    if let Some(py) = &opts.peer_python {
        let peer = run_peer(py, opts, threads, secs)?;
        report.peer_updates_per_s = Some(peer);
        report.speedup = Some(ups / peer);
    }
    Ok(report)
}

fn run_peer(
    python: &Path,
    opts: &BenchOptions,
    threads: i32,
    seconds: f64,
) -> Result<f64, BenchError> {
    let script = opts.peer_script.clone().unwrap_or_else(default_peer_script);
    let mut args: Vec<String> = [
        "--device",
        &opts.device,
        "--batch",
        &opts.batch.to_string(),
        "--threads",
        &threads.to_string(),
        "--seconds",
        &format!("{seconds:.3}"),
        "--warmup",
        &opts.warmup.to_string(),
        "--json",
    ]
    .map(String::from)
    .to_vec();
    if opts.amp {
        args.push("--amp".into());
    }
    peer_rate(python, &script, &args, "updates_per_s")
}

/// Runs a peer script and reads `key` from the last JSON line it prints.
pub fn peer_rate(
    python: &Path,
    script: &Path,
    args: &[String],
    key: &str,
) -> Result<f64, BenchError> {
    let err = |problem: String| BenchError::Peer {
        script: script.to_owned(),
        problem,
    };
    let out = std::process::Command::new(python)
        .arg(script)
        .args(args)
        .output()
        .map_err(|e| err(format!("{} did not start: {e}", python.display())))?;
    if !out.status.success() {
        return Err(err(format!(
            "exited with {}: {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .ok_or_else(|| err("printed no json line".into()))?;
    let v: serde_json::Value =
        serde_json::from_str(line).map_err(|e| err(format!("json line does not parse: {e}")))?;
    v.get(key)
        .and_then(|x| x.as_f64())
        .ok_or_else(|| err(format!("json has no {key}")))
}
