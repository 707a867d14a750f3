//! A GRU whose gate arithmetic is one fused op per time step.
//!
//! r = σ(x_r + h_r), z = σ(x_z + h_z), n = tanh(x_n + r ⊙ h_n), h' = (1 − z) ⊙ n + z ⊙ h,
//! with x_* = W_i x + b_i (computed for the whole sequence in one matmul) and
//! h_* = W_h h + b_h. Built from candle primitives a step is about fifteen small ops;
//! fused it is a matmul, a bias add and one pass over the gates, and the backward pass
//! is hand-written in the same way.

use crate::fused::contiguous_f32;
use crate::nn::Params;
use crate::Result;
use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};
use rand::Rng;

struct GruCell;

#[inline]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// One unit of the update from its input gates `x`, hidden gates `g` and hidden-gate
/// biases `b` (zeros when `g` already includes them), and the previous state: (r, z, n, h').
#[inline]
fn unit(x: [f32; 3], g: [f32; 3], b: [f32; 3], h: f32) -> (f32, f32, f32, f32) {
    let r = sigmoid(x[0] + g[0] + b[0]);
    let z = sigmoid(x[1] + g[1] + b[1]);
    let n = (x[2] + r * (g[2] + b[2])).tanh();
    (r, z, n, (1.0 - z) * n + z * h)
}

