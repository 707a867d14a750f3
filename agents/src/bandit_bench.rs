//! The bandit benchmark: each learner's per-step best-arm probability on its own rollouts
//! and along expert trajectories, against the exact conditional and interventional
//! answers (the paper's Figure 7.4).

use crate::bandit_truth::{best_arm_curves, expert_episodes, BestArmCurves, Evidence, ExactBanditImitator};
use crate::dagger::{self, DaggerConfig};
use crate::deconfounded::{DeconfoundedActor, DeconfoundedConfig, DeconfoundedImitator};
use crate::eval::EVAL_SEED_BASE;
use crate::naive_bc::{self, BcConfig};
use crate::oracle_bc::{OracleActor, OracleBc};
use crate::ppo::mix_seed;
use crate::presets::Preset;
use crate::recurrent::{ActionHead, RecurrentActor, RecurrentConfig, RecurrentPolicy};
use crate::Result;
use envs::{Bandit, BanditParams, Env};
use rand_distr::{weighted::WeightedIndex, Distribution};
use std::fmt;
use std::str::FromStr;
use std::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BanditAlgo {
    TrueConditional,
    TrueInterventional,
    OracleBc,
    NaiveBc,
    Dagger,
    Deconfounded,
}

impl BanditAlgo {
    pub const ALL: [BanditAlgo; 6] = [
        BanditAlgo::TrueConditional,
        BanditAlgo::TrueInterventional,
        BanditAlgo::OracleBc,
        BanditAlgo::NaiveBc,
        BanditAlgo::Dagger,
        BanditAlgo::Deconfounded,
    ];

    pub fn name(self) -> &'static str {
        match self {
            BanditAlgo::TrueConditional => "true-conditional",
            BanditAlgo::TrueInterventional => "true-interventional",
            BanditAlgo::OracleBc => "oracle-bc",
            BanditAlgo::NaiveBc => "naive-bc",
            BanditAlgo::Dagger => "dagger",
            BanditAlgo::Deconfounded => "deconfounded",
        }
    }
}

impl fmt::Display for BanditAlgo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for BanditAlgo {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        BanditAlgo::ALL.into_iter().find(|a| a.name() == s).ok_or_else(|| {
            let names: Vec<_> = BanditAlgo::ALL.iter().map(|a| a.name()).collect();
            format!(
                "unknown bandit learner `{s}`; available on the bandit: {}",
                names.join(", ")
            )
        })
    }
}

/// Evaluation episodes per preset.
pub fn eval_episodes(preset: Preset) -> u64 {
    match preset {
        Preset::Smoke => 100,
        Preset::Cpu | Preset::Paper => 1000,
    }
}

/// Demonstrations and the naive-BC budget per preset.
pub fn naive_bc_config(preset: Preset) -> (u64, RecurrentConfig, BcConfig) {
    match preset {
        Preset::Smoke => (
            300,
            RecurrentConfig {
                embed: 16,
                gru: 16,
                head: vec![16],
            },
            BcConfig {
                grad_steps: 40,
                batch_episodes: 16,
                lr: 5e-3,
                weight_decay: 0.0,
                max_grad_norm: 1.0,
            },
        ),
        Preset::Cpu => (
            4000,
            RecurrentConfig {
                embed: 32,
                gru: 32,
                head: vec![32],
            },
            BcConfig {
                grad_steps: 600,
                batch_episodes: 32,
                lr: 3e-3,
                weight_decay: 0.0,
                max_grad_norm: 1.0,
            },
        ),
        // The paper's sizes: GRU 500, MLP 2×128, action embedding 128, 300 × 100 gradient
        // steps on batches of 16 episodes at lr 3·10⁻⁴.
        Preset::Paper => (
            4000,
            RecurrentConfig {
                embed: 128,
                gru: 500,
                head: vec![128, 128],
            },
            BcConfig {
                grad_steps: 30_000,
                batch_episodes: 16,
                lr: 3e-4,
                weight_decay: 0.0,
                max_grad_norm: 1.0,
            },
        ),
    }
}

/// DAgger rounds per preset; each round fits with a slice of the naive-BC budget.
pub fn dagger_config(preset: Preset, bc: BcConfig) -> DaggerConfig {
    let iterations = match preset {
        Preset::Smoke => 3,
        Preset::Cpu => 10,
        Preset::Paper => 300,
    };
    let episodes_per_iteration = match preset {
        Preset::Smoke => 16,
        Preset::Cpu => 100,
        Preset::Paper => 16,
    };
    let fit = BcConfig {
        grad_steps: (bc.grad_steps / iterations).max(1),
        ..bc
    };
    DaggerConfig {
        iterations,
        episodes_per_iteration,
        fit,
    }
}

