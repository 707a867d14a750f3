//! N environments stepped in lockstep across cores.
//!
//! Each environment owns its state and random stream, so a parallel step gives exactly
//! the results of stepping the environments one by one, however the work is split.
//!
//! How the work is split was chosen by measurement (`envs/examples/scaling.rs`, 2 cores,
//! 16 envs; docs/performance.md). Threads that each keep their own envs reach 1.93–2.0×
//! the one-core rate; rayon's work-stealing `par_iter_mut` from the main thread reached
//! 1.81–1.87×. A fixed split, the calling thread taking the first share and a helper
//! thread of this batch's own the next, keeps every env on one core's cache and reached
//! 1.87–1.88×: a little better on halfcheetah-speed, the same on ant-goal. What is left
//! is the lockstep itself, each batch waiting for its slowest env. Inside rayon's pool (a
//! bench trains two cells at once, one per worker) the other core is busy with another
//! cell, so stepping there stays with rayon, which leaves a busy core alone. A batch too
//! cheap to be worth a hand-off (the bandit: 16 steps take about a microsecond) is
//! stepped on the calling thread: a parallel step of it cost 17× the sequential one. The
//! first step decides, not the first reset: resets cost a fraction of a step, and four
//! halfcheetah envs, whose steps are worth splitting, reset in less than the threshold.

use crate::{Action, Env, EnvError, EnvSpec, Observation, Step};
use rayon::prelude::*;
use std::time::{Duration, Instant};

/// A batch that takes less than this on one thread is not worth splitting.
const WORTH_SPLITTING: Duration = Duration::from_micros(40);

pub struct VecEnv {
    envs: Vec<Box<dyn Env>>,
    /// Helper threads for steps called from outside rayon's pool (made at the first step
    /// that is worth splitting).
    helpers: Option<rayon::ThreadPool>,
    /// Whether a batch is worth splitting, measured on the first step.
    split: Option<bool>,
}

impl VecEnv {
    /// Wraps environments of one kind.
    pub fn new(envs: Vec<Box<dyn Env>>) -> Self {
        VecEnv {
            envs,
            helpers: None,
            split: None,
        }
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    pub fn spec(&self) -> Option<&EnvSpec> {
        self.envs.first().map(|e| e.spec())
    }

    pub fn envs(&self) -> &[Box<dyn Env>] {
        &self.envs
    }

    pub fn envs_mut(&mut self) -> &mut [Box<dyn Env>] {
        &mut self.envs
    }

    /// Resets environment i with `seeds[i]`.
    pub fn reset(&mut self, seeds: &[u64]) -> Result<Vec<Observation>, EnvError> {
        assert_eq!(seeds.len(), self.envs.len(), "one seed per environment");
        self.each(seeds, false, |env, &seed| env.reset(seed))
            .into_iter()
            .collect()
    }

    /// Steps environment i with `actions[i]`, all in parallel; each result is that env's own.
    pub fn step(&mut self, actions: &[Action<'_>]) -> Vec<Result<Step, EnvError>> {
        assert_eq!(actions.len(), self.envs.len(), "one action per environment");
        self.each(actions, true, |env, &action| env.step(action))
    }

    /// `f(env i, &inputs[i])` for every i, split across the cores as the module explains;
    /// a first call that `decides` is timed on this thread to choose for the rest.
    fn each<I: Sync, T: Send>(
        &mut self,
        inputs: &[I],
        decides: bool,
        f: impl Fn(&mut Box<dyn Env>, &I) -> T + Sync,
    ) -> Vec<T> {
        let threads = rayon::current_num_threads().min(self.envs.len());
        let split = match self.split {
            Some(split) => split,
            None if threads <= 1 || !decides => false,
            None => {
                // Time one batch on this thread and decide for the rest.
                let start = Instant::now();
                let out = self.envs.iter_mut().zip(inputs).map(|(e, i)| f(e, i)).collect();
                self.split = Some(start.elapsed() >= WORTH_SPLITTING);
                return out;
            }
        };
        if !split || threads <= 1 {
            return self.envs.iter_mut().zip(inputs).map(|(e, i)| f(e, i)).collect();
        }
        if rayon::current_thread_index().is_some() {
            return self.envs.par_iter_mut().zip(inputs).map(|(e, i)| f(e, i)).collect();
        }
        let helpers = match &self.helpers {
            Some(pool) => pool,
            None => match rayon::ThreadPoolBuilder::new()
                .num_threads(threads - 1)
                .thread_name(|i| format!("vec-env-{i}"))
                .build()
            {
                Ok(pool) => self.helpers.insert(pool),
                // No thread to be had: step here, as a one-core machine would.
                Err(_) => {
                    self.split = Some(false);
                    return self.envs.iter_mut().zip(inputs).map(|(e, i)| f(e, i)).collect();
                }
            },
        };
        let share = self.envs.len().div_ceil(threads);
        let mut out: Vec<Option<T>> = (0..self.envs.len()).map(|_| None).collect();
        let f = &f;
        let run = move |envs: &mut [Box<dyn Env>], inputs: &[I], out: &mut [Option<T>]| {
            for ((e, i), o) in envs.iter_mut().zip(inputs).zip(out) {
                *o = Some(f(e, i));
            }
        };
        helpers.in_place_scope(|s| {
            let mut shares = self
                .envs
                .chunks_mut(share)
                .zip(inputs.chunks(share))
                .zip(out.chunks_mut(share));
            let own = shares.next();
            for ((envs, inputs), out) in shares {
                s.spawn(move |_| run(envs, inputs, out));
            }
            if let Some(((envs, inputs), out)) = own {
                run(envs, inputs, out);
            }
        });
        out.into_iter().flatten().collect()
    }
}
