//! Evaluation on a fixed set of seeds: every learner is scored on the same latents and
//! initial states (docs/design.md §6). Episodes run in lockstep so that a policy acts on the
//! whole batch at once.

use crate::acting::episode::Episode;
use crate::{AgentError, Result};
use envs::{EnvKind, EnvOptions, EpisodeResult, Observation, OwnedAction, VecEnv};

/// First evaluation seed of the reported set; training never uses seeds from this range.
pub const EVAL_SEED_BASE: u64 = 1_000_000_000;
/// First seed of the validation set, on which budgets and hyperparameters are chosen.
pub const VALIDATION_SEED_BASE: u64 = 1_500_000_000;
/// The most evaluation episodes a set holds: the two sets never overlap.
pub const MAX_EVAL_EPISODES: usize = 1_000_000;

/// Which evaluation episodes score a run. The tables report `report`; every choice of a
/// budget or hyperparameter is made on `validation`, a disjoint set of seeds, so that the
/// reported numbers were never tuned on.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EvalSet {
    #[default]
    Report,
    Validation,
}

impl EvalSet {
    pub fn is_report(&self) -> bool {
        *self == EvalSet::Report
    }
    /// The seed of episode `i` of this set.
    pub fn seed(self, i: u64) -> u64 {
        match self {
            EvalSet::Report => EVAL_SEED_BASE + i,
            EvalSet::Validation => VALIDATION_SEED_BASE + i,
        }
    }
    /// The seeds of the first `episodes` episodes.
    pub fn seeds(self, episodes: usize) -> Vec<u64> {
        (0..episodes as u64).map(|i| self.seed(i)).collect()
    }
    pub fn name(self) -> &'static str {
        match self {
            EvalSet::Report => "report",
            EvalSet::Validation => "validation",
        }
    }
}

impl std::str::FromStr for EvalSet {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "report" => Ok(EvalSet::Report),
            "validation" => Ok(EvalSet::Validation),
            _ => Err(format!("unknown evaluation set `{s}`; choose report or validation")),
        }
    }
}

impl std::fmt::Display for EvalSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The reported evaluation seeds for `episodes` episodes.
pub fn eval_seeds(episodes: usize) -> Vec<u64> {
    EvalSet::Report.seeds(episodes)
}

/// Episodes stepped at once where their count is the user's (`rollout`, `expert eval`):
/// beyond this, memory would grow with the count.
pub const LOCKSTEP_CHUNK: usize = 256;

/// Runs one episode per seed, all in lockstep. `act` gets the current observation of every
/// environment (and the environments themselves, for oracle access to θ) and returns one
/// action per environment.
pub fn run_lockstep<F>(kind: EnvKind, options: &EnvOptions, seeds: &[u64], act: F) -> Result<Vec<EpisodeResult>>
where
    F: FnMut(&[Observation], &VecEnv) -> Result<Vec<OwnedAction>>,
{
    Ok(rollout_lockstep(kind, options, seeds, act)?.results)
}

/// Episodes run in lockstep, as the imitator saw them, with their scores.
pub struct Rollouts {
    pub episodes: Vec<Episode>,
    pub results: Vec<EpisodeResult>,
}

/// [`run_lockstep`] that also records every episode (imitator observations, actions as the
/// policy returned them, θ).
pub fn rollout_lockstep<F>(kind: EnvKind, options: &EnvOptions, seeds: &[u64], mut act: F) -> Result<Rollouts>
where
    F: FnMut(&[Observation], &VecEnv) -> Result<Vec<OwnedAction>>,
{
    let envs = seeds
        .iter()
        .map(|_| kind.make(options))
        .collect::<std::result::Result<Vec<_>, _>>()?;
    let mut vec_env = VecEnv::new(envs);
    let mut obs = vec_env.reset(seeds)?;
    let horizon = vec_env.spec().map_or(0, |s| s.horizon);
    let mut episodes: Vec<Episode> = vec_env
        .envs()
        .iter()
        .map(|e| Episode {
            obs: Vec::with_capacity(horizon),
            actions: Vec::with_capacity(horizon),
            last_obs: Vec::new(),
            latent: e.latent(),
        })
        .collect();
    let mut returns = vec![0.0; seeds.len()];
    for _ in 0..horizon {
        let actions = act(&obs, &vec_env)?;
        if actions.len() != seeds.len() {
            return Err(AgentError::Config(format!(
                "the policy returned {} actions for {} environments",
                actions.len(),
                seeds.len()
            )));
        }
        let borrowed: Vec<_> = actions.iter().map(|a| a.as_action()).collect();
        let steps = vec_env.step(&borrowed);
        for ((i, s), a) in steps.into_iter().enumerate().zip(actions) {
            let s = s?;
            returns[i] += s.reward;
            let e = &mut episodes[i];
            e.obs.push(std::mem::replace(&mut obs[i], s.obs).imitator);
            e.actions.push(a);
        }
    }
    for (e, o) in episodes.iter_mut().zip(obs) {
        e.last_obs = o.imitator;
    }
    let results = vec_env
        .envs()
        .iter()
        .zip(seeds)
        .zip(returns)
        .map(|((env, &seed), ret)| EpisodeResult {
            seed,
            ret,
            length: env.t(),
            metric: env.metric(),
        })
        .collect();
    Ok(Rollouts { episodes, results })
}

/// Mean and standard error of the mean.
pub fn mean_sem(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = values.iter().sum::<f64>() / n;
    if values.len() < 2 {
        return (mean, 0.0);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (var / n).sqrt())
}
