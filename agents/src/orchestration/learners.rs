//! The imitation learners behind one interface: which learner applies to which env, the
//! budget of each (env, preset), training from an expert, acting, and checkpoints.

use crate::acting::policy::{demonstrations, BatchPolicy, ExpertPolicy};
use crate::acting::recurrent::{ActionHead, Episode, RecurrentActor, RecurrentConfig, RecurrentPolicy};
use crate::algorithms::dagger::{self, DaggerConfig};
use crate::algorithms::deconfounded::{
    ActOn, Decoder, DeconfoundedActor, DeconfoundedConfig, DeconfoundedImitator, PolicyLatent,
};
use crate::algorithms::gail::{GailConfig, GailImitator};
use crate::algorithms::naive_bc::{self, BcConfig};
use crate::algorithms::oracle_bc::{OracleActor, OracleBc};
use crate::algorithms::ppo::{mix_seed, PpoConfig};
use crate::bandit::truth::{Evidence, ExactActor};
use crate::numerics::normalizer::RunningNorm;
use crate::orchestration::checkpoint::{load_json, load_tensors, restore_vars, save_json, save_tensors};
use crate::orchestration::curve::{chunked, CurvePoint, LOSS_CURVE_POINTS};
use crate::orchestration::presets::Preset;
use crate::{AgentError, Result};
use candle_core::Tensor;
use envs::{ActionSpace, BanditParams, EnvKind, EnvOptions};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::fmt;
use std::path::Path;
use std::str::FromStr;
use std::time::Instant;

/// Every learner the harness knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Algo {
    TrueConditional,
    TrueInterventional,
    OracleBc,
    NaiveBc,
    Dagger,
    Deconfounded,
    Gail,
}

impl Algo {
    pub const ALL: [Algo; 7] = [
        Algo::TrueConditional,
        Algo::TrueInterventional,
        Algo::OracleBc,
        Algo::NaiveBc,
        Algo::Dagger,
        Algo::Deconfounded,
        Algo::Gail,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Algo::TrueConditional => "true-conditional",
            Algo::TrueInterventional => "true-interventional",
            Algo::OracleBc => "oracle-bc",
            Algo::NaiveBc => "naive-bc",
            Algo::Dagger => "dagger",
            Algo::Deconfounded => "deconfounded",
            Algo::Gail => "gail",
        }
    }

    /// The exact bandit answers exist only for the bandit.
    pub fn applies_to(self, kind: EnvKind) -> bool {
        !matches!(self, Algo::TrueConditional | Algo::TrueInterventional) || kind == EnvKind::Bandit
    }

    /// The learners that run on `kind`, in table order.
    pub fn for_env(kind: EnvKind) -> Vec<Algo> {
        Algo::ALL.into_iter().filter(|a| a.applies_to(kind)).collect()
    }

    /// Parses a learner name and checks that it runs on `kind`.
    pub fn parse_for(name: &str, kind: EnvKind) -> std::result::Result<Algo, String> {
        let algo: Algo = name.parse()?;
        if !algo.applies_to(kind) {
            let names: Vec<_> = Algo::for_env(kind).iter().map(|a| a.name()).collect();
            return Err(format!(
                "`{algo}` exists only for the bandit; on {kind} choose one of {}",
                names.join(", ")
            ));
        }
        Ok(algo)
    }
}

impl fmt::Display for Algo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Algo {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        Algo::ALL.into_iter().find(|a| a.name() == s).ok_or_else(|| {
            let names: Vec<_> = Algo::ALL.iter().map(|a| a.name()).collect();
            format!("unknown learner `{s}`; choose one of {}", names.join(", "))
        })
    }
}

/// Everything a preset fixes for one env: data, networks, schedules, evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Budget {
    /// Episode length for training and evaluation (`None`: the env's own).
    pub horizon: Option<usize>,
    /// Expert demonstrations.
    pub demos: usize,
    /// Evaluation episodes (on the fixed evaluation seeds).
    pub eval_episodes: usize,
    /// The recurrent imitator of naive BC and DAgger.
    pub policy: RecurrentConfig,
    pub oracle_hidden: Vec<usize>,
    pub bc: BcConfig,
    pub dagger: DaggerConfig,
    pub deconfounded: DeconfoundedConfig,
    /// Checkpoints written before GAIL existed read the paper's GAIL here.
    #[serde(default)]
    pub gail: GailConfig,
}

