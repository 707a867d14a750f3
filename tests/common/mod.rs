//! What the CLI test targets share: running the binary and reading its answers.
#![allow(dead_code)]

use serde_json::Value;
use std::process::{Command, Output};

pub fn deconfound(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_deconfound"))
        .args(args)
        .output()
        .expect("binary runs")
}

/// Runs the binary and asserts that it succeeded (its stderr in the failure message).
pub fn succeeds(args: &[&str]) -> Output {
    let out = deconfound(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

pub fn json(args: &[&str]) -> Value {
    let out = succeeds(args);
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{args:?}: stdout is not one JSON object: {e}"))
}

/// A failing command exits non-zero, prints nothing on stdout and one line on stderr.
pub fn one_line_error(args: &[&str]) -> String {
    let out = deconfound(args);
    assert!(!out.status.success(), "{args:?} should fail");
    assert!(out.stdout.is_empty(), "{args:?} printed on stdout");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: not one line: {err}");
    assert!(err.starts_with("error: "), "{err}");
    assert!(!err.contains("panicked") && !err.contains("RUST_BACKTRACE"), "{err}");
    err
}

/// The name a write of `target` killed part way would have left: this program's temporary
/// name for it, under a process id that no process has.
pub fn killed_temporary(target: &std::path::Path) -> std::path::PathBuf {
    let mine = agents::records::temporary::path_for(target, None);
    let name = mine.file_name().unwrap().to_str().unwrap();
    let (stem, _pid) = name.rsplit_once('-').unwrap();
    mine.with_file_name(format!("{stem}-4294967294"))
}

/// A child process that is killed when dropped, so that a failing test leaves none behind.
pub struct Running(pub std::process::Child);

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `rerun rrd verify` accepts the file as one whole recording, where the 0.36.3 CLI is on
/// PATH (`scripts/test.sh` installs it; without it there is nothing to ask).
pub fn rrd_verify(path: &std::path::Path) {
    let Ok(verify) = std::process::Command::new("rerun")
        .args(["rrd", "verify", path.to_str().unwrap()])
        .output()
    else {
        return;
    };
    assert!(
        verify.status.success(),
        "rerun rrd verify {}: {}",
        path.display(),
        String::from_utf8_lossy(&verify.stderr)
    );
}
