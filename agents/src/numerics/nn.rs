//! Network building blocks. MLP hidden layers are Linear → ELU → LayerNorm (docs/design.md §4),
//! the part after the matmul fused into one op ([`crate::numerics::fused`]).

use crate::numerics::fused::{
    add_bias, column_sums, elu_layer_norm, elu_layer_norm_backward, elu_layer_norm_forward, read_f32, Saved,
};
use crate::Result;
use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor, Var};
use candle_nn::VarMap;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Named trainable parameters with seeded initialisation (candle's own initialisers draw
/// from an unseeded generator, which would make runs irreproducible).
pub struct Params {
    map: VarMap,
    rng: ChaCha8Rng,
}

impl Params {
    pub fn new(seed: u64) -> Params {
        Params {
            map: VarMap::new(),
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// Registers a parameter of `shape` filled by `init`.
    pub fn tensor(
        &mut self,
        name: &str,
        shape: &[usize],
        mut init: impl FnMut(&mut ChaCha8Rng) -> f32,
    ) -> Result<Tensor> {
        let n = shape.iter().product();
        let values: Vec<f32> = (0..n).map(|_| init(&mut self.rng)).collect();
        let var = Var::from_tensor(&Tensor::from_vec(values, shape, &Device::Cpu)?)?;
        let tensor = var.as_tensor().clone();
        self.map
            .data()
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert(name.to_string(), var);
        Ok(tensor)
    }

    /// The variables in a stable (name-sorted) order.
    pub fn vars(&self) -> Vec<(String, Var)> {
        let data = self.map.data().lock().unwrap_or_else(|p| p.into_inner());
        let mut vars: Vec<(String, Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        vars
    }
}

/// A dense layer `x Wᵀ + b`.
#[derive(Clone, Debug)]
pub struct Linear {
    pub weight: Tensor,
    pub bias: Tensor,
}

impl Linear {
    /// Kaiming-uniform weights scaled by `gain`, zero bias.
    pub fn new(p: &mut Params, name: &str, inputs: usize, outputs: usize, gain: f64) -> Result<Linear> {
        let bound = (gain * (3.0 / inputs as f64).sqrt()) as f32;
        let weight = p.tensor(&format!("{name}.weight"), &[outputs, inputs], |r| {
            r.random_range(-bound..=bound)
        })?;
        let bias = p.tensor(&format!("{name}.bias"), &[outputs], |_| 0.0)?;
        Ok(Linear { weight, bias })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(add_bias(&x.matmul(&self.weight.t()?)?, &self.bias)?)
    }
}

/// Multi-layer perceptron: hidden layers Linear → ELU → LayerNorm, then a linear output.
#[derive(Clone, Debug)]
pub struct Mlp {
    /// Per hidden layer: the linear map and the LayerNorm's `[γ; β]` (shape `[2, H]`).
    hidden: Vec<(Linear, Tensor)>,
    /// `None` for a feature extractor that ends with its last hidden layer.
    out: Option<Linear>,
}

impl Mlp {
    /// `out_gain` scales the output layer's initial weights (small for policy heads, so
    /// that the initial policy is close to its mean-zero prior).
    pub fn new(
        p: &mut Params,
        name: &str,
        inputs: usize,
        hidden: &[usize],
        outputs: usize,
        out_gain: f64,
    ) -> Result<Mlp> {
        let (layers, width) = Self::hidden_layers(p, name, inputs, hidden)?;
        let out = Linear::new(p, &format!("{name}.out"), width, outputs, out_gain)?;
        Ok(Mlp {
            hidden: layers,
            out: Some(out),
        })
    }

    /// Hidden layers only: the output is the last hidden layer's normalised activations.
    pub fn features(p: &mut Params, name: &str, inputs: usize, hidden: &[usize]) -> Result<Mlp> {
        let (layers, _) = Self::hidden_layers(p, name, inputs, hidden)?;
        Ok(Mlp {
            hidden: layers,
            out: None,
        })
    }

    fn hidden_layers(
        p: &mut Params,
        name: &str,
        inputs: usize,
        hidden: &[usize],
    ) -> Result<(Vec<(Linear, Tensor)>, usize)> {
        let mut layers = Vec::with_capacity(hidden.len());
        let mut width = inputs;
        for (i, &h) in hidden.iter().enumerate() {
            let lin = Linear::new(p, &format!("{name}.l{i}"), width, h, 1.0)?;
            // γ = 1 (first row), β = 0 (second row).
            let mut k = 0;
            let affine = p.tensor(&format!("{name}.ln{i}.affine"), &[2, h], |_| {
                k += 1;
                if k <= h {
                    1.0
                } else {
                    0.0
                }
            })?;
            layers.push((lin, affine));
            width = h;
        }
        Ok((layers, width))
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for (lin, affine) in &self.hidden {
            let z = h.matmul(&lin.weight.t()?)?;
            h = elu_layer_norm(&z, &lin.bias, affine)?;
        }
        match &self.out {
            Some(out) => out.forward(&h),
            None => Ok(h),
        }
    }
}

/// What [`Mlp::forward_taped`] keeps for [`Mlp::backward_taped`]: each hidden layer's input
/// and its ELU+LayerNorm's saved values, and the output layer's input.
pub struct MlpTape {
    hidden: Vec<(Tensor, Saved)>,
    last: Tensor,
}

impl Mlp {
    /// The forward pass of [`Mlp::forward`], with the same values bit for bit, but outside
    /// candle's autograd: nothing is recorded on the weights, and what the backward pass
    /// needs is kept in the tape.
    pub fn forward_taped(&self, x: &Tensor) -> Result<(Tensor, MlpTape)> {
        let mut h = x.contiguous()?;
        let mut hidden = Vec::with_capacity(self.hidden.len());
        for (lin, affine) in &self.hidden {
            let z = h.matmul(&lin.weight.detach().t()?)?;
            let (out, saved) = read_f32(&z, |z| {
                read_f32(&lin.bias, |b| read_f32(affine, |a| elu_layer_norm_forward(z, b, a)))
            })?;
            let next = Tensor::from_vec(out, z.shape(), z.device())?;
            hidden.push((h, saved));
            h = next;
        }
        let out = match &self.out {
            Some(out) => add_bias(&h.matmul(&out.weight.detach().t()?)?, &out.bias.detach())?,
            None => h.clone(),
        };
        Ok((out, MlpTape { hidden, last: h }))
    }

    /// The forward pass outside candle's autograd, for acting: [`Mlp::forward`]'s values,
    /// with nothing recorded for a backward pass.
    pub fn infer(&self, x: &Tensor) -> Result<Tensor> {
        Ok(self.forward_taped(x)?.0)
    }

    /// The gradients of every weight, bias and LayerNorm affine of the MLP from the
    /// gradient `d_out` of the output of [`Mlp::forward_taped`], stored in `grads` under the
    /// parameters' tensors. They are the values candle's `backward` gives through
    /// [`Mlp::forward`], computed by the same products on the same layouts, but without its
    /// gradient store's zero-filled sums and without the input's gradient, which nothing
    /// uses.
    pub fn backward_taped(&self, tape: MlpTape, d_out: &Tensor, grads: &mut GradStore) -> Result<()> {
        self.backward(tape, d_out, grads, false).map(|_| ())
    }

    /// [`Mlp::backward_taped`], also returning the gradient of the MLP's input (candle's
    /// value for it), for a network whose input is another network's output.
    pub fn backward_taped_to_input(&self, tape: MlpTape, d_out: &Tensor, grads: &mut GradStore) -> Result<Tensor> {
        let d = self.backward(tape, d_out, grads, true)?;
        d.ok_or_else(|| crate::AgentError::Config("no input gradient".into()))
    }

    fn backward(&self, tape: MlpTape, d_out: &Tensor, grads: &mut GradStore, to_input: bool) -> Result<Option<Tensor>> {
        let mut d = d_out.contiguous()?;
        if let Some(out) = &self.out {
            let k = out.bias.elem_count();
            let db = read_f32(&d, |g| Ok(column_sums(g, k)))?;
            grads.insert(&out.bias, Tensor::from_vec(db, out.bias.shape(), d.device())?);
            grads.insert(&out.weight, weight_gradient(&tape.last, &d)?);
            if to_input || !self.hidden.is_empty() {
                d = d.matmul(&out.weight.detach())?;
            }
        }
        for (i, ((lin, affine), (input, saved))) in self.hidden.iter().zip(tape.hidden).enumerate().rev() {
            let (dz, dbias, daffine) = read_f32(affine, |a| read_f32(&d, |g| elu_layer_norm_backward(&saved, g, a)))?;
            let dev = d.device().clone();
            let dz = Tensor::from_vec(dz, (input.dim(0)?, lin.bias.elem_count()), &dev)?;
            grads.insert(&lin.bias, Tensor::from_vec(dbias, lin.bias.shape(), &dev)?);
            grads.insert(affine, Tensor::from_vec(daffine, affine.shape(), &dev)?);
            grads.insert(&lin.weight, weight_gradient(&input, &dz)?);
            if to_input || i > 0 {
                d = dz.matmul(&lin.weight.detach())?;
            }
        }
        Ok(to_input.then_some(d))
    }
}

impl Mlp {
    /// `loss` of the MLP's output on `x`, and its gradients in the MLP's parameters and in
    /// whatever else `loss` reads (an action head's log-std): the values candle's
    /// `backward` gives through [`Mlp::forward`], bit for bit, with the MLP's part
    /// differentiated by [`Mlp::backward_taped`] and only the loss on candle's autograd,
    /// from the output as a leaf.
    pub fn differentiate(
        &self,
        x: &Tensor,
        loss: impl FnOnce(&Tensor) -> Result<Tensor>,
    ) -> Result<(Tensor, GradStore)> {
        let (out, tape) = self.forward_taped(x)?;
        let (loss, d_out, mut grads) = loss_from_leaf(&out, loss)?;
        self.backward_taped(tape, &d_out, &mut grads)?;
        Ok((loss, grads))
    }
}

/// `loss` of a network's output `out` with the output as a leaf of candle's autograd: the
/// loss, the output's gradient, and the gradients of whatever else the loss reads. The
/// network's own part is then differentiated by hand from the output's gradient.
pub fn loss_from_leaf(
    out: &Tensor,
    loss: impl FnOnce(&Tensor) -> Result<Tensor>,
) -> Result<(Tensor, Tensor, GradStore)> {
    let out = Var::from_tensor(out)?;
    let loss = loss(out.as_tensor())?;
    let mut grads = loss.backward()?;
    let d_out = grads
        .remove(out.as_tensor())
        .ok_or_else(|| crate::AgentError::Config("the loss does not depend on the network's output".into()))?;
    Ok((loss, d_out, grads))
}

/// The gradient of `W` in `x Wᵀ` from the output's gradient `d`: `(xᵀ d)ᵀ`, the product
/// candle's matmul backward takes, on the same strided `xᵀ`.
fn weight_gradient(x: &Tensor, d: &Tensor) -> Result<Tensor> {
    Ok(x.t()?.matmul(d)?.t()?.contiguous()?)
}

/// The `[n, width]` matrix of the picked items' rows, in order: `rows[i]` holds item `i`'s
/// rows, each `width` long, concatenated.
pub fn stack_rows(rows: &[Vec<f32>], picked: impl IntoIterator<Item = usize>, width: usize) -> Result<Tensor> {
    let data: Vec<f32> = picked.into_iter().flat_map(|i| rows[i].iter().copied()).collect();
    let n = data.len() / width;
    matrix(data, n, width)
}

/// A `[rows, cols]` f32 tensor from row-major data.
pub fn matrix(data: Vec<f32>, rows: usize, cols: usize) -> Result<Tensor> {
    Ok(Tensor::from_vec(data, (rows, cols), &Device::Cpu)?)
}
