//! The training step: one thread owns the online and target networks and the optimizer
//! and turns device batches into updates. No I/O here; the pipeline feeds it.

use tch::{Device, Kind, Tensor, nn};
use warpzone_common::batch::{ObsShape, SampledBatch};

use crate::config::{ConfigError, LearnerConfig, TargetSync, resolve_device};
use crate::optim::{Adam, OptimError, hard_sync, polyak_sync};
use crate::targets::{
    LossOut, c51_loss, c51_project, double_q_target, epsilon_greedy_target, greedy_target, td_loss,
};
use warpzone_policy::model::{HostTensor, ModelError, QNetwork, snapshot};

/// Why building, stepping, exporting or restoring a [`Trainer`] failed.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The config is invalid or its device cannot be used on this machine.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Building the networks, snapshotting their weights or loading a checkpoint's
    /// network tensors failed.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The optimizer failed: a libtorch error, or a checkpoint without its moments.
    #[error(transparent)]
    Optim(#[from] OptimError),
    /// A libtorch operation of the training step failed.
    #[error("libtorch failed in the training step: {0}")]
    Torch(#[from] tch::TchError),
    /// A checkpoint lacks the named tensor (it was written for a different network).
    /// Not produced at present: [`Trainer::restore`] reports missing network tensors as
    /// [`TrainError::Model`] and missing moments as [`TrainError::Optim`].
    #[error("checkpoint lacks tensor {0:?}: it was written for a different network")]
    MissingTensor(String),
}

/// Why a sampled batch was refused (it came over the network: never trusted).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum BatchError {
    /// The batch holds no transitions.
    #[error("batch is empty: the replay server sent no transitions")]
    Empty,
    /// The batch carries no observation shape.
    #[error("batch has no observation shape: the replay server must send one")]
    NoShape,
    /// The batch's observation shape differs from the model's.
    #[error(
        "batch observations are {got:?}, the model needs {expected:?}: start replay and learner with the same observation config"
    )]
    ShapeMismatch {
        /// Observation shape the model takes.
        expected: ObsShape,
        /// Observation shape the batch carries.
        got: ObsShape,
    },
    /// A field's length does not match the number of transitions (times the
    /// observation size for `obs` and `next_obs`).
    #[error("batch field {field} has {got} entries, expected {expected}")]
    Length {
        /// Name of the offending field.
        field: &'static str,
        /// Entries it should hold.
        expected: usize,
        /// Entries it holds.
        got: usize,
    },
    /// An action index is not below the model's action count.
    #[error(
        "batch action {action} is out of range for {num_actions} actions: the actors and learner disagree on the action set"
    )]
    Action {
        /// The first out-of-range action index found.
        action: u32,
        /// Actions the model has.
        num_actions: usize,
    },
    /// `returns`, `discounts` or `weights` holds a NaN or an infinity.
    #[error("batch field {field} holds a non-finite value")]
    NonFinite {
        /// Name of the offending field.
        field: &'static str,
    },
    /// libtorch failed to build or pin the observation tensors (its message).
    #[error("libtorch failed building the batch: {0}")]
    Torch(String),
}

/// A batch as tensors (on the host, possibly pinned, or on the device).
#[derive(Debug)]
pub struct TensorBatch {
    /// uint8 `[B, stack, height, width]`.
    pub obs: Tensor,
    /// Bootstrap observations, n steps after `obs`; same layout as `obs`.
    pub next_obs: Tensor,
    /// int64 `[B]`.
    pub actions: Tensor,
    /// float32 `[B]`.
    pub returns: Tensor,
    /// float32 `[B]`: gamma^k for bootstrapping from `next_obs`, 0 where the episode
    /// terminated.
    pub discounts: Tensor,
    /// float32 `[B]` importance-sampling weights (all 1 when replay sent none).
    pub weights: Tensor,
}

