//! The deconfounded imitator.
//!
//! 1. An encoder q(θ̂ₜ | τ:ₜ) (the recurrent trunk over observation ⊕ previous action,
//!    emitting a diagonal Gaussian) and a dynamics decoder p(sₜ₊₁ | sₜ, aₜ, θ̂ₜ) are trained
//!    as a sequential VAE on the imitator's *own* rollouts only: the ELBO's prior at step t
//!    is the posterior at t − 1 (N(0, I) at t = 0). On its own rollouts the imitator's
//!    actions carry no information about θ, so the encoder can only learn to read θ from
//!    the transitions — never from the expert's actions, which is the confounding.
//! 2. The policy π(a | sₜ, μₜ) is cloned from the expert's demonstrations, with μₜ the
//!    encoder's mean at the current step (no gradient into the encoder).
//! 3. It acts on the online posterior mean; its rollouts feed the next round of step 1.
//!
//! This version predicts one step ahead; the k-step prediction of the paper preset is not
//! implemented yet.

use crate::nn::{Mlp, Params};
use crate::optim::{AdamW, AdamWConfig};
use crate::recurrent::{action_log_prob, push_action, ActionHead, Episode, RecurrentConfig, RecurrentPolicy};
use crate::{AgentError, Result};
use candle_core::{Device, Tensor, D};
use envs::{Env, OwnedAction};
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{weighted::WeightedIndex, Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeconfoundedConfig {
    pub latent: usize,
    pub encoder: RecurrentConfig,
    pub decoder_hidden: Vec<usize>,
    pub policy_hidden: Vec<usize>,
    pub iterations: usize,
    /// Own rollouts added to the replay per iteration.
    pub episodes_per_iteration: usize,
    /// Most recent own episodes kept for the encoder.
    pub replay_episodes: usize,
    pub encoder_steps: usize,
    pub policy_steps: usize,
    pub batch_episodes: usize,
    pub lr: f64,
    /// Weight of the KL term.
    pub beta: f64,
    /// Standard deviation of the decoder's Gaussian over the next observation.
    pub recon_std: f64,
}

pub struct DeconfoundedImitator {
    pub config: DeconfoundedConfig,
    pub encoder: RecurrentPolicy,
    model_params: Params,
    decoder: Mlp,
    pub policy_params: Params,
    policy: Mlp,
    log_std: Option<Tensor>,
    head: ActionHead,
    obs_dim: usize,
}

/// What one call of [`DeconfoundedImitator::train`] reports per iteration.
#[derive(Debug, Clone, Default, Serialize)]
pub struct DeconfoundedStats {
    pub iteration: usize,
    pub recon: f64,
    pub kl: f64,
    pub policy_nll: f64,
    pub own_return: f64,
}

impl DeconfoundedImitator {
    pub fn new(obs_dim: usize, head: ActionHead, config: DeconfoundedConfig, seed: u64) -> Result<Self> {
        let l = config.latent;
        let encoder = RecurrentPolicy::encoder(obs_dim, head, 2 * l, config.encoder.clone(), seed)?;
        let mut model_params = Params::new(seed.wrapping_add(1));
        let decoder = Mlp::new(
            &mut model_params,
            "decoder",
            obs_dim + head.outputs() + l,
            &config.decoder_hidden,
            obs_dim,
            1.0,
        )?;
        let mut policy_params = Params::new(seed.wrapping_add(2));
        let policy = Mlp::new(
            &mut policy_params,
            "policy",
            obs_dim + l,
            &config.policy_hidden,
            head.outputs(),
            0.1,
        )?;
        let log_std = match head {
            ActionHead::Gaussian(d) => Some(policy_params.tensor("log_std", &[d], |_| -0.5)?),
            ActionHead::Categorical(_) => None,
        };
        Ok(DeconfoundedImitator {
            config,
            encoder,
            model_params,
            decoder,
            policy_params,
            policy,
            log_std,
            head,
            obs_dim,
        })
    }

    fn split(&self, out: &Tensor) -> Result<(Tensor, Tensor)> {
        let l = self.config.latent;
        Ok((out.narrow(1, 0, l)?, out.narrow(1, l, l)?.clamp(-5.0, 2.0)?))
    }

    /// Normalised observations of every step, `[B·T, obs_dim]`, with or without actions.
    fn step_rows(&self, episodes: &[&Episode], with_action: bool, next: bool) -> Result<Tensor> {
        let width = self.obs_dim + if with_action { self.head.outputs() } else { 0 };
        let mut rows = Vec::new();
        let mut n = 0;
        for e in episodes {
            for t in 0..e.actions.len() {
                let o = if next { e.next_obs(t) } else { &e.obs[t] };
                self.encoder.obs_norm.normalize_into(o, &mut rows);
                if with_action {
                    push_action(self.head, Some(&e.actions[t]), &mut rows)?;
                }
                n += 1;
            }
        }
        Ok(Tensor::from_vec(rows, (n, width), &Device::Cpu)?)
    }

    /// The negative ELBO on a batch of the imitator's own episodes: (reconstruction, KL).
    fn elbo(&self, episodes: &[&Episode], rng: &mut ChaCha8Rng) -> Result<(Tensor, Tensor)> {
        let (b, t, l) = (episodes.len(), episodes[0].actions.len(), self.config.latent);
        let out = self
            .encoder
            .sequence_outputs(&self.encoder.sequence_inputs(episodes)?)?;
        let (mu, log_sigma) = self.split(&out)?;
        let eps: Vec<f32> = (0..b * t * l).map(|_| StandardNormal.sample(rng)).collect();
        let z = (&mu + (log_sigma.exp()? * Tensor::from_vec(eps, (b * t, l), &Device::Cpu)?)?)?;
        let pred = self
            .decoder
            .forward(&Tensor::cat(&[self.step_rows(episodes, true, false)?, z], 1)?)?;
        let target = self.step_rows(episodes, false, true)?;
        let recon = ((pred - target)?.sqr()?.sum(D::Minus1)? / (2.0 * self.config.recon_std.powi(2)))?.mean_all()?;
        // Prior at t: the posterior at t − 1 (N(0, I) at t = 0).
        let mu3 = mu.reshape((b, t, l))?;
        let ls3 = log_sigma.reshape((b, t, l))?;
        let zeros = Tensor::zeros((b, 1, l), candle_core::DType::F32, &Device::Cpu)?;
        let prior_mu = Tensor::cat(&[&zeros, &mu3.narrow(1, 0, t - 1)?], 1)?;
        let prior_ls = Tensor::cat(&[&zeros, &ls3.narrow(1, 0, t - 1)?], 1)?;
        let var_ratio = ((&ls3 - &prior_ls)? * 2.0)?.exp()?;
        let mean_term = ((&mu3 - &prior_mu)?.sqr()? / (&prior_ls * 2.0)?.exp()?)?;
        let kl = (((&prior_ls - &ls3)? + ((var_ratio + mean_term)? * 0.5)?)? - 0.5)?;
        Ok((recon, kl.sum(D::Minus1)?.mean_all()?))
    }

    /// Policy outputs for every step of `episodes`, with θ̂ the encoder's mean (detached).
    fn policy_outputs(&self, episodes: &[&Episode]) -> Result<Tensor> {
        let out = self
            .encoder
            .sequence_outputs(&self.encoder.sequence_inputs(episodes)?)?;
        let (mu, _) = self.split(&out.detach())?;
        self.policy
            .forward(&Tensor::cat(&[self.step_rows(episodes, false, false)?, mu], 1)?)
    }

    /// Trains for `config.iterations` rounds of (own rollouts → encoder/decoder → policy).
    pub fn train<F>(&self, demos: &[Episode], mut make_env: F, seed: u64) -> Result<Vec<DeconfoundedStats>>
    where
        F: FnMut() -> Result<Box<dyn Env>>,
    {
        let c = &self.config;
        if demos.is_empty() || c.batch_episodes == 0 {
            return Err(AgentError::Config(
                "the deconfounded imitator needs demonstrations and a positive batch".into(),
            ));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let adam = AdamWConfig {
            lr: c.lr,
            ..Default::default()
        };
        let mut model_vars = self.encoder.params.vars();
        model_vars.extend(self.model_params.vars());
        let mut model_opt = AdamW::new(model_vars, adam);
        let mut policy_opt = AdamW::new(self.policy_params.vars(), adam);
        let mut env = make_env()?;
        let mut replay: Vec<Episode> = Vec::new();
        let mut stats = Vec::with_capacity(c.iterations);
        for iteration in 0..c.iterations {
            let mut s = DeconfoundedStats {
                iteration,
                ..Default::default()
            };
            for i in 0..c.episodes_per_iteration {
                let episode_seed = seed
                    .wrapping_mul(1_000_003)
                    .wrapping_add((iteration * c.episodes_per_iteration + i) as u64);
                let (episode, ret) = self.rollout(env.as_mut(), episode_seed, &mut rng)?;
                s.own_return += ret / c.episodes_per_iteration as f64;
                replay.push(episode);
            }
            let excess = replay.len().saturating_sub(c.replay_episodes);
            replay.drain(..excess);
            for _ in 0..c.encoder_steps {
                let batch: Vec<&Episode> = sample(&mut rng, replay.len(), c.batch_episodes.min(replay.len()))
                    .into_iter()
                    .map(|i| &replay[i])
                    .collect();
                let (recon, kl) = self.elbo(&batch, &mut rng)?;
                let loss = (&recon + (&kl * c.beta)?)?;
                model_opt.step(&loss.backward()?, Some(1.0))?;
                s.recon = f64::from(recon.to_scalar::<f32>()?);
                s.kl = f64::from(kl.to_scalar::<f32>()?);
            }
            for _ in 0..c.policy_steps {
                let batch: Vec<&Episode> = sample(&mut rng, demos.len(), c.batch_episodes.min(demos.len()))
                    .into_iter()
                    .map(|i| &demos[i])
                    .collect();
                let out = self.policy_outputs(&batch)?;
                let actions: Vec<&OwnedAction> = batch.iter().flat_map(|e| e.actions.iter()).collect();
                let nll = action_log_prob(self.head, &out, &actions, self.log_std.as_ref())?
                    .mean_all()?
                    .neg()?;
                policy_opt.step(&nll.backward()?, Some(1.0))?;
                s.policy_nll = f64::from(nll.to_scalar::<f32>()?);
            }
            stats.push(s);
        }
        Ok(stats)
    }

    /// One episode acting on the online posterior mean, sampling from the policy.
    fn rollout(&self, env: &mut dyn Env, seed: u64, rng: &mut ChaCha8Rng) -> Result<(Episode, f64)> {
        let mut obs = env.reset(seed)?.imitator;
        let mut actor = DeconfoundedActor::new(self)?;
        let mut episode = Episode {
            obs: Vec::new(),
            actions: Vec::new(),
            last_obs: Vec::new(),
            latent: env.latent(),
        };
        let mut ret = 0.0;
        loop {
            let dist = actor.distribution(&obs)?;
            let action = match self.head {
                ActionHead::Categorical(_) => {
                    let w = WeightedIndex::new(dist.iter().map(|&p| f64::from(p)))
                        .map_err(|e| AgentError::Config(e.to_string()))?;
                    OwnedAction::Discrete(w.sample(rng))
                }
                ActionHead::Gaussian(_) => {
                    let std: Vec<f32> = match &self.log_std {
                        Some(l) => l.exp()?.to_vec1()?,
                        None => vec![1.0; dist.len()],
                    };
                    OwnedAction::Continuous(
                        dist.iter()
                            .zip(std)
                            .map(|(m, s)| {
                                let e: f32 = StandardNormal.sample(rng);
                                f64::from(m + s * e)
                            })
                            .collect(),
                    )
                }
            };
            let step = env.step(action.as_action())?;
            ret += step.reward;
            actor.taken(action.clone());
            episode.obs.push(std::mem::replace(&mut obs, step.obs.imitator));
            episode.actions.push(action);
            if step.done {
                episode.last_obs = obs;
                return Ok((episode, ret));
            }
        }
    }
}

/// The deconfounded imitator acting step by step in one episode.
pub struct DeconfoundedActor<'a> {
    imitator: &'a DeconfoundedImitator,
    state: Tensor,
    prev: Option<OwnedAction>,
    pending: Option<Tensor>,
}

impl<'a> DeconfoundedActor<'a> {
    pub fn new(imitator: &'a DeconfoundedImitator) -> Result<Self> {
        Ok(DeconfoundedActor {
            imitator,
            state: imitator.encoder.initial_state(1)?,
            prev: None,
            pending: None,
        })
    }

    pub fn reset(&mut self) -> Result<()> {
        *self = DeconfoundedActor::new(self.imitator)?;
        Ok(())
    }

    /// The online posterior mean θ̂ₜ after `obs`, and the policy's distribution on it.
    pub fn belief_and_distribution(&mut self, obs: &[f64]) -> Result<(Vec<f32>, Vec<f32>)> {
        let im = self.imitator;
        let mut x = Vec::with_capacity(im.encoder.input_dim());
        im.encoder.push_input(obs, self.prev.as_ref(), &mut x)?;
        let x = Tensor::from_vec(x, (1, im.encoder.input_dim()), &Device::Cpu)?;
        let (out, h) = im.encoder.step(&x, &self.state)?;
        self.pending = Some(h);
        let (mu, _) = im.split(&out)?;
        let mut o = Vec::with_capacity(im.obs_dim);
        im.encoder.obs_norm.normalize_into(obs, &mut o);
        let o = Tensor::from_vec(o, (1, im.obs_dim), &Device::Cpu)?;
        let head_out = im.policy.forward(&Tensor::cat(&[o, mu.clone()], 1)?)?;
        let dist = match im.head {
            ActionHead::Categorical(_) => candle_nn::ops::softmax(&head_out, D::Minus1)?,
            ActionHead::Gaussian(_) => head_out,
        };
        Ok((mu.flatten_all()?.to_vec1()?, dist.flatten_all()?.to_vec1()?))
    }

    pub fn distribution(&mut self, obs: &[f64]) -> Result<Vec<f32>> {
        Ok(self.belief_and_distribution(obs)?.1)
    }

    pub fn taken(&mut self, action: OwnedAction) {
        if let Some(h) = self.pending.take() {
            self.state = h;
        }
        self.prev = Some(action);
    }
}

impl crate::bandit_truth::BanditPolicy for DeconfoundedActor<'_> {
    fn reset(&mut self, _latent: &[f64]) -> std::result::Result<(), envs::EnvError> {
        DeconfoundedActor::reset(self).map_err(|e| envs::EnvError::Policy(e.to_string()))
    }
    fn action_probs(&mut self, state: bool) -> std::result::Result<Vec<f64>, envs::EnvError> {
        let p = self
            .distribution(&[f64::from(u8::from(state))])
            .map_err(|e| envs::EnvError::Policy(e.to_string()))?;
        Ok(p.into_iter().map(f64::from).collect())
    }
    fn observe(&mut self, action: usize, _next_state: bool) {
        self.taken(OwnedAction::Discrete(action));
    }
}
