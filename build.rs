//! Records the git commit the binary was built from (with `-dirty` for uncommitted
//! changes) so that every result can say which code produced it. The Python package's
//! crate (`python/`) builds with it too.

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    // This package's folder or `python/`: the paths below are the repository's.
    let here = std::path::PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_default());
    let root = here.ancestors().find(|d| d.join(".git").exists()).unwrap_or(&here);
    for path in [
        ".git/HEAD",
        ".git/index",
        "src",
        "mujoco-sys/src",
        "envs/src",
        "envs/assets",
        "agents/src",
        "experts/src",
        "recording/src",
        "python/src",
    ] {
        println!("cargo:rerun-if-changed={}", root.join(path).display());
    }
    let commit = match git(&["rev-parse", "HEAD"]) {
        Some(hash) => {
            let dirty = git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
            if dirty {
                format!("{hash}-dirty")
            } else {
                hash
            }
        }
        None => "unknown".to_string(),
    };
    println!("cargo:rustc-env=DECONFOUND_COMMIT={commit}");
}
