//! PPO experts for the robot environments: the config used for each env, training with
//! periodic checkpoints and exact resume, the shipped weights (kept in `experts/<env>/` and
//! embedded in the binary, so that they travel with it), and loading them for every later
//! learner.

use agents::acting::eval::{eval_seeds, mean_sem, run_lockstep};
use agents::algorithms::ppo::{GaussianActorCritic, IterationStats, PpoConfig, PpoTrainer};
use agents::numerics::normalizer::RunningNorm;
use agents::records::checkpoint::{
    check_recorded_sha256, load_json_strict, load_sealed_tensors, load_tensors, restore_vars, save_json,
    save_sealed_tensors, save_tensors, sha256_hex,
};
use agents::records::curve::write_csv;
use agents::{AgentError, Result};
use candle_core::{DType, Device, Tensor};
use envs::{EnvKind, EnvOptions, EpisodeResult, Observation, OwnedAction};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Version of the expert file format.
pub const FORMAT: u32 = 1;

/// The PPO hyperparameters used to train each env's expert.
pub fn ppo_config(kind: EnvKind) -> Result<PpoConfig> {
    // 16 envs × horizon 1000, 10 epochs of minibatches of 1024, 3 M steps, with γ 0.99,
    // λ 0.95, clip 0.2, lr 3·10⁻⁴ decaying to 0, reward normalisation (PpoConfig::standard).
    let base = PpoConfig {
        lr_decay: true,
        normalize_reward: true,
        ..PpoConfig::standard(16, vec![64, 64], 10, 1024, 3_000_000)
    };
    match kind {
        EnvKind::HalfCheetahSpeed => Ok(base),
        // 64 envs × horizon 200: rollouts of 12800 steps, 5 epochs of 6 minibatches of 2048
        // (30 gradient steps each). 32 envs with 10 epochs of 1024 (60 steps per 6400) ended
        // at return −1150 and distance 3.6 after 10 M steps, its clip fraction ~0.25. This
        // config at 10 M steps reached −940 / 1.61 and was still improving when the decayed
        // learning rate reached zero, hence 20 M (−735 / 1.06). The shipped expert is this
        // run extended to 40 M steps (`--steps 40000000 --extend`): −530 / 0.47.
        EnvKind::AntGoal => Ok(PpoConfig {
            num_envs: 64,
            epochs: 5,
            minibatch_size: 2048,
            total_steps: 20_000_000,
            ..base
        }),
        EnvKind::Bandit => Err(AgentError::Config(
            "the bandit's expert is known exactly (docs/design.md §3.3); it is not trained".into(),
        )),
    }
}

/// The shipped expert of an env as built into the binary: (`expert.json`,
/// `expert.safetensors`).
fn embedded(kind: EnvKind) -> Option<(&'static str, &'static [u8])> {
    match kind {
        EnvKind::HalfCheetahSpeed => Some((
            include_str!("../halfcheetah-speed/expert.json"),
            include_bytes!("../halfcheetah-speed/expert.safetensors"),
        )),
        EnvKind::AntGoal => Some((
            include_str!("../ant-goal/expert.json"),
            include_bytes!("../ant-goal/expert.safetensors"),
        )),
        EnvKind::Bandit => None,
    }
}

/// Where `expert train` writes unless told otherwise: never over a shipped expert.
pub fn default_train_dir(kind: EnvKind) -> PathBuf {
    Path::new("runs").join("experts").join(kind.name())
}

/// Evaluation of an expert on the fixed evaluation seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    pub episodes: usize,
    pub mean_return: f64,
    pub sem_return: f64,
    pub metric_name: String,
    pub mean_metric: f64,
    pub sem_metric: f64,
}

