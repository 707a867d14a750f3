//! `bench`: plan the (learner, seed) cells, run the unfinished ones, and collect them into
//! the summary, table, figure and recording. The cells run here, two at a time (`cells`),
//! or as a Slurm job array whose collect job does the last step (`slurm`).

mod cells;
mod collect;
mod plan;
mod record;
mod report;
mod slurm;
mod summary;
mod sweep;
pub(crate) use report::{run_style, scores};

pub use cells::{run as run_cell, CellArgs};
pub use collect::{run as run_collect, CollectArgs};
pub use sweep::{run as run_sweep, SweepArgs};

use super::support::{command_line, expert_for, print_json, progress_bar, take_output_folder};
use super::COMMIT;
use agents::orchestration::learners;
use agents::records::lock::FolderLock;
use anyhow::{bail, Context};
use cells::{longest_first, train_cell, Setup};
use clap::Args;
use envs::EnvKind;
use plan::Plan;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Environment: halfcheetah-speed, ant-goal or bandit (see `deconfound envs`).
    #[arg(long)]
    env: EnvKind,
    /// Comma-separated learners (default: all that apply to the env).
    #[arg(long, value_delimiter = ',')]
    algos: Option<Vec<String>>,
    /// Training seeds per learner.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..=plan::MAX_SEEDS))]
    seeds: u64,
    #[arg(long, default_value = "cpu")]
    preset: agents::presets::Preset,
    /// Output folder (default: results/<env>). A rerun with the same folder reuses the
    /// (learner, seed) cells that already finished.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    env_args: super::options::EnvArgs,
    #[command(flatten)]
    learner: super::options::LearnerArgs,
    #[command(flatten)]
    rerun: super::options::RerunArgs,
    /// Write the summary of only the learners and seeds asked for, though --out holds other
    /// finished cells (without it such a bench is refused: its summary would replace the
    /// fuller one).
    #[arg(long)]
    subset: bool,
    /// Where the cells run: `local` (here) or `slurm` (a job array and a collect job,
    /// submitted with sbatch).
    #[arg(long, value_enum, default_value_t)]
    launcher: slurm::Launcher,
    #[command(flatten)]
    slurm: slurm::SlurmArgs,
    /// Also print summary.json on stdout (with `--launcher slurm`: the submitted job ids).
    #[arg(long)]
    json: bool,
}

impl BenchArgs {
    /// Whether the bench's environment is the env's default one (its default strength).
    fn is_default_strength(&self) -> bool {
        let with = envs::EnvOptions {
            indicator_noise: self.env_args.indicator_noise,
            indicator: self.env_args.indicator,
            ..Default::default()
        };
        let default = envs::EnvOptions {
            indicator_noise: None,
            ..with.clone()
        };
        self.env.resolve(&with) == self.env.resolve(&default)
    }

    /// The plan of this bench: its learners, cells and the budget, resolved once.
    fn plan(&self) -> anyhow::Result<Plan> {
        let kind = self.env;
        let env_options = self.env_args.options(kind)?;
        Ok(Plan {
            kind,
            preset: self.preset,
            algos: Plan::algos_for(kind, self.algos.as_deref(), &env_options)?,
            seeds: self.seeds,
            budget: self.learner.budget(kind, self.preset, &env_options)?,
            env_options,
            expert: self.learner.expert.clone(),
            subset: self.subset,
            command: command_line(),
        })
    }
}

pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    if let Some(dry) = launch(&args)? {
        if args.json {
            print_json(&dry)?;
        } else {
            dry.print();
        }
    }
    Ok(())
}

/// Runs the bench here or submits it to Slurm; a Slurm dry run returns what it would do.
pub(crate) fn launch(args: &BenchArgs) -> anyhow::Result<Option<slurm::DryRun>> {
    let plan = args.plan()?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| Path::new("results").join(plan.kind.name()));
    match args.launcher {
        slurm::Launcher::Slurm => {
            if args.rerun.given() {
                bail!("--rerun streams from this process, but with --launcher slurm the cells train in the job array; leave --rerun out");
            }
            slurm::launch(&plan, &out, &args.slurm, args.json)
        }
        slurm::Launcher::Local => {
            args.slurm.refuse_unless(args.launcher)?;
            run_here(&plan, &out, &args.rerun, args.json).map(|()| None)
        }
    }
}

