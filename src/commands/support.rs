//! What the subcommands share: the command line as typed, one-line errors, the expert to
//! imitate, taking an output folder, progress bars, JSON on stdout.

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
