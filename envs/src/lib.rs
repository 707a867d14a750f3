//! Confounded environments for imitation learning.
//!
//! Every environment hides a latent θ from the imitator: a step returns what the expert
//! sees (θ included) and what the imitator sees (θ excluded), and θ itself stays readable
//! through [`Env::latent`] for oracle baselines and evaluation.

mod ant;
mod bandit;
mod halfcheetah;
mod ledger;
pub mod perf;
mod rollout;
mod sim;
mod vec_env;

pub use ant::{ant_reward, AntGoal, AntIndicator, AntParams, CARTESIAN_STD, POLAR_STD};
pub use bandit::{Bandit, BanditParams};
pub use halfcheetah::{halfcheetah_reward, HalfCheetahParams, HalfCheetahSpeed};
pub use ledger::StepLedger;
pub use mujoco_sys::{Data, GeomType, MjError, Model};
pub use rollout::{run_episode, EpisodeResult};
pub use vec_env::VecEnv;

use rand::Rng;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// An action handed to [`Env::step`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action<'a> {
    /// A vector in the action box (clipped to it).
    Continuous(&'a [f64]),
    /// The index of a discrete choice (a bandit arm, 0-based).
    Discrete(usize),
}

/// An action that owns its data, as a policy returns it.
#[derive(Debug, Clone, PartialEq)]
pub enum OwnedAction {
    Continuous(Vec<f64>),
    Discrete(usize),
}

impl OwnedAction {
    pub fn as_action(&self) -> Action<'_> {
        match self {
            OwnedAction::Continuous(a) => Action::Continuous(a),
            OwnedAction::Discrete(i) => Action::Discrete(*i),
        }
    }
}

/// What an environment accepts as an action.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum ActionSpace {
    Box { low: Vec<f64>, high: Vec<f64> },
    Discrete { n: usize },
}

impl ActionSpace {
    /// Length of a continuous action, or number of discrete choices.
    pub fn dim(&self) -> usize {
        match self {
            ActionSpace::Box { low, .. } => low.len(),
            ActionSpace::Discrete { n } => *n,
        }
    }

    /// A uniformly random action (box: uniform per coordinate; discrete: uniform index),
    /// written into `buf` for continuous spaces.
    pub fn sample<'a, R: Rng>(&self, rng: &mut R, buf: &'a mut Vec<f64>) -> Action<'a> {
        match self {
            ActionSpace::Box { low, high } => {
                buf.clear();
                buf.extend(low.iter().zip(high).map(|(&l, &h)| rng.random_range(l..=h)));
                Action::Continuous(buf)
            }
            ActionSpace::Discrete { n } => Action::Discrete(rng.random_range(0..*n)),
        }
    }

    /// As [`ActionSpace::sample`], returning an owned action.
    pub fn sample_owned<R: Rng>(&self, rng: &mut R) -> OwnedAction {
        let mut buf = Vec::new();
        match self.sample(rng, &mut buf) {
            Action::Continuous(_) => OwnedAction::Continuous(buf),
            Action::Discrete(i) => OwnedAction::Discrete(i),
        }
    }
}

/// Static description of an environment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EnvSpec {
    pub name: &'static str,
    pub expert_obs_dim: usize,
    pub imitator_obs_dim: usize,
    /// Length of a continuous action or number of discrete actions.
    pub action_dim: usize,
    pub action_space: ActionSpace,
    pub horizon: usize,
    /// Physics steps per environment step (1 for the bandit).
    pub frame_skip: usize,
    /// Length of [`Env::latent`].
    pub latent_dim: usize,
    /// Name of the episode metric reported by [`Env::metric`].
    pub metric_name: &'static str,
    /// The imitator observation's parts, in order: (name, size). Learners that reconstruct
    /// observations weigh each group equally.
    pub obs_groups: &'static [(&'static str, usize)],
}

/// The two views of the state after a reset or step.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// What the expert acts on: the imitator's base observation plus θ.
    pub expert: Vec<f64>,
    /// What every imitator sees: θ is never part of it.
    pub imitator: Vec<f64>,
}

/// The outcome of one environment step.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub obs: Observation,
    pub reward: f64,
    /// The episode reached its horizon (these environments never terminate early).
    pub done: bool,
}

