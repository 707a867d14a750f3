//! `halfcheetah-speed`: HalfCheetah that must run at a hidden target speed θ ~ U(0, 3) m/s.
//!
//! The imitator sees a noisy sign of (v − θ), the expert sees θ itself.

use crate::sim::{cached_model, Sim};
use crate::{Action, Data, Env, EnvError, EnvSpec, MjError, Model, Observation, Step};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::{Arc, OnceLock};

const NAME: &str = "halfcheetah-speed";
const XML: &str = include_str!("../assets/halfcheetah.xml");
const BASE_DIM: usize = 17;

/// Parameters of `halfcheetah-speed`; the defaults are the paper's.
#[derive(Debug, Clone, PartialEq)]
pub struct HalfCheetahParams {
    pub horizon: usize,
    /// Probability that the speed indicator is replaced by a uniformly random sign.
    /// This noise is what makes naive behavioural cloning fail.
    pub indicator_noise: f64,
    /// θ is drawn uniformly from `[min, max)`.
    pub target_speed: (f64, f64),
    pub frame_skip: usize,
    /// Weight of Σa² in the reward.
    pub ctrl_cost: f64,
    /// The metric averages |v − θ| over steps after this one (clamped to half the horizon).
    pub metric_after: usize,
}

impl Default for HalfCheetahParams {
    fn default() -> Self {
        HalfCheetahParams {
            horizon: 1000,
            indicator_noise: 0.2,
            target_speed: (0.0, 3.0),
            frame_skip: 5,
            ctrl_cost: 0.05,
            metric_after: 50,
        }
    }
}

/// Reward of one step: −|v − θ| − c·Σa².
pub fn halfcheetah_reward(speed: f64, target: f64, action: &[f64], ctrl_cost: f64) -> f64 {
    -(speed - target).abs() - ctrl_cost * action.iter().map(|a| a * a).sum::<f64>()
}

pub struct HalfCheetahSpeed {
    params: HalfCheetahParams,
    spec: EnvSpec,
    sim: Sim,
    rng: ChaCha8Rng,
    target: f64,
    indicator: f64,
    speed: f64,
    t: usize,
    running: bool,
    error_sum: f64,
    error_n: usize,
}

impl HalfCheetahSpeed {
    pub fn model() -> Result<Arc<Model>, MjError> {
        static MODEL: OnceLock<Result<Arc<Model>, MjError>> = OnceLock::new();
        cached_model(&MODEL, XML)
    }