impl Budget {
    /// The parts of the budget that shape `algo`'s training and evaluation: what a finished
    /// cell of `algo` must share with a bench that reuses it.
    pub fn of_learner(&self, algo: Algo) -> serde_json::Value {
        use serde_json::json;
        let shared = json!({"horizon": self.horizon, "demos": self.demos, "eval_episodes": self.eval_episodes});
        let own = match algo {
            Algo::TrueConditional | Algo::TrueInterventional => json!({}),
            Algo::OracleBc => json!({"oracle_hidden": self.oracle_hidden, "bc": self.bc}),
            Algo::NaiveBc => json!({"policy": self.policy, "bc": self.bc}),
            Algo::Dagger => json!({"policy": self.policy, "dagger": self.dagger}),
            Algo::Deconfounded => json!({"deconfounded": self.deconfounded}),
            Algo::Gail => json!({"policy": self.policy, "gail": self.gail}),
        };
        json!({"shared": shared, "own": own})
    }

    /// The environment a run with these options trains and is evaluated in: `env` with the
    /// budget's horizon where `env` sets none.
    pub fn env_options(&self, env: &EnvOptions) -> EnvOptions {
        env.with_horizon(self.horizon)
    }
}

fn rc(embed: usize, gru: usize, head: &[usize]) -> RecurrentConfig {
    RecurrentConfig {
        embed,
        gru,
        head: head.to_vec(),
    }
}

fn bc(grad_steps: usize, batch_episodes: usize, lr: f64) -> BcConfig {
    BcConfig {
        grad_steps,
        batch_episodes,
        lr,
        weight_decay: 0.0,
        max_grad_norm: 1.0,
    }
}

impl DaggerConfig {
    /// The same rounds with `steps` gradient steps after each.
    fn with_steps(mut self, steps: usize) -> DaggerConfig {
        self.fit.grad_steps = steps;
        self
    }
}

/// DAgger rounds that share the BC budget's gradient steps.
fn dagger_of(bc: &BcConfig, iterations: usize, episodes_per_iteration: usize) -> DaggerConfig {
    DaggerConfig {
        iterations,
        episodes_per_iteration,
        fit: BcConfig {
            grad_steps: (bc.grad_steps / iterations).max(1),
            ..bc.clone()
        },
    }
}

