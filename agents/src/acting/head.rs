//! The action distribution a policy network's outputs parameterise: logits of a
//! categorical (the bandit) or the means of a Gaussian with a learned, state-independent
//! log-std (the robots). Every policy here — PPO's actor, the BC imitators, DAgger, GAIL's
//! generator, the deconfounded policy — reads its log-likelihood, entropy and samples
//! from this one place.

use crate::numerics::fused::{gaussian_entropy, gaussian_log_prob};
use crate::numerics::nn::Params;
use crate::{AgentError, Result};
use candle_core::{Device, Tensor, D};
use envs::OwnedAction;
use serde::{Deserialize, Serialize};

/// The kind and size of an action distribution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ActionHead {
    /// Logits over `n` choices.
    Categorical(usize),
    /// Means of a `dim`-dimensional Gaussian with a learned state-independent log-std.
    Gaussian(usize),
}

impl ActionHead {
    pub fn outputs(self) -> usize {
        match self {
            ActionHead::Categorical(n) | ActionHead::Gaussian(n) => n,
        }
    }
}

/// The log-std every imitator's Gaussian head starts from (std ≈ 0.61).
pub const INITIAL_LOG_STD: f32 = -0.5;

/// An action head with its parameters: the learned log-std of a Gaussian.
pub struct PolicyHead {
    pub kind: ActionHead,
    log_std: Option<Tensor>,
}

impl PolicyHead {
    /// A head whose Gaussian log-std (parameter `log_std` in `params`) starts at `init`.
    pub fn new(params: &mut Params, kind: ActionHead, init: f32) -> Result<Self> {
        let log_std = match kind {
            ActionHead::Gaussian(d) => Some(params.tensor("log_std", &[d], |_| init)?),
            ActionHead::Categorical(_) => None,
        };
        Ok(PolicyHead { kind, log_std })
    }

    /// A network whose outputs are not an action distribution (an encoder): it encodes
    /// actions of `kind` but has no distribution parameters of its own.
    pub fn encoding_only(kind: ActionHead) -> Self {
        PolicyHead { kind, log_std: None }
    }

    fn log_std(&self) -> Result<&Tensor> {
        self.log_std
            .as_ref()
            .ok_or_else(|| AgentError::Config("Gaussian head without log-std".into()))
    }

    /// The cloning loss: the mean negative log-likelihood of `actions` under `outputs`.
    pub fn nll(&self, outputs: &Tensor, actions: &[&OwnedAction]) -> Result<Tensor> {
        Ok(self.log_prob(outputs, actions)?.mean_all()?.neg()?)
    }

    /// Log-likelihood of `actions` under the head outputs `[N, outputs]`, per row.
    pub fn log_prob(&self, outputs: &Tensor, actions: &[&OwnedAction]) -> Result<Tensor> {
        let dev = Device::Cpu;
        match self.kind {
            ActionHead::Categorical(n) => {
                let idx: Vec<u32> = actions
                    .iter()
                    .map(|a| match a {
                        OwnedAction::Discrete(i) if *i < n => Ok(*i as u32),
                        _ => Err(AgentError::Config("expected a discrete action".into())),
                    })
                    .collect::<Result<_>>()?;
                let idx = Tensor::from_vec(idx, (actions.len(), 1), &dev)?;
                let logp = candle_nn::ops::log_softmax(outputs, D::Minus1)?;
                Ok(logp.gather(&idx, 1)?.squeeze(1)?)
            }
            ActionHead::Gaussian(d) => {
                let mut flat = Vec::with_capacity(actions.len() * d);
                for a in actions {
                    match a {
                        OwnedAction::Continuous(v) if v.len() == d => flat.extend(v.iter().map(|&x| x as f32)),
                        _ => return Err(AgentError::Config("expected a continuous action".into())),
                    }
                }
                self.gaussian_log_prob(outputs, &Tensor::from_vec(flat, (actions.len(), d), &dev)?)
            }
        }
    }

