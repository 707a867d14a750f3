//! GAIL with a recurrent PPO generator.
//!
//! A discriminator D sees only s′, the imitator observation after a step (the paper found
//! (s, a, s′) inputs did not work), and is trained to tell the expert's transitions
//! (logit > 0) from the generator's. The generator is the recurrent imitator (MLP
//! embedding → GRU over the history → head) with a recurrent value network beside it,
//! trained by the same PPO update as the experts ([`crate::algorithms::ppo::update`]) on the reward
//! −log σ(−logit(s′)) = log(1 + e^logit), whole episodes per minibatch.
//!
//! Stability options, each a field of [`GailConfig`]: reward normalisation
//! (`ppo.normalize_reward`, the running std of the discounted return, as for the experts)
//! and the discriminator's gradient-norm clip (`discriminator_max_grad_norm`).

use crate::acting::episode::Episode;
use crate::acting::eval::Rollouts;
use crate::acting::head::ActionHead;
use crate::acting::policy::act_lockstep;
use crate::acting::recurrent::{RecurrentActor, RecurrentConfig, RecurrentPolicy};
use crate::algorithms::ppo::{
    gae, learning_rate, normalized_advantages, scale_reward, update, ActorCritic, Differentiated, IterationStats,
    Minibatch, PpoConfig, PpoOptimizers,
};
use crate::numerics::nn::{Mlp, Params};
use crate::numerics::normalizer::RunningNorm;
use crate::numerics::optim::{AdamW, AdamWConfig};
use crate::presets::Preset;
use crate::records::curve::CurvePoint;
use crate::seeds::imitation::{network, own_episode};
use crate::{AgentError, Result};
use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor};
use envs::{EnvKind, EnvOptions, OwnedAction};
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GailConfig {
    /// The generator's PPO: `num_envs` episodes per iteration, `total_steps` env steps in
    /// all, `minibatch_size` in steps (rounded down to whole episodes, at least one).
    pub ppo: PpoConfig,
    pub discriminator_hidden: Vec<usize>,
    /// Discriminator gradient steps per iteration.
    pub discriminator_steps: usize,
    /// Expert and generator episodes per discriminator step (each side).
    pub discriminator_batch_episodes: usize,
    pub discriminator_lr: f64,
    /// Clip the discriminator's gradient norm (`None`: no clip).
    pub discriminator_max_grad_norm: Option<f64>,
}

impl Default for GailConfig {
    /// The paper's GAIL (docs/design.md §5); checkpoints from before GAIL existed read this.
    fn default() -> GailConfig {
        GailConfig {
            ppo: PpoConfig::standard(64, Vec::new(), 10, 400, 300 * 64 * 1000),
            discriminator_hidden: vec![128, 128],
            discriminator_steps: 20,
            discriminator_batch_episodes: 16,
            discriminator_lr: 3e-4,
            discriminator_max_grad_norm: None,
        }
    }
}

