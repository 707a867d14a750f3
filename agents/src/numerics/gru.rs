//! A GRU whose recurrence is one fused op over the whole sequence.
//!
//! r = σ(x_r + h_r), z = σ(x_z + h_z), n = tanh(x_n + r ⊙ h_n), h' = (1 − z) ⊙ n + z ⊙ h,
//! with x_* = W_i x + b_i (computed for the whole sequence in one matmul) and
//! h_* = W_h h + b_h. Built from candle primitives a step is about fifteen small ops, and
//! backpropagation through time pays for every slice of the sequence with a zero-padded
//! gradient of the whole sequence. Fused, the forward pass is the input projection, one
//! small matmul per step and one pass over the gates, which keeps the gate activations;
//! the backward pass is one small matmul per step (into h_{t−1}) and the large ones for
//! the weights' and the input's gradients, with nothing recomputed.

use crate::numerics::fastmath::{sigmoid, tanh};
use crate::numerics::fused::{contiguous_f32, read_f32};
use crate::numerics::nn::Params;
use crate::numerics::simd::vectorized;
use crate::Result;
use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};
use rand::Rng;
use std::sync::{Arc, Mutex};

/// One step of `batch` rows: from input gates `x` and hidden gates `g` (both `[B, 3H]`,
/// biases included, order r, z, n) updates the states `h` (`[B, H]`) in place and writes
/// the activations r, z, n and the hidden candidate gate h_n (each `[B, H]`) into `keep`
/// for the backward pass. Each pass is a plain loop over one row, which the compiler
/// vectorises.
#[inline(always)]
fn step_rows(x: &[f32], g: &[f32], h: &mut [f32], hidden: usize, keep: [&mut [f32]; 4]) {
    let [kr, kz, kn, khn] = keep;
    let h3 = 3 * hidden;
    for (b, hb) in h.chunks_exact_mut(hidden).enumerate() {
        let (xb, gb) = (&x[h3 * b..h3 * (b + 1)], &g[h3 * b..h3 * (b + 1)]);
        let span = b * hidden..(b + 1) * hidden;
        let (r, z, n, hn) = (
            &mut kr[span.clone()],
            &mut kz[span.clone()],
            &mut kn[span.clone()],
            &mut khn[span],
        );
        for ((r, x), g) in r.iter_mut().zip(&xb[..hidden]).zip(&gb[..hidden]) {
            *r = sigmoid(x + g);
        }
        for ((z, x), g) in z.iter_mut().zip(&xb[hidden..2 * hidden]).zip(&gb[hidden..2 * hidden]) {
            *z = sigmoid(x + g);
        }
        hn.copy_from_slice(&gb[2 * hidden..]);
        for (((n, x), g), r) in n.iter_mut().zip(&xb[2 * hidden..]).zip(&*hn).zip(&*r) {
            *n = tanh(x + r * g);
        }
        for ((h, z), n) in hb.iter_mut().zip(&*z).zip(&*n) {
            *h = (1.0 - z) * n + z * *h;
        }
    }
}

/// Backward of one step for upstream gradients `d` (`[B, H]`, replaced by the direct part
/// of the gradient into h_{t−1}, z ⊙ d): writes the pre-activation gradients of the input
/// gates (`dx`) and of the hidden gates (`dg`), both `[B, 3H]`.
#[inline(always)]
fn step_rows_backward(acts: [&[f32]; 4], h_prev: &[f32], d: &mut [f32], dx: &mut [f32], dg: &mut [f32], hidden: usize) {
    let [r, z, n, hn] = acts;
    let h3 = 3 * hidden;
    for (b, db) in d.chunks_exact_mut(hidden).enumerate() {
        let o = b * hidden;
        let (dxr, rest) = dx[h3 * b..h3 * (b + 1)].split_at_mut(hidden);
        let (dxz, dxn) = rest.split_at_mut(hidden);
        let (dgr, rest) = dg[h3 * b..h3 * (b + 1)].split_at_mut(hidden);
        let (dgz, dgn) = rest.split_at_mut(hidden);
        for j in 0..hidden {
            let (rj, zj, nj, i) = (r[o + j], z[o + j], n[o + j], o + j);
            let dj = db[j];
            let d_pre_n = dj * (1.0 - zj) * (1.0 - nj * nj);
            let d_pre_z = dj * (h_prev[i] - nj) * zj * (1.0 - zj);
            let d_pre_r = d_pre_n * hn[i] * rj * (1.0 - rj);
            (dxr[j], dxz[j], dxn[j]) = (d_pre_r, d_pre_z, d_pre_n);
            (dgr[j], dgz[j], dgn[j]) = (d_pre_r, d_pre_z, d_pre_n * rj);
            db[j] = dj * zj;
        }
    }
}

