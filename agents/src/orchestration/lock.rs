//! One process per output folder: a lock file holding the owner's PID, taken before any
//! work and removed when the owner ends. A lock whose owner is gone (killed) is stale and
//! is taken over; the owner's leftover temporary files go with it.

use crate::{AgentError, Result};
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

const LOCK_FILE: &str = ".deconfound.lock";

/// Held while a process writes into a folder; dropping it releases the folder.
#[derive(Debug)]
pub struct FolderLock {
    path: PathBuf,
}

fn err(path: &Path, detail: impl std::fmt::Display) -> AgentError {
    AgentError::Checkpoint {
        path: path.display().to_string(),
        detail: detail.to_string(),
    }
}

/// Whether `pid` names a live process of this program (a PID reused by another program
/// after a kill does not hold the folder).
fn alive(pid: u32) -> bool {
    match fs::read(format!("/proc/{pid}/cmdline")) {
        Ok(cmdline) => {
            let argv0 = cmdline.split(|&b| b == 0).next().unwrap_or_default();
            let name = Path::new(std::str::from_utf8(argv0).unwrap_or_default())
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            let own = std::env::current_exe()
                .ok()
                .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()));
            name.starts_with("deconfound") || Some(name) == own || pid == std::process::id()
        }
        Err(_) => false,
    }
}

impl FolderLock {
    /// Takes `dir` (created if missing) for this process, or says which live process
    /// holds it.
    pub fn take(dir: &Path) -> Result<FolderLock> {
        fs::create_dir_all(dir).map_err(|e| err(dir, format!("cannot create folder: {e}")))?;
        let path = dir.join(LOCK_FILE);
        // Two tries: the second after removing a stale lock.
        for _ in 0..2 {
            match fs::OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(mut file) => {
                    file.write_all(format!("{}\n", std::process::id()).as_bytes())
                        .map_err(|e| {
                            let _ = fs::remove_file(&path);
                            err(&path, format!("cannot write the lock: {e}"))
                        })?;
                    remove_stale_temporaries(dir);
                    return Ok(FolderLock { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let holder = fs::read_to_string(&path)
                        .ok()
                        .and_then(|s| s.trim().parse::<u32>().ok());
                    match holder {
                        Some(pid) if alive(pid) => {
                            return Err(err(
                                dir,
                                format!(
                                    "is in use by process {pid} (another run writing here); wait for it to end or choose another output folder"
                                ),
                            ))
                        }
                        // The owner is gone: the lock is stale.
                        _ => {
                            let _ = fs::remove_file(&path);
                        }
                    }
                }
                Err(e) => return Err(err(&path, format!("cannot take the lock: {e}"))),
            }
        }
        Err(err(
            dir,
            "another process keeps taking this folder; choose another output folder",
        ))
    }
}

impl Drop for FolderLock {
    fn drop(&mut self) {
        let _ = fs::remove_file(&self.path);
    }
}

/// The PID in a temporary file's name (`<name>.tmp<PID>`, or `<name>.tmp<PID>.<ext>`; see
/// `checkpoint::write_via`).
fn temporary_owner(name: &str) -> Option<u32> {
    let (_, rest) = name.rsplit_once(".tmp")?;
    let pid = rest.split_once('.').map_or(rest, |(pid, _)| pid);
    pid.parse().ok()
}

/// Removes, anywhere under `dir`, the temporary files of processes that are gone (a
/// killed run leaves its half-written file under a temporary name, never the real one).
pub fn remove_stale_temporaries(dir: &Path) {
    let Ok(entries) = fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let path = entry.path();
        let Ok(kind) = entry.file_type() else { continue };
        if kind.is_dir() {
            remove_stale_temporaries(&path);
        } else if kind.is_file() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if temporary_owner(&name).is_some_and(|pid| !alive(pid)) {
                let _ = fs::remove_file(&path);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_live_holder_keeps_the_folder_and_a_dead_one_loses_it() {
        let dir = std::env::temp_dir().join(format!("deconfound-lock-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        let lock = FolderLock::take(&dir).unwrap();
        // This process holds it: a second take is refused with the holder's PID.
        let e = FolderLock::take(&dir).unwrap_err().to_string();
        assert!(e.contains(&std::process::id().to_string()), "{e}");
        drop(lock);
        assert!(!dir.join(LOCK_FILE).exists());
        // A lock and a temporary file left by a process that no longer exists.
        let gone = u32::MAX - 1;
        fs::write(dir.join(LOCK_FILE), format!("{gone}\n")).unwrap();
        fs::create_dir_all(dir.join("cells")).unwrap();
        fs::write(dir.join("cells").join(format!("a.json.tmp{gone}")), b"half").unwrap();
        fs::write(dir.join("cells").join("a.json"), b"whole").unwrap();
        fs::write(dir.join(format!("curves.png.tmp{gone}.png")), b"half").unwrap();
        let lock = FolderLock::take(&dir).unwrap();
        assert!(!dir.join("cells").join(format!("a.json.tmp{gone}")).exists());
        assert!(dir.join("cells").join("a.json").exists());
        assert!(!dir.join(format!("curves.png.tmp{gone}.png")).exists());
        drop(lock);
        let _ = fs::remove_dir_all(&dir);
    }
}
