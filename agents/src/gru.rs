//! A GRU whose gate arithmetic is one fused op per time step.
//!
//! r = σ(x_r + h_r), z = σ(x_z + h_z), n = tanh(x_n + r ⊙ h_n), h' = (1 − z) ⊙ n + z ⊙ h,
//! with x_* = W_i x + b_i (computed for the whole sequence in one matmul) and
//! h_* = W_h h + b_h. Built from candle primitives a step is about fifteen small ops;
//! fused it is a matmul, a bias add and one pass over the gates, and the backward pass
//! is hand-written in the same way.

use crate::nn::Params;
use crate::Result;
use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};
use rand::Rng;

struct GruCell;

fn slice<'a>(s: &'a CpuStorage, l: &Layout) -> candle_core::Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        _ => Err(candle_core::Error::Msg("gru-cell: inputs must be contiguous f32".into())),
    }
}

#[inline]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

impl CustomOp3 for GruCell {
    fn name(&self) -> &'static str {
        "gru-cell"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (xg, hg, h) = (slice(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?);
        let hidden = *l3.dims().last().unwrap_or(&0);
        if hidden == 0 || xg.len() != 3 * h.len() || hg.len() != xg.len() {
            return Err(candle_core::Error::Msg("gru-cell: shape mismatch".into()));
        }
        let mut out = vec![0.0f32; h.len()];
        for (b, o) in out.chunks_exact_mut(hidden).enumerate() {
            let (x, g, hp) = (&xg[3 * hidden * b..], &hg[3 * hidden * b..], &h[hidden * b..]);
            for j in 0..hidden {
                let r = sigmoid(x[j] + g[j]);
                let z = sigmoid(x[hidden + j] + g[hidden + j]);
                let n = (x[2 * hidden + j] + r * g[2 * hidden + j]).tanh();
                o[j] = (1.0 - z) * n + z * hp[j];
            }
        }
        Ok((CpuStorage::F32(out), l3.shape().clone()))
    }

    fn bwd(
        &self,
        xg: &Tensor,
        hg: &Tensor,
        h: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let hidden = *h.dims().last().unwrap_or(&0);
        let (xv, gv, hv) = (xg.flatten_all()?.to_vec1::<f32>()?, hg.flatten_all()?.to_vec1::<f32>()?, h.flatten_all()?.to_vec1::<f32>()?);
        let dy = grad.flatten_all()?.to_vec1::<f32>()?;
        let mut dx = vec![0.0f32; xv.len()];
        let mut dg = vec![0.0f32; xv.len()];
        let mut dh = vec![0.0f32; hv.len()];
        for b in 0..hv.len() / hidden {
            let (o3, o1) = (3 * hidden * b, hidden * b);
            for j in 0..hidden {
                let (ir, iz, inn) = (o3 + j, o3 + hidden + j, o3 + 2 * hidden + j);
                let r = sigmoid(xv[ir] + gv[ir]);
                let z = sigmoid(xv[iz] + gv[iz]);
                let n = (xv[inn] + r * gv[inn]).tanh();
                let d = dy[o1 + j];
                let d_pre_n = d * (1.0 - z) * (1.0 - n * n);
                let d_pre_z = d * (hv[o1 + j] - n) * z * (1.0 - z);
                let d_pre_r = d_pre_n * gv[inn] * r * (1.0 - r);
                dx[ir] = d_pre_r;
                dx[iz] = d_pre_z;
                dx[inn] = d_pre_n;
                dg[ir] = d_pre_r;
                dg[iz] = d_pre_z;
                dg[inn] = d_pre_n * r;
                dh[o1 + j] = d * z;
            }
        }
        let dev = h.device();
        Ok((
            Some(Tensor::from_vec(dx, xg.shape(), dev)?),
            Some(Tensor::from_vec(dg, hg.shape(), dev)?),
            Some(Tensor::from_vec(dh, h.shape(), dev)?),
        ))
    }
}

/// One GRU update from precomputed input gates `xg = W_i x + b_i` and hidden gates
/// `hg = W_h h + b_h` (both `[B, 3H]`, gate order r, z, n) and the previous state `h`.
pub fn gru_cell(xg: &Tensor, hg: &Tensor, h: &Tensor) -> Result<Tensor> {
    Ok(xg.contiguous()?.apply_op3(&hg.contiguous()?, &h.contiguous()?, GruCell)?)
}

/// A single-layer GRU.
#[derive(Clone, Debug)]
pub struct Gru {
    w_ih: Tensor,
    b_ih: Tensor,
    w_hh: Tensor,
    b_hh: Tensor,
    pub inputs: usize,
    pub hidden: usize,
}

