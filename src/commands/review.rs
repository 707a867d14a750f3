use anyhow::{bail, Context};
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct ReviewArgs {
    /// A recording written by `bench` or `rollout --record`.
    file: PathBuf,
}

/// Opens the recording in the rerun viewer when it is on the PATH; otherwise says how to
/// install the viewer of the version that wrote it.
pub fn run(args: ReviewArgs) -> anyhow::Result<()> {
    let contents = recording::read_back(&args.file)?;
    eprintln!(
        "{}: {} messages, {} entities",
        args.file.display(),
        contents.messages,
        contents.entities.len()
    );
    // The viewer must match the SDK version that wrote the file.
    let install = format!("pip install rerun-sdk=={}", recording::RERUN_VERSION);
    let not_found = |e: &std::io::Error| e.kind() == std::io::ErrorKind::NotFound;
    match std::process::Command::new("rerun").arg("--version").output() {
        Ok(out) => {
            let version = String::from_utf8_lossy(&out.stdout).trim().to_string();
            let matches = version.split_whitespace().any(|word| word == recording::RERUN_VERSION);
            if !matches {
                eprintln!(
                    "warning: the rerun viewer on the PATH is `{version}`, but this recording was written for {}; if it does not open, install the matching one with `{install}`",
                    recording::RERUN_VERSION
                );
            }
        }
        Err(e) if not_found(&e) => {
            bail!(
                "the rerun viewer is not on the PATH; install it with `{install}`, then run `rerun {}`",
                args.file.display()
            )
        }
        Err(e) => return Err(e).context("cannot start the rerun viewer"),
    }
    match std::process::Command::new("rerun").arg(&args.file).status() {
        Ok(status) if status.success() => Ok(()),
        Ok(status) => bail!("the rerun viewer exited with {status}"),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            bail!(
                "the rerun viewer is not on the PATH; install it with `{install}`, then run `rerun {}`",
                args.file.display()
            )
        }
        Err(e) => Err(e).context("cannot start the rerun viewer"),
    }
}
