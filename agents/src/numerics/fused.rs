//! Fused ops, forward and backward in one pass each: the hidden layer tail
//! `LayerNorm(ELU(z + bias)) · γ + β`, a bias add, and the Gaussian log-density of the
//! imitators' action heads.
//!
//! Built from candle primitives this costs about a dozen ops with broadcasting, each
//! allocating and walking the tensor (ELU alone took 455 µs on a 1024×64 batch here, a
//! broadcast bias add 181 µs, against 103 µs for the layer's matmul). Fused, the whole tail
//! is a few tight loops. The backward pass returns plain tensors: no second-order
//! gradients are ever needed.

use crate::numerics::fastmath::exp_nonpositive;
use crate::numerics::simd::vectorized;
use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};

const EPS: f32 = 1e-5;

/// The op keeps, per row, the normalised values n, the ELU slopes and 1/σ from its
/// forward pass, so the backward pass recomputes nothing.
#[derive(Default)]
pub struct EluLayerNorm {
    saved: std::sync::Mutex<Saved>,
}

/// What the forward pass of [`EluLayerNorm`] keeps: n and the slopes (rows × h each), 1/σ
/// (rows).
#[derive(Default)]
pub(crate) struct Saved {
    n: Vec<f32>,
    slope: Vec<f32>,
    inv: Vec<f32>,
}

/// Runs `f` on `t`'s values as one contiguous f32 slice, without copying them where they
/// already are one (the gradients handed to a backward pass usually are).
pub(crate) fn read_f32<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> Result<R>) -> Result<R> {
    let (storage, layout) = t.storage_and_layout();
    if let (candle_core::Storage::Cpu(CpuStorage::F32(v)), Some((a, b))) = (&*storage, layout.contiguous_offsets()) {
        return f(&v[a..b]);
    }
    drop(storage);
    f(&t.flatten_all()?.to_vec1::<f32>()?)
}

/// The data of a custom op's input, which must be contiguous f32 (`op` names the op in
/// the error). Shared by every fused op of this crate.
pub(crate) fn contiguous_f32<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> Result<&'a [f32]> {
    match (s, l.contiguous_offsets()) {
        (CpuStorage::F32(v), Some((a, b))) => Ok(&v[a..b]),
        _ => Err(candle_core::Error::Msg(format!("{op}: inputs must be contiguous f32"))),
    }
}

#[inline(always)]
pub(crate) fn elu(x: f32) -> f32 {
    if x > 0.0 {
        x
    } else {
        exp_nonpositive(x) - 1.0
    }
}

/// Rows normalised together. One 64-wide row's statistics are two chains of dependent
/// additions (eight vector adds, then eight scalar ones) and a division, a square root and
/// another division; a row at a time, the loop waited on each chain. Interleaving eight
/// rows' chains keeps the vector unit busy; each row is still summed in its own order.
const ROWS: usize = 8;

/// Σ of each of the `R` rows (width `h`) of `x`, with eight independent accumulators per
/// row: strict f32 semantics forbid the compiler from reordering a single running sum,
/// which would keep the loop scalar. The rows' chains interleave; each row's sum is the
/// same whatever `R` is.
#[inline(always)]
fn sum8_rows<const R: usize>(x: &[f32], h: usize) -> [f32; R] {
    let full = h - h % 8;
    let mut acc = [[0.0f32; 8]; R];
    for c in (0..full).step_by(8) {
        for (r, a) in acc.iter_mut().enumerate() {
            let v = &x[r * h + c..r * h + c + 8];
            for k in 0..8 {
                a[k] += v[k];
            }
        }
    }
    let mut sums = [0.0f32; R];
    for (r, (sum, a)) in sums.iter_mut().zip(&acc).enumerate() {
        let rest: f32 = x[r * h + full..(r + 1) * h].iter().sum();
        *sum = a.iter().sum::<f32>() + rest;
    }
    sums
}

