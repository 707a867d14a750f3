//! The deconfounded imitator.
//!
//! 1. An encoder q(θ̂ₜ | τ:ₜ) (the recurrent trunk over observation ⊕ previous action,
//!    emitting a diagonal Gaussian) and a dynamics decoder p(sₜ₊₁…sₜ₊ₖ | sₜ, aₜ…aₜ₊ₖ₋₁, θ̂ₜ)
//!    (one MLP emitting all k future observations; steps past the episode's end are
//!    masked and their actions zero) are trained
//!    as a sequential VAE on the imitator's *own* rollouts only: the ELBO's prior at step t
//!    is the posterior at t − 1 (N(0, I) at t = 0). On its own rollouts the imitator's
//!    actions carry no information about θ, so the encoder can only learn to read θ from
//!    the transitions — never from the expert's actions, which is the confounding.
//! 2. The policy π(a | sₜ, μₜ) is cloned from the expert's demonstrations, with μₜ the
//!    encoder's mean at the current step (no gradient into the encoder).
//! 3. It acts on the online posterior mean; its rollouts feed the next round of step 1.

use crate::curve::CurvePoint;
use crate::nn::{Mlp, Params};
use crate::optim::{AdamW, AdamWConfig};
use crate::policy::act_lockstep;
use crate::ppo::mix_seed;
use crate::recurrent::{
    action_log_prob, distributions, push_action, ActionHead, Episode, RecurrentActor, RecurrentConfig, RecurrentPolicy,
};
use crate::{AgentError, Result};
use candle_core::{Device, Tensor, D};
use envs::{EnvKind, EnvOptions, OwnedAction};
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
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
    /// Standard deviation of the decoder's Gaussian over the future observations.
    pub recon_std: f64,
    /// How many future observations the decoder predicts (k ≥ 1).
    pub prediction_steps: usize,
}

pub struct DeconfoundedImitator {
    pub config: DeconfoundedConfig,
    pub encoder: RecurrentPolicy,
    pub model_params: Params,
    decoder: Mlp,
    pub policy_params: Params,
    policy: Mlp,
    log_std: Option<Tensor>,
    head: ActionHead,
    obs_dim: usize,
}