/// The budget of `kind` under `preset` (docs/design.md §5; `cpu` is documented in docs/learners.md).
pub fn budget(kind: EnvKind, preset: Preset) -> Budget {
    match (kind, preset) {
        (EnvKind::Bandit, Preset::Smoke) => {
            let bc = bc(40, 16, 5e-3);
            Budget {
                horizon: None,
                demos: 300,
                eval_episodes: 100,
                policy: rc(16, 16, &[16]),
                oracle_hidden: vec![16],
                dagger: dagger_of(&bc, 3, 16),
                bc,
                deconfounded: DeconfoundedConfig {
                    latent: 4,
                    encoder: rc(16, 16, &[16]),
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
                    prediction_steps: 1,
                    anchors: 0,
                    decoder: Decoder::MultiStep,
                    policy_latent: PolicyLatent::Step,
                    act_on: ActOn::Mean,
                },
                gail: gail(8, 2, 400, 3 * 8 * 100, 3e-3, &[16], 5, 8, false),
            }
        }
        (EnvKind::Bandit, Preset::Cpu) => {
            let bc = bc(600, 32, 3e-3);
            Budget {
                horizon: None,
                demos: 4000,
                eval_episodes: 1000,
                policy: rc(32, 32, &[32]),
                oracle_hidden: vec![32],
                dagger: dagger_of(&bc, 10, 100),
                bc,
                deconfounded: DeconfoundedConfig {
                    latent: 4,
                    encoder: rc(32, 32, &[32]),
                    decoder_hidden: vec![32],
                    policy_hidden: vec![32],
                    // 20 rounds left a 0.11 gap to the interventional policy, 40 rounds 0.06.
                    iterations: 80,
                    episodes_per_iteration: 32,
                    replay_episodes: 1024,
                    encoder_steps: 100,
                    policy_steps: 100,
                    batch_episodes: 32,
                    lr: 3e-3,
                    beta: 0.02,
                    recon_std: 0.5,
                    prediction_steps: 1,
                    anchors: 0,
                    decoder: Decoder::MultiStep,
                    policy_latent: PolicyLatent::Step,
                    act_on: ActOn::Mean,
                },
                gail: gail(64, 4, 800, 150 * 64 * 100, 1e-3, &[32], 20, 16, false),
            }
        }
        (EnvKind::Bandit, Preset::Paper) => paper(kind, 4000, 1000),
        // The bandit's regression checks are its exact answers (agents/tests/bandit_learners.rs).
        (EnvKind::Bandit, Preset::Regress) => budget(kind, Preset::Smoke),
        (_, Preset::Regress) => regress(kind),
        (_, Preset::Smoke) => {
            let bc = bc(20, 4, 3e-3);
            Budget {
                horizon: Some(30),
                demos: 8,
                eval_episodes: 4,
                policy: rc(16, 16, &[16]),
                oracle_hidden: vec![16],
                dagger: dagger_of(&bc, 2, 4),
                bc,
                deconfounded: DeconfoundedConfig {
                    latent: 2,
                    encoder: rc(16, 16, &[16]),
                    decoder_hidden: vec![16],
                    policy_hidden: vec![16],
                    iterations: 2,
                    episodes_per_iteration: 4,
                    replay_episodes: 16,
                    encoder_steps: 5,
                    policy_steps: 5,
                    batch_episodes: 4,
                    lr: 3e-3,
                    beta: 1.0,
                    recon_std: 1.0,
                    prediction_steps: 3,
                    anchors: 0,
                    decoder: Decoder::MultiStep,
                    policy_latent: PolicyLatent::Step,
                    act_on: ActOn::Mean,
                },
                gail: gail(4, 2, 60, 2 * 4 * 30, 3e-3, &[16], 3, 4, true),
            }
        }
        (_, Preset::Cpu) => {
            let halfcheetah = kind == EnvKind::HalfCheetahSpeed;
            // Naive BC's loss on ant-goal (seed 0) was still falling at 3000 steps (−7.95,
            // −8.13 over the last 20%) and flat by 10 000 (−9.9, −10.1); 6000 sits between.
            let bc = bc(6000, 16, 1e-3);
            // GAIL: 200 iterations of 16 episodes. On halfcheetah-speed (seed 0, 100 iterations)
            // 20 discriminator steps per iteration drove its accuracy to 98% and the generator
            // nowhere (evaluation −657 against the random policy's −671) in 250 s; with 5
            // steps the run took 142 s and its training rollouts improved to about −400.
            let gail_steps = 200 * 16 * if halfcheetah { 400 } else { 200 };
            Budget {
                horizon: if halfcheetah { Some(400) } else { None },
                // 800 rather than 400 moved the deconfounded imitator on ant-goal from
                // −867 to −840 (seed 0, with twice the policy steps).
                demos: 800,
                // Contacts make single episodes chaotic: 100 episodes resolve differences
                // that 24 did not (the same checkpoint gave 5.39 m and 5.85 m on 24).
                eval_episodes: 100,
                policy: rc(64, 64, &[64]),
                oracle_hidden: vec![64, 64],
                // DAgger (seed 0). ant-goal improves with rounds: 10 rounds of 300 steps
                // −784, 20 of 300 −759, 30 of 200 −686. halfcheetah-speed overfits its
                // 16-episode rounds with more steps: 10 rounds of 100 steps −65, of 300
                // −71, of 600 −114; 30 of 200 −131.
                dagger: if halfcheetah {
                    dagger_of(&bc, 10, 16).with_steps(100)
                } else {
                    dagger_of(&bc, 30, 16)
                },
                bc,
                deconfounded: DeconfoundedConfig {
                    latent: if halfcheetah { 4 } else { 8 },
                    encoder: rc(64, 64, &[64]),
                    decoder_hidden: vec![128],
                    policy_hidden: vec![64, 64],
                    // After 20 rounds the policy loss was still falling (ant-goal normalised 0.52
                    // with the first expert, halfcheetah-speed 0.89).
                    iterations: 40,
                    episodes_per_iteration: 16,
                    replay_episodes: 160,
                    encoder_steps: 50,
                    // 50 steps per round left its loss falling at the end (ant-goal); the
                    // policy's steps are cheap next to the encoder's.
                    policy_steps: 400,
                    batch_episodes: 16,
                    lr: 1e-3,
                    beta: 1.0,
                    recon_std: 1.0,
                    prediction_steps: 10,
                    // A quarter of the Ant's steps (an eighth of HalfCheetah's) per episode:
                    // an ELBO step on ant-goal took 183 ms with every step, 59 ms with 50.
                    anchors: 50,
                    decoder: Decoder::MultiStep,
                    policy_latent: PolicyLatent::Step,
                    act_on: ActOn::Mean,
                },
                gail: gail(16, 4, 1600, gail_steps, 3e-4, &[64, 64], 5, 16, true),
            }
        }
        (_, Preset::Paper) => paper(kind, 400, 50),
    }
}