/// Normalises `R` rows of `z`: fills `e` (`R` rows) with ELU(z + b) and returns each row's
/// (mean, 1/σ).
#[inline(always)]
fn rows_stats<const R: usize>(z: &[f32], bias: &[f32], e: &mut [f32], scratch: &mut [f32]) -> ([f32; R], [f32; R]) {
    let h = bias.len();
    let hf = h as f32;
    for (er, zr) in e.chunks_exact_mut(h).zip(z.chunks_exact(h)) {
        for ((ei, zi), bi) in er.iter_mut().zip(zr).zip(bias) {
            *ei = elu(zi + bi);
        }
    }
    let mut mean = sum8_rows::<R>(e, h);
    for m in &mut mean {
        *m /= hf;
    }
    for ((sr, er), m) in scratch.chunks_exact_mut(h).zip(e.chunks_exact(h)).zip(mean) {
        for (s, x) in sr.iter_mut().zip(er) {
            *s = (x - m) * (x - m);
        }
    }
    let mut inv = sum8_rows::<R>(scratch, h);
    for v in &mut inv {
        *v = 1.0 / (*v / hf + EPS).sqrt();
    }
    (mean, inv)
}

impl Saved {
    /// Keeps one row's slopes, normalised values and 1/σ, and appends its output.
    #[inline(always)]
    fn push_row(&mut self, e: &[f32], mean: f32, inv: f32, gamma: &[f32], beta: &[f32], out: &mut Vec<f32>) {
        self.inv.push(inv);
        // ELU'(x) = 1 for x > 0, eˣ = ELU(x) + 1 otherwise.
        self.slope
            .extend(e.iter().map(|&y| if y > 0.0 { 1.0 } else { y + 1.0 }));
        let start = self.n.len();
        self.n.extend(e.iter().map(|&y| (y - mean) * inv));
        out.extend(self.n[start..].iter().zip(gamma).zip(beta).map(|((n, g), b)| n * g + b));
    }
}

/// The backward pass over `R` rows: `g`, `n`, `slope` hold the rows' gradients, normalised
/// values and ELU slopes, `inv` their 1/σ; `dn` and `dnn` are scratch of `R` rows. Each sum
/// runs over the rows in order, as one row at a time would. The sums are passed as
/// arguments, not in a struct, so that the compiler knows they do not alias.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn rows_backward<const R: usize>(
    g: &[f32],
    n: &[f32],
    slope: &[f32],
    inv: &[f32],
    gamma: &[f32],
    dn: &mut [f32],
    dnn: &mut [f32],
    (dz, dbias, dgamma, dbeta): (&mut Vec<f32>, &mut [f32], &mut [f32], &mut [f32]),
) {
    let h = gamma.len();
    let hf = h as f32;
    for (((dnr, dnnr), gr), nr) in dn
        .chunks_exact_mut(h)
        .zip(dnn.chunks_exact_mut(h))
        .zip(g.chunks_exact(h))
        .zip(n.chunks_exact(h))
    {
        for ((((dn, dnn), g), n), gm) in dnr.iter_mut().zip(dnnr.iter_mut()).zip(gr).zip(nr).zip(gamma) {
            *dn = g * gm;
            *dnn = *dn * n;
        }
        for (((dga, dbe), g), n) in dgamma.iter_mut().zip(dbeta.iter_mut()).zip(gr).zip(nr) {
            *dga += g * n;
            *dbe += g;
        }
    }
    let (sum_dn, sum_dn_n) = (sum8_rows::<R>(dn, h), sum8_rows::<R>(dnn, h));
    // dz is computed in place of dn and then copied: an `extend` from an iterator here was
    // compiled out of line, for the baseline instruction set.
    for (r, ((dnr, nr), sr)) in dn
        .chunks_exact_mut(h)
        .zip(n.chunks_exact(h))
        .zip(slope.chunks_exact(h))
        .enumerate()
    {
        let (mean_dn, mean_dn_n) = (sum_dn[r] / hf, sum_dn_n[r] / hf);
        for ((d, n), sl) in dnr.iter_mut().zip(nr).zip(sr) {
            *d = inv[r] * (*d - mean_dn - n * mean_dn_n) * sl;
        }
        dz.extend_from_slice(dnr);
        for (db, d) in dbias.iter_mut().zip(dnr.iter()) {
            *db += *d;
        }
    }
}

