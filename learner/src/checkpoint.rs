//! Checkpoints: one safetensors file holding online and target networks, Adam moments
//! and, in its metadata, counters, the RNG description, the full config and a CRC of the
//! tensors. Written atomically (temp file, fsync, rename, fsync dir); the last K are kept
//! plus the best by evaluation return. Resuming tries the newest first and falls back to
//! older ones when a file is damaged.

use std::collections::HashMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use warpzone_common::time::unix_ms;

use serde::{Deserialize, Serialize};

use crate::config::LearnerConfig;
use crate::trainer::{TrainError, Trainer};
use warpzone_policy::model::{HostTensor, ModelError, encode_safetensors};

/// Why writing, listing, reading or restoring a checkpoint failed.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// Reading, writing, renaming or listing a file or directory failed.
    #[error("checkpoint i/o failed on {path}: {source}")]
    Io {
        /// The file or directory involved.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The bytes are not a safetensors file with parseable checkpoint metadata, or the
    /// metadata does not serialise.
    #[error("{path} is not a warpzone checkpoint: {problem}")]
    Format {
        /// The checkpoint file (empty when encoding).
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// The file's tensors do not match their checksum, or do not fit the network: the file
    /// is damaged (resuming falls back to an older checkpoint).
    #[error("checkpoint {path} is damaged: {problem}")]
    Damaged {
        /// The checkpoint file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// The checkpoint's model config differs from the trainer's.
    #[error(
        "checkpoint {path} was written for a different model: {problem}; resume with the config it was written with or start a fresh run directory"
    )]
    Mismatch {
        /// The checkpoint file.
        path: PathBuf,
        /// Both model configs, as JSON.
        problem: String,
    },
    /// Encoding the tensors or the weights file failed.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// Capturing the trainer's state, or loading it back, failed.
    #[error(transparent)]
    Train(#[from] TrainError),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_owned(),
        source,
    }
}

// The key of [`CheckpointMeta`]'s JSON is defined with the reader of a checkpoint's online
// network, which evaluators use without depending on the learner.
pub use warpzone_policy::model::META_CHECKPOINT;

/// How the learner's randomness is derived; recorded so a reader knows the RNG state is
/// (seed, updates) and nothing else.
pub const RNG_SCHEME: &str =
    "noise of update k drawn from splitmix64(mix(seed, k)); no other learner randomness";

/// Metadata key of the CRC-32C over the tensors (names and bytes, in name order), in hex.
/// Checkpoints written before it existed have none and are read unchecked.
pub const META_CRC: &str = "warpzone.tensors_crc32c";

const CASTAGNOLI: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);

/// The CRC [`META_CRC`] holds, over `(name, dtype and shape, bytes)` in name order.
fn tensors_crc(mut tensors: Vec<(String, String, &[u8])>) -> String {
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    let mut d = CASTAGNOLI.digest();
    for (name, layout, data) in tensors {
        d.update(name.as_bytes());
        d.update(layout.as_bytes());
        d.update(data);
    }
    format!("{:08x}", d.finalize())
}

/// How a PPO learner's randomness is derived: one splitmix64 stream, seeded from the run
/// seed, orders the minibatches; its state is [`PpoState::rng_state`].
pub const PPO_RNG_SCHEME: &str =
    "minibatch order drawn from one splitmix64 stream; its state is ppo.rng_state";

/// What a PPO checkpoint restores beyond the network and Adam.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PpoState {
    /// The minibatch shuffler's state, so a resumed run draws the same orders.
    pub rng_state: u64,
    /// Segments dropped as stale so far.
    pub stale_segments: u64,
}

/// Counters and settings a checkpoint restores.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointMeta {
    /// Gradient updates done when the checkpoint was captured.
    pub updates: u64,
    /// Optimizer steps taken (Adam's bias-correction count).
    pub adam_steps: u64,
    /// Last published weights version.
    pub weights_version: u64,
    /// Transitions sampled so far.
    pub samples: u64,
    /// Agent steps of the training episodes actors had reported (the x axis of the
    /// learner's TensorBoard scalars, continued on resume); 0 in older checkpoints.
    #[serde(default)]
    pub agent_steps: u64,
    /// The run seed (`config.seed`).
    pub seed: u64,
    /// How the learner's randomness is derived ([`RNG_SCHEME`] when written).
    pub rng: String,
    /// Mean evaluation return when this checkpoint was written, if known.
    pub eval_return: Option<f64>,
    /// When the state was captured, in milliseconds since the Unix epoch.
    pub created_unix_ms: i64,
    /// The full learner config of the run.
    pub config: LearnerConfig,
    /// PPO's own state; absent in the DQN family's checkpoints.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ppo: Option<PpoState>,
}

