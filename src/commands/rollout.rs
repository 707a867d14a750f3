use super::support::{command_line, expert_for, print_json};
use super::COMMIT;
use agents::acting::eval::run_lockstep;
use agents::acting::policy::ExpertPolicy;
use agents::bandit::truth::BanditExpert;
use anyhow::{bail, Context};
use clap::Args;
use envs::{run_episode, Bandit, BanditParams, EnvError, EnvKind, EnvOptions, EpisodeResult};
use experts::Expert;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

#[derive(Args, Debug)]
pub struct RolloutArgs {
    /// Environment (see `deconfound envs`).
    #[arg(long)]
    env: EnvKind,
    /// `random` (uniform in the action box), `expert` (the shipped expert; for the bandit
    /// its known stochastic expert), or the folder of a trained expert or imitator.
    #[arg(long, default_value = "random")]
    policy: String,
    /// Number of episodes; episode i uses seed S + i.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=MAX_EPISODES))]
    episodes: u64,
    /// First episode seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Episode length (defaults to the environment's horizon; for an imitator, the horizon
    /// it was trained on).
    #[arg(long)]
    horizon: Option<usize>,
    /// Also write the episodes as a rerun recording (3D scenes, speeds, beliefs).
    #[arg(long)]
    record: Option<std::path::PathBuf>,
    #[command(flatten)]
    env_args: super::options::EnvArgs,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct RolloutOut {
    env: String,
    policy: String,
    episodes: Vec<EpisodeResult>,
    mean_return: f64,
    mean_metric: f64,
    metric_name: String,
    seed: u64,
    horizon: usize,
    /// A deconfounded imitator on MuJoCo: the same episodes with each episode's policy
    /// reading another episode's belief, and a linear probe of θ from the final belief.
    #[serde(skip_serializing_if = "Option::is_none")]
    belief_check: Option<agents::algorithms::deconfounded::BeliefCheck>,
    env_options: EnvOptions,
    commit: &'static str,
    wall_s: f64,
}

/// The most episodes one rollout runs (their results are kept; the episodes themselves
/// are run `agents::acting::eval::LOCKSTEP_CHUNK` at a time).
const MAX_EPISODES: u64 = 1_000_000;

/// Seed of the random policy's own stream, distinct from the environment's stream.
fn policy_seed(episode_seed: u64) -> u64 {
    episode_seed ^ 0x9E37_79B9_7F4A_7C15
}

/// Each episode in parallel with its own seeded random policy.
fn random_episodes(kind: EnvKind, options: &EnvOptions, seeds: &[u64]) -> anyhow::Result<Vec<EpisodeResult>> {
    seeds
        .par_iter()
        .map(|&seed| {
            let mut env = kind.make(options)?;
            let space = env.spec().action_space.clone();
            let mut rng = ChaCha8Rng::seed_from_u64(policy_seed(seed));
            Ok(run_episode(env.as_mut(), seed, |_| Ok(space.sample_owned(&mut rng)))?)
        })
        .collect()
}

/// The bandit's expert is known: it pulls θ with probability 0.6, the others with 0.1.
fn bandit_expert_episodes(options: &EnvOptions, seeds: &[u64]) -> anyhow::Result<Vec<EpisodeResult>> {
    let params = BanditParams {
        horizon: options.horizon.unwrap_or(BanditParams::default().horizon),
        ..Default::default()
    };
    let expert = BanditExpert(params.clone());
    seeds
        .par_iter()
        .map(|&seed| {
            let mut env = Bandit::new(params.clone())?;
            let mut rng = ChaCha8Rng::seed_from_u64(policy_seed(seed));
            Ok(run_episode(&mut env, seed, |obs| {
                let mut action = expert
                    .act(std::slice::from_ref(obs), &mut rng)
                    .map_err(|e| EnvError::Policy(e.to_string()))?;
                Ok(action.remove(0))
            })?)
        })
        .collect()
}

/// Replays the same policy on the same seeds into a rerun recording, one episode at a time.
fn record(
    path: &Path,
    args: &RolloutArgs,
    options: &EnvOptions,
    seeds: &[u64],
    imitator: Option<&agents::orchestration::learners::Imitator>,
) -> anyhow::Result<()> {
    let kind = args.env;
    let rec = recording::Recording::create(path, kind, "", &format!("deconfound rollout {kind} {}", args.policy))?;
    rec.properties(&[
        ("env", kind.to_string()),
        ("policy", args.policy.clone()),
        ("commit", COMMIT.to_string()),
        ("command", command_line()),
    ])?;
    let expert: Option<Box<dyn agents::acting::policy::ExpertPolicy>> = match (imitator, args.policy.as_str()) {
        (Some(_), _) | (None, "random") => None,
        (None, "expert") => Some(expert_for(kind, None)?),
        (None, dir) => Some(Box::new(Expert::load(Path::new(dir), kind)?)),
    };
    // The policy's name (`expert`, `random`, or the folder it was loaded from), as one
    // entity path part: each episode is recorded under its own `eval/episode<k>`.
    let name = Path::new(&args.policy)
        .file_name()
        .map_or_else(|| args.policy.clone(), |n| n.to_string_lossy().into_owned());
    let run: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect();
    let run = if run.trim_matches('.').is_empty() {
        "policy".to_string()
    } else {
        run
    };
    for &seed in seeds {
        let mut rng = ChaCha8Rng::seed_from_u64(policy_seed(seed));
        if let Some(imitator) = imitator {
            rec.policy_episodes(&run, kind, options, &[seed], imitator.actor(1)?.as_mut())?;
        } else if let Some(expert) = &expert {
            rec.episodes(&run, kind, options, &[seed], |obs, _| {
                Ok((expert.act(obs, &mut rng)?, None))
            })?;
        } else {
            rec.episodes(&run, kind, options, &[seed], |obs, envs| {
                let space = &envs.envs()[0].spec().action_space;
                Ok((obs.iter().map(|_| space.sample_owned(&mut rng)).collect(), None))
            })?;
        }
    }
    rec.finish()?;
    Ok(())
}

pub fn run(args: RolloutArgs) -> anyhow::Result<()> {
    if args.seed.checked_add(args.episodes - 1).is_none() {
        anyhow::bail!(
            "--seed {} with --episodes {} runs past the last seed, {}; choose a smaller --seed",
            args.seed,
            args.episodes,
            u64::MAX
        );
    }
    if Path::new(&args.policy).join("plan.json").is_file() {
        anyhow::bail!(
            "--policy {0} is a bench's folder; name one of its imitators, {0}/cells/<learner>-seed<S>",
            args.policy
        );
    }
    // Held until the recording is written: no other run writes the file meanwhile.
    let _recording_lock = match &args.record {
        Some(path) => {
            super::support::refuse_in_a_bench(path, "--record")?;
            let replaces = recording::check_target(path)?;
            let lock = agents::records::lock::FileLock::exclusive(path)?;
            if replaces {
                eprintln!("{} holds a recording; the new one replaces it", path.display());
            }
            Some(lock)
        }
        None => None,
    };
    let imitator_dir = Path::new(&args.policy);
    let imitator = if imitator_dir.join("imitator.json").exists() {
        Some(agents::orchestration::learners::load(imitator_dir, Some(args.env))?)
    } else if imitator_dir.join("imitator.safetensors").exists() {
        anyhow::bail!(
            "{} holds imitator.safetensors without imitator.json: a run still training, or one that was killed or could not finish; train it again with --overwrite",
            imitator_dir.display()
        );
    } else {
        None
    };
    // An imitator acts in the environment it was trained in, unless told otherwise.
    let trained_in = imitator.as_ref().map(|(_, meta)| meta.env()).unwrap_or_default();
    let given = args.env_args.options(args.env)?;
    let options = EnvOptions {
        horizon: args.horizon.or(trained_in.horizon),
        indicator_noise: given.indicator_noise.or(trained_in.indicator_noise),
        indicator: given.indicator.or(trained_in.indicator),
        ..Default::default()
    };
    let spec = args.env.spec(&options).context("cannot build the environment")?;
    let seeds: Vec<u64> = (0..args.episodes).map(|i| args.seed + i).collect();
    let start = Instant::now();
    let episodes = match (args.policy.as_str(), args.env) {
        _ if imitator.is_some() => {
            let (imitator, _) = imitator.as_ref().context("imitator")?;
            let mut results = Vec::with_capacity(seeds.len());
            for chunk in seeds.chunks(agents::acting::eval::LOCKSTEP_CHUNK) {
                let r = agents::acting::policy::evaluate(
                    imitator.actor(chunk.len())?.as_mut(),
                    args.env,
                    &options,
                    chunk,
                    policy_seed(chunk[0]),
                )?;
                results.extend(r.results);
            }
            results
        }
        ("random", _) => random_episodes(args.env, &options, &seeds)?,
        ("expert", EnvKind::Bandit) => bandit_expert_episodes(&options, &seeds)?,
        (policy, kind) => {
            let expert = if policy == "expert" {
                Expert::shipped(kind)?
            } else {
                let dir = Path::new(policy);
                if !dir.is_dir() {
                    bail!("--policy {policy}: not `random`, `expert` or a folder holding a trained policy");
                }
                Expert::load(dir, kind)?
            };
            // The expert acts on each observation alone: chunks change nothing.
            let mut results = Vec::with_capacity(seeds.len());
            for chunk in seeds.chunks(agents::acting::eval::LOCKSTEP_CHUNK) {
                results.extend(run_lockstep(kind, &options, chunk, |obs, _| expert.act(obs))?);
            }
            results
        }
    };
    if let Some(path) = &args.record {
        record(path, &args, &options, &seeds, imitator.as_ref().map(|(i, _)| i))?;
        eprintln!("wrote the recording {}", path.display());
    }
    let n = episodes.len() as f64;
    let belief_check = match imitator.as_ref().and_then(|(i, _)| i.deconfounded()) {
        Some(d) if args.env.is_mujoco() && seeds.len() > 1 => Some(d.belief_check(args.env, &options, &seeds, &[])?),
        _ => None,
    };
    let out = RolloutOut {
        env: spec.name.to_string(),
        policy: args.policy,
        mean_return: episodes.iter().map(|e| e.ret).sum::<f64>() / n,
        mean_metric: episodes.iter().map(|e| e.metric).sum::<f64>() / n,
        episodes,
        metric_name: spec.metric_name.to_string(),
        seed: args.seed,
        horizon: spec.horizon,
        belief_check,
        env_options: options.clone(),
        commit: COMMIT,
        wall_s: start.elapsed().as_secs_f64(),
    };
    if args.json {
        return print_json(&out);
    }
    println!(
        "{} with policy {} ({} episodes, horizon {})",
        out.env,
        out.policy,
        out.episodes.len(),
        out.horizon
    );
    println!("{:>8} {:>12} {:>7} {:>10}", "seed", "return", "length", "metric");
    for e in &out.episodes {
        println!("{:>8} {:>12.3} {:>7} {:>10.4}", e.seed, e.ret, e.length, e.metric);
    }
    println!(
        "mean return {:.3}; {} (mean over episodes) {:.4}",
        out.mean_return, out.metric_name, out.mean_metric
    );
    Ok(())
}