/// `v` split into four equal parts.
fn quarters(v: &mut [f32]) -> [&mut [f32]; 4] {
    let q = v.len() / 4;
    let (a, rest) = v.split_at_mut(q);
    let (b, rest) = rest.split_at_mut(q);
    let (c, d) = rest.split_at_mut(q);
    [a, b, c, d]
}

/// A single GRU update from precomputed input gates and hidden gates (biases included),
/// for stepping; the gradient is the same arithmetic as the sequence's.
struct GruCell;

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
        let mut out = h.to_vec();
        let mut acts = vec![0.0f32; 4 * h.len()];
        let [r, z, n, hn] = quarters(&mut acts);
        vectorized(
            #[inline(always)]
            || step_rows(xg, hg, &mut out, hidden, [r, z, n, hn]),
        );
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
        let mut acts = vec![0.0f32; 4 * hv.len()];
        let mut scratch = hv.clone();
        vectorized(
            #[inline(always)]
            || step_rows(&xv, &gv, &mut scratch, hidden, quarters(&mut acts)),
        );
        let mut d = grad.flatten_all()?.to_vec1::<f32>()?;
        let mut dx = vec![0.0f32; xv.len()];
        let mut dg = vec![0.0f32; xv.len()];
        let q = hv.len();
        let parts = [&acts[..q], &acts[q..2 * q], &acts[2 * q..3 * q], &acts[3 * q..]];
        vectorized(
            #[inline(always)]
            || step_rows_backward(parts, &hv, &mut d, &mut dx, &mut dg, hidden),
        );
        let dev = h.device();
        Ok((
            Some(Tensor::from_vec(dx, xg.shape(), dev)?),
            Some(Tensor::from_vec(dg, hg.shape(), dev)?),
            Some(Tensor::from_vec(d, h.shape(), dev)?),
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

/// The whole recurrence as one op: inputs are the inputs x `[B·T, I]` (batch-major rows:
/// episode b's step t is row b·T + t), the weights side by side `[W_ih | W_hh]`
/// `[3H, I + H]` and both biases `[b_ih; b_hh]` `[6H]`; the output is every state
/// `[B·T, H]` from the zero state, in the same rows. Rows in and out, so the layers around
/// it need neither transposes nor reshapes (each reshape is a node whose gradient candle
/// zeroes and adds); the forward pass keeps r, z, n and h_n of every step (time-major) for
/// the backward pass.
///
/// The input projection x·W_ihᵀ is computed inside: as a node of its own, its gradient
/// `[B·T, 3H]` (96 MB at paper sizes) was zeroed and added to by candle's gradient store,
/// on freshly mapped pages, at every step. The op calls candle's matmul on the layouts
/// candle's own backward pass would, so every value is the two-node form's.
///
/// Clones share the saved activations, so that a caller outside autograd keeps them.
#[derive(Clone)]
struct GruSequence {
    batch: usize,
    t_len: usize,
    activations: Arc<Mutex<Vec<f32>>>,
}

/// `f(a [m, k] @ b [k, n])` through candle's matmul (no unsafe here, gemm speed there),
/// the product read where candle wrote it rather than copied out.
fn with_product<R>(
    a: &[f32],
    m: usize,
    k: usize,
    b: &Tensor,
    f: impl FnOnce(&[f32]) -> candle_core::Result<R>,
) -> candle_core::Result<R> {
    let a = Tensor::from_slice(a, (m, k), b.device())?;
    read_f32(&a.matmul(b)?, f)
}

/// Rows `[t]` of a batch-major `[B, T, width]` buffer, gathered into `out` (`[B, width]`),
/// plus `add` (a row) when given.
fn gather_step(src: &[f32], t: usize, t_len: usize, width: usize, add: Option<&[f32]>, out: &mut [f32]) {
    for (b, o) in out.chunks_exact_mut(width).enumerate() {
        let row = &src[(b * t_len + t) * width..(b * t_len + t + 1) * width];
        match add {
            Some(add) => {
                for ((o, r), a) in o.iter_mut().zip(row).zip(add) {
                    *o = r + a;
                }
            }
            None => o.copy_from_slice(row),
        }
    }
}

/// The inverse of [`gather_step`]: writes `rows` (`[B, width]`) to step `t` of `dst`.
fn scatter_step(rows: &[f32], t: usize, t_len: usize, width: usize, dst: &mut [f32]) {
    for (b, r) in rows.chunks_exact(width).enumerate() {
        dst[(b * t_len + t) * width..(b * t_len + t + 1) * width].copy_from_slice(r);
    }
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
        let (x, w, biases) = (
            contiguous_f32(s1, l1, self.name())?,
            contiguous_f32(s2, l2, self.name())?,
            contiguous_f32(s3, l3, self.name())?,
        );
        let (batch, t_len) = (self.batch, self.t_len);
        let (g3, inputs, hidden) = self.shapes(l1.dims(), l2.dims())?;
        if biases.len() != 2 * g3 {
            return Err(candle_core::Error::Msg(
                "gru-sequence: bias shape does not match".into(),
            ));
        }
        let (b_ih, b_hh) = biases.split_at(g3);
        let dev = candle_core::Device::Cpu;
        let (w_ih, w_hh) = split_columns(w, inputs, inputs + hidden);
        let xw = Tensor::from_slice(x, (batch * t_len, inputs), &dev)?
            .matmul(&Tensor::from_vec(w_ih, (g3, inputs), &dev)?.t()?)?;
        // W_hhᵀ once, as a [H, 3H] tensor for the per-step matmuls.
        let w_t = Tensor::from_vec(w_hh, (g3, hidden), &dev)?.t()?.contiguous()?;
        read_f32(&xw, |xw| self.recur(xw, b_ih, b_hh, &w_t, hidden))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _biases: &Tensor,
        hs: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (dx, dw_ih, dw_hh, db) = self.gradients(x, w, hs, grad)?;
        Ok((Some(dx), Some(Tensor::cat(&[&dw_ih, &dw_hh], 1)?), Some(db)))
    }
}

/// Splits each row of `[W_ih | W_hh]` (rows `inputs + H` long) into its two matrices.
fn split_columns(w: &[f32], inputs: usize, width: usize) -> (Vec<f32>, Vec<f32>) {
    let rows = w.len() / width;
    let (mut w_ih, mut w_hh) = (
        Vec::with_capacity(rows * inputs),
        Vec::with_capacity(w.len() - rows * inputs),
    );
    for row in w.chunks_exact(width) {
        let (a, b) = row.split_at(inputs);
        w_ih.extend_from_slice(a);
        w_hh.extend_from_slice(b);
    }
    (w_ih, w_hh)
}

impl GruSequence {
    fn new(batch: usize, t_len: usize) -> GruSequence {
        GruSequence {
            batch,
            t_len,
            activations: Arc::default(),
        }
    }

    /// The gradients of the inputs `x`, of W_ih, of W_hh and of both biases from the
    /// states' gradient `grad`, for the forward pass that gave the states `hs` with the
    /// weights `w = [W_ih | W_hh]`.
    fn gradients(
        &self,
        x: &Tensor,
        w: &Tensor,
        hs: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Tensor, Tensor, Tensor, Tensor)> {
        let (g3, inputs, _) = self.shapes(x.dims(), w.dims())?;
        let (dxw, dw_hh, db) = self.recur_backward(w.narrow(1, inputs, g3 / 3)?, hs, grad)?;
        // What candle's backward pass of `x.matmul(&w_ih.t())` computes from this
        // gradient: `grad.matmul(&rhs.t())` with rhs = W_ihᵀ (a product with W_ih itself),
        // and `lhs.t().matmul(&grad)`, transposed back by the transpose node.
        let w_ih = w.narrow(1, 0, inputs)?.contiguous()?;
        let dx = dxw.matmul(&w_ih)?;
        let dw_ih = x.t()?.matmul(&dxw)?.t()?;
        Ok((dx, dw_ih, dw_hh, db))
    }

    /// (3H, I, H) from the inputs' and the weights' dimensions.
    fn shapes(&self, x: &[usize], w: &[usize]) -> candle_core::Result<(usize, usize, usize)> {
        match (x, w) {
            ([rows, i], [g3, width]) if *rows == self.batch * self.t_len && g3 % 3 == 0 && *width == i + g3 / 3 => {
                Ok((*g3, *i, g3 / 3))
            }
            _ => Err(candle_core::Error::Msg(
                "gru-sequence: inputs must be [B·T, I] and weights [3H, I + H]".into(),
            )),
        }
    }

    /// The recurrence from the input gates `xw` (`[B·T, 3H]`, without their bias).
    fn recur(
        &self,
        xw: &[f32],
        b_ih: &[f32],
        b_hh: &[f32],
        w_t: &Tensor,
        hidden: usize,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (batch, t_len, g3) = (self.batch, self.t_len, 3 * hidden);
        let step = batch * hidden;
        let mut out = vec![0.0f32; t_len * step];
        let mut acts = vec![0.0f32; 4 * t_len * step];
        let [r_all, z_all, n_all, hn_all] = quarters(&mut acts);
        let mut h = vec![0.0f32; step];
        let mut x = vec![0.0f32; batch * g3];
        let mut hg = vec![0.0f32; batch * g3];
        for t in 0..t_len {
            with_product(&h, batch, hidden, w_t, |product| {
                for (row, product) in hg.chunks_exact_mut(g3).zip(product.chunks_exact(g3)) {
                    for ((g, p), b) in row.iter_mut().zip(product).zip(b_hh) {
                        *g = p + b;
                    }
                }
                Ok(())
            })?;
            gather_step(xw, t, t_len, g3, Some(b_ih), &mut x);
            let span = t * step..(t + 1) * step;
            let keep = [
                &mut r_all[span.clone()],
                &mut z_all[span.clone()],
                &mut n_all[span.clone()],
                &mut hn_all[span],
            ];
            vectorized(
                #[inline(always)]
                || step_rows(&x, &hg, &mut h, hidden, keep),
            );
            scatter_step(&h, t, t_len, hidden, &mut out);
        }
        *self.activations.lock().unwrap_or_else(|p| p.into_inner()) = acts;
        Ok((CpuStorage::F32(out), Shape::from((batch * t_len, hidden))))
    }

    /// Backpropagation through time from the states' gradient `grad`: the gradients of
    /// the input gates `[B·T, 3H]`, of `w_hh` and of both biases.
    fn recur_backward(
        &self,
        w_hh: Tensor,
        hs: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Tensor, Tensor, Tensor)> {
        let (batch, t_len) = (self.batch, self.t_len);
        let (g3, hidden) = (w_hh.dim(0)?, w_hh.dim(1)?);
        let dev = w_hh.device().clone();
        let acts = self.activations.lock().unwrap_or_else(|p| p.into_inner());
        let (step, step3) = (batch * hidden, batch * g3);
        let all = t_len * step;
        if acts.len() != 4 * all {
            return Err(candle_core::Error::Msg("gru-sequence: backward before forward".into()));
        }
        // Previous states h_{t−1} of every t, time-major (zeros first).
        let mut h_prev = vec![0.0f32; all];
        read_f32(hs, |hv| {
            for t in 1..t_len {
                gather_step(hv, t - 1, t_len, hidden, None, &mut h_prev[t * step..(t + 1) * step]);
            }
            Ok(())
        })?;
        let w_c = w_hh.contiguous()?;
        let mut dx = vec![0.0f32; t_len * step3];
        let mut dx_t = vec![0.0f32; step3];
        let mut dg = vec![0.0f32; t_len * step3];
        let mut dh = vec![0.0f32; step];
        let mut dy_t = vec![0.0f32; step];
        read_f32(grad, |dy| {
            for t in (0..t_len).rev() {
                let span = t * step..(t + 1) * step;
                gather_step(dy, t, t_len, hidden, None, &mut dy_t);
                for (d, y) in dh.iter_mut().zip(&dy_t) {
                    *d += y;
                }
                let at = |k: usize| &acts[k * all + span.start..k * all + span.end];
                vectorized(
                    #[inline(always)]
                    || {
                        step_rows_backward(
                            [at(0), at(1), at(2), at(3)],
                            &h_prev[span.clone()],
                            &mut dh,
                            &mut dx_t,
                            &mut dg[t * step3..(t + 1) * step3],
                            hidden,
                        )
                    },
                );
                scatter_step(&dx_t, t, t_len, g3, &mut dx);
                // Through W_hh into h_{t−1}.
                if t > 0 {
                    with_product(&dg[t * step3..(t + 1) * step3], batch, g3, &w_c, |through| {
                        for (a, b) in dh.iter_mut().zip(through) {
                            *a += b;
                        }
                        Ok(())
                    })?;
                }
            }
            Ok(())
        })?;
        // The biases' gradients are column sums (candle's strided reduction is slow here).
        let mut db = vec![0.0f32; 2 * g3];
        let (db_ih, db_hh) = db.split_at_mut(g3);
        vectorized(
            #[inline(always)]
            || {
                for (sum, rows) in [(db_ih, &dx), (db_hh, &dg)] {
                    for row in rows.chunks_exact(g3) {
                        for (s, r) in sum.iter_mut().zip(row) {
                            *s += r;
                        }
                    }
                }
            },
        );
        // dg and h_prev move into the weight gradient's product: at paper sizes each is
        // tens of megabytes, and a copy lands on freshly mapped pages the kernel must clear.
        let dw = Tensor::from_vec(dg, (t_len * batch, g3), &dev)?
            .t()?
            .matmul(&Tensor::from_vec(h_prev, (t_len * batch, hidden), &dev)?)?;
        Ok((
            Tensor::from_vec(dx, (t_len * batch, g3), &dev)?,
            dw,
            Tensor::from_vec(db, 2 * g3, &dev)?,
        ))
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
        Ok(self
            .forward_rows(&x.reshape((b * t, i))?, b, t)?
            .reshape((b, t, self.hidden))?)
    }

    /// [`Gru::forward`] on `batch` sequences of `t_len` steps given as rows `[B·T, inputs]`
    /// (episode b's step t in row b·T + t); returns the states in the same rows `[B·T, H]`.
    pub fn forward_rows(&self, x: &Tensor, batch: usize, t_len: usize) -> Result<Tensor> {
        let weights = Tensor::cat(&[&self.w_ih, &self.w_hh], 1)?;
        let biases = Tensor::cat(&[&self.b_ih, &self.b_hh], 0)?;
        Ok(x.contiguous()?
            .apply_op3(&weights, &biases, GruSequence::new(batch, t_len))?)
    }

    /// [`Gru::forward_rows`] outside candle's autograd, with the same values bit for bit:
    /// the states, and what [`Gru::backward_taped`] needs.
    pub fn forward_taped(&self, x: &Tensor, batch: usize, t_len: usize) -> Result<(Tensor, GruTape)> {
        let x = x.detach().contiguous()?;
        let weights = Tensor::cat(&[&self.w_ih.detach(), &self.w_hh.detach()], 1)?;
        let biases = Tensor::cat(&[&self.b_ih.detach(), &self.b_hh.detach()], 0)?;
        let op = GruSequence::new(batch, t_len);
        let states = x.apply_op3(&weights, &biases, op.clone())?;
        let tape = GruTape {
            op,
            x,
            weights,
            states: states.clone(),
        };
        Ok((states, tape))
    }

    /// The gradients of the GRU's weights and biases from the gradient `d_states` of the
    /// states of [`Gru::forward_taped`], stored in `grads` under the parameters' tensors,
    /// and the gradient of its inputs, returned: the values candle's `backward` gives
    /// through [`Gru::forward_rows`], by the same arithmetic.
    pub fn backward_taped(&self, tape: GruTape, d_states: &Tensor, grads: &mut GradStore) -> Result<Tensor> {
        let (dx, dw_ih, dw_hh, db) =
            tape.op
                .gradients(&tape.x, &tape.weights, &tape.states, &d_states.contiguous()?)?;
        let g3 = 3 * self.hidden;
        grads.insert(&self.w_ih, dw_ih.contiguous()?);
        grads.insert(&self.w_hh, dw_hh);
        grads.insert(&self.b_ih, db.narrow(0, 0, g3)?.contiguous()?);
        grads.insert(&self.b_hh, db.narrow(0, g3, g3)?.contiguous()?);
        Ok(dx)
    }
}

/// What [`Gru::forward_taped`] keeps for [`Gru::backward_taped`]: the op with its saved
/// gate activations, its inputs, its weights side by side and the states it gave.
pub struct GruTape {
    op: GruSequence,
    x: Tensor,
    weights: Tensor,
    states: Tensor,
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
