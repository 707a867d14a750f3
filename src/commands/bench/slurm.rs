//! `bench --launcher slurm`: the plan's unfinished cells as one Slurm job array (the task
//! id is the cell's index), and a collect job that runs once every task has ended.
//!
//! The collect job depends on the array with `afterany`, not `afterok`: with `afterok` a
//! failed task would leave it pending forever, and nothing would say which cells failed;
//! `collect` itself refuses while cells are missing, naming each with its task's log.

use super::plan::Plan;
use super::{expert_for, print_json, take_bench_folder};
use agents::records::checkpoint::{save_json, write_atomic};
use anyhow::{bail, Context};
use clap::Args;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::Command;

/// How a bench's cells run.
#[derive(clap::ValueEnum, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Launcher {
    /// In this process, as many cells at once as there are cores.
    #[default]
    Local,
    /// As a Slurm job array, submitted with sbatch.
    Slurm,
}

#[derive(Args, Debug, Clone, Default)]
pub struct SlurmArgs {
    /// slurm: the partition of both jobs (default: the cluster's default partition).
    #[arg(long, value_name = "P")]
    partition: Option<String>,
    /// slurm: the time limit of each task and of the collect job, in sbatch's format
    /// (e.g. 2:00:00; default: the partition's).
    #[arg(long, value_name = "T")]
    time: Option<String>,
    /// slurm: the CPUs of each task; a cell trains on that many threads [default: 1].
    #[arg(long, value_name = "C", value_parser = clap::value_parser!(u64).range(1..=4096))]
    cpus_per_task: Option<u64>,
    /// slurm: at most N cells running at once (default: as many as the cluster runs).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=100_000))]
    max_parallel: Option<u64>,
    /// slurm: one more sbatch option for both jobs, e.g. `--sbatch-arg=--mem=4G` (repeat
    /// for more).
    #[arg(long = "sbatch-arg", value_name = "ARG", allow_hyphen_values = true)]
    sbatch_args: Vec<String>,
    /// slurm: the deconfound binary the nodes run (default: this binary's absolute path;
    /// it must be at that path on every node).
    #[arg(long, value_name = "PATH")]
    binary: Option<PathBuf>,
    /// slurm: print the scripts and the sbatch commands, and submit nothing.
    #[arg(long)]
    dry_run: bool,
}

impl SlurmArgs {
    /// `--dry-run`: print what would be submitted, write and submit nothing.
    pub fn dry_run(&self) -> bool {
        self.dry_run
    }

    /// Refuses a flag that only `--launcher slurm` reads when `launcher` is another.
    pub fn refuse_unless(&self, launcher: Launcher) -> anyhow::Result<()> {
        match self.first_given() {
            Some(flag) if launcher != Launcher::Slurm => {
                bail!("{flag} is for --launcher slurm; add it, or leave {flag} out")
            }
            _ => Ok(()),
        }
    }

    /// The first flag given that only `--launcher slurm` reads.
    fn first_given(&self) -> Option<&'static str> {
        [
            (self.partition.is_some(), "--partition"),
            (self.time.is_some(), "--time"),
            (self.cpus_per_task.is_some(), "--cpus-per-task"),
            (self.max_parallel.is_some(), "--max-parallel"),
            (!self.sbatch_args.is_empty(), "--sbatch-arg"),
            (self.binary.is_some(), "--binary"),
            (self.dry_run, "--dry-run"),
        ]
        .into_iter()
        .find_map(|(given, name)| given.then_some(name))
    }
}

/// A path or value written into a script: sbatch reads `#SBATCH` lines without a shell,
/// so only characters that need no quoting there are accepted. In the scripts' command
/// lines paths are also single-quoted, so that the shell expands nothing in them (`[`).
fn plain<'a>(what: &str, text: &'a str) -> anyhow::Result<&'a str> {
    let odd = |c: char| c.is_whitespace() || c.is_control() || "'\"\\$`%;&|<>(){}*?!#".contains(c);
    if text.is_empty() || text.chars().any(odd) {
        bail!("{what} `{text}` has characters the Slurm scripts cannot carry (spaces, quotes, %, $ …); choose a plainer one");
    }
    Ok(text)
}