impl EvalSummary {
    pub fn from_episodes(kind: EnvKind, episodes: &[EpisodeResult]) -> Result<EvalSummary> {
        let spec = kind.spec(&EnvOptions::default())?;
        let (mean_return, sem_return) = mean_sem(&episodes.iter().map(|e| e.ret).collect::<Vec<_>>());
        let (mean_metric, sem_metric) = mean_sem(&episodes.iter().map(|e| e.metric).collect::<Vec<_>>());
        Ok(EvalSummary {
            episodes: episodes.len(),
            mean_return,
            sem_return,
            metric_name: spec.metric_name.to_string(),
            mean_metric,
            sem_metric,
        })
    }
}

/// The JSON beside an expert's weights.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ExpertMeta {
    pub format: u32,
    pub env: String,
    pub expert_obs_dim: usize,
    pub action_dim: usize,
    pub config: PpoConfig,
    pub seed: u64,
    pub env_steps: u64,
    pub iterations: u64,
    pub wall_s: f64,
    pub commit: String,
    pub obs_norm: RunningNorm,
    pub eval: Option<EvalSummary>,
    /// The `total_steps` of each earlier run that this one extended (`--extend`), oldest
    /// first; empty for a run trained in one go.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub extended_from: Vec<u64>,
    /// The SHA-256 of `expert.safetensors` as written beside this record, so that weights
    /// damaged or copied from another expert are refused (absent in older experts).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights_sha256: Option<String>,
}

/// A trained expert: acts deterministically (the Gaussian's mean) on expert observations.
pub struct Expert {
    pub model: GaussianActorCritic,
    pub meta: ExpertMeta,
}

impl Expert {
    /// Loads `expert.json` and `expert.safetensors` from `dir`, checking that they belong
    /// to `kind` and fit its observation and action sizes.
    pub fn load(dir: &Path, kind: EnvKind) -> Result<Expert> {
        let json = dir.join("expert.json");
        // Anything there that is not a file (a folder, a pipe) is named as such by `load_json_strict`.
        if !json.exists() {
            return Err(AgentError::Checkpoint {
                path: json.display().to_string(),
                detail: format!("no expert here; train one with `deconfound expert train --env {kind}`"),
            });
        }
        let meta: ExpertMeta = load_json_strict(&json)?;
        let weights = dir.join("expert.safetensors");
        let expert = Expert::from_parts(meta, &json, &weights, &load_tensors(&weights)?, kind)?;
        // After the values' own checks, which name what is wrong more closely (a NaN).
        check_recorded_sha256(&weights, expert.meta.weights_sha256.as_deref(), &json, "expert")?;
        Ok(expert)
    }

    /// An expert from its metadata and weights (`json` and `weights` name where they came
    /// from, in errors).
    fn from_parts(
        meta: ExpertMeta,
        json: &Path,
        weights: &Path,
        tensors: &HashMap<String, Tensor>,
        kind: EnvKind,
    ) -> Result<Expert> {
        let spec = kind.spec(&EnvOptions::default())?;
        let bad = |detail: String| AgentError::Checkpoint {
            path: json.display().to_string(),
            detail,
        };
        if meta.format != FORMAT {
            return Err(bad(format!(
                "is expert format {}, and this deconfound reads format {FORMAT}; train it again with this version",
                meta.format
            )));
        }
        if meta.env != kind.name() {
            return Err(bad(format!("this expert is for `{}`, not `{kind}`", meta.env)));
        }
        if meta.expert_obs_dim != spec.expert_obs_dim || meta.action_dim != spec.action_dim {
            return Err(bad(format!(
                "expert takes {} observations and {} actions; {kind} has {} and {}",
                meta.expert_obs_dim, meta.action_dim, spec.expert_obs_dim, spec.action_dim
            )));
        }
        if meta.obs_norm.dim() != spec.expert_obs_dim {
            return Err(bad("observation normaliser has the wrong size".into()));
        }
        meta.obs_norm.check().map_err(bad)?;
        let mut model = GaussianActorCritic::new(
            meta.expert_obs_dim,
            meta.action_dim,
            &meta.config.hidden,
            meta.config.init_log_std,
            0,
        )?;
        restore_vars(weights, &model.params.vars(), tensors)?;
        model.obs_norm = meta.obs_norm.clone();
        model.obs_norm.frozen = true;
        Ok(Expert { model, meta })
    }

