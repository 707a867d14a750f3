use super::support::{expert_for, print_json, take_output_folder};
use super::COMMIT;
use agents::acting::eval::mean_sem;
use agents::acting::policy::evaluate;
use agents::orchestration::learners::{self, Algo, ImitatorMeta};
use agents::presets::Preset;
use agents::records::curve::write_csv;
use anyhow::Context;
use clap::Args;
use envs::EnvKind;
use serde::Serialize;
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Environment: halfcheetah-speed, ant-goal or bandit (see `deconfound envs`).
    #[arg(long)]
    env: EnvKind,
    /// Learner: oracle-bc, naive-bc, markov-bc, dagger, deconfounded, deconfounded-offline,
    /// gail (and exact-belief on the robots, true-conditional and true-interventional on the
    /// bandit).
    #[arg(long)]
    algo: String,
    #[arg(long, default_value = "cpu")]
    preset: Preset,
    /// Training seed.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    seed: u64,
    /// Output folder (default: runs/<env>/<algo>-seed<S>).
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    env_args: super::options::EnvArgs,
    #[command(flatten)]
    learner: super::options::LearnerArgs,
    #[command(flatten)]
    rerun: super::options::RerunArgs,
    /// Replace the imitator already in --out (without it, an existing one is kept).
    #[arg(long)]
    overwrite: bool,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct TrainOut {
    env: String,
    algo: String,
    preset: String,
    seed: u64,
    out: String,
    wall_s: f64,
    eval_episodes: usize,
    mean_return: f64,
    sem_return: f64,
    metric_name: String,
    mean_metric: f64,
    /// The deconfounded imitators on MuJoCo: their scores with shuffled beliefs.
    #[serde(skip_serializing_if = "Option::is_none")]
    belief_check: Option<agents::algorithms::deconfounded::BeliefCheck>,
    /// The env steps and expert labels training took, counted outside the learner.
    #[serde(flatten)]
    interaction: learners::Interaction,
    env_options: envs::EnvOptions,
    commit: &'static str,
}

/// What `train` writes into its folder, and replaces only with `--overwrite` (weights
/// alone too: a killed run's, or someone's file).
const OUTPUTS: [&str; 4] = ["imitator.json", "curve.csv", "eval.json", "imitator.safetensors"];

pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    let algo = Algo::parse_for(&args.algo, args.env).map_err(anyhow::Error::msg)?;
    let out = args.out.clone().unwrap_or_else(|| {
        Path::new("runs")
            .join(args.env.name())
            .join(format!("{algo}-seed{}", args.seed))
    });
    let env_options = args.env_args.options(args.env)?;
    let b = args.learner.budget(args.env, args.preset, &env_options)?;
    // The environment the imitator trains and is evaluated in: the options with the budget's horizon.
    let env = b.env_options(&env_options);
    // Refused before the folder is taken, so that a refused run creates nothing.
    algo.check_options(args.env, &env_options)?;
    let expert = expert_for(args.env, args.learner.expert.as_deref())?;
    super::support::refuse_in_a_bench(&out, "--out")?;
    args.rerun.check_outside_benches()?;
    let _lock = take_output_folder(&out)?;
    // --overwrite replaces an imitator, never an expert's files (its curve.csv among them).
    super::support::refuse_to_replace(
        &out,
        &["expert.json", "expert.safetensors", "checkpoint.safetensors"],
        "it is an expert's folder, whose curve.csv an imitator's would replace (--overwrite replaces only an imitator); choose another --out",
    )?;
    if !args.overwrite {
        super::support::refuse_to_replace(
            &out,
            &OUTPUTS,
            "pass --overwrite to replace them, or choose another --out",
        )?;
    }
    // Refused now, not after training: an output name that a folder, a link or a device
    // holds, which no write ever replaces.
    for name in OUTPUTS {
        agents::records::checkpoint::check_replaceable(&out.join(name))?;
    }
    let live = args.rerun.start(
        args.env,
        &format!("deconfound train {} {algo} seed {}", args.env, args.seed),
        Some(args.preset.name()),
    )?;
    eprintln!(
        "training {algo} on {} ({} preset, seed {}) ...",
        args.env, args.preset, args.seed
    );
    let (run, label, color) = super::bench::run_style(algo.name(), args.seed);
    live.begin(&run, &label, color);
    let mut stream = |p: &agents::records::curve::CurvePoint| live.point(&run, p);
    let trained = learners::train(
        args.env,
        algo,
        &b,
        &env_options,
        args.seed,
        expert.as_ref(),
        &mut stream,
    )?;
    let meta = ImitatorMeta::new(
        args.env,
        algo,
        args.preset,
        args.seed,
        COMMIT,
        trained.wall_s,
        &b,
        &env_options,
    )?;
    learners::save(&out, &trained.imitator, &meta)?;
    write_csv(&out.join("curve.csv"), &trained.curve)?;
    let seeds = b.eval_seeds();
    let rollouts = evaluate(
        trained.imitator.actor(seeds.len())?.as_mut(),
        args.env,
        &env,
        &seeds,
        b.eval_set.seed(0),
    )
    .context("evaluating the trained imitator")?;
    let returns: Vec<f64> = rollouts.results.iter().map(|r| r.ret).collect();
    let (mean_return, sem_return) = mean_sem(&returns);
    let result = TrainOut {
        env: args.env.name().to_string(),
        algo: algo.name().to_string(),
        preset: args.preset.name().to_string(),
        seed: args.seed,
        out: out.display().to_string(),
        wall_s: trained.wall_s,
        eval_episodes: seeds.len(),
        mean_return,
        sem_return,
        metric_name: args.env.spec(&env)?.metric_name.to_string(),
        mean_metric: rollouts.results.iter().map(|r| r.metric).sum::<f64>() / seeds.len().max(1) as f64,
        belief_check: match trained.imitator.deconfounded() {
            Some(d) if args.env.is_mujoco() => Some(d.belief_check(args.env, &env, &seeds, &trained.demos)?),
            _ => None,
        },
        interaction: trained.interaction,
        env_options: env,
        commit: COMMIT,
    };
    agents::records::checkpoint::save_json(&out.join("eval.json"), &result)?;
    live.curve(
        &run,
        &[super::bench::scores(
            &trained.curve,
            result.mean_return,
            result.mean_metric,
        )],
    );
    drop(live);
    if args.json {
        return print_json(&result);
    }
    eprintln!(
        "trained in {:.1} s; wrote {}/imitator.safetensors, imitator.json, curve.csv, eval.json",
        result.wall_s, result.out
    );
    println!(
        "{} {} seed {}: return {:.2} ± {:.2} over {} evaluation episodes; {} {:.4}",
        result.env,
        result.algo,
        result.seed,
        result.mean_return,
        result.sem_return,
        result.eval_episodes,
        result.metric_name,
        result.mean_metric
    );
    Ok(())
}
