//! Proximal policy optimisation (clipped surrogate, GAE, value head, advantage
//! normalisation, entropy bonus, gradient-norm clipping, minibatch epochs, linear learning
//! rate decay, running observation and return normalisation).
//!
//! The update ([`update`]) is written once against [`ActorCritic`]: the experts' Gaussian
//! MLP ([`GaussianActorCritic`], trained by [`PpoTrainer`]) and GAIL's recurrent generator
//! ([`crate::algorithms::gail`]) are both trained by it.
//!
//! One iteration collects whole episodes from `num_envs` environments in lockstep (every
//! episode runs to the horizon, so a rollout is `num_envs × horizon` steps), then updates.
//! Episode seeds and sampling noise derive from (seed, iteration), so a run resumed from a
//! checkpoint continues exactly as the uninterrupted run would have.

use crate::acting::head::{ActionHead, PolicyHead};
use crate::numerics::fused::LN_2PI;
use crate::numerics::nn::{matrix, Mlp, Params};
use crate::numerics::normalizer::RunningNorm;
use crate::numerics::optim::{AdamW, AdamWConfig};
use crate::records::curve::CurvePoint;
use crate::seeds;
use crate::{AgentError, Result};
use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor, Var};
use envs::{Action, EnvKind, EnvOptions, EnvSpec, Observation, VecEnv};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

/// Every PPO hyperparameter in one place.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PpoConfig {
    /// Environments stepped in lockstep; a rollout is `num_envs × horizon` steps.
    pub num_envs: usize,
    /// Hidden layer widths of the policy and value MLPs (a recurrent policy takes its sizes
    /// from its own config and ignores this).
    pub hidden: Vec<usize>,
    pub epochs: usize,
    pub minibatch_size: usize,
    pub gamma: f64,
    pub gae_lambda: f64,
    pub clip: f64,
    pub ent_coef: f64,
    pub vf_coef: f64,
    pub max_grad_norm: f64,
    pub lr: f64,
    /// Decay the learning rate linearly to zero over `total_steps`.
    pub lr_decay: bool,
    /// Initial log-std of a Gaussian policy.
    pub init_log_std: f64,
    /// Scale rewards by the running standard deviation of the discounted return.
    pub normalize_reward: bool,
    pub total_steps: u64,
}

impl PpoConfig {
    /// The constants every PPO here shares — γ 0.99, λ 0.95, clip 0.2, no entropy bonus,
    /// value coefficient 0.5, gradient norm 0.5, lr 3·10⁻⁴, initial log-std −0.5, constant
    /// learning rate, raw rewards — with the given rollout and update sizes.
    pub fn standard(
        num_envs: usize,
        hidden: Vec<usize>,
        epochs: usize,
        minibatch_size: usize,
        total_steps: u64,
    ) -> PpoConfig {
        PpoConfig {
            num_envs,
            hidden,
            epochs,
            minibatch_size,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip: 0.2,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            lr: 3e-4,
            lr_decay: false,
            init_log_std: -0.5,
            normalize_reward: false,
            total_steps,
        }
    }
}

/// A Gaussian policy with a state-independent learned log-std, and a value network.
pub struct GaussianActorCritic {
    pub params: Params,
    pub actor: Mlp,
    pub head: PolicyHead,
    pub critic: Mlp,
    pub obs_norm: RunningNorm,
    pub obs_dim: usize,
    pub act_dim: usize,
}

impl GaussianActorCritic {
    pub fn new(obs_dim: usize, act_dim: usize, hidden: &[usize], init_log_std: f64, seed: u64) -> Result<Self> {
        let mut params = Params::new(seed);
        let actor = Mlp::new(&mut params, "actor", obs_dim, hidden, act_dim, 0.01)?;
        let head = PolicyHead::new(&mut params, ActionHead::Gaussian(act_dim), init_log_std as f32)?;
        let critic = Mlp::new(&mut params, "critic", obs_dim, hidden, 1, 1.0)?;
        Ok(GaussianActorCritic {
            params,
            actor,
            head,
            critic,
            obs_norm: RunningNorm::new(obs_dim),
            obs_dim,
            act_dim,
        })
    }

    /// The actor's (with the log-std) and the critic's optimizers, over their parameters.
    pub fn optimizers(&self, lr: f64) -> PpoOptimizers {
        let (critic, actor): (Vec<_>, Vec<_>) = self
            .params
            .vars()
            .into_iter()
            .partition(|(name, _)| name.starts_with("critic."));
        PpoOptimizers::new(actor, critic, lr)
    }

