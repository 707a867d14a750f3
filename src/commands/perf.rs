use super::{print_json, COMMIT};
use anyhow::bail;
use clap::Args;
use envs::perf::{measure_env, EnvThroughput};
use envs::EnvKind;
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Duration;

#[derive(Args, Debug)]
pub struct PerfArgs {
    /// Measurement time per environment, in seconds.
    #[arg(long, default_value_t = 6.0)]
    seconds: f64,
    /// Measure only this environment.
    #[arg(long)]
    env: Option<EnvKind>,
    /// Skip the PPO training measurement.
    #[arg(long)]
    skip_ppo: bool,
    /// Skip the recurrent imitator measurement.
    #[arg(long)]
    skip_imitator: bool,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// The whole PPO training loop (rollout and update) at the expert's real config.
#[derive(Serialize)]
struct PpoThroughput {
    train_env_steps_per_s: f64,
    iterations: u64,
    env_steps: u64,
    /// Share of the wall time in physics, policy inference and the update.
    physics_share: f64,
    inference_share: f64,
    update_share: f64,
}

fn measure_ppo(kind: EnvKind, budget: Duration) -> anyhow::Result<PpoThroughput> {
    let config = experts::ppo_config(kind)?;
    let mut trainer = agents::ppo::PpoTrainer::new(kind, &envs::EnvOptions::default(), config, 0)?;
    let start = std::time::Instant::now();
    let (mut physics, mut inference, mut update) = (0.0, 0.0, 0.0);
    while trainer.iteration == 0 || start.elapsed() < budget {
        let s = trainer.iterate()?;
        physics += s.physics_s;
        inference += s.inference_s;
        update += s.update_s;
    }
    let wall = start.elapsed().as_secs_f64();
    Ok(PpoThroughput {
        train_env_steps_per_s: trainer.env_steps as f64 / wall,
        iterations: trainer.iteration,
        env_steps: trainer.env_steps,
        physics_share: physics / wall,
        inference_share: inference / wall,
        update_share: update / wall,
    })
}

/// Gradient steps of the recurrent imitator (naive-BC loss, backpropagation through whole
/// episodes) at a preset's sizes, on halfcheetah-speed-shaped episodes.
#[derive(Serialize)]
struct ImitatorThroughput {
    grad_steps_per_s: f64,
    grad_steps: u64,
    batch_episodes: usize,
    episode_length: usize,
    gru: usize,
    embed: usize,
}

fn measure_imitator(preset: agents::presets::Preset, budget: Duration) -> anyhow::Result<ImitatorThroughput> {
    use agents::recurrent::{ActionHead, Episode, RecurrentPolicy};
    use rand::{Rng, SeedableRng};
    let b = agents::learners::budget(envs::EnvKind::HalfCheetahSpeed, preset);
    let (rc, bc) = (b.policy, b.bc);
    let (obs_dim, act_dim, horizon) = (18, 6, b.horizon.unwrap_or(1000));
    let policy = RecurrentPolicy::new(obs_dim, ActionHead::Gaussian(act_dim), rc.clone(), 0)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let episodes: Vec<Episode> = (0..bc.batch_episodes)
        .map(|_| Episode {
            obs: (0..horizon)
                .map(|_| (0..obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect())
                .collect(),
            actions: (0..horizon)
                .map(|_| envs::OwnedAction::Continuous((0..act_dim).map(|_| rng.random_range(-1.0..1.0)).collect()))
                .collect(),
            last_obs: vec![0.0; obs_dim],
            latent: vec![],
        })
        .collect();
    let batch: Vec<&Episode> = episodes.iter().collect();
    let mut opt = agents::optim::AdamW::new(policy.params.vars(), Default::default());
    let start = std::time::Instant::now();
    let mut steps = 0u64;
    while steps == 0 || start.elapsed() < budget {
        let loss = policy.bc_loss(&batch)?;
        opt.step(&loss.backward()?, Some(1.0))?;
        steps += 1;
    }
    Ok(ImitatorThroughput {
        grad_steps_per_s: steps as f64 / start.elapsed().as_secs_f64(),
        grad_steps: steps,
        batch_episodes: bc.batch_episodes,
        episode_length: horizon,
        gru: rc.gru,
        embed: rc.embed,
    })
}

#[derive(Serialize)]
struct PerfOut {
    envs: BTreeMap<&'static str, EnvThroughput>,
    ppo: BTreeMap<&'static str, PpoThroughput>,
    imitator: BTreeMap<&'static str, ImitatorThroughput>,
    commit: &'static str,
    threads: usize,
}

pub fn run(args: PerfArgs) -> anyhow::Result<()> {
    if !(args.seconds.is_finite() && args.seconds > 0.0 && args.seconds <= 3600.0) {
        bail!("--seconds must be a positive number of seconds (at most 3600)");
    }
    let budget = Duration::from_secs_f64(args.seconds);
    let kinds: Vec<EnvKind> = match args.env {
        Some(k) if !k.is_mujoco() => bail!("--env {k}: perf measures the MuJoCo environments only"),
        Some(k) => vec![k],
        None => EnvKind::ALL.into_iter().filter(|k| k.is_mujoco()).collect(),
    };
    let mut envs = BTreeMap::new();
    let mut ppo = BTreeMap::new();
    for kind in kinds {
        eprintln!("measuring {kind} for {:.1} s ...", args.seconds);
        envs.insert(kind.name(), measure_env(kind, budget)?);
        if !args.skip_ppo {
            eprintln!(
                "measuring PPO training on {kind} for {:.1} s (at least one iteration) ...",
                args.seconds
            );
            ppo.insert(kind.name(), measure_ppo(kind, budget)?);
        }
    }
    let mut imitator = BTreeMap::new();
    if !args.skip_imitator {
        for preset in [agents::presets::Preset::Cpu, agents::presets::Preset::Paper] {
            eprintln!("measuring the recurrent imitator at the {preset} sizes (at least one gradient step) ...");
            imitator.insert(preset.name(), measure_imitator(preset, budget)?);
        }
    }
    let out = PerfOut {
        envs,
        ppo,
        imitator,
        commit: COMMIT,
        threads: rayon::current_num_threads(),
    };
    if args.json {
        return print_json(&out);
    }
    println!(
        "{:<18} {:>14} {:>16} {:>10} {:>18}",
        "env", "env steps/s", "raw mj_step/s", "env/raw", "all cores steps/s"
    );
    for (name, t) in &out.envs {
        println!(
            "{:<18} {:>14.0} {:>16.0} {:>10.3} {:>18.0}",
            name, t.env_steps_per_s, t.raw_env_steps_per_s, t.env_over_raw, t.env_steps_per_s_all_cores
        );
    }
    println!(
        "raw = frame_skip bare mj_step calls per env step on the same model, same run; {} threads",
        out.threads
    );
    for (name, i) in &out.imitator {
        println!(
            "imitator ({name} sizes: GRU {}, embed {}): {:.3} gradient steps/s on {} episodes of {} steps",
            i.gru, i.embed, i.grad_steps_per_s, i.batch_episodes, i.episode_length
        );
    }
    if out.ppo.is_empty() {
        return Ok(());
    }
    println!();
    println!(
        "{:<18} {:>20} {:>9} {:>10} {:>8}",
        "PPO training", "env steps/s", "physics", "inference", "update"
    );
    for (name, p) in &out.ppo {
        println!(
            "{:<18} {:>20.0} {:>8.0}% {:>9.0}% {:>7.0}%",
            name,
            p.train_env_steps_per_s,
            100.0 * p.physics_share,
            100.0 * p.inference_share,
            100.0 * p.update_share
        );
    }
    Ok(())
}
