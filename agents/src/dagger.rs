//! DAgger: the imitator's own rollouts, labelled by the expert at every visited state.
//!
//! Round i acts with a mixture — at each step the expert acts with probability βᵢ, the
//! imitator otherwise — with β annealed linearly from 1 to 0 over the rounds. Every step
//! is labelled with the expert's action; the recurrent policy is fitted to all labelled
//! rounds so far. On its own histories the imitator's actions carry no extra information
//! about θ, so it cannot learn to read θ off them.

use crate::naive_bc::{adamw, fit, BcConfig};
use crate::recurrent::{ActionHead, Episode, RecurrentActor, RecurrentPolicy};
use crate::{AgentError, Result};
use envs::{Env, Observation, OwnedAction};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{weighted::WeightedIndex, Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DaggerConfig {
    pub iterations: usize,
    pub episodes_per_iteration: usize,
    /// Gradient steps after each round, on batches of the aggregated data.
    pub fit: BcConfig,
}

/// One labelled round trip: the history as it happened and the expert's label per step.
struct Labelled {
    episode: Episode,
    labels: Vec<OwnedAction>,
}

/// Trains `policy` by DAgger. `expert` returns the expert's action for an observation
/// (it sees the expert view, θ included).
pub fn train<E, X>(
    policy: &RecurrentPolicy,
    config: &DaggerConfig,
    mut make_env: E,
    mut expert: X,
    seed: u64,
) -> Result<Vec<f64>>
where
    E: FnMut() -> Result<Box<dyn Env>>,
    X: FnMut(&Observation, &mut ChaCha8Rng) -> Result<OwnedAction>,
{
    if config.iterations == 0 || config.episodes_per_iteration == 0 || config.fit.batch_episodes == 0 {
        return Err(AgentError::Config(
            "DAgger needs positive iterations, episodes and batch".into(),
        ));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut opt = adamw(&policy.params, &config.fit);
    let mut env = make_env()?;
    let mut data: Vec<Labelled> = Vec::new();
    let mut losses = Vec::new();
    for i in 0..config.iterations {
        // β: 1 in the first round, 0 in the last.
        let beta = if config.iterations == 1 {
            0.0
        } else {
            1.0 - i as f64 / (config.iterations - 1) as f64
        };
        for k in 0..config.episodes_per_iteration {
            let episode_seed = seed
                .wrapping_mul(7_919)
                .wrapping_add((i * config.episodes_per_iteration + k) as u64);
            data.push(rollout(
                policy,
                env.as_mut(),
                &mut expert,
                beta,
                episode_seed,
                &mut rng,
            )?);
        }
        losses.extend(fit(&mut opt, &config.fit, data.len(), &mut rng, |idx| {
            let episodes: Vec<&Episode> = idx.iter().map(|&j| &data[j].episode).collect();
            let labels: Vec<&[OwnedAction]> = idx.iter().map(|&j| data[j].labels.as_slice()).collect();
            policy.labelled_loss(&episodes, &labels)
        })?);
    }
    Ok(losses)
}

fn rollout<X>(
    policy: &RecurrentPolicy,
    env: &mut dyn Env,
    expert: &mut X,
    beta: f64,
    seed: u64,
    rng: &mut ChaCha8Rng,
) -> Result<Labelled>
where
    X: FnMut(&Observation, &mut ChaCha8Rng) -> Result<OwnedAction>,
{
    let mut obs = env.reset(seed)?;
    let mut actor = RecurrentActor::new(policy)?;
    let mut episode = Episode {
        obs: Vec::new(),
        actions: Vec::new(),
        last_obs: Vec::new(),
        latent: env.latent(),
    };
    let mut labels = Vec::new();
    loop {
        let label = expert(&obs, rng)?;
        let dist = actor.distribution(&obs.imitator)?;
        let own = sample_action(policy.head_kind, &dist, rng)?;
        let action = if rng.random::<f64>() < beta { label.clone() } else { own };
        let step = env.step(action.as_action())?;
        actor.taken(action.clone());
        episode.obs.push(std::mem::replace(&mut obs, step.obs).imitator);
        episode.actions.push(action);
        labels.push(label);
        if step.done {
            episode.last_obs = obs.imitator;
            return Ok(Labelled { episode, labels });
        }
    }
}

/// Samples from a categorical distribution, or adds unit-scale noise to Gaussian means
/// (exploration for the imitator's own steps).
fn sample_action(head: ActionHead, dist: &[f32], rng: &mut ChaCha8Rng) -> Result<OwnedAction> {
    Ok(match head {
        ActionHead::Categorical(_) => {
            let w = WeightedIndex::new(dist.iter().map(|&p| f64::from(p)))
                .map_err(|e| AgentError::Config(e.to_string()))?;
            OwnedAction::Discrete(w.sample(rng))
        }
        ActionHead::Gaussian(_) => OwnedAction::Continuous(
            dist.iter()
                .map(|&m| {
                    let e: f64 = StandardNormal.sample(rng);
                    f64::from(m) + 0.1 * e
                })
                .collect(),
        ),
    })
}
