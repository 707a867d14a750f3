//! AdamW with global gradient-norm clipping, computed in plain Rust.
//!
//! candle's AdamW issues about ten tensor ops per parameter per step, each costing
//! microseconds on tiny tensors; here each parameter costs two copies and one fused loop.
//! The moments are ordinary vectors, so they are saved with a checkpoint and a resumed run
//! continues exactly.

use crate::{AgentError, Result};
use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor, Var};
use std::collections::HashMap;

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamWConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
}

impl Default for AdamWConfig {
    fn default() -> Self {
        AdamWConfig {
            lr: 3e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
        }
    }
}

pub struct AdamW {
    vars: Vec<(String, Var)>,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    t: u64,
    pub config: AdamWConfig,
}

impl AdamW {
    pub fn new(vars: Vec<(String, Var)>, config: AdamWConfig) -> AdamW {
        let m = vars.iter().map(|(_, v)| vec![0.0; v.elem_count()]).collect::<Vec<_>>();
        AdamW {
            v: m.clone(),
            m,
            vars,
            t: 0,
            config,
        }
    }

    pub fn steps(&self) -> u64 {
        self.t
    }

    /// One update from `grads`. When `max_grad_norm` is set, all gradients are scaled
    /// together so that their global L2 norm is at most that. Returns the norm before
    /// clipping. Parameters without a gradient are left alone.
    pub fn step(&mut self, grads: &GradStore, max_grad_norm: Option<f64>) -> Result<f64> {
        let mut flat: Vec<Option<Vec<f32>>> = Vec::with_capacity(self.vars.len());
        let mut sq = 0.0f64;
        for (_, var) in &self.vars {
            let g = match grads.get(var.as_tensor()) {
                Some(g) => Some(g.flatten_all()?.to_vec1::<f32>()?),
                None => None,
            };
            if let Some(g) = &g {
                sq += g.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>();
            }
            flat.push(g);
        }
        let norm = sq.sqrt();
        if !norm.is_finite() {
            return Err(AgentError::Diverged(format!("gradient norm is {norm}")));
        }
        let scale = match max_grad_norm {
            Some(max) if norm > max => (max / (norm + 1e-6)) as f32,
            _ => 1.0,
        };
        self.t += 1;
        let c = self.config;
        let (b1, b2) = (c.beta1 as f32, c.beta2 as f32);
        let bias1 = 1.0 - c.beta1.powi(self.t as i32);
        let bias2 = 1.0 - c.beta2.powi(self.t as i32);
        let step_size = (c.lr / bias1) as f32;
        let bias2_sqrt = bias2.sqrt() as f32;
        let decay = (1.0 - c.lr * c.weight_decay) as f32;
        let eps = c.eps as f32;
        for (i, g) in flat.into_iter().enumerate() {
            let Some(g) = g else { continue };
            let var = &self.vars[i].1;
            let mut theta = var.flatten_all()?.to_vec1::<f32>()?;
            let (m, v) = (&mut self.m[i], &mut self.v[i]);
            crate::numerics::simd::vectorized(
                #[inline(always)]
                || {
                    for j in 0..theta.len() {
                        let gj = g[j] * scale;
                        m[j] = b1 * m[j] + (1.0 - b1) * gj;
                        v[j] = b2 * v[j] + (1.0 - b2) * gj * gj;
                        theta[j] = theta[j] * decay - step_size * m[j] / (v[j].sqrt() / bias2_sqrt + eps);
                    }
                },
            );
            var.set(&Tensor::from_vec(theta, var.shape(), &Device::Cpu)?)?;
        }
        Ok(norm)
    }

    /// The moments and step count as named tensors, for checkpoints; `tag` tells apart
    /// several optimizers saved into one file.
    pub fn state(&self, tag: &str) -> Result<HashMap<String, Tensor>> {
        let mut out = HashMap::new();
        for (i, (name, var)) in self.vars.iter().enumerate() {
            out.insert(
                format!("adam_m.{name}"),
                Tensor::from_slice(&self.m[i], var.shape(), &Device::Cpu)?,
            );
            out.insert(
                format!("adam_v.{name}"),
                Tensor::from_slice(&self.v[i], var.shape(), &Device::Cpu)?,
            );
        }
        out.insert(
            format!("adam_t.{tag}"),
            Tensor::from_slice(&[self.t as f64], 1, &Device::Cpu)?,
        );
        Ok(out)
    }

    /// Restores what [`AdamW::state`] saved.
    pub fn load_state(&mut self, state: &HashMap<String, Tensor>, tag: &str) -> Result<()> {
        let missing = |k: &str| AgentError::Config(format!("optimizer state lacks `{k}`"));
        for (i, (name, var)) in self.vars.iter().enumerate() {
            for (prefix, dst) in [("adam_m", &mut self.m[i]), ("adam_v", &mut self.v[i])] {
                let key = format!("{prefix}.{name}");
                let t = state.get(&key).ok_or_else(|| missing(&key))?;
                if t.elem_count() != var.elem_count() {
                    return Err(AgentError::Config(format!(
                        "optimizer state `{key}` has the wrong size"
                    )));
                }
                *dst = t.flatten_all()?.to_vec1::<f32>()?;
            }
        }
        let key = format!("adam_t.{tag}");
        let t = state.get(&key).ok_or_else(|| missing(&key))?;
        self.t = t.flatten_all()?.to_vec1::<f64>()?.first().copied().unwrap_or(0.0) as u64;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::nn::Params;

    #[test]
    fn minimises_a_quadratic_and_clips_the_gradient_norm() {
        let mut p = Params::new(0);
        let x = p.tensor("x", &[3], |_| 5.0).unwrap();
        let mut opt = AdamW::new(
            p.vars(),
            AdamWConfig {
                lr: 0.1,
                ..Default::default()
            },
        );
        let mut first_norm = 0.0;
        for i in 0..300 {
            let loss = x.sqr().unwrap().sum_all().unwrap();
            let norm = opt.step(&loss.backward().unwrap(), Some(1.0)).unwrap();
            if i == 0 {
                first_norm = norm;
            }
        }
        // d/dx Σx² at x = 5: 10 per entry, norm 10·√3.
        assert!((first_norm - 10.0 * 3f64.sqrt()).abs() < 1e-4);
        let left: Vec<f32> = x.to_vec1().unwrap();
        assert!(left.iter().all(|v| v.abs() < 0.05), "{left:?}");
        assert_eq!(opt.steps(), 300);
    }
}