/// The forward pass of [`elu_layer_norm`] on rows of width `bias.len()`: the output, and
/// what the backward pass needs.
pub(crate) fn elu_layer_norm_forward(z: &[f32], bias: &[f32], affine: &[f32]) -> Result<(Vec<f32>, Saved)> {
    let h = bias.len();
    if h == 0 || affine.len() != 2 * h || !z.len().is_multiple_of(h) {
        return Err(candle_core::Error::Msg("elu-layer-norm: shape mismatch".into()));
    }
    let (gamma, beta) = affine.split_at(h);
    let rows = z.len() / h;
    // Filled by `extend`, never zeroed first: every value is written once.
    let mut out = Vec::with_capacity(z.len());
    let mut saved = Saved {
        n: Vec::with_capacity(z.len()),
        slope: Vec::with_capacity(z.len()),
        inv: Vec::with_capacity(rows),
    };
    let (mut e, mut scratch) = (vec![0.0f32; ROWS * h], vec![0.0f32; ROWS * h]);
    vectorized(
        #[inline(always)]
        || {
            let mut blocks = z.chunks_exact(ROWS * h);
            for zb in &mut blocks {
                let (mean, inv) = rows_stats::<ROWS>(zb, bias, &mut e, &mut scratch);
                for (r, er) in e.chunks_exact(h).enumerate() {
                    saved.push_row(er, mean[r], inv[r], gamma, beta, &mut out);
                }
            }
            for zr in blocks.remainder().chunks_exact(h) {
                let (er, sr) = (&mut e[..h], &mut scratch[..h]);
                let ([mean], [inv]) = rows_stats::<1>(zr, bias, er, sr);
                saved.push_row(er, mean, inv, gamma, beta, &mut out);
            }
        },
    );
    Ok((out, saved))
}

/// The backward pass of [`elu_layer_norm`] from what its forward pass `saved`: the
/// gradients of z, the bias and `affine = [γ; β]` from the output's gradient `grad`.
pub(crate) fn elu_layer_norm_backward(
    saved: &Saved,
    grad: &[f32],
    affine: &[f32],
) -> Result<(Vec<f32>, Vec<f32>, Vec<f32>)> {
    let h = affine.len() / 2;
    if h == 0 || affine.len() != 2 * h {
        return Err(candle_core::Error::Msg("elu-layer-norm: shape mismatch".into()));
    }
    let gamma = &affine[..h];
    let len = grad.len();
    let rows = saved.inv.len();
    if saved.n.len() != len || rows * h != len {
        return Err(candle_core::Error::Msg(
            "elu-layer-norm: backward before forward".into(),
        ));
    }
    let (n_all, slope_all, inv_all) = (&saved.n, &saved.slope, &saved.inv);
    let mut dz = Vec::with_capacity(len);
    let mut dbias = vec![0.0f32; h];
    let mut daffine = vec![0.0f32; 2 * h];
    let (dgamma, dbeta) = daffine.split_at_mut(h);
    let (mut dn, mut dnn) = (vec![0.0f32; ROWS * h], vec![0.0f32; ROWS * h]);
    vectorized(
        #[inline(always)]
        || {
            let full = rows - rows % ROWS;
            for r in (0..full).step_by(ROWS) {
                let span = r * h..(r + ROWS) * h;
                rows_backward::<ROWS>(
                    &grad[span.clone()],
                    &n_all[span.clone()],
                    &slope_all[span],
                    &inv_all[r..r + ROWS],
                    gamma,
                    &mut dn,
                    &mut dnn,
                    (&mut dz, &mut dbias, dgamma, dbeta),
                );
            }
            for r in full..rows {
                let span = r * h..(r + 1) * h;
                rows_backward::<1>(
                    &grad[span.clone()],
                    &n_all[span.clone()],
                    &slope_all[span],
                    &inv_all[r..r + 1],
                    gamma,
                    &mut dn[..h],
                    &mut dnn[..h],
                    (&mut dz, &mut dbias, dgamma, dbeta),
                );
            }
        },
    );
    Ok((dz, dbias, daffine))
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
        if l1.dims().last() != Some(&bias.len()) {
            return Err(candle_core::Error::Msg("elu-layer-norm: shape mismatch".into()));
        }
        let (out, saved) = elu_layer_norm_forward(z, bias, affine)?;
        *self.saved.lock().unwrap_or_else(|p| p.into_inner()) = saved;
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
        let saved = self.saved.lock().unwrap_or_else(|p| p.into_inner());
        let (dz, dbias, daffine) = read_f32(affine, |av| {
            read_f32(grad, |gv| elu_layer_norm_backward(&saved, gv, av))
        })?;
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
        .apply_op3(&bias.contiguous()?, &affine.contiguous()?, EluLayerNorm::default())
}

struct AddBias;