/// The regression suite's budget: the `cpu` networks on episodes of 100 (ant-goal) or 150
/// (halfcheetah-speed) steps, with schedules cut so that every learner trains in about a
/// minute of one core.
fn regress(kind: EnvKind) -> Budget {
    let halfcheetah = kind == EnvKind::HalfCheetahSpeed;
    let horizon = if halfcheetah { 150 } else { 100 };
    let cpu = budget(kind, Preset::Cpu);
    let bc = bc(1500, 16, 1e-3);
    Budget {
        horizon: Some(horizon),
        demos: 300,
        eval_episodes: 50,
        dagger: if halfcheetah {
            dagger_of(&bc, 10, 16).with_steps(100)
        } else {
            dagger_of(&bc, 15, 16)
        },
        bc,
        deconfounded: DeconfoundedConfig {
            iterations: 20,
            policy_steps: 200,
            anchors: 25,
            ..cpu.deconfounded
        },
        gail: gail(16, 4, 1600, (60 * 16 * horizon) as u64, 3e-4, &[64, 64], 5, 16, true),
        ..cpu
    }
}

/// The paper's sizes: GRU 500, MLP 2×128, action embedding 128, latent 64 (HalfCheetah) /
/// 8 (Ant, bandit); 300 iterations × 100 gradient steps on batches of 16 episodes, 16 new
/// episodes per iteration, lr 3·10⁻⁴, β 1, prediction 10 (HalfCheetah) / 50 (Ant) steps.
fn paper(kind: EnvKind, demos: usize, eval_episodes: usize) -> Budget {
    let bc = bc(30_000, 16, 3e-4);
    let horizon = match kind {
        EnvKind::HalfCheetahSpeed => 1000,
        EnvKind::AntGoal => 200,
        EnvKind::Bandit => 100,
    };
    Budget {
        horizon: None,
        demos,
        eval_episodes,
        policy: rc(128, 500, &[128, 128]),
        oracle_hidden: vec![128, 128],
        dagger: dagger_of(&bc, 300, 16),
        bc,
        deconfounded: DeconfoundedConfig {
            latent: if kind == EnvKind::HalfCheetahSpeed { 64 } else { 8 },
            encoder: rc(128, 500, &[128, 128]),
            decoder_hidden: vec![128, 128],
            policy_hidden: vec![128, 128],
            iterations: 300,
            episodes_per_iteration: 16,
            // 2·10⁶ transitions.
            replay_episodes: 2_000_000 / horizon,
            encoder_steps: 100,
            policy_steps: 100,
            batch_episodes: 16,
            lr: 3e-4,
            beta: 1.0,
            recon_std: 1.0,
            prediction_steps: match kind {
                EnvKind::HalfCheetahSpeed => 10,
                EnvKind::AntGoal => 50,
                EnvKind::Bandit => 1,
            },
            anchors: 0,
            decoder: Decoder::MultiStep,
            policy_latent: PolicyLatent::Step,
            act_on: ActOn::Mean,
        },
        gail: GailConfig {
            ppo: PpoConfig {
                total_steps: (300 * 64 * horizon) as u64,
                ..GailConfig::default().ppo
            },
            ..GailConfig::default()
        },
    }
}