pub fn deconfounded_config(preset: Preset) -> (u64, DeconfoundedConfig) {
    match preset {
        Preset::Smoke => (
            300,
            DeconfoundedConfig {
                latent: 4,
                encoder: RecurrentConfig {
                    embed: 16,
                    gru: 16,
                    head: vec![16],
                },
                decoder_hidden: vec![16],
                policy_hidden: vec![16],
                iterations: 2,
                episodes_per_iteration: 8,
                replay_episodes: 64,
                encoder_steps: 10,
                policy_steps: 10,
                batch_episodes: 16,
                lr: 3e-3,
                beta: 0.02,
                recon_std: 0.5,
            },
        ),
        Preset::Cpu => (
            2000,
            DeconfoundedConfig {
                latent: 4,
                encoder: RecurrentConfig {
                    embed: 32,
                    gru: 32,
                    head: vec![32],
                },
                decoder_hidden: vec![32],
                policy_hidden: vec![32],
                iterations: 20,
                episodes_per_iteration: 32,
                replay_episodes: 1024,
                encoder_steps: 100,
                policy_steps: 100,
                batch_episodes: 32,
                lr: 3e-3,
                beta: 0.02,
                recon_std: 0.5,
            },
        ),
        Preset::Paper => (
            4000,
            DeconfoundedConfig {
                latent: 8,
                encoder: RecurrentConfig {
                    embed: 128,
                    gru: 500,
                    head: vec![128, 128],
                },
                decoder_hidden: vec![128, 128],
                policy_hidden: vec![128, 128],
                iterations: 300,
                episodes_per_iteration: 16,
                replay_episodes: 20_000,
                encoder_steps: 100,
                policy_steps: 100,
                batch_episodes: 16,
                lr: 3e-4,
                beta: 1.0,
                recon_std: 0.5,
            },
        ),
    }
}

/// One (learner, seed) cell: its best-arm curves on the fixed evaluation seeds and the
/// training wall time.
pub fn run_cell(algo: BanditAlgo, preset: Preset, seed: u64) -> Result<(BestArmCurves, f64)> {
    let params = BanditParams::default();
    let start = Instant::now();
    let eval = eval_episodes(preset);
    let curves = match algo {
        BanditAlgo::TrueConditional | BanditAlgo::TrueInterventional => {
            let evidence = if algo == BanditAlgo::TrueConditional {
                Evidence::Conditional
            } else {
                Evidence::Interventional
            };
            best_arm_curves(
                &mut ExactBanditImitator::new(evidence, params.clone()),
                &params,
                eval,
                EVAL_SEED_BASE,
            )?
        }
        BanditAlgo::OracleBc => {
            let (n, rc, bc) = naive_bc_config(preset);
            let demos = expert_episodes(&params, n, mix_seed(seed, 11))?;
            let oracle = OracleBc::new(
                1,
                params.arms,
                ActionHead::Categorical(params.arms),
                &rc.head,
                mix_seed(seed, 12),
            )?;
            oracle.train(&demos, &bc, mix_seed(seed, 13))?;
            best_arm_curves(&mut OracleActor::new(&oracle), &params, eval, EVAL_SEED_BASE)?
        }
        BanditAlgo::NaiveBc => {
            let (n, rc, bc) = naive_bc_config(preset);
            let demos = expert_episodes(&params, n, mix_seed(seed, 11))?;
            let policy = RecurrentPolicy::new(1, ActionHead::Categorical(params.arms), rc, mix_seed(seed, 12))?;
            naive_bc::train(&policy, &demos, &bc, mix_seed(seed, 13))?;
            best_arm_curves(&mut RecurrentActor::new(&policy)?, &params, eval, EVAL_SEED_BASE)?
        }
        BanditAlgo::Dagger => {
            let (_, rc, bc) = naive_bc_config(preset);
            let config = dagger_config(preset, bc);
            let policy = RecurrentPolicy::new(1, ActionHead::Categorical(params.arms), rc, mix_seed(seed, 12))?;
            let p = params.clone();
            let expert = |obs: &envs::Observation, rng: &mut rand_chacha::ChaCha8Rng| -> Result<envs::OwnedAction> {
                let theta = obs.expert[1..].iter().position(|&x| x == 1.0).unwrap_or(0);
                let w =
                    WeightedIndex::new(p.expert_probs(theta)).map_err(|e| crate::AgentError::Config(e.to_string()))?;
                Ok(envs::OwnedAction::Discrete(w.sample(rng)))
            };
            let q = params.clone();
            dagger::train(
                &policy,
                &config,
                || Ok(Box::new(Bandit::new(q.clone())?) as Box<dyn Env>),
                expert,
                mix_seed(seed, 13),
            )?;
            best_arm_curves(&mut RecurrentActor::new(&policy)?, &params, eval, EVAL_SEED_BASE)?
        }
        BanditAlgo::Deconfounded => {
            let (n, config) = deconfounded_config(preset);
            let demos = expert_episodes(&params, n, mix_seed(seed, 11))?;
            let imitator =
                DeconfoundedImitator::new(1, ActionHead::Categorical(params.arms), config, mix_seed(seed, 12))?;
            let p = params.clone();
            imitator.train(
                &demos,
                || Ok(Box::new(Bandit::new(p.clone())?) as Box<dyn Env>),
                mix_seed(seed, 13),
            )?;
            best_arm_curves(&mut DeconfoundedActor::new(&imitator)?, &params, eval, EVAL_SEED_BASE)?
        }
    };
    Ok((curves, start.elapsed().as_secs_f64()))
}

/// Expected episode return of a policy that pulls the good arm with probability `p`
/// at every step: used for the random (p = 1/arms) and expert references.
pub fn return_at_best_arm_rate(params: &BanditParams, p: f64) -> f64 {
    params.horizon as f64 * (p * params.p_good + (1.0 - p) * params.p_bad)
}