fn plain_path<'a>(what: &str, path: &'a Path) -> anyhow::Result<&'a str> {
    let text = path.to_str().with_context(|| {
        format!(
            "{what} {} is not UTF-8; Slurm scripts need a UTF-8 path",
            path.display()
        )
    })?;
    plain(what, text)
}

/// `0-3,5,7-9`: the task ids of `indices` (sorted, distinct) as sbatch's `--array` takes them.
fn array_ranges(indices: &[usize]) -> String {
    let mut ranges: Vec<(usize, usize)> = Vec::new();
    for &i in indices {
        match ranges.last_mut() {
            Some((_, end)) if *end + 1 == i => *end = i,
            _ => ranges.push((i, i)),
        }
    }
    ranges
        .iter()
        .map(|&(a, b)| if a == b { a.to_string() } else { format!("{a}-{b}") })
        .collect::<Vec<_>>()
        .join(",")
}

/// The two batch scripts of one submission.
struct Scripts {
    cells: String,
    collect: String,
}

/// Where a bench's scripts, task logs and `submitted.json` go.
fn slurm_dir(out: &Path) -> PathBuf {
    out.join("slurm")
}

fn cells_script(out: &Path) -> PathBuf {
    slurm_dir(out).join("cells.sbatch")
}

fn collect_script(out: &Path) -> PathBuf {
    slurm_dir(out).join("collect.sbatch")
}

/// What both jobs share: the `#SBATCH` lines after the job's own.
fn common_lines(args: &SlurmArgs, cwd: &str) -> anyhow::Result<String> {
    let mut lines = format!(
        "#SBATCH --cpus-per-task={}\n#SBATCH --chdir={cwd}\n",
        args.cpus_per_task.unwrap_or(1)
    );
    if let Some(p) = &args.partition {
        lines.push_str(&format!("#SBATCH --partition={}\n", plain("--partition", p)?));
    }
    if let Some(t) = &args.time {
        lines.push_str(&format!("#SBATCH --time={}\n", plain("--time", t)?));
    }
    for extra in &args.sbatch_args {
        if !extra.starts_with('-') {
            bail!("--sbatch-arg `{extra}` is not an sbatch option; give it as --sbatch-arg=--OPTION=VALUE");
        }
        lines.push_str(&format!("#SBATCH {}\n", plain("--sbatch-arg", extra)?));
    }
    Ok(lines)
}

fn scripts(out: &Path, todo: &[usize], args: &SlurmArgs, binary: &Path, cwd: &Path) -> anyhow::Result<Scripts> {
    let dir = slurm_dir(out);
    let (out_s, logs) = (plain_path("--out", out)?, plain_path("--out", &dir)?);
    let (bin, cwd) = (plain_path("--binary", binary)?, plain_path("the working folder", cwd)?);
    let common = common_lines(args, cwd)?;
    let throttle = args.max_parallel.map(|m| format!("%{m}")).unwrap_or_default();
    let cells = format!(
        "#!/bin/sh\n\
         # The unfinished cells of the bench in {out_s}, one array task per cell: the task id is\n\
         # the cell's index in plan.json. Written by `deconfound bench --launcher slurm`.\n\
         #SBATCH --job-name=deconfound-cells\n\
         #SBATCH --array={}{throttle}\n\
         #SBATCH --output={logs}/cell-%A_%a.log\n\
         {common}\
         exec '{bin}' cell --out '{out_s}' --log '{logs}'/cell-\"${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}\".log\n",
        array_ranges(todo)
    );
    let collect = format!(
        "#!/bin/sh\n\
         # Collects the bench in {out_s} once every cell's task has ended (it is submitted with\n\
         # --dependency=afterany on them): the summary, or one line naming the unfinished cells.\n\
         #SBATCH --job-name=deconfound-collect\n\
         #SBATCH --output={logs}/collect-%j.log\n\
         {common}\
         exec '{bin}' collect --out '{out_s}'\n"
    );
    Ok(Scripts { cells, collect })
}