    pub fn new(params: HalfCheetahParams) -> Result<Self, EnvError> {
        let bad = |detail: String| Err(EnvError::BadParameter { env: NAME, detail });
        if params.horizon == 0 || params.frame_skip == 0 {
            return bad("horizon and frame skip must be positive".into());
        }
        if !(0.0..=1.0).contains(&params.indicator_noise) {
            return bad(format!(
                "indicator noise {:?} is not a probability",
                params.indicator_noise
            ));
        }
        let (lo, hi) = params.target_speed;
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return bad(format!("target speed range [{lo:?}, {hi:?}) is empty"));
        }
        let sim = Sim::new(NAME, &Self::model()?, params.frame_skip);
        let spec = EnvSpec {
            name: NAME,
            expert_obs_dim: BASE_DIM + 2,
            imitator_obs_dim: BASE_DIM + 1,
            action_dim: sim.action_ranges().len(),
            action_space: sim.action_space(),
            horizon: params.horizon,
            frame_skip: params.frame_skip,
            latent_dim: 1,
            metric_name: "mean |v - target| after step 50",
            obs_groups: &[("body", BASE_DIM), ("indicator", 1)],
        };
        Ok(HalfCheetahSpeed {
            params,
            spec,
            sim,
            rng: ChaCha8Rng::seed_from_u64(0),
            target: 0.0,
            indicator: -1.0,
            speed: 0.0,
            t: 0,
            running: false,
            error_sum: 0.0,
            error_n: 0,
        })
    }

    /// Forward speed of the torso over the last step (m/s).
    pub fn speed(&self) -> f64 {
        self.speed
    }

    /// Overrides θ for the current episode (analysis and tests).
    pub fn set_target_speed(&mut self, target: f64) {
        self.target = target;
    }

    /// The forward displacement Δx of one step taken with `action` from the state whose
    /// qpos without x is `qpos_tail` and whose qvel is `qvel`: what an imitator observes of
    /// a step. x does not enter the dynamics (the floor is a plane), so the step is
    /// simulated again from x = 0. This env's episode, θ and indicator are left alone; its
    /// physical state is not.
    pub fn replay_displacement(&mut self, qpos_tail: &[f64], qvel: &[f64], action: &[f64]) -> Result<f64, EnvError> {
        let qpos: Vec<f64> = std::iter::once(0.0).chain(qpos_tail.iter().copied()).collect();
        self.sim.set_state(&qpos, qvel)?;
        self.sim.step(Action::Continuous(action), 0)?;
        Ok(self.sim.data.qpos()[0])
    }

    /// The length of one step in seconds (the physics step times the frame skip).
    pub fn step_seconds(&self) -> f64 {
        self.sim.dt()
    }

    /// Sets the physical state exactly (analysis and tests).
    pub fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<(), EnvError> {
        self.sim.set_state(qpos, qvel)
    }

    fn observe(&self) -> Observation {
        let d = &self.sim.data;
        let mut imitator = Vec::with_capacity(BASE_DIM + 1);
        imitator.extend_from_slice(&d.qpos()[1..]);
        imitator.extend_from_slice(d.qvel());
        imitator.push(self.indicator);
        let mut expert = Vec::with_capacity(BASE_DIM + 2);
        expert.extend_from_slice(&imitator);
        expert.push(self.target);
        Observation { expert, imitator }
    }

    fn metric_start(&self) -> usize {
        self.params.metric_after.min(self.params.horizon / 2)
    }
}

impl Env for HalfCheetahSpeed {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError> {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        let (lo, hi) = self.params.target_speed;
        self.target = self.rng.random_range(lo..hi);
        self.sim.reset_noisy(&mut self.rng, 0.1, 0.1);
        self.indicator = -1.0;
        self.speed = 0.0;
        self.t = 0;
        self.error_sum = 0.0;
        self.error_n = 0;
        self.running = true;
        Ok(self.observe())
    }

    fn step(&mut self, action: Action<'_>) -> Result<Step, EnvError> {
        if !self.running {
            return Err(EnvError::NotRunning { env: NAME });
        }
        let x_before = self.sim.data.qpos()[0];
        if let Err(e) = self.sim.step(action, self.t) {
            if matches!(e, EnvError::Diverged { .. }) {
                self.running = false;
            }
            return Err(e);
        }
        self.t += 1;
        self.speed = (self.sim.data.qpos()[0] - x_before) / self.sim.dt();
        let reward = halfcheetah_reward(self.speed, self.target, &self.sim.action, self.params.ctrl_cost);

        // Always draw both numbers so the random stream does not depend on the outcome.
        let replace = self.rng.random::<f64>() < self.params.indicator_noise;
        let random_sign = if self.rng.random::<bool>() { 1.0 } else { -1.0 };
        let truth = if self.speed > self.target { 1.0 } else { -1.0 };
        self.indicator = if replace { random_sign } else { truth };

        if self.t > self.metric_start() {
            self.error_sum += (self.speed - self.target).abs();
            self.error_n += 1;
        }
        let done = self.t >= self.params.horizon;
        self.running = !done;
        Ok(Step {
            obs: self.observe(),
            reward,
            done,
        })
    }

    fn latent(&self) -> Vec<f64> {
        vec![self.target]
    }

    fn metric(&self) -> f64 {
        if self.error_n == 0 {
            f64::NAN
        } else {
            self.error_sum / self.error_n as f64
        }
    }

    fn t(&self) -> usize {
        self.t
    }

    fn physics(&self) -> Option<&Data> {
        Some(&self.sim.data)
    }
}
