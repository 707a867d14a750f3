//! A fused hidden layer tail: `LayerNorm(ELU(z + bias)) · γ + β` over the last dimension,
//! forward and backward in one pass each.
//!
//! Built from candle primitives this costs about a dozen ops with broadcasting, each
//! allocating and walking the tensor (ELU alone took 455 µs on a 1024×64 batch here, a
//! broadcast bias add 181 µs, against 103 µs for the layer's matmul). Fused, the whole tail
//! is a few tight loops. The backward pass returns plain tensors: no second-order
//! gradients are ever needed.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};

const EPS: f32 = 1e-5;

pub struct EluLayerNorm;

/// The data of a custom op's input, which must be contiguous f32 (`op` names the op in
/// the error). Shared by every fused op of this crate.
pub(crate) fn contiguous_f32<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        _ => Err(candle_core::Error::Msg(format!("{op}: inputs must be contiguous f32"))),
    }
}

/// eˣ for x ≤ 0 without a libm call: 2^(x·log₂e) split into an integer power (built in
/// the exponent bits) and a degree-6 polynomial for the fraction in [−½, ½]; relative
/// error below 10⁻⁶, branch-free so the loops vectorise. Inputs below −87 give 0.
#[inline]
fn exp_nonpositive(x: f32) -> f32 {
    let t = (x.max(-87.0)) * std::f32::consts::LOG2_E;
    // Round to nearest for t ≤ 0 with a truncating conversion (no libm floor call).
    let i = (t - 0.5) as i32;
    let f = t - i as f32; // in [−0.5, 0.5]
                          // 2^f: Taylor coefficients of e^(f ln 2).
    let p = 1.0
        + f * (std::f32::consts::LN_2
            + f * (0.240_226_5
                + f * (0.055_504_11 + f * (0.009_618_129 + f * (0.001_333_355_8 + f * 0.000_154_035_3)))));
    f32::from_bits(((i + 127) as u32) << 23) * p
}

#[inline]
fn elu(x: f32) -> f32 {
    if x > 0.0 {
        x
    } else {
        exp_nonpositive(x) - 1.0
    }
}

/// Σ x with eight independent accumulators: strict f32 semantics forbid the compiler from
/// reordering a single running sum, which would keep the loop scalar.
#[inline]
fn sum8(x: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let chunks = x.chunks_exact(8);
    let rest: f32 = chunks.remainder().iter().sum();
    for c in chunks {
        for k in 0..8 {
            acc[k] += c[k];
        }
    }
    acc.iter().sum::<f32>() + rest
}

/// Normalises one row: fills `e` with ELU(z + b) and returns (mean, 1/σ).
#[inline]
fn row_stats(z: &[f32], bias: &[f32], e: &mut [f32], scratch: &mut [f32]) -> (f32, f32) {
    let h = z.len() as f32;
    for ((ei, zi), bi) in e.iter_mut().zip(z).zip(bias) {
        *ei = elu(zi + bi);
    }
    let mean = sum8(e) / h;
    for (s, x) in scratch.iter_mut().zip(e.iter()) {
        *s = (x - mean) * (x - mean);
    }
    let var = sum8(scratch) / h;
    (mean, 1.0 / (var + EPS).sqrt())
}