impl Gru {
    /// Weights uniform in ±1/√H (the usual GRU initialisation).
    pub fn new(p: &mut Params, name: &str, inputs: usize, hidden: usize) -> Result<Gru> {
        let k = 1.0 / (hidden as f32).sqrt();
        let mut u = |r: &mut rand_chacha::ChaCha8Rng| r.random_range(-k..=k);
        Ok(Gru {
            w_ih: p.tensor(&format!("{name}.w_ih"), &[3 * hidden, inputs], &mut u)?,
            b_ih: p.tensor(&format!("{name}.b_ih"), &[3 * hidden], &mut u)?,
            w_hh: p.tensor(&format!("{name}.w_hh"), &[3 * hidden, hidden], &mut u)?,
            b_hh: p.tensor(&format!("{name}.b_hh"), &[3 * hidden], &mut u)?,
            inputs,
            hidden,
        })
    }

    /// Input gates for a whole `[B, T, inputs]` sequence in one matmul: `[B, T, 3H]`.
    pub fn input_gates(&self, x: &Tensor) -> Result<Tensor> {
        let (b, t, i) = x.dims3()?;
        let g = x.reshape((b * t, i))?.matmul(&self.w_ih.t()?)?.broadcast_add(&self.b_ih)?;
        Ok(g.reshape((b, t, 3 * self.hidden))?)
    }

    /// One step from input gates `[B, 3H]` and state `[B, H]`.
    pub fn step_gates(&self, xg: &Tensor, h: &Tensor) -> Result<Tensor> {
        let hg = h.matmul(&self.w_hh.t()?)?.broadcast_add(&self.b_hh)?;
        gru_cell(xg, &hg, h)
    }

    /// One step from a raw input `[B, inputs]`.
    pub fn step(&self, x: &Tensor, h: &Tensor) -> Result<Tensor> {
        let xg = x.matmul(&self.w_ih.t()?)?.broadcast_add(&self.b_ih)?;
        self.step_gates(&xg, h)
    }

    /// Runs a `[B, T, inputs]` sequence from the zero state; returns `[B, T, H]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, t, _) = x.dims3()?;
        let gates = self.input_gates(x)?;
        let mut h = Tensor::zeros((b, self.hidden), candle_core::DType::F32, x.device())?;
        let mut outs = Vec::with_capacity(t);
        for k in 0..t {
            h = self.step_gates(&gates.narrow(1, k, 1)?.squeeze(1)?, &h)?;
            outs.push(h.clone());
        }
        Ok(Tensor::stack(&outs, 1)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    /// The same cell from candle primitives.
    fn reference(xg: &Tensor, hg: &Tensor, h: &Tensor, hidden: usize) -> candle_core::Result<Tensor> {
        let part = |t: &Tensor, i: usize| t.narrow(1, i * hidden, hidden);
        let r = candle_nn::ops::sigmoid(&(part(xg, 0)? + part(hg, 0)?)?)?;
        let z = candle_nn::ops::sigmoid(&(part(xg, 1)? + part(hg, 1)?)?)?;
        let n = (part(xg, 2)? + (&r * part(hg, 2)?)?)?.tanh()?;
        ((z.ones_like()? - &z)? * n)? + (z * h)?
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    #[test]
    fn fused_cell_matches_the_reference_forward_and_backward() {
        let dev = Device::Cpu;
        let var = |shape: (usize, usize)| Var::from_tensor(&Tensor::randn(0f32, 1.0, shape, &dev).unwrap()).unwrap();
        let (xg, hg, h) = (var((3, 12)), var((3, 12)), var((3, 4)));
        let w = Tensor::randn(0f32, 1.0, (3, 4), &dev).unwrap();
        let fused = gru_cell(&xg, &hg, &h).unwrap();
        let plain = reference(&xg, &hg, &h, 4).unwrap();
        assert!(max_diff(&fused, &plain) < 1e-6);
        let gf = (fused * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let gp = (plain * &w).unwrap().sum_all().unwrap().backward().unwrap();
        for v in [&xg, &hg, &h] {
            let d = max_diff(gf.get(v.as_tensor()).unwrap(), gp.get(v.as_tensor()).unwrap());
            assert!(d < 1e-5, "gradient differs by {d}");
        }
    }

    #[test]
    fn sequence_forward_equals_stepping() {
        let mut p = Params::new(1);
        let gru = Gru::new(&mut p, "g", 3, 5).unwrap();
        let x = Tensor::randn(0f32, 1.0, (2, 4, 3), &Device::Cpu).unwrap();
        let seq = gru.forward(&x).unwrap();
        let mut h = Tensor::zeros((2, 5), candle_core::DType::F32, &Device::Cpu).unwrap();
        for t in 0..4 {
            h = gru.step(&x.narrow(1, t, 1).unwrap().squeeze(1).unwrap(), &h).unwrap();
            assert!(max_diff(&h, &seq.narrow(1, t, 1).unwrap().squeeze(1).unwrap()) < 1e-6);
        }
    }
}
