//! PPO learns a small continuous-control task past a return bar.

use agents::algorithms::ppo::{PpoConfig, PpoTrainer};
use envs::{Action, ActionSpace, Env, EnvError, EnvSpec, Observation, Step};

/// A point on a line must move to a target: x' = x + 0.2·a, reward −|x' − target|.
struct Reach {
    spec: EnvSpec,
    x: f64,
    target: f64,
    t: usize,
}

impl Reach {
    fn new() -> Reach {
        let spec = EnvSpec {
            name: "reach",
            expert_obs_dim: 2,
            imitator_obs_dim: 1,
            action_dim: 1,
            action_space: ActionSpace::Box {
                low: vec![-1.0],
                high: vec![1.0],
            },
            horizon: 20,
            frame_skip: 1,
            latent_dim: 1,
            metric_name: "final distance",
            obs_groups: &[("state", 1)],
        };
        Reach {
            spec,
            x: 0.0,
            target: 0.0,
            t: 0,
        }
    }
    fn obs(&self) -> Observation {
        Observation {
            expert: vec![self.x, self.target],
            imitator: vec![self.x],
        }
    }
}

impl Env for Reach {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError> {
        self.target = (seed % 1000) as f64 / 500.0 - 1.0;
        self.x = 0.0;
        self.t = 0;
        Ok(self.obs())
    }
    fn step(&mut self, action: Action<'_>) -> Result<Step, EnvError> {
        let Action::Continuous(a) = action else {
            return Err(EnvError::ActionKind {
                env: "reach",
                expected: "continuous",
                got: "discrete",
            });
        };
        self.x += 0.2 * a[0].clamp(-1.0, 1.0);
        self.t += 1;
        Ok(Step {
            obs: self.obs(),
            reward: -(self.x - self.target).abs(),
            done: self.t >= 20,
        })
    }
    fn latent(&self) -> Vec<f64> {
        vec![self.target]
    }
    fn metric(&self) -> f64 {
        (self.x - self.target).abs()
    }
    fn t(&self) -> usize {
        self.t
    }
}

#[test]
fn ppo_learns_to_reach_a_visible_target() {
    agents::configure_threads(0);
    let config = PpoConfig {
        num_envs: 16,
        hidden: vec![32, 32],
        epochs: 8,
        minibatch_size: 80,
        gamma: 0.9,
        gae_lambda: 0.95,
        clip: 0.2,
        ent_coef: 0.0,
        vf_coef: 0.5,
        max_grad_norm: 0.5,
        lr: 3e-3,
        lr_decay: false,
        init_log_std: -0.5,
        normalize_reward: false,
        total_steps: 16 * 20 * 60,
    };
    let envs: Vec<Box<dyn Env>> = (0..16).map(|_| Box::new(Reach::new()) as Box<dyn Env>).collect();
    let mut trainer = PpoTrainer::with_envs(envs, config, 3).unwrap();
    let first = trainer.iterate().unwrap();
    let mut last = first.clone();
    while !trainer.done() {
        last = trainer.iterate().unwrap();
    }
    // Standing still scores about −10 (mean |target| = 0.5 over 20 steps); moving to the
    // target and staying there about −2.
    assert!(
        first.mean_return < -6.0,
        "initial policy is poor: {}",
        first.mean_return
    );
    assert!(
        last.mean_return > -3.5,
        "PPO did not learn: {} → {}",
        first.mean_return,
        last.mean_return
    );
    assert!(last.mean_metric < 0.15, "final distance {}", last.mean_metric);
}
