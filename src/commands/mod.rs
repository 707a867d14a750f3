//! The subcommands. Every one prints a single JSON object on stdout with `--json` and
//! keeps human text on stderr then.

mod bench;
mod envs_cmd;
mod expert;
mod perf;
mod plot;
mod review;
mod rollout;
mod train;

use clap::{Parser, Subcommand};
use serde::Serialize;
use std::process::ExitCode;

/// The commit this binary was built from (`-dirty` when built with uncommitted changes).
pub const COMMIT: &str = env!("DECONFOUND_COMMIT");

#[derive(Parser, Debug)]
#[command(
    name = "deconfound",
    version,
    about = "Benchmark harness for confounded imitation learning on MuJoCo"
)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// List the environments with their observation and action sizes.
    Envs(envs_cmd::EnvsArgs),
    /// Train one imitation learner and save it with its learning curve.
    Train(train::TrainArgs),
    /// Train and evaluate learners over several seeds and write summary.json / summary.md.
    Bench(bench::BenchArgs),
    /// Train or evaluate the PPO experts.
    Expert(expert::ExpertArgs),
    /// Run episodes of a policy and report returns and the task metric.
    Rollout(rollout::RolloutArgs),
    /// Measure environment throughput against bare mj_step.
    Perf(perf::PerfArgs),
    /// Open a recording in the rerun viewer (or say how to install it).
    Review(review::ReviewArgs),
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    agents::configure_threads(0);
    match cli.command {
        Command::Bench(args) => bench::run(args),
        Command::Train(args) => train::run(args),
        Command::Envs(args) => envs_cmd::run(args),
        Command::Expert(args) => expert::run(args),
        Command::Rollout(args) => rollout::run(args),
        Command::Perf(args) => perf::run(args),
        Command::Review(args) => review::run(args),
    }
}

/// Help and version go to stdout with success; a usage error becomes one line.
pub fn report_usage_error(e: clap::Error) -> ExitCode {
    use clap::error::ErrorKind;
    match e.kind() {
        ErrorKind::DisplayHelp | ErrorKind::DisplayVersion => {
            print!("{e}");
            ExitCode::SUCCESS
        }
        ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand | ErrorKind::MissingSubcommand => {
            eprintln!("error: a subcommand is required (run `deconfound --help` to list them)");
            ExitCode::from(2)
        }
        _ => {
            // The message is every line before the usage (a missing argument's name is on
            // the line after "were not provided:").
            let rendered = e.render().to_string();
            let message: Vec<&str> = rendered
                .lines()
                .map(str::trim)
                .take_while(|l| !l.starts_with("Usage:") && !l.starts_with("For more information"))
                .filter(|l| !l.is_empty())
                .collect();
            let message = message.join(" ");
            let message = message.strip_prefix("error: ").unwrap_or(&message);
            eprintln!("error: {message} (run `deconfound --help` for usage)");
            ExitCode::from(2)
        }
    }
}

/// `--rerun`, on every command that trains: where its learning curves stream while it runs.
#[derive(clap::Args, Debug, Clone)]
pub struct RerunArgs {
    /// Stream the learning curves to rerun while training: save:FILE.rrd (extended every
    /// 2 s; a recording already there is kept, the new one after it), connect[:HOST:PORT]
    /// (a running viewer; default 127.0.0.1:9876) or spawn (start the `rerun` viewer).
    #[arg(long, value_name = "SINK")]
    rerun: Option<recording::live::Sink>,
}

impl RerunArgs {
    /// Refuses a `save:` file that is `path`, a file the command writes itself.
    pub fn check_not(&self, path: &std::path::Path) -> anyhow::Result<()> {
        if let Some(recording::live::Sink::Save(file)) = &self.rerun {
            let same = |p: &std::path::Path| std::path::absolute(p).ok();
            if same(file) == same(path) {
                anyhow::bail!(
                    "--rerun save:{} is the recording this command writes at the end; save the live one elsewhere",
                    file.display()
                );
            }
        }
        Ok(())
    }

    /// The live recording of a run of `kind` named `name` (with `preset` among its
    /// properties); without `--rerun`, one that drops what it is given.
    pub fn start(&self, kind: envs::EnvKind, name: &str, preset: Option<&str>) -> recording::live::LiveLog {
        let Some(sink) = &self.rerun else {
            return recording::live::LiveLog::off();
        };
        let mut properties = vec![("env", kind.name().to_string())];
        properties.extend(preset.map(|p| ("preset", p.to_string())));
        properties.extend([("commit", COMMIT.to_string()), ("command", command_line())]);
        recording::live::LiveLog::start(sink.clone(), kind, name, properties)
    }
}