/// Tensors plus metadata: what the training thread hands the checkpoint writer.
#[derive(Debug, Clone)]
pub struct CheckpointData {
    /// Online (`online.`), target (`target.`) and Adam moment (`adam.m.`, `adam.v.`)
    /// tensors, on the host.
    pub tensors: Vec<HostTensor>,
    /// Counters and config stored in the file's metadata.
    pub meta: CheckpointMeta,
}

impl CheckpointData {
    /// Copies the trainer's state to the host (on the training thread).
    pub fn capture(
        trainer: &Trainer,
        weights_version: u64,
        samples: u64,
        eval_return: Option<f64>,
    ) -> Result<Self, CheckpointError> {
        let meta = CheckpointMeta {
            updates: trainer.updates(),
            adam_steps: trainer.adam_steps(),
            weights_version,
            samples,
            agent_steps: 0,
            seed: trainer.config().seed,
            rng: RNG_SCHEME.to_owned(),
            eval_return,
            created_unix_ms: unix_ms(),
            config: trainer.config().clone(),
            ppo: None,
        };
        Ok(Self {
            tensors: trainer.checkpoint_tensors()?,
            meta,
        })
    }

    /// Serialises to safetensors bytes, the metadata as JSON under [`META_CHECKPOINT`].
    pub fn encode(&self) -> Result<Vec<u8>, CheckpointError> {
        let mut m = HashMap::new();
        let json = serde_json::to_string(&self.meta).map_err(|e| CheckpointError::Format {
            path: PathBuf::new(),
            problem: format!("metadata does not serialise: {e}"),
        })?;
        m.insert(META_CHECKPOINT.to_owned(), json);
        m.insert("format".to_owned(), "pt".to_owned());
        let crc = tensors_crc(
            self.tensors
                .iter()
                .map(|t| {
                    (
                        t.name.clone(),
                        format!("F32{:?}", t.shape),
                        t.data.as_slice(),
                    )
                })
                .collect(),
        );
        m.insert(META_CRC.to_owned(), crc);
        Ok(encode_safetensors(&self.tensors, m)?)
    }
}

/// Reads a checkpoint's metadata.
pub fn read_meta(bytes: &[u8], path: &Path) -> Result<CheckpointMeta, CheckpointError> {
    let fmt = |problem: String| CheckpointError::Format {
        path: path.to_owned(),
        problem,
    };
    let (_, md) = safetensors::SafeTensors::read_metadata(bytes).map_err(|e| fmt(e.to_string()))?;
    let json = md
        .metadata()
        .as_ref()
        .and_then(|m| m.get(META_CHECKPOINT))
        .ok_or_else(|| fmt(format!("no {META_CHECKPOINT} metadata")))?;
    serde_json::from_str(json).map_err(|e| fmt(format!("metadata does not parse: {e}")))
}

/// Reads a checkpoint's metadata and tensors, refusing one written for a model other than
/// `model`.
pub fn open_checked<'a>(
    bytes: &'a [u8],
    path: &Path,
    model: &warpzone_policy::ModelConfig,
) -> Result<(CheckpointMeta, safetensors::SafeTensors<'a>), CheckpointError> {
    let meta = read_meta(bytes, path)?;
    if &meta.config.model != model {
        return Err(CheckpointError::Mismatch {
            path: path.to_owned(),
            problem: format!(
                "checkpoint model {} vs configured {}",
                meta.config.model.to_json(),
                model.to_json()
            ),
        });
    }
    let st = safetensors::SafeTensors::deserialize(bytes).map_err(|e| CheckpointError::Format {
        path: path.to_owned(),
        problem: e.to_string(),
    })?;
    verify_crc(bytes, &st, path)?;
    Ok((meta, st))
}

