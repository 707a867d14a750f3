//! `ant-goal`: the Ant must walk to a hidden goal θ drawn uniformly on a disk of radius 10.
//!
//! The imitator sees a noisy distance and heading to the goal, the expert the goal itself.

use crate::sim::{cached_model, Sim};
use crate::{Action, Data, Env, EnvError, EnvSpec, MjError, Model, Observation, Step};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::f64::consts::TAU;
use std::sync::{Arc, OnceLock};

const NAME: &str = "ant-goal";
const XML: &str = include_str!("../assets/ant.xml");
/// qpos (15) ⊕ qvel (14) ⊕ clipped cfrc_ext of the 14 bodies (84).
const BASE_DIM: usize = 15 + 14 + 14 * 6;
/// Weight of the contact cost Σ clip(cfrc_ext, −1, 1)².
const CONTACT_COST: f64 = 0.5e-3;
/// Where the clipped contact forces sit in the base observation.
const CONTACT_OBS: std::ops::Range<usize> = 29..BASE_DIM;

/// Parameters of `ant-goal`; the defaults are the paper's.
#[derive(Debug, Clone, PartialEq)]
pub struct AntParams {
    pub horizon: usize,
    /// Standard deviation of the Gaussian noise on the indicator's distance and heading.
    pub indicator_std: f64,
    pub goal_radius: f64,
    pub frame_skip: usize,
}

impl Default for AntParams {
    fn default() -> Self {
        AntParams {
            horizon: 200,
            indicator_std: 0.1,
            goal_radius: 10.0,
            frame_skip: 5,
        }
    }
}

/// Reward of one step: −‖xy − goal‖₁ − 0.5·10⁻³·Σ clip(cfrc_ext, −1, 1)².
pub fn ant_reward(xy: [f64; 2], goal: [f64; 2], clipped_cfrc_ext: &[f64]) -> f64 {
    let distance_l1 = (xy[0] - goal[0]).abs() + (xy[1] - goal[1]).abs();
    -distance_l1 - CONTACT_COST * clipped_cfrc_ext.iter().map(|f| f * f).sum::<f64>()
}

pub struct AntGoal {
    params: AntParams,
    spec: EnvSpec,
    sim: Sim,
    rng: ChaCha8Rng,
    noise: Normal<f64>,
    goal: [f64; 2],
    indicator: [f64; 2],
    t: usize,
    running: bool,
}

impl AntGoal {
    pub fn model() -> Result<Arc<Model>, MjError> {
        static MODEL: OnceLock<Result<Arc<Model>, MjError>> = OnceLock::new();
        cached_model(&MODEL, XML)
    }

    pub fn new(params: AntParams) -> Result<Self, EnvError> {
        let bad = |detail: String| Err(EnvError::BadParameter { env: NAME, detail });
        if params.horizon == 0 || params.frame_skip == 0 {
            return bad("horizon and frame skip must be positive".into());
        }
        let std_ok = params.indicator_std >= 0.0;
        let Some(noise) = Normal::new(0.0, params.indicator_std).ok().filter(|_| std_ok) else {
            return bad(format!(
                "indicator noise std {} must be finite and ≥ 0",
                params.indicator_std
            ));
        };
        if !(params.goal_radius.is_finite() && params.goal_radius > 0.0) {
            return bad(format!("goal radius {} must be positive", params.goal_radius));
        }
        let sim = Sim::new(NAME, &Self::model()?, params.frame_skip);
        let spec = EnvSpec {
            name: NAME,
            expert_obs_dim: BASE_DIM + 2,
            imitator_obs_dim: BASE_DIM + 2,
            action_dim: sim.action_ranges().len(),
            action_space: sim.action_space(),
            horizon: params.horizon,
            frame_skip: params.frame_skip,
            latent_dim: 2,
            metric_name: "final distance to the goal",
        };
        Ok(AntGoal {
            params,
            spec,
            sim,
            rng: ChaCha8Rng::seed_from_u64(0),
            noise,
            goal: [0.0; 2],
            indicator: [1.0, 1.0],
            t: 0,
            running: false,
        })
    }

    /// Torso position in the plane (the free joint's x, y).
    pub fn torso_xy(&self) -> [f64; 2] {
        let q = self.sim.data.qpos();
        [q[0], q[1]]
    }

    /// Overrides the goal for the current episode (analysis and tests).
    pub fn set_goal(&mut self, goal: [f64; 2]) {
        self.goal = goal;
    }

    /// Sets the physical state exactly (analysis and tests); contact forces are recomputed.
    pub fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<(), EnvError> {
        self.sim.set_state(qpos, qvel)?;
        self.sim.data.rne_post_constraint();
        Ok(())
    }

    fn observe(&self) -> Observation {
        let d = &self.sim.data;
        let mut imitator = Vec::with_capacity(BASE_DIM + 2);
        imitator.extend_from_slice(d.qpos());
        imitator.extend_from_slice(d.qvel());
        imitator.extend(d.cfrc_ext().iter().flatten().map(|f| f.clamp(-1.0, 1.0)));
        let mut expert = Vec::with_capacity(BASE_DIM + 2);
        expert.extend_from_slice(&imitator);
        expert.extend_from_slice(&self.goal);
        imitator.extend_from_slice(&self.indicator);
        Observation { expert, imitator }
    }
}

impl Env for AntGoal {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError> {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        // Uniform on the disk: the radius goes as √U so that area, not radius, is uniform.
        let angle = self.rng.random_range(0.0..TAU);
        let radius = self.params.goal_radius * self.rng.random::<f64>().sqrt();
        self.goal = [radius * angle.cos(), radius * angle.sin()];
        self.sim.reset_noisy(&mut self.rng, 0.1, 0.1);
        self.sim.data.rne_post_constraint();
        self.indicator = [1.0, 1.0];
        self.t = 0;
        self.running = true;
        Ok(self.observe())
    }

    fn step(&mut self, action: Action<'_>) -> Result<Step, EnvError> {
        if !self.running {
            return Err(EnvError::NotRunning { env: NAME });
        }
        if let Err(e) = self.sim.step(action, self.t) {
            if matches!(e, EnvError::Diverged { .. }) {
                self.running = false;
            }
            return Err(e);
        }
        // cfrc_ext is only filled by the post-constraint pass, not by mj_step.
        self.sim.data.rne_post_constraint();
        self.t += 1;
        let xy = self.torso_xy();
        let (dx, dy) = (self.goal[0] - xy[0], self.goal[1] - xy[1]);
        let distance_noise = self.noise.sample(&mut self.rng);
        let heading_noise = self.noise.sample(&mut self.rng);
        self.indicator = [dx.hypot(dy) + distance_noise, dy.atan2(dx) + heading_noise];

        let obs = self.observe();
        let reward = ant_reward(xy, self.goal, &obs.imitator[CONTACT_OBS]);
        let done = self.t >= self.params.horizon;
        self.running = !done;
        Ok(Step { obs, reward, done })
    }

    fn latent(&self) -> Vec<f64> {
        self.goal.to_vec()
    }

    fn metric(&self) -> f64 {
        let xy = self.torso_xy();
        (xy[0] - self.goal[0]).hypot(xy[1] - self.goal[1])
    }

    fn t(&self) -> usize {
        self.t
    }

    fn physics(&self) -> Option<&Data> {
        Some(&self.sim.data)
    }
}
