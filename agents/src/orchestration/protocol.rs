//! The evaluation protocol every reported score follows (docs/design.md §6): the fixed
//! evaluation seeds, and the random and expert references a return is normalised by,
//! `(return − random) / (expert − random)`. Benches and the Python package share it, so a
//! score computed outside a bench sits beside the committed tables.

use crate::acting::eval::{run_lockstep, EvalSet};
use crate::acting::policy::ExpertPolicy;
use crate::bandit::truth::return_at_best_arm_rate;
use crate::Result;
use envs::{BanditParams, EnvKind, EnvOptions, EpisodeResult};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// What a normalised score is measured against, on one environment and evaluation set.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct References {
    /// Mean return of the uniformly random policy.
    pub random_return: f64,
    /// Mean return of the expert.
    pub expert_return: f64,
    /// The expert's mean episode metric.
    pub expert_metric: f64,
}

impl References {
    /// The normalised score of an episode return: 0 is the random policy, 1 the expert.
    pub fn normalize(&self, ret: f64) -> f64 {
        (ret - self.random_return) / (self.expert_return - self.random_return)
    }
}

/// The references on the first `episodes` seeds of the evaluation set `set` of `kind` built with `options`
/// (a bench passes its plan's options, its budget's horizon filled in). The bandit's are
/// exact expectations; on the robots both policies run the seeds in one lockstep batch,
/// the random one drawing from a generator seeded with the first evaluation seed.
pub fn references(
    kind: EnvKind,
    options: &EnvOptions,
    set: EvalSet,
    episodes: usize,
    expert: &dyn ExpertPolicy,
) -> Result<References> {
    if kind == EnvKind::Bandit {
        let params = BanditParams::default();
        return Ok(References {
            random_return: return_at_best_arm_rate(&params, 1.0 / params.arms as f64),
            expert_return: return_at_best_arm_rate(&params, params.expert_p_good),
            expert_metric: params.expert_p_good,
        });
    }
    let seeds = set.seeds(episodes);
    let space = kind.spec(options)?.action_space.clone();
    let mut rng = ChaCha8Rng::seed_from_u64(set.seed(0));
    let random = run_lockstep(kind, options, &seeds, |obs, _| {
        Ok(obs.iter().map(|_| space.sample_owned(&mut rng)).collect())
    })?;
    let mut rng = ChaCha8Rng::seed_from_u64(set.seed(0));
    let by_expert = run_lockstep(kind, options, &seeds, |obs, _| expert.act(obs, &mut rng))?;
    let mean = |v: &[EpisodeResult], f: fn(&EpisodeResult) -> f64| v.iter().map(f).sum::<f64>() / v.len().max(1) as f64;
    Ok(References {
        random_return: mean(&random, |e| e.ret),
        expert_return: mean(&by_expert, |e| e.ret),
        expert_metric: mean(&by_expert, |e| e.metric),
    })
}
