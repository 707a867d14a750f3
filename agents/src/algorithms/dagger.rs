//! DAgger: the imitator's own rollouts, labelled by the expert at every visited state.
//!
//! Round i acts with a mixture — at each step the expert acts with probability βᵢ, the
//! imitator otherwise — with β annealed linearly from 1 to 0 over the rounds. Every step
//! is labelled with the expert's action; the recurrent policy is fitted to all labelled
//! rounds so far. On its own histories the imitator's actions carry no extra information
//! about θ, so it cannot learn to read θ off them.

use crate::acting::episode::Episode;
use crate::acting::eval::rollout_lockstep;
use crate::acting::head::sample_action;
use crate::acting::recurrent::{RecurrentActor, RecurrentPolicy};
use crate::algorithms::naive_bc::{adamw, fit, BcConfig};
use crate::presets::Preset;
use crate::records::curve::CurvePoint;
use crate::seeds::imitation::own_episode;
use crate::{AgentError, Result};
use envs::{EnvKind, EnvOptions, Observation, OwnedAction};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DaggerConfig {
    pub iterations: usize,
    /// Episodes per round, run in lockstep.
    pub episodes_per_iteration: usize,
    /// Gradient steps after each round, on batches of the aggregated data.
    pub fit: BcConfig,
}

impl DaggerConfig {
    /// DAgger's rounds on `kind` under `preset`, fitted with cloning's batch and rate.
    pub fn preset(kind: EnvKind, preset: Preset) -> DaggerConfig {
        let bc = BcConfig::preset(kind, preset);
        // Rounds, episodes per round, gradient steps after each round. Mostly cloning's
        // steps shared out over the rounds. Measured (seed 0): ant-goal improves with
        // rounds (10 rounds of 300 steps −784, 20 of 300 −759, 30 of 200 −686);
        // halfcheetah-speed overfits its 16-episode rounds with more steps (10 rounds of
        // 100 steps −65, of 300 −71, of 600 −114; 30 of 200 −131).
        let (iterations, episodes_per_iteration, grad_steps) = match (kind, preset.on(kind)) {
            (_, Preset::Paper) => (300, 16, 100),
            (EnvKind::Bandit, Preset::Cpu) => (10, 100, 60),
            (EnvKind::Bandit, _) => (3, 16, 13),
            (_, Preset::Smoke) => (2, 4, 10),
            (EnvKind::HalfCheetahSpeed, _) => (10, 16, 100),
            (_, Preset::Cpu) => (30, 16, 200),
            (_, Preset::Regress) => (15, 16, 100),
        };
        DaggerConfig {
            iterations,
            episodes_per_iteration,
            fit: BcConfig { grad_steps, ..bc },
        }
    }
}

/// Trains `policy` by DAgger in `kind`'s environment. `expert` returns the expert's action
/// for each observation of a batch (it sees the expert view, θ included). `on_point` sees
/// each round's row of the curve as it is computed.
pub fn train<X>(
    policy: &RecurrentPolicy,
    config: &DaggerConfig,
    kind: EnvKind,
    options: &EnvOptions,
    mut expert: X,
    seed: u64,
    on_point: &mut dyn FnMut(&CurvePoint),
) -> Result<Vec<CurvePoint>>
where
    X: FnMut(&[Observation], &mut ChaCha8Rng) -> Result<Vec<OwnedAction>>,
{
    if config.iterations == 0 || config.episodes_per_iteration == 0 || config.fit.batch_episodes == 0 {
        return Err(AgentError::Config(
            "DAgger needs positive iterations, episodes and batch".into(),
        ));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut opt = adamw(&policy.params, &config.fit);
    let mut episodes: Vec<Episode> = Vec::new();
    let mut labels: Vec<Vec<OwnedAction>> = Vec::new();
    let mut curve = Vec::with_capacity(config.iterations);
    for i in 0..config.iterations {
        // β: 1 in the first round, 0 in the last.
        let beta = if config.iterations == 1 {
            0.0
        } else {
            1.0 - i as f64 / (config.iterations - 1) as f64
        };
        let n = config.episodes_per_iteration;
        // The policy's own actions sample with its learned std as it stands after the
        // rounds so far, as the deconfounded imitator's rollouts do.
        let std = policy.action_head.action_std()?;
        let seeds: Vec<u64> = (0..n).map(|k| own_episode(seed, (i * n + k) as u64)).collect();
        let mut actor = RecurrentActor::batched(policy, n)?;
        let mut round_labels: Vec<Vec<OwnedAction>> = vec![Vec::new(); n];
        let rollouts = rollout_lockstep(kind, options, &seeds, |obs, _| {
            let expert_actions = expert(obs, &mut rng)?;
            let rows: Vec<&[f64]> = obs.iter().map(|o| o.imitator.as_slice()).collect();
            let dists = actor.distributions(&rows)?;
            let mut actions = Vec::with_capacity(n);
            for ((label, dist), l) in expert_actions.into_iter().zip(&dists).zip(&mut round_labels) {
                let own = sample_action(policy.action_head.kind, dist, std.as_deref(), &mut rng)?;
                actions.push(if rng.random::<f64>() < beta { label.clone() } else { own });
                l.push(label);
            }
            actor.taken_all(&actions);
            Ok(actions)
        })?;
        let mean_return = rollouts.results.iter().map(|r| r.ret).sum::<f64>() / n as f64;
        episodes.extend(rollouts.episodes);
        labels.extend(round_labels);
        let losses = fit(
            &mut opt,
            &config.fit,
            episodes.len(),
            &mut rng,
            |idx| {
                let batch: Vec<&Episode> = idx.iter().map(|&j| &episodes[j]).collect();
                let targets: Vec<&[OwnedAction]> = idx.iter().map(|&j| labels[j].as_slice()).collect();
                policy.labelled_loss(&batch, &targets)
            },
            &mut |_| {},
        )?;
        let loss = losses.iter().sum::<f64>() / losses.len().max(1) as f64;
        let point = CurvePoint::new(i, (i + 1) * config.fit.grad_steps)
            .with("loss", loss)
            .with("beta", beta)
            .with("rollout_return", mean_return);
        on_point(&point);
        curve.push(point);
    }
    Ok(curve)
}