    /// Normalised observations as a `[rows, obs_dim]` tensor.
    pub fn obs_tensor(&self, rows: &[&[f64]]) -> Result<Tensor> {
        let mut data = Vec::with_capacity(rows.len() * self.obs_dim);
        for r in rows {
            if r.len() != self.obs_dim {
                return Err(AgentError::Config(format!(
                    "observation has {} entries, the policy takes {}",
                    r.len(),
                    self.obs_dim
                )));
            }
            self.obs_norm.normalize_into(r, &mut data);
        }
        matrix(data, rows.len(), self.obs_dim)
    }

    /// Action means for a batch of raw observations.
    pub fn mean_actions(&self, rows: &[&[f64]]) -> Result<Vec<Vec<f32>>> {
        Ok(self.actor.infer(&self.obs_tensor(rows)?)?.to_vec2::<f32>()?)
    }
}

/// Statistics of one iteration.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct IterationStats {
    pub iteration: u64,
    pub env_steps: u64,
    pub mean_return: f64,
    pub mean_metric: f64,
    pub policy_loss: f64,
    pub value_loss: f64,
    /// The policy's mean entropy over the update's minibatches (the shipped experts'
    /// curves, written before GAIL, hold the entropy after the update).
    pub entropy: f64,
    pub approx_kl: f64,
    pub clip_fraction: f64,
    pub lr: f64,
    /// Seconds spent in physics, in policy inference and in the update.
    pub physics_s: f64,
    pub inference_s: f64,
    pub update_s: f64,
}

impl IterationStats {
    /// The iteration as a learning-curve row (the curve format every learner writes),
    /// `grad_steps` the gradient steps taken up to and including it.
    pub fn point(&self, grad_steps: usize) -> CurvePoint {
        CurvePoint::new(self.iteration as usize, grad_steps)
            .with("env_steps", self.env_steps as f64)
            .with("mean_return", self.mean_return)
            .with("mean_metric", self.mean_metric)
            .with("policy_loss", self.policy_loss)
            .with("value_loss", self.value_loss)
            .with("entropy", self.entropy)
            .with("approx_kl", self.approx_kl)
            .with("clip_fraction", self.clip_fraction)
            .with("lr", self.lr)
            .with("physics_s", self.physics_s)
            .with("inference_s", self.inference_s)
            .with("update_s", self.update_s)
    }
}

/// The PPO learner over a vectorised environment, acting on the *expert* observation.
pub struct PpoTrainer {
    pub config: PpoConfig,
    pub model: GaussianActorCritic,
    opts: PpoOptimizers,
    envs: VecEnv,
    spec: EnvSpec,
    pub return_norm: RunningNorm,
    pub seed: u64,
    pub iteration: u64,
    pub env_steps: u64,
}

struct Rollout {
    obs: Vec<f32>,
    actions: Vec<f32>,
    logp: Vec<f32>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
}

impl Rollout {
    /// The minibatch of steps `chunk`, with the (normalised) `advantages` given: plain
    /// copies of the rows, which cost less than candle's `index_select`.
    fn minibatch(
        &self,
        advantages: &[f32],
        obs_dim: usize,
        act_dim: usize,
        chunk: &[u32],
    ) -> Result<Minibatch<(Tensor, Tensor)>> {
        let n = chunk.len();
        let column = |v: &[f32]| Tensor::from_vec(gather_rows(v, 1, chunk), n, &Device::Cpu);
        Ok(Minibatch {
            inputs: (
                matrix(gather_rows(&self.obs, obs_dim, chunk), n, obs_dim)?,
                matrix(gather_rows(&self.actions, act_dim, chunk), n, act_dim)?,
            ),
            old_logp: column(&self.logp)?,
            advantages: column(advantages)?,
            returns: column(&self.returns)?,
        })
    }
}

impl PpoTrainer {
    pub fn new(kind: EnvKind, options: &EnvOptions, config: PpoConfig, seed: u64) -> Result<PpoTrainer> {
        let envs = (0..config.num_envs)
            .map(|_| kind.make(options))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        PpoTrainer::with_envs(envs, config, seed)
    }

