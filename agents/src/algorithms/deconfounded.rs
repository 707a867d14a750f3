//! The deconfounded imitator (the thesis's Algorithms 3 and 4, with its choices for the
//! control environments, §7.6.2, as defaults).
//!
//! 1. An encoder q(θ̂ₜ | τ:ₜ) (the recurrent trunk over observation ⊕ previous action,
//!    emitting a diagonal Gaussian) and a dynamics decoder are trained as a sequential VAE
//!    on the imitator's *own* rollouts only: the ELBO's prior at step t is the posterior at
//!    t − 1 (N(0, I) at t = 0), and its likelihood is that of the k observations after
//!    step t given θ̂ₜ. On its own rollouts the imitator's actions carry no information
//!    about θ, so the encoder can only learn to read θ from the transitions — never from
//!    the expert's actions, which is the confounding.
//! 2. The policy π(a | sₜ, θ̂) is cloned from the expert's demonstrations, with θ̂ the
//!    encoder's posterior mean on the demonstration (no gradient into the encoder): at the
//!    current step (default) or after the whole episode (Alg. 3's hindsight latent).
//! 3. It acts on the online posterior mean (default) or on a sample of it (Alg. 4); its
//!    rollouts feed the next round of step 1.
//!
//! The reconstruction error is averaged within each observation group (for the Ant: body,
//! contacts, indicator) before the groups are summed, so that the few dimensions that
//! carry θ weigh as much as the many that do not.

use crate::acting::belief_policy::BeliefPolicy;
use crate::acting::episode::Episode;
use crate::acting::head::{push_action, sample_action, ActionHead};
use crate::acting::policy::act_lockstep;
use crate::acting::recurrent::{RecurrentActor, RecurrentConfig, RecurrentPolicy};
use crate::acting::transition_encoder::{TransitionActor, TransitionEncoder};
use crate::numerics::fused::concat_columns;
use crate::numerics::nn::{Mlp, Params};
use crate::numerics::normalizer::RunningNorm;
use crate::numerics::optim::{AdamW, AdamWConfig};
use crate::presets::Preset;
use crate::records::curve::CurvePoint;
use crate::seeds::imitation::{own_actions, own_episode};
use crate::{AgentError, Result};
use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor, D};
use envs::{EnvKind, EnvOptions, OwnedAction};
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Which belief the policy is cloned on.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyLatent {
    /// The posterior mean at the current step, as when acting (the thesis's choice, §7.6.2).
    #[default]
    Step,
    /// The posterior mean after the whole demonstration (Algorithm 3's θ̂ʜ).
    Hindsight,
}

/// What the policy acts on.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActOn {
    /// The online posterior mean.
    #[default]
    Mean,
    /// A sample of the online posterior at every step (Algorithm 4).
    Sample,
}

/// How the decoder predicts the k observations after step t from θ̂ₜ.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Decoder {
    /// One MLP maps (oₜ, aₜ…aₜ₊ₖ₋₁, θ̂ₜ) to all of oₜ₊₁…oₜ₊ₖ.
    #[default]
    MultiStep,
    /// The paper's: a one-step model p(oᵤ₊₁ | oᵤ, aᵤ, θ̂ₜ) applied on the true oᵤ for
    /// u = t … t + k − 1.
    Rolled,
}

/// What infers θ from the history.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EncoderKind {
    /// The recurrent trunk over observation ⊕ previous action (the thesis's).
    #[default]
    Recurrent,
    /// A product of per-transition Gaussian factors ([`TransitionEncoder`]): the form the
    /// posterior of a static θ has in a Markov environment.
    Transitions,
}

macro_rules! cli_names {
    ($t:ty, $($v:ident = $n:literal),+) => {
        impl $t {
            pub fn name(self) -> &'static str {
                match self { $(Self::$v => $n),+ }
            }
        }
        impl std::str::FromStr for $t {
            type Err = String;
            fn from_str(s: &str) -> std::result::Result<Self, String> {
                match s {
                    $($n => Ok(Self::$v),)+
                    _ => Err(format!("unknown value `{s}`; choose one of {}", [$($n),+].join(", "))),
                }
            }
        }
    };
}
cli_names!(PolicyLatent, Step = "step", Hindsight = "hindsight");
cli_names!(ActOn, Mean = "mean", Sample = "sample");
cli_names!(Decoder, MultiStep = "multi-step", Rolled = "rolled");
cli_names!(EncoderKind, Recurrent = "recurrent", Transitions = "transitions");

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeconfoundedConfig {
    pub latent: usize,
    /// The encoder's sizes: the recurrent trunk's, or for the transition encoder a factor
    /// MLP with hidden widths [embed, head…].
    pub encoder: RecurrentConfig,
    #[serde(default, skip_serializing_if = "is_default")]
    pub encoder_kind: EncoderKind,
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
    /// Steps per episode, drawn afresh at every ELBO step, whose k-step reconstruction
    /// enters the loss (0: every step). An unbiased estimate of the full reconstruction
    /// term at a fraction of the decoder's cost; the encoder still reads every step.
    #[serde(default)]
    pub anchors: usize,
    #[serde(default)]
    pub decoder: Decoder,
    #[serde(default)]
    pub policy_latent: PolicyLatent,
    #[serde(default)]
    pub act_on: ActOn,
}

fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