impl GailConfig {
    /// GAIL's budget on `kind` under `preset`; what is not named is the paper's (γ 0.99,
    /// λ 0.95, clip 0.2, gradient norm 0.5, no reward normalisation, no discriminator clip).
    pub fn preset(kind: EnvKind, preset: Preset) -> GailConfig {
        let paper = GailConfig::default();
        let horizon: u64 = match (kind, preset.on(kind)) {
            (EnvKind::Bandit, _) => 100,
            (_, Preset::Smoke) => 30,
            (EnvKind::HalfCheetahSpeed, Preset::Paper) => 1000,
            (EnvKind::HalfCheetahSpeed, Preset::Cpu) => 400,
            (EnvKind::HalfCheetahSpeed, _) => 150,
            (_, Preset::Regress) => 100,
            (_, _) => 200,
        };
        match (kind, preset.on(kind)) {
            (_, Preset::Paper) => GailConfig {
                ppo: PpoConfig {
                    total_steps: 300 * 64 * horizon,
                    ..paper.ppo
                },
                ..paper
            },
            (EnvKind::Bandit, Preset::Cpu) => GailConfig {
                ppo: PpoConfig {
                    num_envs: 64,
                    epochs: 4,
                    minibatch_size: 800,
                    total_steps: 150 * 64 * horizon,
                    lr: 1e-3,
                    ..paper.ppo
                },
                discriminator_hidden: vec![32],
                discriminator_steps: 20,
                discriminator_batch_episodes: 16,
                discriminator_lr: 1e-3,
                ..paper
            },
            (EnvKind::Bandit, _) => GailConfig {
                ppo: PpoConfig {
                    num_envs: 8,
                    epochs: 2,
                    minibatch_size: 400,
                    total_steps: 3 * 8 * horizon,
                    lr: 3e-3,
                    ..paper.ppo
                },
                discriminator_hidden: vec![16],
                discriminator_steps: 5,
                discriminator_batch_episodes: 8,
                discriminator_lr: 3e-3,
                ..paper
            },
            (_, Preset::Smoke) => GailConfig {
                ppo: PpoConfig {
                    num_envs: 4,
                    epochs: 2,
                    minibatch_size: 60,
                    total_steps: 2 * 4 * horizon,
                    lr: 3e-3,
                    normalize_reward: true,
                    ..paper.ppo
                },
                discriminator_hidden: vec![16],
                discriminator_steps: 3,
                discriminator_batch_episodes: 4,
                discriminator_lr: 3e-3,
                ..paper
            },
            // 200 iterations of 16 episodes (`regress`: 60). On halfcheetah-speed (seed 0,
            // 100 iterations) 20 discriminator steps per iteration drove its accuracy to
            // 98% and the generator nowhere (evaluation −657 against the random policy's
            // −671) in 250 s; with 5 steps the run took 142 s and its training rollouts
            // improved to about −400.
            (_, cpu_or_regress) => GailConfig {
                ppo: PpoConfig {
                    num_envs: 16,
                    epochs: 4,
                    minibatch_size: 1600,
                    total_steps: if cpu_or_regress == Preset::Cpu { 200 } else { 60 } * 16 * horizon,
                    lr: 3e-4,
                    normalize_reward: true,
                    ..paper.ppo
                },
                discriminator_hidden: vec![64, 64],
                discriminator_steps: 5,
                discriminator_batch_episodes: 16,
                discriminator_lr: 3e-4,
                ..paper
            },
        }
    }
}

/// The generator: the recurrent policy and a recurrent value network of the same shape
/// (they share no parameters, so PPO steps them on two threads).
pub struct RecurrentActorCritic {
    pub policy: RecurrentPolicy,
    pub critic: RecurrentPolicy,
}

impl RecurrentActorCritic {
    pub fn new(obs_dim: usize, head: ActionHead, config: RecurrentConfig, seed: u64) -> Result<Self> {
        Ok(RecurrentActorCritic {
            policy: RecurrentPolicy::new(obs_dim, head, config.clone(), seed)?,
            critic: RecurrentPolicy::encoder(obs_dim, head, 1, config, network(seed, 1))?,
        })
    }

    /// Both networks read observations through the same frozen normaliser.
    pub fn set_normalizer(&mut self, norm: RunningNorm) {
        self.critic.obs_norm = norm.clone();
        self.policy.obs_norm = norm;
    }
}

/// Whole episodes of one minibatch: network inputs `[B, T, input_dim]` and the actions
/// taken, episode-major.
pub struct EpisodeBatch {
    pub inputs: Tensor,
    pub actions: Vec<OwnedAction>,
}

impl ActorCritic for RecurrentActorCritic {
    type Batch = EpisodeBatch;
    fn log_prob_and_entropy(&self, batch: &EpisodeBatch) -> Result<(Tensor, Tensor)> {
        let out = self.policy.sequence_outputs(&batch.inputs)?;
        let actions: Vec<&OwnedAction> = batch.actions.iter().collect();
        Ok((
            self.policy.action_head.log_prob(&out, &actions)?,
            self.policy.action_head.entropy(&out)?,
        ))
    }
    fn values(&self, batch: &EpisodeBatch) -> Result<Tensor> {
        Ok(self.critic.sequence_outputs(&batch.inputs)?.squeeze(1)?)
    }

