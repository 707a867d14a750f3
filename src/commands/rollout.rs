use super::{print_json, COMMIT};
use anyhow::{bail, Context};
use clap::Args;
use envs::{run_episode, EnvKind, EnvOptions, EpisodeResult};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;
use std::time::Instant;

#[derive(Args, Debug)]
pub struct RolloutArgs {
    /// Environment (see `deconfound envs`).
    #[arg(long)]
    env: EnvKind,
    /// `random` (uniform in the action box).
    #[arg(long, default_value = "random")]
    policy: String,
    /// Number of episodes; episode i uses seed S + i.
    #[arg(long, default_value_t = 10)]
    episodes: u64,
    /// First episode seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Episode length (defaults to the environment's horizon).
    #[arg(long)]
    horizon: Option<usize>,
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
    commit: &'static str,
    wall_s: f64,
}

/// Seed of the random policy's own stream, distinct from the environment's stream.
fn policy_seed(episode_seed: u64) -> u64 {
    episode_seed ^ 0x9E37_79B9_7F4A_7C15
}

pub fn run(args: RolloutArgs) -> anyhow::Result<()> {
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    if args.policy != "random" {
        bail!(
            "--policy {}: only `random` is available in this version (trained experts and imitators come with the \
             learner commands)",
            args.policy
        );
    }
    let options = EnvOptions {
        horizon: args.horizon,
        ..Default::default()
    };
    let spec = args
        .env
        .make(&options)
        .context("cannot build the environment")?
        .spec()
        .clone();
    let start = Instant::now();
    let episodes = (0..args.episodes)
        .into_par_iter()
        .map(|i| {
            let seed = args.seed.wrapping_add(i);
            let mut env = args.env.make(&options)?;
            let space = env.spec().action_space.clone();
            let mut rng = ChaCha8Rng::seed_from_u64(policy_seed(seed));
            Ok(run_episode(env.as_mut(), seed, |_| {
                Ok(space.sample_owned(&mut rng))
            })?)
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let n = episodes.len() as f64;
    let out = RolloutOut {
        env: spec.name.to_string(),
        policy: args.policy,
        mean_return: episodes.iter().map(|e| e.ret).sum::<f64>() / n,
        mean_metric: episodes.iter().map(|e| e.metric).sum::<f64>() / n,
        episodes,
        metric_name: spec.metric_name.to_string(),
        seed: args.seed,
        horizon: spec.horizon,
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
    println!(
        "{:>8} {:>12} {:>7} {:>10}",
        "seed", "return", "length", "metric"
    );
    for e in &out.episodes {
        println!(
            "{:>8} {:>12.3} {:>7} {:>10.4}",
            e.seed, e.ret, e.length, e.metric
        );
    }
    println!(
        "mean return {:.3}; {} (mean over episodes) {:.4}",
        out.mean_return, out.metric_name, out.mean_metric
    );
    Ok(())
}