    /// The expert shipped with the project (built into the binary).
    pub fn shipped(kind: EnvKind) -> Result<Expert> {
        let origin = Path::new("<built in>").join(kind.name());
        let (json, bytes) =
            embedded(kind).ok_or_else(|| AgentError::Config(format!("{kind} has no trained expert")))?;
        let json_path = origin.join("expert.json");
        let meta: ExpertMeta =
            agents::records::checkpoint::from_json_strict(json).map_err(|e| AgentError::Checkpoint {
                path: json_path.display().to_string(),
                detail: format!("corrupt metadata: {e}"),
            })?;
        let weights = origin.join("expert.safetensors");
        let tensors =
            candle_core::safetensors::load_buffer(bytes, &Device::Cpu).map_err(|e| AgentError::Checkpoint {
                path: weights.display().to_string(),
                detail: format!("corrupt weights: {e}"),
            })?;
        Expert::from_parts(meta, &json_path, &weights, &tensors, kind)
    }

    /// Deterministic actions for a batch of observations.
    pub fn act(&self, obs: &[Observation]) -> Result<Vec<OwnedAction>> {
        let rows: Vec<&[f64]> = obs.iter().map(|o| o.expert.as_slice()).collect();
        Ok(self
            .model
            .mean_actions(&rows)?
            .into_iter()
            .map(|a| OwnedAction::Continuous(a.into_iter().map(f64::from).collect()))
            .collect())
    }

    /// Scores the expert on the fixed evaluation seeds.
    /// The expert on `episodes` evaluation seeds, a chunk at a time (it acts on each
    /// observation alone, so the batches change nothing but the memory used).
    pub fn evaluate(&self, kind: EnvKind, options: &EnvOptions, episodes: usize) -> Result<Vec<EpisodeResult>> {
        let mut results = Vec::with_capacity(episodes);
        for chunk in eval_seeds(episodes).chunks(agents::acting::eval::LOCKSTEP_CHUNK) {
            results.extend(run_lockstep(kind, options, chunk, |obs, _| self.act(obs))?);
        }
        Ok(results)
    }
}

/// The expert every learner imitates by default: the shipped PPO expert on the robots, the
/// known stochastic one on the bandit.
pub fn shipped_policy(kind: EnvKind) -> Result<Box<dyn agents::acting::policy::ExpertPolicy + Send>> {
    Ok(match kind {
        EnvKind::Bandit => Box::new(agents::bandit::truth::BanditExpert(envs::BanditParams::default())),
        _ => Box::new(Expert::shipped(kind)?),
    })
}

impl agents::acting::policy::ExpertPolicy for Expert {
    /// The expert acts deterministically: demonstrations are its mean actions.
    fn act(&self, obs: &[Observation], _rng: &mut rand_chacha::ChaCha8Rng) -> Result<Vec<OwnedAction>> {
        Expert::act(self, obs)
    }
}

/// What `train` writes and reads in its checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct TrainState {
    format: u32,
    env: String,
    config: PpoConfig,
    seed: u64,
    iteration: u64,
    env_steps: u64,
    wall_s: f64,
    obs_norm: RunningNorm,
    return_norm: RunningNorm,
    curve: Vec<IterationStats>,
    #[serde(default)]
    extended_from: Vec<u64>,
    /// The environment's options (the horizon); absent in checkpoints of the defaults.
    #[serde(default)]
    env_options: EnvOptions,
}

