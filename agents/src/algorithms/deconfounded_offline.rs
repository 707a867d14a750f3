//! The offline deconfounded imitator (the thesis's Algorithm 5, appendix C.3): deconfounding
//! from the demonstrations alone, with no environment step and no expert query while it
//! trains.
//!
//! 1. An offline sequential VAE on the demonstrations. Its encoder q_off(θ̃ | τ) is a
//!    product of per-transition factors ([`TransitionEncoder`]) read after the whole
//!    demonstration; offline the expert's actions are evidence like any other. Its decoder
//!    is factorised: the one-step model p_ψ(oₜ₊₁ | oₜ, aₜ, θ̃) (the online imitator's
//!    `rolled` decoder) and the policy π_η(aₜ | oₜ, θ̃) (its [`BeliefPolicy`]). The loss per
//!    step is the model's group-weighted squared error (as online) plus π_η's negative
//!    log-likelihood plus β·KL(q_off ‖ N(0, I)) spread over the steps. A latent that
//!    explains the expert and the dynamics together makes π_η a conditional expert and p_ψ
//!    a θ̃-conditional model of the environment.
//! 2. Synthetic trajectories in the learned model: θ̃ from the prior, a start state from the
//!    demonstrations (any step of any one: short trajectories then cover the states the
//!    expert visits without compounding the model's error over a whole episode), actions
//!    from π_η on an independent prior draw θ̃′ (a policy that never sees θ̃, so its actions
//!    carry no evidence about it), next observations drawn from p_ψ with its noise (below).
//!    On them the online encoder q_on(θ̃ₜ | τ:ₜ) is trained with the online imitator's own
//!    ELBO ([`DeconfoundedImitator`]'s: KL to the previous step's posterior), the model held
//!    fixed.
//! 3. It acts as the online imitator does: π_η on q_on's online posterior mean
//!    ([`crate::algorithms::deconfounded::DeconfoundedActor`]). Rounds of steps 1 and 2
//!    alternate, so q_on always reads the current model.
//!
//! Beyond the thesis, as options its `cpu` presets take (measured beside them): after the
//! last round π_η can be refit by behavioural cloning on q_on's belief at each step of the
//! demonstrations (`refit_steps`; q_on reads transitions only, and the demonstrations are
//! the data it has), since π_η was cloned on q_off's sharp beliefs and q_on's are
//! uncertain early on; and the synthetic θ̃ can be drawn from q_off's posterior on a random
//! demonstration rather than from the prior (`synthetic_latent`).
//!
//! The model's noise: a dimension that takes exactly two values in the demonstrations
//! (halfcheetah's sign indicator, the bandit's state) is drawn as its high value with the
//! predicted mean as the probability (the squared error makes the mean that probability);
//! every other dimension is Gaussian around the prediction with the standard deviation of
//! the model's residuals on the demonstrations. The synthetic indicator is then as noisy
//! as the real one, and q_on learns only from evidence that exists.

use crate::acting::episode::Episode;
use crate::acting::head::{push_action, sample_action, ActionHead};
use crate::acting::recurrent::RecurrentConfig;
use crate::acting::transition_encoder::TransitionEncoder;
use crate::algorithms::deconfounded::{Decoder, DeconfoundedConfig, DeconfoundedImitator, EncoderKind, Prepared};
use crate::numerics::fused::concat_columns;
use crate::numerics::normalizer::RunningNorm;
use crate::numerics::optim::{AdamW, AdamWConfig};
use crate::numerics::probe::two_fold_r2;
use crate::presets::Preset;
use crate::records::curve::CurvePoint;
use crate::{AgentError, Result};
use candle_core::{Device, Tensor, D};
use envs::{EnvKind, OwnedAction};
use rand::seq::index::sample;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::time::Instant;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OfflineConfig {
    /// The pieces it shares with the online imitator (latent, q_on, the one-step model,
    /// π_η, lr, β, the ELBO's prediction steps and anchors), and its schedule: `iterations`
    /// rounds, each of `policy_steps` steps of the offline VAE (which clones π_η) on
    /// `batch_episodes` demonstrations, then `episodes_per_iteration` synthetic
    /// trajectories into a replay of the last `replay_episodes`, then `encoder_steps` of
    /// q_on's ELBO on it. The decoder must be `rolled` (a one-step model to generate with);
    /// q_off's factor net has q_on's sizes.
    pub pieces: DeconfoundedConfig,
    /// Steps of each synthetic trajectory, from a state of a demonstration (0: a whole
    /// demonstration's length, from its first state).
    pub synthetic_horizon: usize,
    /// Where each synthetic trajectory's θ̃ comes from.
    #[serde(default)]
    pub synthetic_latent: SyntheticLatent,
    /// Behavioural-cloning steps after the last round that fit π_η on q_on's belief at each
    /// step of the demonstrations (as the online imitator clones its policy), starting from
    /// the VAE's π_η; 0: act with the VAE's π_η as it is (the thesis's).
    #[serde(default)]
    pub refit_steps: usize,
}

