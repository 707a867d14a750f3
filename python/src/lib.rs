//! `deconfound._native`: the Rust side of the Python package. It holds environments (one, or
//! a batch stepped in parallel), the shipped experts, the learners' demonstrations and the
//! evaluation protocol's references and statistics; `deconfound/*.py` turns them into
//! Gymnasium environments and numpy arrays.
//!
//! Arrays leave as little-endian `bytearray`s that Python wraps with `numpy.frombuffer`
//! (writable, no second copy) and arrive as `bytes`: no per-element Python objects, and no
//! numpy C API in a wheel built once for every CPython ≥ 3.9. Every error becomes a
//! `deconfound.Error` with the one-line message the command line prints; the GIL is
//! released while environments step.

use agents::acting::episode::Episode;
use agents::acting::eval::eval_seeds;
use agents::acting::policy::ExpertPolicy;
use agents::orchestration::learners::{budget, demos_for};
use agents::orchestration::protocol::{references, References};
use agents::orchestration::stats::score_stats;
use agents::presets::Preset;
use envs::{Action, ActionSpace, AntIndicator, EnvKind, EnvOptions, Observation, OwnedAction};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyByteArray, PyDict};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::fmt::Display;
use std::sync::{Mutex, MutexGuard};

create_exception!(
    _native,
    Error,
    PyValueError,
    "An error of the harness: a bad option, action or call, with what to do instead."
);

/// The Python exception for any harness error, on one line.
fn err(e: impl Display) -> PyErr {
    Error::new_err(envs::one_line(&e.to_string()))
}

/// The most environments one batch holds (each is a MuJoCo model and data, ~1 MB for ant).
const MAX_NUM_ENVS: usize = 4096;
/// The most demonstrations one call collects.
const MAX_DEMOS: usize = 100_000;
/// The most values (observations and actions) one call hands back: 2 GiB of f64.
const MAX_DEMO_VALUES: usize = 1 << 28;

fn kind_of(name: &str) -> PyResult<EnvKind> {
    name.parse().map_err(err)
}

fn preset_of(name: &str) -> PyResult<Preset> {
    name.parse().map_err(err)
}

/// The options a user passes as keyword arguments. Each caller builds the env (or its
/// spec) from them next, and the env refuses what it cannot take, with the command line's
/// message.
fn options_of(horizon: Option<usize>, indicator_noise: Option<f64>, indicator: Option<&str>) -> PyResult<EnvOptions> {
    let indicator = indicator.map(|s| s.parse::<AntIndicator>()).transpose().map_err(err)?;
    let options = EnvOptions {
        horizon,
        indicator_noise,
        indicator,
        ..Default::default()
    };
    Ok(options)
}

fn f64_bytes<'py>(py: Python<'py>, values: impl Iterator<Item = f64>) -> Bound<'py, PyByteArray> {
    let bytes: Vec<u8> = values.flat_map(f64::to_le_bytes).collect();
    PyByteArray::new(py, &bytes)
}

fn i64_bytes<'py>(py: Python<'py>, values: impl Iterator<Item = i64>) -> Bound<'py, PyByteArray> {
    let bytes: Vec<u8> = values.flat_map(i64::to_le_bytes).collect();
    PyByteArray::new(py, &bytes)
}

/// `bytes` of `n` rows of `width` little-endian f64s, checked for size.
fn read_f64(bytes: &[u8], rows: usize, width: usize, what: &str) -> PyResult<Vec<f64>> {
    if Some(bytes.len()) != rows.checked_mul(width).and_then(|v| v.checked_mul(8)) {
        return Err(err(format!(
            "{what}: expected {rows} x {width} float64 values, got {} bytes",
            bytes.len()
        )));
    }
    Ok(bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap_or_default()))
        .collect())
}

fn read_i64(bytes: &[u8], rows: usize, what: &str) -> PyResult<Vec<i64>> {
    if Some(bytes.len()) != rows.checked_mul(8) {
        return Err(err(format!(
            "{what}: expected {rows} int64 values, got {} bytes",
            bytes.len()
        )));
    }
    Ok(bytes
        .chunks_exact(8)
        .map(|c| i64::from_le_bytes(c.try_into().unwrap_or_default()))
        .collect())
}

