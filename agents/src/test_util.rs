//! Helpers shared by the unit tests of the fused ops and the hand-differentiated networks:
//! gradients compared bit for bit, and random episodes to compare them on.

use crate::acting::episode::Episode;
use crate::acting::head::ActionHead;
use crate::numerics::nn::Params;
use candle_core::backprop::GradStore;
use candle_core::Tensor;
use envs::OwnedAction;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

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

/// Asserts that the hand-differentiated `by_hand` holds candle's gradients `by_candle`
/// bit for bit, and that `count` of `params` have one (`what` names the case).
pub fn assert_same_gradients(params: &Params, by_candle: &GradStore, by_hand: &GradStore, count: usize, what: &str) {
    let expected = gradient_bits(params, by_candle);
    assert_eq!(expected.len(), count, "{what}: every parameter has a gradient");
    assert_eq!(gradient_bits(params, by_hand), expected, "{what}");
}

/// An action of `head` drawn uniformly: each dimension in [-1, 1), or any of the choices.
pub fn random_action(head: ActionHead, rng: &mut ChaCha8Rng) -> OwnedAction {
    match head {
        ActionHead::Gaussian(d) => OwnedAction::Continuous((0..d).map(|_| rng.random_range(-1.0..1.0)).collect()),
        ActionHead::Categorical(n) => OwnedAction::Discrete(rng.random_range(0..n)),
    }
}

/// `count` episodes of `len` steps, every observation (the last one's too) drawn uniformly
/// in [-1, 1)^`obs_dim` and every action by [`random_action`].
pub fn random_episodes(
    count: usize,
    len: usize,
    obs_dim: usize,
    head: ActionHead,
    rng: &mut ChaCha8Rng,
) -> Vec<Episode> {
    let row = |rng: &mut ChaCha8Rng| -> Vec<f64> { (0..obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect() };
    (0..count)
        .map(|_| Episode {
            obs: (0..len).map(|_| row(rng)).collect(),
            actions: (0..len).map(|_| random_action(head, rng)).collect(),
            last_obs: row(rng),
            latent: vec![],
        })
        .collect()
}