impl TensorBatch {
    /// Copies to `device`; `non_blocking` overlaps the copy when the source is pinned.
    pub fn to_device(&self, device: Device, non_blocking: bool) -> TensorBatch {
        let mv = |t: &Tensor| t.to_device_(device, t.kind(), non_blocking, false);
        TensorBatch {
            obs: mv(&self.obs),
            next_obs: mv(&self.next_obs),
            actions: mv(&self.actions),
            returns: mv(&self.returns),
            discounts: mv(&self.discounts),
            weights: mv(&self.weights),
        }
    }

    /// Number of transitions (B).
    pub fn len(&self) -> usize {
        self.actions.size().first().copied().unwrap_or(0) as usize
    }

    /// Whether the batch holds no transitions.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A validated batch on the host plus what goes back to replay.
#[derive(Debug)]
pub struct HostBatch {
    /// Replay item keys, for the priority update.
    pub keys: Vec<u64>,
    /// Policy version each transition was acted with, one per transition (0 where
    /// replay sent none).
    pub policy_versions: Vec<u64>,
    /// The transitions as host tensors.
    pub tensors: TensorBatch,
}

fn check_len(field: &'static str, expected: usize, got: usize) -> Result<(), BatchError> {
    if expected == got {
        Ok(())
    } else {
        Err(BatchError::Length {
            field,
            expected,
            got,
        })
    }
}

impl HostBatch {
    /// Validates a sampled batch against the model and turns it into host tensors; with
    /// `pin` (CUDA) the uint8 observations go to page-locked memory so the upload can
    /// run asynchronously. Runs on sampler threads, off the training thread. Borrows the
    /// batch so its buffers can go back to the replay client for reuse.
    pub fn from_sampled(
        b: &SampledBatch,
        expected: ObsShape,
        num_actions: usize,
        pin: bool,
    ) -> Result<Self, BatchError> {
        let n = b.len();
        if n == 0 {
            return Err(BatchError::Empty);
        }
        let shape = b.shape.ok_or(BatchError::NoShape)?;
        if shape != expected {
            return Err(BatchError::ShapeMismatch {
                expected,
                got: shape,
            });
        }
        check_len("obs", n * shape.len(), b.obs.len())?;
        check_len("next_obs", n * shape.len(), b.next_obs.len())?;
        check_len("actions", n, b.actions.len())?;
        check_len("returns", n, b.returns.len())?;
        check_len("discounts", n, b.discounts.len())?;
        let weights = if b.weights.is_empty() {
            vec![1.0; n]
        } else {
            b.weights.clone()
        };
        check_len("weights", n, weights.len())?;
        if let Some(&a) = b.actions.iter().find(|&&a| a as usize >= num_actions) {
            return Err(BatchError::Action {
                action: a,
                num_actions,
            });
        }
        for (field, v) in [
            ("returns", &b.returns),
            ("discounts", &b.discounts),
            ("weights", &weights),
        ] {
            if v.iter().any(|x| !x.is_finite()) {
                return Err(BatchError::NonFinite { field });
            }
        }
        let dims = [
            n as i64,
            shape.stack as i64,
            shape.height as i64,
            shape.width as i64,
        ];
        let mk = |v: &[u8]| -> Result<Tensor, tch::TchError> {
            let t = Tensor::f_from_slice(v)?.f_view(dims)?;
            if pin {
                t.f_pin_memory(Device::Cuda(0))
            } else {
                Ok(t)
            }
        };
        let torch = |e: tch::TchError| BatchError::Torch(e.to_string());
        let actions: Vec<i64> = b.actions.iter().map(|&a| a as i64).collect();
        let tensors = TensorBatch {
            obs: mk(&b.obs).map_err(torch)?,
            next_obs: mk(&b.next_obs).map_err(torch)?,
            actions: Tensor::from_slice(&actions),
            returns: Tensor::from_slice(&b.returns),
            discounts: Tensor::from_slice(&b.discounts),
            weights: Tensor::from_slice(&weights),
        };
        let mut policy_versions = b.policy_versions.clone();
        policy_versions.resize(n, 0);
        Ok(Self {
            keys: b.keys.clone(),
            policy_versions,
            tensors,
        })
    }
}

/// Device scalars of one update; reading them syncs, so the loop reads them only when
/// it logs.
#[derive(Debug)]
pub struct StepOutput {
    /// Scalar loss of the update (importance-weighted mean).
    pub loss: Tensor,
    /// Scalar mean Q-value of the online network over the batch's observations and all
    /// actions, before the update.
    pub mean_q: Tensor,
    /// `[B]` priorities for the replay (|TD| or KL).
    pub priorities: Tensor,
    /// Gradient norm before clipping (0 when clipping is off).
    pub grad_norm: Tensor,
}

/// Mixes the run seed with the update count so the noise of update k is a function of
/// (seed, k) alone: resuming from a checkpoint at update k replays the same draws, so the
/// RNG state is fully described by those two numbers.
fn update_seed(seed: u64, updates: u64) -> i64 {
    let mut z = seed ^ updates.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    (z ^ (z >> 31)) as i64 & i64::MAX
}

/// Keeps freed libtorch buffers in the process heap instead of returning them to the
/// kernel. glibc's defaults give each multi-megabyte tensor of an update (activations,
/// gradients, convolution workspaces) fresh pages from mmap or a re-grown heap, and the
/// page faults on them cost the CPU learner about a tenth of every update. A learner's
/// working set is the same every update, so holding it costs no more memory than its
/// peak. Process-wide and idempotent; a no-op outside glibc.
pub fn retain_host_memory() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        #[cfg(all(target_os = "linux", target_env = "gnu"))]
        {
            // glibc's upper limit for the mmap threshold on 64-bit targets: larger
            // requests (rare: batch-256 inputs stay below it) are still mapped.
            const MMAP_THRESHOLD: libc::c_int = 32 << 20;
            const TRIM_THRESHOLD: libc::c_int = 1 << 30;
            // SAFETY: mallopt only changes allocator tuning parameters; it is safe to
            // call at any time, from any thread.
            let ok = unsafe {
                libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
                    && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
            };
            if !ok {
                tracing::debug!("glibc refused the allocator tuning; continuing with its defaults");
            }
        }
    });
}