/// The θ̃ of a synthetic trajectory.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SyntheticLatent {
    /// A draw of the prior N(0, I) (the thesis's).
    #[default]
    Prior,
    /// A draw of q_off's posterior on a random demonstration: the aggregate posterior,
    /// which the prior only approximates when the posteriors are sharp (a discrete θ).
    Demonstrations,
}

impl Default for OfflineConfig {
    /// The `paper` preset on HalfCheetah (what a budget saved before this learner existed reads).
    fn default() -> Self {
        OfflineConfig::preset(EnvKind::HalfCheetahSpeed, Preset::Paper)
    }
}

impl OfflineConfig {
    /// The offline imitator's budget on `kind` under `preset`: the online imitator's pieces,
    /// with a one-step decoder and its own schedule.
    pub fn preset(kind: EnvKind, preset: Preset) -> OfflineConfig {
        let online = DeconfoundedConfig::preset(kind, preset);
        let bandit = kind == EnvKind::Bandit;
        let pieces = DeconfoundedConfig {
            decoder: Decoder::Rolled,
            // The synthetic trajectories are short pieces of an episode: a product of
            // per-transition factors reads any length the same way, a recurrent state only
            // the lengths it was trained on. The bandit's are whole episodes.
            encoder_kind: if bandit {
                online.encoder_kind
            } else {
                EncoderKind::Transitions
            },
            ..online
        };
        let thesis = OfflineConfig {
            pieces: pieces.clone(),
            synthetic_horizon: 0,
            synthetic_latent: SyntheticLatent::Prior,
            refit_steps: 0,
        };
        match (kind, preset.on(kind)) {
            // The thesis's algorithm at the online imitator's sizes and schedule.
            (_, Preset::Paper) => thesis,
            (EnvKind::Bandit, Preset::Cpu) => OfflineConfig {
                pieces: DeconfoundedConfig {
                    // 40 rounds left 0.11 to the interventional policy, 80 rounds 0.04
                    // (seed 0, with the refit below).
                    iterations: 80,
                    policy_steps: 50,
                    encoder_steps: 100,
                    episodes_per_iteration: 64,
                    ..pieces
                },
                synthetic_horizon: 0,
                // From the prior the imitator sat on the conditional plateau (best-arm
                // rate 0.33 against the interventional 0.54, seed 0, 40 rounds, no refit);
                // from the aggregate posterior 0.45. Five arms make five sharp clusters of
                // θ̃, and most prior draws land between them, where the model was never fit.
                synthetic_latent: SyntheticLatent::Demonstrations,
                refit_steps: 2000,
            },
            (EnvKind::Bandit, _) | (_, Preset::Smoke) => OfflineConfig {
                refit_steps: 5,
                ..thesis
            },
            (_, Preset::Cpu) => OfflineConfig {
                pieces: DeconfoundedConfig {
                    // Twice as many VAE steps (30 rounds of 150) did not help on ant-goal
                    // (seed 0: 0.52 → 0.44 without a refit): the policy was not what was short.
                    iterations: 20,
                    policy_steps: 100,
                    encoder_steps: 50,
                    episodes_per_iteration: 32,
                    replay_episodes: 320,
                    prediction_steps: 5,
                    anchors: 25,
                    ..pieces
                },
                synthetic_horizon: 50,
                synthetic_latent: SyntheticLatent::Prior,
                // Acting with the VAE's π_η on q_on's belief scored 0.52 on ant-goal and
                // 0.84 on halfcheetah-speed (seed 0) though the belief held 0.96 of the
                // goal by the end: π_η was cloned on sharp beliefs only. Refit on q_on's
                // belief: 0.75 (4000 steps) and 0.73 (8000) on ant-goal, 0.93 (8000) on
                // halfcheetah-speed.
                refit_steps: 8000,
            },
            (_, Preset::Regress) => OfflineConfig {
                pieces: DeconfoundedConfig {
                    iterations: 10,
                    ..OfflineConfig::preset(kind, Preset::Cpu).pieces
                },
                refit_steps: 4000,
                ..OfflineConfig::preset(kind, Preset::Cpu)
            },
        }
    }