/// The arm a Python integer names, refused when out of range.
fn arm(env: &'static str, value: i64, arms: usize) -> PyResult<usize> {
    usize::try_from(value)
        .ok()
        .filter(|&a| a < arms)
        .ok_or_else(|| err(format!("arm {value} does not exist: {env} has arms 0..{arms}")))
}

/// The spec of `kind` with `options`, as a dict.
fn spec_dict<'py>(py: Python<'py>, kind: EnvKind, options: &EnvOptions) -> PyResult<Bound<'py, PyDict>> {
    let spec = kind.spec(options).map_err(err)?;
    let d = PyDict::new(py);
    d.set_item("env", kind.name())?;
    d.set_item("imitator_obs_dim", spec.imitator_obs_dim)?;
    d.set_item("expert_obs_dim", spec.expert_obs_dim)?;
    d.set_item("latent_dim", spec.latent_dim)?;
    d.set_item("horizon", spec.horizon)?;
    d.set_item("metric_name", spec.metric_name)?;
    match &spec.action_space {
        ActionSpace::Box { low, high } => {
            d.set_item("action", "box")?;
            d.set_item("low", low.clone())?;
            d.set_item("high", high.clone())?;
        }
        ActionSpace::Discrete { n } => {
            d.set_item("action", "discrete")?;
            d.set_item("n", *n)?;
        }
    }
    let resolved = kind.resolve(options);
    d.set_item("indicator_noise", resolved.indicator_noise)?;
    d.set_item("indicator", resolved.indicator.map(|i| i.name()))?;
    Ok(d)
}

/// Decodes one batch of actions: `n` rows of floats (box) or `n` arms (discrete).
fn actions_of(space: &ActionSpace, env: &'static str, bytes: &[u8], n: usize) -> PyResult<Vec<OwnedAction>> {
    match space {
        ActionSpace::Box { low, .. } => {
            let dim = low.len();
            let flat = read_f64(bytes, n, dim, "actions")?;
            // Every row is checked before any env steps: a refused batch changes nothing.
            if let Some(i) = flat.iter().position(|x| !x.is_finite()) {
                let bad = envs::EnvError::NonFiniteAction {
                    index: i % dim,
                    value: flat[i],
                };
                return Err(err(format!("{env}: env {}: {bad}", i / dim)));
            }
            Ok(flat
                .chunks_exact(dim)
                .map(|a| OwnedAction::Continuous(a.to_vec()))
                .collect())
        }
        ActionSpace::Discrete { n: arms } => read_i64(bytes, n, "actions")?
            .into_iter()
            .map(|a| Ok(OwnedAction::Discrete(arm(env, a, *arms)?)))
            .collect(),
    }
}

/// Encodes actions as [`actions_of`] decodes them: rows of floats, or arms as int64.
fn actions_bytes<'a, 'py>(
    py: Python<'py>,
    actions: impl Iterator<Item = &'a OwnedAction>,
    discrete: bool,
) -> Bound<'py, PyByteArray> {
    if discrete {
        i64_bytes(
            py,
            actions.map(|a| match a {
                OwnedAction::Discrete(i) => *i as i64,
                OwnedAction::Continuous(_) => -1,
            }),
        )
    } else {
        f64_bytes(
            py,
            actions.flat_map(|a| match a {
                OwnedAction::Continuous(v) => v.clone(),
                OwnedAction::Discrete(i) => vec![*i as f64],
            }),
        )
    }
}

/// One environment, stepped from Python.
#[pyclass(module = "deconfound._native", name = "Env")]
struct NativeEnv {
    kind: EnvKind,
    options: EnvOptions,
    env: Mutex<Option<Box<dyn envs::Env>>>,
}

fn locked<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn closed(kind: EnvKind) -> PyErr {
    err(format!("{kind}: the environment is closed; make a new one"))
}

type StepOut = (Vec<f64>, Vec<f64>, f64, bool, f64);

