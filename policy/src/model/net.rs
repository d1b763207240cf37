//! The tch modules a [`ModelConfig`] builds: conv or MLP torsos, plain / dueling / noisy /
//! C51 heads, and factorised noisy linear layers.

use std::cell::RefCell;

use tch::{Device, Kind, Tensor, nn};
use warpzone_common::rng::Rng;

use super::ModelError;
use super::config::{ModelConfig, NoisyConfig, Torso};

/// Factorised noise transform f(x) = sign(x) sqrt(|x|).
fn noise_transform(x: &Tensor) -> Tensor {
    x.sign() * x.abs().sqrt()
}

/// A factorised Gaussian noisy linear layer.
#[derive(Debug)]
pub struct NoisyLinear {
    /// Mean of the weights, `[out, in]` (PyTorch name `weight_mu`).
    pub weight_mu: Tensor,
    /// Noise scale of the weights, `[out, in]`.
    pub weight_sigma: Tensor,
    /// Mean of the bias, `[out]`.
    pub bias_mu: Tensor,
    /// Noise scale of the bias, `[out]`.
    pub bias_sigma: Tensor,
    // (eps_in, eps_out); interior mutability so a forward pass can stay `&self` while
    // the owner resamples noise once per update (both the obs and next-obs passes of an
    // update see the same noise, as in the Rainbow reference).
    eps: RefCell<(Tensor, Tensor)>,
}

impl NoisyLinear {
    /// A layer from `in_dim` to `out_dim` under `p`: means uniform in ±1/sqrt(in_dim), sigmas
    /// `sigma0 / sqrt(in_dim)`, noise zero until reset.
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

    /// Applies the layer to `x` (`[batch, in]`): with `noise`, under the current noise (per
    /// input when it was drawn per input), otherwise with the mean weights only.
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

/// The layers a [`Torso`] config builds.
#[derive(Debug)]
pub(super) enum TorsoNet {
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

impl TorsoNet {
    /// The torso's layers under `torso_p` (`conv{i}` or `fc{i}`).
    pub(super) fn new(torso_p: &nn::Path, config: &ModelConfig) -> Self {
        match &config.torso {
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
                        torso_p / format!("conv{i}"),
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
                        torso_p / format!("fc{i}"),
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
        }
    }

    /// The float input for a uint8 or float observation (see [`QNetwork::input`]).
    pub(super) fn input(&self, obs: &Tensor) -> Tensor {
        match self {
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

    /// Flattened features of an input made by [`TorsoNet::input`].
    pub(super) fn features(&self, x: &Tensor) -> Tensor {
        // Scaling the input by s before a linear map equals scaling the map's weights by
        // s; the weights are far smaller than a batch of frames.
        let scaled = |w: &Tensor, s: f64| if s == 1.0 { w.shallow_clone() } else { w * s };
        match self {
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
    /// Builds the network's parameters under `root` after validating `config`.
    pub fn new(root: &nn::Path, config: &ModelConfig) -> Result<Self, ModelError> {
        config.validate()?;
        if config.head.actor_critic {
            return Err(ModelError::Invalid(
                "an actor-critic head has no Q-values: build it as an ActorCritic (algorithm = \"ppo\")".into(),
            ));
        }
        let features = config.feature_dim()?;
        let torso = TorsoNet::new(&(root / "torso"), config);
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

    /// The shape the network was built from.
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
        self.torso.input(obs)
    }

    /// Features of an input made by [`QNetwork::input`].
    pub fn features(&self, x: &Tensor) -> Tensor {
        self.torso.features(x)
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