    /// Both recurrent networks are differentiated by hand ([`RecurrentPolicy::differentiate`]):
    /// the gradients of candle's `backward` through [`Self::log_prob_and_entropy`] and
    /// [`Self::values`], bit for bit, with only the heads' losses on candle's autograd.
    fn policy_gradients(
        &self,
        batch: &EpisodeBatch,
        loss: impl FnOnce(&Tensor, &Tensor) -> Result<Tensor>,
    ) -> Result<Differentiated> {
        let actions: Vec<&OwnedAction> = batch.actions.iter().collect();
        let head = &self.policy.action_head;
        Differentiated::through_heads(
            |loss_of_outputs| self.policy.differentiate(&batch.inputs, loss_of_outputs),
            |out| Ok((head.log_prob(out, &actions)?, head.entropy(out)?)),
            loss,
        )
    }

    fn value_gradients(&self, batch: &EpisodeBatch, loss: impl FnOnce(&Tensor) -> Result<Tensor>) -> Result<GradStore> {
        Ok(self
            .critic
            .differentiate(&batch.inputs, |values| loss(&values.squeeze(1)?))?
            .1)
    }
}

/// The discriminator: an MLP from the normalised s′ to one logit (> 0: expert).
pub struct Discriminator {
    pub params: Params,
    net: Mlp,
    obs_dim: usize,
}

/// log(1 + eˣ), computed without overflow.
fn softplus(x: &Tensor) -> Result<Tensor> {
    Ok((x.relu()? + ((x.abs()?.neg()?.exp()? + 1.0)?.log()?))?)
}

impl Discriminator {
    pub fn new(obs_dim: usize, hidden: &[usize], seed: u64) -> Result<Discriminator> {
        let mut params = Params::new(seed);
        let net = Mlp::new(&mut params, "discriminator", obs_dim, hidden, 1, 1.0)?;
        Ok(Discriminator { params, net, obs_dim })
    }

    /// The normalised s′ of every step of `episodes`, `[ΣT, obs_dim]`.
    pub fn next_obs_rows(&self, norm: &RunningNorm, episodes: &[&Episode]) -> Result<Tensor> {
        let mut rows = Vec::new();
        let mut n = 0;
        for e in episodes {
            for t in 0..e.actions.len() {
                let o = e.next_obs(t);
                if o.len() != self.obs_dim {
                    return Err(AgentError::Config(format!(
                        "observation has {} entries, the discriminator takes {}",
                        o.len(),
                        self.obs_dim
                    )));
                }
                norm.normalize_into(o, &mut rows);
                n += 1;
            }
        }
        Ok(Tensor::from_vec(rows, (n, self.obs_dim), &Device::Cpu)?)
    }

    /// Logits `[n]` of normalised rows.
    pub fn logits(&self, rows: &Tensor) -> Result<Tensor> {
        Ok(self.net.forward(rows)?.squeeze(1)?)
    }

    /// Binary cross-entropy from the logits of expert rows (label 1) and generator rows
    /// (label 0), each side weighted equally.
    pub fn loss(expert_logits: &Tensor, generator_logits: &Tensor) -> Result<Tensor> {
        let e = softplus(&expert_logits.neg()?)?.mean_all()?;
        let g = softplus(generator_logits)?.mean_all()?;
        Ok((e + g)?)
    }

    /// GAIL's reward −log σ(−logit) = log(1 + e^logit) for normalised s′ rows.
    pub fn rewards(&self, rows: &Tensor) -> Result<Vec<f32>> {
        Ok(softplus(&self.logits(rows)?)?.to_vec1()?)
    }
}

/// A trained GAIL imitator: the generator (whose policy acts) and its discriminator.
pub struct GailImitator {
    pub config: GailConfig,
    pub generator: RecurrentActorCritic,
    pub discriminator: Discriminator,
}

impl GailImitator {
    pub fn new(
        obs_dim: usize,
        head: ActionHead,
        policy: RecurrentConfig,
        config: GailConfig,
        seed: u64,
    ) -> Result<Self> {
        Ok(GailImitator {
            generator: RecurrentActorCritic::new(obs_dim, head, policy, seed)?,
            discriminator: Discriminator::new(obs_dim, &config.discriminator_hidden, network(seed, 2))?,
            config,
        })
    }