#[pymethods]
impl NativeEnv {
    #[new]
    #[pyo3(signature = (env, horizon=None, indicator_noise=None, indicator=None))]
    fn new(env: &str, horizon: Option<usize>, indicator_noise: Option<f64>, indicator: Option<&str>) -> PyResult<Self> {
        let kind = kind_of(env)?;
        let options = options_of(horizon, indicator_noise, indicator)?;
        let built = kind.make(&options).map_err(err)?;
        Ok(NativeEnv {
            kind,
            options,
            env: Mutex::new(Some(built)),
        })
    }

    fn spec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        spec_dict(py, self.kind, &self.options)
    }

    /// Starts the episode of `seed`: (imitator observation, expert observation, θ).
    fn reset(&self, seed: u64) -> PyResult<(Vec<f64>, Vec<f64>, Vec<f64>)> {
        let mut guard = locked(&self.env);
        let env = guard.as_mut().ok_or_else(|| closed(self.kind))?;
        let obs = env.reset(seed).map_err(err)?;
        Ok((obs.imitator, obs.expert, env.latent()))
    }

    /// One step with a continuous action: (imitator obs, expert obs, reward, done, metric).
    fn step_box(&self, action: Vec<f64>) -> PyResult<StepOut> {
        self.step(Action::Continuous(&action))
    }

    /// One step pulling `arm` (the env refuses an arm it does not have).
    fn step_arm(&self, arm: usize) -> PyResult<StepOut> {
        self.step(Action::Discrete(arm))
    }

    fn close(&self) {
        locked(&self.env).take();
    }
}

impl NativeEnv {
    fn step(&self, action: Action<'_>) -> PyResult<StepOut> {
        let mut guard = locked(&self.env);
        let env = guard.as_mut().ok_or_else(|| closed(self.kind))?;
        let step = env.step(action).map_err(err)?;
        Ok((step.obs.imitator, step.obs.expert, step.reward, step.done, env.metric()))
    }
}

/// A batch of environments stepped in lockstep on every core, with Gymnasium's next-step
/// autoreset: the step after an episode ends starts the next episode of every env (these
/// envs share a horizon and never end early, so a batch always ends together).
#[pyclass(module = "deconfound._native", name = "VecEnv")]
struct NativeVecEnv {
    kind: EnvKind,
    options: EnvOptions,
    num_envs: usize,
    space: ActionSpace,
    state: Mutex<Option<VecState>>,
}

struct VecState {
    envs: envs::VecEnv,
    /// The seed the next episode of env 0 takes; env i takes `next_seed + i`.
    next_seed: u64,
    /// The seed of env 0's current episode.
    first_seed: u64,
    /// Every episode has ended: the next step resets.
    ended: bool,
    /// `reset` was called.
    started: bool,
    /// A step failed part-way: the envs are out of lockstep until a reset.
    broken: bool,
}

/// What a batch step hands back: imitator and expert observations, θ, rewards (all f64
/// bytes, row-major), whether this step reset the batch, whether the episodes ended, each
/// env's metric, and env 0's episode seed.
type VecOut<'py> = (
    Bound<'py, PyByteArray>,
    Bound<'py, PyByteArray>,
    Bound<'py, PyByteArray>,
    Bound<'py, PyByteArray>,
    bool,
    bool,
    Bound<'py, PyByteArray>,
    u64,
);

struct Batch {
    /// The seed of env 0's episode (env i's is this + i).
    first_seed: u64,
    obs: Vec<Observation>,
    latents: Vec<Vec<f64>>,
    rewards: Vec<f64>,
    metrics: Vec<f64>,
    reset: bool,
    ended: bool,
}

