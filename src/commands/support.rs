//! What the subcommands share: the command line as typed, one-line errors, the expert to
//! imitate, taking an output folder, progress bars, JSON on stdout.

/// The command as typed (arguments that are not UTF-8 written lossily).
pub fn command_line() -> String {
    std::iter::once("deconfound".to_string())
        .chain(std::env::args_os().skip(1).map(|a| a.to_string_lossy().into_owned()))
        .collect::<Vec<_>>()
        .join(" ")
}

pub use envs::one_line;

/// The expert every learner imitates: the shipped PPO expert (or the one in `dir`), or the
/// bandit's known one.
pub fn expert_for(
    kind: envs::EnvKind,
    dir: Option<&std::path::Path>,
) -> anyhow::Result<Box<dyn agents::acting::policy::ExpertPolicy>> {
    Ok(match (kind, dir) {
        (envs::EnvKind::Bandit, Some(_)) => {
            anyhow::bail!("--expert: the bandit's expert is known exactly; it takes no folder")
        }
        (_, Some(dir)) => Box::new(experts::Expert::load(dir, kind)?),
        (_, None) => experts::shipped_policy(kind)?,
    })
}

/// Takes the output folder `dir` for this process alone before any work starts: creates
/// it, checks that files can be written into it (with a temporary file of its own, removed
/// at once) and locks it against any other run (see `agents::records::lock`).
pub fn take_output_folder(dir: &std::path::Path) -> anyhow::Result<agents::records::lock::FolderLock> {
    use anyhow::Context;
    refuse_inside_a_bench(dir)?;
    // Locked first: a run refused because the folder lies inside a held one creates nothing.
    let lock = agents::records::lock::FolderLock::exclusive(dir)?;
    let probe = agents::records::temporary::path_for(&dir.join("write-probe"), None);
    let written = std::fs::write(&probe, b"ok");
    let _ = std::fs::remove_file(&probe);
    written.with_context(|| format!("the output folder {} is not writable", dir.display()))?;
    Ok(lock)
}

pub use agents::records::replace::real_path;

/// Refuses an output folder inside a bench's `cells/` or `curves/`, which the bench (or its
/// Slurm cells, which hold the bench's folder only shared) writes alone.
fn refuse_inside_a_bench(dir: &std::path::Path) -> anyhow::Result<()> {
    let Some(real) = real_path(dir) else { return Ok(()) };
    for inner in real.ancestors().skip(1) {
        let (Some(name), Some(bench)) = (inner.file_name(), inner.parent()) else {
            continue;
        };
        if (name == "cells" || name == "curves") && bench.join("plan.json").is_file() {
            anyhow::bail!(
                "{} lies inside the bench folder {}, whose {} the bench writes alone; choose an output folder outside it",
                dir.display(),
                bench.display(),
                name.to_string_lossy()
            );
        }
    }
    Ok(())
}

/// Refuses an output of a command other than `bench` (a `train` folder, a recording) at or
/// under a bench's folder: everything there is the bench's (`what` names the output).
pub fn refuse_in_a_bench(path: &std::path::Path, what: &str) -> anyhow::Result<()> {
    let Some(real) = real_path(path) else { return Ok(()) };
    if let Some(bench) = real.ancestors().find(|a| a.join("plan.json").is_file()) {
        anyhow::bail!(
            "{what} {} lies in the bench folder {}, whose files the bench writes alone; choose one outside it",
            path.display(),
            bench.display()
        );
    }
    Ok(())
}

/// Refuses to write into `dir` when it holds any of `outputs`, which this command would
/// replace: `what` says whose they are and how to go on.
pub fn refuse_to_replace(dir: &std::path::Path, outputs: &[&str], what: &str) -> anyhow::Result<()> {
    let present: Vec<&str> = outputs
        .iter()
        .copied()
        .filter(|name| std::fs::symlink_metadata(dir.join(name)).is_ok())
        .collect();
    if !present.is_empty() {
        anyhow::bail!("{} already holds {}: {what}", dir.display(), present.join(", "));
    }
    Ok(())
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
pub fn print_json<T: serde::Serialize>(value: &T) -> anyhow::Result<()> {
    println!("{}", serde_json::to_string_pretty(value)?);
    Ok(())
}