/// Checks the tensors against the CRC in the metadata, when there is one.
fn verify_crc(
    bytes: &[u8],
    st: &safetensors::SafeTensors<'_>,
    path: &Path,
) -> Result<(), CheckpointError> {
    let (_, md) =
        safetensors::SafeTensors::read_metadata(bytes).map_err(|e| CheckpointError::Format {
            path: path.to_owned(),
            problem: e.to_string(),
        })?;
    let Some(want) = md.metadata().as_ref().and_then(|m| m.get(META_CRC)) else {
        return Ok(());
    };
    let got = tensors_crc(
        st.tensors()
            .into_iter()
            .map(|(name, v)| {
                let layout = format!("{:?}{:?}", v.dtype(), v.shape());
                (name, layout, v.data())
            })
            .collect(),
    );
    if &got != want {
        return Err(CheckpointError::Damaged {
            path: path.to_owned(),
            problem: format!("its tensors' crc32c is {got}, the file says {want}"),
        });
    }
    Ok(())
}

/// Restores `trainer` from checkpoint bytes; the model config must match exactly.
pub fn restore(
    trainer: &mut Trainer,
    bytes: &[u8],
    path: &Path,
) -> Result<CheckpointMeta, CheckpointError> {
    let (meta, st) = open_checked(bytes, path, &trainer.config().model)?;
    trainer.restore(&st, meta.updates, meta.adam_steps)?;
    Ok(meta)
}

/// Writes `bytes` to `path` so a crash leaves either the old file or the new one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let dir = path.parent().unwrap_or(Path::new("."));
    fs::create_dir_all(dir).map_err(io(dir))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    {
        let mut f = fs::File::create(&tmp).map_err(io(&tmp))?;
        f.write_all(bytes).map_err(io(&tmp))?;
        f.sync_all().map_err(io(&tmp))?;
    }
    fs::rename(&tmp, path).map_err(io(path))?;
    // Persist the rename itself.
    if let Ok(d) = fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// A directory of checkpoints `ckpt-<updates>.safetensors` plus `best.safetensors`.
#[derive(Debug, Clone)]
pub struct CheckpointDir {
    dir: PathBuf,
    keep_last: usize,
}

impl CheckpointDir {
    /// The directory `dir`, keeping the newest `keep_last` periodic checkpoints (at
    /// least 1); touches no files.
    pub fn new(dir: impl Into<PathBuf>, keep_last: usize) -> Self {
        Self {
            dir: dir.into(),
            keep_last: keep_last.max(1),
        }
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.dir
    }

    /// Periodic checkpoints, oldest first.
    pub fn list(&self) -> Result<Vec<(u64, PathBuf)>, CheckpointError> {
        let rd = match fs::read_dir(&self.dir) {
            Ok(rd) => rd,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => {
                return Err(CheckpointError::Io {
                    path: self.dir.clone(),
                    source: e,
                });
            }
        };
        let mut out: Vec<(u64, PathBuf)> = rd
            .filter_map(|e| e.ok())
            .filter_map(|e| {
                let name = e.file_name().to_string_lossy().into_owned();
                let n = name
                    .strip_prefix("ckpt-")?
                    .strip_suffix(".safetensors")?
                    .parse()
                    .ok()?;
                Some((n, e.path()))
            })
            .collect();
        out.sort();
        Ok(out)
    }

    /// The periodic checkpoint with the most updates, if any.
    pub fn latest(&self) -> Result<Option<PathBuf>, CheckpointError> {
        Ok(self.list()?.pop().map(|(_, p)| p))
    }

    /// Where `best.safetensors` lives (whether or not it exists).
    pub fn best_path(&self) -> PathBuf {
        self.dir.join("best.safetensors")
    }

    /// The evaluation return `best.safetensors` was written with, if it exists and says.
    pub fn best_eval_return(&self) -> Option<f64> {
        let path = self.best_path();
        let bytes = fs::read(&path).ok()?;
        read_meta(&bytes, &path).ok()?.eval_return
    }

    /// Writes a periodic checkpoint and deletes all but the newest `keep_last`.
    pub fn save(&self, data: &CheckpointData) -> Result<PathBuf, CheckpointError> {
        let _span = tracing::info_span!("checkpoint", updates = data.meta.updates).entered();
        let path = self
            .dir
            .join(format!("ckpt-{:012}.safetensors", data.meta.updates));
        write_atomic(&path, &data.encode()?)?;
        let all = self.list()?;
        if all.len() > self.keep_last {
            for (_, old) in &all[..all.len() - self.keep_last] {
                let _ = fs::remove_file(old);
            }
        }
        tracing::info!(path = %path.display(), "checkpoint written");
        Ok(path)
    }

    /// Replaces `best.safetensors`.
    pub fn save_best(&self, data: &CheckpointData) -> Result<PathBuf, CheckpointError> {
        let path = self.best_path();
        write_atomic(&path, &data.encode()?)?;
        Ok(path)
    }

