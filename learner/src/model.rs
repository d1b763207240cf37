//! Q-networks: torsos (conv or MLP) and composable heads (plain, dueling, noisy, C51),
//! plus [`Policy`], the inference-only wrapper actors and evaluators use.
//!
//! Parameter names follow PyTorch conventions (`torso.conv0.weight`, `head.adv_out.bias`)
//! so exported safetensors load into an equivalent `torch.nn.Module` with
//! `load_state_dict`.

use std::borrow::Cow;
use std::cell::RefCell;
use std::collections::HashMap;

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor, nn};
use warpzone_common::batch::ObsShape;

use warpzone_common::rng::Rng;

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("invalid model config: {0}")]
    Invalid(String),
    #[error("libtorch failed in the model: {0}")]
    Torch(#[from] tch::TchError),
    #[error(
        "weights are not a valid safetensors file: {0}; export them with warpzone or safetensors.torch.save_file"
    )]
    Safetensors(#[from] safetensors::SafeTensorError),
    #[error(
        "weights carry no model config (metadata key {key:?}): export them with warpzone so the receiver can check shapes"
    )]
    MissingConfig { key: &'static str },
    #[error("weights' model config does not parse: {0}")]
    BadConfig(serde_json::Error),
    #[error(
        "weights are for a different model: expected {expected}, got {got}; start this process with the learner's model config"
    )]
    ConfigMismatch { expected: String, got: String },
    #[error("weights lack tensor {name:?}: the file was exported from a different network")]
    MissingTensor { name: String },
    #[error(
        "weights have unexpected tensor {name:?}: the file was exported from a different network"
    )]
    ExtraTensor { name: String },
    #[error(
        "tensor {name:?} has shape {got:?} and dtype {dtype}, the network needs float32 {expected:?}"
    )]
    ShapeMismatch {
        name: String,
        expected: Vec<i64>,
        got: Vec<usize>,
        dtype: String,
    },
    #[error("observation batch has {got} bytes, expected {batch} x {per_obs} for shape {shape:?}")]
    BadObs {
        got: usize,
        batch: usize,
        per_obs: usize,
        shape: ObsShape,
    },
}

/// One conv layer: `channels` filters of `kernel` x `kernel`, stride `stride`, ReLU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConvLayer {
    pub channels: usize,
    pub kernel: usize,
    pub stride: usize,
}

/// Feature extractor on the uint8 observation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Torso {
    /// Conv layers on `[stack, height, width]` frames, then flatten.
    Conv {
        layers: Vec<ConvLayer>,
        input_scale: f32,
    },
    /// Fully connected ReLU layers on the flattened observation (the tiles grid).
    Mlp {
        hidden: Vec<usize>,
        input_scale: f32,
    },
}

/// Factorised Gaussian noisy layers (Fortunato et al. 2018).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoisyConfig {
    /// Initial sigma is sigma0 / sqrt(fan_in).
    pub sigma0: f64,
}

/// Categorical (C51) value distribution on `atoms` evenly spaced points in [v_min, v_max].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct C51Config {
    pub atoms: usize,
    pub v_min: f32,
    pub v_max: f32,
}

impl C51Config {
    /// Atom positions z_i.
    pub fn support(&self, device: Device) -> Tensor {
        Tensor::linspace(
            self.v_min as f64,
            self.v_max as f64,
            self.atoms as i64,
            (Kind::Float, device),
        )
    }
}

/// Output head; the options compose freely.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadConfig {
    /// Hidden units of each stream (0: the stream is one linear layer).
    pub hidden: usize,
    /// Separate value and advantage streams, Q = V + A - mean(A).
    pub dueling: bool,
    /// Noisy linear layers in the head instead of plain ones.
    pub noisy: Option<NoisyConfig>,
    /// C51 distribution per action instead of a scalar Q.
    pub distributional: Option<C51Config>,
}

/// A Q-network's full shape. Travels with the weights as JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    pub obs: ObsShape,
    pub num_actions: usize,
    pub torso: Torso,
    pub head: HeadConfig,
}

