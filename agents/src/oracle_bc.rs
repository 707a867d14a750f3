//! Oracle behavioural cloning: an MLP on (imitator observation ⊕ the true θ), cloned from
//! the expert's demonstrations. It cannot be confounded — it is told θ — and is the upper
//! reference the other imitators are measured against.

use crate::naive_bc::{adamw, fit, BcConfig};
use crate::nn::{Mlp, Params};
use crate::recurrent::{action_log_prob, ActionHead, Episode};
use crate::{AgentError, Result};
use candle_core::{Device, Tensor, D};
use envs::OwnedAction;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

pub struct OracleBc {
    pub params: Params,
    net: Mlp,
    log_std: Option<Tensor>,
    head: ActionHead,
    obs_dim: usize,
    latent_dim: usize,
}

impl OracleBc {
    pub fn new(obs_dim: usize, latent_dim: usize, head: ActionHead, hidden: &[usize], seed: u64) -> Result<Self> {
        let mut params = Params::new(seed);
        let net = Mlp::new(&mut params, "oracle", obs_dim + latent_dim, hidden, head.outputs(), 0.1)?;
        let log_std = match head {
            ActionHead::Gaussian(d) => Some(params.tensor("log_std", &[d], |_| -0.5)?),
            ActionHead::Categorical(_) => None,
        };
        Ok(OracleBc {
            params,
            net,
            log_std,
            head,
            obs_dim,
            latent_dim,
        })
    }

    fn rows(&self, steps: &[(&[f64], &[f64])]) -> Result<Tensor> {
        let width = self.obs_dim + self.latent_dim;
        let mut data = Vec::with_capacity(steps.len() * width);
        for (obs, latent) in steps {
            if obs.len() != self.obs_dim || latent.len() != self.latent_dim {
                return Err(AgentError::Config("oracle BC input has the wrong size".into()));
            }
            data.extend(obs.iter().chain(latent.iter()).map(|&x| x as f32));
        }
        Ok(Tensor::from_vec(data, (steps.len(), width), &Device::Cpu)?)
    }

    /// Fits the policy to the demonstrations (each carrying its θ); returns the losses.
    pub fn train(&self, demos: &[Episode], config: &BcConfig, seed: u64) -> Result<Vec<f64>> {
        if demos.is_empty() || config.batch_episodes == 0 {
            return Err(AgentError::Config(
                "oracle BC needs demonstrations and a positive batch".into(),
            ));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut opt = adamw(&self.params, config);
        fit(&mut opt, config, demos.len(), &mut rng, |idx| {
            let picked: Vec<&Episode> = idx.iter().map(|&i| &demos[i]).collect();
            let steps: Vec<(&[f64], &[f64])> = picked
                .iter()
                .flat_map(|e| e.obs.iter().map(move |o| (o.as_slice(), e.latent.as_slice())))
                .collect();
            let actions: Vec<&OwnedAction> = picked.iter().flat_map(|e| e.actions.iter()).collect();
            let out = self.net.forward(&self.rows(&steps)?)?;
            Ok(action_log_prob(self.head, &out, &actions, self.log_std.as_ref())?
                .mean_all()?
                .neg()?)
        })
    }

    /// Probabilities (categorical) or means (Gaussian) given the observation and θ.
    pub fn distribution(&self, obs: &[f64], latent: &[f64]) -> Result<Vec<f32>> {
        let out = self.net.forward(&self.rows(&[(obs, latent)])?)?;
        Ok(match self.head {
            ActionHead::Categorical(_) => candle_nn::ops::softmax(&out, D::Minus1)?.flatten_all()?.to_vec1()?,
            ActionHead::Gaussian(_) => out.flatten_all()?.to_vec1()?,
        })
    }
}

/// Oracle BC acting in one bandit episode: it is handed θ at reset.
pub struct OracleActor<'a> {
    pub policy: &'a OracleBc,
    latent: Vec<f64>,
}

impl<'a> OracleActor<'a> {
    pub fn new(policy: &'a OracleBc) -> Self {
        OracleActor {
            policy,
            latent: Vec::new(),
        }
    }
}

impl crate::bandit_truth::BanditPolicy for OracleActor<'_> {
    fn reset(&mut self, latent: &[f64]) -> std::result::Result<(), envs::EnvError> {
        self.latent = latent.to_vec();
        Ok(())
    }
    fn action_probs(&mut self, state: bool) -> std::result::Result<Vec<f64>, envs::EnvError> {
        let p = self
            .policy
            .distribution(&[f64::from(u8::from(state))], &self.latent)
            .map_err(|e| envs::EnvError::Policy(e.to_string()))?;
        Ok(p.into_iter().map(f64::from).collect())
    }
    fn observe(&mut self, _action: usize, _next_state: bool) {}
}