/// Online + target networks, optimizer and counters.
#[derive(Debug)]
pub struct Trainer {
    config: LearnerConfig,
    device: Device,
    online_vs: nn::VarStore,
    online: QNetwork,
    target_vs: nn::VarStore,
    target: QNetwork,
    adam: Adam,
    updates: u64,
    amp: bool,
    last_mean_q: Option<Tensor>,
}

impl Trainer {
    /// Builds on the config's device; parameters are initialised from `config.seed`.
    pub fn new(config: &LearnerConfig) -> Result<Self, TrainError> {
        config.validate()?;
        let device = resolve_device(&config.device)?;
        Self::with_device(config, device)
    }

    /// Builds on `device`, ignoring `config.device`; the config is not validated.
    pub fn with_device(config: &LearnerConfig, device: Device) -> Result<Self, TrainError> {
        if let Some(t) = config.threads {
            tch::set_num_threads(t);
        }
        if device.is_cuda() {
            tch::Cuda::cudnn_set_benchmark(true);
        }
        retain_host_memory();
        // Initialisation draws from libtorch's process-global generator: hold the init
        // lock so another thread's draws cannot interleave between seeding and init.
        let (online_vs, online, mut target_vs, target) = {
            let _guard = warpzone_policy::model::INIT_LOCK
                .lock()
                .unwrap_or_else(|p| p.into_inner());
            tch::manual_seed(update_seed(config.seed, u64::MAX));
            let online_vs = nn::VarStore::new(device);
            let online = QNetwork::new(&online_vs.root(), &config.model)?;
            let target_vs = nn::VarStore::new(device);
            let target = QNetwork::new(&target_vs.root(), &config.model)?;
            (online_vs, online, target_vs, target)
        };
        hard_sync(&mut target_vs, &online_vs)?;
        target_vs.freeze();
        let adam = Adam::new(&online_vs, &config.optimizer);
        let amp = config.amp && device.is_cuda();
        Ok(Self {
            config: config.clone(),
            device,
            online_vs,
            online,
            target_vs,
            target,
            adam,
            updates: 0,
            amp,
            last_mean_q: None,
        })
    }