    /// A trainer over any environments of one kind (`config.num_envs` of them).
    pub fn with_envs(envs: Vec<Box<dyn envs::Env>>, config: PpoConfig, seed: u64) -> Result<PpoTrainer> {
        if config.num_envs == 0 || config.epochs == 0 || config.minibatch_size == 0 || envs.len() != config.num_envs {
            return Err(AgentError::Config(
                "num_envs (= number of envs), epochs and minibatch_size must be positive".into(),
            ));
        }
        let envs = VecEnv::new(envs);
        let spec = envs.envs()[0].spec().clone();
        if !matches!(spec.action_space, envs::ActionSpace::Box { .. }) {
            return Err(AgentError::Config(format!(
                "PPO experts need continuous actions; {} has discrete ones",
                spec.name
            )));
        }
        let model = GaussianActorCritic::new(
            spec.expert_obs_dim,
            spec.action_dim,
            &config.hidden,
            config.init_log_std,
            seeds::ppo::init(seed),
        )?;
        let opts = model.optimizers(config.lr);
        Ok(PpoTrainer {
            config,
            model,
            opts,
            envs,
            spec,
            return_norm: RunningNorm::new(1),
            seed,
            iteration: 0,
            env_steps: 0,
        })
    }

    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    pub fn steps_per_iteration(&self) -> u64 {
        (self.config.num_envs * self.spec.horizon) as u64
    }

    /// Gradient steps of one iteration: every epoch's complete minibatches of steps.
    pub fn grad_steps_per_iteration(&self) -> usize {
        self.config.epochs * (self.steps_per_iteration() as usize / self.config.minibatch_size.max(1)).max(1)
    }

    /// The learning curve of `stats` (this trainer's iterations) in the common format.
    pub fn curve(&self, stats: &[IterationStats]) -> Vec<CurvePoint> {
        let per = self.grad_steps_per_iteration();
        stats
            .iter()
            .map(|s| s.point((s.iteration as usize + 1) * per))
            .collect()
    }

    pub fn done(&self) -> bool {
        self.env_steps >= self.config.total_steps
    }

    /// One rollout of whole episodes and one update.
    pub fn iterate(&mut self) -> Result<IterationStats> {
        let mut stats = IterationStats {
            iteration: self.iteration,
            ..Default::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seeds::ppo::iteration(self.seed, self.iteration));
        let rollout = self.collect(&mut rng, &mut stats)?;
        let lr = learning_rate(
            &self.config,
            self.env_steps as f64 / self.config.total_steps.max(1) as f64,
        );
        self.opts.set_lr(lr);
        stats.lr = lr;
        let t = Instant::now();
        self.update(&rollout, &mut rng, &mut stats)?;
        stats.update_s = t.elapsed().as_secs_f64();
        self.iteration += 1;
        self.env_steps += self.steps_per_iteration();
        stats.env_steps = self.env_steps;
        Ok(stats)
    }

    fn collect(&mut self, rng: &mut ChaCha8Rng, stats: &mut IterationStats) -> Result<Rollout> {
        let (n, horizon) = (self.config.num_envs, self.spec.horizon);
        let (obs_dim, act_dim) = (self.model.obs_dim, self.model.act_dim);
        let seeds: Vec<u64> = (0..n as u64)
            .map(|i| seeds::ppo::episode(self.seed, self.iteration, i))
            .collect();
        let mut t0 = Instant::now();
        let mut current: Vec<Observation> = self.envs.reset(&seeds)?;
        stats.physics_s += t0.elapsed().as_secs_f64();

        let steps = n * horizon;
        let mut obs = Vec::with_capacity(steps * obs_dim);
        let mut actions = Vec::with_capacity(steps * act_dim);
        let mut logp = Vec::with_capacity(steps);
        let mut values = Vec::with_capacity(steps);
        let mut rewards = Vec::with_capacity(steps);
        let mut episode_returns = vec![0.0f64; n];
        let mut discounted = vec![0.0f64; n];
        let log_std = self.model.head.log_std_values()?;
        let std: Vec<f32> = log_std.iter().map(|l| l.exp()).collect();
        // The rollout's log-density from the noise it drew: log N(a; μ, σ) = −½‖ε‖² − Σ log σ − (d/2) ln 2π
        // (the same density as `PolicyHead::gaussian_log_prob`, without rebuilding (a − μ)/σ).
        let logp_norm = log_std.iter().sum::<f32>() + 0.5 * act_dim as f32 * LN_2PI as f32;
        let mut action_buf = vec![0.0f64; n * act_dim];

        for _ in 0..horizon {
            t0 = Instant::now();
            let rows: Vec<Vec<f64>> = current.iter().map(|o| o.expert.clone()).collect();
            self.model.obs_norm.update(&rows);
            let row_refs: Vec<&[f64]> = rows.iter().map(|r| r.as_slice()).collect();
            let x = self.model.obs_tensor(&row_refs)?;
            let mean = self.model.actor.infer(&x)?.flatten_all()?.to_vec1::<f32>()?;
            let value = self.model.critic.infer(&x)?.flatten_all()?.to_vec1::<f32>()?;
            obs.extend(x.flatten_all()?.to_vec1::<f32>()?);
            for i in 0..n {
                let mut quad = 0.0f32;
                for j in 0..act_dim {
                    let eps: f32 = StandardNormal.sample(rng);
                    let a = mean[i * act_dim + j] + std[j] * eps;
                    actions.push(a);
                    action_buf[i * act_dim + j] = f64::from(a);
                    quad += eps * eps;
                }
                logp.push(-0.5 * quad - logp_norm);
            }
            values.extend(value);
            stats.inference_s += t0.elapsed().as_secs_f64();

            t0 = Instant::now();
            let batch: Vec<Action> = action_buf.chunks(act_dim).map(Action::Continuous).collect();
            let results = self.envs.step(&batch);
            stats.physics_s += t0.elapsed().as_secs_f64();
            for (i, r) in results.into_iter().enumerate() {
                let step = r?;
                episode_returns[i] += step.reward;
                let reward = if self.config.normalize_reward {
                    scale_reward(
                        &mut self.return_norm,
                        &mut discounted[i],
                        self.config.gamma,
                        step.reward,
                    )
                } else {
                    step.reward
                };
                rewards.push(reward as f32);
                current[i] = step.obs;
            }
        }
        // Every episode was truncated at the horizon: bootstrap from the final state.
        t0 = Instant::now();
        let rows: Vec<&[f64]> = current.iter().map(|o| o.expert.as_slice()).collect();
        let last_values = self
            .model
            .critic
            .infer(&self.model.obs_tensor(&rows)?)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        stats.inference_s += t0.elapsed().as_secs_f64();
        stats.mean_return = episode_returns.iter().sum::<f64>() / n as f64;
        stats.mean_metric = self.envs.envs().iter().map(|e| e.metric()).sum::<f64>() / n as f64;

        let (advantages, returns) = gae(
            &rewards,
            &values,
            &last_values,
            n,
            self.config.gamma,
            self.config.gae_lambda,
        );
        Ok(Rollout {
            obs,
            actions,
            logp,
            advantages,
            returns,
        })
    }