/// Options of one training run.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    pub config: PpoConfig,
    pub seed: u64,
    pub out: PathBuf,
    pub env_options: EnvOptions,
    /// Checkpoint every this many iterations (and at the end).
    pub checkpoint_every: u64,
    /// Evaluation episodes at the end.
    pub eval_episodes: usize,
    /// Stop after this many iterations of this call (for tests of resuming).
    pub max_iterations: Option<u64>,
    /// Continue a checkpoint whose config differs only in `total_steps`, up to the new
    /// budget, which must exceed the steps already trained. The learning rate then follows the new schedule, `lr · (1 − steps / total_steps)`, so a
    /// finished run whose rate had decayed to zero restarts at the rate the new schedule
    /// gives its step count.
    pub extend: bool,
    pub commit: String,
}

const CHECKPOINT: &str = "checkpoint.safetensors";
const STATE_KEY: &str = "train_state_json";

fn save_checkpoint(out: &Path, trainer: &PpoTrainer, state: &TrainState) -> Result<()> {
    let mut tensors = trainer.state_tensors()?;
    let json = serde_json::to_vec(state).map_err(|e| AgentError::Config(e.to_string()))?;
    let n = json.len();
    tensors.insert(STATE_KEY.into(), Tensor::from_vec(json, n, &Device::Cpu)?);
    // One file, one rename: weights, optimizer and bookkeeping can never disagree.
    save_sealed_tensors(&out.join(CHECKPOINT), &tensors)?;
    write_csv(&out.join("curve.csv"), &trainer.curve(&state.curve))
}

fn read_checkpoint(path: &Path) -> Result<(TrainState, HashMap<String, Tensor>)> {
    let tensors = load_sealed_tensors(path)?;
    let bad = |detail: &str| AgentError::Checkpoint {
        path: path.display().to_string(),
        detail: detail.into(),
    };
    let raw = tensors
        .get(STATE_KEY)
        .ok_or_else(|| bad("not a training checkpoint (no state)"))?;
    let bytes = raw.to_dtype(DType::U8)?.to_vec1::<u8>()?;
    let state: TrainState = serde_json::from_slice(&bytes).map_err(|_| bad("corrupt training state"))?;
    Ok((state, tensors))
}

