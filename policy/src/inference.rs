//! Acting with a network: the [`Policy`] seam actors and evaluators act through, and
//! [`QPolicy`], its DQN-family implementation (batched inference on uint8 observations).

use std::cell::RefCell;

use tch::{Device, Tensor, nn};
use warpzone_common::rng::Rng;

use warpzone_common::batch::ObsShape;

use crate::model::{INIT_LOCK, ModelConfig, ModelError, QNetwork, load_into, weights_config};

/// What acting needs from a network, whichever algorithm trained it: the DQN family's
/// Q-networks now; an actor-critic's logits and a NEAT genome's outputs fit the same shape
/// (one score row per observation, the best-scored action is the greedy choice).
pub trait Policy {
    /// Actions each score row covers.
    fn num_actions(&self) -> usize;

    /// Weights version these scores come from (0: freshly initialised).
    fn version(&self) -> u64;

    /// Scores `[batch * num_actions]`, row-major, for a batch of uint8 observations;
    /// `explore` asks for the network's own exploration (noise), where it has any.
    fn scores(&self, obs: &[u8], batch: usize, explore: bool) -> Result<Vec<f32>, ModelError>;

    /// Replaces the weights from exported bytes; returns the new version.
    fn load(&mut self, bytes: &[u8]) -> Result<u64, ModelError>;

    /// The greedy action per observation: the first best score of each row.
    fn greedy(&self, obs: &[u8], batch: usize) -> Result<Vec<u32>, ModelError> {
        Ok(argmax_rows(
            &self.scores(obs, batch, false)?,
            self.num_actions(),
        ))
    }
}

/// Inference-only Q-network for actors and evaluators: batched CPU (or CUDA) forward on
/// uint8 observations. Owned by one thread (tensors are not `Sync`).
#[derive(Debug)]
pub struct QPolicy {
    vs: nn::VarStore,
    net: QNetwork,
    version: u64,
    rng: RefCell<Rng>,
}

impl QPolicy {
    /// A freshly initialised network (version 0).
    pub fn new(config: &ModelConfig, device: Device) -> Result<Self, ModelError> {
        let vs = nn::VarStore::new(device);
        let net = {
            let _guard = INIT_LOCK.lock().unwrap_or_else(|p| p.into_inner());
            QNetwork::new(&vs.root(), config)?
        };
        Ok(Self {
            vs,
            net,
            version: 0,
            rng: RefCell::new(Rng(0x5EED)),
        })
    }

    /// Builds a policy from exported weights. With `expected`, weights for any other
    /// model config are refused before any tensor is read.
    pub fn from_safetensors(
        bytes: &[u8],
        expected: Option<&ModelConfig>,
        device: Device,
    ) -> Result<Self, ModelError> {
        let mut p = Self::new(&expected_config(bytes, expected)?, device)?;
        p.load_safetensors(bytes)?;
        Ok(p)
    }

    /// Replaces the parameters in place; returns the new version.
    pub fn load_safetensors(&mut self, bytes: &[u8]) -> Result<u64, ModelError> {
        self.version = load_checked(&self.vs, self.net.config(), bytes)?;
        Ok(self.version)
    }

    /// The shape of the network.
    pub fn config(&self) -> &ModelConfig {
        self.net.config()
    }

    /// Version of the loaded weights (0 for fresh ones).
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Seeds the exploration noise of [`QPolicy::act_noisy`] (e.g. by actor index).
    pub fn seed_noise(&self, seed: u64) {
        *self.rng.borrow_mut() = Rng(seed);
    }

    /// Device the network runs on.
    pub fn device(&self) -> Device {
        self.vs.device()
    }

    fn q(&self, obs: &[u8], batch: usize, noise: bool) -> Result<Vec<f32>, ModelError> {
        let x = obs_tensor(self.net.config().obs, self.vs.device(), obs, batch)?;
        let q = tch::no_grad(|| self.net.forward(&x, noise).q);
        let q = q.f_to_device(Device::Cpu)?.f_contiguous()?.f_view([-1])?;
        Ok(Vec::<f32>::try_from(&q)?)
    }