/// Errors an environment reports instead of stepping silently.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum EnvError {
    #[error("action has {got} entries but {env} takes {expected}")]
    ActionLength {
        env: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("action entry {index} is {value}: actions must be finite numbers")]
    NonFiniteAction { index: usize, value: f64 },
    #[error("{env} takes {expected} actions, got a {got} one")]
    ActionKind {
        env: &'static str,
        expected: &'static str,
        got: &'static str,
    },
    #[error("arm {arm} does not exist: {env} has arms 0..{arms}")]
    ArmOutOfRange { env: &'static str, arm: usize, arms: usize },
    #[error("{env}: the episode is over (or was never started); call reset first")]
    NotRunning { env: &'static str },
    #[error("{env}: simulation diverged at step {step}: {detail}")]
    Diverged {
        env: &'static str,
        step: usize,
        detail: String,
    },
    #[error("invalid {env} parameter: {detail}")]
    BadParameter { env: &'static str, detail: String },
    #[error("policy failed: {0}")]
    Policy(String),
    #[error(transparent)]
    MuJoCo(#[from] MjError),
}

/// A confounded environment.
pub trait Env: Send {
    fn spec(&self) -> &EnvSpec;
    /// Starts an episode. The same seed gives a bit-identical episode for the same actions.
    fn reset(&mut self, seed: u64) -> Result<Observation, EnvError>;
    /// Advances one step. Invalid actions are errors, never silent steps.
    fn step(&mut self, action: Action<'_>) -> Result<Step, EnvError>;
    /// The hidden θ of the current episode, in the form the expert sees it.
    fn latent(&self) -> Vec<f64>;
    /// The episode's task metric so far (see [`EnvSpec::metric_name`]).
    fn metric(&self) -> f64;
    /// Steps taken in the current episode.
    fn t(&self) -> usize;
    /// The MuJoCo state, for recording scenes (`None` for non-MuJoCo environments).
    fn physics(&self) -> Option<&Data> {
        None
    }
}

/// The environments this harness ships.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EnvKind {
    HalfCheetahSpeed,
    AntGoal,
    Bandit,
}

impl EnvKind {
    pub const ALL: [EnvKind; 3] = [EnvKind::HalfCheetahSpeed, EnvKind::AntGoal, EnvKind::Bandit];

    pub fn name(self) -> &'static str {
        match self {
            EnvKind::HalfCheetahSpeed => "halfcheetah-speed",
            EnvKind::AntGoal => "ant-goal",
            EnvKind::Bandit => "bandit",
        }
    }

    pub fn is_mujoco(self) -> bool {
        !matches!(self, EnvKind::Bandit)
    }

    /// The spec (sizes, horizon, action space, metric) of the environment `options` give.
    pub fn spec(self, options: &EnvOptions) -> Result<EnvSpec, EnvError> {
        Ok(self.make(options)?.spec().clone())
    }

    /// `options` with every parameter the env leaves to its default written out, so two
    /// option sets that build the same environment compare equal (a recorded `{}` and an
    /// explicit `--indicator-noise 0.2` on halfcheetah-speed). Options the env does not
    /// have are kept, for [`EnvKind::make`] to refuse.
    pub fn resolve(self, options: &EnvOptions) -> EnvOptions {
        let (horizon, indicator_noise, indicator) = match self {
            EnvKind::HalfCheetahSpeed => {
                let p = HalfCheetahParams::default();
                (
                    p.horizon,
                    Some(options.indicator_noise.unwrap_or(p.indicator_noise)),
                    options.indicator,
                )
            }
            EnvKind::AntGoal => {
                let p = AntParams::default();
                // An encoding named without a noise brings its own σ.
                let std = options.indicator.map_or(p.indicator_std, AntIndicator::default_std);
                let noise = options.indicator_noise.unwrap_or(std);
                (p.horizon, Some(noise), Some(options.indicator.unwrap_or(p.indicator)))
            }
            EnvKind::Bandit => (
                BanditParams::default().horizon,
                options.indicator_noise,
                options.indicator,
            ),
        };
        EnvOptions {
            horizon: Some(options.horizon.unwrap_or(horizon)),
            indicator_noise,
            indicator,
            ledger: StepLedger::default(),
        }
    }

    /// Builds the environment with its default parameters, with optional overrides.
    pub fn make(self, options: &EnvOptions) -> Result<Box<dyn Env>, EnvError> {
        if let Some(h) = options.horizon.filter(|&h| h > MAX_HORIZON) {
            return Err(EnvError::BadParameter {
                env: self.name(),
                detail: format!("a horizon of {h} steps is above the limit of {MAX_HORIZON}"),
            });
        }
        let resolved = self.resolve(options);
        let env: Box<dyn Env> = match self {
            EnvKind::HalfCheetahSpeed => {
                let mut p = HalfCheetahParams::default();
                p.horizon = resolved.horizon.unwrap_or(p.horizon);
                p.indicator_noise = resolved.indicator_noise.unwrap_or(p.indicator_noise);
                options.no_encoding("halfcheetah-speed")?;
                Box::new(HalfCheetahSpeed::new(p)?)
            }
            EnvKind::AntGoal => {
                let mut p = AntParams::default();
                p.horizon = resolved.horizon.unwrap_or(p.horizon);
                p.indicator = resolved.indicator.unwrap_or(p.indicator);
                p.indicator_std = resolved.indicator_noise.unwrap_or(p.indicator_std);
                Box::new(AntGoal::new(p)?)
            }
            EnvKind::Bandit => {
                let mut p = BanditParams::default();
                p.horizon = resolved.horizon.unwrap_or(p.horizon);
                if options.indicator_noise.is_some() {
                    return Err(EnvError::BadParameter {
                        env: "bandit",
                        detail: "the bandit has no indicator noise".into(),
                    });
                }
                options.no_encoding("bandit")?;
                Box::new(Bandit::new(p)?)
            }
        };
        Ok(options.ledger.attach(env))
    }
}

/// An error report on one line: MuJoCo's messages (and error chains holding them) span
/// several, and a command line or a Python exception shows one.
pub fn one_line(text: &str) -> String {
    text.split('\n')
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("; ")
}

/// The longest episode any environment runs: learners keep whole episodes in memory (the
/// paper's longest is 1000 steps), so a typo such as 10⁸ must be an error, not 100 GB.
pub const MAX_HORIZON: usize = 100_000;

impl fmt::Display for EnvKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for EnvKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        EnvKind::ALL.into_iter().find(|k| k.name() == s).ok_or_else(|| {
            let names: Vec<_> = EnvKind::ALL.iter().map(|k| k.name()).collect();
            format!("unknown environment `{s}`; choose one of {}", names.join(", "))
        })
    }
}

