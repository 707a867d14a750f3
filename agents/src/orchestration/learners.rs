//! The imitation learners behind one interface: which learner applies to which env, the
//! budget of each (env, preset), training from an expert, acting, and checkpoints.

use crate::acting::episode::Episode;
use crate::acting::eval::EvalSet;
use crate::acting::head::ActionHead;
use crate::acting::policy::{demonstrations, BatchPolicy, ExpertPolicy};
use crate::acting::recurrent::{RecurrentActor, RecurrentConfig, RecurrentPolicy};
use crate::algorithms::dagger::{self, DaggerConfig};
use crate::algorithms::deconfounded::{DeconfoundedActor, DeconfoundedConfig, DeconfoundedImitator};
use crate::algorithms::deconfounded_offline::{OfflineConfig, OfflineImitator};
use crate::algorithms::exact_belief::{ExactBeliefActor, ExactBeliefImitator};
use crate::algorithms::gail::{GailConfig, GailImitator};
use crate::algorithms::markov_bc::{MarkovActor, MarkovBc};
use crate::algorithms::naive_bc::{self, BcConfig};
use crate::algorithms::oracle_bc::{self, OracleActor, OracleBc};
use crate::bandit::truth::{Evidence, ExactActor};
use crate::numerics::normalizer::RunningNorm;
use crate::presets::Preset;
use crate::records::checkpoint::{
    check_recorded_sha256, load_json_strict, load_tensors, restore_vars, save_json, save_tensors, sha256_hex,
};
use crate::records::curve::{chunked, CurvePoint, LOSS_CURVE_POINTS};
use crate::seeds::imitation as streams;
use crate::{AgentError, Result};
use candle_core::Tensor;
use envs::{ActionSpace, BanditParams, EnvKind, EnvOptions};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::fmt;
use std::path::Path;
use std::str::FromStr;
use std::sync::Arc;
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
    /// The deconfounded imitator from the demonstrations alone (Algorithm 5).
    DeconfoundedOffline,
    Gail,
    /// The deconfounded imitator's policy on the exact posterior of θ (a reference).
    ExactBelief,
    /// Behavioural cloning of an MLP on the current observation alone (no history).
    MarkovBc,
}

