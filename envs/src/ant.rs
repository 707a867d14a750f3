//! `ant-goal`: the Ant must walk to a hidden goal θ drawn uniformly on a disk of radius 10.
//!
//! The expert sees the goal itself; the imitator a noisy indicator of where the goal lies
//! relative to the torso, in one of two encodings ([`AntIndicator`]). The default,
//! `cartesian` with σ = [`CARTESIAN_STD`] m, makes one indicator weak evidence (the goal
//! must be inferred over many steps), which is what a test of confounding needs; `polar`
//! with σ = 0.1 is the paper's, which reveals the goal from a single observation.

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

/// Default noise of the `cartesian` indicator (metres, per coordinate): one indicator then
/// explains about a third of the goal's variance; see `results/ant-goal/NOTES.md`.
pub const CARTESIAN_STD: f64 = 5.0;
/// The paper's noise on the `polar` indicator's distance (m) and heading (rad).
pub const POLAR_STD: f64 = 0.1;

/// How the imitator's indicator encodes the goal relative to the torso (world frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AntIndicator {
    /// The xy vector from torso to goal, each coordinate + N(0, σ²).
    Cartesian,
    /// [distance, heading] + N(0, σ²) each, the paper's. The heading is a raw atan2 angle
    /// that jumps between +π and −π, and at σ = 0.1 one observation reveals the goal.
    Polar,
}

impl AntIndicator {
    pub const ALL: [AntIndicator; 2] = [AntIndicator::Cartesian, AntIndicator::Polar];

    pub fn name(self) -> &'static str {
        match self {
            AntIndicator::Cartesian => "cartesian",
            AntIndicator::Polar => "polar",
        }
    }

    /// The noise σ this encoding has unless one is given.
    pub fn default_std(self) -> f64 {
        match self {
            AntIndicator::Cartesian => CARTESIAN_STD,
            AntIndicator::Polar => POLAR_STD,
        }
    }

    /// The noise-free indicator of the goal offset (dx, dy).
    fn encode(self, dx: f64, dy: f64) -> [f64; 2] {
        match self {
            AntIndicator::Cartesian => [dx, dy],
            AntIndicator::Polar => [dx.hypot(dy), dy.atan2(dx)],
        }
    }
}

impl std::fmt::Display for AntIndicator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for AntIndicator {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        AntIndicator::ALL
            .into_iter()
            .find(|i| i.name() == s)
            .ok_or_else(|| format!("unknown indicator encoding `{s}`; choose cartesian or polar"))
    }
}

/// Parameters of `ant-goal`. The defaults measure confounding (`cartesian`, σ =
/// [`CARTESIAN_STD`]); [`AntParams::paper`] is the paper's environment.
#[derive(Debug, Clone, PartialEq)]
pub struct AntParams {
    pub horizon: usize,
    pub indicator: AntIndicator,
    /// Standard deviation of the Gaussian noise on each of the indicator's two numbers.
    pub indicator_std: f64,
    pub goal_radius: f64,
    pub frame_skip: usize,
}

/// The largest standard deviation of the indicator's noise (m, or rad for the heading).
pub const MAX_INDICATOR_STD: f64 = 1000.0;

impl Default for AntParams {
    fn default() -> Self {
        AntParams {
            horizon: 200,
            indicator: AntIndicator::Cartesian,
            indicator_std: CARTESIAN_STD,
            goal_radius: 10.0,
            frame_skip: 5,
        }
    }
}

impl AntParams {
    /// The paper's environment: the `polar` indicator with σ = 0.1.
    pub fn paper() -> Self {
        AntParams {
            indicator: AntIndicator::Polar,
            indicator_std: POLAR_STD,
            ..Default::default()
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
        // Beyond a kilometre of noise on a goal 10 m away the indicator says nothing, and the
        // observation statistics would overflow the networks' f32.
        let std_ok = (0.0..=MAX_INDICATOR_STD).contains(&params.indicator_std);
        let Some(noise) = Normal::new(0.0, params.indicator_std).ok().filter(|_| std_ok) else {
            return bad(format!(
                "indicator noise std {:?} must be from 0 to {MAX_INDICATOR_STD:?}",
                params.indicator_std
            ));
        };
        if !(params.goal_radius.is_finite() && params.goal_radius > 0.0) {
            return bad(format!("goal radius {:?} must be positive", params.goal_radius));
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
            obs_groups: &[("body", 29), ("contacts", 84), ("indicator", 2)],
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
        let [a, b] = self.params.indicator.encode(dx, dy);
        self.indicator = [
            a + self.noise.sample(&mut self.rng),
            b + self.noise.sample(&mut self.rng),
        ];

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