    /// Trains against `demos` in `kind`'s environment; one curve row per iteration, each
    /// also handed to `on_point` as it is computed.
    pub fn train(
        &self,
        demos: &[Episode],
        kind: EnvKind,
        options: &EnvOptions,
        seed: u64,
        on_point: &mut dyn FnMut(&CurvePoint),
    ) -> Result<Vec<CurvePoint>> {
        let c = &self.config;
        let n = c.ppo.num_envs;
        let horizon = demos.first().map_or(0, |d| d.actions.len());
        if demos.is_empty() || horizon == 0 || n == 0 || c.discriminator_batch_episodes == 0 || c.ppo.epochs == 0 {
            return Err(AgentError::Config(
                "GAIL needs demonstrations, episodes per iteration, epochs and a discriminator batch".into(),
            ));
        }
        let iterations = c.ppo.total_steps.div_ceil((n * horizon) as u64).max(1) as usize;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let g = &self.generator;
        let mut opts = PpoOptimizers::new(g.policy.params.vars(), g.critic.params.vars(), c.ppo.lr);
        let mut disc_opt = AdamW::new(
            self.discriminator.params.vars(),
            AdamWConfig {
                lr: c.discriminator_lr,
                ..Default::default()
            },
        );
        let norm = &g.policy.obs_norm;
        let mut return_norm = RunningNorm::new(1);
        let mut curve = Vec::with_capacity(iterations);
        for iteration in 0..iterations {
            let seeds: Vec<u64> = (0..n).map(|i| own_episode(seed, (iteration * n + i) as u64)).collect();
            let rollouts = self.rollouts(kind, options, &seeds, &mut rng)?;
            let own: Vec<&Episode> = rollouts.episodes.iter().collect();

            let (mut disc_loss, mut expert_acc, mut own_acc) = (0.0, 0.0, 0.0);
            for _ in 0..c.discriminator_steps {
                let expert_batch: Vec<&Episode> =
                    sample(&mut rng, demos.len(), c.discriminator_batch_episodes.min(demos.len()))
                        .into_iter()
                        .map(|i| &demos[i])
                        .collect();
                let own_batch: Vec<&Episode> = sample(&mut rng, n, c.discriminator_batch_episodes.min(n))
                    .into_iter()
                    .map(|i| own[i])
                    .collect();
                let d = &self.discriminator;
                let e = d.logits(&d.next_obs_rows(norm, &expert_batch)?)?;
                let o = d.logits(&d.next_obs_rows(norm, &own_batch)?)?;
                let loss = Discriminator::loss(&e, &o)?;
                // Accuracies of this step's batch, before the step.
                expert_acc += positive_fraction(&e)?;
                own_acc += 1.0 - positive_fraction(&o)?;
                disc_opt.step(&loss.backward()?, c.discriminator_max_grad_norm)?;
                disc_loss += f64::from(loss.to_scalar::<f32>()?);
            }
            let rewards = self
                .discriminator
                .rewards(&self.discriminator.next_obs_rows(norm, &own)?)?;
            let mean_reward = rewards.iter().map(|&r| f64::from(r)).sum::<f64>() / rewards.len().max(1) as f64;

            let lr = learning_rate(&c.ppo, iteration as f64 / iterations as f64);
            opts.set_lr(lr);
            let mut stats = IterationStats {
                iteration: iteration as u64,
                lr,
                ..Default::default()
            };
            ppo_iteration(
                g,
                &mut opts,
                &c.ppo,
                &own,
                &rewards,
                &mut return_norm,
                &mut rng,
                &mut stats,
            )?;

            let k = c.discriminator_steps.max(1) as f64;
            let env_return = rollouts.results.iter().map(|r| r.ret).sum::<f64>() / n as f64;
            let ppo_steps = c.ppo.epochs * (n / episodes_per_minibatch(&c.ppo, horizon, n));
            let point = CurvePoint::new(iteration, (iteration + 1) * (c.discriminator_steps + ppo_steps))
                .with("rollout_return", env_return)
                .with("disc_loss", disc_loss / k)
                .with("disc_expert_accuracy", expert_acc / k)
                .with("disc_generator_accuracy", own_acc / k)
                .with("gail_reward", mean_reward)
                .with("policy_loss", stats.policy_loss)
                .with("value_loss", stats.value_loss)
                .with("entropy", stats.entropy)
                .with("approx_kl", stats.approx_kl)
                .with("lr", lr);
            on_point(&point);
            curve.push(point);
        }
        Ok(curve)
    }