    /// Why this configuration cannot train, if it cannot.
    pub fn check(&self) -> std::result::Result<(), String> {
        if self.pieces.decoder != Decoder::Rolled {
            return Err("the offline imitator generates with a one-step model: its decoder must be `rolled`".into());
        }
        Ok(())
    }
}

/// How the model draws a next observation around its prediction (normalised units).
#[derive(Debug, Clone, PartialEq)]
enum Noise {
    /// Gaussian with this standard deviation.
    Gaussian(f32),
    /// One of two values, the high one with the predicted mean's probability.
    TwoValued { low: f32, high: f32 },
}

pub struct OfflineImitator {
    pub config: OfflineConfig,
    /// q_on (its encoder), p_ψ (its decoder) and π_η (its policy): what acts.
    pub imitator: DeconfoundedImitator,
    /// q_off(θ̃ | τ), read after the whole demonstration.
    pub offline_encoder: TransitionEncoder,
}

impl OfflineImitator {
    /// `groups`: the sizes of the observation's groups, in order.
    pub fn new(obs_dim: usize, head: ActionHead, groups: &[usize], config: OfflineConfig, seed: u64) -> Result<Self> {
        config.check().map_err(AgentError::Config)?;
        let imitator = DeconfoundedImitator::new(obs_dim, head, groups, config.pieces.clone(), seed)?;
        let RecurrentConfig {
            embed, head: widths, ..
        } = &config.pieces.encoder;
        let mut hidden = vec![*embed];
        hidden.extend_from_slice(widths);
        let offline_encoder =
            TransitionEncoder::new(obs_dim, head, config.pieces.latent, &hidden, seed.wrapping_add(3))?;
        Ok(OfflineImitator {
            config,
            imitator,
            offline_encoder,
        })
    }

    pub fn obs_norm(&self) -> &RunningNorm {
        self.imitator.encoder.obs_norm()
    }

    pub fn set_obs_norm(&mut self, norm: RunningNorm) {
        self.offline_encoder.obs_norm = norm.clone();
        self.imitator.encoder.set_obs_norm(norm);
    }

    /// q_off's posterior (mean, log σ) after each whole demonstration, `[B, latent]` each.
    fn offline_posteriors(&self, demos: &[&Episode]) -> Result<(Tensor, Tensor)> {
        self.last_posteriors(&self.offline_encoder.sequence_outputs(demos, true)?, demos)
    }

    /// The posteriors after each whole demonstration from q_off's outputs `out` at every
    /// step of `demos` (the step after the last action included).
    fn last_posteriors(&self, out: &Tensor, demos: &[&Episode]) -> Result<(Tensor, Tensor)> {
        let b = demos.len();
        let steps = demos[0].obs.len() + 1;
        let last: Vec<u32> = (0..b).map(|i| (i * steps + steps - 1) as u32).collect();
        let out = out.index_select(&Tensor::from_vec(last, b, &Device::Cpu)?, 0)?;
        self.imitator.split(&out)
    }

    /// q_off's sample of θ̃ per demonstration, `[B, latent]`, and KL(q_off ‖ N(0, I)) summed
    /// over the latent, `[B]`.
    fn offline_latents(&self, demos: &[&Episode], rng: &mut ChaCha8Rng) -> Result<(Tensor, Tensor)> {
        self.latents_of(self.offline_posteriors(demos)?, rng)
    }