/// Takes a bench's folder for this process alone (`take_output_folder`), and removes the
/// temporary files left in the subfolders only its holders write: `cells/`, `curves/`,
/// `slurm/`.
fn take_bench_folder(out: &Path) -> anyhow::Result<FolderLock> {
    let lock = take_output_folder(out)?;
    for sub in ["cells", "curves", "slurm"] {
        lock.sweep(sub);
    }
    Ok(lock)
}

/// The local bench: the plan's unfinished cells trained in this process, then collected.
fn run_here(plan: &Plan, out: &Path, rerun: &super::options::RerunArgs, json: bool) -> anyhow::Result<()> {
    let cells_dir = out.join("cells");
    rerun.check_not(&out.join("recording.rrd"))?;
    Plan::check_folder(out)?;
    plan.check_same_bench(out)?;
    let _lock = take_bench_folder(out)?;
    super::plot::ensure_font()?;
    let mut setup = Setup::new(plan)?;
    setup.live = rerun.start(
        plan.kind,
        &format!("deconfound bench {} {}", plan.kind, plan.preset),
        Some(plan.preset.name()),
    )?;
    let start = Instant::now();
    // Finished cells are read (and checked) before any work starts, so a corrupt or
    // foreign output folder fails at once with one line.
    plan.check_nothing_left_out(&cells_dir)?;
    let (done, todo) = plan.progress(&cells_dir)?;
    // Before any work: an unfinished cell's folder that holds another run's files.
    let ids = plan.cells();
    for id in todo.iter().filter_map(|&i| ids.get(i)) {
        cells::check_unfinished(plan, *id, &id.dir(&cells_dir))?;
    }
    // The plan first, then its folders: a bench killed in between leaves a folder that
    // its rerun recognises as its own.
    plan.save(out)?;
    std::fs::create_dir_all(&cells_dir).with_context(|| format!("cannot create {}", cells_dir.display()))?;
    // A resumed bench's live recording starts with the cells it reuses.
    for cell in &done {
        let (run, label, color) = run_style(&cell.algo, cell.seed);
        setup.live.begin(&run, &label, color);
        setup.live.curve(&run, &cell.curve);
        setup
            .live
            .curve(&run, &[scores(&cell.curve, cell.online_return, cell.metric)]);
    }
    if !done.is_empty() {
        let names: Vec<String> = done.iter().map(|c| format!("{}/{}", c.algo, c.seed)).collect();
        eprintln!(
            "reusing {} finished cells from {}: {}",
            done.len(),
            cells_dir.display(),
            names.join(", ")
        );
    }
    let todo: Vec<_> = todo.iter().filter_map(|&i| ids.get(i).copied()).collect();
    let bar = progress_bar(todo.len() as u64, "{elapsed_precise} [{bar:30}] {pos}/{len} cells");
    let horizon = plan.kind.spec(&plan.env())?.horizon;
    let fresh = longest_first(
        todo,
        |id| learners::cost_estimate(id.algo, &plan.budget, horizon),
        |&id| {
            // Printed with the bar suspended: bar.println would drop the line when stderr is
            // not a terminal.
            bar.suspend(|| {
                eprintln!(
                    "training {} seed {} on {} ({} preset) ...",
                    id.algo, id.seed, plan.kind, plan.preset
                )
            });
            // A `train` into this cell's folder may have started before the bench took its own.
            let _cell = FolderLock::exclusive(&id.dir(&cells_dir))?;
            let cell = train_cell(&setup, id, out)?;
            bar.suspend(|| {
                eprintln!(
                    "finished {} seed {} in {:.1} s: return {:.2}",
                    id.algo, id.seed, cell.wall_s, cell.online_return
                )
            });
            bar.inc(1);
            Ok(cell)
        },
    )?;
    bar.finish_and_clear();
    let mut cells = done;
    cells.extend(fresh);
    let summary = collect::write_outputs(&setup, out, cells, start)?;
    if json {
        print_json(&summary)?;
    }
    Ok(())
}
