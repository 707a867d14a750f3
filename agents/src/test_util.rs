//! Helpers shared by the unit tests of the fused ops.

use candle_core::Tensor;

/// Largest absolute elementwise difference of two tensors of one shape.
pub fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    let diff = (a - b)
        .and_then(|d| d.abs())
        .and_then(|d| d.flatten_all())
        .and_then(|d| d.max(0));
    diff.and_then(|d| d.to_scalar::<f32>()).unwrap_or(f32::INFINITY)
}