impl Batch {
    fn into_py(self, py: Python<'_>) -> VecOut<'_> {
        (
            f64_bytes(py, self.obs.iter().flat_map(|o| o.imitator.iter().copied())),
            f64_bytes(py, self.obs.iter().flat_map(|o| o.expert.iter().copied())),
            f64_bytes(py, self.latents.iter().flatten().copied()),
            f64_bytes(py, self.rewards.into_iter()),
            self.reset,
            self.ended,
            f64_bytes(py, self.metrics.into_iter()),
            self.first_seed,
        )
    }
}

fn reset_batch(state: &mut VecState, seed: u64) -> Result<Batch, String> {
    let n = state.envs.len() as u64;
    let end = seed
        .checked_add(n)
        .ok_or_else(|| format!("seed {seed} with {n} envs runs past the last seed; choose a smaller one"))?;
    let seeds: Vec<u64> = (seed..end).collect();
    let obs = state.envs.reset(&seeds).map_err(|e| e.to_string())?;
    state.next_seed = end;
    state.first_seed = seed;
    state.ended = false;
    state.started = true;
    state.broken = false;
    let envs = state.envs.envs();
    Ok(Batch {
        first_seed: seed,
        latents: envs.iter().map(|e| e.latent()).collect(),
        metrics: envs.iter().map(|e| e.metric()).collect(),
        rewards: vec![0.0; obs.len()],
        obs,
        reset: true,
        ended: false,
    })
}

#[pymethods]
impl NativeVecEnv {
    #[new]
    #[pyo3(signature = (env, num_envs, horizon=None, indicator_noise=None, indicator=None))]
    fn new(
        env: &str,
        num_envs: usize,
        horizon: Option<usize>,
        indicator_noise: Option<f64>,
        indicator: Option<&str>,
    ) -> PyResult<Self> {
        let kind = kind_of(env)?;
        if !(1..=MAX_NUM_ENVS).contains(&num_envs) {
            return Err(err(format!("num_envs {num_envs}: choose 1 to {MAX_NUM_ENVS}")));
        }
        let options = options_of(horizon, indicator_noise, indicator)?;
        let built = (0..num_envs)
            .map(|_| kind.make(&options))
            .collect::<Result<Vec<_>, _>>()
            .map_err(err)?;
        let space = kind.spec(&options).map_err(err)?.action_space;
        Ok(NativeVecEnv {
            kind,
            options,
            num_envs,
            space,
            state: Mutex::new(Some(VecState {
                envs: envs::VecEnv::new(built),
                next_seed: 0,
                first_seed: 0,
                ended: false,
                started: false,
                broken: false,
            })),
        })
    }

    fn spec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        spec_dict(py, self.kind, &self.options)
    }

    /// Starts episodes `seed`, `seed + 1`, … in envs 0, 1, …; without a seed, the next
    /// `num_envs` seeds after the last batch's (autoresets included).
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&self, py: Python<'py>, seed: Option<u64>) -> PyResult<VecOut<'py>> {
        let batch = py.detach(|| {
            let mut guard = locked(&self.state);
            let state = guard
                .as_mut()
                .ok_or_else(|| format!("{}: the environment is closed; make a new one", self.kind))?;
            if seed.is_none() && !state.started {
                return Err(format!("{}: the first reset needs a seed", self.kind));
            }
            let seed = seed.unwrap_or(state.next_seed);
            reset_batch(state, seed)
        });
        Ok(batch.map_err(err)?.into_py(py))
    }

    /// Steps every env with its row of `actions` (or, after the episodes ended, starts the
    /// next ones, ignoring `actions`).
    fn step<'py>(&self, py: Python<'py>, actions: &[u8]) -> PyResult<VecOut<'py>> {
        let batch = py.detach(|| -> PyResult<Batch> {
            let mut guard = locked(&self.state);
            let state = guard.as_mut().ok_or_else(|| closed(self.kind))?;
            if !state.started || state.broken {
                return Err(err(format!("{}: call reset before step", self.kind)));
            }
            if state.ended {
                return reset_batch(state, state.next_seed).map_err(err);
            }
            // Decoded here: the actions of the step that starts new episodes are ignored.
            let actions = actions_of(&self.space, self.kind.name(), actions, self.num_envs)?;
            let borrowed: Vec<Action<'_>> = actions.iter().map(OwnedAction::as_action).collect();
            let steps = state.envs.step(&borrowed).into_iter().collect::<Result<Vec<_>, _>>();
            let ended = steps.as_ref().is_ok_and(|s| s.iter().all(|s| s.done));
            let steps = match steps {
                Ok(steps) if ended || steps.iter().all(|s| !s.done) => steps,
                // Some envs stepped and one failed (a diverged simulation): the batch is no
                // longer in lockstep, so only a reset goes on.
                failed => {
                    state.broken = true;
                    let why = failed.err().map_or_else(
                        || "the episodes ended at different steps".to_string(),
                        |e| e.to_string(),
                    );
                    return Err(err(format!("{}: {why}; call reset to go on", self.kind)));
                }
            };
            state.ended = ended;
            let envs = state.envs.envs();
            let metrics = envs.iter().map(|e| e.metric()).collect();
            let latents = envs.iter().map(|e| e.latent()).collect();
            let rewards = steps.iter().map(|s| s.reward).collect();
            Ok(Batch {
                first_seed: state.first_seed,
                obs: steps.into_iter().map(|s| s.obs).collect(),
                latents,
                rewards,
                metrics,
                reset: false,
                ended,
            })
        });
        Ok(batch?.into_py(py))
    }

    fn close(&self) {
        locked(&self.state).take();
    }
}

