use super::support::print_json;
use super::COMMIT;
use anyhow::bail;
use clap::Args;
use envs::perf::{measure_env, EnvThroughput};
use envs::EnvKind;
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Duration;

#[derive(Args, Debug)]
pub struct PerfArgs {
    /// Measurement time per environment and part, in seconds (the PPO loop runs three
    /// rounds of the iterations that the first fits in it).
    #[arg(long, default_value_t = 6.0, allow_negative_numbers = true)]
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
    /// Skip the environment step measurement.
    #[arg(long)]
    skip_env: bool,
    /// Measure only what streaming the learning curves costs (`--rerun save:`): the PPO
    /// loop of each env trained alternately without and with streaming to a temporary
    /// file, the same iterations each time.
    #[arg(long)]
    rerun_overhead: bool,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// The whole PPO training loop (rollout and update) at the expert's real config.
#[derive(Serialize)]
struct PpoThroughput {
    /// The best round's rate: the least disturbed by other work on a shared machine, as
    /// the env rates are taken.
    train_env_steps_per_s: f64,
    /// The median round's rate.
    median_env_steps_per_s: f64,
    /// Every round's rate, in order.
    round_env_steps_per_s: Vec<f64>,
    /// Iterations and env steps of one round.
    iterations: u64,
    env_steps: u64,
    /// The best round's shares of its wall time in physics, policy inference and the update.
    physics_share: f64,
    inference_share: f64,
    update_share: f64,
    /// The best round's rate over the all-cores env step rate of the same run (when
    /// measured; both are best rounds).
    #[serde(skip_serializing_if = "Option::is_none")]
    fraction_of_all_cores_env_rate: Option<f64>,
}

/// Rounds of the PPO measurement: each trains the same iterations from seed 0, so rounds
/// differ only by what else the machine did meanwhile.
const PPO_ROUNDS: usize = 3;

/// [`PPO_ROUNDS`] rounds; the first trains for `budget` and sets the others' iterations.
fn measure_ppo(kind: EnvKind, budget: Duration) -> anyhow::Result<PpoThroughput> {
    let first = ppo_run(kind, None, budget, None)?;
    let (iterations, env_steps) = (first.iterations, first.env_steps);
    let mut rounds = vec![first];
    for _ in 1..PPO_ROUNDS {
        rounds.push(ppo_run(kind, Some(iterations), budget, None)?);
    }
    let rates: Vec<f64> = rounds.iter().map(|r| r.env_steps_per_s).collect();
    rounds.sort_by(|a, b| a.env_steps_per_s.total_cmp(&b.env_steps_per_s));
    let (best, median) = (&rounds[rounds.len() - 1], &rounds[rounds.len() / 2]);
    Ok(PpoThroughput {
        train_env_steps_per_s: best.env_steps_per_s,
        median_env_steps_per_s: median.env_steps_per_s,
        round_env_steps_per_s: rates,
        iterations,
        env_steps,
        physics_share: best.shares[0],
        inference_share: best.shares[1],
        update_share: best.shares[2],
        fraction_of_all_cores_env_rate: None,
    })
}

/// Rounds of the streaming measurement, each one run without and one with streaming.
const STREAMING_ROUNDS: usize = 3;

/// The PPO loop's rate without and with its curve streaming to an `.rrd` file.
#[derive(Serialize)]
struct StreamingCost {
    /// Means over the rounds.
    plain_env_steps_per_s: f64,
    streamed_env_steps_per_s: f64,
    /// The median over the rounds of 1 − streamed / plain (a pair of runs shares the
    /// machine's load, which drifts between rounds).
    overhead: f64,
    overhead_per_round: Vec<f64>,
    rounds: usize,
    iterations_per_run: u64,
    /// Seconds the log's thread spends per point, flushes included: points of the
    /// expert's shape queued as fast as they go, until the log's last flush.
    logging_s_per_point: f64,
    /// Points the PPO loop hands out per second (one per iteration).
    points_per_s: f64,
    /// logging_s_per_point × points_per_s: the share of one core streaming takes, a bound
    /// that the machine's drifting load does not blur.
    core_share: f64,
}

/// Points of the logging measurement.
const LOGGED_POINTS: usize = 2000;

fn logging_cost(kind: EnvKind, file: &std::path::Path) -> anyhow::Result<f64> {
    use recording::live::{LiveLog, Sink};
    let start = std::time::Instant::now();
    let live = LiveLog::start(Sink::Save(file.to_path_buf()), kind, "perf", Vec::new())?;
    for i in 0..LOGGED_POINTS {
        let stats = agents::algorithms::ppo::IterationStats {
            iteration: i as u64,
            env_steps: 16_000 * i as u64,
            mean_return: i as f64,
            ..Default::default()
        };
        live.point("expert/seed0", &stats.point(0));
    }
    drop(live);
    Ok(start.elapsed().as_secs_f64() / LOGGED_POINTS as f64)
}

/// One training run of the PPO loop.
struct PpoRun {
    env_steps_per_s: f64,
    iterations: u64,
    env_steps: u64,
    /// Shares of the wall time in physics, policy inference and the update.
    shares: [f64; 3],
}

/// Trains `kind`'s expert from seed 0 for `iterations` (or, without, for `budget`),
/// streaming every iteration's point to `file` when given. The live log's last flush is
/// inside the time.
fn ppo_run(
    kind: EnvKind,
    iterations: Option<u64>,
    budget: Duration,
    file: Option<&std::path::Path>,
) -> anyhow::Result<PpoRun> {
    use recording::live::{LiveLog, Sink};
    let config = experts::ppo_config(kind)?;
    let mut trainer = agents::algorithms::ppo::PpoTrainer::new(kind, &envs::EnvOptions::default(), config, 0)?;
    let start = std::time::Instant::now();
    let live = match file {
        Some(f) => LiveLog::start(Sink::Save(f.to_path_buf()), kind, "perf", Vec::new())?,
        None => LiveLog::off(),
    };
    let more = |t: &agents::algorithms::ppo::PpoTrainer| match iterations {
        Some(n) => t.iteration < n,
        None => t.iteration == 0 || start.elapsed() < budget,
    };
    let (mut physics, mut inference, mut update) = (0.0, 0.0, 0.0);
    while more(&trainer) {
        let s = trainer.iterate()?;
        physics += s.physics_s;
        inference += s.inference_s;
        update += s.update_s;
        live.point("expert/seed0", &s.point(0));
    }
    drop(live);
    let wall = start.elapsed().as_secs_f64();
    Ok(PpoRun {
        env_steps_per_s: trainer.env_steps as f64 / wall,
        iterations: trainer.iteration,
        env_steps: trainer.env_steps,
        shares: [physics / wall, inference / wall, update / wall],
    })
}

/// Alternates plain and streamed runs of the same iterations.
fn measure_streaming(kind: EnvKind, budget: Duration) -> anyhow::Result<StreamingCost> {
    let dir = std::env::temp_dir().join(format!("deconfound-perf-{}", std::process::id()));
    let file = dir.join("live.rrd");
    // A first plain run, not counted, warms up and sets the iterations of the others.
    let clock = std::time::Instant::now();
    let iterations = ppo_run(kind, None, budget, None)?.iterations;
    let points_per_s = iterations as f64 / clock.elapsed().as_secs_f64();
    let (mut plain, mut streamed) = (Vec::new(), Vec::new());
    for _ in 0..STREAMING_ROUNDS {
        plain.push(ppo_run(kind, Some(iterations), budget, None)?.env_steps_per_s);
        let _ = std::fs::remove_file(&file);
        streamed.push(ppo_run(kind, Some(iterations), budget, Some(&file))?.env_steps_per_s);
    }
    recording::read_back(&file)?;
    let _ = std::fs::remove_file(&file);
    let logging_s_per_point = logging_cost(kind, &file)?;
    recording::read_back(&file)?;
    let _ = std::fs::remove_dir_all(&dir);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let per_round: Vec<f64> = plain.iter().zip(&streamed).map(|(p, s)| 1.0 - s / p).collect();
    let mut sorted = per_round.clone();
    sorted.sort_by(f64::total_cmp);
    Ok(StreamingCost {
        plain_env_steps_per_s: mean(&plain),
        streamed_env_steps_per_s: mean(&streamed),
        overhead: sorted[sorted.len() / 2],
        overhead_per_round: per_round,
        logging_s_per_point,
        points_per_s,
        core_share: logging_s_per_point * points_per_s,
        rounds: STREAMING_ROUNDS,
        iterations_per_run: iterations,
    })
}

#[derive(Serialize)]
struct PerfOut {
    envs: BTreeMap<&'static str, EnvThroughput>,
    ppo: BTreeMap<&'static str, PpoThroughput>,
    imitator: BTreeMap<&'static str, agents::orchestration::throughput::ImitatorThroughput>,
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
    if args.rerun_overhead {
        return rerun_overhead(&kinds, budget, args.json);
    }
    let mut envs = BTreeMap::new();
    let mut ppo = BTreeMap::new();
    for kind in kinds {
        let env = if args.skip_env {
            None
        } else {
            eprintln!("measuring {kind} for {:.1} s ...", args.seconds);
            Some(measure_env(kind, budget)?)
        };
        if !args.skip_ppo {
            eprintln!(
                "measuring PPO training on {kind}: {PPO_ROUNDS} rounds of the iterations of {:.1} s (at least one) ...",
                args.seconds
            );
            let mut p = measure_ppo(kind, budget)?;
            p.fraction_of_all_cores_env_rate = env
                .as_ref()
                .map(|e| p.train_env_steps_per_s / e.env_steps_per_s_all_cores);
            ppo.insert(kind.name(), p);
        }
        if let Some(e) = env {
            envs.insert(kind.name(), e);
        }
    }
    let mut imitator = BTreeMap::new();
    if !args.skip_imitator {
        for preset in [agents::presets::Preset::Cpu, agents::presets::Preset::Paper] {
            eprintln!("measuring the recurrent imitator at the {preset} sizes (at least one gradient step) ...");
            imitator.insert(
                preset.name(),
                agents::orchestration::throughput::imitator_grad_steps(preset, budget)?,
            );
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
        "{:<18} {:>14} {:>14} {:>9} {:>10} {:>8} {:>22}",
        "PPO training", "best steps/s", "median", "physics", "inference", "update", "of all-cores env rate"
    );
    for (name, p) in &out.ppo {
        let fraction = p
            .fraction_of_all_cores_env_rate
            .map_or("-".to_string(), |f| format!("{:.0}%", 100.0 * f));
        println!(
            "{:<18} {:>14.0} {:>14.0} {:>8.0}% {:>9.0}% {:>7.0}% {:>22}",
            name,
            p.train_env_steps_per_s,
            p.median_env_steps_per_s,
            100.0 * p.physics_share,
            100.0 * p.inference_share,
            100.0 * p.update_share,
            fraction
        );
    }
    println!("{PPO_ROUNDS} rounds of the same iterations; the shares and the fraction are the best round's");
    Ok(())
}

/// `perf --rerun-overhead`: the PPO loop of each env without and with streaming.
fn rerun_overhead(kinds: &[EnvKind], budget: Duration, json: bool) -> anyhow::Result<()> {
    let mut costs = BTreeMap::new();
    for &kind in kinds {
        eprintln!(
            "measuring PPO training on {kind} without and with --rerun save:, {} runs of about {:.1} s ...",
            1 + 2 * STREAMING_ROUNDS,
            budget.as_secs_f64()
        );
        costs.insert(kind.name(), measure_streaming(kind, budget)?);
    }
    if json {
        #[derive(Serialize)]
        struct Out<'a> {
            rerun_overhead: &'a BTreeMap<&'static str, StreamingCost>,
            commit: &'static str,
            threads: usize,
        }
        return print_json(&Out {
            rerun_overhead: &costs,
            commit: COMMIT,
            threads: rayon::current_num_threads(),
        });
    }
    println!(
        "{:<18} {:>16} {:>18} {:>16} {:>11} {:>16}",
        "PPO training", "plain steps/s", "streamed steps/s", "median overhead", "iterations", "logging/point"
    );
    for (name, c) in &costs {
        println!(
            "{:<18} {:>16.0} {:>18.0} {:>15.2}% {:>11} {:>13.0} µs",
            name,
            c.plain_env_steps_per_s,
            c.streamed_env_steps_per_s,
            100.0 * c.overhead,
            c.iterations_per_run,
            1e6 * c.logging_s_per_point
        );
        println!(
            "{:<18} streaming takes {:.4}% of one core at {:.2} points/s",
            "",
            100.0 * c.core_share,
            c.points_per_s
        );
    }
    Ok(())
}