    /// [`Self::offline_latents`] from the posteriors (mean, log σ), `[B, latent]` each.
    fn latents_of(&self, (mu, log_sigma): (Tensor, Tensor), rng: &mut ChaCha8Rng) -> Result<(Tensor, Tensor)> {
        let (b, l) = (mu.dim(0)?, self.config.pieces.latent);
        let eps: Vec<f32> = (0..b * l).map(|_| StandardNormal.sample(rng)).collect();
        let z = (&mu + (log_sigma.exp()? * Tensor::from_vec(eps, (b, l), &Device::Cpu)?)?)?;
        let kl = ((((mu.sqr()? + (&log_sigma * 2.0)?.exp()?)? - (&log_sigma * 2.0)?)? - 1.0)? * 0.5)?;
        Ok((z, kl.sum(D::Minus1)?))
    }

    /// The offline VAE's loss per step on a batch of demonstrations from q_off's outputs
    /// `out` on them: (the model's reconstruction, π_η's negative log-likelihood, the KL
    /// per step).
    fn vae_loss(
        &self,
        out: &Tensor,
        demos: &[&Episode],
        prepared: &[&Prepared],
        rng: &mut ChaCha8Rng,
    ) -> Result<[Tensor; 3]> {
        let im = &self.imitator;
        let (b, t, o) = (demos.len(), demos[0].actions.len(), im.obs_dim());
        let (z, kl) = self.latents_of(self.last_posteriors(out, demos)?, rng)?;
        // The model on `anchors` steps of each demonstration, one step ahead.
        let (inputs, target, weights, anchors) = im.prediction_rows(prepared, im.config.anchors, 1, rng)?;
        let rows = anchors.len();
        let of_episode: Vec<u32> = anchors.iter().map(|&a| a / t as u32).collect();
        let z_rows = z.index_select(&Tensor::from_vec(of_episode, rows, &Device::Cpu)?, 0)?;
        let pred = im.decoder.forward(&concat_columns(&inputs, &z_rows)?)?;
        let sq = crate::numerics::fused::weighted_squared_error(&pred, &target, &weights)?;
        let recon = (sq / (2.0 * im.config.recon_std.powi(2) * rows as f64))?;
        // π_η on every step, reading the same θ̃.
        let obs: Vec<f32> = prepared.iter().flat_map(|p| p.obs[..t * o].iter().copied()).collect();
        let obs = Tensor::from_vec(obs, (b * t, o), &Device::Cpu)?;
        let step_episode: Vec<u32> = (0..b * t).map(|r| (r / t) as u32).collect();
        let z_steps = z.index_select(&Tensor::from_vec(step_episode, b * t, &Device::Cpu)?, 0)?;
        let out = im.policy.forward_tensor(&concat_columns(&obs, &z_steps)?)?;
        let actions: Vec<&OwnedAction> = demos.iter().flat_map(|e| e.actions.iter()).collect();
        let nll = im.policy.head.nll(&out, &actions)?;
        Ok([recon, nll, (kl.mean_all()? / t as f64)?])
    }

