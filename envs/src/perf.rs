//! Environment throughput against the physical limit: bare `mj_step` × frame skip on the
//! same model, measured in the same run with the same actions.

use crate::{Action, Env, EnvError, EnvKind, EnvOptions, EnvSpec, VecEnv};
use mujoco_sys::Data;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Serialize)]
pub struct EnvThroughput {
    /// One environment on one core, through the `Env` trait.
    pub env_steps_per_s: f64,
    /// `frame_skip` bare `mj_step` calls per env step, one core.
    pub raw_env_steps_per_s: f64,
    /// A `VecEnv` of `vec_envs` environments stepped on all `threads` cores.
    pub env_steps_per_s_all_cores: f64,
    /// env / raw on one core (1.0 = no overhead): the median over rounds of the ratio of
    /// back-to-back env and raw measurements.
    pub env_over_raw: f64,
    pub threads: usize,
    pub vec_envs: usize,
}

const ACTIONS: usize = 1024;

/// The batch the all-cores rate is measured on: the learners' lockstep batches (the
/// halfcheetah expert's PPO, GAIL, DAgger's and the deconfounded imitator's rounds) are 16.
const VEC_ENVS: usize = 16;

fn random_actions(dim: usize) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5EED);
    (0..ACTIONS)
        .map(|_| (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect())
        .collect()
}

/// Steps `env` with the cyclic action list for `time`, resetting at the horizon.
fn env_rate(env: &mut dyn Env, actions: &[Vec<f64>], time: Duration) -> Result<f64, EnvError> {
    env.reset(0)?;
    let (mut steps, mut episodes) = (0usize, 0u64);
    let start = Instant::now();
    while start.elapsed() < time {
        if env.step(Action::Continuous(&actions[steps % ACTIONS]))?.done {
            episodes += 1;
            env.reset(episodes)?;
        }
        steps += 1;
    }
    Ok(steps as f64 / start.elapsed().as_secs_f64())
}

/// The same loop with nothing but `ctrl` writes and `mj_step`. Episodes start from the
/// environment's own reset states, so both loops simulate the same trajectories.
fn raw_rate(
    data: &mut Data,
    states: &mut dyn Env,
    spec: &EnvSpec,
    actions: &[Vec<f64>],
    time: Duration,
) -> Result<f64, EnvError> {
    let mut episodes = 0u64;
    let mut start_episode = |data: &mut Data, seed: u64| -> Result<(), EnvError> {
        states.reset(seed)?;
        let start = states.physics().ok_or(EnvError::BadParameter {
            env: spec.name,
            detail: "not a MuJoCo environment".into(),
        })?;
        data.reset();
        data.qpos_mut().copy_from_slice(start.qpos());
        data.qvel_mut().copy_from_slice(start.qvel());
        Ok(())
    };
    start_episode(data, 0)?;
    let mut steps = 0usize;
    let start = Instant::now();
    while start.elapsed() < time {
        data.ctrl_mut().copy_from_slice(&actions[steps % ACTIONS]);
        for _ in 0..spec.frame_skip {
            data.step();
        }
        steps += 1;
        if steps.is_multiple_of(spec.horizon) {
            episodes += 1;
            start_episode(data, episodes)?;
        }
    }
    Ok(steps as f64 / start.elapsed().as_secs_f64())
}

fn vec_rate(vec_env: &mut VecEnv, actions: &[Vec<f64>], time: Duration) -> Result<f64, EnvError> {
    let n = vec_env.len();
    let mut seeds: Vec<u64> = (0..n as u64).collect();
    vec_env.reset(&seeds)?;
    let mut batches = 0usize;
    let start = Instant::now();
    while start.elapsed() < time {
        let batch: Vec<Action> = (0..n)
            .map(|i| Action::Continuous(&actions[(batches + 37 * i) % ACTIONS]))
            .collect();
        let results = vec_env.step(&batch);
        for (i, r) in results.into_iter().enumerate() {
            if r?.done {
                seeds[i] += n as u64;
                vec_env.envs_mut()[i].reset(seeds[i])?;
            }
        }
        batches += 1;
    }
    Ok((batches * n) as f64 / start.elapsed().as_secs_f64())
}

/// Measures a MuJoCo environment for about `budget` in total. The env, raw and batch loops
/// run back to back in many short rounds; rates are the best round of each (the least
/// disturbed by other work on a shared machine), so the one-core and all-cores rates are
/// taken alike, and env/raw is the median of the per-round ratios, so slow drifts in
/// machine speed cancel.
pub fn measure_env(kind: EnvKind, budget: Duration) -> Result<EnvThroughput, EnvError> {
    let mut env = kind.make(&EnvOptions::default())?;
    let spec = env.spec().clone();
    let model = match env.physics() {
        Some(d) => d.model().clone(),
        None => {
            return Err(EnvError::BadParameter {
                env: spec.name,
                detail: "not a MuJoCo environment".into(),
            })
        }
    };
    let actions = random_actions(spec.action_dim);
    let mut data = Data::new(&model);
    let mut states = kind.make(&EnvOptions::default())?;
    let threads = rayon::current_num_threads();
    let envs = (0..VEC_ENVS)
        .map(|_| kind.make(&EnvOptions::default()))
        .collect::<Result<_, _>>()?;
    let mut vec_env = VecEnv::new(envs);
    // One round: env, raw and the batch, each for `slot`, in a rotating order so that none
    // always gets the warmer cache; all three rates are the best round of each.
    let rounds = 12;
    let slot = budget.mul_f64(1.0 / (3 * rounds) as f64);
    let (mut best_env, mut best_raw, mut best_all) = (0.0f64, 0.0f64, 0.0f64);
    let mut ratios = Vec::with_capacity(rounds);
    for round in 0..rounds {
        let (mut e, mut r) = (0.0, 0.0);
        for part in 0..3 {
            match (round + part) % 3 {
                0 => e = env_rate(env.as_mut(), &actions, slot)?,
                1 => r = raw_rate(&mut data, states.as_mut(), &spec, &actions, slot)?,
                _ => best_all = best_all.max(vec_rate(&mut vec_env, &actions, slot)?),
            }
        }
        best_env = best_env.max(e);
        best_raw = best_raw.max(r);
        ratios.push(e / r);
    }
    ratios.sort_by(f64::total_cmp);
    let median_ratio = (ratios[rounds / 2 - 1] + ratios[rounds / 2]) / 2.0;
    Ok(EnvThroughput {
        env_steps_per_s: best_env,
        raw_env_steps_per_s: best_raw,
        env_steps_per_s_all_cores: best_all,
        env_over_raw: median_ratio,
        threads,
        vec_envs: VEC_ENVS,
    })
}