/// The expert every learner imitates, acting on expert observations.
#[pyclass(module = "deconfound._native", name = "Expert")]
struct NativeExpert {
    kind: EnvKind,
    expert_obs_dim: usize,
    policy: Box<dyn ExpertPolicy + Send>,
    /// The bandit's expert samples; the robots' act with their mean and never draw.
    rng: Mutex<ChaCha8Rng>,
}

#[pymethods]
impl NativeExpert {
    #[new]
    #[pyo3(signature = (env, seed=0))]
    fn new(env: &str, seed: u64) -> PyResult<Self> {
        let kind = kind_of(env)?;
        Ok(NativeExpert {
            kind,
            expert_obs_dim: kind.spec(&EnvOptions::default()).map_err(err)?.expert_obs_dim,
            policy: experts::shipped_policy(kind).map_err(err)?,
            rng: Mutex::new(ChaCha8Rng::seed_from_u64(seed)),
        })
    }

    /// Actions for `n` rows of expert observations: f64 rows (robots) or int64 arms.
    fn act<'py>(&self, py: Python<'py>, obs: &[u8], n: usize) -> PyResult<Bound<'py, PyByteArray>> {
        let flat = read_f64(obs, n, self.expert_obs_dim, "expert observations")?;
        if let Some(bad) = flat.iter().find(|x| !x.is_finite()) {
            return Err(err(format!(
                "expert observations hold {bad}: they must be finite numbers"
            )));
        }
        let rows: Vec<Observation> = flat
            .chunks_exact(self.expert_obs_dim)
            .map(|r| Observation {
                expert: r.to_vec(),
                imitator: Vec::new(),
            })
            .collect();
        let actions = self.policy.act(&rows, &mut locked(&self.rng)).map_err(err)?;
        Ok(actions_bytes(py, actions.iter(), self.kind == EnvKind::Bandit))
    }
}

/// The demonstrations a learner of training seed `seed` learns from under `preset`
/// (`n` of them; default the preset's count), as arrays in a dict.
#[pyfunction]
#[pyo3(signature = (env, preset, seed, n=None, indicator_noise=None, indicator=None))]
fn demonstrations<'py>(
    py: Python<'py>,
    env: &str,
    preset: &str,
    seed: u64,
    n: Option<usize>,
    indicator_noise: Option<f64>,
    indicator: Option<&str>,
) -> PyResult<Bound<'py, PyDict>> {
    let kind = kind_of(env)?;
    let mut b = budget(kind, preset_of(preset)?);
    if let Some(n) = n {
        if !(1..=MAX_DEMOS).contains(&n) {
            return Err(err(format!("n {n}: choose 1 to {MAX_DEMOS} demonstrations")));
        }
        b.demos = n;
    }
    let options = options_of(None, indicator_noise, indicator)?;
    let env_options = b.env_options(&options);
    let spec = kind.spec(&env_options).map_err(err)?;
    let per_episode = spec.horizon * (spec.imitator_obs_dim + spec.action_dim);
    if b.demos.saturating_mul(per_episode) > MAX_DEMO_VALUES {
        return Err(err(format!(
            "{} demonstrations of {} steps would take {:.1} GB; ask for at most {}",
            b.demos,
            spec.horizon,
            (b.demos * per_episode * 8) as f64 / 1e9,
            MAX_DEMO_VALUES / per_episode
        )));
    }
    let expert = experts::shipped_policy(kind).map_err(err)?;
    let demos: Vec<Episode> = py
        .detach(|| demos_for(kind, &b, &options, expert.as_ref(), seed))
        .map_err(err)?;
    let d = PyDict::new(py);
    let seeds: Vec<u64> = (0..b.demos as u64)
        .map(|i| agents::seeds::imitation::demo_episode(seed, i))
        .collect();
    d.set_item("seeds", seeds)?;
    d.set_item("horizon", spec.horizon)?;
    d.set_item(
        "observations",
        f64_bytes(py, demos.iter().flat_map(|e| e.obs.iter().flatten().copied())),
    )?;
    d.set_item(
        "last_observations",
        f64_bytes(py, demos.iter().flat_map(|e| e.last_obs.iter().copied())),
    )?;
    d.set_item(
        "theta",
        f64_bytes(py, demos.iter().flat_map(|e| e.latent.iter().copied())),
    )?;
    let discrete = matches!(spec.action_space, ActionSpace::Discrete { .. });
    d.set_item(
        "actions",
        actions_bytes(py, demos.iter().flat_map(|e| e.actions.iter()), discrete),
    )?;
    d.set_item("spec", spec_dict(py, kind, &env_options)?)?;
    Ok(d)
}