    /// How the model draws each observation dimension: two-valued where the
    /// demonstrations take exactly two values, else Gaussian with the standard deviation
    /// of its residuals on `demos` (θ̃ at q_off's mean).
    fn fit_noise(&self, demos: &[Episode]) -> Result<Vec<Noise>> {
        let im = &self.imitator;
        let o = im.obs_dim();
        let norm = self.obs_norm();
        let mut values: Vec<Vec<f64>> = vec![Vec::new(); o];
        for row in demos
            .iter()
            .flat_map(|e| e.obs.iter().chain(std::iter::once(&e.last_obs)))
        {
            for (seen, &x) in values.iter_mut().zip(row) {
                if seen.len() <= 2 && !seen.contains(&x) {
                    seen.push(x);
                }
            }
        }
        let normalised = |i: usize, x: f64| {
            let mut out = Vec::with_capacity(o);
            let mut row = norm.mean.clone();
            row[i] = x;
            norm.normalize_into(&row, &mut out);
            out[i]
        };
        let (mut sq, mut n) = (vec![0.0f64; o], 0usize);
        let subset: Vec<&Episode> = demos.iter().take(64).collect();
        for chunk in subset.chunks(self.config.pieces.batch_episodes.max(1)) {
            let prepared: Vec<Prepared> = chunk.iter().map(|e| im.prepare(e)).collect::<Result<_>>()?;
            let refs: Vec<&Prepared> = prepared.iter().collect();
            let mu = self.offline_posteriors(chunk)?.0.contiguous()?;
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            let (inputs, target, _, anchors) = im.prediction_rows(&refs, 0, 1, &mut rng)?;
            let t = chunk[0].actions.len() as u32;
            let rows = anchors.len();
            let of_episode: Vec<u32> = anchors.iter().map(|&a| a / t).collect();
            let z_rows = mu.index_select(&Tensor::from_vec(of_episode, rows, &Device::Cpu)?, 0)?;
            let pred: Vec<Vec<f32>> = im.decoder.forward(&concat_columns(&inputs, &z_rows)?)?.to_vec2()?;
            let target: Vec<Vec<f32>> = target.to_vec2()?;
            for (p, y) in pred.iter().zip(&target) {
                for (s, (a, b)) in sq.iter_mut().zip(p.iter().zip(y)) {
                    *s += f64::from(a - b).powi(2);
                }
            }
            n += rows;
        }
        Ok((0..o)
            .map(|i| match values[i].as_slice() {
                [a, b] => {
                    let (a, b) = (normalised(i, *a), normalised(i, *b));
                    Noise::TwoValued {
                        low: a.min(b),
                        high: a.max(b),
                    }
                }
                _ => Noise::Gaussian((sq[i] / n.max(1) as f64).sqrt() as f32),
            })
            .collect())
    }