impl DeconfoundedConfig {
    /// The deconfounded imitator's budget on `kind` under `preset`.
    pub fn preset(kind: EnvKind, preset: Preset) -> DeconfoundedConfig {
        let halfcheetah = kind == EnvKind::HalfCheetahSpeed;
        let small = |width: usize| RecurrentConfig {
            embed: width,
            gru: width,
            head: vec![width],
        };
        match (kind, preset.on(kind)) {
            // The paper's: sizes as its imitators, latent 64 (HalfCheetah) / 8, 300 rounds of
            // 100 steps on 16 episodes, lr 3·10⁻⁴, β 1, k = 10 (HalfCheetah) / 50 (Ant).
            (_, Preset::Paper) => {
                let horizon = match kind {
                    EnvKind::HalfCheetahSpeed => 1000,
                    EnvKind::AntGoal => 200,
                    EnvKind::Bandit => 100,
                };
                DeconfoundedConfig {
                    latent: if halfcheetah { 64 } else { 8 },
                    encoder: RecurrentConfig::preset(kind, preset),
                    decoder_hidden: vec![128, 128],
                    policy_hidden: vec![128, 128],
                    iterations: 300,
                    episodes_per_iteration: 16,
                    // 2·10⁶ transitions.
                    replay_episodes: 2_000_000 / horizon,
                    encoder_steps: 100,
                    policy_steps: 100,
                    batch_episodes: 16,
                    lr: 3e-4,
                    beta: 1.0,
                    recon_std: 1.0,
                    prediction_steps: match kind {
                        EnvKind::HalfCheetahSpeed => 10,
                        EnvKind::AntGoal => 50,
                        EnvKind::Bandit => 1,
                    },
                    anchors: 0,
                    decoder: Decoder::MultiStep,
                    policy_latent: PolicyLatent::Step,
                    act_on: ActOn::Mean,
                    encoder_kind: EncoderKind::Recurrent,
                }
            }
            (EnvKind::Bandit, Preset::Cpu) => DeconfoundedConfig {
                latent: 4,
                encoder: small(32),
                decoder_hidden: vec![32],
                policy_hidden: vec![32],
                // 20 rounds left a 0.11 gap to the interventional policy, 40 rounds 0.06.
                iterations: 80,
                episodes_per_iteration: 32,
                replay_episodes: 1024,
                encoder_steps: 100,
                policy_steps: 100,
                batch_episodes: 32,
                lr: 3e-3,
                beta: 0.02,
                recon_std: 0.5,
                prediction_steps: 1,
                anchors: 0,
                decoder: Decoder::MultiStep,
                policy_latent: PolicyLatent::Step,
                act_on: ActOn::Mean,
                encoder_kind: EncoderKind::Recurrent,
            },
            (EnvKind::Bandit, _) => DeconfoundedConfig {
                latent: 4,
                encoder: small(16),
                decoder_hidden: vec![16],
                policy_hidden: vec![16],
                iterations: 2,
                episodes_per_iteration: 8,
                replay_episodes: 64,
                encoder_steps: 10,
                policy_steps: 10,
                batch_episodes: 16,
                lr: 3e-3,
                beta: 0.02,
                recon_std: 0.5,
                prediction_steps: 1,
                anchors: 0,
                decoder: Decoder::MultiStep,
                policy_latent: PolicyLatent::Step,
                act_on: ActOn::Mean,
                encoder_kind: EncoderKind::Recurrent,
            },
            (_, Preset::Smoke) => DeconfoundedConfig {
                latent: 2,
                encoder: small(16),
                decoder_hidden: vec![16],
                policy_hidden: vec![16],
                iterations: 2,
                episodes_per_iteration: 4,
                replay_episodes: 16,
                encoder_steps: 5,
                policy_steps: 5,
                batch_episodes: 4,
                lr: 3e-3,
                beta: 1.0,
                recon_std: 1.0,
                prediction_steps: 3,
                anchors: 0,
                decoder: Decoder::MultiStep,
                policy_latent: PolicyLatent::Step,
                act_on: ActOn::Mean,
                encoder_kind: EncoderKind::Recurrent,
            },
            (_, Preset::Cpu) => DeconfoundedConfig {
                latent: if halfcheetah { 4 } else { 8 },
                encoder: small(64),
                decoder_hidden: vec![128],
                policy_hidden: vec![64, 64],
                // After 20 rounds the policy loss was still falling (ant-goal normalised 0.52
                // with the first expert, halfcheetah-speed 0.89).
                iterations: 40,
                episodes_per_iteration: 16,
                replay_episodes: 160,
                encoder_steps: 50,
                // 50 steps per round left its loss falling at the end (ant-goal); the
                // policy's steps are cheap next to the encoder's.
                policy_steps: 400,
                batch_episodes: 16,
                lr: 1e-3,
                beta: 1.0,
                recon_std: 1.0,
                prediction_steps: 10,
                // A quarter of the Ant's steps (an eighth of HalfCheetah's) per episode:
                // an ELBO step on ant-goal took 183 ms with every step, 59 ms with 50.
                anchors: 50,
                decoder: Decoder::MultiStep,
                policy_latent: PolicyLatent::Step,
                act_on: ActOn::Mean,
                // ant-goal (seed 0): the GRU's belief held less of the goal than the exact
                // posterior at every step and none at σ = 20 m (0.752 normalised at σ = 5,
                // −0.115 at σ = 20); the transition encoder 0.868 and 0.242. On
                // halfcheetah-speed each step's evidence is a threshold on the speed, which
                // one Gaussian factor fits badly, and the GRU came within 0.02 of
                // exact-belief.
                encoder_kind: if halfcheetah {
                    EncoderKind::Recurrent
                } else {
                    EncoderKind::Transitions
                },
            },
            // The `cpu` networks with the rounds cut to the regression suite's minute.
            (_, Preset::Regress) => DeconfoundedConfig {
                iterations: 20,
                policy_steps: 200,
                anchors: 25,
                ..DeconfoundedConfig::preset(kind, Preset::Cpu)
            },
        }
    }
}

