//! What every acting policy offers: a batched, stateful step over `B` lockstep episodes.
//! Evaluation, DAgger and the bandit's best-arm curves are written once against it.

use crate::acting::eval::{rollout_lockstep, Rollouts};
use crate::acting::head::{sample_action, ActionHead};
use crate::Result;
use envs::{EnvKind, EnvOptions, Observation, OwnedAction, VecEnv};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// A policy acting in `B` episodes at once; it keeps each episode's history itself.
pub trait BatchPolicy {
    /// π(· | history, current observation) of every episode: probabilities (categorical
    /// heads) or means (Gaussian heads), from the imitator observations alone.
    fn distributions(&mut self, imitator: &[&[f64]]) -> Result<Vec<Vec<f32>>>;
    /// Tells the policy which actions were taken after the last `distributions` call.
    fn taken(&mut self, actions: &[OwnedAction]);
    fn head(&self) -> ActionHead;
    /// The standard deviations of a Gaussian head (for sampling during training).
    fn action_std(&self) -> Result<Option<Vec<f32>>> {
        Ok(None)
    }
    /// The current belief about θ of every episode, where the policy has one.
    fn beliefs(&self) -> Option<Vec<Vec<f32>>> {
        None
    }
    /// The one way θ reaches a policy: only a policy allowed to read it (oracle BC, the
    /// reference that sees what the expert sees) answers here, and [`step`] hands it every
    /// episode's θ before each `distributions`. Every other policy never receives θ.
    fn reads_latent(&mut self) -> Option<&mut dyn ReadsLatent> {
        None
    }
}

/// A policy that is told θ (see [`BatchPolicy::reads_latent`]).
pub trait ReadsLatent {
    /// Every episode's θ, for the next `distributions`.
    fn see(&mut self, latents: Vec<Vec<f64>>);
}

/// The action distributions of `policy` in the lockstep episodes of `envs`, whose current
/// observations are `obs`: the imitator observations for every policy, θ only for one
/// that may read it. Every rollout of a policy acts through this.
pub fn step(policy: &mut dyn BatchPolicy, obs: &[Observation], envs: &VecEnv) -> Result<Vec<Vec<f32>>> {
    if let Some(reader) = policy.reads_latent() {
        reader.see(envs.envs().iter().map(|e| e.latent()).collect());
    }
    let rows: Vec<&[f64]> = obs.iter().map(|o| o.imitator.as_slice()).collect();
    policy.distributions(&rows)
}

/// The expert, seeing the expert observation (θ included).
pub trait ExpertPolicy: Sync {
    fn act(&self, obs: &[Observation], rng: &mut ChaCha8Rng) -> Result<Vec<OwnedAction>>;
}

/// Runs `policy` on one episode per seed in lockstep. Continuous policies act with their
/// mean; categorical ones sample (with a generator seeded by `sample_seed`).
pub fn evaluate(
    policy: &mut dyn BatchPolicy,
    kind: EnvKind,
    options: &EnvOptions,
    seeds: &[u64],
    sample_seed: u64,
) -> Result<Rollouts> {
    let mut rng = ChaCha8Rng::seed_from_u64(sample_seed);
    act_lockstep(policy, kind, options, seeds, false, &mut rng)
}

/// Runs `policy` on one episode per seed in lockstep, drawing its actions with `rng`.
/// `explore`: Gaussian heads sample with their learned std (a learner's own rollouts in
/// training); otherwise they act with the mean. Categorical heads always sample.
pub fn act_lockstep(
    policy: &mut dyn BatchPolicy,
    kind: EnvKind,
    options: &EnvOptions,
    seeds: &[u64],
    explore: bool,
    rng: &mut ChaCha8Rng,
) -> Result<Rollouts> {
    let head = policy.head();
    let std = if explore { policy.action_std()? } else { None };
    rollout_lockstep(kind, options, seeds, |obs, envs| {
        let dists = step(policy, obs, envs)?;
        let actions = dists
            .iter()
            .map(|d| sample_action(head, d, std.as_deref(), rng))
            .collect::<Result<Vec<_>>>()?;
        policy.taken(&actions);
        Ok(actions)
    })
}

/// Expert demonstrations, one episode per seed, as the imitator sees them (θ attached).
pub fn demonstrations(
    expert: &dyn ExpertPolicy,
    kind: EnvKind,
    options: &EnvOptions,
    seeds: &[u64],
    sample_seed: u64,
) -> Result<Vec<crate::acting::episode::Episode>> {
    let mut rng = ChaCha8Rng::seed_from_u64(sample_seed);
    Ok(rollout_lockstep(kind, options, seeds, |obs, _| expert.act(obs, &mut rng))?.episodes)
}