fn plain_head(hidden: usize) -> HeadConfig {
    HeadConfig {
        hidden,
        dueling: false,
        noisy: None,
        distributional: None,
    }
}

impl ModelConfig {
    /// The Nature CNN: 3 conv layers and a 512-unit layer, plain head.
    pub fn nature(obs: ObsShape, num_actions: usize) -> Self {
        Self {
            obs,
            num_actions,
            torso: Torso::Conv {
                layers: crate::config::nature_layers(),
                input_scale: 1.0 / 255.0,
            },
            head: plain_head(512),
        }
    }

    /// The DQN-vs-NEAT seed's CNN (32/64/128 filters, 512 fc).
    pub fn seed_cnn(obs: ObsShape, num_actions: usize) -> Self {
        Self {
            obs,
            num_actions,
            torso: Torso::Conv {
                layers: crate::config::seed_layers(),
                input_scale: 1.0 / 255.0,
            },
            head: plain_head(512),
        }
    }

    /// An MLP on the flattened observation (e.g. the 13x16 tiles grid).
    pub fn mlp(obs: ObsShape, num_actions: usize, hidden: Vec<usize>, input_scale: f32) -> Self {
        Self {
            obs,
            num_actions,
            torso: Torso::Mlp {
                hidden,
                input_scale,
            },
            head: plain_head(0),
        }
    }

    /// Canonical JSON, compared byte for byte when weights are received.
    pub fn to_json(&self) -> String {
        // Serialising plain data structs cannot fail.
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Flattened feature size the torso produces.
    pub fn feature_dim(&self) -> Result<usize, ModelError> {
        let o = self.obs;
        match &self.torso {
            Torso::Conv { layers, .. } => {
                let (mut c, mut h, mut w) = (o.stack, o.height, o.width);
                for (i, l) in layers.iter().enumerate() {
                    if l.kernel == 0 || l.stride == 0 || l.channels == 0 {
                        return Err(ModelError::Invalid(format!(
                            "conv layer {i} has a zero size"
                        )));
                    }
                    if h < l.kernel || w < l.kernel {
                        return Err(ModelError::Invalid(format!(
                            "conv layer {i} kernel {} is larger than its {h}x{w} input: use a bigger observation or fewer layers",
                            l.kernel
                        )));
                    }
                    h = (h - l.kernel) / l.stride + 1;
                    w = (w - l.kernel) / l.stride + 1;
                    c = l.channels;
                }
                Ok(c * h * w)
            }
            Torso::Mlp { hidden, .. } => Ok(hidden.last().copied().unwrap_or(o.len())),
        }
    }

    pub fn validate(&self) -> Result<(), ModelError> {
        if self.obs.is_empty() {
            return Err(ModelError::Invalid(
                "observation shape has a zero dimension".into(),
            ));
        }
        if self.num_actions == 0 {
            return Err(ModelError::Invalid("num_actions is 0".into()));
        }
        if let Torso::Mlp { hidden, .. } = &self.torso
            && hidden.contains(&0)
        {
            return Err(ModelError::Invalid(
                "an mlp hidden layer has 0 units".into(),
            ));
        }
        self.feature_dim()?;
        if let Some(n) = self.head.noisy
            && !(n.sigma0.is_finite() && n.sigma0 > 0.0)
        {
            return Err(ModelError::Invalid(format!(
                "noisy sigma0 is {}, must be positive",
                n.sigma0
            )));
        }
        if let Some(d) = self.head.distributional {
            if d.atoms < 2 {
                return Err(ModelError::Invalid(format!(
                    "c51 needs at least 2 atoms, got {}",
                    d.atoms
                )));
            }
            if d.v_min.partial_cmp(&d.v_max) != Some(std::cmp::Ordering::Less) {
                return Err(ModelError::Invalid(format!(
                    "c51 v_min {} must be below v_max {}",
                    d.v_min, d.v_max
                )));
            }
        }
        Ok(())
    }
}

/// Factorised noise transform f(x) = sign(x) sqrt(|x|).
fn noise_transform(x: &Tensor) -> Tensor {
    x.sign() * x.abs().sqrt()
}

/// A factorised Gaussian noisy linear layer.
#[derive(Debug)]
pub struct NoisyLinear {
    pub weight_mu: Tensor,
    pub weight_sigma: Tensor,
    pub bias_mu: Tensor,
    pub bias_sigma: Tensor,
    // (eps_in, eps_out); interior mutability so a forward pass can stay `&self` while
    // the owner resamples noise once per update (both the obs and next-obs passes of an
    // update see the same noise, as in the Rainbow reference).
    eps: RefCell<(Tensor, Tensor)>,
}

impl NoisyLinear {
    pub fn new(p: nn::Path, in_dim: i64, out_dim: i64, sigma0: f64) -> Self {
        let bound = 1.0 / (in_dim as f64).sqrt();
        let sigma = sigma0 / (in_dim as f64).sqrt();
        let weight_mu = p.var(
            "weight_mu",
            &[out_dim, in_dim],
            nn::Init::Uniform {
                lo: -bound,
                up: bound,
            },
        );
        let weight_sigma = p.var("weight_sigma", &[out_dim, in_dim], nn::Init::Const(sigma));
        let bias_mu = p.var(
            "bias_mu",
            &[out_dim],
            nn::Init::Uniform {
                lo: -bound,
                up: bound,
            },
        );
        let bias_sigma = p.var("bias_sigma", &[out_dim], nn::Init::Const(sigma));
        let dev = p.device();
        let eps = RefCell::new((
            Tensor::zeros([in_dim], (Kind::Float, dev)),
            Tensor::zeros([out_dim], (Kind::Float, dev)),
        ));
        Self {
            weight_mu,
            weight_sigma,
            bias_mu,
            bias_sigma,
            eps,
        }
    }