/// Overrides of an environment's default parameters (`None`: the env's default). Saved
/// with every imitator, cell and summary, so a result says which environment it is from.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EnvOptions {
    /// Episode length (reduced horizons for tests).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub horizon: Option<usize>,
    /// The confounding strength. HalfCheetah: probability that the indicator is replaced
    /// by a random sign; Ant: standard deviation of the indicator noise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub indicator_noise: Option<f64>,
    /// Ant: the indicator's encoding (its noise defaults to the encoding's own σ).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub indicator: Option<AntIndicator>,
    /// Where the environments made from these options count their steps (not saved; off
    /// unless set).
    #[serde(skip)]
    pub ledger: StepLedger,
}

impl EnvOptions {
    /// The options of `self` with `horizon` filled in where `self` has none.
    pub fn with_horizon(&self, horizon: Option<usize>) -> EnvOptions {
        EnvOptions {
            horizon: self.horizon.or(horizon),
            ..self.clone()
        }
    }

    fn no_encoding(&self, env: &'static str) -> Result<(), EnvError> {
        match self.indicator {
            Some(i) => Err(EnvError::BadParameter {
                env,
                detail: format!("the indicator encoding `{i}` exists only for ant-goal"),
            }),
            None => Ok(()),
        }
    }
}

/// Checks a continuous action and clips it into `[low, high]`, writing into `out`.
pub(crate) fn clip_action(
    env: &'static str,
    action: Action<'_>,
    ranges: &[[f64; 2]],
    out: &mut [f64],
) -> Result<(), EnvError> {
    let a = match action {
        Action::Continuous(a) => a,
        Action::Discrete(_) => {
            return Err(EnvError::ActionKind {
                env,
                expected: "continuous",
                got: "discrete",
            })
        }
    };
    if a.len() != ranges.len() {
        return Err(EnvError::ActionLength {
            env,
            expected: ranges.len(),
            got: a.len(),
        });
    }
    for (i, ((&x, [lo, hi]), o)) in a.iter().zip(ranges).zip(out.iter_mut()).enumerate() {
        if !x.is_finite() {
            return Err(EnvError::NonFiniteAction { index: i, value: x });
        }
        *o = x.clamp(*lo, *hi);
    }
    Ok(())
}
