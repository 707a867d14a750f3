//! `bandit`: the five-armed confounded bandit, whose optimal imitators are known exactly.
//!
//! θ (the good arm) is drawn uniformly. The state is binary: pulling the good arm makes the
//! next state 1 with probability 0.75, any other arm with 0.25; the reward is the next
//! state. The expert pulls θ with probability 0.6 and every other arm with 0.1. Arms are
//! 0-based here (θ ∈ {0..4}); the paper counts them 1..5.

use crate::{Action, ActionSpace, Env, EnvError, EnvSpec, Observation, Step};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const NAME: &str = "bandit";

/// Parameters of `bandit`; the defaults are the paper's.
#[derive(Debug, Clone, PartialEq)]
pub struct BanditParams {
    pub arms: usize,
    pub horizon: usize,
    /// P(s' = 1 | a = θ).
    pub p_good: f64,
    /// P(s' = 1 | a ≠ θ).
    pub p_bad: f64,
    /// Probability with which the expert pulls θ; the rest is shared by the other arms.
    pub expert_p_good: f64,
}

impl Default for BanditParams {
    fn default() -> Self {
        BanditParams {
            arms: 5,
            horizon: 100,
            p_good: 0.75,
            p_bad: 0.25,
            expert_p_good: 0.6,
        }
    }
}

impl BanditParams {
    /// The expert's action distribution given θ.
    pub fn expert_probs(&self, theta: usize) -> Vec<f64> {
        let other = (1.0 - self.expert_p_good) / (self.arms - 1) as f64;
        (0..self.arms)
            .map(|a| if a == theta { self.expert_p_good } else { other })
            .collect()
    }

    /// P(s' = 1 | a, θ).
    pub fn p_next_one(&self, action: usize, theta: usize) -> f64 {
        if action == theta {
            self.p_good
        } else {
            self.p_bad
        }
    }
}

pub struct Bandit {
    params: BanditParams,
    spec: EnvSpec,
    rng: ChaCha8Rng,
    theta: usize,
    state: u8,
    t: usize,
    good_pulls: usize,
    running: bool,
}

impl Bandit {
    pub fn new(params: BanditParams) -> Result<Self, EnvError> {
        let bad = |detail: String| Err(EnvError::BadParameter { env: NAME, detail });
        if params.arms < 2 || params.horizon == 0 {
            return bad("need at least 2 arms and a positive horizon".into());
        }
        let probs = [params.p_good, params.p_bad, params.expert_p_good];
        if probs.iter().any(|p| !(0.0..=1.0).contains(p)) {
            return bad(format!("probabilities {probs:?} must lie in [0, 1]"));
        }
        let spec = EnvSpec {
            name: NAME,
            expert_obs_dim: 1 + params.arms,
            imitator_obs_dim: 1,
            action_dim: params.arms,
            action_space: ActionSpace::Discrete { n: params.arms },
            horizon: params.horizon,
            frame_skip: 1,
            latent_dim: params.arms,
            metric_name: "best-arm rate",
            obs_groups: &[("state", 1)],
        };
        Ok(Bandit {
            params,
            spec,
            rng: ChaCha8Rng::seed_from_u64(0),
            theta: 0,
            state: 0,
            t: 0,
            good_pulls: 0,
            running: false,
        })
    }

    pub fn params(&self) -> &BanditParams {
        &self.params
    }

    /// The good arm of the current episode (0-based).
    pub fn theta(&self) -> usize {
        self.theta
    }

    fn observe(&self) -> Observation {
        let s = f64::from(self.state);
        let mut expert = vec![0.0; 1 + self.params.arms];
        expert[0] = s;
        expert[1 + self.theta] = 1.0;
        Observation {
            expert,
            imitator: vec![s],
        }
    }
}

impl Env for Bandit {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError> {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.theta = self.rng.random_range(0..self.params.arms);
        self.state = 0;
        self.t = 0;
        self.good_pulls = 0;
        self.running = true;
        Ok(self.observe())
    }

    fn step(&mut self, action: Action<'_>) -> Result<Step, EnvError> {
        if !self.running {
            return Err(EnvError::NotRunning { env: NAME });
        }
        let arm = match action {
            Action::Discrete(a) => a,
            Action::Continuous(_) => {
                return Err(EnvError::ActionKind {
                    env: NAME,
                    expected: "discrete",
                    got: "continuous",
                })
            }
        };
        if arm >= self.params.arms {
            return Err(EnvError::ArmOutOfRange {
                env: NAME,
                arm,
                arms: self.params.arms,
            });
        }
        let p = self.params.p_next_one(arm, self.theta);
        self.state = u8::from(self.rng.random::<f64>() < p);
        self.good_pulls += usize::from(arm == self.theta);
        self.t += 1;
        let done = self.t >= self.params.horizon;
        self.running = !done;
        Ok(Step {
            obs: self.observe(),
            reward: f64::from(self.state),
            done,
        })
    }

    fn latent(&self) -> Vec<f64> {
        let mut one_hot = vec![0.0; self.params.arms];
        one_hot[self.theta] = 1.0;
        one_hot
    }

    fn metric(&self) -> f64 {
        if self.t == 0 {
            f64::NAN
        } else {
            self.good_pulls as f64 / self.t as f64
        }
    }

    fn t(&self) -> usize {
        self.t
    }
}