/// The deconfounded imitator's encoder, of either kind; its outputs are (mean ⊕ raw
/// log σ) rows.
pub enum BeliefEncoder {
    Recurrent(RecurrentPolicy),
    Transitions(TransitionEncoder),
}

impl BeliefEncoder {
    pub fn params(&self) -> &Params {
        match self {
            BeliefEncoder::Recurrent(r) => &r.params,
            BeliefEncoder::Transitions(t) => &t.params,
        }
    }

    pub fn obs_norm(&self) -> &RunningNorm {
        match self {
            BeliefEncoder::Recurrent(r) => &r.obs_norm,
            BeliefEncoder::Transitions(t) => &t.obs_norm,
        }
    }

    pub fn set_obs_norm(&mut self, norm: RunningNorm) {
        match self {
            BeliefEncoder::Recurrent(r) => r.obs_norm = norm,
            BeliefEncoder::Transitions(t) => t.obs_norm = norm,
        }
    }

    /// `[B·T, 2·latent]` outputs at every step of each episode (`[B·(T + 1), …]` with the
    /// step after the last action when `with_last`).
    pub(crate) fn outputs_of(&self, episodes: &[&Episode], with_last: bool) -> Result<Tensor> {
        match self {
            BeliefEncoder::Recurrent(r) => r.sequence_outputs(&if with_last {
                r.sequence_inputs_with_last(episodes)?
            } else {
                r.sequence_inputs(episodes)?
            }),
            BeliefEncoder::Transitions(t) => t.sequence_outputs(episodes, with_last),
        }
    }

    /// `loss` of [`BeliefEncoder::outputs_of`] and its gradients, with the encoder's
    /// networks differentiated by hand (candle's values, bit for bit).
    pub(crate) fn differentiate(
        &self,
        episodes: &[&Episode],
        with_last: bool,
        loss: impl FnOnce(&Tensor) -> Result<Tensor>,
    ) -> Result<(Tensor, GradStore)> {
        match self {
            BeliefEncoder::Recurrent(r) => r.differentiate(
                &if with_last {
                    r.sequence_inputs_with_last(episodes)?
                } else {
                    r.sequence_inputs(episodes)?
                },
                loss,
            ),
            BeliefEncoder::Transitions(t) => t.differentiate(episodes, with_last, loss),
        }
    }
}