impl DeconfoundedImitator {
    pub fn new(obs_dim: usize, head: ActionHead, config: DeconfoundedConfig, seed: u64) -> Result<Self> {
        let l = config.latent;
        let k = config.prediction_steps;
        if k == 0 || l == 0 {
            return Err(AgentError::Config(
                "the deconfounded imitator needs a latent and at least one prediction step".into(),
            ));
        }
        let encoder = RecurrentPolicy::encoder(obs_dim, head, 2 * l, config.encoder.clone(), seed)?;
        let mut model_params = Params::new(seed.wrapping_add(1));
        let decoder = Mlp::new(
            &mut model_params,
            "decoder",
            obs_dim + k * head.outputs() + l,
            &config.decoder_hidden,
            k * obs_dim,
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

    /// Normalised observations oₜ of every step, `[B·T, obs_dim]`.
    fn obs_rows(&self, episodes: &[&Episode]) -> Result<Tensor> {
        let mut rows = Vec::new();
        let mut n = 0;
        for e in episodes {
            for o in &e.obs {
                self.encoder.obs_norm.normalize_into(o, &mut rows);
                n += 1;
            }
        }
        Ok(Tensor::from_vec(rows, (n, self.obs_dim), &Device::Cpu)?)
    }

    /// Decoder inputs without θ̂ (oₜ ⊕ aₜ…aₜ₊ₖ₋₁, zeros past the end), its targets
    /// (oₜ₊₁…oₜ₊ₖ) and the mask of targets inside the episode, each with `B·T` rows.
    fn prediction_rows(&self, episodes: &[&Episode]) -> Result<(Tensor, Tensor, Tensor)> {
        let (k, a) = (self.config.prediction_steps, self.head.outputs());
        let (mut inputs, mut targets, mut mask) = (Vec::new(), Vec::new(), Vec::new());
        let mut n = 0;
        for e in episodes {
            let len = e.actions.len();
            for t in 0..len {
                self.encoder.obs_norm.normalize_into(&e.obs[t], &mut inputs);
                for j in 0..k {
                    push_action(self.head, e.actions.get(t + j), &mut inputs)?;
                    if t + j < len {
                        self.encoder.obs_norm.normalize_into(e.next_obs(t + j), &mut targets);
                        mask.extend(std::iter::repeat_n(1.0f32, self.obs_dim));
                    } else {
                        targets.extend(std::iter::repeat_n(0.0f32, self.obs_dim));
                        mask.extend(std::iter::repeat_n(0.0f32, self.obs_dim));
                    }
                }
                n += 1;
            }
        }
        let dev = Device::Cpu;
        Ok((
            Tensor::from_vec(inputs, (n, self.obs_dim + k * a), &dev)?,
            Tensor::from_vec(targets, (n, k * self.obs_dim), &dev)?,
            Tensor::from_vec(mask, (n, k * self.obs_dim), &dev)?,
        ))
    }

    /// The negative ELBO on a batch of the imitator's own episodes: (reconstruction, KL),
    /// both per step.
    fn elbo(&self, episodes: &[&Episode], rng: &mut ChaCha8Rng) -> Result<(Tensor, Tensor)> {
        let (b, t, l) = (episodes.len(), episodes[0].actions.len(), self.config.latent);
        let out = self
            .encoder
            .sequence_outputs(&self.encoder.sequence_inputs(episodes)?)?;
        let (mu, log_sigma) = self.split(&out)?;
        let eps: Vec<f32> = (0..b * t * l).map(|_| StandardNormal.sample(rng)).collect();
        let z = (&mu + (log_sigma.exp()? * Tensor::from_vec(eps, (b * t, l), &Device::Cpu)?)?)?;
        let (inputs, target, mask) = self.prediction_rows(episodes)?;
        let pred = self.decoder.forward(&Tensor::cat(&[inputs, z], 1)?)?;
        let sq = ((pred - target)?.sqr()? * mask)?;
        let recon = (sq.sum(D::Minus1)? / (2.0 * self.config.recon_std.powi(2)))?.mean_all()?;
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
        self.policy.forward(&Tensor::cat(&[self.obs_rows(episodes)?, mu], 1)?)
    }

    /// Trains for `config.iterations` rounds of (own rollouts in `kind`'s environment →
    /// encoder/decoder → policy); returns one curve row per round.
    pub fn train(&self, demos: &[Episode], kind: EnvKind, options: &EnvOptions, seed: u64) -> Result<Vec<CurvePoint>> {
        let c = &self.config;
        if demos.is_empty() || c.batch_episodes == 0 || c.episodes_per_iteration == 0 {
            return Err(AgentError::Config(
                "the deconfounded imitator needs demonstrations and positive batches".into(),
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
        let mut replay: Vec<Episode> = Vec::new();
        let mut curve = Vec::with_capacity(c.iterations);
        for iteration in 0..c.iterations {
            let n = c.episodes_per_iteration;
            let seeds: Vec<u64> = (0..n).map(|i| mix_seed(seed, (iteration * n + i) as u64)).collect();
            let rollouts = self.rollouts(kind, options, &seeds, &mut rng)?;
            let own_return = rollouts.results.iter().map(|r| r.ret).sum::<f64>() / n as f64;
            replay.extend(rollouts.episodes);
            let excess = replay.len().saturating_sub(c.replay_episodes);
            replay.drain(..excess);
            let (mut recon_sum, mut kl_sum, mut nll_sum) = (0.0, 0.0, 0.0);
            for _ in 0..c.encoder_steps {
                let batch: Vec<&Episode> = sample(&mut rng, replay.len(), c.batch_episodes.min(replay.len()))
                    .into_iter()
                    .map(|i| &replay[i])
                    .collect();
                let (recon, kl) = self.elbo(&batch, &mut rng)?;
                let loss = (&recon + (&kl * c.beta)?)?;
                model_opt.step(&loss.backward()?, Some(1.0))?;
                recon_sum += f64::from(recon.to_scalar::<f32>()?);
                kl_sum += f64::from(kl.to_scalar::<f32>()?);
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
                nll_sum += f64::from(nll.to_scalar::<f32>()?);
            }
            let mut point = CurvePoint::new(iteration, (iteration + 1) * (c.encoder_steps + c.policy_steps))
                .with("rollout_return", own_return);
            if c.encoder_steps > 0 {
                point = point
                    .with("recon", recon_sum / c.encoder_steps as f64)
                    .with("kl", kl_sum / c.encoder_steps as f64);
            }
            if c.policy_steps > 0 {
                point = point.with("policy_nll", nll_sum / c.policy_steps as f64);
            }
            curve.push(point);
        }
        Ok(curve)
    }

    /// Own episodes on `seeds`, in lockstep, acting on the online posterior mean and
    /// sampling from the policy.
    fn rollouts(
        &self,
        kind: EnvKind,
        options: &EnvOptions,
        seeds: &[u64],
        rng: &mut ChaCha8Rng,
    ) -> Result<crate::eval::Rollouts> {
        let mut actor = DeconfoundedActor::batched(self, seeds.len())?;
        act_lockstep(&mut actor, kind, options, seeds, true, rng)
    }

    /// The policy's learned standard deviations (Gaussian heads).
    pub fn action_std(&self) -> Result<Option<Vec<f32>>> {
        Ok(match &self.log_std {
            Some(l) => Some(l.exp()?.to_vec1()?),
            None => None,
        })
    }

    pub fn head(&self) -> ActionHead {
        self.head
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
}

/// Per episode: the posterior mean θ̂ₜ, and the policy's distribution.
pub type BeliefsAndDistributions = (Vec<Vec<f32>>, Vec<Vec<f32>>);

/// The deconfounded imitator acting step by step in `batch` episodes at once: the encoder
/// runs online over the history, the policy acts on its posterior mean.
pub struct DeconfoundedActor<'a> {
    imitator: &'a DeconfoundedImitator,
    encoder: RecurrentActor<'a>,
    /// θ̂ of the last step, for recordings.
    beliefs: Option<Vec<Vec<f32>>>,
}

impl<'a> DeconfoundedActor<'a> {
    pub fn new(imitator: &'a DeconfoundedImitator) -> Result<Self> {
        Self::batched(imitator, 1)
    }

    pub fn batched(imitator: &'a DeconfoundedImitator, batch: usize) -> Result<Self> {
        Ok(DeconfoundedActor {
            imitator,
            encoder: RecurrentActor::batched(&imitator.encoder, batch)?,
            beliefs: None,
        })
    }

    pub fn reset(&mut self) -> Result<()> {
        self.beliefs = None;
        self.encoder.reset()
    }

    /// The online posterior means θ̂ₜ after `obs`, and the policy's distributions on them.
    pub fn beliefs_and_distributions(&mut self, obs: &[&[f64]]) -> Result<BeliefsAndDistributions> {
        let im = self.imitator;
        let (mu, _) = im.split(&self.encoder.outputs(obs)?)?;
        let mut o = Vec::with_capacity(obs.len() * im.obs_dim);
        for row in obs {
            im.encoder.obs_norm.normalize_into(row, &mut o);
        }
        let o = Tensor::from_vec(o, (obs.len(), im.obs_dim), &Device::Cpu)?;
        let head_out = im.policy.forward(&Tensor::cat(&[o, mu.clone()], 1)?)?;
        Ok((mu.to_vec2()?, distributions(im.head, &head_out)?))
    }

    pub fn distribution(&mut self, obs: &[f64]) -> Result<Vec<f32>> {
        Ok(self.beliefs_and_distributions(&[obs])?.1.swap_remove(0))
    }

    pub fn taken_all(&mut self, actions: &[OwnedAction]) {
        self.encoder.taken_all(actions)
    }

    pub fn taken(&mut self, action: OwnedAction) {
        self.encoder.taken(action)
    }
}

impl crate::policy::BatchPolicy for DeconfoundedActor<'_> {
    fn distributions(&mut self, imitator: &[&[f64]], _latents: &[Vec<f64>]) -> Result<Vec<Vec<f32>>> {
        let (beliefs, dists) = self.beliefs_and_distributions(imitator)?;
        self.beliefs = Some(beliefs);
        Ok(dists)
    }
    fn taken(&mut self, actions: &[OwnedAction]) {
        self.taken_all(actions)
    }
    fn head(&self) -> ActionHead {
        self.imitator.head
    }
    fn action_std(&self) -> Result<Option<Vec<f32>>> {
        self.imitator.action_std()
    }
    fn beliefs(&self) -> Option<Vec<Vec<f32>>> {
        self.beliefs.clone()
    }
}
