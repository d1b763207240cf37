//! Adam with inspectable state (for bit-identical checkpoints), global-norm gradient
//! clipping and target-network updates. tch's built-in optimizer hides its moment
//! buffers, which a resumable checkpoint must contain.

use tch::{Kind, Tensor, nn};

use crate::config::OptimizerConfig;

#[derive(Debug, thiserror::Error)]
pub enum OptimError {
    #[error("libtorch failed in the optimizer: {0}")]
    Torch(#[from] tch::TchError),
    #[error("checkpoint lacks optimizer tensor {0:?}: it was written for a different network")]
    Missing(String),
}

/// Adam (Kingma and Ba 2015), the same arithmetic as PyTorch's single-tensor Adam.
#[derive(Debug)]
pub struct Adam {
    names: Vec<String>,
    params: Vec<Tensor>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    step: u64,
    cfg: OptimizerConfig,
}

impl Adam {
    /// Optimises every trainable variable of `vs`, in name order (deterministic).
    pub fn new(vs: &nn::VarStore, cfg: &OptimizerConfig) -> Self {
        let mut vars: Vec<(String, Tensor)> = vs
            .variables()
            .into_iter()
            .filter(|(_, t)| t.requires_grad())
            .collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let m = vars.iter().map(|(_, t)| t.zeros_like()).collect();
        let v = vars.iter().map(|(_, t)| t.zeros_like()).collect();
        let (names, params) = vars.into_iter().unzip();
        Self {
            names,
            params,
            m,
            v,
            step: 0,
            cfg: cfg.clone(),
        }
    }

    pub fn zero_grad(&mut self) {
        for p in &mut self.params {
            p.zero_grad();
        }
    }

    /// Scales gradients so their global L2 norm is at most `max`; returns the norm
    /// before clipping as a device scalar (no host sync).
    pub fn clip_grad_norm(&mut self, max: f64) -> Tensor {
        let grads: Vec<Tensor> = self
            .params
            .iter()
            .map(|p| p.grad())
            .filter(|g| g.defined())
            .collect();
        if grads.is_empty() {
            return Tensor::zeros([], (Kind::Float, tch::Device::Cpu));
        }
        let norms: Vec<Tensor> = grads.iter().map(|g| g.norm()).collect();
        let total = Tensor::stack(&norms, 0).norm();
        // As PyTorch: coefficient max / (norm + 1e-6) clamped to 1, applied on the device
        // so the training thread does not wait for the norm.
        let coef = (max / (&total + 1e-6)).clamp_max(1.0);
        tch::no_grad(|| {
            for mut g in grads {
                let _ = g.g_mul_(&coef);
            }
        });
        total
    }

    /// One Adam step on the current gradients.
    pub fn step(&mut self) {
        self.step += 1;
        let (b1, b2) = (self.cfg.beta1, self.cfg.beta2);
        let bc1 = 1.0 - b1.powi(self.step.min(i32::MAX as u64) as i32);
        let bc2_sqrt = (1.0 - b2.powi(self.step.min(i32::MAX as u64) as i32)).sqrt();
        let step_size = self.cfg.lr / bc1;
        tch::no_grad(|| {
            for ((p, m), v) in self.params.iter_mut().zip(&mut self.m).zip(&mut self.v) {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let _ = m.lerp_(&g, 1.0 - b1);
                let _ = v.g_mul_scalar_(b2);
                let _ = v.addcmul_(&(&g * (1.0 - b2)), &g);
                let mut denom = v.sqrt() / bc2_sqrt;
                let _ = denom.g_add_scalar_(self.cfg.eps);
                let _ = p.addcdiv_(&(&*m * -step_size), &denom);
            }
        });
    }

    pub fn step_count(&self) -> u64 {
        self.step
    }

    /// Moment buffers by checkpoint name (`adam.m.<param>`, `adam.v.<param>`).
    pub fn state(&self) -> Vec<(String, &Tensor)> {
        let mut out = Vec::with_capacity(self.names.len() * 2);
        for (i, n) in self.names.iter().enumerate() {
            out.push((format!("adam.m.{n}"), &self.m[i]));
            out.push((format!("adam.v.{n}"), &self.v[i]));
        }
        out
    }

    /// Restores moment buffers and the step count.
    pub fn restore(
        &mut self,
        step: u64,
        mut get: impl FnMut(&str) -> Option<Tensor>,
    ) -> Result<(), OptimError> {
        for (i, n) in self.names.iter().enumerate() {
            for (kind, buf) in [("m", &mut self.m[i]), ("v", &mut self.v[i])] {
                let key = format!("adam.{kind}.{n}");
                let src = get(&key).ok_or_else(|| OptimError::Missing(key.clone()))?;
                tch::no_grad(|| buf.f_copy_(&src))?;
            }
        }
        self.step = step;
        Ok(())
    }
}

/// target <- online (hard sync).
pub fn hard_sync(target: &mut nn::VarStore, online: &nn::VarStore) -> Result<(), tch::TchError> {
    target.copy(online)
}

/// target <- (1 - tau) target + tau online.
pub fn polyak_sync(target: &nn::VarStore, online: &nn::VarStore, tau: f64) {
    let src = online.variables();
    tch::no_grad(|| {
        for (name, mut t) in target.variables() {
            if let Some(s) = src.get(&name) {
                let _ = t.lerp_(s, tau);
            }
        }
    });
}