    /// Log-density of the action rows `actions` `[N, dim]` under N(means, exp(log_std)²).
    pub fn gaussian_log_prob(&self, means: &Tensor, actions: &Tensor) -> Result<Tensor> {
        Ok(gaussian_log_prob(means, self.log_std()?, actions)?)
    }

    /// Mean entropy of the distributions given by head outputs `[N, outputs]` (a
    /// Gaussian's does not depend on them).
    pub fn entropy(&self, outputs: &Tensor) -> Result<Tensor> {
        match self.kind {
            ActionHead::Categorical(_) => {
                let logp = candle_nn::ops::log_softmax(outputs, D::Minus1)?;
                Ok((logp.exp()? * &logp)?.sum(D::Minus1)?.mean_all()?.neg()?)
            }
            ActionHead::Gaussian(_) => Ok(gaussian_entropy(self.log_std()?)?),
        }
    }

    /// The learned log-stds of a Gaussian head.
    pub fn log_std_values(&self) -> Result<Vec<f32>> {
        Ok(self.log_std()?.to_vec1()?)
    }

    /// The learned standard deviations of a Gaussian head (`None` for a categorical one).
    pub fn action_std(&self) -> Result<Option<Vec<f32>>> {
        Ok(match &self.log_std {
            Some(l) => Some(l.exp()?.to_vec1()?),
            None => None,
        })
    }

    /// Probabilities (categorical) or means (Gaussian) of every row of head outputs.
    pub fn distributions(&self, outputs: &Tensor) -> Result<Vec<Vec<f32>>> {
        distributions(self.kind, outputs)
    }
}

/// Probabilities (categorical) or means (Gaussian) of every row of head outputs.
pub fn distributions(head: ActionHead, outputs: &Tensor) -> Result<Vec<Vec<f32>>> {
    Ok(match head {
        ActionHead::Categorical(_) => candle_nn::ops::softmax(outputs, D::Minus1)?.to_vec2()?,
        ActionHead::Gaussian(_) => outputs.to_vec2()?,
    })
}

/// Draws an action from a distribution row: a categorical sample, or the Gaussian mean
/// plus `std`-scaled noise (`std = None`: the mean itself, for evaluation).
pub fn sample_action<R: rand::Rng>(
    head: ActionHead,
    dist: &[f32],
    std: Option<&[f32]>,
    rng: &mut R,
) -> Result<OwnedAction> {
    use rand_distr::{weighted::WeightedIndex, Distribution, StandardNormal};
    Ok(match head {
        ActionHead::Categorical(_) => {
            let w = WeightedIndex::new(dist.iter().map(|&p| f64::from(p)))
                .map_err(|e| AgentError::Config(format!("bad action probabilities: {e}")))?;
            OwnedAction::Discrete(w.sample(rng))
        }
        ActionHead::Gaussian(_) => OwnedAction::Continuous(match std {
            None => dist.iter().map(|&m| f64::from(m)).collect(),
            Some(s) => dist
                .iter()
                .zip(s)
                .map(|(&m, &s)| {
                    let e: f64 = StandardNormal.sample(rng);
                    f64::from(m) + f64::from(s) * e
                })
                .collect(),
        }),
    })
}

/// Appends the encoding of an action: one-hot for categorical heads, the clipped vector
/// for Gaussian ones, zeros for "no action yet".
pub fn push_action(head: ActionHead, action: Option<&OwnedAction>, out: &mut Vec<f32>) -> Result<()> {
    let n = head.outputs();
    match (action, head) {
        (None, _) => out.extend(std::iter::repeat_n(0.0, n)),
        (Some(OwnedAction::Discrete(a)), ActionHead::Categorical(_)) if *a < n => {
            out.extend((0..n).map(|i| if i == *a { 1.0 } else { 0.0 }))
        }
        (Some(OwnedAction::Continuous(a)), ActionHead::Gaussian(_)) if a.len() == n => {
            out.extend(a.iter().map(|&x| x.clamp(-1.0, 1.0) as f32))
        }
        _ => {
            return Err(AgentError::Config(
                "action does not fit the policy's action head".into(),
            ))
        }
    }
    Ok(())
}
