//! The shape of a Q-network: torso, head options, observation and action counts. Plain
//! serde data, validated before any tensor is built; it travels with the weights as JSON
//! so a receiver can refuse weights for another network.

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};
use warpzone_common::batch::ObsShape;

use super::ModelError;

/// One conv layer: `channels` filters of `kernel` x `kernel`, stride `stride`, ReLU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConvLayer {
    /// Output channels (filters).
    pub channels: usize,
    /// Kernel side, in pixels.
    pub kernel: usize,
    /// Stride, in pixels.
    pub stride: usize,
}

/// Feature extractor on the uint8 observation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Torso {
    /// Conv layers on `[stack, height, width]` frames, then flatten.
    Conv {
        /// Conv layers, input first.
        layers: Vec<ConvLayer>,
        /// Factor the uint8 input is multiplied by first (1/255 maps it to [0, 1]).
        input_scale: f32,
    },
    /// Fully connected ReLU layers on the flattened observation (the tiles grid).
    Mlp {
        /// Units of each hidden layer, input first; empty passes the input through.
        hidden: Vec<usize>,
        /// Factor the uint8 input is multiplied by first.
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
    /// Number of support points.
    pub atoms: usize,
    /// Lowest support point (return).
    pub v_min: f32,
    /// Highest support point (return).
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
    /// Policy logits and a state value instead of Q-values (PPO's actor-critic): one
    /// `hidden` layer shared by both outputs, none of the Q-head options. Left out of the
    /// JSON when false, so Q-network configs keep the form their weights were saved with.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub actor_critic: bool,
}

/// A Q-network's full shape. Travels with the weights as JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Shape of one stacked uint8 observation.
    pub obs: ObsShape,
    /// Number of discrete actions (Q outputs).
    pub num_actions: usize,
    /// Feature extractor.
    pub torso: Torso,
    /// Output head.
    pub head: HeadConfig,
}

fn plain_head(hidden: usize) -> HeadConfig {
    HeadConfig {
        hidden,
        dueling: false,
        noisy: None,
        distributional: None,
        actor_critic: false,
    }
}

impl ModelConfig {
    /// The Nature CNN: 3 conv layers and a 512-unit layer, plain head.
    pub fn nature(obs: ObsShape, num_actions: usize) -> Self {
        Self {
            obs,
            num_actions,
            torso: Torso::Conv {
                layers: nature_layers(),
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
                layers: seed_layers(),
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

    /// This shape with an actor-critic head (logits and a value on one `hidden` layer)
    /// in place of the Q head.
    pub fn into_actor_critic(mut self, hidden: usize) -> Self {
        self.head = HeadConfig {
            actor_critic: true,
            ..plain_head(hidden)
        };
        self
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

    /// Checks the network can be built: a non-empty obs, at least one action, no 0-unit MLP
    /// layer, conv layers that fit the frame, a positive noisy `sigma0`, and at least 2 C51
    /// atoms with `v_min < v_max`; [`ModelError::Invalid`] says what is wrong.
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
        if self.head.actor_critic
            && (self.head.dueling
                || self.head.noisy.is_some()
                || self.head.distributional.is_some())
        {
            return Err(ModelError::Invalid(
                "an actor-critic head takes none of dueling, noisy or distributional: drop them for algorithm = \"ppo\"".into(),
            ));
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

/// Layers of the Nature CNN (Mnih et al. 2015).
pub fn nature_layers() -> Vec<ConvLayer> {
    vec![
        ConvLayer {
            channels: 32,
            kernel: 8,
            stride: 4,
        },
        ConvLayer {
            channels: 64,
            kernel: 4,
            stride: 2,
        },
        ConvLayer {
            channels: 64,
            kernel: 3,
            stride: 1,
        },
    ]
}

/// Layers of the DQN-vs-NEAT seed's CNN: the Nature CNN with 128 filters in the third layer.
pub fn seed_layers() -> Vec<ConvLayer> {
    let mut layers = nature_layers();
    layers[2].channels = 128;
    layers
}