/// Trains (or resumes training of) an expert and writes `expert.safetensors`,
/// `expert.json` and `curve.csv` into `opts.out`. `on_iteration` sees every iteration.
pub fn train(
    kind: EnvKind,
    opts: &TrainOptions,
    mut on_iteration: impl FnMut(&IterationStats, &PpoTrainer),
) -> Result<ExpertMeta> {
    let mut trainer = PpoTrainer::new(kind, &opts.env_options, opts.config.clone(), opts.seed)?;
    let ckpt = opts.out.join(CHECKPOINT);
    let mut curve = Vec::new();
    let mut wall_before = 0.0;
    let mut extended_from = Vec::new();
    if ckpt.exists() {
        let (state, tensors) = read_checkpoint(&ckpt)?;
        let refuse = |detail: String| AgentError::Checkpoint {
            path: ckpt.display().to_string(),
            detail,
        };
        let same_but_steps = PpoConfig {
            total_steps: opts.config.total_steps,
            ..state.config.clone()
        } == opts.config;
        if state.env != kind.name() || state.seed != opts.seed || !same_but_steps {
            return Err(refuse(
                "belongs to another run (env, seed or config differ); remove it or choose another --out".into(),
            ));
        }
        // As the env resolves them: `--horizon 1000` resumes a run left at the env's own 1000.
        if kind.resolve(&state.env_options) != kind.resolve(&opts.env_options) {
            let horizon = |o: &EnvOptions| o.horizon.map_or("the env's own".to_string(), |h| h.to_string());
            return Err(refuse(format!(
                "was trained with horizon {}, not {}; resume it with the same --horizon, or choose another --out",
                horizon(&state.env_options),
                horizon(&opts.env_options)
            )));
        }
        extended_from = state.extended_from;
        if state.config.total_steps != opts.config.total_steps {
            if !opts.extend {
                return Err(refuse(format!(
                    "was trained for {} steps, not {}; pass --extend to continue it to {}, or choose another --out",
                    state.config.total_steps, opts.config.total_steps, opts.config.total_steps
                )));
            }
            if opts.config.total_steps <= state.env_steps {
                return Err(refuse(format!(
                    "is already at {} steps; --extend needs --steps above that",
                    state.env_steps
                )));
            }
            extended_from.push(state.config.total_steps);
        }
        trainer.load_state_tensors(&ckpt, &tensors)?;
        trainer.model.obs_norm = state.obs_norm;
        trainer.return_norm = state.return_norm;
        trainer.iteration = state.iteration;
        trainer.env_steps = state.env_steps;
        wall_before = state.wall_s;
        curve = state.curve;
    }
    let start = Instant::now();
    let state_of = |trainer: &PpoTrainer, curve: &Vec<IterationStats>, wall: f64| TrainState {
        format: FORMAT,
        env: kind.name().to_string(),
        config: opts.config.clone(),
        seed: opts.seed,
        iteration: trainer.iteration,
        env_steps: trainer.env_steps,
        wall_s: wall,
        obs_norm: trainer.model.obs_norm.clone(),
        return_norm: trainer.return_norm.clone(),
        curve: curve.clone(),
        extended_from: extended_from.clone(),
        env_options: opts.env_options.clone(),
    };
    let mut this_call = 0u64;
    while !trainer.done() {
        if opts.max_iterations.is_some_and(|m| this_call >= m) {
            let wall = wall_before + start.elapsed().as_secs_f64();
            save_checkpoint(&opts.out, &trainer, &state_of(&trainer, &curve, wall))?;
            return Err(AgentError::Config(format!(
                "stopped after {this_call} iterations as asked; rerun to resume"
            )));
        }
        let stats = trainer.iterate()?;
        on_iteration(&stats, &trainer);
        curve.push(stats);
        this_call += 1;
        if trainer.iteration % opts.checkpoint_every.max(1) == 0 {
            let wall = wall_before + start.elapsed().as_secs_f64();
            save_checkpoint(&opts.out, &trainer, &state_of(&trainer, &curve, wall))?;
        }
    }
    let wall_s = wall_before + start.elapsed().as_secs_f64();
    save_checkpoint(&opts.out, &trainer, &state_of(&trainer, &curve, wall_s))?;

    let mut model_norm = trainer.model.obs_norm.clone();
    model_norm.frozen = true;
    let mut meta = ExpertMeta {
        format: FORMAT,
        env: kind.name().to_string(),
        expert_obs_dim: trainer.model.obs_dim,
        action_dim: trainer.model.act_dim,
        config: opts.config.clone(),
        seed: opts.seed,
        env_steps: trainer.env_steps,
        iterations: trainer.iteration,
        wall_s,
        commit: opts.commit.clone(),
        obs_norm: model_norm,
        eval: None,
        extended_from,
        weights_sha256: None,
    };
    let weights: HashMap<String, Tensor> = trainer
        .model
        .params
        .vars()
        .into_iter()
        .map(|(k, v)| (k, v.as_tensor().clone()))
        .collect();
    let weights_path = opts.out.join("expert.safetensors");
    save_tensors(&weights_path, &weights)?;
    meta.weights_sha256 = Some(sha256_hex(&weights_path)?);
    save_json(&opts.out.join("expert.json"), &meta)?;
    if opts.eval_episodes > 0 {
        let expert = Expert::load(&opts.out, kind)?;
        let episodes = expert.evaluate(kind, &opts.env_options, opts.eval_episodes)?;
        meta.eval = Some(EvalSummary::from_episodes(kind, &episodes)?);
        save_json(&opts.out.join("expert.json"), &meta)?;
    }
    write_csv(&opts.out.join("curve.csv"), &trainer.curve(&curve))?;
    Ok(meta)
}