    /// Draws fresh factorised noise from `rng`. The noise comes from a generator the
    /// caller owns rather than libtorch's process-global one, so other threads drawing
    /// random numbers cannot perturb it and a (seed, update) pair reproduces it exactly.
    pub fn reset_noise(&self, rng: &mut Rng) {
        self.reset_noise_for(rng, None);
    }

    /// Draws noise for one weight sample (`None`) or for each of `batch` inputs of the next
    /// forward pass. Actors act for many envs in one pass; with one sample, every env of a
    /// deterministic emulator would follow the same perturbed policy.
    pub fn reset_noise_for(&self, rng: &mut Rng, batch: Option<i64>) {
        let (i, o) = (self.weight_mu.size()[1], self.weight_mu.size()[0]);
        let dev = self.weight_mu.device();
        let rows = batch.unwrap_or(1);
        let mut draw = |n: i64| {
            let v: Vec<f32> = (0..rows * n).map(|_| rng.next_gaussian()).collect();
            let t = noise_transform(&Tensor::from_slice(&v)).to_device(dev);
            if batch.is_some() {
                t.view([rows, n])
            } else {
                t
            }
        };
        let ein = draw(i);
        let eout = draw(o);
        *self.eps.borrow_mut() = (ein, eout);
    }

    /// The effective (weight, bias) under the current noise.
    pub fn noisy_params(&self) -> (Tensor, Tensor) {
        let eps = self.eps.borrow();
        let w = &self.weight_mu + &self.weight_sigma * (eps.1.unsqueeze(1) * eps.0.unsqueeze(0));
        let b = &self.bias_mu + &self.bias_sigma * &eps.1;
        (w, b)
    }