    /// Q-values `[batch * num_actions]` (row-major) for a batch of uint8 observations;
    /// noisy layers use their mean weights (evaluation).
    pub fn act(&self, obs: &[u8], batch: usize) -> Result<Vec<f32>, ModelError> {
        self.q(obs, batch, false)
    }

    /// Like [`QPolicy::act`] but with noisy-net exploration: fresh noise for every
    /// observation of the batch.
    pub fn act_noisy(&self, obs: &[u8], batch: usize) -> Result<Vec<f32>, ModelError> {
        self.net
            .reset_noise_for(&mut self.rng.borrow_mut(), Some(batch as i64));
        self.q(obs, batch, true)
    }
}

impl Policy for QPolicy {
    fn num_actions(&self) -> usize {
        self.net.config().num_actions
    }

    fn version(&self) -> u64 {
        self.version
    }

    fn scores(&self, obs: &[u8], batch: usize, explore: bool) -> Result<Vec<f32>, ModelError> {
        if explore && self.net.is_noisy() {
            self.act_noisy(obs, batch)
        } else {
            self.act(obs, batch)
        }
    }

    fn load(&mut self, bytes: &[u8]) -> Result<u64, ModelError> {
        self.load_safetensors(bytes)
    }
}

/// The model config exported weights carry, refused unless it is `expected` (when given)
/// before any tensor is read.
pub(crate) fn expected_config(
    bytes: &[u8],
    expected: Option<&ModelConfig>,
) -> Result<ModelConfig, ModelError> {
    let (cfg, _) = weights_config(bytes)?;
    match expected {
        Some(e) if *e != cfg => Err(ModelError::ConfigMismatch {
            expected: e.to_json(),
            got: cfg.to_json(),
        }),
        _ => Ok(cfg),
    }
}

/// Loads exported weights into `vs`, a network of `config`, refusing weights for any
/// other config; returns their version.
pub(crate) fn load_checked(
    vs: &nn::VarStore,
    config: &ModelConfig,
    bytes: &[u8],
) -> Result<u64, ModelError> {
    let (cfg, version) = weights_config(bytes)?;
    if cfg != *config {
        return Err(ModelError::ConfigMismatch {
            expected: config.to_json(),
            got: cfg.to_json(),
        });
    }
    let st = safetensors::SafeTensors::deserialize(bytes)?;
    load_into(vs, &st, "", true)?;
    Ok(version)
}

/// A uint8 observation batch as a `[batch, stack, height, width]` tensor on `device`;
/// [`ModelError::BadObs`] when the bytes are not `batch` observations of `shape`.
pub(crate) fn obs_tensor(
    shape: ObsShape,
    device: Device,
    obs: &[u8],
    batch: usize,
) -> Result<Tensor, ModelError> {
    if obs.len() != batch * shape.len() {
        return Err(ModelError::BadObs {
            got: obs.len(),
            batch,
            per_obs: shape.len(),
            shape,
        });
    }
    let t = Tensor::f_from_slice(obs)?.f_view([
        batch as i64,
        shape.stack as i64,
        shape.height as i64,
        shape.width as i64,
    ])?;
    Ok(t.f_to_device(device)?)
}

/// Index of the largest value in each row of `n` (first on ties).
pub fn argmax_rows(q: &[f32], n: usize) -> Vec<u32> {
    q.chunks(n.max(1))
        .map(|row| max_row(row).0 as u32)
        .collect()
}

/// The greedy action of one row of Q-values and its value: the first maximum, so ties go
/// to the lower action index; (0, 0.0) for an empty row.
pub fn max_row(row: &[f32]) -> (usize, f32) {
    let mut best = 0;
    for (i, &v) in row.iter().enumerate() {
        if v > row[best] {
            best = i;
        }
    }
    (best, row.get(best).copied().unwrap_or(0.0))
}
