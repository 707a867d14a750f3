//! Records the git commit the binary was built from (with `-dirty` for uncommitted
//! changes) so that every result can say which code produced it.

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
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
    ] {
        println!("cargo:rerun-if-changed={path}");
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