    pub fn forward(&self, x: &Tensor, noise: bool) -> Tensor {
        let per_sample = noise && self.eps.borrow().0.dim() == 2;
        if per_sample {
            // W_b = mu + sigma * (eout_b ein_b^T), so W_b x_b = mu x_b + eout_b *
            // (sigma (ein_b * x_b)): two matrix products for any batch, no per-row weights.
            let eps = self.eps.borrow();
            let mean = x.linear(&self.weight_mu, Some(&self.bias_mu));
            let wn = (x * &eps.0).linear::<&Tensor>(&self.weight_sigma, None);
            mean + (wn + &self.bias_sigma) * &eps.1
        } else if noise {
            let (w, b) = self.noisy_params();
            x.linear(&w, Some(&b))
        } else {
            x.linear(&self.weight_mu, Some(&self.bias_mu))
        }
    }
}

#[derive(Debug)]
enum Dense {
    Plain(nn::Linear),
    Noisy(NoisyLinear),
}

impl Dense {
    fn new(p: nn::Path, i: usize, o: usize, noisy: Option<NoisyConfig>) -> Self {
        match noisy {
            Some(n) => Dense::Noisy(NoisyLinear::new(p, i as i64, o as i64, n.sigma0)),
            None => Dense::Plain(nn::linear(p, i as i64, o as i64, Default::default())),
        }
    }
    fn forward(&self, x: &Tensor, noise: bool) -> Tensor {
        match self {
            Dense::Plain(l) => x.linear(&l.ws, l.bs.as_ref()),
            Dense::Noisy(l) => l.forward(x, noise),
        }
    }
    fn reset_noise(&self, rng: &mut Rng, batch: Option<i64>) {
        if let Dense::Noisy(l) = self {
            l.reset_noise_for(rng, batch);
        }
    }
}

#[derive(Debug)]
struct Stream {
    hidden: Option<Dense>,
    out: Dense,
}

impl Stream {
    fn new(
        p: &nn::Path,
        name: &str,
        input: usize,
        hidden: usize,
        out: usize,
        noisy: Option<NoisyConfig>,
    ) -> Self {
        let (hidden, out_in) = if hidden > 0 {
            (
                Some(Dense::new(
                    p / format!("{name}_hidden"),
                    input,
                    hidden,
                    noisy,
                )),
                hidden,
            )
        } else {
            (None, input)
        };
        Self {
            hidden,
            out: Dense::new(p / format!("{name}_out"), out_in, out, noisy),
        }
    }
    fn forward(&self, x: &Tensor, noise: bool) -> Tensor {
        match &self.hidden {
            Some(h) => self.out.forward(&h.forward(x, noise).relu(), noise),
            None => self.out.forward(x, noise),
        }
    }
    fn reset_noise(&self, rng: &mut Rng, batch: Option<i64>) {
        if let Some(h) = &self.hidden {
            h.reset_noise(rng, batch);
        }
        self.out.reset_noise(rng, batch);
    }
}

#[derive(Debug)]
enum TorsoNet {
    /// Each layer with its stride (tch keeps a layer's config private).
    Conv {
        convs: Vec<(nn::Conv2D, i64)>,
        scale: f64,
    },
    Mlp {
        layers: Vec<nn::Linear>,
        scale: f64,
    },
}

/// What a forward pass produces.
#[derive(Debug)]
pub struct NetOutput {
    /// Q-values `[batch, actions]` (the distribution's mean for C51).
    pub q: Tensor,
    /// C51 only: log-probabilities `[batch, actions, atoms]`.
    pub log_probs: Option<Tensor>,
}

/// A Q-network built from a [`ModelConfig`] under a var-store path.
#[derive(Debug)]
pub struct QNetwork {
    config: ModelConfig,
    torso: TorsoNet,
    value: Option<Stream>,
    adv: Stream,
    support: Option<Tensor>,
    noisy: bool,
}

impl QNetwork {
    pub fn new(root: &nn::Path, config: &ModelConfig) -> Result<Self, ModelError> {
        config.validate()?;
        let features = config.feature_dim()?;
        let torso_p = root / "torso";
        let torso = match &config.torso {
            Torso::Conv {
                layers,
                input_scale,
            } => {
                let mut convs = Vec::with_capacity(layers.len());
                let mut c_in = config.obs.stack as i64;
                for (i, l) in layers.iter().enumerate() {
                    let cfg = nn::ConvConfig {
                        stride: l.stride as i64,
                        ..Default::default()
                    };
                    let conv = nn::conv2d(
                        &torso_p / format!("conv{i}"),
                        c_in,
                        l.channels as i64,
                        l.kernel as i64,
                        cfg,
                    );
                    convs.push((conv, l.stride as i64));
                    c_in = l.channels as i64;
                }
                TorsoNet::Conv {
                    convs,
                    scale: *input_scale as f64,
                }
            }
            Torso::Mlp {
                hidden,
                input_scale,
            } => {
                let mut layers = Vec::with_capacity(hidden.len());
                let mut i_dim = config.obs.len() as i64;
                for (i, &h) in hidden.iter().enumerate() {
                    layers.push(nn::linear(
                        &torso_p / format!("fc{i}"),
                        i_dim,
                        h as i64,
                        Default::default(),
                    ));
                    i_dim = h as i64;
                }
                TorsoNet::Mlp {
                    layers,
                    scale: *input_scale as f64,
                }
            }
        };
        let head_p = root / "head";
        let h = &config.head;
        let atoms = h.distributional.map_or(1, |d| d.atoms);
        let a = config.num_actions;
        let adv = Stream::new(&head_p, "adv", features, h.hidden, a * atoms, h.noisy);
        let value = h
            .dueling
            .then(|| Stream::new(&head_p, "value", features, h.hidden, atoms, h.noisy));
        let support = h.distributional.map(|d| d.support(root.device()));
        Ok(Self {
            config: config.clone(),
            torso,
            value,
            adv,
            support,
            noisy: h.noisy.is_some(),
        })
    }

    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// True if the head has noisy layers (and so draws random numbers per update).
    pub fn is_noisy(&self) -> bool {
        self.noisy
    }

