//! An encoder of a static θ as a product of per-transition evidence.
//!
//! When θ is fixed for the episode and the environment is Markov in what the imitator
//! observes, the posterior of θ given its own history factorises over the transitions:
//! p(θ | τ:ₜ) ∝ p(θ) · ∏ᵤ p(oᵤ | oᵤ₋₁, aᵤ₋₁, θ) (its own actions depend on the history
//! only, so they add no factor). This encoder has that form: an MLP reads one transition
//! (oᵤ₋₁ ⊕ aᵤ₋₁ ⊕ oᵤ) and emits a diagonal Gaussian factor in natural parameters,
//! precision λᵤ ≥ 0 and precision-weighted mean ηᵤ; the belief at t is N(0, I) times the
//! factors so far, precision Λₜ = 1 + Σλᵤ and mean Σηᵤ / Λₜ. Weak evidence then adds up
//! step by step instead of having to be carried through a recurrent state, and the
//! belief before any transition is exactly the prior.

use crate::acting::episode::Episode;
use crate::acting::head::{push_action, ActionHead};
use crate::numerics::nn::{Mlp, Params};
use crate::numerics::normalizer::RunningNorm;
use crate::{AgentError, Result};
use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor, D};
use envs::OwnedAction;

/// Subtracted from the net's raw precision before the softplus, so that an untrained
/// encoder reads little from each transition (softplus(−3) ≈ 0.05) rather than growing
/// confident at once.
const PRECISION_OFFSET: f64 = 3.0;

pub struct TransitionEncoder {
    pub params: Params,
    pub obs_dim: usize,
    pub actions: ActionHead,
    pub latent: usize,
    net: Mlp,
    pub obs_norm: RunningNorm,
}

/// softplus(x) = ln(1 + eˣ), computed without overflow.
fn softplus(x: &Tensor) -> Result<Tensor> {
    Ok((x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?)?)
}

impl TransitionEncoder {
    /// `hidden`: the widths of the factor MLP's hidden layers.
    pub fn new(obs_dim: usize, actions: ActionHead, latent: usize, hidden: &[usize], seed: u64) -> Result<Self> {
        let mut params = Params::new(seed);
        let inputs = 2 * obs_dim + actions.outputs();
        let net = Mlp::new(&mut params, "transition", inputs, hidden, 2 * latent, 0.1)?;
        Ok(TransitionEncoder {
            params,
            obs_dim,
            actions,
            latent,
            net,
            obs_norm: RunningNorm::identity(obs_dim),
        })
    }

    fn input_dim(&self) -> usize {
        2 * self.obs_dim + self.actions.outputs()
    }

    /// Appends the net's input for one transition: normalised oᵤ₋₁ ⊕ aᵤ₋₁ ⊕ normalised oᵤ.
    fn push_transition(&self, before: &[f64], action: &OwnedAction, after: &[f64], out: &mut Vec<f32>) -> Result<()> {
        if before.len() != self.obs_dim || after.len() != self.obs_dim {
            return Err(AgentError::Config(format!(
                "observation has {} entries, the encoder takes {}",
                after.len(),
                self.obs_dim
            )));
        }
        self.obs_norm.normalize_into(before, out);
        push_action(self.actions, Some(action), out)?;
        self.obs_norm.normalize_into(after, out);
        Ok(())
    }

    /// (η, λ), `[rows, latent]` each, from the factor MLP's outputs on `[rows, input]`
    /// transitions.
    fn factors(&self, out: &Tensor) -> Result<(Tensor, Tensor)> {
        let l = self.latent;
        Ok((
            out.narrow(1, 0, l)?,
            softplus(&(out.narrow(1, l, l)? - PRECISION_OFFSET)?)?,
        ))
    }

    /// (mean, log σ) rows from summed natural parameters: `[.., latent]` each, concatenated
    /// on the last axis.
    fn posterior(eta: &Tensor, lambda: &Tensor) -> Result<Tensor> {
        let precision = (lambda + 1.0)?;
        let mean = (eta / &precision)?;
        let log_sigma = (precision.log()? * -0.5)?;
        Ok(Tensor::cat(&[&mean, &log_sigma], D::Minus1)?)
    }

    /// The belief (mean ⊕ log σ) at every step of each episode: `[B·T, 2·latent]` for the
    /// T observations o₀ … o_{T−1}, or `[B·(T + 1), 2·latent]` with the one after the last
    /// action when `with_last` (as [`crate::acting::recurrent::RecurrentPolicy::sequence_inputs_with_last`]).
    pub fn sequence_outputs(&self, episodes: &[&Episode], with_last: bool) -> Result<Tensor> {
        match self.transitions(episodes, with_last)? {
            Transitions::None(beliefs) => Ok(beliefs),
            Transitions::Rows { x, batch, steps } => self.beliefs(&self.net.forward(&x)?, batch, steps),
        }
    }