/// GAIL's budget: `episodes` per iteration, PPO `epochs` over minibatches of
/// `minibatch_steps`, `total_steps` env steps, `lr` (generator and discriminator); the
/// discriminator's widths, steps per iteration and batch (episodes per side). The rest as
/// the paper (γ 0.99, λ 0.95, clip 0.2, gradient norm 0.5).
#[allow(clippy::too_many_arguments)] // a table row; named fields would triple the presets
fn gail(
    episodes: usize,
    epochs: usize,
    minibatch_steps: usize,
    total_steps: u64,
    lr: f64,
    disc_hidden: &[usize],
    disc_steps: usize,
    disc_batch: usize,
    normalize_reward: bool,
) -> GailConfig {
    let paper = GailConfig::default();
    GailConfig {
        ppo: PpoConfig {
            num_envs: episodes,
            epochs,
            minibatch_size: minibatch_steps,
            total_steps,
            lr,
            normalize_reward,
            ..paper.ppo
        },
        discriminator_hidden: disc_hidden.to_vec(),
        discriminator_steps: disc_steps,
        discriminator_batch_episodes: disc_batch,
        discriminator_lr: lr,
        ..paper
    }
}

/// A trained (or exact) imitator.
#[allow(clippy::large_enum_variant)] // one per run; boxing buys nothing
pub enum Imitator {
    Exact(Evidence),
    Recurrent(RecurrentPolicy),
    Oracle(OracleBc),
    Deconfounded(DeconfoundedImitator),
    Gail(GailImitator),
}

/// The shapes an imitator is built for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Shapes {
    pub obs_dim: usize,
    pub latent_dim: usize,
    pub head: ActionHead,
    /// The imitator observation's groups, (name, size) in order (see
    /// `envs::EnvSpec::obs_groups`).
    pub obs_groups: Vec<(String, usize)>,
}

impl Shapes {
    pub fn of(kind: EnvKind, options: &EnvOptions) -> Result<Shapes> {
        let env = kind.make(options)?;
        let spec = env.spec();
        Ok(Shapes {
            obs_dim: spec.imitator_obs_dim,
            latent_dim: spec.latent_dim,
            head: match &spec.action_space {
                ActionSpace::Discrete { n } => ActionHead::Categorical(*n),
                ActionSpace::Box { .. } => ActionHead::Gaussian(spec.action_dim),
            },
            obs_groups: spec.obs_groups.iter().map(|&(n, s)| (n.to_string(), s)).collect(),
        })
    }
}

impl Imitator {
    /// An untrained imitator of `algo`'s architecture.
    pub fn build(algo: Algo, shapes: &Shapes, budget: &Budget, seed: u64) -> Result<Imitator> {
        Ok(match algo {
            Algo::TrueConditional => Imitator::Exact(Evidence::Conditional),
            Algo::TrueInterventional => Imitator::Exact(Evidence::Interventional),
            Algo::NaiveBc | Algo::Dagger => Imitator::Recurrent(RecurrentPolicy::new(
                shapes.obs_dim,
                shapes.head,
                budget.policy.clone(),
                seed,
            )?),
            Algo::OracleBc => Imitator::Oracle(OracleBc::new(
                shapes.obs_dim,
                shapes.latent_dim,
                shapes.head,
                &budget.oracle_hidden,
                seed,
            )?),
            Algo::Deconfounded => Imitator::Deconfounded(DeconfoundedImitator::new(
                shapes.obs_dim,
                shapes.head,
                &shapes.obs_groups.iter().map(|g| g.1).collect::<Vec<_>>(),
                budget.deconfounded.clone(),
                seed,
            )?),
            Algo::Gail => Imitator::Gail(GailImitator::new(
                shapes.obs_dim,
                shapes.head,
                budget.policy.clone(),
                budget.gail.clone(),
                seed,
            )?),
        })
    }