    /// C51 atom positions, if distributional.
    pub fn support(&self) -> Option<&Tensor> {
        self.support.as_ref()
    }

    /// Resamples the noise of every noisy layer from `rng`.
    pub fn reset_noise(&self, rng: &mut Rng) {
        self.reset_noise_for(rng, None);
    }

    /// Resamples the noise for each of `batch` inputs of the next forward pass (`None`: one
    /// draw for the whole batch, as an update uses).
    pub fn reset_noise_for(&self, rng: &mut Rng, batch: Option<i64>) {
        self.adv.reset_noise(rng, batch);
        if let Some(v) = &self.value {
            v.reset_noise(rng, batch);
        }
    }

    /// The network input for a `[batch, stack, height, width]` observation (uint8 or
    /// float): float32, unscaled. The torso's input scale is applied to the first layer's
    /// weights instead (see [`QNetwork::features`]), which is the same function but
    /// saves a pass over the whole batch; callers that run several networks of the same
    /// config on one observation convert it once and use [`QNetwork::forward_input`].
    pub fn input(&self, obs: &Tensor) -> Tensor {
        match &self.torso {
            TorsoNet::Conv { .. } if obs.device() == Device::Cpu && obs.dim() == 4 => {
                // oneDNN's CPU convolutions (forward and backward) run markedly faster on
                // channels-last data; the conversion writes that layout in the same pass.
                // The logical shape stays [batch, stack, height, width].
                let s = obs.size();
                let mut x = Tensor::empty([s[0], s[2], s[3], s[1]], (Kind::Float, Device::Cpu));
                x.copy_(&obs.permute([0, 2, 3, 1]));
                x.permute([0, 3, 1, 2])
            }
            TorsoNet::Conv { .. } => obs.to_kind(Kind::Float),
            TorsoNet::Mlp { .. } => obs.flatten(1, -1).to_kind(Kind::Float),
        }
    }