impl CustomOp2 for AddBias {
    fn name(&self) -> &'static str {
        "add-bias"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let z = contiguous_f32(s1, l1, self.name())?;
        let bias = contiguous_f32(s2, l2, self.name())?;
        let k = bias.len();
        if k == 0 || z.len() % k != 0 || l1.dims().last() != Some(&k) {
            return Err(candle_core::Error::Msg("add-bias: shape mismatch".into()));
        }
        let mut out = z.to_vec();
        vectorized(
            #[inline(always)]
            || {
                for row in out.chunks_exact_mut(k) {
                    for (o, b) in row.iter_mut().zip(bias) {
                        *o += b;
                    }
                }
            },
        );
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        _z: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let db = read_f32(grad, |g| Ok(column_sums(g, bias.elem_count())))?;
        Ok((
            Some(grad.clone()),
            Some(Tensor::from_vec(db, bias.shape(), bias.device())?),
        ))
    }
}

/// The sums of the columns of a row-major matrix `k` wide, the rows added in order (the
/// gradient of a bias added to every row).
pub(crate) fn column_sums(g: &[f32], k: usize) -> Vec<f32> {
    let mut sums = vec![0.0f32; k];
    if k == 0 {
        return sums;
    }
    vectorized(
        #[inline(always)]
        || {
            for row in g.chunks_exact(k) {
                for (d, x) in sums.iter_mut().zip(row) {
                    *d += x;
                }
            }
        },
    );
    sums
}

/// `z + bias` over the last dimension (a bias row broadcast over `z`'s rows).
pub fn add_bias(z: &Tensor, bias: &Tensor) -> Result<Tensor> {
    z.contiguous()?.apply_op2(&bias.contiguous()?, AddBias)
}

/// `[a, b]` side by side, `[N, A + B]` from `[N, A]` and `[N, B]`, with a backward pass that
/// hands each input its columns of the gradient as a contiguous tensor: candle's `cat`
/// hands out strided views, which its gradient sum then walks element by element.
struct ConcatColumns;

impl CustomOp2 for ConcatColumns {
    fn name(&self) -> &'static str {
        "concat-columns"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (a, b) = (
            contiguous_f32(s1, l1, self.name())?,
            contiguous_f32(s2, l2, self.name())?,
        );
        let (rows, wa, wb) = match (l1.dims(), l2.dims()) {
            ([n, wa], [m, wb]) if n == m => (*n, *wa, *wb),
            _ => {
                return Err(candle_core::Error::Msg(
                    "concat-columns: two matrices of as many rows".into(),
                ))
            }
        };
        let mut out = Vec::with_capacity(rows * (wa + wb));
        for r in 0..rows {
            out.extend_from_slice(&a[r * wa..(r + 1) * wa]);
            out.extend_from_slice(&b[r * wb..(r + 1) * wb]);
        }
        Ok((CpuStorage::F32(out), Shape::from((rows, wa + wb))))
    }

    fn bwd(&self, a: &Tensor, b: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (rows, wa) = a.dims2()?;
        let wb = b.dim(1)?;
        let (mut da, mut db) = (Vec::with_capacity(rows * wa), Vec::with_capacity(rows * wb));
        read_f32(grad, |g| {
            for row in g.chunks_exact(wa + wb) {
                da.extend_from_slice(&row[..wa]);
                db.extend_from_slice(&row[wa..]);
            }
            Ok(())
        })?;
        Ok((
            Some(Tensor::from_vec(da, (rows, wa), a.device())?),
            Some(Tensor::from_vec(db, (rows, wb), b.device())?),
        ))
    }
}

/// `[a, b]` along the columns (what `Tensor::cat(&[a, b], 1)` gives), for 2-D f32 `a`, `b`.
pub fn concat_columns(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    a.contiguous()?.apply_op2(&b.contiguous()?, ConcatColumns)
}

/// ln 2π.
pub const LN_2PI: f64 = 1.837_877_066_409_345_3;
const HALF_LN_2PI: f32 = (LN_2PI / 2.0) as f32;

struct GaussianLogProb;