/// The command as typed (arguments that are not UTF-8 written lossily).
pub fn command_line() -> String {
    std::iter::once("deconfound".to_string())
        .chain(std::env::args_os().skip(1).map(|a| a.to_string_lossy().into_owned()))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Error chains may carry MuJoCo's multi-line messages: keep the report on one line.
pub fn one_line(text: &str) -> String {
    text.split('\n')
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("; ")
}

/// The expert every learner imitates: the shipped PPO expert (or the one in `dir`), or the
/// bandit's known one.
pub fn expert_for(
    kind: envs::EnvKind,
    dir: Option<&std::path::Path>,
) -> anyhow::Result<Box<dyn agents::acting::policy::ExpertPolicy>> {
    Ok(match (kind, dir) {
        (envs::EnvKind::Bandit, None) => Box::new(agents::bandit::truth::BanditExpert(envs::BanditParams::default())),
        (envs::EnvKind::Bandit, Some(_)) => {
            anyhow::bail!("--expert: the bandit's expert is known exactly; it takes no folder")
        }
        (_, Some(dir)) => Box::new(experts::Expert::load(dir, kind)?),
        (_, None) => Box::new(experts::Expert::shipped(kind)?),
    })
}

/// Takes the output folder `dir` for this process before any work starts: creates it,
/// checks that files can be written into it and locks it against a second run (removing
/// the temporary files of runs that were killed).
pub fn take_output_folder(dir: &std::path::Path) -> anyhow::Result<agents::orchestration::lock::FolderLock> {
    use anyhow::Context;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create the output folder {}", dir.display()))?;
    let probe = dir.join(".write-test");
    agents::orchestration::checkpoint::write_atomic(&probe, b"ok")
        .with_context(|| format!("the output folder {} is not writable", dir.display()))?;
    let _ = std::fs::remove_file(probe);
    Ok(agents::orchestration::lock::FolderLock::take(dir)?)
}

/// The environment options of `train`, `bench` and `rollout`.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct EnvArgs {
    /// The confounding strength. halfcheetah-speed: the probability that the indicator is
    /// replaced by a random sign (default 0.2); ant-goal: the standard deviation of the
    /// indicator's noise (default 5 m for `cartesian`, 0.1 for `polar`). The bandit has none.
    #[arg(long, value_name = "X")]
    pub indicator_noise: Option<f64>,
    /// ant-goal only: the indicator's encoding, `cartesian` (the goal's xy offset, the
    /// default) or `polar` (distance and raw heading, the paper's: one observation
    /// reveals the goal at its noise of 0.1).
    #[arg(long, value_name = "ENCODING")]
    pub indicator: Option<envs::AntIndicator>,
}

impl EnvArgs {
    /// The options, checked by building the environment once (a bad value is one line
    /// before any work).
    pub fn options(&self, kind: envs::EnvKind) -> anyhow::Result<envs::EnvOptions> {
        let options = envs::EnvOptions {
            horizon: None,
            indicator_noise: self.indicator_noise,
            indicator: self.indicator,
        };
        kind.make(&options)?;
        Ok(options)
    }
}

/// What a training run learns from and with: the expert, the budget (a preset's, or one
/// read from a file) and the deconfounded imitator's variants (the thesis's Algorithms 3
/// and 4) for ablations.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct LearnerArgs {
    /// The expert to imitate: a folder written by `expert train` (default: the shipped one).
    #[arg(long, value_name = "DIR")]
    pub expert: Option<std::path::PathBuf>,
    /// A budget to use instead of the preset's: a JSON file of the shape of summary.json's
    /// "budget" (the preset's name is still recorded beside it).
    #[arg(long, value_name = "FILE.json")]
    pub budget: Option<std::path::PathBuf>,
    /// deconfounded: the belief the policy is cloned on, `step` (the posterior mean at the
    /// current step, the default) or `hindsight` (after the whole episode, Algorithm 3).
    #[arg(long, value_name = "LATENT")]
    pub policy_latent: Option<agents::algorithms::deconfounded::PolicyLatent>,
    /// deconfounded: act on the posterior `mean` (the default) or on a `sample` of it
    /// at every step (Algorithm 4).
    #[arg(long, value_name = "BELIEF")]
    pub act_on: Option<agents::algorithms::deconfounded::ActOn>,
    /// deconfounded: the decoder, `multi-step` (one MLP predicts the next k observations)
    /// or `rolled` (the paper's one-step model over the k true steps).
    #[arg(long, value_name = "DECODER")]
    pub decoder: Option<agents::algorithms::deconfounded::Decoder>,
}

impl LearnerArgs {
    /// The budget of `kind` under `preset`, or the one in `--budget`, with the chosen
    /// variants.
    pub fn budget(
        &self,
        kind: envs::EnvKind,
        preset: agents::orchestration::presets::Preset,
    ) -> anyhow::Result<agents::orchestration::learners::Budget> {
        use anyhow::Context;
        let mut budget = match &self.budget {
            None => agents::orchestration::learners::budget(kind, preset),
            Some(path) => {
                let b: agents::orchestration::learners::Budget = agents::orchestration::checkpoint::load_json(path)
                    .with_context(|| format!("--budget {}", path.display()))?;
                // Episodes are kept in memory: a typo of a few zeros must not become 100 GB.
                const MAX_EPISODES: usize = 100_000;
                if b.demos > MAX_EPISODES || b.eval_episodes > MAX_EPISODES {
                    anyhow::bail!(
                        "--budget {}: demos {} and eval_episodes {} must be at most {MAX_EPISODES}",
                        path.display(),
                        b.demos,
                        b.eval_episodes
                    );
                }
                b
            }
        };
        let d = &mut budget.deconfounded;
        d.policy_latent = self.policy_latent.unwrap_or(d.policy_latent);
        d.act_on = self.act_on.unwrap_or(d.act_on);
        d.decoder = self.decoder.unwrap_or(d.decoder);
        Ok(budget)
    }
}

/// A progress bar on stderr with `template` (indicatif's syntax), drawn only on a terminal.
pub fn progress_bar(len: u64, template: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::with_draw_target(Some(len), indicatif::ProgressDrawTarget::stderr());
    bar.set_style(
        indicatif::ProgressStyle::with_template(template).unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}

/// Prints one JSON object on stdout.
fn print_json<T: Serialize>(value: &T) -> anyhow::Result<()> {
    println!("{}", serde_json::to_string_pretty(value)?);
    Ok(())
}