    /// Features of an input made by [`QNetwork::input`].
    pub fn features(&self, x: &Tensor) -> Tensor {
        // Scaling the input by s before a linear map equals scaling the map's weights by
        // s; the weights are far smaller than a batch of frames.
        let scaled = |w: &Tensor, s: f64| if s == 1.0 { w.shallow_clone() } else { w * s };
        match &self.torso {
            TorsoNet::Conv { convs, scale } => {
                let mut x = x.shallow_clone();
                for (i, (c, stride)) in convs.iter().enumerate() {
                    let w = if i == 0 {
                        scaled(&c.ws, *scale)
                    } else {
                        c.ws.shallow_clone()
                    };
                    x = x
                        .conv2d(&w, c.bs.as_ref(), [*stride; 2], [0; 2], [1; 2], 1)
                        .relu();
                }
                x.flatten(1, -1)
            }
            TorsoNet::Mlp { layers, scale } => {
                if layers.is_empty() {
                    return if *scale == 1.0 {
                        x.shallow_clone()
                    } else {
                        x * *scale
                    };
                }
                let mut x = x.shallow_clone();
                for (i, l) in layers.iter().enumerate() {
                    let w = if i == 0 {
                        scaled(&l.ws, *scale)
                    } else {
                        l.ws.shallow_clone()
                    };
                    x = x.linear(&w, l.bs.as_ref()).relu();
                }
                x
            }
        }
    }

    /// Q-values (and C51 log-probabilities) of a `[batch, stack, height, width]`
    /// observation; `noise` uses the current noise sample.
    pub fn forward(&self, obs: &Tensor, noise: bool) -> NetOutput {
        self.forward_input(&self.input(obs), noise)
    }

    /// [`QNetwork::forward`] on an input made by [`QNetwork::input`].
    pub fn forward_input(&self, x: &Tensor, noise: bool) -> NetOutput {
        let f = self.features(x);
        let b = f.size()[0];
        let a = self.config.num_actions as i64;
        let atoms = self.config.head.distributional.map_or(1, |d| d.atoms) as i64;
        let adv = self.adv.forward(&f, noise).view([b, a, atoms]);
        let combined = match &self.value {
            Some(v) => {
                let v = v.forward(&f, noise).view([b, 1, atoms]);
                v + &adv - adv.mean_dim(1, true, Kind::Float)
            }
            None => adv,
        };
        match &self.support {
            Some(z) => {
                let log_probs = combined.log_softmax(-1, Kind::Float);
                let q = (log_probs.exp() * z.view([1, 1, atoms])).sum_dim_intlist(
                    -1,
                    false,
                    Kind::Float,
                );
                NetOutput {
                    q,
                    log_probs: Some(log_probs),
                }
            }
            None => NetOutput {
                q: combined.view([b, a]),
                log_probs: None,
            },
        }
    }
}

/// Serialises parameter initialisation, which uses libtorch's global generator.
pub static INIT_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Metadata key holding the model config JSON in exported safetensors.
pub const META_MODEL_CONFIG: &str = "warpzone.model_config";
/// Metadata key holding the weights version.
pub const META_VERSION: &str = "warpzone.version";

/// A float32 tensor copied to host memory: what crosses threads instead of a Tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct HostTensor {
    pub name: String,
    pub shape: Vec<usize>,
    /// Little-endian float32 bytes.
    pub data: Vec<u8>,
}

impl safetensors::View for &HostTensor {
    fn dtype(&self) -> safetensors::Dtype {
        safetensors::Dtype::F32
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.data)
    }
    fn data_len(&self) -> usize {
        self.data.len()
    }
}

/// Copies a tensor to host float32 bytes.
pub fn tensor_to_host(name: &str, t: &Tensor) -> Result<HostTensor, ModelError> {
    let t = t
        .f_to_device(Device::Cpu)?
        .f_to_kind(Kind::Float)?
        .f_contiguous()?;
    let shape: Vec<usize> = t.size().iter().map(|&d| d as usize).collect();
    let numel = t.numel();
    let mut data = vec![0u8; numel * 4];
    t.f_copy_data_u8(&mut data, numel)?;
    // libtorch stores native-endian floats; safetensors is little-endian.
    #[cfg(target_endian = "big")]
    for c in data.chunks_exact_mut(4) {
        c.reverse();
    }
    Ok(HostTensor {
        name: name.to_owned(),
        shape,
        data,
    })
}

/// Every variable of a var store, sorted by name, copied to host.
pub fn snapshot(vs: &nn::VarStore, prefix: &str) -> Result<Vec<HostTensor>, ModelError> {
    let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars.iter()
        .map(|(n, t)| tensor_to_host(&format!("{prefix}{n}"), t))
        .collect()
}