impl CustomOp3 for GaussianLogProb {
    fn name(&self) -> &'static str {
        "gaussian-log-prob"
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
        let mean = contiguous_f32(s1, l1, self.name())?;
        let log_std = contiguous_f32(s2, l2, self.name())?;
        let actions = contiguous_f32(s3, l3, self.name())?;
        let d = log_std.len();
        if d == 0 || mean.len() % d != 0 || actions.len() != mean.len() || l1.dims().last() != Some(&d) {
            return Err(candle_core::Error::Msg("gaussian-log-prob: shape mismatch".into()));
        }
        let inv_std: Vec<f32> = log_std.iter().map(|l| (-l).exp()).collect();
        let norm = log_std.iter().sum::<f32>() + d as f32 * HALF_LN_2PI;
        let out = mean
            .chunks_exact(d)
            .zip(actions.chunks_exact(d))
            .map(|(m, a)| {
                let quad: f32 = m
                    .iter()
                    .zip(a)
                    .zip(&inv_std)
                    .map(|((m, a), s)| ((a - m) * s).powi(2))
                    .sum();
                -0.5 * quad - norm
            })
            .collect::<Vec<f32>>();
        let rows = mean.len() / d;
        Ok((CpuStorage::F32(out), Shape::from(rows)))
    }

    fn bwd(
        &self,
        mean: &Tensor,
        log_std: &Tensor,
        actions: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let d = log_std.elem_count();
        let m = mean.flatten_all()?.to_vec1::<f32>()?;
        let a = actions.flatten_all()?.to_vec1::<f32>()?;
        let g = grad.flatten_all()?.to_vec1::<f32>()?;
        let inv_var: Vec<f32> = log_std.to_vec1::<f32>()?.iter().map(|l| (-2.0 * l).exp()).collect();
        let mut dmean = vec![0.0f32; m.len()];
        let mut dlog_std = vec![0.0f32; d];
        for (((mr, ar), dr), gi) in m
            .chunks_exact(d)
            .zip(a.chunks_exact(d))
            .zip(dmean.chunks_exact_mut(d))
            .zip(&g)
        {
            for j in 0..d {
                let diff = ar[j] - mr[j];
                let w = diff * diff * inv_var[j];
                // ∂/∂μ = (a − μ)/σ²; ∂/∂ log σ = (a − μ)²/σ² − 1.
                dr[j] = gi * diff * inv_var[j];
                dlog_std[j] += gi * (w - 1.0);
            }
        }
        Ok((
            Some(Tensor::from_vec(dmean, mean.shape(), mean.device())?),
            Some(Tensor::from_vec(dlog_std, log_std.shape(), log_std.device())?),
            None,
        ))
    }
}

/// The entropy of a diagonal Gaussian with `log_std` (a scalar, differentiable in it).
pub fn gaussian_entropy(log_std: &Tensor) -> Result<Tensor> {
    log_std.sum_all()? + 0.5 * log_std.elem_count() as f64 * (1.0 + LN_2PI)
}

/// log N(a | μ, diag(exp(log_std))²) of every row: `mean` and `actions` `[N, d]`,
/// `log_std` `[d]`; the result is `[N]`, differentiable in `mean` and `log_std`.
pub fn gaussian_log_prob(mean: &Tensor, log_std: &Tensor, actions: &Tensor) -> Result<Tensor> {
    mean.contiguous()?
        .apply_op3(&log_std.contiguous()?, &actions.contiguous()?, GaussianLogProb)
}

struct WeightedSquaredError;

impl CustomOp3 for WeightedSquaredError {
    fn name(&self) -> &'static str {
        "weighted-squared-error"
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
        let pred = contiguous_f32(s1, l1, self.name())?;
        let target = contiguous_f32(s2, l2, self.name())?;
        let weight = contiguous_f32(s3, l3, self.name())?;
        if target.len() != pred.len() || weight.len() != pred.len() {
            return Err(candle_core::Error::Msg("weighted-squared-error: shape mismatch".into()));
        }
        let mut acc = [0.0f64; 4];
        for (((p, t), w), k) in pred.iter().zip(target).zip(weight).zip((0..4).cycle()) {
            acc[k] += f64::from(w * (p - t) * (p - t));
        }
        Ok((CpuStorage::F32(vec![acc.iter().sum::<f64>() as f32]), Shape::from(())))
    }

    fn bwd(
        &self,
        pred: &Tensor,
        target: &Tensor,
        weight: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let g = grad.to_scalar::<f32>()?;
        let p = pred.flatten_all()?.to_vec1::<f32>()?;
        let t = target.flatten_all()?.to_vec1::<f32>()?;
        let w = weight.flatten_all()?.to_vec1::<f32>()?;
        let d: Vec<f32> = p
            .iter()
            .zip(&t)
            .zip(&w)
            .map(|((p, t), w)| 2.0 * g * w * (p - t))
            .collect();
        Ok((Some(Tensor::from_vec(d, pred.shape(), pred.device())?), None, None))
    }
}