    /// A fresh acting state for `batch` lockstep episodes.
    pub fn actor(&self, batch: usize) -> Result<Box<dyn BatchPolicy + '_>> {
        Ok(match self {
            Imitator::Exact(evidence) => Box::new(ExactActor::new(*evidence, &BanditParams::default(), batch)),
            Imitator::Recurrent(p) => Box::new(RecurrentActor::batched(p, batch)?),
            Imitator::Oracle(p) => Box::new(OracleActor { policy: p }),
            Imitator::Deconfounded(d) => Box::new(DeconfoundedActor::batched(d, batch)?),
            Imitator::Gail(g) => Box::new(RecurrentActor::batched(&g.generator.policy, batch)?),
        })
    }

    /// Every trainable tensor, by a name unique across the imitator's parts.
    fn vars(&self) -> Vec<(String, candle_core::Var)> {
        let prefixed = |prefix: &str, p: &crate::numerics::nn::Params| {
            p.vars()
                .into_iter()
                .map(|(n, v)| (format!("{prefix}.{n}"), v))
                .collect::<Vec<_>>()
        };
        match self {
            Imitator::Exact(_) => Vec::new(),
            Imitator::Recurrent(p) => prefixed("policy", &p.params),
            Imitator::Oracle(p) => prefixed("oracle", &p.params),
            Imitator::Deconfounded(d) => {
                let mut v = prefixed("encoder", &d.encoder.params);
                v.extend(prefixed("model", &d.model_params));
                v.extend(prefixed("policy", &d.policy_params));
                v
            }
            Imitator::Gail(g) => {
                let mut v = prefixed("policy", &g.generator.policy.params);
                v.extend(prefixed("critic", &g.generator.critic.params));
                v.extend(prefixed("discriminator", &g.discriminator.params));
                v
            }
        }
    }

    fn normalizer(&self) -> Option<&RunningNorm> {
        match self {
            Imitator::Exact(_) => None,
            Imitator::Recurrent(p) => Some(&p.obs_norm),
            Imitator::Oracle(p) => Some(&p.norm),
            Imitator::Deconfounded(d) => Some(&d.encoder.obs_norm),
            Imitator::Gail(g) => Some(&g.generator.policy.obs_norm),
        }
    }

    fn set_normalizer(&mut self, norm: RunningNorm) {
        match self {
            Imitator::Exact(_) => {}
            Imitator::Recurrent(p) => p.obs_norm = norm,
            Imitator::Oracle(p) => p.norm = norm,
            Imitator::Deconfounded(d) => d.encoder.obs_norm = norm,
            Imitator::Gail(g) => g.generator.set_normalizer(norm),
        }
    }
}

/// A frozen normaliser of the imitator observation fitted to `rows`. The contact forces
/// share one scale: 55 of the Ant's 84 are nearly constant in the demonstrations, and
/// each on its own scale would turn a rare contact into an input of ±10.
fn fitted(shapes: &Shapes, rows: &[Vec<f64>]) -> RunningNorm {
    let mut norm = RunningNorm::new(shapes.obs_dim);
    norm.update(rows);
    let mut start = 0;
    for (name, size) in &shapes.obs_groups {
        if name == "contacts" {
            norm.share_scale(start..start + size);
        }
        start += size;
    }
    norm.frozen = true;
    norm
}

/// The result of training one learner.
pub struct Trained {
    pub imitator: Imitator,
    pub curve: Vec<CurvePoint>,
    pub wall_s: f64,
}

