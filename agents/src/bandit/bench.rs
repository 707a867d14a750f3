//! The bandit benchmark: each learner's per-step best-arm probability on its own rollouts
//! and along expert trajectories, against the exact conditional and interventional
//! answers (the paper's Figure 7.4).

use crate::acting::eval::EVAL_SEED_BASE;
use crate::bandit::truth::{best_arm_curves, BanditExpert, BestArmCurves};
use crate::orchestration::learners::{budget, train, Algo};
use crate::orchestration::presets::Preset;
use crate::Result;
use envs::{BanditParams, EnvKind, EnvOptions};
use std::time::Instant;

/// One (learner, seed) cell: its best-arm curves on the fixed evaluation seeds and the
/// training wall time.
pub fn run_cell(algo: Algo, preset: Preset, seed: u64) -> Result<(BestArmCurves, f64)> {
    let start = Instant::now();
    let expert = BanditExpert(BanditParams::default());
    let b = budget(EnvKind::Bandit, preset);
    let trained = train(
        EnvKind::Bandit,
        algo,
        &b,
        &EnvOptions::default(),
        seed,
        &expert,
        &mut |_| {},
    )?;
    let eval = b.eval_episodes as u64;
    let curves = best_arm_curves(|b| trained.imitator.actor(b), eval, EVAL_SEED_BASE)?;
    Ok((curves, start.elapsed().as_secs_f64()))
}

/// Expected episode return of a policy that pulls the good arm with probability `p`
/// at every step: used for the random (p = 1/arms) and expert references.
pub fn return_at_best_arm_rate(params: &BanditParams, p: f64) -> f64 {
    params.horizon as f64 * (p * params.p_good + (1.0 - p) * params.p_bad)
}
