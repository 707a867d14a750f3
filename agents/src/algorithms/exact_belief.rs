//! `exact-belief`: what an imitator that cannot see θ could reach with a perfect encoder.
//!
//! The deconfounded imitator's learned encoder is replaced by the exact posterior of θ
//! given the imitator's own observations, computed from the env's indicator model and θ's
//! prior; nothing else changes. Its policy is the deconfounded imitator's (the same
//! network, budget and variants), cloned on the same demonstrations with the exact belief
//! in place of the encoder's, and it acts on the online exact belief. It never reads θ nor
//! the expert's observation, never queries the expert and never acts during training. So
//! in a bench, *exact-belief − deconfounded* is what the encoder misses, and *DAgger −
//! exact-belief* what cloning a policy on a belief costs.
//!
//!
//! The posterior itself is `acting::posterior` (shared with the deconfounded imitators'
//! belief probes).

use crate::acting::belief_policy::BeliefPolicy;
use crate::acting::episode::Episode;
use crate::acting::head::ActionHead;
use crate::acting::posterior::{Belief, Posterior};
use crate::algorithms::deconfounded::{ActOn, DeconfoundedConfig, PolicyLatent};
use crate::numerics::normalizer::RunningNorm;
use crate::numerics::optim::{AdamW, AdamWConfig};
use crate::records::curve::CurvePoint;
use crate::{AgentError, Result};
use envs::{EnvKind, EnvOptions, OwnedAction};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

/// The `exact-belief` imitator: the deconfounded imitator's policy on the exact posterior.
pub struct ExactBeliefImitator {
    /// The deconfounded imitator's budget: its policy's network, steps, rate and variants.
    pub config: DeconfoundedConfig,
    pub posterior: Posterior,
    pub policy: BeliefPolicy,
    pub obs_norm: RunningNorm,
}

impl ExactBeliefImitator {
    pub fn new(
        kind: EnvKind,
        options: &EnvOptions,
        obs_dim: usize,
        head: ActionHead,
        config: DeconfoundedConfig,
        seed: u64,
    ) -> Result<Self> {
        let posterior = Posterior::for_env(kind, options)?;
        // The seed offset of the deconfounded imitator's policy: the same initial weights.
        let policy = BeliefPolicy::new(
            obs_dim,
            posterior.dim(),
            &config.policy_hidden,
            head,
            seed.wrapping_add(2),
        )?;
        Ok(ExactBeliefImitator {
            config,
            posterior,
            policy,
            obs_norm: RunningNorm::new(obs_dim),
        })
    }

    /// The policy's input rows of every step of each demonstration: normalised observation ⊕
    /// the exact posterior mean at that step (or after the whole episode, for `hindsight`).
    fn policy_rows(&self, demos: &[Episode]) -> Vec<Vec<f32>> {
        demos
            .iter()
            .map(|e| {
                let mut belief = self.posterior.start();
                let mut means = Vec::with_capacity(e.obs.len());
                for (t, obs) in e.obs.iter().enumerate() {
                    belief.observe(obs, t.checked_sub(1).map(|i| &e.actions[i]));
                    means.push(belief.mean_std().0);
                }
                if self.config.policy_latent == PolicyLatent::Hindsight {
                    belief.observe(&e.last_obs, e.actions.last());
                    let last = belief.mean_std().0;
                    means.iter_mut().for_each(|m| m.clone_from(&last));
                }
                let mut row = Vec::with_capacity(e.obs.len() * self.policy.width());
                for (obs, mean) in e.obs.iter().zip(&means) {
                    self.obs_norm.normalize_into(obs, &mut row);
                    row.extend(self.posterior.features(mean));
                }
                row
            })
            .collect()
    }

    /// Clones the policy for the deconfounded imitator's `iterations` × `policy_steps` steps
    /// on the demonstrations' exact beliefs; one curve row per round of `policy_steps`.
    pub fn train(
        &self,
        demos: &[Episode],
        seed: u64,
        on_point: &mut dyn FnMut(&CurvePoint),
    ) -> Result<Vec<CurvePoint>> {
        let c = &self.config;
        if demos.is_empty() {
            return Err(AgentError::Config("exact-belief needs demonstrations".into()));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut opt = AdamW::new(
            self.policy.params.vars(),
            AdamWConfig {
                lr: c.lr,
                ..Default::default()
            },
        );
        let clock = Instant::now();
        let rows = self.policy_rows(demos);
        let belief_s = clock.elapsed().as_secs_f64();
        let mut curve = Vec::with_capacity(c.iterations);
        for iteration in 0..c.iterations {
            let nll = self
                .policy
                .clone_steps(&mut opt, &rows, demos, c.batch_episodes, c.policy_steps, &mut rng)?;
            let point = CurvePoint::new(iteration, (iteration + 1) * c.policy_steps)
                .with("policy_nll", nll / c.policy_steps.max(1) as f64)
                .with("belief_s", belief_s);
            on_point(&point);
            curve.push(point);
        }
        Ok(curve)
    }

    pub fn head(&self) -> ActionHead {
        self.policy.head.kind
    }
}

/// `exact-belief` acting in `batch` episodes at once: each episode's exact posterior is
/// updated with its observation, and the policy acts on its mean (or a sample of it).
pub struct ExactBeliefActor<'a> {
    imitator: &'a ExactBeliefImitator,
    beliefs: Vec<Belief>,
    /// The actions taken since the last step's observations: the evidence of the next.
    taken: Option<Vec<OwnedAction>>,
    /// θ̂ of the last step (in θ's units), for recordings.
    last: Option<Vec<Vec<f32>>>,
    rng: ChaCha8Rng,
}

impl<'a> ExactBeliefActor<'a> {
    pub fn batched(imitator: &'a ExactBeliefImitator, batch: usize) -> Self {
        ExactBeliefActor {
            imitator,
            beliefs: (0..batch).map(|_| imitator.posterior.start()).collect(),
            taken: None,
            last: None,
            rng: ChaCha8Rng::seed_from_u64(0),
        }
    }
}

impl crate::acting::policy::BatchPolicy for ExactBeliefActor<'_> {
    fn distributions(&mut self, imitator: &[&[f64]]) -> Result<Vec<Vec<f32>>> {
        let im = self.imitator;
        let mut x = Vec::with_capacity(imitator.len() * im.policy.width());
        let mut shown = Vec::with_capacity(imitator.len());
        let taken = self.taken.take();
        for (i, (obs, belief)) in imitator.iter().zip(&mut self.beliefs).enumerate() {
            belief.observe(obs, taken.as_ref().and_then(|a| a.get(i)));
            let theta = match im.config.act_on {
                ActOn::Mean => belief.mean_std().0,
                ActOn::Sample => belief.sample(&mut self.rng),
            };
            im.obs_norm.normalize_into(obs, &mut x);
            x.extend(im.posterior.features(&theta));
            shown.push(theta.iter().map(|&v| v as f32).collect());
        }
        self.last = Some(shown);
        im.policy.distributions(x)
    }
    fn taken(&mut self, actions: &[OwnedAction]) {
        self.taken = Some(actions.to_vec());
    }
    fn head(&self) -> ActionHead {
        self.imitator.head()
    }
    fn action_std(&self) -> Result<Option<Vec<f32>>> {
        self.imitator.policy.head.action_std()
    }
    fn beliefs(&self) -> Option<Vec<Vec<f32>>> {
        self.last.clone()
    }
}
