//! π(a | sₜ, bₜ): an MLP on the normalised observation ⊕ a belief about θ, with an action
//! head. The policy that the deconfounded imitator clones on its encoder's belief and
//! `exact-belief` on the exact posterior: one network, so that the two differ only in the
//! belief they read.

use crate::acting::head::{ActionHead, PolicyHead, INITIAL_LOG_STD};
use crate::numerics::nn::{stack_rows, Mlp, Params};
use crate::numerics::optim::AdamW;
use crate::Result;
use candle_core::{Device, Tensor};
use envs::OwnedAction;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;

pub struct BeliefPolicy {
    /// Named `policy.*` (the MLP) and the head's own parameters.
    pub params: Params,
    mlp: Mlp,
    pub head: PolicyHead,
    /// Observation ⊕ belief.
    width: usize,
}

impl BeliefPolicy {
    /// A fresh policy over `obs_dim` observations and `belief_dim` belief entries, its
    /// parameters drawn from `seed`.
    pub fn new(obs_dim: usize, belief_dim: usize, hidden: &[usize], head: ActionHead, seed: u64) -> Result<Self> {
        let mut params = Params::new(seed);
        let width = obs_dim + belief_dim;
        let mlp = Mlp::new(&mut params, "policy", width, hidden, head.outputs(), 0.1)?;
        let head = PolicyHead::new(&mut params, head, INITIAL_LOG_STD)?;
        Ok(BeliefPolicy {
            params,
            mlp,
            head,
            width,
        })
    }

    /// The input width: observation ⊕ belief.
    pub fn width(&self) -> usize {
        self.width
    }

    /// The head's outputs for `rows` (each `width` long, concatenated).
    pub fn forward(&self, rows: Vec<f32>) -> Result<Tensor> {
        let n = rows.len() / self.width;
        self.forward_tensor(&Tensor::from_vec(rows, (n, self.width), &Device::Cpu)?)
    }

    /// The head's outputs for `[n, width]` rows, differentiable in the rows (a belief that
    /// is itself being learned).
    pub fn forward_tensor(&self, rows: &Tensor) -> Result<Tensor> {
        self.mlp.forward(rows)
    }

    /// The action distributions for `rows`.
    pub fn distributions(&self, rows: Vec<f32>) -> Result<Vec<Vec<f32>>> {
        self.head.distributions(&self.forward(rows)?)
    }

    /// `steps` behavioural-cloning steps: each on `batch` episodes drawn from `demos`, whose
    /// input rows (every step's observation ⊕ belief) are `rows`. The negative
    /// log-likelihoods of the steps, summed.
    pub fn clone_steps(
        &self,
        opt: &mut AdamW,
        rows: &[Vec<f32>],
        demos: &[crate::acting::episode::Episode],
        batch: usize,
        steps: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<f64> {
        let mut nll_sum = 0.0;
        for _ in 0..steps {
            let idx = sample(rng, demos.len(), batch.min(demos.len()));
            let x = stack_rows(rows, idx.iter(), self.width)?;
            let actions: Vec<&OwnedAction> = idx.iter().flat_map(|i| demos[i].actions.iter()).collect();
            let (nll, grads) = self.mlp.differentiate(&x, |out| self.head.nll(out, &actions))?;
            opt.step(&grads, Some(1.0))?;
            nll_sum += f64::from(nll.to_scalar::<f32>()?);
        }
        Ok(nll_sum)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numerics::nn::matrix;
    use crate::test_util::{assert_same_gradients, random_action};
    use rand::{Rng, SeedableRng};

    /// The cloning loss's gradients, taken by hand through the MLP, are candle's bit for
    /// bit, for both heads (the log-std's included).
    #[test]
    fn hand_differentiated_cloning_gives_candles_gradients_bit_for_bit() {
        for head in [ActionHead::Gaussian(3), ActionHead::Categorical(4)] {
            let policy = BeliefPolicy::new(5, 2, &[16, 8], head, 3).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let rows = 29;
            let x: Vec<f32> = (0..rows * policy.width())
                .map(|_| rng.random_range(-2.0..2.0))
                .collect();
            let actions: Vec<OwnedAction> = (0..rows).map(|_| random_action(head, &mut rng)).collect();
            let actions: Vec<&OwnedAction> = actions.iter().collect();
            let nll = |out: &Tensor| policy.head.nll(out, &actions);
            let x = matrix(x, rows, policy.width()).unwrap();
            let by_candle = nll(&policy.forward_tensor(&x).unwrap()).unwrap().backward().unwrap();
            let (loss, by_hand) = policy.mlp.differentiate(&x, nll).unwrap();
            let learned_std = usize::from(matches!(head, ActionHead::Gaussian(_)));
            let what = format!("{head:?}");
            assert_same_gradients(&policy.params, &by_candle, &by_hand, 8 + learned_std, &what);
            assert!(loss.to_scalar::<f32>().unwrap().is_finite());
        }
    }
}