impl CustomOp3 for EluLayerNorm {
    fn name(&self) -> &'static str {
        "elu-layer-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let z = contiguous_f32(s1, l1, self.name())?;
        let bias = contiguous_f32(s2, l2, self.name())?;
        let affine = contiguous_f32(s3, l3, self.name())?;
        let h = bias.len();
        if affine.len() != 2 * h || z.len() % h != 0 || l1.dims().last() != Some(&h) {
            return Err(candle_core::Error::Msg("elu-layer-norm: shape mismatch".into()));
        }
        let (gamma, beta) = affine.split_at(h);
        let mut out = vec![0.0f32; z.len()];
        let mut scratch = vec![0.0f32; h];
        for (zr, yr) in z.chunks_exact(h).zip(out.chunks_exact_mut(h)) {
            let (mean, inv) = row_stats(zr, bias, yr, &mut scratch);
            for ((y, g), b) in yr.iter_mut().zip(gamma).zip(beta) {
                *y = (*y - mean) * inv * g + b;
            }
        }
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        z: &Tensor,
        bias: &Tensor,
        affine: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let h = bias.elem_count();
        let zv = z.flatten_all()?.to_vec1::<f32>()?;
        let bv = bias.flatten_all()?.to_vec1::<f32>()?;
        let av = affine.flatten_all()?.to_vec1::<f32>()?;
        let gv = grad.flatten_all()?.to_vec1::<f32>()?;
        let gamma = &av[..h];
        let mut dz = vec![0.0f32; zv.len()];
        let mut dbias = vec![0.0f32; h];
        let mut daffine = vec![0.0f32; 2 * h];
        let mut e = vec![0.0f32; h];
        let mut n = vec![0.0f32; h];
        let mut dn = vec![0.0f32; h];
        let mut dnn = vec![0.0f32; h];
        for ((zr, gr), dzr) in zv.chunks_exact(h).zip(gv.chunks_exact(h)).zip(dz.chunks_exact_mut(h)) {
            let (mean, inv) = row_stats(zr, &bv, &mut e, &mut dnn);
            for j in 0..h {
                n[j] = (e[j] - mean) * inv;
                daffine[j] += gr[j] * n[j];
                daffine[h + j] += gr[j];
                dn[j] = gr[j] * gamma[j];
                dnn[j] = dn[j] * n[j];
            }
            let mean_dn = sum8(&dn) / h as f32;
            let mean_dn_n = sum8(&dnn) / h as f32;
            for j in 0..h {
                let de = inv * (dn[j] - mean_dn - n[j] * mean_dn_n);
                // ELU'(x) = 1 for x > 0, eˣ = ELU(x) + 1 otherwise.
                let slope = if zr[j] + bv[j] > 0.0 { 1.0 } else { e[j] + 1.0 };
                dzr[j] = de * slope;
                dbias[j] += dzr[j];
            }
        }
        let dev = z.device();
        Ok((
            Some(Tensor::from_vec(dz, z.shape(), dev)?),
            Some(Tensor::from_vec(dbias, bias.shape(), dev)?),
            Some(Tensor::from_vec(daffine, affine.shape(), dev)?),
        ))
    }
}

/// `LayerNorm(ELU(z + bias))` scaled and shifted by `affine = [γ; β]` (shape `[2, H]`).
pub fn elu_layer_norm(z: &Tensor, bias: &Tensor, affine: &Tensor) -> Result<Tensor> {
    z.contiguous()?
        .apply_op3(&bias.contiguous()?, &affine.contiguous()?, EluLayerNorm)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::max_diff;
    use candle_core::{Device, Var, D};

    /// The same computation from candle primitives.
    fn reference(z: &Tensor, bias: &Tensor, affine: &Tensor) -> Result<Tensor> {
        let e = z.broadcast_add(bias)?.elu(1.0)?;
        let c = e.broadcast_sub(&e.mean_keepdim(D::Minus1)?)?;
        let var = c.sqr()?.mean_keepdim(D::Minus1)?;
        let n = c.broadcast_div(&(var + EPS as f64)?.sqrt()?)?;
        n.broadcast_mul(&affine.get(0)?)?.broadcast_add(&affine.get(1)?)
    }

    #[test]
    fn fast_exp_is_accurate_on_the_negative_axis() {
        // ELU uses eˣ − 1, so the absolute error is what reaches the network.
        for i in 0..=20_000 {
            let x = -(i as f32) * 0.005;
            let (fast, exact) = (exp_nonpositive(x), x.exp());
            assert!((fast - exact).abs() <= 1.5e-7, "x = {x}: {fast} vs {exact}");
            assert!(
                x < -10.0 || (fast - exact).abs() <= 1e-6 * exact,
                "x = {x}: {fast} vs {exact}"
            );
        }
        assert_eq!(exp_nonpositive(-1000.0), exp_nonpositive(-87.0));
    }

    #[test]
    fn forward_and_gradients_match_the_unfused_composition() {
        let dev = Device::Cpu;
        let z = Var::from_tensor(&Tensor::randn(0f32, 1.5, (7, 5), &dev).unwrap()).unwrap();
        let bias = Var::from_tensor(&Tensor::randn(0f32, 0.5, 5, &dev).unwrap()).unwrap();
        let affine = Var::from_tensor(&Tensor::randn(1f32, 0.3, (2, 5), &dev).unwrap()).unwrap();
        let weights = Tensor::randn(0f32, 1.0, (7, 5), &dev).unwrap();
        let fused = elu_layer_norm(&z, &bias, &affine).unwrap();
        let plain = reference(&z, &bias, &affine).unwrap();
        assert!(max_diff(&fused, &plain) < 1e-5);
        let gf = (fused * &weights).unwrap().sum_all().unwrap().backward().unwrap();
        let gp = (plain * &weights).unwrap().sum_all().unwrap().backward().unwrap();
        for v in [&z, &bias, &affine] {
            let (a, b) = (gf.get(v.as_tensor()).unwrap(), gp.get(v.as_tensor()).unwrap());
            assert!(max_diff(a, b) < 1e-4, "gradient differs by {}", max_diff(a, b));
        }
    }
}