/// Encodes host tensors as a safetensors file with string metadata.
pub fn encode_safetensors(
    tensors: &[HostTensor],
    metadata: HashMap<String, String>,
) -> Result<Vec<u8>, ModelError> {
    let items = tensors.iter().map(|t| (t.name.as_str(), t));
    Ok(safetensors::serialize(items, Some(metadata))?)
}

/// Safetensors bytes for actors: the given tensors plus the model config and version.
pub fn encode_weights(
    tensors: &[HostTensor],
    config: &ModelConfig,
    version: u64,
) -> Result<Vec<u8>, ModelError> {
    let mut meta = HashMap::new();
    meta.insert(META_MODEL_CONFIG.to_owned(), config.to_json());
    meta.insert(META_VERSION.to_owned(), version.to_string());
    meta.insert("format".to_owned(), "pt".to_owned());
    encode_safetensors(tensors, meta)
}

/// Reads the model config stored in exported weights.
pub fn weights_config(bytes: &[u8]) -> Result<(ModelConfig, u64), ModelError> {
    let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)?;
    let m = meta.metadata().as_ref().ok_or(ModelError::MissingConfig {
        key: META_MODEL_CONFIG,
    })?;
    let json = m.get(META_MODEL_CONFIG).ok_or(ModelError::MissingConfig {
        key: META_MODEL_CONFIG,
    })?;
    let cfg: ModelConfig = serde_json::from_str(json).map_err(ModelError::BadConfig)?;
    let version = m
        .get(META_VERSION)
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    Ok((cfg, version))
}

/// Copies tensors named `{prefix}{var}` from safetensors bytes into a var store, refusing
/// missing, extra or mis-shaped tensors.
pub fn load_into(
    vs: &nn::VarStore,
    st: &safetensors::SafeTensors<'_>,
    prefix: &str,
    exact: bool,
) -> Result<(), ModelError> {
    let vars = vs.variables();
    for (name, var) in &vars {
        let full = format!("{prefix}{name}");
        let view = st
            .tensor(&full)
            .map_err(|_| ModelError::MissingTensor { name: full.clone() })?;
        let expected = var.size();
        let shape_ok = view.shape().len() == expected.len()
            && view
                .shape()
                .iter()
                .zip(&expected)
                .all(|(&a, &b)| a as i64 == b);
        if view.dtype() != safetensors::Dtype::F32 || !shape_ok {
            return Err(ModelError::ShapeMismatch {
                name: full,
                expected,
                got: view.shape().to_vec(),
                dtype: format!("{:?}", view.dtype()),
            });
        }
        let src = Tensor::f_from_data_size(view.data(), &expected, Kind::Float)?;
        let mut var = var.shallow_clone();
        tch::no_grad(|| var.f_copy_(&src))?;
    }
    if exact {
        for n in st.names() {
            let local = n.strip_prefix(prefix).unwrap_or(n);
            if !vars.contains_key(local) {
                return Err(ModelError::ExtraTensor { name: n.to_owned() });
            }
        }
    }
    Ok(())
}

/// Inference-only Q-network for actors and evaluators: batched CPU (or CUDA) forward on
/// uint8 observations. Owned by one thread (tensors are not `Sync`).
#[derive(Debug)]
pub struct Policy {
    vs: nn::VarStore,
    net: QNetwork,
    version: u64,
    rng: RefCell<Rng>,
}