    /// `loss` of [`TransitionEncoder::sequence_outputs`] and its gradients in the
    /// encoder's parameters and in whatever else `loss` reads: candle's values, bit for
    /// bit, with the factor MLP differentiated by hand ([`Mlp::differentiate`]).
    pub fn differentiate(
        &self,
        episodes: &[&Episode],
        with_last: bool,
        loss: impl FnOnce(&Tensor) -> Result<Tensor>,
    ) -> Result<(Tensor, GradStore)> {
        match self.transitions(episodes, with_last)? {
            Transitions::None(beliefs) => {
                let loss = loss(&beliefs)?;
                let grads = loss.backward()?;
                Ok((loss, grads))
            }
            Transitions::Rows { x, batch, steps } => self
                .net
                .differentiate(&x, |out| loss(&self.beliefs(out, batch, steps)?)),
        }
    }

    /// The factor MLP's input rows of every transition of each episode, or the prior's
    /// beliefs when the episodes have no transition.
    fn transitions(&self, episodes: &[&Episode], with_last: bool) -> Result<Transitions> {
        let t = episodes.first().map_or(0, |e| e.obs.len());
        let steps = t + usize::from(with_last);
        let (b, l) = (episodes.len(), self.latent);
        let dev = Device::Cpu;
        if steps <= 1 {
            let none = Tensor::zeros((b, steps, l), candle_core::DType::F32, &dev)?;
            return Ok(Transitions::None(
                Self::posterior(&none, &none)?.reshape((b * steps, 2 * l))?,
            ));
        }
        let mut data = Vec::with_capacity(b * (steps - 1) * self.input_dim());
        for e in episodes {
            if e.obs.len() != t || e.actions.len() != t {
                return Err(AgentError::Config("episodes in a batch must have equal lengths".into()));
            }
            let obs = |k: usize| if k < t { &e.obs[k] } else { &e.last_obs };
            for k in 1..steps {
                self.push_transition(obs(k - 1), &e.actions[k - 1], obs(k), &mut data)?;
            }
        }
        let x = Tensor::from_vec(data, (b * (steps - 1), self.input_dim()), &dev)?;
        Ok(Transitions::Rows { x, batch: b, steps })
    }

    /// The beliefs at every step from the factor MLP's outputs on the transitions of
    /// `batch` episodes of `steps` steps (`[B·(steps − 1), 2·latent]`).
    fn beliefs(&self, net_out: &Tensor, batch: usize, steps: usize) -> Result<Tensor> {
        let l = self.latent;
        let prior = Tensor::zeros((batch, 1, l), candle_core::DType::F32, &Device::Cpu)?;
        let (eta, lambda) = self.factors(net_out)?;
        // Summed over the transitions so far; step 0 has none.
        let sum = |f: Tensor| -> Result<Tensor> {
            let cumulative = f.reshape((batch, steps - 1, l))?.cumsum(1)?;
            Ok(Tensor::cat(&[&prior, &cumulative], 1)?)
        };
        let out = Self::posterior(&sum(eta)?, &sum(lambda)?)?;
        Ok(out.reshape((batch * steps, 2 * l))?)
    }
}

/// What the factor MLP reads from a batch of episodes.
enum Transitions {
    /// No transition: the prior's beliefs.
    None(Tensor),
    /// `[B·(steps − 1), input]` transitions of `batch` episodes.
    Rows { x: Tensor, batch: usize, steps: usize },
}

/// The transition encoder online in `batch` episodes at once: it keeps each episode's
/// summed evidence and its last observation and action.
pub struct TransitionActor<'a> {
    encoder: &'a TransitionEncoder,
    batch: usize,
    /// Per episode: the observation before the last action, and that action.
    last: Vec<Option<(Vec<f64>, OwnedAction)>>,
    /// The current observations, kept until the actions taken on them are known.
    current: Vec<Vec<f64>>,
    /// Summed η and λ, `batch × latent`, and their values after the current observations.
    eta: Vec<f32>,
    lambda: Vec<f32>,
    pending: Option<(Vec<f32>, Vec<f32>)>,
}

impl<'a> TransitionActor<'a> {
    pub fn batched(encoder: &'a TransitionEncoder, batch: usize) -> Self {
        TransitionActor {
            encoder,
            batch,
            last: vec![None; batch],
            current: Vec::new(),
            eta: vec![0.0; batch * encoder.latent],
            lambda: vec![0.0; batch * encoder.latent],
            pending: None,
        }
    }

    pub fn reset(&mut self) {
        *self = Self::batched(self.encoder, self.batch);
    }