/// Submits `script` with sbatch, after `after` when given; its job id.
fn sbatch(script: &Path, after: Option<&str>) -> anyhow::Result<String> {
    let mut command = Command::new("sbatch");
    command.arg("--parsable");
    if let Some(job) = after {
        command.arg(format!("--dependency=afterany:{job}"));
    }
    let output = command
        .arg(script)
        .output()
        .context("cannot run sbatch: is Slurm installed and sbatch on PATH?")?;
    let said = String::from_utf8_lossy(&output.stderr);
    if !output.status.success() {
        bail!("sbatch {} failed: {}", script.display(), said.trim());
    }
    // `--parsable` prints `<id>` or `<id>;<cluster>`.
    let stdout = String::from_utf8_lossy(&output.stdout);
    let id = stdout.trim().split(';').next().unwrap_or_default().to_string();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        bail!("sbatch {} printed `{}`, not a job id", script.display(), stdout.trim());
    }
    Ok(id)
}

/// Refuses to resubmit while jobs of an earlier submission into `out` are queued or running
/// (they would train the same cells twice); squeue names a batch job by its script.
fn refuse_if_in_flight(out: &Path) -> anyhow::Result<()> {
    let output = Command::new("squeue")
        .args(["--noheader", "--format=%i %o"])
        .output()
        .context("cannot run squeue: is Slurm installed and squeue on PATH?")?;
    if !output.status.success() {
        bail!("squeue failed: {}", String::from_utf8_lossy(&output.stderr).trim());
    }
    // Compared as real paths: a submission through a linked --out is the same folder's.
    let real = crate::commands::support::real_path;
    let ours = [real(&cells_script(out)), real(&collect_script(out))];
    let mut jobs: Vec<String> = String::from_utf8_lossy(&output.stdout)
        .lines()
        .filter_map(|l| l.trim().split_once(' '))
        .filter(|(_, script)| ours.contains(&real(Path::new(script.trim()))))
        .map(|(id, _)| id.to_string())
        .collect();
    jobs.dedup();
    if !jobs.is_empty() {
        bail!(
            "jobs {} of an earlier submission into {} are still queued or running; wait for them to end or scancel them, then rerun",
            jobs.join(", "),
            out.display()
        );
    }
    Ok(())
}

/// What `--dry-run` would have written and submitted.
#[derive(Serialize)]
pub struct DryRun {
    pub dry_run: bool,
    pub out: PathBuf,
    /// None when every cell has finished: no job array, only the collect job.
    pub cells_script: Option<Script>,
    pub collect_script: Script,
    /// The sbatch commands, in order.
    pub submit: Vec<String>,
    /// The cells the job array would train.
    pub cells: Vec<String>,
}

/// One sbatch script: where it would be written, and its text.
#[derive(Serialize)]
pub struct Script {
    pub path: PathBuf,
    pub text: String,
}

impl DryRun {
    /// The scripts and the sbatch commands as shell text.
    pub fn print(&self) {
        match &self.cells_script {
            Some(s) => println!("# {}\n{}", s.path.display(), s.text),
            None => println!("# every cell has finished: no job array, only the collect job"),
        }
        println!("# {}\n{}", self.collect_script.path.display(), self.collect_script.text);
        println!("# submitted with:");
        for command in &self.submit {
            println!("{command}");
        }
    }
}

#[derive(Serialize)]
struct Submitted {
    out: PathBuf,
    /// None when every cell had finished: only the collect job was submitted.
    cells_job: Option<String>,
    collect_job: String,
    /// The task ids (cell indices) submitted.
    tasks: Vec<usize>,
    cells: Vec<String>,
}