    fn update(&mut self, r: &Rollout, rng: &mut ChaCha8Rng, stats: &mut IterationStats) -> Result<()> {
        let b = r.logp.len();
        let (obs_dim, act_dim) = (self.model.obs_dim, self.model.act_dim);
        let adv = normalized_advantages(&r.advantages);
        let config = self.config.clone();
        update(
            &self.model,
            &mut self.opts,
            &config,
            b,
            config.minibatch_size,
            |chunk| r.minibatch(&adv, obs_dim, act_dim, chunk),
            rng,
            stats,
        )
    }

    /// Weights and optimizer state as named tensors (for checkpoints).
    pub fn state_tensors(&self) -> Result<HashMap<String, Tensor>> {
        let mut out = self.opts.actor.state("actor")?;
        out.extend(self.opts.critic.state("critic")?);
        for (name, var) in self.model.params.vars() {
            out.insert(name, var.as_tensor().clone());
        }
        Ok(out)
    }

    /// Restores weights and optimizer state saved by [`PpoTrainer::state_tensors`].
    pub fn load_state_tensors(&mut self, path: &std::path::Path, saved: &HashMap<String, Tensor>) -> Result<()> {
        crate::records::checkpoint::restore_vars(path, &self.model.params.vars(), saved)?;
        self.opts.actor.load_state(saved, "actor")?;
        self.opts.critic.load_state(saved, "critic")
    }
}

/// A policy and a value function that share no parameters, as PPO trains them.
pub trait ActorCritic: Sync {
    /// The inputs of one minibatch (rows of steps, or whole episodes).
    type Batch: Send + Sync;
    /// Log-probabilities `[n]` of the minibatch's taken actions, and the policy's mean
    /// entropy (a scalar).
    fn log_prob_and_entropy(&self, batch: &Self::Batch) -> Result<(Tensor, Tensor)>;
    /// Value estimates `[n]`.
    fn values(&self, batch: &Self::Batch) -> Result<Tensor>;

    /// The policy loss `loss(log-probabilities, entropy)` on `batch`, its gradients in the
    /// policy's parameters, and the log-probabilities and entropy it was built from.
    fn policy_gradients(
        &self,
        batch: &Self::Batch,
        loss: impl FnOnce(&Tensor, &Tensor) -> Result<Tensor>,
    ) -> Result<Differentiated> {
        let (log_probs, entropy) = self.log_prob_and_entropy(batch)?;
        let grads = loss(&log_probs, &entropy)?.backward()?;
        Ok(Differentiated {
            grads,
            log_probs,
            entropy,
        })
    }