    /// The config the trainer was built with.
    pub fn config(&self) -> &LearnerConfig {
        &self.config
    }

    /// Device the networks and optimizer live on.
    pub fn device(&self) -> Device {
        self.device
    }

    /// Gradient updates done, counting those before a restored checkpoint.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The online network.
    pub fn online(&self) -> &QNetwork {
        &self.online
    }

    /// One gradient update on a batch already on the training device.
    pub fn step(&mut self, b: &TensorBatch) -> Result<StepOutput, TrainError> {
        let _span = tracing::trace_span!("update", n = self.updates).entered();
        if self.online.is_noisy() {
            let mut rng =
                warpzone_common::rng::Rng(update_seed(self.config.seed, self.updates) as u64);
            self.online.reset_noise(&mut rng);
            self.target.reset_noise(&mut rng);
        }
        let amp = self.amp;
        let LossOut { loss, priorities } = tch::autocast(amp, || self.loss(b));
        let mean_q = self
            .last_mean_q
            .take()
            .unwrap_or_else(|| Tensor::zeros([], (Kind::Float, self.device)));
        let mut grads = self.adam.gradients(&loss)?;
        let grad_norm = match self.config.optimizer.grad_clip {
            Some(max) => self.adam.clip_grad_norm(&mut grads, max)?,
            None => Tensor::zeros([], (Kind::Float, self.device)),
        };
        self.adam.step(&grads)?;
        self.updates += 1;
        match self.config.target {
            TargetSync::Hard { every } => {
                if self.updates.is_multiple_of(every) {
                    hard_sync(&mut self.target_vs, &self.online_vs)?;
                }
            }
            TargetSync::Polyak { tau } => polyak_sync(&self.target_vs, &self.online_vs, tau),
        }
        Ok(StepOutput {
            loss: loss.detach(),
            mean_q,
            priorities,
            grad_norm,
        })
    }