/// Trains `algo` on `kind` with `budget`, in the environment `env` (options beside the
/// budget's horizon), with training seed `seed`, from `expert`. `on_point` sees every row
/// of the curve as it is computed (the rows [`Trained::curve`] returns).
pub fn train(
    kind: EnvKind,
    algo: Algo,
    budget: &Budget,
    env: &EnvOptions,
    seed: u64,
    expert: &dyn ExpertPolicy,
    on_point: &mut dyn FnMut(&CurvePoint),
) -> Result<Trained> {
    if !algo.applies_to(kind) {
        return Err(AgentError::Config(format!("`{algo}` does not run on {kind}")));
    }
    let start = Instant::now();
    let options = budget.env_options(env);
    let shapes = Shapes::of(kind, &options)?;
    let mut imitator = Imitator::build(algo, &shapes, budget, mix_seed(seed, 12))?;
    if let Imitator::Exact(_) = imitator {
        return Ok(Trained {
            imitator,
            curve: Vec::new(),
            wall_s: start.elapsed().as_secs_f64(),
        });
    }
    let demos = demos_for(kind, budget, env, expert, seed)?;
    let obs_rows: Vec<Vec<f64>> = demos.iter().flat_map(|e| e.obs.iter().cloned()).collect();
    let norm = fitted(&shapes, &obs_rows);
    if let Imitator::Oracle(p) = &mut imitator {
        p.fit_normalizer(&demos, &norm);
    } else {
        imitator.set_normalizer(norm);
    }
    let train_seed = mix_seed(seed, 13);
    let curve = match &imitator {
        Imitator::Exact(_) => Vec::new(),
        Imitator::Recurrent(p) if algo == Algo::NaiveBc => {
            let losses = naive_bc::train(p, &demos, &budget.bc, train_seed, on_point)?;
            chunked(&losses, LOSS_CURVE_POINTS, "loss")
        }
        Imitator::Recurrent(p) => dagger::train(
            p,
            &budget.dagger,
            kind,
            &options,
            |obs, rng| expert.act(obs, rng),
            train_seed,
            on_point,
        )?,
        Imitator::Oracle(p) => chunked(
            &p.train(&demos, &budget.bc, train_seed, on_point)?,
            LOSS_CURVE_POINTS,
            "loss",
        ),
        Imitator::Deconfounded(d) => d.train(&demos, kind, &options, train_seed, on_point)?,
        Imitator::Gail(g) => g.train(&demos, kind, &options, train_seed, on_point)?,
    };
    if let Some(bad) = curve.iter().flat_map(|p| p.values.iter()).find(|(_, v)| !v.is_finite()) {
        return Err(AgentError::Diverged(format!("{} became {}", bad.0, bad.1)));
    }
    Ok(Trained {
        imitator,
        curve,
        wall_s: start.elapsed().as_secs_f64(),
    })
}

/// The expert demonstrations a run with training seed `seed` learns from. Their seeds are
/// ones that neither evaluation nor the learners' own rollouts use.
pub fn demos_for(
    kind: EnvKind,
    budget: &Budget,
    env: &EnvOptions,
    expert: &dyn ExpertPolicy,
    seed: u64,
) -> Result<Vec<Episode>> {
    let seeds: Vec<u64> = (0..budget.demos as u64)
        .map(|i| mix_seed(mix_seed(seed, 11), i))
        .collect();
    demonstrations(expert, kind, &budget.env_options(env), &seeds, mix_seed(seed, 14))
}

/// A rough relative cost of training `algo` with `budget` on episodes of `horizon` steps, in
/// units of one recurrent row (one step of one episode through the GRU, forward and
/// backward), so that a bench can start its longest cells first. The weights of the other
/// kinds of work were read off measured cell times on the `cpu` preset.
pub fn cost_estimate(algo: Algo, budget: &Budget, horizon: usize) -> f64 {
    const ENV_STEP: f64 = 8.0; // a MuJoCo step with the policy's forward pass
    const MLP_ROW: f64 = 0.3; // a row through an MLP only, forward and backward
    let t = horizon as f64;
    let bc = &budget.bc;
    let supervised = |steps: usize, batch: usize| steps as f64 * batch as f64 * t;
    match algo {
        Algo::TrueConditional | Algo::TrueInterventional => 0.0,
        Algo::OracleBc => MLP_ROW * supervised(bc.grad_steps, bc.batch_episodes),
        Algo::NaiveBc => supervised(bc.grad_steps, bc.batch_episodes),
        Algo::Dagger => {
            let d = &budget.dagger;
            d.iterations as f64
                * (supervised(d.fit.grad_steps, d.fit.batch_episodes) + ENV_STEP * d.episodes_per_iteration as f64 * t)
        }
        Algo::Deconfounded => {
            let d = &budget.deconfounded;
            let elbo = supervised(d.encoder_steps, d.batch_episodes) * (1.0 + MLP_ROW * d.prediction_steps as f64);
            let policy = MLP_ROW * supervised(d.policy_steps, d.batch_episodes);
            d.iterations as f64 * (elbo + policy + ENV_STEP * d.episodes_per_iteration as f64 * t)
        }
        Algo::Gail => {
            let p = &budget.gail.ppo;
            p.total_steps as f64 * (ENV_STEP + 2.0 * p.epochs as f64)
        }
    }
}