    /// The generator's own episodes on `seeds`, in lockstep, sampling from its policy.
    fn rollouts(&self, kind: EnvKind, options: &EnvOptions, seeds: &[u64], rng: &mut ChaCha8Rng) -> Result<Rollouts> {
        let mut actor = RecurrentActor::batched(&self.generator.policy, seeds.len())?;
        act_lockstep(&mut actor, kind, options, seeds, true, rng)
    }
}

/// Fraction of positive logits.
fn positive_fraction(logits: &Tensor) -> Result<f64> {
    let v = logits.to_vec1::<f32>()?;
    Ok(v.iter().filter(|&&l| l > 0.0).count() as f64 / v.len().max(1) as f64)
}

/// Whole episodes per PPO minibatch: `minibatch_size` steps, at least one episode.
fn episodes_per_minibatch(config: &PpoConfig, horizon: usize, episodes: usize) -> usize {
    (config.minibatch_size / horizon.max(1)).clamp(1, episodes.max(1))
}

/// One PPO update of the recurrent `generator` on its `episodes` (all of one length T)
/// with per-step `rewards` (episode-major, `B·T`): values bootstrapped at the truncation,
/// GAE, then [`crate::algorithms::ppo::update`] on minibatches of whole episodes.
#[allow(clippy::too_many_arguments)] // the PPO state lives with the caller
pub fn ppo_iteration(
    generator: &RecurrentActorCritic,
    opts: &mut PpoOptimizers,
    config: &PpoConfig,
    episodes: &[&Episode],
    rewards: &[f32],
    return_norm: &mut RunningNorm,
    rng: &mut ChaCha8Rng,
    stats: &mut IterationStats,
) -> Result<()> {
    let b = episodes.len();
    let t = episodes.first().map_or(0, |e| e.actions.len());
    if b == 0 || t == 0 || rewards.len() != b * t {
        return Err(AgentError::Config(
            "PPO needs non-empty episodes and one reward per step".into(),
        ));
    }
    // Inputs of the T + 1 steps: the policy reads the first T, the critic bootstraps at T.
    let with_last = generator.policy.sequence_inputs_with_last(episodes)?;
    let inputs = with_last.narrow(1, 0, t)?.contiguous()?;
    let actions: Vec<&OwnedAction> = episodes.iter().flat_map(|e| e.actions.iter()).collect();
    let old_logp = generator
        .policy
        .action_head
        .log_prob(&generator.policy.sequence_outputs(&inputs)?, &actions)?
        .detach();
    let values = generator
        .critic
        .sequence_outputs(&with_last)?
        .flatten_all()?
        .to_vec1::<f32>()?;

    // GAE runs step-major ([T, B]); minibatches are episode-major.
    let (mut r_sm, mut v_sm) = (vec![0.0f32; b * t], vec![0.0f32; b * t]);
    let mut discounted = vec![0.0f64; b];
    for step in 0..t {
        for (i, d) in discounted.iter_mut().enumerate() {
            let r = f64::from(rewards[i * t + step]);
            r_sm[step * b + i] = if config.normalize_reward {
                scale_reward(return_norm, d, config.gamma, r)
            } else {
                r
            } as f32;
            v_sm[step * b + i] = values[i * (t + 1) + step];
        }
    }
    let last: Vec<f32> = (0..b).map(|i| values[i * (t + 1) + t]).collect();
    let (adv_sm, ret_sm) = gae(&r_sm, &v_sm, &last, b, config.gamma, config.gae_lambda);
    let adv_sm = normalized_advantages(&adv_sm);
    let episode_major = |sm: &[f32]| -> Vec<f32> { (0..b * t).map(|k| sm[(k % t) * b + k / t]).collect() };
    let dev = Device::Cpu;
    let adv = Tensor::from_vec(episode_major(&adv_sm), (b, t), &dev)?;
    let ret = Tensor::from_vec(episode_major(&ret_sm), (b, t), &dev)?;
    let old_logp = old_logp.reshape((b, t))?;
    update(
        generator,
        opts,
        config,
        b,
        episodes_per_minibatch(config, t, b),
        |chunk| {
            let idx = Tensor::from_slice(chunk, chunk.len(), &dev)?;
            let rows = |x: &Tensor| -> Result<Tensor> { Ok(x.index_select(&idx, 0)?.flatten_all()?) };
            Ok(Minibatch {
                inputs: EpisodeBatch {
                    inputs: inputs.index_select(&idx, 0)?,
                    actions: chunk
                        .iter()
                        .flat_map(|&i| episodes[i as usize].actions.iter().cloned())
                        .collect(),
                },
                old_logp: rows(&old_logp)?,
                advantages: rows(&adv)?,
                returns: rows(&ret)?,
            })
        },
        rng,
        stats,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algorithms::ppo::GaussianActorCritic;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn softplus_is_stable_and_exact() {
        let x = Tensor::new(&[-100.0f32, -1.0, 0.0, 2.0, 100.0], &Device::Cpu).unwrap();
        let y = softplus(&x).unwrap().to_vec1::<f32>().unwrap();
        let expect = [
            0.0f32,
            (1.0f32 + (-1.0f32).exp()).ln(),
            2f32.ln(),
            (1.0f32 + 2f32.exp()).ln(),
            100.0,
        ];
        for (a, b) in y.iter().zip(expect) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    /// The generator's hand-differentiated policy and value gradients are candle's, bit
    /// for bit (the trait's default path, through `log_prob_and_entropy` and `values`).
    #[test]
    fn generator_gradients_by_hand_are_candles_bit_for_bit() {
        use crate::test_util::{assert_same_gradients, random_episodes};
        let config = RecurrentConfig {
            embed: 8,
            gru: 6,
            head: vec![7],
        };
        let ac = RecurrentActorCritic::new(4, ActionHead::Gaussian(2), config, 5).unwrap();
        let episodes = random_episodes(3, 7, 4, ActionHead::Gaussian(2), &mut ChaCha8Rng::seed_from_u64(3));
        let refs: Vec<&Episode> = episodes.iter().collect();
        let batch = EpisodeBatch {
            inputs: ac.policy.sequence_inputs(&refs).unwrap(),
            actions: episodes.iter().flat_map(|e| e.actions.iter().cloned()).collect(),
        };
        let policy_loss = |lp: &Tensor, ent: &Tensor| Ok((lp.sqr()?.mean_all()? - (ent * 0.01)?)?);
        let value_loss = |v: &Tensor| Ok(v.sqr()?.mean_all()?);
        let (lp, ent) = ac.log_prob_and_entropy(&batch).unwrap();
        let by_candle = policy_loss(&lp, &ent).unwrap().backward().unwrap();
        let by_hand = ac.policy_gradients(&batch, policy_loss).unwrap().grads;
        assert_same_gradients(&ac.policy.params, &by_candle, &by_hand, 13, "the policy");
        let by_candle = value_loss(&ac.values(&batch).unwrap()).unwrap().backward().unwrap();
        let by_hand = ac.value_gradients(&batch, value_loss).unwrap();
        assert_same_gradients(&ac.critic.params, &by_candle, &by_hand, 12, "the critic");
    }

    /// `steps` one-step episodes whose s′ is drawn around `centre` in 3 dimensions.
    fn toy_episodes(centre: f64, count: usize, rng: &mut ChaCha8Rng) -> Vec<Episode> {
        let noise = Normal::new(0.0, 1.0).unwrap();
        (0..count)
            .map(|_| Episode {
                obs: vec![vec![0.0; 3]],
                actions: vec![OwnedAction::Discrete(0)],
                last_obs: (0..3).map(|_| centre + noise.sample(rng)).collect(),
                latent: Vec::new(),
            })
            .collect()
    }

    #[test]
    fn discriminator_separates_expert_from_clearly_different_next_states() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let expert = toy_episodes(2.0, 256, &mut rng);
        let other = toy_episodes(-2.0, 256, &mut rng);
        let disc = Discriminator::new(3, &[16], 1).unwrap();
        let norm = RunningNorm::new(3); // identity
        let rows = |e: &[Episode]| disc.next_obs_rows(&norm, &e.iter().collect::<Vec<_>>()).unwrap();
        let (e, o) = (rows(&expert), rows(&other));
        let mut opt = AdamW::new(
            disc.params.vars(),
            AdamWConfig {
                lr: 1e-2,
                ..Default::default()
            },
        );
        let loss = || Discriminator::loss(&disc.logits(&e).unwrap(), &disc.logits(&o).unwrap()).unwrap();
        let first = loss().to_scalar::<f32>().unwrap();
        for _ in 0..100 {
            opt.step(&loss().backward().unwrap(), None).unwrap();
        }
        let last = loss().to_scalar::<f32>().unwrap();
        assert!(first > 1.0 && last < 0.1, "loss {first} → {last}");
        let acc_e = positive_fraction(&disc.logits(&e).unwrap()).unwrap();
        let acc_o = 1.0 - positive_fraction(&disc.logits(&o).unwrap()).unwrap();
        assert!(acc_e > 0.97 && acc_o > 0.97, "accuracy {acc_e} / {acc_o}");
        // The reward favours expert-like next states.
        let mean = |v: Vec<f32>| v.iter().sum::<f32>() / v.len() as f32;
        let (re, ro) = (mean(disc.rewards(&e).unwrap()), mean(disc.rewards(&o).unwrap()));
        assert!(re > 2.0 && ro < 0.1, "rewards {re} vs {ro}");
    }

    /// The generator is trained by the experts' PPO update ([`crate::algorithms::ppo::update`], the one
    /// [`crate::algorithms::ppo::PpoTrainer`] calls): both policies are [`ActorCritic`]s of it.
    fn trained_by_the_one_ppo_update<M: ActorCritic>() {}

    #[test]
    fn recurrent_generator_learns_the_bandit_from_its_reward_with_the_experts_ppo() {
        trained_by_the_one_ppo_update::<GaussianActorCritic>();
        trained_by_the_one_ppo_update::<RecurrentActorCritic>();
        crate::configure_threads(0);
        // The bandit's reward is s′ itself: the generator must find θ's arm from the
        // transitions and keep pulling it (random: 0.35 per step, always right: 0.75).
        let config = GailConfig {
            ppo: PpoConfig {
                num_envs: 32,
                epochs: 4,
                minibatch_size: 800,
                lr: 3e-3,
                ..GailConfig::default().ppo
            },
            ..GailConfig::default()
        };
        let policy = RecurrentConfig {
            embed: 16,
            gru: 16,
            head: vec![16],
        };
        let gail = GailImitator::new(1, ActionHead::Categorical(5), policy, config.clone(), 3).unwrap();
        let g = &gail.generator;
        let mut opts = PpoOptimizers::new(g.policy.params.vars(), g.critic.params.vars(), config.ppo.lr);
        let mut return_norm = RunningNorm::new(1);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut per_step = Vec::new();
        for it in 0..100u64 {
            let seeds: Vec<u64> = (0..32).map(|i| it * 32 + i).collect();
            let r = gail
                .rollouts(EnvKind::Bandit, &EnvOptions::default(), &seeds, &mut rng)
                .unwrap();
            let episodes: Vec<&Episode> = r.episodes.iter().collect();
            let rewards: Vec<f32> = episodes
                .iter()
                .flat_map(|e| (0..e.actions.len()).map(|t| e.next_obs(t)[0] as f32))
                .collect();
            per_step.push(rewards.iter().sum::<f32>() / rewards.len() as f32);
            let mut stats = IterationStats::default();
            ppo_iteration(
                g,
                &mut opts,
                &config.ppo,
                &episodes,
                &rewards,
                &mut return_norm,
                &mut rng,
                &mut stats,
            )
            .unwrap();
            assert!(stats.approx_kl.is_finite() && stats.value_loss.is_finite());
        }
        let early = per_step[..5].iter().sum::<f32>() / 5.0;
        let late = per_step[90..].iter().sum::<f32>() / 10.0;
        eprintln!("bandit reward per step under recurrent PPO: {early:.3} → {late:.3}");
        assert!(
            early < 0.42 && late > 0.5,
            "reward per step {early} → {late}: {per_step:?}"
        );
    }
}