    /// The beliefs (mean ⊕ log σ, `[batch, 2·latent]`) after the current observations.
    pub fn outputs(&mut self, obs: &[&[f64]]) -> Result<Tensor> {
        if obs.len() != self.batch {
            return Err(AgentError::Config(format!(
                "{} observations for an actor of {} episodes",
                obs.len(),
                self.batch
            )));
        }
        let l = self.encoder.latent;
        let (mut eta, mut lambda) = (self.eta.clone(), self.lambda.clone());
        let with_transition: Vec<usize> = (0..self.batch).filter(|&i| self.last[i].is_some()).collect();
        if !with_transition.is_empty() {
            let mut x = Vec::with_capacity(with_transition.len() * self.encoder.input_dim());
            for &i in &with_transition {
                if let Some((before, action)) = &self.last[i] {
                    self.encoder.push_transition(before, action, obs[i], &mut x)?;
                }
            }
            let x = Tensor::from_vec(x, (with_transition.len(), self.encoder.input_dim()), &Device::Cpu)?;
            let (e, p) = self.encoder.factors(&self.encoder.net.infer(&x)?)?;
            let (e, p): (Vec<Vec<f32>>, Vec<Vec<f32>>) = (e.to_vec2()?, p.to_vec2()?);
            for (row, &i) in with_transition.iter().enumerate() {
                for j in 0..l {
                    eta[i * l + j] += e[row][j];
                    lambda[i * l + j] += p[row][j];
                }
            }
        }
        let shape = (self.batch, l);
        let out = TransitionEncoder::posterior(
            &Tensor::from_vec(eta.clone(), shape, &Device::Cpu)?,
            &Tensor::from_vec(lambda.clone(), shape, &Device::Cpu)?,
        )?;
        self.current = obs.iter().map(|o| o.to_vec()).collect();
        self.pending = Some((eta, lambda));
        Ok(out)
    }

    /// Records the actions taken on the observations of the last [`TransitionActor::outputs`].
    pub fn taken_all(&mut self, actions: &[OwnedAction]) {
        if let Some((eta, lambda)) = self.pending.take() {
            self.eta = eta;
            self.lambda = lambda;
        }
        let current = std::mem::take(&mut self.current);
        for ((last, obs), a) in self.last.iter_mut().zip(current).zip(actions) {
            *last = Some((obs, a.clone()));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two episodes of 6 steps of 3-dimensional observations and 2-dimensional actions.
    fn episodes() -> Vec<Episode> {
        (0..2)
            .map(|e| {
                let f = |t: usize, i: usize| ((e * 31 + t * 7 + i * 3) % 11) as f64 / 5.0 - 1.0;
                Episode {
                    obs: (0..6).map(|t| (0..3).map(|i| f(t, i)).collect()).collect(),
                    actions: (0..6)
                        .map(|t| OwnedAction::Continuous(vec![f(t, 5), f(t, 6)]))
                        .collect(),
                    last_obs: (0..3).map(|i| f(6, i)).collect(),
                    latent: vec![0.0],
                }
            })
            .collect()
    }

    #[test]
    fn online_beliefs_are_the_sequence_beliefs_and_start_at_the_prior() {
        let encoder = TransitionEncoder::new(3, ActionHead::Gaussian(2), 2, &[8], 4).unwrap();
        let eps = episodes();
        let refs: Vec<&Episode> = eps.iter().collect();
        let seq: Vec<Vec<f32>> = encoder.sequence_outputs(&refs, true).unwrap().to_vec2().unwrap();
        assert_eq!(seq.len(), 2 * 7);
        let mut actor = TransitionActor::batched(&encoder, 2);
        for t in 0..=6 {
            let obs: Vec<&[f64]> = eps
                .iter()
                .map(|e| {
                    if t < 6 {
                        e.obs[t].as_slice()
                    } else {
                        e.last_obs.as_slice()
                    }
                })
                .collect();
            let online: Vec<Vec<f32>> = actor.outputs(&obs).unwrap().to_vec2().unwrap();
            for (i, row) in online.iter().enumerate() {
                let want = &seq[i * 7 + t];
                for (a, b) in row.iter().zip(want) {
                    assert!((a - b).abs() < 1e-5, "episode {i}, step {t}: {row:?} against {want:?}");
                }
                if t == 0 {
                    assert_eq!(row, &vec![0.0; 4], "N(0, I) before any transition");
                } else {
                    // Evidence only ever sharpens the belief.
                    let before = &seq[i * 7 + t - 1];
                    assert!(row[2] < before[2] && row[3] < before[3], "{before:?} → {row:?}");
                }
            }
            if t < 6 {
                let actions: Vec<OwnedAction> = eps.iter().map(|e| e.actions[t].clone()).collect();
                actor.taken_all(&actions);
            }
        }
    }
}
