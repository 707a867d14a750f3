//! Network building blocks. MLP hidden layers are Linear → ELU → LayerNorm (docs/design.md §4),
//! the part after the matmul fused into one op ([`crate::numerics::fused`]).

use crate::numerics::fused::{add_bias, elu_layer_norm};
use crate::Result;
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

/// A `[rows, cols]` f32 tensor from row-major data.
pub fn matrix(data: Vec<f32>, rows: usize, cols: usize) -> Result<Tensor> {
    Ok(Tensor::from_vec(data, (rows, cols), &Device::Cpu)?)
}
