//! N environments stepped in parallel across cores with rayon.
//!
//! Each environment owns its state and random stream, so a parallel step gives exactly
//! the results of stepping the environments one by one.

use crate::{Action, Env, EnvError, EnvSpec, Observation, Step};
use rayon::prelude::*;

pub struct VecEnv {
    envs: Vec<Box<dyn Env>>,
}

impl VecEnv {
    /// Wraps environments of one kind.
    pub fn new(envs: Vec<Box<dyn Env>>) -> Self {
        VecEnv { envs }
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
        self.envs
            .par_iter_mut()
            .zip(seeds)
            .map(|(env, &seed)| env.reset(seed))
            .collect()
    }

    /// Steps environment i with `actions[i]`, all in parallel; each result is that env's own.
    pub fn step(&mut self, actions: &[Action<'_>]) -> Vec<Result<Step, EnvError>> {
        assert_eq!(actions.len(), self.envs.len(), "one action per environment");
        self.envs
            .par_iter_mut()
            .zip(actions)
            .map(|(env, &action)| env.step(action))
            .collect()
    }
}