/// Σ w ⊙ (pred − target)² over every entry, a scalar differentiable in `pred` (one pass
/// each way instead of a tensor op per arithmetic step over a large reconstruction).
pub fn weighted_squared_error(pred: &Tensor, target: &Tensor, weight: &Tensor) -> Result<Tensor> {
    pred.contiguous()?
        .apply_op3(&target.contiguous()?, &weight.contiguous()?, WeightedSquaredError)
}

/// PPO's clipped surrogate, −mean(min(r·A, clip(r, lo, hi)·A)) with r = exp(logp − old).
struct ClippedSurrogate {
    lo: f32,
    hi: f32,
}

impl CustomOp3 for ClippedSurrogate {
    fn name(&self) -> &'static str {
        "clipped-surrogate"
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
        let logp = contiguous_f32(s1, l1, self.name())?;
        let old = contiguous_f32(s2, l2, self.name())?;
        let adv = contiguous_f32(s3, l3, self.name())?;
        if old.len() != logp.len() || adv.len() != logp.len() || logp.is_empty() {
            return Err(candle_core::Error::Msg("clipped-surrogate: shape mismatch".into()));
        }
        let sum: f64 = logp
            .iter()
            .zip(old)
            .zip(adv)
            .map(|((l, o), a)| {
                let r = (l - o).exp();
                f64::from((r * a).min(r.clamp(self.lo, self.hi) * a))
            })
            .sum();
        Ok((
            CpuStorage::F32(vec![-(sum / logp.len() as f64) as f32]),
            Shape::from(()),
        ))
    }

    fn bwd(
        &self,
        logp: &Tensor,
        old: &Tensor,
        adv: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let g = grad.to_scalar::<f32>()?;
        let (l, o, a) = (logp.to_vec1::<f32>()?, old.to_vec1::<f32>()?, adv.to_vec1::<f32>()?);
        let scale = -g / l.len().max(1) as f32;
        // The minimum takes the unclipped term's gradient, r·A, where that term is the
        // smaller or the ratio is inside the clip range; otherwise the clipped term is a
        // constant in logp.
        let d: Vec<f32> = l
            .iter()
            .zip(&o)
            .zip(&a)
            .map(|((l, o), a)| {
                let r = (l - o).exp();
                let unclipped = r * a <= r.clamp(self.lo, self.hi) * a || (self.lo < r && r < self.hi);
                if unclipped {
                    scale * r * a
                } else {
                    0.0
                }
            })
            .collect();
        Ok((Some(Tensor::from_vec(d, logp.shape(), logp.device())?), None, None))
    }
}