    fn loss(&mut self, b: &TensorBatch) -> LossOut {
        let double = self.config.algo.double;
        let scale = self.config.algo.reward_scale;
        // Rewards are stored raw (evaluations report them); the learner scales the n-step
        // returns it learns from, so a C51 support of a few units covers Mario's returns.
        let scaled;
        let b = if scale != 1.0 || !self.config.replay.prioritized {
            scaled = TensorBatch {
                obs: b.obs.shallow_clone(),
                next_obs: b.next_obs.shallow_clone(),
                actions: b.actions.shallow_clone(),
                returns: if scale != 1.0 {
                    &b.returns * f64::from(scale)
                } else {
                    b.returns.shallow_clone()
                },
                discounts: b.discounts.shallow_clone(),
                // Importance weights correct prioritised sampling only; a uniform learner
                // must not let a server's weights scale its loss.
                weights: if self.config.replay.prioritized {
                    b.weights.shallow_clone()
                } else {
                    b.weights.ones_like()
                },
            };
            &scaled
        } else {
            b
        };
        let out = self.online.forward(&b.obs, true);
        self.last_mean_q = Some(out.q.detach().to_kind(Kind::Float).mean(Kind::Float));
        match (&out.log_probs, self.config.model.head.distributional) {
            (Some(log_p), Some(c51)) => {
                let (n, atoms) = (b.len() as i64, c51.atoms as i64);
                let idx = b.actions.view([n, 1, 1]).expand([n, 1, atoms], false);
                let log_p_sa = log_p
                    .gather(1, &idx, false)
                    .squeeze_dim(1)
                    .to_kind(Kind::Float);
                let m = tch::no_grad(|| {
                    let next_x = self.target.input(&b.next_obs);
                    let t = self.target.forward_input(&next_x, true);
                    let next_a = if double {
                        self.online.forward_input(&next_x, true).q.argmax(1, false)
                    } else {
                        t.q.argmax(1, false)
                    };
                    let idx = next_a.view([n, 1, 1]).expand([n, 1, atoms], false);
                    // log_probs is always Some for a distributional network.
                    let p_next = t
                        .log_probs
                        .map(|lp| lp.gather(1, &idx, false).squeeze_dim(1).exp());
                    p_next.map(|p| {
                        c51_project(&p.to_kind(Kind::Float), &b.returns, &b.discounts, &c51)
                    })
                });
                match m {
                    Some(m) => c51_loss(&log_p_sa, &m, &b.weights),
                    None => td_fallback(&out.q, b),
                }
            }
            _ => {
                let q_sa = out
                    .q
                    .gather(1, &b.actions.unsqueeze(1), false)
                    .squeeze_dim(1)
                    .to_kind(Kind::Float);
                let target = tch::no_grad(|| {
                    // Online and target share the config: convert next_obs once.
                    let next_x = self.target.input(&b.next_obs);
                    let next_t = self
                        .target
                        .forward_input(&next_x, true)
                        .q
                        .to_kind(Kind::Float);
                    let eps = f64::from(self.config.algo.target_epsilon);
                    match (double, eps > 0.0) {
                        (true, robust) => {
                            let next_o = self
                                .online
                                .forward_input(&next_x, true)
                                .q
                                .to_kind(Kind::Float);
                            if robust {
                                epsilon_greedy_target(
                                    &next_o,
                                    &next_t,
                                    &b.returns,
                                    &b.discounts,
                                    eps,
                                )
                            } else {
                                double_q_target(&next_o, &next_t, &b.returns, &b.discounts)
                            }
                        }
                        (false, true) => {
                            epsilon_greedy_target(&next_t, &next_t, &b.returns, &b.discounts, eps)
                        }
                        (false, false) => greedy_target(&next_t, &b.returns, &b.discounts),
                    }
                });
                td_loss(&q_sa, &target, &b.weights, self.config.algo.loss)
            }
        }
    }

    /// Greedy Q-values of the online network (no noise) for evaluation in tests/tools.
    pub fn q_values(&self, obs: &Tensor) -> Tensor {
        tch::no_grad(|| self.online.forward(&obs.to_device(self.device), false).q)
    }

    /// The online weights on the host, for publishing.
    pub fn export_online(&self) -> Result<Vec<HostTensor>, TrainError> {
        Ok(snapshot(&self.online_vs, "")?)
    }

    /// Everything a checkpoint holds: online, target, optimizer moments (host copies).
    pub fn checkpoint_tensors(&self) -> Result<Vec<HostTensor>, TrainError> {
        let mut out = snapshot(&self.online_vs, "online.")?;
        out.extend(snapshot(&self.target_vs, "target.")?);
        for (name, t) in self.adam.state() {
            out.push(warpzone_policy::model::tensor_to_host(&name, t)?);
        }
        Ok(out)
    }

    /// Optimizer steps taken (Adam's bias-correction count), for checkpoints.
    pub fn adam_steps(&self) -> u64 {
        self.adam.step_count()
    }

    /// Restores state written by [`Trainer::checkpoint_tensors`].
    pub fn restore(
        &mut self,
        st: &safetensors::SafeTensors<'_>,
        updates: u64,
        adam_steps: u64,
    ) -> Result<(), TrainError> {
        warpzone_policy::model::load_into(&self.online_vs, st, "online.", false)?;
        warpzone_policy::model::load_into(&self.target_vs, st, "target.", false)?;
        self.adam.restore(adam_steps, st)?;
        self.updates = updates;
        Ok(())
    }
}

fn td_fallback(q: &Tensor, b: &TensorBatch) -> LossOut {
    let q_sa = q.gather(1, &b.actions.unsqueeze(1), false).squeeze_dim(1);
    td_loss(
        &q_sa,
        &b.returns,
        &b.weights,
        crate::config::LossKind::Huber,
    )
}
