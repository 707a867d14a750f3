//! The subcommands. Every one prints a single JSON object on stdout with `--json` and
//! keeps human text on stderr then.

mod bench;
mod envs_cmd;
mod expert;
mod options;
mod perf;
mod plot;
mod review;
mod rollout;
mod support;
mod train;

pub use support::one_line;

use clap::{Parser, Subcommand};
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
    /// Train one cell of a bench's plan (what each task of a Slurm job array runs).
    Cell(bench::CellArgs),
    /// Write a bench's summary, table, figure and recording from its finished cells.
    Collect(bench::CollectArgs),
    /// Run the bench at several confounding strengths and summarise how each learner degrades.
    Sweep(bench::SweepArgs),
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
    agents::configure_threads(slurm_cpus());
    match cli.command {
        Command::Bench(args) => bench::run(args),
        Command::Cell(args) => bench::run_cell(args),
        Command::Collect(args) => bench::run_collect(args),
        Command::Sweep(args) => bench::run_sweep(args),
        Command::Train(args) => train::run(args),
        Command::Envs(args) => envs_cmd::run(args),
        Command::Expert(args) => expert::run(args),
        Command::Rollout(args) => rollout::run(args),
        Command::Perf(args) => perf::run(args),
        Command::Review(args) => review::run(args),
    }
}

/// Inside a Slurm job the CPUs it was given (`--cpus-per-task`), not the node's: 0 (all
/// cores) elsewhere. Never more than the cores this process may run on: threads beyond
/// them only queue (1024 threads on 2 cores made a 0.3 s run take a minute).
fn slurm_cpus() -> usize {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    std::env::var("SLURM_CPUS_PER_TASK")
        .ok()
        .and_then(|n| n.trim().parse::<usize>().ok())
        .map_or(0, |n| n.min(cores))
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