/// Writes `plan` into `out` with the two scripts and submits them; with `--dry-run` it
/// writes and submits nothing and returns what it would have done.
pub fn launch(plan: &Plan, out: &Path, args: &SlurmArgs, json: bool) -> anyhow::Result<Option<DryRun>> {
    let binary = match &args.binary {
        Some(path) => std::path::absolute(path).with_context(|| format!("--binary {}", path.display()))?,
        None => std::env::current_exe().context("cannot find this binary's path; give it with --binary")?,
    };
    if !binary.is_file() {
        bail!("--binary {} is not a file", binary.display());
    }
    let cwd = std::env::current_dir().context("cannot read the working folder")?;
    // What every task would fail on is said once, now.
    expert_for(plan.kind, plan.expert.as_deref())?;
    super::super::plot::ensure_font()?;
    // The real path (through any link): the scripts, the task logs and the check for jobs
    // in flight all name the folder one way.
    let real_out = |out: &Path| {
        std::fs::canonicalize(out)
            .or_else(|_| std::path::absolute(out))
            .with_context(|| format!("--out {}", out.display()))
    };
    if !args.dry_run {
        // Asked before the folder is created, so that a submission refused here (squeue
        // missing or failing, jobs in flight) leaves nothing behind.
        refuse_if_in_flight(&real_out(out)?)?;
        std::fs::create_dir_all(out).with_context(|| format!("cannot create the output folder {}", out.display()))?;
    }
    let out = real_out(out)?;
    let cells_dir = out.join("cells");
    let ids = plan.cells();
    Plan::check_folder(&out)?;
    plan.check_same_bench(&out)?;
    let _lock = if args.dry_run {
        None
    } else {
        Some(take_bench_folder(&out)?)
    };
    plan.check_nothing_left_out(&cells_dir)?;
    let (done, todo) = plan.progress(&cells_dir)?;
    let scripts = scripts(&out, &todo, args, &binary, &cwd)?;
    let (cells_path, collect_path) = (cells_script(&out), collect_script(&out));
    if args.dry_run {
        let mut submit = Vec::new();
        if !todo.is_empty() {
            submit.push(format!("sbatch --parsable {}", cells_path.display()));
        }
        let after = if todo.is_empty() {
            ""
        } else {
            " --dependency=afterany:<the cells' job id>"
        };
        submit.push(format!("sbatch --parsable{after} {}", collect_path.display()));
        return Ok(Some(DryRun {
            dry_run: true,
            out: out.clone(),
            cells_script: (!todo.is_empty()).then(|| Script {
                path: cells_path.clone(),
                text: scripts.cells.clone(),
            }),
            collect_script: Script {
                path: collect_path.clone(),
                text: scripts.collect.clone(),
            },
            submit,
            cells: todo.iter().filter_map(|&i| ids.get(i)).map(|c| c.to_string()).collect(),
        }));
    }
    plan.save(&out)?;
    if !todo.is_empty() {
        write_atomic(&cells_path, scripts.cells.as_bytes())?;
    }
    write_atomic(&collect_path, scripts.collect.as_bytes())?;
    if !done.is_empty() && !todo.is_empty() {
        eprintln!(
            "{} of {} cells have finished; submitting the others",
            done.len(),
            ids.len()
        );
    }
    let cells_job = if todo.is_empty() {
        None
    } else {
        Some(sbatch(&cells_path, None)?)
    };
    let collect_job = sbatch(&collect_path, cells_job.as_deref())?;
    let submitted = Submitted {
        out: out.clone(),
        cells_job,
        collect_job,
        tasks: todo.clone(),
        cells: todo.iter().filter_map(|&i| ids.get(i)).map(|c| c.to_string()).collect(),
    };
    save_json(&slurm_dir(&out).join("submitted.json"), &submitted)?;
    if json {
        print_json(&submitted)?;
        return Ok(None);
    }
    match &submitted.cells_job {
        Some(job) => println!(
            "submitted job {job} ({} cells, tasks {}) and job {} (collect, once they end); logs in {}",
            todo.len(),
            array_ranges(&todo),
            submitted.collect_job,
            slurm_dir(&out).display()
        ),
        None => println!(
            "every cell has finished; submitted job {} (collect); logs in {}",
            submitted.collect_job,
            slurm_dir(&out).display()
        ),
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn task_ids_are_written_as_ranges() {
        assert_eq!(array_ranges(&[0, 1, 2, 3]), "0-3");
        assert_eq!(array_ranges(&[0, 2, 3, 4, 7, 9, 10]), "0,2-4,7,9-10");
        assert_eq!(array_ranges(&[5]), "5");
    }

    #[test]
    fn script_values_that_need_quoting_are_refused() {
        assert!(plain("--partition", "gpu-a100").is_ok());
        assert!(plain("--time", "2:00:00").is_ok());
        for bad in ["a b", "x%y", "it's", "$HOME", "a\nb", ""] {
            assert!(plain("--partition", bad).is_err(), "{bad:?}");
        }
    }
}