    /// Restores with `load` from the newest periodic checkpoint that loads, newest first:
    /// a file that is unreadable, not a checkpoint or damaged is skipped with a warning
    /// (the crash it may come from is what checkpoints are for). A checkpoint for another
    /// model is an error at once: the config, not the file, is wrong. `None` when there is
    /// no checkpoint; the newest file's error when none loads.
    pub fn resume_with<T>(
        &self,
        mut load: impl FnMut(&Path, &[u8]) -> Result<T, CheckpointError>,
    ) -> Result<Option<T>, CheckpointError> {
        let mut first_error = None;
        for (_, path) in self.list()?.into_iter().rev() {
            let tried = fs::read(&path)
                .map_err(io(&path))
                .and_then(|bytes| load(&path, &bytes));
            match tried {
                Ok(t) => return Ok(Some(t)),
                Err(e @ CheckpointError::Mismatch { .. }) => return Err(e),
                Err(e) => {
                    tracing::warn!(path = %path.display(), error = %e, "cannot resume from this checkpoint; trying the one before");
                    first_error.get_or_insert(e);
                }
            }
        }
        match first_error {
            None => Ok(None),
            Some(e) => Err(e),
        }
    }

    /// Loads the newest periodic checkpoint that loads into `trainer`, if any.
    pub fn resume(&self, trainer: &mut Trainer) -> Result<Option<CheckpointMeta>, CheckpointError> {
        let Some((path, meta)) =
            self.resume_with(|path, bytes| Ok((path.to_owned(), restore(trainer, bytes, path)?)))?
        else {
            return Ok(None);
        };
        tracing::info!(path = %path.display(), updates = meta.updates, "resumed");
        Ok(Some(meta))
    }
}

/// When to checkpoint: every `every_updates`, every `every_seconds`, and as the best one
/// whenever the mean evaluation return beats the best so far. Both training loops (the
/// DQN family's and PPO's) ask it after each update.
#[derive(Debug)]
pub struct CheckpointSchedule {
    last: std::time::Instant,
    best_eval: f64,
    seen_evals: u64,
}

/// What [`CheckpointSchedule::due`] asks for after an update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Due {
    /// A periodic checkpoint.
    pub periodic: bool,
    /// A new `best.safetensors`, with this evaluation return.
    pub best: Option<f64>,
}

impl CheckpointSchedule {
    /// A schedule starting now. On a resume, the best evaluation return so far is the one
    /// `dir`'s `best.safetensors` records, so a worse score after the restart does not
    /// replace it.
    pub fn new(dir: Option<&CheckpointDir>, resumed: bool) -> Self {
        let best_eval = dir
            .filter(|_| resumed)
            .and_then(|d| d.best_eval_return())
            .unwrap_or(f64::NEG_INFINITY);
        Self {
            last: std::time::Instant::now(),
            best_eval,
            seen_evals: 0,
        }
    }

    /// What to write after update number `updates`, given the evaluations so far; a
    /// periodic checkpoint restarts the timer and a best one raises the bar.
    pub fn due(
        &mut self,
        ck: &crate::config::CheckpointConfig,
        updates: u64,
        eval: &warpzone_policy::weights::EvalSummary,
    ) -> Due {
        let by_updates = ck
            .every_updates
            .is_some_and(|e| e > 0 && updates.is_multiple_of(e));
        let by_time = ck
            .every_seconds
            .is_some_and(|s| self.last.elapsed().as_secs() >= s);
        let improved = ck.keep_best && eval.count > self.seen_evals && eval.mean > self.best_eval;
        if improved {
            self.best_eval = eval.mean;
            self.seen_evals = eval.count;
        }
        if by_updates || by_time {
            self.last = std::time::Instant::now();
        }
        Due {
            periodic: by_updates || by_time,
            best: improved.then_some(eval.mean),
        }
    }

    /// Restarts the timer (after a checkpoint written outside the schedule).
    pub fn wrote(&mut self) {
        self.last = std::time::Instant::now();
    }
}

/// Writes the online network as a standalone weights file (PyTorch-loadable safetensors
/// with the model config in its metadata).
pub fn export_weights(trainer: &Trainer, version: u64, path: &Path) -> Result<(), CheckpointError> {
    let tensors = trainer.export_online()?;
    let bytes = warpzone_policy::model::encode_weights(&tensors, &trainer.config().model, version)?;
    write_atomic(path, &bytes)
}
