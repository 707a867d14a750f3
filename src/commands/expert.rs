use super::support::{print_json, progress_bar, take_output_folder};
use super::COMMIT;
use anyhow::{bail, Context};
use clap::{Args, Subcommand};
use envs::{EnvKind, EnvOptions};
use experts::{default_train_dir, EvalSummary, Expert, TrainOptions};
use serde::Serialize;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct ExpertArgs {
    #[command(subcommand)]
    command: ExpertCommand,
}

#[derive(Subcommand, Debug)]
enum ExpertCommand {
    /// Train a PPO expert on the expert observation (θ included); resumes from the
    /// checkpoint in --out when one is there.
    Train(TrainArgs),
    /// Evaluate an expert on the fixed evaluation seeds.
    Eval(EvalArgs),
}

#[derive(Args, Debug)]
struct TrainArgs {
    /// Environment: halfcheetah-speed or ant-goal (the bandit's expert is known exactly).
    #[arg(long)]
    env: EnvKind,
    /// Total environment steps (default: the env's expert config).
    #[arg(long)]
    steps: Option<u64>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder (default: runs/experts/<env>; the shipped experts are built into the
    /// binary and never overwritten).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Checkpoint every N iterations.
    #[arg(long, default_value_t = 5)]
    checkpoint_every: u64,
    /// Evaluation episodes at the end.
    #[arg(long, default_value_t = 50, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(0..=100_000))]
    eval_episodes: usize,
    /// Episode length (reduced horizons for tests; default: the env's).
    #[arg(long)]
    horizon: Option<usize>,
    /// Continue the (finished or interrupted) run in --out to the larger --steps; the
    /// learning rate follows the new schedule from the step reached.
    #[arg(long, requires = "steps")]
    extend: bool,
    /// Stop after N iterations of this call, leaving a checkpoint to resume from.
    #[arg(long, hide = true)]
    max_iterations: Option<u64>,
    #[command(flatten)]
    rerun: super::options::RerunArgs,
}

#[derive(Args, Debug)]
struct EvalArgs {
    /// Environment: halfcheetah-speed or ant-goal (the bandit's expert is known exactly).
    #[arg(long)]
    env: EnvKind,
    #[arg(long, default_value_t = 50, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=100_000))]
    episodes: usize,
    /// Folder of the expert (default: the shipped one).
    #[arg(long)]
    dir: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

pub fn run(args: ExpertArgs) -> anyhow::Result<()> {
    match args.command {
        ExpertCommand::Train(a) => train(a),
        ExpertCommand::Eval(a) => eval(a),
    }
}

fn train(a: TrainArgs) -> anyhow::Result<()> {
    let mut config = experts::ppo_config(a.env)?;
    if let Some(steps) = a.steps {
        // Beyond this a run could not end (the paper's longest is 10⁷).
        const MAX_STEPS: u64 = 100_000_000_000;
        if steps == 0 || steps > MAX_STEPS {
            bail!("--steps must be from 1 to {MAX_STEPS}");
        }
        config.total_steps = steps;
    }
    let env_options = EnvOptions {
        horizon: a.horizon,
        ..Default::default()
    };
    a.env.make(&env_options)?;
    let out = a.out.unwrap_or_else(|| default_train_dir(a.env));
    super::support::refuse_in_a_bench(&out, "--out")?;
    a.rerun.check_outside_benches()?;
    let _lock = take_output_folder(&out)?;
    // Never an imitator's folder: its curve.csv would be replaced.
    super::support::refuse_to_replace(
        &out,
        &["imitator.json", "imitator.safetensors"],
        "it is an imitator's folder, whose curve.csv an expert's would replace; choose another --out",
    )?;
    // A run resumes from its checkpoint; without one, the folder must not hold an expert
    // or a curve that the new run would replace.
    if out.join("checkpoint.safetensors").exists() {
        eprintln!(
            "{} holds a checkpoint: resuming its run (the checkpoint is checked against this command first)",
            out.display()
        );
    } else {
        super::support::refuse_to_replace(
            &out,
            &["expert.safetensors", "expert.json", "curve.csv"],
            "it holds an expert (or a curve) but no checkpoint to resume; choose another --out",
        )?;
    }
    let opts = TrainOptions {
        config: config.clone(),
        seed: a.seed,
        out: out.clone(),
        env_options,
        checkpoint_every: a.checkpoint_every,
        eval_episodes: a.eval_episodes,
        max_iterations: a.max_iterations,
        extend: a.extend,
        commit: COMMIT.to_string(),
    };
    // A resumed run streams a recording of its own, from the checkpoint's iteration on.
    let live = a
        .rerun
        .start(a.env, &format!("deconfound expert {} seed {}", a.env, a.seed), None)?;
    let (run, label, color) = super::bench::run_style("expert", a.seed);
    live.begin(&run, &label, color);
    let bar = progress_bar(
        config.total_steps,
        "{elapsed_precise} [{bar:30}] {pos}/{len} steps {per_sec} {msg}",
    );
    let meta = experts::train(a.env, &opts, |s, _| {
        // Live rows leave the gradient steps at 0; the final curve.csv has them.
        live.point(&run, &s.point(0));
        bar.set_position(s.env_steps);
        bar.set_message(format!("return {:.1} metric {:.3}", s.mean_return, s.mean_metric));
        if s.iteration % 10 == 0 {
            bar.suspend(|| {
                eprintln!(
                    "iter {:>4} steps {:>9} return {:>9.2} metric {:>7.3} kl {:.4} clip {:.3} ent {:.2} | physics {:.2}s inference {:.2}s update {:.2}s",
                    s.iteration, s.env_steps, s.mean_return, s.mean_metric, s.approx_kl, s.clip_fraction, s.entropy,
                    s.physics_s, s.inference_s, s.update_s
                )
            });
        }
    })
    .with_context(|| format!("training the {} expert", a.env))?;
    bar.finish_and_clear();
    eprintln!(
        "wrote {}/expert.safetensors, expert.json and curve.csv ({:.0} s)",
        out.display(),
        meta.wall_s
    );
    if let Some(e) = &meta.eval {
        eprintln!(
            "eval on {} episodes: return {:.2} ± {:.2}, {} {:.3}",
            e.episodes, e.mean_return, e.sem_return, e.metric_name, e.mean_metric
        );
    }
    Ok(())
}

#[derive(Serialize)]
struct EvalOut {
    env: String,
    episodes: usize,
    mean_return: f64,
    sem_return: f64,
    metric_name: String,
    mean_metric: f64,
    sem_metric: f64,
    expert_dir: String,
    commit: &'static str,
}

fn eval(a: EvalArgs) -> anyhow::Result<()> {
    let (expert, origin) = match &a.dir {
        Some(dir) => (Expert::load(dir, a.env)?, dir.display().to_string()),
        None => (Expert::shipped(a.env)?, "shipped".to_string()),
    };
    let episodes = expert.evaluate(a.env, &EnvOptions::default(), a.episodes)?;
    let s = EvalSummary::from_episodes(a.env, &episodes)?;
    let out = EvalOut {
        env: a.env.name().to_string(),
        episodes: s.episodes,
        mean_return: s.mean_return,
        sem_return: s.sem_return,
        metric_name: s.metric_name,
        mean_metric: s.mean_metric,
        sem_metric: s.sem_metric,
        expert_dir: origin,
        commit: COMMIT,
    };
    if a.json {
        return print_json(&out);
    }
    println!(
        "{} expert ({}): {} episodes, return {:.2} ± {:.2}, {} {:.3} ± {:.3}",
        out.env,
        out.expert_dir,
        out.episodes,
        out.mean_return,
        out.sem_return,
        out.metric_name,
        out.mean_metric,
        out.sem_metric
    );
    Ok(())
}