impl Policy {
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
        let (cfg, _) = weights_config(bytes)?;
        if let Some(e) = expected
            && *e != cfg
        {
            return Err(ModelError::ConfigMismatch {
                expected: e.to_json(),
                got: cfg.to_json(),
            });
        }
        let mut p = Self::new(&cfg, device)?;
        p.load_safetensors(bytes)?;
        Ok(p)
    }

    /// Replaces the parameters in place; returns the new version.
    pub fn load_safetensors(&mut self, bytes: &[u8]) -> Result<u64, ModelError> {
        let (cfg, version) = weights_config(bytes)?;
        if cfg != *self.net.config() {
            return Err(ModelError::ConfigMismatch {
                expected: self.net.config().to_json(),
                got: cfg.to_json(),
            });
        }
        let st = safetensors::SafeTensors::deserialize(bytes)?;
        load_into(&self.vs, &st, "", true)?;
        self.version = version;
        Ok(version)
    }

    pub fn config(&self) -> &ModelConfig {
        self.net.config()
    }

    pub fn version(&self) -> u64 {
        self.version
    }

    /// Seeds the exploration noise of [`Policy::act_noisy`] (e.g. by actor index).
    pub fn seed_noise(&self, seed: u64) {
        *self.rng.borrow_mut() = Rng(seed);
    }

    pub fn device(&self) -> Device {
        self.vs.device()
    }

    fn obs_tensor(&self, obs: &[u8], batch: usize) -> Result<Tensor, ModelError> {
        let shape = self.net.config().obs;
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
        Ok(t.f_to_device(self.vs.device())?)
    }

    fn q(&self, obs: &[u8], batch: usize, noise: bool) -> Result<Vec<f32>, ModelError> {
        let x = self.obs_tensor(obs, batch)?;
        let q = tch::no_grad(|| self.net.forward(&x, noise).q);
        let q = q.f_to_device(Device::Cpu)?.f_contiguous()?.f_view([-1])?;
        Ok(Vec::<f32>::try_from(&q)?)
    }

    /// Q-values `[batch * num_actions]` (row-major) for a batch of uint8 observations;
    /// noisy layers use their mean weights (evaluation).
    pub fn act(&self, obs: &[u8], batch: usize) -> Result<Vec<f32>, ModelError> {
        self.q(obs, batch, false)
    }

    /// Like [`Policy::act`] but with noisy-net exploration: fresh noise for every
    /// observation of the batch.
    pub fn act_noisy(&self, obs: &[u8], batch: usize) -> Result<Vec<f32>, ModelError> {
        self.net
            .reset_noise_for(&mut self.rng.borrow_mut(), Some(batch as i64));
        self.q(obs, batch, true)
    }

    /// Greedy action per observation.
    pub fn greedy(&self, obs: &[u8], batch: usize) -> Result<Vec<u32>, ModelError> {
        let q = self.act(obs, batch)?;
        Ok(argmax_rows(&q, self.net.config().num_actions))
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn per_sample_noise_differs_per_row_and_matches_the_explicit_weights() {
        let vs = nn::VarStore::new(Device::Cpu);
        let layer = NoisyLinear::new(vs.root() / "l", 5, 3, 0.5);
        layer.reset_noise_for(&mut Rng(7), Some(4));
        let x = Tensor::ones([4, 5], (Kind::Float, Device::Cpu));
        let y = layer.forward(&x, true);
        let rows: Vec<Vec<f32>> = (0..4)
            .map(|b| Vec::<f32>::try_from(&y.get(b)).unwrap())
            .collect();
        assert!(rows.windows(2).all(|w| w[0] != w[1]), "{rows:?}");
        let (ein, eout) = {
            let e = layer.eps.borrow();
            (e.0.shallow_clone(), e.1.shallow_clone())
        };
        for (b, row) in rows.iter().enumerate() {
            let (ei, eo) = (ein.get(b as i64), eout.get(b as i64));
            let w = &layer.weight_mu + &layer.weight_sigma * (eo.unsqueeze(1) * ei.unsqueeze(0));
            let bias = &layer.bias_mu + &layer.bias_sigma * &eo;
            let want = Vec::<f32>::try_from(&x.get(b as i64).linear(&w, Some(&bias))).unwrap();
            for (g, e) in row.iter().zip(&want) {
                assert!((g - e).abs() < 1e-5, "row {b}: {row:?} vs {want:?}");
            }
        }
        // One draw for the batch (an update) gives every row the same weights.
        layer.reset_noise(&mut Rng(7));
        let y = layer.forward(&x, true);
        assert_eq!(
            Vec::<f32>::try_from(&y.get(0)).unwrap(),
            Vec::<f32>::try_from(&y.get(3)).unwrap()
        );
    }
}
