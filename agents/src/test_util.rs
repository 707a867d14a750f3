//! Helpers shared by the unit tests of the fused ops and the hand-differentiated networks.

use crate::numerics::nn::Params;
use candle_core::backprop::GradStore;
use candle_core::Tensor;

/// Every parameter's gradient in `grads`, by name, as bits, `-0.0` read as `0.0` (candle's
/// gradient store adds each gradient to zeros, which turns a negative zero positive; Adam's
/// step is the same for either).
pub fn gradient_bits(params: &Params, grads: &GradStore) -> Vec<(String, Vec<u32>)> {
    params
        .vars()
        .into_iter()
        .filter_map(|(name, var)| {
            let g = grads.get(var.as_tensor())?.flatten_all().ok()?.to_vec1::<f32>().ok()?;
            Some((name, g.iter().map(|x| (x + 0.0).to_bits()).collect()))
        })
        .collect()
}

/// Largest absolute elementwise difference of two tensors of one shape.
pub fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    let diff = (a - b)
        .and_then(|d| d.abs())
        .and_then(|d| d.flatten_all())
        .and_then(|d| d.max(0));
    diff.and_then(|d| d.to_scalar::<f32>()).unwrap_or(f32::INFINITY)
}