/// A [`BeliefEncoder`] online.
enum EncoderActor<'a> {
    Recurrent(RecurrentActor<'a>),
    Transitions(TransitionActor<'a>),
}

impl<'a> EncoderActor<'a> {
    fn batched(encoder: &'a BeliefEncoder, batch: usize) -> Result<Self> {
        Ok(match encoder {
            BeliefEncoder::Recurrent(r) => EncoderActor::Recurrent(RecurrentActor::batched(r, batch)?),
            BeliefEncoder::Transitions(t) => EncoderActor::Transitions(TransitionActor::batched(t, batch)),
        })
    }

    fn reset(&mut self) -> Result<()> {
        match self {
            EncoderActor::Recurrent(r) => r.reset(),
            EncoderActor::Transitions(t) => {
                t.reset();
                Ok(())
            }
        }
    }

    fn outputs(&mut self, obs: &[&[f64]]) -> Result<Tensor> {
        match self {
            EncoderActor::Recurrent(r) => r.outputs(obs),
            EncoderActor::Transitions(t) => t.outputs(obs),
        }
    }

    fn taken_all(&mut self, actions: &[OwnedAction]) {
        match self {
            EncoderActor::Recurrent(r) => r.taken_all(actions),
            EncoderActor::Transitions(t) => t.taken_all(actions),
        }
    }
}

pub struct DeconfoundedImitator {
    pub config: DeconfoundedConfig,
    pub encoder: BeliefEncoder,
    pub model_params: Params,
    pub(crate) decoder: Mlp,
    pub policy: BeliefPolicy,
    obs_dim: usize,
    /// Per observation dimension, 1 / (size of its group).
    recon_weights: Vec<f32>,
}

/// An episode in the form the ELBO reads it: normalised observations o₀ … o_T and the
/// actions as network inputs, computed once when it enters the replay.
pub(crate) struct Prepared {
    pub(crate) obs: Vec<f32>,
    pub(crate) actions: Vec<f32>,
    pub(crate) len: usize,
}

impl DeconfoundedImitator {
    /// `groups`: the sizes of the observation's groups, in order (they sum to `obs_dim`).
    pub fn new(
        obs_dim: usize,
        head: ActionHead,
        groups: &[usize],
        config: DeconfoundedConfig,
        seed: u64,
    ) -> Result<Self> {
        let l = config.latent;
        let k = config.prediction_steps;
        if k == 0 || l == 0 {
            return Err(AgentError::Config(
                "the deconfounded imitator needs a latent and at least one prediction step".into(),
            ));
        }
        if groups.iter().sum::<usize>() != obs_dim || groups.contains(&0) {
            return Err(AgentError::Config(format!(
                "observation groups {groups:?} do not partition {obs_dim} dimensions"
            )));
        }
        let recon_weights = groups
            .iter()
            .flat_map(|&g| std::iter::repeat_n(1.0 / g as f32, g))
            .collect();
        let encoder = match config.encoder_kind {
            EncoderKind::Recurrent => BeliefEncoder::Recurrent(RecurrentPolicy::encoder(
                obs_dim,
                head,
                2 * l,
                config.encoder.clone(),
                seed,
            )?),
            EncoderKind::Transitions => {
                let mut hidden = vec![config.encoder.embed];
                hidden.extend_from_slice(&config.encoder.head);
                BeliefEncoder::Transitions(TransitionEncoder::new(obs_dim, head, l, &hidden, seed)?)
            }
        };
        let mut model_params = Params::new(seed.wrapping_add(1));
        let a = head.outputs();
        let (inputs, outputs) = match config.decoder {
            Decoder::MultiStep => (obs_dim + k * a + l, k * obs_dim),
            Decoder::Rolled => (obs_dim + a + l, obs_dim),
        };
        let decoder = Mlp::new(
            &mut model_params,
            "decoder",
            inputs,
            &config.decoder_hidden,
            outputs,
            1.0,
        )?;
        let policy = BeliefPolicy::new(obs_dim, l, &config.policy_hidden, head, seed.wrapping_add(2))?;
        Ok(DeconfoundedImitator {
            config,
            encoder,
            model_params,
            decoder,
            policy,
            obs_dim,
            recon_weights,
        })
    }

    /// (mean, log σ) of the encoder's output rows.
    pub(crate) fn split(&self, out: &Tensor) -> Result<(Tensor, Tensor)> {
        let l = self.config.latent;
        Ok((out.narrow(1, 0, l)?, out.narrow(1, l, l)?.clamp(-5.0, 2.0)?))
    }

    pub(crate) fn prepare(&self, e: &Episode) -> Result<Prepared> {
        let mut obs = Vec::with_capacity((e.obs.len() + 1) * self.obs_dim);
        for o in e.obs.iter().chain(std::iter::once(&e.last_obs)) {
            self.encoder.obs_norm().normalize_into(o, &mut obs);
        }
        let mut actions = Vec::with_capacity(e.actions.len() * self.policy.head.kind.outputs());
        for a in &e.actions {
            push_action(self.policy.head.kind, Some(a), &mut actions)?;
        }
        Ok(Prepared {
            obs,
            actions,
            len: e.actions.len(),
        })
    }

    /// Decoder inputs without θ̂, targets, the weight of each target entry (its group's
    /// 1/size; 0 past the episode's end), and for every input row the encoder row
    /// (b·T + t) whose θ̂ it takes: `per_episode` steps of each episode (0: every step),
    /// each predicting `k` steps ahead.
    pub(crate) fn prediction_rows(
        &self,
        batch: &[&Prepared],
        per_episode: usize,
        k: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<(Tensor, Tensor, Tensor, Vec<u32>)> {
        let (a, o) = (self.policy.head.kind.outputs(), self.obs_dim);
        let (mut inputs, mut targets, mut mask, mut anchors) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let t_len = batch.first().map_or(0, |p| p.len);
        for (b, p) in batch.iter().enumerate() {
            let obs = |t: usize| &p.obs[t * o..(t + 1) * o];
            let act = |t: usize| &p.actions[t * a..(t + 1) * a];
            let times: Vec<usize> = match per_episode {
                n if n == 0 || n >= p.len => (0..p.len).collect(),
                n => {
                    let mut picked = sample(rng, p.len, n).into_vec();
                    picked.sort_unstable();
                    picked
                }
            };
            for t in times {
                let anchor = (b * t_len + t) as u32;
                match self.config.decoder {
                    Decoder::MultiStep => {
                        inputs.extend_from_slice(obs(t));
                        for j in 0..k {
                            if t + j < p.len {
                                inputs.extend_from_slice(act(t + j));
                                targets.extend_from_slice(obs(t + j + 1));
                                mask.extend_from_slice(&self.recon_weights);
                            } else {
                                inputs.extend(std::iter::repeat_n(0.0f32, a));
                                targets.extend(std::iter::repeat_n(0.0f32, o));
                                mask.extend(std::iter::repeat_n(0.0f32, o));
                            }
                        }
                        anchors.push(anchor);
                    }
                    Decoder::Rolled => {
                        for u in t..(t + k).min(p.len) {
                            inputs.extend_from_slice(obs(u));
                            inputs.extend_from_slice(act(u));
                            targets.extend_from_slice(obs(u + 1));
                            mask.extend_from_slice(&self.recon_weights);
                            anchors.push(anchor);
                        }
                    }
                }
            }
        }
        let rows = anchors.len();
        let (width, target_width) = match self.config.decoder {
            Decoder::MultiStep => (o + k * a, k * o),
            Decoder::Rolled => (o + a, o),
        };
        let dev = Device::Cpu;
        Ok((
            Tensor::from_vec(inputs, (rows, width), &dev)?,
            Tensor::from_vec(targets, (rows, target_width), &dev)?,
            Tensor::from_vec(mask, (rows, target_width), &dev)?,
            anchors,
        ))
    }

    /// The negative ELBO on a batch of the imitator's own episodes from the encoder's
    /// outputs `out` on them: (reconstruction per anchor step, KL per step).
    pub(crate) fn elbo(
        &self,
        out: &Tensor,
        episodes: &[&Episode],
        prepared: &[&Prepared],
        rng: &mut ChaCha8Rng,
    ) -> Result<(Tensor, Tensor)> {
        let (b, t, l) = (episodes.len(), episodes[0].actions.len(), self.config.latent);
        let (mu, log_sigma) = self.split(out)?;
        let eps: Vec<f32> = (0..b * t * l).map(|_| StandardNormal.sample(rng)).collect();
        let z = (&mu + (log_sigma.exp()? * Tensor::from_vec(eps, (b * t, l), &Device::Cpu)?)?)?;
        let (inputs, target, weights, anchors) =
            self.prediction_rows(prepared, self.config.anchors, self.config.prediction_steps, rng)?;
        let anchor_steps = match self.config.decoder {
            Decoder::MultiStep => anchors.len(),
            Decoder::Rolled => anchors.windows(2).filter(|w| w[0] != w[1]).count() + 1,
        };
        let rows = anchors.len();
        let z_rows = z.index_select(&Tensor::from_vec(anchors, rows, &Device::Cpu)?, 0)?;
        let pred = self.decoder.forward(&concat_columns(&inputs, &z_rows)?)?;
        let sq = crate::numerics::fused::weighted_squared_error(&pred, &target, &weights)?;
        let recon = (sq / (2.0 * self.config.recon_std.powi(2) * anchor_steps as f64))?;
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

    /// `encoder_steps` ELBO steps with `opt`, each on `batch_episodes` episodes drawn from
    /// `replay`; the reconstruction and KL terms of the steps, summed.
    pub(crate) fn elbo_steps(
        &self,
        opt: &mut AdamW,
        replay: &[(Episode, Prepared)],
        rng: &mut ChaCha8Rng,
    ) -> Result<(f64, f64)> {
        let c = &self.config;
        let (mut recon_sum, mut kl_sum) = (0.0, 0.0);
        for _ in 0..c.encoder_steps {
            let idx = sample(rng, replay.len(), c.batch_episodes.min(replay.len()));
            let episodes: Vec<&Episode> = idx.iter().map(|i| &replay[i].0).collect();
            let prepared: Vec<&Prepared> = idx.iter().map(|i| &replay[i].1).collect();
            let mut terms = None;
            let (_, grads) = self.encoder.differentiate(&episodes, false, |out| {
                let (recon, kl) = self.elbo(out, &episodes, &prepared, rng)?;
                let loss = (&recon + (&kl * c.beta)?)?;
                terms = Some((recon, kl));
                Ok(loss)
            })?;
            let (recon, kl) = terms.ok_or_else(|| AgentError::Config("no ELBO".into()))?;
            opt.step(&grads, Some(1.0))?;
            recon_sum += f64::from(recon.to_scalar::<f32>()?);
            kl_sum += f64::from(kl.to_scalar::<f32>()?);
        }
        Ok((recon_sum, kl_sum))
    }

    /// The policy's input rows of every step of each demonstration, normalised observation
    /// ⊕ the belief it is cloned on (no gradient reaches the encoder).
    pub(crate) fn policy_rows(&self, demos: &[Episode]) -> Result<Vec<Vec<f32>>> {
        let (l, o) = (self.config.latent, self.obs_dim);
        let hindsight = self.config.policy_latent == PolicyLatent::Hindsight;
        let means = self.posterior_means(demos, hindsight)?;
        Ok(demos
            .iter()
            .zip(&means)
            .map(|(e, mu)| {
                let mut r = Vec::with_capacity(e.obs.len() * (o + l));
                for (t, obs) in e.obs.iter().enumerate() {
                    self.encoder.obs_norm().normalize_into(obs, &mut r);
                    let s = if hindsight { mu.len() / l - 1 } else { t };
                    r.extend_from_slice(&mu[s * l..(s + 1) * l]);
                }
                r
            })
            .collect())
    }

    /// Per episode, the encoder's posterior mean at every step, `latent` entries per step
    /// (with the step after the last action when `with_last`); no gradient.
    fn posterior_means(&self, episodes: &[Episode], with_last: bool) -> Result<Vec<Vec<f32>>> {
        let mut out = Vec::with_capacity(episodes.len());
        for chunk in episodes.chunks(self.config.batch_episodes.max(1)) {
            let batch: Vec<&Episode> = chunk.iter().collect();
            let mu: Vec<f32> = self
                .split(&self.encoder.outputs_of(&batch, with_last)?.detach())?
                .0
                .flatten_all()?
                .to_vec1()?;
            let per_episode = mu.len() / chunk.len();
            out.extend(mu.chunks(per_episode).map(<[f32]>::to_vec));
        }
        Ok(out)
    }

    /// Trains for `config.iterations` rounds of (own rollouts in `kind`'s environment →
    /// encoder/decoder → policy); returns one curve row per round, each also handed to
    /// `on_point` as it is computed.
    pub fn train(
        &self,
        demos: &[Episode],
        kind: EnvKind,
        options: &EnvOptions,
        seed: u64,
        on_point: &mut dyn FnMut(&CurvePoint),
    ) -> Result<Vec<CurvePoint>> {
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
        let mut model_vars = self.encoder.params().vars();
        model_vars.extend(self.model_params.vars());
        let mut model_opt = AdamW::new(model_vars, adam);
        let mut policy_opt = AdamW::new(self.policy.params.vars(), adam);
        let mut replay: Vec<(Episode, Prepared)> = Vec::new();
        let mut curve = Vec::with_capacity(c.iterations);
        for iteration in 0..c.iterations {
            let n = c.episodes_per_iteration;
            let seeds: Vec<u64> = (0..n).map(|i| own_episode(seed, (iteration * n + i) as u64)).collect();
            let clock = Instant::now();
            let rollouts = self.rollouts(kind, options, &seeds, own_actions(seed, iteration as u64), &mut rng)?;
            let own_return = rollouts.results.iter().map(|r| r.ret).sum::<f64>() / n as f64;
            for e in rollouts.episodes {
                let p = self.prepare(&e)?;
                replay.push((e, p));
            }
            let excess = replay.len().saturating_sub(c.replay_episodes);
            replay.drain(..excess);
            let rollout_s = clock.elapsed().as_secs_f64();
            let mut nll_sum = 0.0;
            let (recon_sum, kl_sum) = self.elbo_steps(&mut model_opt, &replay, &mut rng)?;
            let model_s = clock.elapsed().as_secs_f64() - rollout_s;
            if c.policy_steps > 0 {
                // The encoder is fixed for the rest of the round: the beliefs on the
                // demonstrations are computed once.
                let rows = self.policy_rows(demos)?;
                nll_sum = self.policy.clone_steps(
                    &mut policy_opt,
                    &rows,
                    demos,
                    c.batch_episodes,
                    c.policy_steps,
                    &mut rng,
                )?;
            }
            let policy_s = clock.elapsed().as_secs_f64() - rollout_s - model_s;
            let mut point = CurvePoint::new(iteration, (iteration + 1) * (c.encoder_steps + c.policy_steps))
                .with("rollout_return", own_return)
                .with("rollout_s", rollout_s)
                .with("model_s", model_s)
                .with("policy_s", policy_s);
            if c.encoder_steps > 0 {
                point = point
                    .with("recon", recon_sum / c.encoder_steps as f64)
                    .with("kl", kl_sum / c.encoder_steps as f64);
            }
            if c.policy_steps > 0 {
                point = point.with("policy_nll", nll_sum / c.policy_steps as f64);
            }
            on_point(&point);
            curve.push(point);
        }
        Ok(curve)
    }

    /// Own episodes on `seeds`, in lockstep, acting as configured and sampling from the
    /// policy (`belief_seed` draws the posterior samples when acting on samples).
    fn rollouts(
        &self,
        kind: EnvKind,
        options: &EnvOptions,
        seeds: &[u64],
        belief_seed: u64,
        rng: &mut ChaCha8Rng,
    ) -> Result<crate::acting::eval::Rollouts> {
        let mut actor = DeconfoundedActor::batched(self, seeds.len())?.with_belief_seed(belief_seed);
        act_lockstep(&mut actor, kind, options, seeds, true, rng)
    }

    /// Evaluation episodes on `seeds` (acting on the mean action, as [`crate::acting::policy::evaluate`]
    /// does), with each episode's policy reading the belief of episode
    /// (i + `belief_shift`) mod n; returns the rollouts and, per step, every episode's own
    /// belief.
    fn evaluate_beliefs(
        &self,
        kind: EnvKind,
        options: &EnvOptions,
        seeds: &[u64],
        belief_shift: usize,
    ) -> Result<(crate::acting::eval::Rollouts, Vec<Vec<Vec<f32>>>)> {
        let mut actor = DeconfoundedActor::batched(self, seeds.len())?.with_belief_shift(belief_shift);
        let mut by_step = Vec::new();
        let mut rng = ChaCha8Rng::seed_from_u64(crate::acting::eval::EVAL_SEED_BASE);
        let rollouts = crate::acting::eval::rollout_lockstep(kind, options, seeds, |obs, _| {
            let rows: Vec<&[f64]> = obs.iter().map(|o| o.imitator.as_slice()).collect();
            let (beliefs, dists) = actor.beliefs_and_distributions(&rows)?;
            let actions = dists
                .iter()
                .map(|d| sample_action(self.policy.head.kind, d, None, &mut rng))
                .collect::<Result<Vec<_>>>()?;
            actor.taken_all(&actions);
            // The belief each episode's own encoder holds (undo the shift).
            let mut own = beliefs;
            if belief_shift > 0 && !own.is_empty() {
                let shift = belief_shift % own.len();
                own.rotate_right(shift);
            }
            by_step.push(own);
            Ok(actions)
        })?;
        Ok((rollouts, by_step))
    }

    /// Does the policy use its belief, and how much of θ does the belief hold? The mean
    /// return and metric on `seeds` as trained and with every episode's policy reading the
    /// next episode's belief; and per step, how much of θ a linear probe reads off the
    /// belief (out of sample, [`crate::numerics::probe::two_fold_r2`]) on those episodes and on `demos`, beside the
    /// same probe from the exact posterior mean where the env has one (the robots). `demos`
    /// may be empty.
    ///
    /// On the demonstrations the exact posterior reads the indicators only; a learned
    /// belief that reads more of θ there than the exact one reads it off the expert's
    /// motion, which the imitator's own motion never shows when it acts.
    pub fn belief_check(
        &self,
        kind: EnvKind,
        options: &EnvOptions,
        seeds: &[u64],
        demos: &[Episode],
    ) -> Result<BeliefCheck> {
        let mean = |v: &[envs::EpisodeResult], f: fn(&envs::EpisodeResult) -> f64| {
            v.iter().map(f).sum::<f64>() / v.len().max(1) as f64
        };
        let (normal, beliefs) = self.evaluate_beliefs(kind, options, seeds, 0)?;
        let (shuffled, _) = self.evaluate_beliefs(kind, options, seeds, 1)?;
        let own: Vec<Vec<Vec<f32>>> = (0..normal.episodes.len())
            .map(|i| beliefs.iter().map(|step| step[i].clone()).collect())
            .collect();
        let exact = crate::acting::posterior::Posterior::for_env(kind, options).ok();
        let on_own = ProbeByStep::of(
            &Self::probe_steps(&normal.episodes),
            &normal.episodes,
            &own,
            exact.as_ref(),
        );
        let on_demos = match demos {
            [] => None,
            _ => Some(ProbeByStep::of(
                &Self::probe_steps(demos),
                demos,
                &self
                    .posterior_means(demos, false)?
                    .iter()
                    .map(|mu| mu.chunks(self.config.latent).map(<[f32]>::to_vec).collect())
                    .collect::<Vec<_>>(),
                exact.as_ref(),
            )),
        };
        Ok(BeliefCheck {
            return_normal: mean(&normal.results, |e| e.ret),
            return_shuffled: mean(&shuffled.results, |e| e.ret),
            metric_normal: mean(&normal.results, |e| e.metric),
            metric_shuffled: mean(&shuffled.results, |e| e.metric),
            final_belief_probe_r2: on_own.learned.last().map_or(f64::NAN, |p| p.1),
            probe_r2_by_step: on_own,
            demo_probe_r2_by_step: on_demos,
        })
    }

    /// The steps a belief is probed at: a few early ones and the last.
    fn probe_steps(episodes: &[Episode]) -> Vec<usize> {
        let last = episodes.first().map_or(0, |e| e.actions.len()).saturating_sub(1);
        let mut steps: Vec<usize> = [1, 10, 25, 50, 100].into_iter().filter(|&t| t < last).collect();
        steps.push(last);
        steps
    }

    /// The policy's learned standard deviations (Gaussian heads).
    pub fn action_std(&self) -> Result<Option<Vec<f32>>> {
        self.policy.head.action_std()
    }

    pub fn head(&self) -> ActionHead {
        self.policy.head.kind
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
}

/// The outcome of [`DeconfoundedImitator::belief_check`].
#[derive(Debug, Clone, Serialize)]
pub struct BeliefCheck {
    pub return_normal: f64,
    pub return_shuffled: f64,
    pub metric_normal: f64,
    pub metric_shuffled: f64,
    /// R² of θ ≈ W·θ̂_T + b from the final belief, out of sample.
    pub final_belief_probe_r2: f64,
    /// On the evaluation episodes.
    pub probe_r2_by_step: ProbeByStep,
    /// On the demonstrations (none where none were given).
    pub demo_probe_r2_by_step: Option<ProbeByStep>,
}

/// Per step t: the R² of a linear probe of θ from the belief held at t, learned and exact.
#[derive(Debug, Clone, Serialize)]
pub struct ProbeByStep {
    /// (t, R²) from the learned posterior mean.
    pub learned: Vec<(usize, f64)>,
    /// (t, R²) from the exact posterior mean on the same episodes (none on the bandit).
    pub exact: Option<Vec<(usize, f64)>>,
}

impl ProbeByStep {
    /// The mean R² per step over `probes` (all probed at the same steps).
    pub fn average<'a>(probes: impl Iterator<Item = &'a ProbeByStep>) -> ProbeByStep {
        fn mean(rows: &[&Vec<(usize, f64)>]) -> Vec<(usize, f64)> {
            let n = rows.len().max(1) as f64;
            rows.first().map_or_else(Vec::new, |first| {
                (0..first.len())
                    .map(|j| {
                        (
                            first[j].0,
                            rows.iter().map(|r| r.get(j).map_or(f64::NAN, |p| p.1)).sum::<f64>() / n,
                        )
                    })
                    .collect()
            })
        }
        let probes: Vec<&ProbeByStep> = probes.collect();
        let learned: Vec<&Vec<(usize, f64)>> = probes.iter().map(|p| &p.learned).collect();
        let exact: Option<Vec<&Vec<(usize, f64)>>> = probes.iter().map(|p| p.exact.as_ref()).collect();
        ProbeByStep {
            learned: mean(&learned),
            exact: exact.map(|e| mean(&e)),
        }
    }

    /// `beliefs[i][t]`: episode i's learned belief at step t.
    fn of(
        steps: &[usize],
        episodes: &[Episode],
        beliefs: &[Vec<Vec<f32>>],
        exact: Option<&crate::acting::posterior::Posterior>,
    ) -> ProbeByStep {
        use crate::numerics::probe::two_fold_r2;
        let y: Vec<Vec<f64>> = episodes.iter().map(|e| e.latent.clone()).collect();
        let learned = steps
            .iter()
            .map(|&t| {
                let x: Vec<Vec<f64>> = beliefs
                    .iter()
                    .map(|b| b[t].iter().map(|&v| f64::from(v)).collect())
                    .collect();
                (t, two_fold_r2(&x, &y))
            })
            .collect();
        let exact = exact.map(|posterior| {
            // Every episode's exact posterior mean at each probed step.
            let means: Vec<Vec<Vec<f64>>> = episodes
                .iter()
                .map(|e| {
                    let mut belief = posterior.start();
                    let mut at = Vec::with_capacity(steps.len());
                    for (t, o) in e.obs.iter().enumerate() {
                        belief.observe(o, t.checked_sub(1).map(|i| &e.actions[i]));
                        if steps.contains(&t) {
                            at.push(belief.mean_std().0);
                        }
                    }
                    at
                })
                .collect();
            steps
                .iter()
                .enumerate()
                .map(|(j, &t)| {
                    let x: Vec<Vec<f64>> = means.iter().map(|m| m[j].clone()).collect();
                    (t, two_fold_r2(&x, &y))
                })
                .collect()
        });
        ProbeByStep { learned, exact }
    }
}

/// Per episode: the belief θ̂ₜ the policy acted on, and the policy's distribution.
pub type BeliefsAndDistributions = (Vec<Vec<f32>>, Vec<Vec<f32>>);

/// The deconfounded imitator acting step by step in `batch` episodes at once: the encoder
/// runs online over the history, the policy acts on its posterior (mean or sample).
pub struct DeconfoundedActor<'a> {
    imitator: &'a DeconfoundedImitator,
    encoder: EncoderActor<'a>,
    /// θ̂ of the last step, for recordings.
    beliefs: Option<Vec<Vec<f32>>>,
    /// Draws the posterior samples when the imitator acts on samples.
    rng: ChaCha8Rng,
    /// Episode i's policy acts on the belief of episode (i + shift) mod batch (the
    /// belief-use check); 0 in normal use.
    belief_shift: usize,
}

impl<'a> DeconfoundedActor<'a> {
    pub fn new(imitator: &'a DeconfoundedImitator) -> Result<Self> {
        Self::batched(imitator, 1)
    }

    pub fn batched(imitator: &'a DeconfoundedImitator, batch: usize) -> Result<Self> {
        Ok(DeconfoundedActor {
            imitator,
            encoder: EncoderActor::batched(&imitator.encoder, batch)?,
            beliefs: None,
            rng: ChaCha8Rng::seed_from_u64(0),
            belief_shift: 0,
        })
    }

    /// Seeds the posterior samples (acting on samples only).
    pub fn with_belief_seed(mut self, seed: u64) -> Self {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self
    }

    /// Makes each episode's policy act on another episode's belief: episode i reads the
    /// belief of episode (i + shift) mod batch, so every belief is used once.
    pub fn with_belief_shift(mut self, shift: usize) -> Self {
        self.belief_shift = shift;
        self
    }

    pub fn reset(&mut self) -> Result<()> {
        self.beliefs = None;
        self.encoder.reset()
    }

    /// The beliefs θ̂ₜ after `obs` (online posterior means, or samples), and the policy's
    /// distributions on them.
    pub fn beliefs_and_distributions(&mut self, obs: &[&[f64]]) -> Result<BeliefsAndDistributions> {
        let im = self.imitator;
        let (mu, log_sigma) = im.split(&self.encoder.outputs(obs)?)?;
        let mut belief = match im.config.act_on {
            ActOn::Mean => mu.to_vec2::<f32>()?,
            ActOn::Sample => {
                let (mu, sigma) = (mu.to_vec2::<f32>()?, log_sigma.exp()?.to_vec2::<f32>()?);
                mu.iter()
                    .zip(&sigma)
                    .map(|(m, s)| {
                        m.iter()
                            .zip(s)
                            .map(|(m, s)| {
                                let e: f32 = StandardNormal.sample(&mut self.rng);
                                m + s * e
                            })
                            .collect()
                    })
                    .collect()
            }
        };
        if self.belief_shift > 0 && !belief.is_empty() {
            let shift = self.belief_shift % belief.len();
            belief.rotate_left(shift);
        }
        let mut x = Vec::with_capacity(obs.len() * im.policy.width());
        for (row, b) in obs.iter().zip(&belief) {
            im.encoder.obs_norm().normalize_into(row, &mut x);
            x.extend_from_slice(b);
        }
        Ok((belief, im.policy.distributions(x)?))
    }

    pub fn distribution(&mut self, obs: &[f64]) -> Result<Vec<f32>> {
        Ok(self.beliefs_and_distributions(&[obs])?.1.swap_remove(0))
    }

    pub fn taken_all(&mut self, actions: &[OwnedAction]) {
        self.encoder.taken_all(actions)
    }

    pub fn taken(&mut self, action: OwnedAction) {
        self.encoder.taken_all(&[action])
    }
}

impl crate::acting::policy::BatchPolicy for DeconfoundedActor<'_> {
    fn distributions(&mut self, imitator: &[&[f64]]) -> Result<Vec<Vec<f32>>> {
        let (beliefs, dists) = self.beliefs_and_distributions(imitator)?;
        self.beliefs = Some(beliefs);
        Ok(dists)
    }
    fn taken(&mut self, actions: &[OwnedAction]) {
        self.taken_all(actions)
    }
    fn head(&self) -> ActionHead {
        self.imitator.policy.head.kind
    }
    fn action_std(&self) -> Result<Option<Vec<f32>>> {
        self.imitator.action_std()
    }
    fn beliefs(&self) -> Option<Vec<Vec<f32>>> {
        self.beliefs.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::{assert_same_gradients, random_episodes};

    /// The ELBO's gradients with the encoder differentiated by hand are candle's through
    /// `outputs_of`, bit for bit, for both encoders (the decoder's included).
    #[test]
    fn elbo_gradients_by_hand_are_candles_bit_for_bit() {
        for kind in [EncoderKind::Recurrent, EncoderKind::Transitions] {
            let config = DeconfoundedConfig {
                encoder_kind: kind,
                ..DeconfoundedConfig::preset(EnvKind::HalfCheetahSpeed, Preset::Smoke)
            };
            let im = DeconfoundedImitator::new(4, ActionHead::Gaussian(2), &[3, 1], config, 7).unwrap();
            let episodes = random_episodes(3, 12, 4, ActionHead::Gaussian(2), &mut ChaCha8Rng::seed_from_u64(5));
            let prepared: Vec<Prepared> = episodes.iter().map(|e| im.prepare(e).unwrap()).collect();
            let (refs, prep): (Vec<&Episode>, Vec<&Prepared>) = (episodes.iter().collect(), prepared.iter().collect());
            let loss_of = |out: &Tensor| {
                let (recon, kl) = im.elbo(out, &refs, &prep, &mut ChaCha8Rng::seed_from_u64(9))?;
                Ok((&recon + (&kl * im.config.beta)?)?)
            };
            let by_candle = loss_of(&im.encoder.outputs_of(&refs, false).unwrap())
                .unwrap()
                .backward()
                .unwrap();
            let (_, by_hand) = im.encoder.differentiate(&refs, false, loss_of).unwrap();
            for params in [im.encoder.params(), &im.model_params] {
                let what = format!("{kind:?}");
                assert_same_gradients(params, &by_candle, &by_hand, params.vars().len(), &what);
            }
        }
    }
}