    /// The gradients of the value loss `loss(values)` on `batch` in the value function's
    /// parameters.
    fn value_gradients(&self, batch: &Self::Batch, loss: impl FnOnce(&Tensor) -> Result<Tensor>) -> Result<GradStore> {
        Ok(loss(&self.values(batch)?)?.backward()?)
    }
}

/// A policy loss's gradients and what it was built from (see
/// [`ActorCritic::policy_gradients`]).
pub struct Differentiated {
    pub grads: GradStore,
    pub log_probs: Tensor,
    pub entropy: Tensor,
}

impl Differentiated {
    /// `loss(log-probabilities, entropy)` differentiated by a network's hand pass:
    /// `differentiate` runs the network and hands the loss its output, from which `heads`
    /// makes both, kept for the update's statistics.
    pub fn through_heads(
        differentiate: impl FnOnce(Box<dyn FnOnce(&Tensor) -> Result<Tensor> + '_>) -> Result<(Tensor, GradStore)>,
        heads: impl FnOnce(&Tensor) -> Result<(Tensor, Tensor)>,
        loss: impl FnOnce(&Tensor, &Tensor) -> Result<Tensor>,
    ) -> Result<Self> {
        let mut taken = None;
        let (_, grads) = differentiate(Box::new(|out| {
            let (log_probs, entropy) = heads(out)?;
            let l = loss(&log_probs, &entropy)?;
            taken = Some((log_probs, entropy));
            Ok(l)
        }))?;
        let (log_probs, entropy) = taken.ok_or_else(|| AgentError::Config("no policy loss".into()))?;
        Ok(Self {
            grads,
            log_probs,
            entropy,
        })
    }
}

impl ActorCritic for GaussianActorCritic {
    /// Normalised observations and actions, one row per step.
    type Batch = (Tensor, Tensor);
    fn log_prob_and_entropy(&self, (obs, actions): &Self::Batch) -> Result<(Tensor, Tensor)> {
        let mean = self.actor.forward(obs)?;
        Ok((self.head.gaussian_log_prob(&mean, actions)?, self.head.entropy(&mean)?))
    }
    fn values(&self, (obs, _): &Self::Batch) -> Result<Tensor> {
        Ok(self.critic.forward(obs)?.squeeze(1)?)
    }

    /// The MLP's part of the graph is differentiated by hand ([`Mlp::backward_taped`]): the
    /// same gradients, bit for bit, as candle's `backward` through
    /// [`Self::log_prob_and_entropy`], without its gradient store's bookkeeping (the update
    /// took 0.30 of halfcheetah-speed's PPO loop instead of 0.38). Only the head runs on
    /// candle's autograd, from the action means as a leaf.
    fn policy_gradients(
        &self,
        (obs, actions): &Self::Batch,
        loss: impl FnOnce(&Tensor, &Tensor) -> Result<Tensor>,
    ) -> Result<Differentiated> {
        Differentiated::through_heads(
            |loss_of_means| self.actor.differentiate(obs, loss_of_means),
            |mean| Ok((self.head.gaussian_log_prob(mean, actions)?, self.head.entropy(mean)?)),
            loss,
        )
    }

    fn value_gradients(
        &self,
        (obs, _): &Self::Batch,
        loss: impl FnOnce(&Tensor) -> Result<Tensor>,
    ) -> Result<GradStore> {
        Ok(self.critic.differentiate(obs, |values| loss(&values.squeeze(1)?))?.1)
    }
}

/// One minibatch: the inputs and, per step, the rollout's log-probabilities, normalised
/// advantages and returns.
pub struct Minibatch<B> {
    pub inputs: B,
    pub old_logp: Tensor,
    pub advantages: Tensor,
    pub returns: Tensor,
}

/// The actor's and the critic's optimizers. They are separate so that the two updates run
/// on two threads at once (see [`update`]); gradient-norm clipping is per network.
pub struct PpoOptimizers {
    pub actor: AdamW,
    pub critic: AdamW,
}

impl PpoOptimizers {
    pub fn new(actor: Vec<(String, Var)>, critic: Vec<(String, Var)>, lr: f64) -> PpoOptimizers {
        let adam = AdamWConfig {
            lr,
            eps: 1e-5,
            ..Default::default()
        };
        PpoOptimizers {
            actor: AdamW::new(actor, adam),
            critic: AdamW::new(critic, adam),
        }
    }