/// PPO's clipped surrogate loss −mean(min(r·A, clip(r, 1 − ε, 1 + ε)·A)), r = exp(logp −
/// old_logp), as one op (a scalar, differentiable in `logp`).
pub fn clipped_surrogate(logp: &Tensor, old_logp: &Tensor, advantages: &Tensor, clip: f64) -> Result<Tensor> {
    let op = ClippedSurrogate {
        lo: (1.0 - clip) as f32,
        hi: (1.0 + clip) as f32,
    };
    logp.contiguous()?
        .apply_op3(&old_logp.contiguous()?, &advantages.contiguous()?, op)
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

    /// The op's values and gradients on the `rows` rows of `z` that start at row `first`
    /// of the test's input, as bits.
    fn elu_layer_norm_bits(z: &[f32], first: usize, rows: usize, h: usize) -> Result<Vec<Vec<u32>>> {
        let dev = Device::Cpu;
        let z = Var::from_tensor(&Tensor::from_slice(z, (rows, h), &dev)?)?;
        let bias = Var::from_tensor(&Tensor::from_vec(
            (0..h).map(|i| 0.25 - 0.02 * i as f32).collect(),
            h,
            &dev,
        )?)?;
        let affine = Var::from_tensor(&Tensor::from_vec(
            (0..2 * h).map(|i| 1.0 - 0.01 * i as f32).collect(),
            (2, h),
            &dev,
        )?)?;
        let y = elu_layer_norm(&z, &bias, &affine)?;
        let weights = Tensor::from_vec(
            (first * h..(first + rows) * h)
                .map(|i| (i as f32 * 0.7).cos())
                .collect(),
            (rows, h),
            &dev,
        )?;
        let grads = (&y * &weights)?.sum_all()?.backward()?;
        let bits = |t: &Tensor| -> Result<Vec<u32>> {
            Ok(t.flatten_all()?.to_vec1::<f32>()?.iter().map(|v| v.to_bits()).collect())
        };
        let mut out = vec![bits(&y)?];
        for v in [&z, &bias, &affine] {
            out.push(bits(grads.get(v).expect("a gradient"))?);
        }
        Ok(out)
    }

    #[test]
    fn rows_taken_eight_at_a_time_give_the_bits_of_one_at_a_time() -> Result<()> {
        // 19 rows: two blocks of eight and three rows alone; 37 columns: a partial chunk.
        for h in [37, 64] {
            let rows = 19;
            let z: Vec<f32> = (0..rows * h).map(|i| (i as f32 * 0.377).sin() * 3.0).collect();
            let together = elu_layer_norm_bits(&z, 0, rows, h)?;
            let alone: Vec<Vec<Vec<u32>>> = z
                .chunks_exact(h)
                .enumerate()
                .map(|(r, row)| elu_layer_norm_bits(row, r, 1, h))
                .collect::<Result<_>>()?;
            let (y, dz): (Vec<u32>, Vec<u32>) = (
                alone.iter().flat_map(|a| a[0].clone()).collect(),
                alone.iter().flat_map(|a| a[1].clone()).collect(),
            );
            assert_eq!(together[0], y, "values, h = {h}");
            assert_eq!(together[1], dz, "dz, h = {h}");
            // The parameters' gradients sum over rows: compare with the rows summed in order.
            let mut sums = vec![0.0f32; 3 * h];
            for a in &alone {
                for (s, b) in sums.iter_mut().zip(a[2].iter().chain(&a[3])) {
                    *s += f32::from_bits(*b);
                }
            }
            let sums: Vec<u32> = sums.iter().map(|v| v.to_bits()).collect();
            assert_eq!(
                [&together[2][..], &together[3][..]].concat(),
                sums,
                "dbias, daffine, h = {h}"
            );
        }
        Ok(())
    }

    #[test]
    fn concat_columns_is_cat_forward_and_backward_bit_for_bit() {
        let dev = Device::Cpu;
        let a = Var::from_tensor(&Tensor::randn(0f32, 1.0, (7, 3), &dev).unwrap()).unwrap();
        let b = Var::from_tensor(&Tensor::randn(0f32, 1.0, (7, 5), &dev).unwrap()).unwrap();
        let w = Tensor::randn(0f32, 1.0, (7, 8), &dev).unwrap();
        let fused = concat_columns(&a, &b).unwrap();
        let plain = Tensor::cat(&[a.as_tensor(), b.as_tensor()], 1).unwrap();
        let bits = |t: &Tensor| -> Vec<u32> {
            let v: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
            v.iter().map(|x| x.to_bits()).collect()
        };
        assert_eq!(bits(&fused), bits(&plain));
        let gf = (fused * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let gp = (plain * &w).unwrap().sum_all().unwrap().backward().unwrap();
        for v in [&a, &b] {
            assert_eq!(
                bits(gf.get(v.as_tensor()).unwrap()),
                bits(gp.get(v.as_tensor()).unwrap())
            );
        }
        assert!(concat_columns(&a, &Tensor::zeros((6, 2), candle_core::DType::F32, &dev).unwrap()).is_err());
    }

    #[test]
    fn bias_add_and_gaussian_log_prob_match_candle_primitives() {
        let dev = Device::Cpu;
        let mean = Var::from_tensor(&Tensor::randn(0f32, 1.0, (9, 3), &dev).unwrap()).unwrap();
        let bias = Var::from_tensor(&Tensor::randn(0f32, 1.0, 3, &dev).unwrap()).unwrap();
        let log_std = Var::from_tensor(&Tensor::randn(-0.5f32, 0.4, 3, &dev).unwrap()).unwrap();
        let actions = Tensor::randn(0f32, 1.0, (9, 3), &dev).unwrap();
        let weights = Tensor::randn(0f32, 1.0, 9, &dev).unwrap();
        let shifted = add_bias(&mean, &bias).unwrap();
        let fused = gaussian_log_prob(&shifted, &log_std, &actions).unwrap();
        let plain = {
            let m = mean.broadcast_add(&bias).unwrap();
            let z = actions
                .broadcast_sub(&m)
                .unwrap()
                .broadcast_div(&log_std.exp().unwrap())
                .unwrap();
            let quad = (z.sqr().unwrap().sum(D::Minus1).unwrap() * -0.5).unwrap();
            let norm = (log_std.sum_all().unwrap() + 3.0 * f64::from(HALF_LN_2PI)).unwrap();
            quad.broadcast_sub(&norm).unwrap()
        };
        // Relative to the values' scale: a narrow Gaussian gives log-densities in the hundreds.
        let scale = |t: &Tensor| {
            1.0 + t
                .abs()
                .unwrap()
                .max_keepdim(0)
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
        };
        assert!(max_diff(&fused, &plain) < 1e-6 * scale(&plain));
        let gf = (fused * &weights).unwrap().sum_all().unwrap().backward().unwrap();
        let gp = (plain * &weights).unwrap().sum_all().unwrap().backward().unwrap();
        for v in [&mean, &bias, &log_std] {
            let (a, b) = (gf.get(v.as_tensor()).unwrap(), gp.get(v.as_tensor()).unwrap());
            assert!(
                max_diff(a, b) < 1e-5 * scale(b),
                "gradient differs by {}",
                max_diff(a, b)
            );
        }
    }

    #[test]
    fn weighted_squared_error_matches_candle_primitives() {
        let dev = Device::Cpu;
        let pred = Var::from_tensor(&Tensor::randn(0f32, 1.0, (6, 4), &dev).unwrap()).unwrap();
        let target = Tensor::randn(0f32, 1.0, (6, 4), &dev).unwrap();
        let weight = Tensor::rand(0f32, 1.0, (6, 4), &dev).unwrap();
        let fused = weighted_squared_error(&pred, &target, &weight).unwrap();
        let plain = ((pred.as_tensor() - &target).unwrap().sqr().unwrap() * &weight)
            .unwrap()
            .sum_all()
            .unwrap();
        let (f, p) = (fused.to_scalar::<f32>().unwrap(), plain.to_scalar::<f32>().unwrap());
        assert!((f - p).abs() < 1e-5 * (1.0 + p.abs()), "{f} vs {p}");
        let gf = (fused * 3.0).unwrap().backward().unwrap();
        let gp = (plain * 3.0).unwrap().backward().unwrap();
        let (a, b) = (gf.get(pred.as_tensor()).unwrap(), gp.get(pred.as_tensor()).unwrap());
        assert!(max_diff(a, b) < 1e-5, "gradient differs by {}", max_diff(a, b));
    }

    #[test]
    fn clipped_surrogate_matches_candle_primitives() {
        let dev = Device::Cpu;
        // Ratios on both sides of the clip range, advantages of both signs.
        let logp =
            Var::from_tensor(&Tensor::new(&[0.5f32, -0.5, 0.1, -0.1, 0.3, -0.4, 0.0, 0.25], &dev).unwrap()).unwrap();
        let old = Tensor::zeros(8, candle_core::DType::F32, &dev).unwrap();
        let adv = Tensor::new(&[1.0f32, 1.0, -1.0, 2.0, -0.5, -1.5, 1.0, -2.0], &dev).unwrap();
        let fused = clipped_surrogate(&logp, &old, &adv, 0.2).unwrap();
        let ratio = (logp.as_tensor() - &old).unwrap().exp().unwrap();
        let plain = (&ratio * &adv)
            .unwrap()
            .minimum(&(ratio.clamp(0.8, 1.2).unwrap() * &adv).unwrap())
            .unwrap()
            .mean_all()
            .unwrap()
            .neg()
            .unwrap();
        let (f, p) = (fused.to_scalar::<f32>().unwrap(), plain.to_scalar::<f32>().unwrap());
        assert!((f - p).abs() < 1e-6, "{f} vs {p}");
        let gf = fused.backward().unwrap();
        let gp = plain.backward().unwrap();
        let (a, b) = (gf.get(logp.as_tensor()).unwrap(), gp.get(logp.as_tensor()).unwrap());
        assert!(
            max_diff(a, b) < 1e-6,
            "gradient differs by {}: {a} vs {b}",
            max_diff(a, b)
        );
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