/// The evaluation of `preset`: its seeds, the env's options with the preset's horizon, and
/// the references (random and expert mean returns, the expert's metric) on those seeds.
#[pyfunction]
#[pyo3(signature = (env, preset, indicator_noise=None, indicator=None))]
fn protocol<'py>(
    py: Python<'py>,
    env: &str,
    preset: &str,
    indicator_noise: Option<f64>,
    indicator: Option<&str>,
) -> PyResult<Bound<'py, PyDict>> {
    let kind = kind_of(env)?;
    let b = budget(kind, preset_of(preset)?);
    let options = b.env_options(&options_of(None, indicator_noise, indicator)?);
    let expert = experts::shipped_policy(kind).map_err(err)?;
    let refs: References = py
        .detach(|| references(kind, &options, b.eval_set, b.eval_episodes, expert.as_ref()))
        .map_err(err)?;
    let d = PyDict::new(py);
    d.set_item("seeds", eval_seeds(b.eval_episodes))?;
    d.set_item("horizon", kind.spec(&options).map_err(err)?.horizon)?;
    d.set_item("random_return", refs.random_return)?;
    d.set_item("expert_return", refs.expert_return)?;
    d.set_item("expert_metric", refs.expert_metric)?;
    d.set_item("spec", spec_dict(py, kind, &options)?)?;
    Ok(d)
}

/// Mean, 95% interval and interquartile mean of normalised scores, `scores[seed][episode]`,
/// as a bench summary has them (the crossed design's t interval: seeds, shared episodes and
/// their interaction; with one seed, a t interval over its episodes).
#[pyfunction]
fn score(scores: Vec<Vec<f64>>) -> PyResult<(f64, [f64; 2], f64)> {
    if scores.is_empty() || scores.iter().any(Vec::is_empty) {
        return Err(err("no scores: every training seed needs at least one episode"));
    }
    if let Some(bad) = scores.iter().flatten().find(|s| !s.is_finite()) {
        return Err(err(format!("scores hold {bad}: every episode needs a finite return")));
    }
    let stats = score_stats(&scores);
    Ok((stats.mean, stats.ci95, stats.iqm))
}

/// Mean and standard error over training seeds, as a summary's `mean_return`, `sem_return`.
#[pyfunction]
fn mean_sem(values: Vec<f64>) -> (f64, f64) {
    agents::acting::eval::mean_sem(&values)
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    agents::configure_threads(0);
    m.add("Error", m.py().get_type::<Error>())?;
    m.add("COMMIT", option_env!("DECONFOUND_COMMIT").unwrap_or("unknown"))?;
    m.add_class::<NativeEnv>()?;
    m.add_class::<NativeVecEnv>()?;
    m.add_class::<NativeExpert>()?;
    m.add_function(wrap_pyfunction!(demonstrations, m)?)?;
    m.add_function(wrap_pyfunction!(protocol, m)?)?;
    m.add_function(wrap_pyfunction!(score, m)?)?;
    m.add_function(wrap_pyfunction!(mean_sem, m)?)?;
    Ok(())
}