    pub fn set_lr(&mut self, lr: f64) {
        self.actor.config.lr = lr;
        self.critic.config.lr = lr;
    }
}

/// The learning rate after the fraction `progress` of the run (linear decay to zero when
/// `lr_decay` is set).
pub fn learning_rate(config: &PpoConfig, progress: f64) -> f64 {
    if config.lr_decay {
        config.lr * (1.0 - progress).max(0.0)
    } else {
        config.lr
    }
}

/// Reward normalisation: divides `reward` by the running standard deviation of the
/// discounted return, whose per-episode running value is `discounted`.
pub fn scale_reward(norm: &mut RunningNorm, discounted: &mut f64, gamma: f64, reward: f64) -> f64 {
    *discounted = *discounted * gamma + reward;
    norm.update(&[vec![*discounted]]);
    reward / (norm.var[0] + 1e-8).sqrt()
}

/// Rows `idx` of row-major `data` whose rows are `width` long, concatenated.
fn gather_rows(data: &[f32], width: usize, idx: &[u32]) -> Vec<f32> {
    let mut out = Vec::with_capacity(idx.len() * width);
    for &i in idx {
        let start = i as usize * width;
        out.extend_from_slice(&data[start..start + width]);
    }
    out
}

/// Advantages scaled to zero mean and unit variance over the whole rollout.
pub fn normalized_advantages(advantages: &[f32]) -> Vec<f32> {
    let b = advantages.len().max(1) as f32;
    let mean = advantages.iter().sum::<f32>() / b;
    let std = (advantages.iter().map(|a| (a - mean).powi(2)).sum::<f32>() / b).sqrt();
    advantages.iter().map(|a| (a - mean) / (std + 1e-8)).collect()
}

/// The clipped-surrogate update every PPO here runs: `config.epochs` passes over the
/// rollout's `units` (single steps, or whole episodes for a recurrent policy) in shuffled
/// minibatches of `units_per_minibatch`, built by `minibatch` from unit indices. A last
/// incomplete minibatch of a pass is skipped, which keeps the gradient scale constant.
///
/// The policy and value losses touch disjoint networks and their gradient norms are clipped
/// apart, so the two networks' steps form two independent chains, run on two threads
/// (candle's matmuls are single-threaded by design). The value side, the lighter one,
/// shuffles, builds each minibatch and sends it to the policy side before taking its own
/// step, so the policy side waits for nothing after the first. Each chain takes the same
/// steps in the same order as one thread would, and the channel never blocks its sender:
/// on a single thread the value side runs to the end first.
#[allow(clippy::too_many_arguments)] // one call site per policy kind; a struct would only rename them
pub fn update<M: ActorCritic>(
    model: &M,
    opts: &mut PpoOptimizers,
    config: &PpoConfig,
    units: usize,
    units_per_minibatch: usize,
    mut minibatch: impl FnMut(&[u32]) -> Result<Minibatch<M::Batch>> + Send,
    rng: &mut ChaCha8Rng,
    stats: &mut IterationStats,
) -> Result<()> {
    let mb = units_per_minibatch.clamp(1, units.max(1));
    let (lo, hi) = (1.0 - config.clip, 1.0 + config.clip);
    let (actor_opt, critic_opt) = (&mut opts.actor, &mut opts.critic);
    let (to_policy, batches) = std::sync::mpsc::channel::<Arc<Minibatch<M::Batch>>>();
    let (value, policy) = rayon::join(
        move || -> Result<f64> {
            let mut order: Vec<u32> = (0..units as u32).collect();
            let mut vl = 0.0;
            for _ in 0..config.epochs {
                order.shuffle(rng);
                for chunk in order.chunks(mb) {
                    if chunk.len() < mb {
                        continue;
                    }
                    let batch = Arc::new(minibatch(chunk)?);
                    if to_policy.send(batch.clone()).is_err() {
                        // The policy side stopped on an error, which it reports.
                        return Ok(vl);
                    }
                    let mut value_loss = None;
                    let grads = model.value_gradients(&batch.inputs, |value| {
                        let n = value.elem_count().max(1) as f64;
                        let loss = (crate::numerics::fused::weighted_squared_error(
                            value,
                            &batch.returns,
                            &value.ones_like()?,
                        )? * (0.5 / n))?;
                        value_loss = Some(loss.clone());
                        Ok((&loss * config.vf_coef)?)
                    })?;
                    critic_opt.step(&grads, Some(config.max_grad_norm))?;
                    let value_loss = value_loss.ok_or_else(|| AgentError::Config("no value loss".into()))?;
                    vl += f64::from(value_loss.to_scalar::<f32>()?);
                }
            }
            Ok(vl)
        },
        move || -> Result<[f64; 5]> {
            let (mut n_mb, mut pl, mut kl, mut cf, mut ent) = (0usize, 0.0, 0.0, 0.0, 0.0);
            for batch in batches {
                let mut policy_loss = None;
                let d = model.policy_gradients(&batch.inputs, |logp, entropy| {
                    let surrogate = crate::numerics::fused::clipped_surrogate(
                        logp,
                        &batch.old_logp,
                        &batch.advantages,
                        config.clip,
                    )?;
                    policy_loss = Some(surrogate.clone());
                    Ok(if config.ent_coef == 0.0 {
                        surrogate
                    } else {
                        (&surrogate - (entropy * config.ent_coef)?)?
                    })
                })?;
                let policy_loss = policy_loss.ok_or_else(|| AgentError::Config("no policy loss".into()))?;
                actor_opt.step(&d.grads, Some(config.max_grad_norm))?;
                let log_ratio: Vec<f32> = d
                    .log_probs
                    .to_vec1::<f32>()?
                    .iter()
                    .zip(batch.old_logp.to_vec1::<f32>()?)
                    .map(|(l, o)| l - o)
                    .collect();
                let ratio: Vec<f32> = log_ratio.iter().map(|l| l.exp()).collect();
                let steps = ratio.len().max(1) as f64;
                pl += f64::from(policy_loss.to_scalar::<f32>()?);
                ent += f64::from(d.entropy.to_scalar::<f32>()?);
                kl += ratio
                    .iter()
                    .zip(&log_ratio)
                    .map(|(r, l)| f64::from(r - 1.0 - l))
                    .sum::<f64>()
                    / steps;
                cf += ratio
                    .iter()
                    .filter(|&&r| f64::from(r) < lo || f64::from(r) > hi)
                    .count() as f64
                    / steps;
                n_mb += 1;
            }
            Ok([n_mb as f64, pl, kl, cf, ent])
        },
    );
    let vl = value?;
    let [n_mb, pl, kl, cf, ent] = policy?;
    let n = n_mb.max(1.0);
    stats.policy_loss = pl / n;
    stats.value_loss = vl / n;
    stats.approx_kl = kl / n;
    stats.clip_fraction = cf / n;
    stats.entropy = ent / n;
    if !(stats.policy_loss.is_finite() && stats.value_loss.is_finite()) {
        return Err(AgentError::Diverged(format!(
            "losses {} / {}",
            stats.policy_loss, stats.value_loss
        )));
    }
    Ok(())
}

/// Generalised advantage estimation over a `[T, N]` step-major rollout whose episodes all
/// end (truncated) at T, bootstrapped from `last_values`.
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    last_values: &[f32],
    n: usize,
    gamma: f64,
    lambda: f64,
) -> (Vec<f32>, Vec<f32>) {
    let t_len = rewards.len() / n;
    let (g, l) = (gamma as f32, lambda as f32);
    let mut adv = vec![0.0f32; rewards.len()];
    for (i, &last) in last_values.iter().enumerate().take(n) {
        let mut running = 0.0f32;
        for t in (0..t_len).rev() {
            let k = t * n + i;
            let next_value = if t + 1 == t_len { last } else { values[k + n] };
            let delta = rewards[k] + g * next_value - values[k];
            running = delta + g * l * running;
            adv[k] = running;
        }
    }
    let returns = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, returns)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::assert_same_gradients;

    #[test]
    fn hand_differentiated_mlps_give_candles_gradients_bit_for_bit() {
        let (obs_dim, act_dim, rows) = (7, 3, 37);
        let model = GaussianActorCritic::new(obs_dim, act_dim, &[16, 12], -0.5, 3).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut draw = |n: usize| -> Vec<f32> { (0..n).map(|_| StandardNormal.sample(&mut rng)).collect() };
        let dev = Device::Cpu;
        let obs = Tensor::from_vec(draw(rows * obs_dim), (rows, obs_dim), &dev).unwrap();
        let actions = Tensor::from_vec(draw(rows * act_dim), (rows, act_dim), &dev).unwrap();
        let old_logp = Tensor::from_vec(draw(rows), rows, &dev).unwrap();
        let adv = Tensor::from_vec(draw(rows), rows, &dev).unwrap();
        let returns = Tensor::from_vec(draw(rows), rows, &dev).unwrap();
        let batch = (obs, actions);
        let surrogate = |logp: &Tensor, entropy: &Tensor| -> Result<Tensor> {
            let s = crate::numerics::fused::clipped_surrogate(logp, &old_logp, &adv, 0.2)?;
            Ok((&s - (entropy * 0.01)?)?)
        };

        let (logp, entropy) = model.log_prob_and_entropy(&batch).unwrap();
        let by_candle = surrogate(&logp, &entropy).unwrap().backward().unwrap();
        let by_hand = model.policy_gradients(&batch, surrogate).unwrap();
        assert_same_gradients(
            &model.params,
            &by_candle,
            &by_hand.grads,
            9,
            "the actor and the log-std",
        );
        assert_eq!(
            by_hand.log_probs.to_vec1::<f32>().unwrap(),
            logp.to_vec1::<f32>().unwrap()
        );

        let value_loss = |v: &Tensor| -> Result<Tensor> {
            Ok(crate::numerics::fused::weighted_squared_error(v, &returns, &v.ones_like()?)?.affine(0.25, 0.0)?)
        };
        let by_candle = value_loss(&model.values(&batch).unwrap()).unwrap().backward().unwrap();
        let by_hand = model.value_gradients(&batch, value_loss).unwrap();
        assert_same_gradients(&model.params, &by_candle, &by_hand, 8, "the critic");
    }

    /// The update's two chains hand minibatches over a channel: on one thread (a bench's
    /// cell, a Slurm task with one CPU) the value side must run to the end first, and the
    /// weights must not depend on how many threads took the steps.
    #[test]
    fn the_update_gives_the_same_weights_on_one_thread_as_on_two() {
        let (obs_dim, act_dim, rows) = (5, 2, 96);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut draw = |n: usize| -> Vec<f32> { (0..n).map(|_| StandardNormal.sample(&mut rng)).collect() };
        let rollout = Rollout {
            obs: draw(rows * obs_dim),
            actions: draw(rows * act_dim),
            logp: draw(rows),
            advantages: draw(rows),
            returns: draw(rows),
        };
        let config = PpoConfig::standard(4, vec![8, 8], 3, 16, 1000);
        let train = |threads: usize| -> (Vec<Vec<f32>>, [f64; 5]) {
            let model = GaussianActorCritic::new(obs_dim, act_dim, &config.hidden, -0.5, 9).unwrap();
            let mut opts = model.optimizers(config.lr);
            let mut stats = IterationStats::default();
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                update(
                    &model,
                    &mut opts,
                    &config,
                    rows,
                    config.minibatch_size,
                    |chunk| rollout.minibatch(&rollout.advantages, obs_dim, act_dim, chunk),
                    &mut ChaCha8Rng::seed_from_u64(1),
                    &mut stats,
                )
            })
            .unwrap();
            let weights = model
                .params
                .vars()
                .iter()
                .map(|(_, v)| v.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap())
                .collect();
            let s = &stats;
            (
                weights,
                [s.policy_loss, s.value_loss, s.approx_kl, s.clip_fraction, s.entropy],
            )
        };
        let (one, two) = (train(1), train(2));
        assert_eq!(one, two);
        let untrained = GaussianActorCritic::new(obs_dim, act_dim, &config.hidden, -0.5, 9).unwrap();
        let moved = untrained
            .params
            .vars()
            .iter()
            .zip(&one.0)
            .filter(|((_, v), w)| v.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap() != **w)
            .count();
        assert_eq!(moved, one.0.len(), "every parameter took steps");
        assert!(one.1.iter().all(|v| v.is_finite()) && one.1[1] > 0.0, "{:?}", one.1);
    }

    #[test]
    fn gae_matches_a_hand_computed_two_step_case() {
        // One env, two steps, γ = 0.5, λ = 1: δ1 = 1 + 0.5·4 − 3 = 0, δ0 = 2 + 0.5·3 − 1 = 2.5,
        // A1 = 0, A0 = 2.5 + 0.5·0 = 2.5.
        let (adv, ret) = gae(&[2.0, 1.0], &[1.0, 3.0], &[4.0], 1, 0.5, 1.0);
        assert_eq!(adv, vec![2.5, 0.0]);
        assert_eq!(ret, vec![3.5, 3.0]);
        // λ = 0: one-step TD errors.
        let (adv, _) = gae(&[2.0, 1.0], &[1.0, 3.0], &[4.0], 1, 0.5, 0.0);
        assert_eq!(adv, vec![2.5, 0.0]);
    }

    #[test]
    fn log_prob_matches_the_closed_form() {
        let m = GaussianActorCritic::new(2, 2, &[8], -0.5, 0).unwrap();
        let mean = Tensor::new(&[[0.0f32, 1.0]], &Device::Cpu).unwrap();
        let a = Tensor::new(&[[0.5f32, 0.0]], &Device::Cpu).unwrap();
        let lp = m.head.gaussian_log_prob(&mean, &a).unwrap().to_vec1::<f32>().unwrap()[0] as f64;
        let s = (-0.5f64).exp();
        let expected = -0.5 * ((0.5 / s).powi(2) + (1.0 / s).powi(2)) - 2.0 * (-0.5) - LN_2PI;
        assert!((lp - expected).abs() < 1e-5, "{lp} vs {expected}");
    }
}