    /// `count` synthetic trajectories in the learned model (see the module's step 2), with
    /// θ̃ as each episode's latent.
    fn synthetic(
        &self,
        demos: &[Episode],
        noise: &[Noise],
        count: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<Episode>> {
        let im = &self.imitator;
        let (o, l, head) = (im.obs_dim(), self.config.pieces.latent, im.head());
        let norm = self.obs_norm();
        let draw = |rng: &mut ChaCha8Rng| -> Vec<f32> { (0..l).map(|_| StandardNormal.sample(rng)).collect() };
        let demo_len = demos[0].actions.len();
        let horizon = match self.config.synthetic_horizon {
            0 => demo_len,
            h => h.min(demo_len),
        };
        let mut theta = Vec::with_capacity(count);
        let mut acting = Vec::with_capacity(count);
        let mut obs: Vec<Vec<f32>> = Vec::with_capacity(count);
        for _ in 0..count {
            let e = &demos[rng.random_range(0..demos.len())];
            let start = if horizon == demo_len {
                0
            } else {
                rng.random_range(0..=demo_len - horizon)
            };
            let mut row = Vec::with_capacity(o);
            norm.normalize_into(&e.obs[start], &mut row);
            obs.push(row);
            theta.push(draw(rng));
            acting.push(draw(rng));
        }
        if self.config.synthetic_latent == SyntheticLatent::Demonstrations {
            // Two independent draws of the aggregate posterior: θ̃ and the acting θ̃′.
            for latents in [&mut theta, &mut acting] {
                let picked: Vec<&Episode> = (0..count).map(|_| &demos[rng.random_range(0..demos.len())]).collect();
                let mut drawn = Vec::with_capacity(count);
                for chunk in picked.chunks(self.config.pieces.batch_episodes.max(1)) {
                    drawn.extend(self.offline_latents(chunk, rng)?.0.to_vec2::<f32>()?);
                }
                *latents = drawn;
            }
        }
        let std = im.action_std()?;
        let mut episodes: Vec<Episode> = theta
            .iter()
            .map(|th| Episode {
                obs: Vec::with_capacity(horizon),
                actions: Vec::with_capacity(horizon),
                last_obs: Vec::new(),
                latent: th.iter().map(|&v| f64::from(v)).collect(),
            })
            .collect();
        let raw = |row: &[f32]| -> Vec<f64> {
            row.iter()
                .zip(norm.mean.iter().zip(&norm.var))
                .map(|(&z, (m, v))| f64::from(z) * (v + 1e-8).sqrt() + m)
                .collect()
        };
        for _ in 0..horizon {
            let mut x = Vec::with_capacity(count * (o + l));
            for (row, th) in obs.iter().zip(&acting) {
                x.extend_from_slice(row);
                x.extend_from_slice(th);
            }
            let dists = im.policy.distributions(x)?;
            let actions: Vec<OwnedAction> = dists
                .iter()
                .map(|d| sample_action(head, d, std.as_deref(), rng))
                .collect::<Result<_>>()?;
            let mut x = Vec::with_capacity(count * (o + head.outputs() + l));
            for ((row, a), th) in obs.iter().zip(&actions).zip(&theta) {
                x.extend_from_slice(row);
                push_action(head, Some(a), &mut x)?;
                x.extend_from_slice(th);
            }
            let rows = obs.len();
            let means: Vec<Vec<f32>> = im
                .decoder
                .forward(&Tensor::from_vec(x, (rows, o + head.outputs() + l), &Device::Cpu)?)?
                .to_vec2()?;
            for (i, (mean, a)) in means.iter().zip(actions).enumerate() {
                episodes[i].obs.push(raw(&obs[i]));
                episodes[i].actions.push(a);
                obs[i] = mean
                    .iter()
                    .zip(noise)
                    .map(|(&m, noise)| {
                        let v = match *noise {
                            Noise::Gaussian(s) => {
                                m + s * {
                                    let e: f32 = StandardNormal.sample(rng);
                                    e
                                }
                            }
                            Noise::TwoValued { low, high } => {
                                let p = ((m - low) / (high - low)).clamp(0.0, 1.0);
                                if rng.random::<f32>() < p {
                                    high
                                } else {
                                    low
                                }
                            }
                        };
                        v.clamp(-norm.clip as f32, norm.clip as f32)
                    })
                    .collect();
            }
        }
        for (e, row) in episodes.iter_mut().zip(&obs) {
            e.last_obs = raw(row);
        }
        Ok(episodes)
    }

    /// Trains for `iterations` rounds from `demos` alone (it has no environment to act in);
    /// returns one curve row per round, each also handed to `on_point`.
    pub fn train(
        &self,
        demos: &[Episode],
        seed: u64,
        on_point: &mut dyn FnMut(&CurvePoint),
    ) -> Result<Vec<CurvePoint>> {
        let c = &self.config.pieces;
        if demos.is_empty() || c.batch_episodes == 0 || c.episodes_per_iteration == 0 {
            return Err(AgentError::Config(
                "the offline imitator needs demonstrations and positive batches".into(),
            ));
        }
        let im = &self.imitator;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let adam = AdamWConfig {
            lr: c.lr,
            ..Default::default()
        };
        // Step 1 trains q_off, p_ψ and π_η; step 2 q_on alone, the model fixed.
        let mut vae_vars = self.offline_encoder.params.vars();
        vae_vars.extend(im.model_params.vars());
        vae_vars.extend(im.policy.params.vars());
        let mut vae_opt = AdamW::new(vae_vars, adam);
        let mut online_opt = AdamW::new(im.encoder.params().vars(), adam);
        let prepared: Vec<Prepared> = demos.iter().map(|e| im.prepare(e)).collect::<Result<_>>()?;
        let mut replay: Vec<(Episode, Prepared)> = Vec::new();
        let mut curve = Vec::with_capacity(c.iterations);
        for iteration in 0..c.iterations {
            let clock = Instant::now();
            let mut sums = [0.0f64; 3];
            for _ in 0..c.policy_steps {
                let idx = sample(&mut rng, demos.len(), c.batch_episodes.min(demos.len()));
                let batch: Vec<&Episode> = idx.iter().map(|i| &demos[i]).collect();
                let prep: Vec<&Prepared> = idx.iter().map(|i| &prepared[i]).collect();
                let mut terms = None;
                let (_, grads) = self.offline_encoder.differentiate(&batch, true, |out| {
                    let [recon, nll, kl] = self.vae_loss(out, &batch, &prep, &mut rng)?;
                    let loss = ((&recon + &nll)? + (&kl * c.beta)?)?;
                    terms = Some([recon, nll, kl]);
                    Ok(loss)
                })?;
                let [recon, nll, kl] = terms.ok_or_else(|| AgentError::Config("no VAE loss".into()))?;
                vae_opt.step(&grads, Some(1.0))?;
                for (s, v) in sums.iter_mut().zip([&recon, &nll, &kl]) {
                    *s += f64::from(v.to_scalar::<f32>()?);
                }
            }
            let vae_s = clock.elapsed().as_secs_f64();
            let noise = self.fit_noise(demos)?;
            let fresh = self.synthetic(demos, &noise, c.episodes_per_iteration, &mut rng)?;
            for e in fresh {
                let p = im.prepare(&e)?;
                replay.push((e, p));
            }
            let excess = replay
                .len()
                .saturating_sub(c.replay_episodes.max(c.episodes_per_iteration));
            replay.drain(..excess);
            let synthetic_s = clock.elapsed().as_secs_f64() - vae_s;
            let (recon_sum, kl_sum) = im.elbo_steps(&mut online_opt, &replay, &mut rng)?;
            let encoder_s = clock.elapsed().as_secs_f64() - vae_s - synthetic_s;
            let per = |s: f64, n: usize| s / n.max(1) as f64;
            let point = CurvePoint::new(iteration, (iteration + 1) * (c.policy_steps + c.encoder_steps))
                .with("vae_recon", per(sums[0], c.policy_steps))
                .with("policy_nll", per(sums[1], c.policy_steps))
                .with("vae_kl", per(sums[2], c.policy_steps))
                .with("recon", per(recon_sum, c.encoder_steps))
                .with("kl", per(kl_sum, c.encoder_steps))
                .with("synthetic_belief_r2", self.synthetic_belief_r2(&replay)?)
                .with("vae_s", vae_s)
                .with("synthetic_s", synthetic_s)
                .with("encoder_s", encoder_s);
            on_point(&point);
            curve.push(point);
        }
        if self.config.refit_steps > 0 {
            // π_η was cloned on q_off's sharp beliefs; here on the beliefs it will act on.
            let clock = Instant::now();
            let rows = im.policy_rows(demos)?;
            let mut opt = AdamW::new(im.policy.params.vars(), adam);
            let nll = im.policy.clone_steps(
                &mut opt,
                &rows,
                demos,
                c.batch_episodes,
                self.config.refit_steps,
                &mut rng,
            )?;
            let steps = c.iterations * (c.policy_steps + c.encoder_steps) + self.config.refit_steps;
            let point = CurvePoint::new(c.iterations, steps)
                .with("policy_nll", nll / self.config.refit_steps as f64)
                .with("refit_s", clock.elapsed().as_secs_f64());
            on_point(&point);
            curve.push(point);
        }
        Ok(curve)
    }

    /// How much of θ̃ q_on's belief after a whole synthetic trajectory holds: the
    /// out-of-sample R² of a linear probe, on the newest trajectories of the replay.
    fn synthetic_belief_r2(&self, replay: &[(Episode, Prepared)]) -> Result<f64> {
        let newest: Vec<&Episode> = replay.iter().rev().take(64).map(|r| &r.0).collect();
        let l = self.config.pieces.latent;
        let steps = newest[0].obs.len() + 1;
        let mut x = Vec::with_capacity(newest.len());
        for chunk in newest.chunks(self.config.pieces.batch_episodes.max(1)) {
            let rows: Vec<Vec<f32>> = self.imitator.encoder.outputs_of(chunk, true)?.to_vec2()?;
            for i in 0..chunk.len() {
                x.push(rows[i * steps + steps - 1][..l].iter().map(|&v| f64::from(v)).collect());
            }
        }
        let y: Vec<Vec<f64>> = newest.iter().map(|e| e.latent.clone()).collect();
        Ok(two_fold_r2(&x, &y))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::acting::policy::{demonstrations, ExpertPolicy};
    use envs::{EnvOptions, Observation};

    /// Pushes every actuator a little.
    struct Walker;

    impl ExpertPolicy for Walker {
        fn act(&self, obs: &[Observation], _rng: &mut ChaCha8Rng) -> Result<Vec<OwnedAction>> {
            Ok(obs.iter().map(|_| OwnedAction::Continuous(vec![0.3; 6])).collect())
        }
    }

    /// The offline VAE's gradients with q_off differentiated by hand are candle's, bit for
    /// bit, in every network the loss reads (q_off, the model and π_η).
    #[test]
    fn vae_gradients_by_hand_are_candles_bit_for_bit() {
        use crate::test_util::{assert_same_gradients, random_episodes};
        let kind = EnvKind::HalfCheetahSpeed;
        let im = OfflineImitator::new(
            4,
            ActionHead::Gaussian(2),
            &[3, 1],
            OfflineConfig::preset(kind, Preset::Smoke),
            2,
        )
        .unwrap();
        let demos = random_episodes(3, 10, 4, ActionHead::Gaussian(2), &mut ChaCha8Rng::seed_from_u64(4));
        let prepared: Vec<Prepared> = demos.iter().map(|e| im.imitator.prepare(e).unwrap()).collect();
        let (batch, prep): (Vec<&Episode>, Vec<&Prepared>) = (demos.iter().collect(), prepared.iter().collect());
        let loss_of = |out: &Tensor| {
            let [recon, nll, kl] = im.vae_loss(out, &batch, &prep, &mut ChaCha8Rng::seed_from_u64(8))?;
            Ok(((&recon + &nll)? + (&kl * im.config.pieces.beta)?)?)
        };
        let by_candle = loss_of(&im.offline_encoder.sequence_outputs(&batch, true).unwrap())
            .unwrap()
            .backward()
            .unwrap();
        let (_, by_hand) = im.offline_encoder.differentiate(&batch, true, loss_of).unwrap();
        for params in [
            &im.offline_encoder.params,
            &im.imitator.model_params,
            &im.imitator.policy.params,
        ] {
            assert_same_gradients(params, &by_candle, &by_hand, params.vars().len(), "the VAE");
        }
    }

    #[test]
    fn synthetic_trajectories_draw_a_two_valued_indicator_from_its_two_values() {
        let kind = EnvKind::HalfCheetahSpeed;
        let options = EnvOptions {
            horizon: Some(40),
            ..Default::default()
        };
        let demos = demonstrations(&Walker, kind, &options, &[1, 2, 3, 4], 5).unwrap();
        let o = demos[0].obs[0].len();
        let config = OfflineConfig {
            synthetic_horizon: 12,
            ..OfflineConfig::preset(kind, Preset::Smoke)
        };
        let mut imitator = OfflineImitator::new(o, ActionHead::Gaussian(6), &[o - 1, 1], config, 0).unwrap();
        let mut norm = RunningNorm::new(o);
        norm.update(&demos.iter().flat_map(|e| e.obs.iter().cloned()).collect::<Vec<_>>());
        norm.frozen = true;
        imitator.set_obs_norm(norm);
        imitator.train(&demos, 0, &mut |_| {}).unwrap();
        let noise = imitator.fit_noise(&demos).unwrap();
        assert!(
            matches!(noise[o - 1], Noise::TwoValued { .. }),
            "the sign indicator: {:?}",
            noise[o - 1]
        );
        assert!(noise[..o - 1]
            .iter()
            .all(|n| matches!(n, Noise::Gaussian(s) if s.is_finite() && *s >= 0.0)));
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let synthetic = imitator.synthetic(&demos, &noise, 6, &mut rng).unwrap();
        assert_eq!(synthetic.len(), 6);
        for e in &synthetic {
            assert_eq!((e.obs.len(), e.actions.len()), (12, 12));
            assert_eq!(e.latent.len(), imitator.config.pieces.latent, "θ̃ is the latent");
            for row in e.obs.iter().skip(1).chain(std::iter::once(&e.last_obs)) {
                let indicator = row[o - 1];
                assert!(
                    (indicator.abs() - 1.0).abs() < 1e-4,
                    "the indicator is ±1, not {indicator}"
                );
                assert!(row.iter().all(|v| v.is_finite()));
            }
        }
    }
}
