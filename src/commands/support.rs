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
    // Locked first: a run refused because the folder lies inside a held one creates nothing.
    let lock = agents::records::lock::FolderLock::exclusive(dir)?;
    let probe = agents::records::temporary::path_for(&dir.join("write-probe"), None);
    let written = std::fs::write(&probe, b"ok");
    let _ = std::fs::remove_file(&probe);
    written.with_context(|| format!("the output folder {} is not writable", dir.display()))?;
    Ok(lock)
}

/// `path` resolved through every link of its longest existing ancestor, and its `.` and
/// `..` after that resolved by name (`path` itself, and folders a command will create,
/// need not exist): two names of one file compare equal, `b/../x` and `x` included.
pub fn real_path(path: &std::path::Path) -> Option<std::path::PathBuf> {
    use std::path::{Component, PathBuf};
    let absolute = std::path::absolute(path).ok()?;
    let components: Vec<Component> = absolute.components().collect();
    // The longest prefix that exists, through its links.
    let (mut real, rest) = (0..=components.len()).rev().find_map(|n| {
        let prefix: PathBuf = components[..n].iter().collect();
        std::fs::canonicalize(&prefix).ok().map(|real| (real, &components[n..]))
    })?;
    for c in rest {
        match c {
            Component::ParentDir => {
                real.pop();
            }
            Component::Normal(name) => real.push(name),
            _ => {}
        }
    }
    Some(real)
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
