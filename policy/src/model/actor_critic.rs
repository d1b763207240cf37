//! The actor-critic network PPO trains and acts with: the Q-networks' torso, one shared
//! hidden layer, then policy logits over the action set and a scalar state value.
//!
//! Initialisation follows the PPO implementations seed 001 compares against (Stable-Baselines3,
//! CleanRL): orthogonal weights with gain sqrt(2) in the torso and the shared layer, 0.01 on
//! the policy output (near-uniform first policy, so early exploration is wide), 1 on the
//! value output, zero biases.

use tch::{Kind, Tensor, nn};

use super::ModelError;
use super::config::ModelConfig;
use super::net::TorsoNet;

/// What one forward pass of an [`ActorCritic`] produces.
#[derive(Debug)]
pub struct PolicyValue {
    /// Unnormalised log-probabilities `[batch, actions]`.
    pub logits: Tensor,
    /// State values `[batch]`.
    pub value: Tensor,
}

/// An actor-critic built from a [`ModelConfig`] whose head has `actor_critic` set.
#[derive(Debug)]
pub struct ActorCritic {
    config: ModelConfig,
    torso: TorsoNet,
    shared: Option<nn::Linear>,
    policy: nn::Linear,
    value: nn::Linear,
}

impl ActorCritic {
    /// Builds the parameters under `root` (`torso.*`, `head.shared`, `head.policy`,
    /// `head.value`) after validating `config`.
    pub fn new(root: &nn::Path, config: &ModelConfig) -> Result<Self, ModelError> {
        config.validate()?;
        if !config.head.actor_critic {
            return Err(ModelError::Invalid(
                "this model config has a Q head: set head.actor_critic = true for algorithm = \"ppo\"".into(),
            ));
        }
        let torso = TorsoNet::new(&(root / "torso"), config);
        let head = root / "head";
        let mut width = config.feature_dim()? as i64;
        let shared = (config.head.hidden > 0).then(|| {
            let l = nn::linear(
                &head / "shared",
                width,
                config.head.hidden as i64,
                Default::default(),
            );
            width = config.head.hidden as i64;
            l
        });
        let policy = nn::linear(
            &head / "policy",
            width,
            config.num_actions as i64,
            Default::default(),
        );
        let value = nn::linear(&head / "value", width, 1, Default::default());
        let mut net = Self {
            config: config.clone(),
            torso,
            shared,
            policy,
            value,
        };
        net.orthogonal_init()?;
        Ok(net)
    }

    fn orthogonal_init(&mut self) -> Result<(), ModelError> {
        let hidden = 2f64.sqrt();
        let mut layers: Vec<(&mut Tensor, Option<&mut Tensor>, f64)> = Vec::new();
        match &mut self.torso {
            TorsoNet::Conv { convs, .. } => {
                for (c, _) in convs.iter_mut() {
                    layers.push((&mut c.ws, c.bs.as_mut(), hidden));
                }
            }
            TorsoNet::Mlp { layers: fcs, .. } => {
                for l in fcs.iter_mut() {
                    layers.push((&mut l.ws, l.bs.as_mut(), hidden));
                }
            }
        }
        if let Some(s) = &mut self.shared {
            layers.push((&mut s.ws, s.bs.as_mut(), hidden));
        }
        layers.push((&mut self.policy.ws, self.policy.bs.as_mut(), 0.01));
        layers.push((&mut self.value.ws, self.value.bs.as_mut(), 1.0));
        tch::no_grad(|| {
            for (w, b, gain) in layers {
                let q = nn::f_init(
                    nn::Init::Orthogonal { gain },
                    &w.size(),
                    w.device(),
                    Kind::Float,
                )?;
                // tch returns conv kernels' orthogonal matrix flattened to
                // [out, in x kh x kw]; the kernel keeps its own shape.
                w.f_copy_(&q.f_view(w.size().as_slice())?)?;
                if let Some(b) = b {
                    let _ = b.f_zero_()?;
                }
            }
            Ok(())
        })
    }

    /// The shape the network was built from.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The float input for a `[batch, stack, height, width]` observation (uint8 or float);
    /// convert once when several passes share an observation.
    pub fn input(&self, obs: &Tensor) -> Tensor {
        self.torso.input(obs)
    }

    /// Logits and values of an observation batch.
    pub fn forward(&self, obs: &Tensor) -> PolicyValue {
        self.forward_input(&self.input(obs))
    }

    /// [`ActorCritic::forward`] on an input made by [`ActorCritic::input`].
    pub fn forward_input(&self, x: &Tensor) -> PolicyValue {
        let mut f = self.torso.features(x);
        if let Some(s) = &self.shared {
            f = f.apply(s).relu();
        }
        PolicyValue {
            logits: f.apply(&self.policy),
            value: f.apply(&self.value).squeeze_dim(-1),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use warpzone_common::batch::ObsShape;

    #[test]
    fn the_nature_cnn_actor_critic_builds_with_orthogonal_kernels() {
        let obs = ObsShape {
            stack: 4,
            height: 84,
            width: 84,
        };
        let cfg = ModelConfig::nature(obs, 7).into_actor_critic(512);
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let net = ActorCritic::new(&vs.root(), &cfg).unwrap();
        let out = net.forward(&Tensor::zeros(
            [2, 4, 84, 84],
            (Kind::Uint8, tch::Device::Cpu),
        ));
        assert_eq!(out.logits.size(), [2, 7]);
        assert_eq!(out.value.size(), [2]);
        // The first kernel, flattened to [32, 4 x 8 x 8], has orthonormal rows times sqrt 2.
        let TorsoNet::Conv { convs, .. } = &net.torso else {
            panic!("a conv torso")
        };
        let w = convs[0].0.ws.view([32, -1]);
        let gram = w.matmul(&w.tr());
        let eye = Tensor::eye(32, (Kind::Float, tch::Device::Cpu)) * 2.0;
        let err = (gram - eye).abs().max().double_value(&[]);
        assert!(
            err < 1e-4,
            "first kernel is not orthogonal: max error {err}"
        );
    }
}
