//! Adam with inspectable state (for bit-identical checkpoints), global-norm gradient
//! clipping and target-network updates. tch's built-in optimizer hides its moment
//! buffers, which a resumable checkpoint must contain.

use tch::{Kind, Tensor, nn};

use crate::config::OptimizerConfig;

/// Why an optimizer step or restore failed.
#[derive(Debug, thiserror::Error)]
pub enum OptimError {
    /// A libtorch operation failed.
    #[error("libtorch failed in the optimizer: {0}")]
    Torch(#[from] tch::TchError),
    /// A checkpoint lacks the named moment buffer (it was written for a different
    /// network).
    #[error("checkpoint lacks optimizer tensor {0:?}: it was written for a different network")]
    Missing(String),
    /// A checkpoint's moment buffer has another dtype or shape than the parameter's.
    #[error(
        "checkpoint optimizer tensor {name:?} is {found}, the network needs f32 {expected:?}: the file is damaged or was written for a different network"
    )]
    Mismatch {
        /// The tensor's name in the checkpoint.
        name: String,
        /// The parameter's shape.
        expected: Vec<i64>,
        /// The stored dtype and shape.
        found: String,
    },
}

/// Adam (Kingma and Ba 2015) on PyTorch's semantics (bias-corrected moments, eps added to
/// the bias-corrected sqrt(v)), arranged so that an update allocates nothing and makes
/// as few passes over the parameters as tch's operators allow: every large temporary
/// lives in a per-parameter scratch buffer, because a fresh multi-megabyte buffer per
/// update costs page faults on CPU.
#[derive(Debug)]
pub struct Adam {
    names: Vec<String>,
    params: Vec<Tensor>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    scratch: Vec<Tensor>,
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
        let scratch = vars.iter().map(|(_, t)| t.empty_like()).collect();
        let (names, params) = vars.into_iter().unzip();
        Self {
            names,
            params,
            m,
            v,
            scratch,
            step: 0,
            cfg: cfg.clone(),
        }
    }

    /// Gradients of `loss` with respect to the parameters, in parameter order, as fresh
    /// tensors (undefined for a parameter the loss does not depend on). Nothing is
    /// accumulated into `.grad`, so there is no zeroing pass and no accumulation pass,
    /// as with PyTorch's `zero_grad(set_to_none=True)`.
    pub fn gradients(&self, loss: &Tensor) -> Result<Vec<Tensor>, OptimError> {
        Ok(Tensor::f_run_backward(&[loss], &self.params, false, false)?)
    }

    /// Scales `grads` so their global L2 norm is at most `max`; returns the norm before
    /// clipping as a device scalar (no host sync).
    pub fn clip_grad_norm(&self, grads: &mut [Tensor], max: f64) -> Result<Tensor, OptimError> {
        let norms: Vec<Tensor> = grads
            .iter()
            .filter(|g| g.defined())
            .map(|g| g.f_norm())
            .collect::<Result<_, _>>()?;
        if norms.is_empty() {
            return Ok(Tensor::zeros([], (Kind::Float, tch::Device::Cpu)));
        }
        let total = Tensor::f_stack(&norms, 0)?.f_norm()?;
        // As PyTorch: coefficient max / (norm + 1e-6) clamped to 1, applied on the device
        // so the training thread does not wait for the norm.
        let coef = (max / (&total + 1e-6)).f_clamp_max(1.0)?;
        for g in grads.iter_mut().filter(|g| g.defined()) {
            let _ = g.f_mul_(&coef)?;
        }
        Ok(total)
    }

    /// One Adam step with `grads` (from [`Adam::gradients`], in parameter order).
    pub fn step(&mut self, grads: &[Tensor]) -> Result<(), OptimError> {
        self.step += 1;
        let (b1, b2) = (self.cfg.beta1, self.cfg.beta2);
        let t = self.step.min(i32::MAX as u64) as i32;
        let bc1 = 1.0 - b1.powi(t);
        let bc2_sqrt = (1.0 - b2.powi(t)).sqrt();
        // p -= lr / bc1 * m / (sqrt(v) / bc2_sqrt + eps), with bc2_sqrt moved out of the
        // denominator so that no pass divides by it:
        // p += m / d with d = -(sqrt(v) + eps * bc2_sqrt) / (lr * bc2_sqrt / bc1).
        let eps = self.cfg.eps * bc2_sqrt;
        let neg_inv_step = -bc1 / (self.cfg.lr_at(self.step) * bc2_sqrt);
        tch::no_grad(|| -> Result<(), tch::TchError> {
            let state = self.params.iter_mut().zip(&mut self.m).zip(&mut self.v);
            for ((((p, m), v), d), g) in state.zip(&mut self.scratch).zip(grads) {
                if !g.defined() {
                    continue;
                }
                let _ = m.f_lerp_(g, 1.0 - b1)?;
                let _ = g.f_mul_out(d, g)?;
                let _ = v.f_lerp_(&*d, 1.0 - b2)?;
                let _ = v.f_sqrt_out(d)?;
                let _ = d.f_add_scalar_(eps)?;
                let _ = d.f_mul_scalar_(neg_inv_step)?;
                let _ = p.f_addcdiv_(m, d)?;
            }
            Ok(())
        })?;
        Ok(())
    }

    /// Optimizer steps taken (the bias-correction count).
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

    /// Restores moment buffers (`adam.m.<param>`, `adam.v.<param>`) and the step count
    /// from a checkpoint. Each tensor must be f32 with its parameter's shape: the bytes
    /// come from a file, and a tensor of another dtype or size would be read past its end.
    pub fn restore(
        &mut self,
        step: u64,
        st: &safetensors::SafeTensors<'_>,
    ) -> Result<(), OptimError> {
        for (i, n) in self.names.iter().enumerate() {
            for (kind, buf) in [("m", &mut self.m[i]), ("v", &mut self.v[i])] {
                let key = format!("adam.{kind}.{n}");
                let view = st
                    .tensor(&key)
                    .map_err(|_| OptimError::Missing(key.clone()))?;
                let expected = buf.size();
                let shape: Vec<i64> = view.shape().iter().map(|&d| d as i64).collect();
                if view.dtype() != safetensors::Dtype::F32 || shape != expected {
                    return Err(OptimError::Mismatch {
                        name: key,
                        found: format!("{:?} {shape:?}", view.dtype()),
                        expected,
                    });
                }
                let src = Tensor::f_from_data_size(view.data(), &shape, Kind::Float)?;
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