/// What `imitator.json` records beside the weights.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ImitatorMeta {
    pub format: u32,
    pub env: String,
    pub algo: String,
    pub preset: String,
    pub seed: u64,
    pub commit: String,
    pub wall_s: f64,
    pub shapes: Shapes,
    pub budget: Budget,
    /// The environment it was trained in, beside the budget's horizon.
    #[serde(default)]
    pub env_options: EnvOptions,
    pub obs_norm: Option<RunningNorm>,
}

impl ImitatorMeta {
    /// The record of a run that trained `algo` on `kind` (`commit`: the code's version).
    #[allow(clippy::too_many_arguments)] // one record of one run; each field is named here
    pub fn new(
        kind: EnvKind,
        algo: Algo,
        preset: Preset,
        seed: u64,
        commit: &str,
        wall_s: f64,
        budget: &Budget,
        env_options: &EnvOptions,
    ) -> Result<ImitatorMeta> {
        Ok(ImitatorMeta {
            format: FORMAT,
            env: kind.name().to_string(),
            algo: algo.name().to_string(),
            preset: preset.name().to_string(),
            seed,
            commit: commit.to_string(),
            wall_s,
            shapes: Shapes::of(kind, &budget.env_options(env_options))?,
            budget: budget.clone(),
            env_options: env_options.clone(),
            obs_norm: None,
        })
    }

    /// The environment the imitator acts in.
    pub fn env(&self) -> EnvOptions {
        self.budget.env_options(&self.env_options)
    }
}

/// 2: the recurrent head reads the current features beside the GRU state, and the
/// environment options are recorded.
const FORMAT: u32 = 2;

/// Writes `imitator.safetensors` and then `imitator.json` into `dir` (each atomically; the
/// JSON, written last, marks a complete checkpoint).
pub fn save(dir: &Path, imitator: &Imitator, meta: &ImitatorMeta) -> Result<()> {
    let tensors: HashMap<String, Tensor> = imitator
        .vars()
        .into_iter()
        .map(|(n, v)| (n, v.as_tensor().clone()))
        .collect();
    save_tensors(&dir.join("imitator.safetensors"), &tensors)?;
    let meta = ImitatorMeta {
        format: FORMAT,
        obs_norm: imitator.normalizer().cloned(),
        ..meta.clone()
    };
    save_json(&dir.join("imitator.json"), &meta)
}

/// Loads a checkpoint written by [`save`], checking it against `kind` when given.
pub fn load(dir: &Path, kind: Option<EnvKind>) -> Result<(Imitator, ImitatorMeta)> {
    let json = dir.join("imitator.json");
    let bad = |detail: String| AgentError::Checkpoint {
        path: json.display().to_string(),
        detail,
    };
    if !json.is_file() {
        return Err(bad(
            "no imitator here; train one with `deconfound train --env ENV --algo ALGO --out DIR`".into(),
        ));
    }
    let meta: ImitatorMeta = load_json(&json)?;
    if meta.format != FORMAT {
        return Err(bad(format!(
            "checkpoint format {} is not the supported {FORMAT}; retrain it with this version",
            meta.format
        )));
    }
    let env: EnvKind = meta.env.parse().map_err(bad)?;
    if let Some(k) = kind.filter(|&k| k != env) {
        return Err(bad(format!("this imitator is for `{env}`, not `{k}`")));
    }
    let algo: Algo = meta.algo.parse().map_err(bad)?;
    let shapes = Shapes::of(env, &meta.env())?;
    if shapes != meta.shapes {
        return Err(bad(format!(
            "imitator shapes {:?} do not fit {env} ({:?})",
            meta.shapes, shapes
        )));
    }
    let mut imitator = Imitator::build(algo, &shapes, &meta.budget, 0)?;
    let vars = imitator.vars();
    if !vars.is_empty() {
        let weights = dir.join("imitator.safetensors");
        restore_vars(&weights, &vars, &load_tensors(&weights)?)?;
    }
    if let Some(norm) = &meta.obs_norm {
        let expected = imitator.normalizer().map(|n| n.dim());
        if Some(norm.dim()) != expected {
            return Err(bad("observation normaliser has the wrong size".into()));
        }
        norm.check().map_err(&bad)?;
        let mut norm = norm.clone();
        norm.frozen = true;
        imitator.set_normalizer(norm);
    }
    Ok((imitator, meta))
}
