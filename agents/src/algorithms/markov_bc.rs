//! Markov behavioural cloning: an MLP on the current imitator observation alone, cloned
//! from the expert's demonstrations (the "BC" of Swamy et al. 2022, beside their BC-SEQ,
//! which is `naive-bc`). Without a history it cannot read θ off its own past actions, so
//! it cannot be confounded the way the recurrent clone is; nor can it infer θ from the
//! indicators over time. It is the baseline a remedy must beat: whether history helps or
//! hurts under a hidden θ.
//!
//! It is oracle BC's network and cloning loop (`oracle_bc.rs`) with no θ in its input,
//! trained on naive BC's budget (`BcConfig`: the same demonstrations, steps, batch and
//! rate) with the oracle's MLP widths. Its actor does not read the θ it is handed.

use crate::acting::episode::Episode;
use crate::acting::head::ActionHead;
use crate::acting::policy::BatchPolicy;
use crate::algorithms::naive_bc::BcConfig;
use crate::algorithms::oracle_bc::OracleBc;
use crate::numerics::nn::Params;
use crate::numerics::normalizer::RunningNorm;
use crate::records::curve::CurvePoint;
use crate::Result;
use envs::OwnedAction;

pub struct MarkovBc {
    /// The MLP with no θ input (its parameters named `markov`).
    mlp: OracleBc,
}

impl MarkovBc {
    pub fn new(obs_dim: usize, head: ActionHead, hidden: &[usize], seed: u64) -> Result<Self> {
        Ok(MarkovBc {
            mlp: OracleBc::named("markov", obs_dim, 0, head, hidden, seed)?,
        })
    }

    pub fn params(&self) -> &Params {
        &self.mlp.params
    }

    pub fn norm(&self) -> &RunningNorm {
        &self.mlp.norm
    }

    pub fn set_norm(&mut self, norm: RunningNorm) {
        self.mlp.norm = norm;
    }

    /// Fits the policy to the demonstrations' (observation, action) pairs; returns the
    /// losses, and hands out the curve's rows as naive BC does.
    pub fn train(
        &self,
        demos: &[Episode],
        config: &BcConfig,
        seed: u64,
        on_point: &mut dyn FnMut(&CurvePoint),
    ) -> Result<Vec<f64>> {
        self.mlp.train(demos, config, seed, on_point)
    }
}

/// Markov BC acting in lockstep episodes, on each episode's current observation.
pub struct MarkovActor<'a> {
    pub policy: &'a MarkovBc,
}

impl BatchPolicy for MarkovActor<'_> {
    fn distributions(&mut self, imitator: &[&[f64]]) -> Result<Vec<Vec<f32>>> {
        let steps: Vec<(&[f64], &[f64])> = imitator.iter().map(|o| (*o, &[][..])).collect();
        self.policy.mlp.distributions(&steps)
    }
    fn taken(&mut self, _actions: &[OwnedAction]) {}
    fn head(&self) -> ActionHead {
        self.policy.mlp.head().kind
    }
    fn action_std(&self) -> Result<Option<Vec<f32>>> {
        self.policy.mlp.head().action_std()
    }
}
