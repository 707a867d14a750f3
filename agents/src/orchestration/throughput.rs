//! Throughput of the recurrent imitator's training step, shared by `deconfound perf` and
//! the profiling example (`cargo run --release -p agents --example imitator_step`).

use crate::acting::episode::Episode;
use crate::acting::head::ActionHead;
use crate::acting::recurrent::RecurrentPolicy;
use crate::numerics::optim::AdamW;
use crate::orchestration::learners::budget;
use crate::presets::Preset;
use crate::Result;
use envs::{EnvKind, OwnedAction};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::{Duration, Instant};

/// Gradient steps of the recurrent imitator (naive-BC loss, backpropagation through whole
/// episodes) at a preset's sizes, on halfcheetah-speed-shaped episodes (18 observations,
/// 6 actions) of the preset's horizon.
#[derive(Debug, Clone, Serialize)]
pub struct ImitatorThroughput {
    pub grad_steps_per_s: f64,
    /// The rate of the fastest single step (robust to a noisy machine).
    pub best_grad_steps_per_s: f64,
    pub grad_steps: u64,
    pub batch_episodes: usize,
    pub episode_length: usize,
    pub gru: usize,
    pub embed: usize,
}

/// Trains on random episodes for at least `time` (and at least one step after a warm-up
/// step) and reports the rate.
pub fn imitator_grad_steps(preset: Preset, time: Duration) -> Result<ImitatorThroughput> {
    let b = budget(EnvKind::HalfCheetahSpeed, preset);
    let (rc, bc) = (b.policy, b.bc);
    let (obs_dim, act_dim, horizon) = (18, 6, b.horizon.unwrap_or(1000));
    let policy = RecurrentPolicy::new(obs_dim, ActionHead::Gaussian(act_dim), rc.clone(), 0)?;
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut uniform = |n: usize| -> Vec<f64> { (0..n).map(|_| rng.random_range(-1.0..1.0)).collect() };
    let episodes: Vec<Episode> = (0..bc.batch_episodes)
        .map(|_| Episode {
            obs: (0..horizon).map(|_| uniform(obs_dim)).collect(),
            actions: (0..horizon)
                .map(|_| OwnedAction::Continuous(uniform(act_dim)))
                .collect(),
            last_obs: vec![0.0; obs_dim],
            latent: vec![],
        })
        .collect();
    let batch: Vec<&Episode> = episodes.iter().collect();
    let mut opt = AdamW::new(policy.params.vars(), Default::default());
    let mut step = || -> Result<()> {
        let (_, grads) = policy.bc_loss(&batch)?;
        opt.step(&grads, Some(1.0))?;
        Ok(())
    };
    step()?;
    let start = Instant::now();
    let mut steps = 0u64;
    let mut best = f64::INFINITY;
    while steps == 0 || start.elapsed() < time {
        let t = Instant::now();
        step()?;
        best = best.min(t.elapsed().as_secs_f64());
        steps += 1;
    }
    Ok(ImitatorThroughput {
        grad_steps_per_s: steps as f64 / start.elapsed().as_secs_f64(),
        best_grad_steps_per_s: 1.0 / best,
        grad_steps: steps,
        batch_episodes: bc.batch_episodes,
        episode_length: horizon,
        gru: rc.gru,
        embed: rc.embed,
    })
}