/// Backward of one unit for upstream gradient `d`: writes the pre-activation gradients of
/// the input gates (`dx`) and hidden gates (`dg`) at `idx` (r, z, n positions) and
/// returns the direct gradient into the previous state.
#[inline]
#[allow(clippy::too_many_arguments)]
fn unit_backward(
    x: [f32; 3],
    g: [f32; 3],
    b: [f32; 3],
    h: f32,
    d: f32,
    idx: [usize; 3],
    dx: &mut [f32],
    dg: &mut [f32],
) -> f32 {
    let (r, z, n, _) = unit(x, g, b, h);
    let d_pre_n = d * (1.0 - z) * (1.0 - n * n);
    let d_pre_z = d * (h - n) * z * (1.0 - z);
    let d_pre_r = d_pre_n * (g[2] + b[2]) * r * (1.0 - r);
    dx[idx[0]] = d_pre_r;
    dx[idx[1]] = d_pre_z;
    dx[idx[2]] = d_pre_n;
    dg[idx[0]] = d_pre_r;
    dg[idx[1]] = d_pre_z;
    dg[idx[2]] = d_pre_n * r;
    d * z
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
        let (xg, hg, h) = (
            contiguous_f32(s1, l1, self.name())?,
            contiguous_f32(s2, l2, self.name())?,
            contiguous_f32(s3, l3, self.name())?,
        );
        let hidden = *l3.dims().last().unwrap_or(&0);
        if hidden == 0 || xg.len() != 3 * h.len() || hg.len() != xg.len() {
            return Err(candle_core::Error::Msg("gru-cell: shape mismatch".into()));
        }
        let mut out = vec![0.0f32; h.len()];
        for (b, o) in out.chunks_exact_mut(hidden).enumerate() {
            let (x, g, hp) = (&xg[3 * hidden * b..], &hg[3 * hidden * b..], &h[hidden * b..]);
            for j in 0..hidden {
                let (k1, k2) = (hidden + j, 2 * hidden + j);
                o[j] = unit([x[j], x[k1], x[k2]], [g[j], g[k1], g[k2]], [0.0; 3], hp[j]).3;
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
        let (xv, gv, hv) = (
            xg.flatten_all()?.to_vec1::<f32>()?,
            hg.flatten_all()?.to_vec1::<f32>()?,
            h.flatten_all()?.to_vec1::<f32>()?,
        );
        let dy = grad.flatten_all()?.to_vec1::<f32>()?;
        let mut dx = vec![0.0f32; xv.len()];
        let mut dg = vec![0.0f32; xv.len()];
        let mut dh = vec![0.0f32; hv.len()];
        for b in 0..hv.len() / hidden {
            let (o3, o1) = (3 * hidden * b, hidden * b);
            for j in 0..hidden {
                let (ir, iz, inn) = (o3 + j, o3 + hidden + j, o3 + 2 * hidden + j);
                let (xs, gs) = ([xv[ir], xv[iz], xv[inn]], [gv[ir], gv[iz], gv[inn]]);
                dh[o1 + j] = unit_backward(
                    xs,
                    gs,
                    [0.0; 3],
                    hv[o1 + j],
                    dy[o1 + j],
                    [ir, iz, inn],
                    &mut dx,
                    &mut dg,
                );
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
    Ok(xg
        .contiguous()?
        .apply_op3(&hg.contiguous()?, &h.contiguous()?, GruCell)?)
}

/// The whole recurrence over a time-major sequence as one op: inputs are the input gates
/// `[T, B, 3H]`, `W_hh` `[3H, H]` and `b_hh` `[3H]`; the output is every state `[T, B, H]`
/// from the zero state.
///
/// Built from per-step tensor ops, backpropagation through time pays for every slice of
/// the sequence with a zero-padded gradient of the whole sequence (quadratic in T). Here
/// the forward pass is one small matmul per step plus the gate arithmetic, and the backward
/// pass one small matmul per step plus two large ones for `W_hh`'s gradient and the
/// recomputed hidden gates.
struct GruSequence;

/// `a [m, k] @ b [k, n]` through candle's matmul (no unsafe here, gemm speed there).
fn matmul(a: &[f32], m: usize, k: usize, b: &Tensor) -> candle_core::Result<Vec<f32>> {
    let a = Tensor::from_slice(a, (m, k), b.device())?;
    a.matmul(b)?.flatten_all()?.to_vec1::<f32>()
}

impl CustomOp3 for GruSequence {
    fn name(&self) -> &'static str {
        "gru-sequence"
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
        let (xg, w, bias) = (
            contiguous_f32(s1, l1, self.name())?,
            contiguous_f32(s2, l2, self.name())?,
            contiguous_f32(s3, l3, self.name())?,
        );
        let (t_len, batch, g3) = match l1.dims() {
            [t, b, g] => (*t, *b, *g),
            _ => return Err(candle_core::Error::Msg("gru-sequence: gates must be [T, B, 3H]".into())),
        };
        let hidden = g3 / 3;
        if l2.dims() != [g3, hidden] || bias.len() != g3 {
            return Err(candle_core::Error::Msg(
                "gru-sequence: weight shapes do not match".into(),
            ));
        }
        // W_hhᵀ once, as a [H, 3H] tensor for the per-step matmuls.
        let w_t = Tensor::from_slice(w, (g3, hidden), &candle_core::Device::Cpu)?
            .t()?
            .contiguous()?;
        let mut out = vec![0.0f32; t_len * batch * hidden];
        let mut h = vec![0.0f32; batch * hidden];
        for t in 0..t_len {
            let hg = matmul(&h, batch, hidden, &w_t)?;
            let x = &xg[t * batch * g3..(t + 1) * batch * g3];
            for b in 0..batch {
                let (xr, gr, hr) = (&x[b * g3..], &hg[b * g3..], &mut h[b * hidden..(b + 1) * hidden]);
                for j in 0..hidden {
                    let (k1, k2) = (hidden + j, 2 * hidden + j);
                    let (gs, bs) = ([gr[j], gr[k1], gr[k2]], [bias[j], bias[k1], bias[k2]]);
                    hr[j] = unit([xr[j], xr[k1], xr[k2]], gs, bs, hr[j]).3;
                }
            }
            out[t * batch * hidden..(t + 1) * batch * hidden].copy_from_slice(&h);
        }
        Ok((CpuStorage::F32(out), Shape::from((t_len, batch, hidden))))
    }

    fn bwd(
        &self,
        xg: &Tensor,
        w: &Tensor,
        bias: &Tensor,
        hs: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (t_len, batch, g3) = xg.dims3()?;
        let hidden = g3 / 3;
        let dev = xg.device().clone();
        let xv = xg.flatten_all()?.to_vec1::<f32>()?;
        let bv = bias.to_vec1::<f32>()?;
        let hv = hs.flatten_all()?.to_vec1::<f32>()?;
        let dy = grad.flatten_all()?.to_vec1::<f32>()?;
        let (step, step3) = (batch * hidden, batch * g3);
        // Previous states h_{t−1} for every t (zeros first), and all hidden gates at once.
        let mut h_prev = vec![0.0f32; t_len * step];
        h_prev[step..].copy_from_slice(&hv[..(t_len - 1) * step]);
        let w_c = w.contiguous()?;
        let hg = matmul(&h_prev, t_len * batch, hidden, &w_c.t()?.contiguous()?)?;
        let mut dx = vec![0.0f32; xv.len()];
        let mut dg = vec![0.0f32; xv.len()];
        let mut dh_next = vec![0.0f32; step];
        for t in (0..t_len).rev() {
            for b in 0..batch {
                let (o3, o1) = (t * step3 + b * g3, t * step + b * hidden);
                for j in 0..hidden {
                    let (ir, iz, inn) = (o3 + j, o3 + hidden + j, o3 + 2 * hidden + j);
                    let xs = [xv[ir], xv[iz], xv[inn]];
                    let gs = [hg[ir], hg[iz], hg[inn]];
                    let bs = [bv[j], bv[hidden + j], bv[2 * hidden + j]];
                    let d = dy[o1 + j] + dh_next[b * hidden + j];
                    dh_next[b * hidden + j] =
                        unit_backward(xs, gs, bs, h_prev[o1 + j], d, [ir, iz, inn], &mut dx, &mut dg);
                }
            }
            // Through W_hh into h_{t−1}.
            let through = matmul(&dg[t * step3..(t + 1) * step3], batch, g3, &w_c)?;
            for (a, b) in dh_next.iter_mut().zip(through) {
                *a += b;
            }
        }
        let dg_t = Tensor::from_slice(&dg, (t_len * batch, g3), &dev)?;
        let dw = dg_t
            .t()?
            .matmul(&Tensor::from_slice(&h_prev, (t_len * batch, hidden), &dev)?)?;
        let db = dg_t.sum(0)?;
        Ok((Some(Tensor::from_vec(dx, xg.shape(), &dev)?), Some(dw), Some(db)))
    }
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
        let (b, t, i) = x.dims3()?;
        let time_major = x.transpose(0, 1)?.contiguous()?.reshape((t * b, i))?;
        let gates = time_major
            .matmul(&self.w_ih.t()?)?
            .broadcast_add(&self.b_ih)?
            .reshape((t, b, 3 * self.hidden))?;
        let hs = gates.apply_op3(&self.w_hh.contiguous()?, &self.b_hh, GruSequence)?;
        Ok(hs.transpose(0, 1)?.contiguous()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::max_diff;
    use candle_core::{Device, Var};

    /// The same cell from candle primitives.
    fn reference(xg: &Tensor, hg: &Tensor, h: &Tensor, hidden: usize) -> candle_core::Result<Tensor> {
        let part = |t: &Tensor, i: usize| t.narrow(1, i * hidden, hidden);
        let r = candle_nn::ops::sigmoid(&(part(xg, 0)? + part(hg, 0)?)?)?;
        let z = candle_nn::ops::sigmoid(&(part(xg, 1)? + part(hg, 1)?)?)?;
        let n = (part(xg, 2)? + (&r * part(hg, 2)?)?)?.tanh()?;
        ((z.ones_like()? - &z)? * n)? + (z * h)?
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
    fn sequence_gradients_match_stepping_with_the_cell() {
        let mut p = Params::new(2);
        let gru = Gru::new(&mut p, "g", 3, 4).unwrap();
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (2, 6, 3), &Device::Cpu).unwrap()).unwrap();
        let w = Tensor::randn(0f32, 1.0, (2, 6, 4), &Device::Cpu).unwrap();
        let fused = (gru.forward(&x).unwrap() * &w)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        // Reference: the per-step cell, stacked.
        let mut h = Tensor::zeros((2, 4), candle_core::DType::F32, &Device::Cpu).unwrap();
        let mut outs = Vec::new();
        for t in 0..6 {
            h = gru.step(&x.narrow(1, t, 1).unwrap().squeeze(1).unwrap(), &h).unwrap();
            outs.push(h.clone());
        }
        let stepped = (Tensor::stack(&outs, 1).unwrap() * &w)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let mut checked = 0;
        for (_, v) in p.vars().iter().chain([(String::new(), x.clone())].iter()) {
            let (a, b) = (fused.get(v.as_tensor()).unwrap(), stepped.get(v.as_tensor()).unwrap());
            assert!(max_diff(a, b) < 1e-4, "gradient differs by {}", max_diff(a, b));
            checked += 1;
        }
        assert_eq!(checked, 5, "four GRU parameters and the input");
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