impl Algo {
    pub const ALL: [Algo; 10] = [
        Algo::TrueConditional,
        Algo::TrueInterventional,
        Algo::OracleBc,
        Algo::NaiveBc,
        Algo::Dagger,
        Algo::Deconfounded,
        Algo::DeconfoundedOffline,
        Algo::Gail,
        Algo::ExactBelief,
        Algo::MarkovBc,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Algo::TrueConditional => "true-conditional",
            Algo::TrueInterventional => "true-interventional",
            Algo::OracleBc => "oracle-bc",
            Algo::NaiveBc => "naive-bc",
            Algo::Dagger => "dagger",
            Algo::Deconfounded => "deconfounded",
            Algo::DeconfoundedOffline => "deconfounded-offline",
            Algo::Gail => "gail",
            Algo::ExactBelief => "exact-belief",
            Algo::MarkovBc => "markov-bc",
        }
    }

    /// The exact bandit answers exist only for the bandit, the exact belief only for the
    /// robots (the bandit's exact answers are its reference).
    pub fn applies_to(self, kind: EnvKind) -> bool {
        match self {
            Algo::TrueConditional | Algo::TrueInterventional => kind == EnvKind::Bandit,
            Algo::ExactBelief => kind.is_mujoco(),
            _ => true,
        }
    }

    /// Whether `self` runs on `kind` with these options (`exact-belief` has no posterior for
    /// ant-goal's polar indicator).
    pub fn runs_with(self, kind: EnvKind, options: &EnvOptions) -> bool {
        self.applies_to(kind) && self.check_options(kind, options).is_ok()
    }

    /// Why `self` cannot run on `kind` with these options, if it cannot.
    pub fn check_options(self, kind: EnvKind, options: &EnvOptions) -> Result<()> {
        if self == Algo::ExactBelief {
            crate::acting::posterior::Posterior::for_env(kind, options)?;
        }
        Ok(())
    }

    /// The learners that run on `kind`, in table order.
    pub fn for_env(kind: EnvKind) -> Vec<Algo> {
        Algo::ALL.into_iter().filter(|a| a.applies_to(kind)).collect()
    }

    /// Whether the learner may read θ: oracle BC alone, the reference that sees what the
    /// expert sees. Every other learner is never handed θ, in its demonstrations
    /// ([`train_sharing`]) or while it acts ([`BatchPolicy::reads_latent`]).
    pub fn reads_latent(self) -> bool {
        self == Algo::OracleBc
    }

    /// Parses a learner name and checks that it runs on `kind`.
    pub fn parse_for(name: &str, kind: EnvKind) -> std::result::Result<Algo, String> {
        let algo: Algo = name.parse()?;
        if !algo.applies_to(kind) {
            let names: Vec<_> = Algo::for_env(kind).iter().map(|a| a.name()).collect();
            let only = if algo == Algo::ExactBelief {
                "the robots (the bandit's exact answers are true-conditional and true-interventional)"
            } else {
                "the bandit"
            };
            return Err(format!(
                "`{algo}` exists only for {only}; on {kind} choose one of {}",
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
    /// The evaluation seeds: the reported set, or the validation set budgets are chosen on.
    #[serde(default, skip_serializing_if = "EvalSet::is_report")]
    pub eval_set: EvalSet,
    /// The recurrent imitator of naive BC and DAgger.
    pub policy: RecurrentConfig,
    pub oracle_hidden: Vec<usize>,
    pub bc: BcConfig,
    pub dagger: DaggerConfig,
    pub deconfounded: DeconfoundedConfig,
    /// Checkpoints written before GAIL existed read the paper's GAIL here.
    #[serde(default)]
    pub gail: GailConfig,
    /// Budgets written before the offline imitator existed read its `paper` preset here.
    #[serde(default)]
    pub deconfounded_offline: OfflineConfig,
}

impl Budget {
    /// The parts of the budget that shape `algo`'s training and evaluation: what a finished
    /// cell of `algo` must share with a bench that reuses it.
    pub fn of_learner(&self, algo: Algo) -> serde_json::Value {
        use serde_json::json;
        let shared = json!({"horizon": self.horizon, "demos": self.demos, "eval_episodes": self.eval_episodes, "eval_set": self.eval_set});
        let own = match algo {
            Algo::TrueConditional | Algo::TrueInterventional => json!({}),
            Algo::OracleBc | Algo::MarkovBc => json!({"oracle_hidden": self.oracle_hidden, "bc": self.bc}),
            Algo::NaiveBc => json!({"policy": self.policy, "bc": self.bc}),
            Algo::Dagger => json!({"policy": self.policy, "dagger": self.dagger}),
            Algo::Deconfounded => json!({"deconfounded": self.deconfounded}),
            Algo::DeconfoundedOffline => json!({"deconfounded_offline": self.deconfounded_offline}),
            // It has no encoder: the encoder's kind does not change what it trains.
            Algo::ExactBelief => json!({"deconfounded": crate::algorithms::deconfounded::DeconfoundedConfig {
                encoder_kind: Default::default(),
                ..self.deconfounded.clone()
            }}),
            Algo::Gail => json!({"policy": self.policy, "gail": self.gail}),
        };
        json!({"shared": shared, "own": own})
    }

    /// The seeds of the evaluation episodes.
    pub fn eval_seeds(&self) -> Vec<u64> {
        self.eval_set.seeds(self.eval_episodes)
    }

    /// The environment a run with these options trains and is evaluated in: `env` with the
    /// budget's horizon where `env` sets none.
    pub fn env_options(&self, env: &EnvOptions) -> EnvOptions {
        env.with_horizon(self.horizon)
    }
}

/// The budget of `kind` under `preset` (docs/design.md §5; `cpu` is documented in
/// docs/learners.md): the data and evaluation here, each learner's own beside its code.
pub fn budget(kind: EnvKind, preset: Preset) -> Budget {
    let halfcheetah = kind == EnvKind::HalfCheetahSpeed;
    let (horizon, demos, eval_episodes) = match (kind, preset.on(kind)) {
        (EnvKind::Bandit, Preset::Smoke) => (None, 300, 100),
        (EnvKind::Bandit, _) => (None, 4000, 1000),
        (_, Preset::Smoke) => (Some(30), 8, 4),
        // 800 demonstrations rather than 400 moved the deconfounded imitator on ant-goal
        // from −867 to −840 (seed 0, with twice the policy steps). Contacts make single
        // episodes chaotic: 100 evaluation episodes resolve differences that 24 did not
        // (the same checkpoint gave 5.39 m and 5.85 m on 24).
        (_, Preset::Cpu) => (halfcheetah.then_some(400), 800, 100),
        (_, Preset::Regress) => (Some(if halfcheetah { 150 } else { 100 }), 300, 50),
        (_, Preset::Paper) => (None, 400, 50),
    };
    Budget {
        horizon,
        demos,
        eval_episodes,
        eval_set: EvalSet::Report,
        policy: RecurrentConfig::preset(kind, preset),
        oracle_hidden: oracle_bc::hidden_preset(kind, preset),
        bc: BcConfig::preset(kind, preset),
        dagger: DaggerConfig::preset(kind, preset),
        deconfounded: DeconfoundedConfig::preset(kind, preset),
        gail: GailConfig::preset(kind, preset),
        deconfounded_offline: OfflineConfig::preset(kind, preset),
    }
}

/// A trained (or exact) imitator.
#[allow(clippy::large_enum_variant)] // one per run; boxing buys nothing
pub enum Imitator {
    Exact(Evidence),
    Recurrent(RecurrentPolicy),
    Oracle(OracleBc),
    Markov(MarkovBc),
    Deconfounded(DeconfoundedImitator),
    DeconfoundedOffline(OfflineImitator),
    ExactBelief(ExactBeliefImitator),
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

impl fmt::Display for Shapes {
    /// As an error message names them: "18 observations, 1 entry of θ, 6 continuous actions".
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let actions = match self.head {
            ActionHead::Categorical(n) => format!("{n} discrete actions"),
            ActionHead::Gaussian(n) => format!("{n} continuous actions"),
        };
        let groups: Vec<String> = self.obs_groups.iter().map(|(n, s)| format!("{n} {s}")).collect();
        write!(
            f,
            "{} observations ({}), {} entries of θ, {actions}",
            self.obs_dim,
            groups.join(", "),
            self.latent_dim
        )
    }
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
    /// An untrained imitator of `algo`'s architecture for `kind` with `options` (beside the
    /// budget's horizon).
    pub fn build(
        algo: Algo,
        kind: EnvKind,
        options: &EnvOptions,
        shapes: &Shapes,
        budget: &Budget,
        seed: u64,
    ) -> Result<Imitator> {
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
            Algo::MarkovBc => {
                Imitator::Markov(MarkovBc::new(shapes.obs_dim, shapes.head, &budget.oracle_hidden, seed)?)
            }
            Algo::Deconfounded => Imitator::Deconfounded(DeconfoundedImitator::new(
                shapes.obs_dim,
                shapes.head,
                &shapes.obs_groups.iter().map(|g| g.1).collect::<Vec<_>>(),
                budget.deconfounded.clone(),
                seed,
            )?),
            Algo::DeconfoundedOffline => Imitator::DeconfoundedOffline(OfflineImitator::new(
                shapes.obs_dim,
                shapes.head,
                &shapes.obs_groups.iter().map(|g| g.1).collect::<Vec<_>>(),
                budget.deconfounded_offline.clone(),
                seed,
            )?),
            Algo::ExactBelief => Imitator::ExactBelief(ExactBeliefImitator::new(
                kind,
                options,
                shapes.obs_dim,
                shapes.head,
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
            Imitator::Oracle(p) => Box::new(OracleActor::new(p)),
            Imitator::Markov(p) => Box::new(MarkovActor { policy: p }),
            Imitator::Deconfounded(d) => Box::new(DeconfoundedActor::batched(d, batch)?),
            Imitator::DeconfoundedOffline(o) => Box::new(DeconfoundedActor::batched(&o.imitator, batch)?),
            Imitator::ExactBelief(e) => Box::new(ExactBeliefActor::batched(e, batch)),
            Imitator::Gail(g) => Box::new(RecurrentActor::batched(&g.generator.policy, batch)?),
        })
    }

    /// The online deconfounded imitator, or the one the offline imitator acts with: what
    /// a belief check reads.
    pub fn deconfounded(&self) -> Option<&DeconfoundedImitator> {
        match self {
            Imitator::Deconfounded(d) => Some(d),
            Imitator::DeconfoundedOffline(o) => Some(&o.imitator),
            _ => None,
        }
    }

    /// Every trainable tensor, by a name unique across the imitator's parts.
    fn vars(&self) -> Vec<(String, candle_core::Var)> {
        fn prefixed(prefix: &str, p: &crate::numerics::nn::Params) -> Vec<(String, candle_core::Var)> {
            p.vars()
                .into_iter()
                .map(|(n, v)| (format!("{prefix}.{n}"), v))
                .collect()
        }
        fn deconfounded_vars(d: &DeconfoundedImitator) -> Vec<(String, candle_core::Var)> {
            let mut v = prefixed("encoder", d.encoder.params());
            v.extend(prefixed("model", &d.model_params));
            v.extend(prefixed("policy", &d.policy.params));
            v
        }
        match self {
            Imitator::Exact(_) => Vec::new(),
            Imitator::Recurrent(p) => prefixed("policy", &p.params),
            Imitator::Oracle(p) => prefixed("oracle", &p.params),
            Imitator::Markov(p) => prefixed("policy", p.params()),
            Imitator::Deconfounded(d) => deconfounded_vars(d),
            Imitator::DeconfoundedOffline(o) => {
                let mut v = deconfounded_vars(&o.imitator);
                v.extend(prefixed("offline_encoder", &o.offline_encoder.params));
                v
            }
            Imitator::ExactBelief(e) => prefixed("policy", &e.policy.params),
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
            Imitator::Markov(p) => Some(p.norm()),
            Imitator::Deconfounded(d) => Some(d.encoder.obs_norm()),
            Imitator::DeconfoundedOffline(o) => Some(o.obs_norm()),
            Imitator::ExactBelief(e) => Some(&e.obs_norm),
            Imitator::Gail(g) => Some(&g.generator.policy.obs_norm),
        }
    }

    fn set_normalizer(&mut self, norm: RunningNorm) {
        match self {
            Imitator::Exact(_) => {}
            Imitator::Recurrent(p) => p.obs_norm = norm,
            Imitator::Oracle(p) => p.norm = norm,
            Imitator::Markov(p) => p.set_norm(norm),
            Imitator::Deconfounded(d) => d.encoder.set_obs_norm(norm),
            Imitator::DeconfoundedOffline(o) => o.set_obs_norm(norm),
            Imitator::ExactBelief(e) => e.obs_norm = norm,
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
    /// The demonstrations it learned from (none for the exact answers).
    pub demos: Vec<Episode>,
    pub interaction: Interaction,
}

/// What a learner took from the world while it trained, counted outside the learner: the
/// steps of every environment made from its options (by the env layer's
/// [`envs::StepLedger`]) and the observations it asked the expert to label. Collecting the
/// demonstrations comes before training and is not counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Interaction {
    pub env_steps_in_training: u64,
    pub expert_queries_in_training: u64,
}

/// An expert that counts the observations it labels.
struct CountingExpert<'a> {
    expert: &'a dyn ExpertPolicy,
    queries: std::sync::atomic::AtomicU64,
}

impl ExpertPolicy for CountingExpert<'_> {
    fn act(&self, obs: &[envs::Observation], rng: &mut rand_chacha::ChaCha8Rng) -> Result<Vec<envs::OwnedAction>> {
        self.queries
            .fetch_add(obs.len() as u64, std::sync::atomic::Ordering::Relaxed);
        self.expert.act(obs, rng)
    }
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
    train_sharing(kind, algo, budget, env, seed, expert, &DemoCache::default(), on_point)
}

/// [`train`], taking the demonstrations from `demos`, which collects each seed's once for
/// every learner that shares it (the cells of one bench).
#[allow(clippy::too_many_arguments)] // `train`'s arguments and the cache
pub fn train_sharing(
    kind: EnvKind,
    algo: Algo,
    budget: &Budget,
    env: &EnvOptions,
    seed: u64,
    expert: &dyn ExpertPolicy,
    demos: &DemoCache,
    on_point: &mut dyn FnMut(&CurvePoint),
) -> Result<Trained> {
    if !algo.applies_to(kind) {
        return Err(AgentError::Config(format!("`{algo}` does not run on {kind}")));
    }
    let start = Instant::now();
    let options = budget.env_options(env);
    let shapes = Shapes::of(kind, &options)?;
    let mut imitator = Imitator::build(algo, kind, &options, &shapes, budget, streams::init(seed))?;
    if let Imitator::Exact(_) = imitator {
        return Ok(Trained {
            imitator,
            curve: Vec::new(),
            demos: Vec::new(),
            wall_s: start.elapsed().as_secs_f64(),
            interaction: Interaction::default(),
        });
    }
    let demos = demos.get(kind, budget, env, expert, seed)?;
    // θ reaches only a learner that may read it; the others learn from demonstrations
    // without it (the harness keeps it, for the belief check).
    let seen: std::borrow::Cow<[Episode]> = if algo.reads_latent() {
        std::borrow::Cow::Borrowed(&demos)
    } else {
        std::borrow::Cow::Owned(
            demos
                .iter()
                .map(|e| Episode {
                    latent: Vec::new(),
                    ..e.clone()
                })
                .collect(),
        )
    };
    let obs_rows: Vec<Vec<f64>> = seen.iter().flat_map(|e| e.obs.iter().cloned()).collect();
    let norm = fitted(&shapes, &obs_rows);
    if let Imitator::Oracle(p) = &mut imitator {
        p.fit_normalizer(&seen, &norm);
    } else {
        imitator.set_normalizer(norm);
    }
    let train_seed = streams::training(seed);
    // From here on every env step and expert label is counted.
    let ledger = envs::StepLedger::counting();
    let options = EnvOptions {
        ledger: ledger.clone(),
        ..options
    };
    let counted = CountingExpert {
        expert,
        queries: Default::default(),
    };
    let curve = match &imitator {
        Imitator::Exact(_) => Vec::new(),
        Imitator::Recurrent(p) if algo == Algo::NaiveBc => {
            let losses = naive_bc::train(p, &seen, &budget.bc, train_seed, on_point)?;
            chunked(&losses, LOSS_CURVE_POINTS, "loss")
        }
        Imitator::Recurrent(p) => dagger::train(
            p,
            &budget.dagger,
            kind,
            &options,
            |obs, rng| counted.act(obs, rng),
            train_seed,
            on_point,
        )?,
        Imitator::Oracle(p) => chunked(
            &p.train(&seen, &budget.bc, train_seed, on_point)?,
            LOSS_CURVE_POINTS,
            "loss",
        ),
        Imitator::Markov(p) => chunked(
            &p.train(&seen, &budget.bc, train_seed, on_point)?,
            LOSS_CURVE_POINTS,
            "loss",
        ),
        Imitator::Deconfounded(d) => d.train(&seen, kind, &options, train_seed, on_point)?,
        Imitator::DeconfoundedOffline(o) => o.train(&seen, train_seed, on_point)?,
        Imitator::ExactBelief(e) => e.train(&seen, train_seed, on_point)?,
        Imitator::Gail(g) => g.train(&seen, kind, &options, train_seed, on_point)?,
    };
    drop(seen);
    if let Some(bad) = curve.iter().flat_map(|p| p.values.iter()).find(|(_, v)| !v.is_finite()) {
        return Err(AgentError::Diverged(format!("{} became {}", bad.0, bad.1)));
    }
    let interaction = Interaction {
        env_steps_in_training: ledger.steps(),
        expert_queries_in_training: counted.queries.into_inner(),
    };
    Ok(Trained {
        imitator,
        curve,
        demos,
        wall_s: start.elapsed().as_secs_f64(),
        interaction,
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
        .map(|i| streams::demo_episode(seed, i))
        .collect();
    demonstrations(
        expert,
        kind,
        &budget.env_options(env),
        &seeds,
        streams::demo_actions(seed),
    )
}

/// The demonstrations of every seed one bench trains on, collected once each: all of a
/// seed's learners learn from the same episodes ([`demos_for`] of that seed), and on the
/// robots collecting them was 15–40% of a cell's time. One cache serves one env, budget
/// and expert; a learner that asks for a seed another is collecting waits for it.
#[derive(Default)]
pub struct DemoCache {
    by_seed: std::sync::Mutex<HashMap<u64, Arc<SeedDemos>>>,
}

/// One seed's demonstrations once collected; its lock is held while they are collected.
type SeedDemos = std::sync::Mutex<Option<Arc<Vec<Episode>>>>;

impl DemoCache {
    /// A cache that already holds `demos` as seed `seed`'s demonstrations (episodes from
    /// elsewhere: a dataset, or a test's).
    pub fn given(seed: u64, demos: Vec<Episode>) -> DemoCache {
        let cache = DemoCache::default();
        cache
            .by_seed
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .insert(seed, Arc::new(std::sync::Mutex::new(Some(Arc::new(demos)))));
        cache
    }

    /// [`demos_for`] of `seed`, collected at the first call and copied from then on.
    pub fn get(
        &self,
        kind: EnvKind,
        budget: &Budget,
        env: &EnvOptions,
        expert: &dyn ExpertPolicy,
        seed: u64,
    ) -> Result<Vec<Episode>> {
        let slot = self
            .by_seed
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .entry(seed)
            .or_default()
            .clone();
        let mut slot = slot.lock().unwrap_or_else(|p| p.into_inner());
        let demos = match &*slot {
            Some(demos) => demos.clone(),
            None => slot
                .insert(Arc::new(demos_for(kind, budget, env, expert, seed)?))
                .clone(),
        };
        Ok(demos.as_ref().clone())
    }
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
        Algo::OracleBc | Algo::MarkovBc => MLP_ROW * supervised(bc.grad_steps, bc.batch_episodes),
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
        Algo::DeconfoundedOffline => {
            let o = &budget.deconfounded_offline;
            let d = &o.pieces;
            let synthetic = match o.synthetic_horizon {
                0 => t,
                h => h as f64,
            };
            // The VAE reads every step through q_off and π_η; q_on's ELBO runs on the
            // synthetic trajectories; generating them is an MLP row per step.
            let vae = 3.0 * MLP_ROW * supervised(d.policy_steps, d.batch_episodes);
            let elbo = MLP_ROW
                * d.encoder_steps as f64
                * d.batch_episodes as f64
                * synthetic
                * (1.0 + d.prediction_steps as f64);
            let generate = 2.0 * MLP_ROW * d.episodes_per_iteration as f64 * synthetic;
            d.iterations as f64 * (vae + elbo + generate)
        }
        Algo::ExactBelief => {
            let d = &budget.deconfounded;
            MLP_ROW * d.iterations as f64 * supervised(d.policy_steps, d.batch_episodes)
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
    /// The SHA-256 of `imitator.safetensors` as written beside this record, so that weights
    /// damaged or copied from another run are refused (absent in older checkpoints).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights_sha256: Option<String>,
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
            weights_sha256: None,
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
    // A checkpoint that could not be loaded again is refused now, not at its first use.
    if let Some(norm) = imitator.normalizer() {
        norm.check().map_err(|e| {
            AgentError::Diverged(format!(
                "the observation statistics are not finite ({e}); an option or budget value is too large for this env"
            ))
        })?;
    }
    let weights = dir.join("imitator.safetensors");
    save_tensors(&weights, &tensors)?;
    // Weights without their metadata are half a checkpoint (and beside an older
    // imitator.json, another run's): they go if the metadata cannot be written.
    let half_written = |_: &AgentError| {
        let _ = std::fs::remove_file(&weights);
    };
    let meta = ImitatorMeta {
        format: FORMAT,
        obs_norm: imitator.normalizer().cloned(),
        weights_sha256: Some(sha256_hex(&weights).inspect_err(half_written)?),
        ..meta.clone()
    };
    save_json(&dir.join("imitator.json"), &meta).inspect_err(half_written)
}

/// Loads a checkpoint written by [`save`], checking it against `kind` when given.
pub fn load(dir: &Path, kind: Option<EnvKind>) -> Result<(Imitator, ImitatorMeta)> {
    let json = dir.join("imitator.json");
    let bad = |detail: String| AgentError::Checkpoint {
        path: json.display().to_string(),
        detail,
    };
    match std::fs::metadata(&json) {
        Err(_) => {
            return Err(bad(
                "no imitator here; train one with `deconfound train --env ENV --algo ALGO --out DIR`".into(),
            ))
        }
        Ok(m) if !m.is_file() => return Err(bad("is not a regular file (a folder, a device or a pipe)".into())),
        Ok(_) => {}
    }
    let meta: ImitatorMeta = load_json_strict(&json)?;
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
    // What a user may have edited is checked before anything is built from it.
    let shapes = Shapes::of(env, &meta.env()).map_err(|e| bad(format!("`env_options`: {e}")))?;
    meta.budget
        .check(env, &meta.env_options)
        .map_err(|e| bad(format!("budget: {e}")))?;
    if shapes != meta.shapes {
        return Err(bad(format!(
            "the imitator is built for {}, and {env} has {}; it belongs to another env or version: retrain it",
            meta.shapes, shapes
        )));
    }
    let mut imitator = Imitator::build(algo, env, &meta.env(), &shapes, &meta.budget, 0)?;
    let vars = imitator.vars();
    if !vars.is_empty() {
        let weights = dir.join("imitator.safetensors");
        restore_vars(&weights, &vars, &load_tensors(&weights)?)?;
        // After the values' own checks, which name what is wrong more closely (a NaN).
        check_recorded_sha256(&weights, meta.weights_sha256.as_deref(), &json, "imitator")?;
    }
    if meta.obs_norm.is_none() && imitator.normalizer().is_some() {
        return Err(bad(
            "observation normaliser (`obs_norm`) is missing; the file is damaged: train the imitator again".into(),
        ));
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

#[cfg(test)]
mod tests {
    use super::ImitatorMeta;

    /// Every checkpoint the repository ships parses under the strict reading `load` uses.
    #[test]
    fn every_committed_imitator_json_has_only_known_keys() {
        fn walk(dir: &std::path::Path, found: &mut Vec<std::path::PathBuf>) {
            for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
                let path = entry.path();
                if path.is_dir() {
                    walk(&path, found);
                } else if path.file_name().is_some_and(|n| n == "imitator.json") {
                    found.push(path);
                }
            }
        }
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut found = Vec::new();
        walk(&root.join("results"), &mut found);
        assert!(found.len() > 100, "the committed cells: {}", found.len());
        for path in found {
            let text = std::fs::read_to_string(&path).unwrap();
            if let Err(e) = crate::records::checkpoint::from_json_strict::<ImitatorMeta>(&text) {
                panic!("{}: {e}", path.display());
            }
        }
    }
}
