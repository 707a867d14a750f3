//! One writer per folder, enforced by the filesystem: a lock file `.deconfound.lock` in the
//! folder, locked with `flock(2)` (std's `File::try_lock`). The kernel, or on a network
//! filesystem the server (Linux's NFS client maps `flock` onto its byte-range locks),
//! releases a lock when its holder ends however it ends, so nothing is ever "taken over":
//! a PID, a binary's name or a PID namespace plays no part in who holds a folder. The file
//! also names its exclusive holder (PID and host), for the message a second run gets; it
//! stays in the folder after the run, holding nothing.
//!
//! The scheme that covers a bench, its cells and a cluster:
//! - a run that writes a folder alone (`bench`, `train`, `collect`, `sweep`, `expert train`)
//!   holds it **exclusively**;
//! - a Slurm cell holds its bench's folder **shared** (cells run side by side, but no local
//!   bench or collect runs meanwhile) and its own cell folder exclusively;
//! - any lock also takes, shared, every folder above it that holds a lock file, so a `train`
//!   or `cell` into a folder inside a running bench is refused, and a bench waits for the
//!   runs inside it. Folders above that this process holds itself (a bench's own cells, a
//!   sweep's benches) are already covered and skipped;
//! - a run that writes one file outside the folders it holds (a live recording, a
//!   rollout's) holds `.<name>.lock` beside it exclusively (`FileLock`), and the folders
//!   above it shared.

use crate::records::temporary;
use crate::{AgentError, Result};
use std::fs::{self, File, TryLockError};
use std::io::{Read, Write};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

pub const LOCK_FILE: &str = ".deconfound.lock";

/// The folders this process holds (canonical paths), for the walk above a new lock.
static HELD: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

fn held() -> std::sync::MutexGuard<'static, Vec<PathBuf>> {
    HELD.lock().unwrap_or_else(|p| p.into_inner())
}

/// Held while a process writes into a folder; dropping it releases the folder.
#[derive(Debug)]
pub struct FolderLock {
    /// The locked lock file: closing it releases the folder.
    _file: File,
    dir: PathBuf,
    exclusive: bool,
    /// Shared locks on the held folders above this one.
    _above: Vec<File>,
}

fn err(path: &Path, detail: impl std::fmt::Display) -> AgentError {
    AgentError::Checkpoint {
        path: path.display().to_string(),
        detail: detail.to_string(),
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Mode {
    Exclusive,
    Shared,
}

/// Who holds a lock file exclusively, as its holder wrote it (`process P on HOST`).
fn holder(path: &Path) -> String {
    let mut text = String::new();
    let _ = File::open(path).and_then(|f| f.take(256).read_to_string(&mut text));
    match text.split_whitespace().collect::<Vec<_>>()[..] {
        [pid, host] => format!("process {pid} on {host}"),
        _ => "another process".into(),
    }
}

/// Whether `file` is still the lock file at `path` (a holder that ended may have removed it
/// after this process opened it; a lock on a removed file guards nothing).
fn still_at(file: &File, path: &Path) -> bool {
    match (file.metadata(), fs::symlink_metadata(path)) {
        (Ok(a), Ok(b)) => a.ino() == b.ino() && a.dev() == b.dev(),
        _ => false,
    }
}

/// Refuses a lock file that is a link, a folder or a device: opening it would write
/// through to someone else's file.
fn check_lock_file(path: &Path) -> Result<()> {
    match fs::symlink_metadata(path) {
        Ok(m) if !m.file_type().is_file() => Err(err(
            path,
            "is not a regular file (a link, a folder or a device); remove it, it is not deconfound's",
        )),
        _ => Ok(()),
    }
}

/// What came of trying to lock a lock file.
enum Locked {
    /// Held, and still the file at its path.
    Taken(File),
    /// Someone else holds it in a conflicting mode.
    Busy,
    /// It was removed meanwhile (not created: its holder ended, so there is nothing to take).
    Gone,
}

/// Locks the lock file at `path` in `mode`, creating it when `create`.
fn lock_file(path: &Path, mode: Mode, create: bool) -> Result<Locked> {
    for _ in 0..8 {
        check_lock_file(path)?;
        let opened = if create {
            fs::OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(path)
        } else {
            File::open(path)
        };
        let file = match opened {
            Ok(f) => f,
            // Gone meanwhile (its holder ended): nothing above to take, or create it again.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound && !create => return Ok(Locked::Gone),
            Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied => {
                let whose = match fs::symlink_metadata(path) {
                    Ok(m) => format!("the lock file belongs to user {} and this run cannot open it", m.uid()),
                    Err(_) => "this run may not create files in the folder".to_string(),
                };
                return Err(err(
                    path,
                    format!("cannot open the lock: {whose}; choose an output folder of your own"),
                ));
            }
            Err(e) => {
                return Err(err(
                    path,
                    format!("cannot open the lock (is the folder writable?): {e}"),
                ))
            }
        };
        let taken = match mode {
            Mode::Exclusive => file.try_lock(),
            Mode::Shared => file.try_lock_shared(),
        };
        match taken {
            Ok(()) if still_at(&file, path) => return Ok(Locked::Taken(file)),
            // Removed by its holder between our open and our lock: try the new one.
            Ok(()) if create => continue,
            Ok(()) => return Ok(Locked::Gone),
            Err(TryLockError::WouldBlock) => return Ok(Locked::Busy),
            Err(TryLockError::Error(e)) => {
                return Err(err(
                    path,
                    format!("cannot lock (does this filesystem support locks?): {e}"),
                ))
            }
        }
    }
    Err(err(
        path,
        "another process keeps taking this folder; choose another output folder",
    ))
}

impl FolderLock {
    /// Takes `dir` (created if missing) for this process alone, or says who holds it.
    /// Temporary files that no one can be writing any more go (see `temporary`).
    /// What is in the folder now is what this run may replace (`replace`).
    pub fn exclusive(dir: &Path) -> Result<FolderLock> {
        let lock = Self::take(dir, Mode::Exclusive)?;
        temporary::remove_all_but_mine(&lock.dir);
        crate::records::replace::claim_folder(&lock.dir);
        Ok(lock)
    }

    /// Takes `dir` (created if missing) shared with other shared holders, as a cell holds its
    /// bench's folder: refused while a process holds it exclusively.
    pub fn shared(dir: &Path) -> Result<FolderLock> {
        Self::take(dir, Mode::Shared)
    }

    /// Removes the temporary files left in `dir/sub`, a folder only this folder's holders
    /// write into (a bench's `cells/` and `curves/`); for an exclusive holder.
    pub fn sweep(&self, sub: &str) {
        if self.exclusive {
            temporary::remove_all_but_mine(&self.dir.join(sub));
        }
    }

    fn take(dir: &Path, mode: Mode) -> Result<FolderLock> {
        // The folders above are checked before `dir` is created, from the nearest one that
        // exists: a refused run leaves nothing inside a folder someone else holds.
        let existing = dir
            .ancestors()
            .find(|a| !a.as_os_str().is_empty() && a.exists())
            .unwrap_or(Path::new("."));
        let real = fs::canonicalize(existing).map_err(|e| err(dir, format!("cannot resolve the folder: {e}")))?;
        let first_above = if existing == dir {
            real.parent()
        } else {
            Some(real.as_path())
        };
        let above = match first_above {
            Some(from) => Self::take_above(dir, from)?,
            None => Vec::new(),
        };
        if fs::metadata(dir).is_ok_and(|m| !m.is_dir()) {
            return Err(err(dir, "is a file, not a folder; choose a folder for the output"));
        }
        fs::create_dir_all(dir).map_err(|e| err(dir, format!("cannot create the output folder: {e}")))?;
        let canonical = fs::canonicalize(dir).map_err(|e| err(dir, format!("cannot resolve the folder: {e}")))?;
        let path = canonical.join(LOCK_FILE);
        let Locked::Taken(mut file) = lock_file(&path, mode, true)? else {
            // Exclusive wanted: either one exclusive holder, or shared ones (runs inside).
            let shared_only = mode == Mode::Exclusive && File::open(&path).is_ok_and(|f| f.try_lock_shared().is_ok());
            let detail = if shared_only {
                "holds runs that are still going (cells of a bench, or a train into one of its folders); wait for them to end or choose another output folder".to_string()
            } else {
                format!(
                    "is in use by {} (another run writing here); wait for it to end or choose another output folder",
                    holder(&path)
                )
            };
            return Err(err(dir, detail));
        };
        if mode == Mode::Exclusive {
            let me = format!("{} {}\n", std::process::id(), temporary::host_name());
            file.set_len(0)
                .and_then(|()| file.write_all(me.as_bytes()))
                .map_err(|e| err(&path, format!("cannot write the lock: {e}")))?;
        }
        held().push(canonical.clone());
        Ok(FolderLock {
            _file: file,
            dir: canonical,
            exclusive: mode == Mode::Exclusive,
            _above: above,
        })
    }

    /// Shared locks on the locked folders from `from` (a real path) up, to the first this
    /// process holds; refused when another process holds one of them exclusively.
    fn take_above(dir: &Path, from: &Path) -> Result<Vec<File>> {
        let mut above = Vec::new();
        let mine = held().clone();
        for ancestor in from.ancestors() {
            if mine.iter().any(|h| h == ancestor) {
                break;
            }
            let path = ancestor.join(LOCK_FILE);
            if !fs::symlink_metadata(&path).is_ok_and(|m| m.file_type().is_file()) {
                continue;
            }
            match lock_file(&path, Mode::Shared, false)? {
                Locked::Taken(file) => above.push(file),
                Locked::Gone => {}
                Locked::Busy => {
                    return Err(err(
                        dir,
                        format!(
                            "lies inside {}, which {} is writing (a bench or another run); wait for it to end or choose an output folder outside it",
                            ancestor.display(),
                            holder(&path)
                        ),
                    ))
                }
            }
        }
        Ok(above)
    }

    /// Whether some process holds `dir` exclusively now (a cell that is training).
    pub fn is_held(dir: &Path) -> bool {
        let path = dir.join(LOCK_FILE);
        fs::symlink_metadata(&path).is_ok_and(|m| m.file_type().is_file())
            && File::open(&path).is_ok_and(|f| matches!(f.try_lock_shared(), Err(TryLockError::WouldBlock)))
    }
}

/// Held while a process writes one file outside the folders it holds (a recording it
/// streams or writes): `.<name>.lock` beside it, locked exclusively, with the folders above
/// held shared as a folder lock holds them. Two runs never write one file, and a file
/// inside a folder another run is writing is refused. The lock file goes when the lock
/// does (a holder killed leaves it, holding nothing). What is at the path when the lock is
/// taken is what this run may replace (`replace`).
#[derive(Debug)]
pub struct FileLock {
    file: File,
    path: PathBuf,
    _above: Vec<File>,
}

impl FileLock {
    pub fn exclusive(target: &Path) -> Result<FileLock> {
        let Some(name) = target.file_name() else {
            return Err(err(target, "names no file; give a file name"));
        };
        let dir = target
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let existing = dir
            .ancestors()
            .find(|a| !a.as_os_str().is_empty() && a.exists())
            .unwrap_or(Path::new("."));
        let real = fs::canonicalize(existing).map_err(|e| err(target, format!("cannot resolve its folder: {e}")))?;
        let above = FolderLock::take_above(target, &real)?;
        fs::create_dir_all(dir).map_err(|e| err(dir, format!("cannot create the folder: {e}")))?;
        let canonical = fs::canonicalize(dir).map_err(|e| err(target, format!("cannot resolve its folder: {e}")))?;
        // `.<name>.lock` where that fits a file name; a long name's hash otherwise.
        let readable = format!(".{}.lock", name.to_string_lossy());
        let path = canonical.join(if readable.len() <= 255 {
            readable
        } else {
            format!(".deconfound-lock-{:016x}", temporary::fnv1a(name.as_encoded_bytes()))
        });
        let Locked::Taken(mut file) = lock_file(&path, Mode::Exclusive, true)? else {
            return Err(err(
                target,
                format!(
                    "is being written by {} (another run streaming or recording into it); wait for it to end or choose another file",
                    holder(&path)
                ),
            ));
        };
        let me = format!("{} {}\n", std::process::id(), temporary::host_name());
        file.set_len(0)
            .and_then(|()| file.write_all(me.as_bytes()))
            .map_err(|e| err(&path, format!("cannot write the lock: {e}")))?;
        crate::records::replace::claim(&canonical.join(name));
        Ok(FileLock {
            file,
            path,
            _above: above,
        })
    }
}

impl Drop for FileLock {
    /// Removed while still locked: a run that opened it meanwhile finds it gone (`still_at`)
    /// and makes a new one.
    fn drop(&mut self) {
        if still_at(&self.file, &self.path) {
            let _ = fs::remove_file(&self.path);
        }
    }
}

impl Drop for FolderLock {
    /// The kernel releases the lock when `file` closes. The lock file stays: a run inside
    /// this folder started later must find it to hold the folder shared, and a file removed
    /// while another process waits to lock it would guard nothing.
    fn drop(&mut self) {
        let mut held = held();
        if let Some(i) = held.iter().position(|h| *h == self.dir) {
            held.remove(i);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("deconfound-lock-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn an_exclusive_holder_keeps_the_folder_and_releases_it_when_dropped() {
        let dir = temp("exclusive");
        let lock = FolderLock::exclusive(&dir).unwrap();
        // A second holder, even in this process, is refused with the holder's PID and host.
        let e = FolderLock::exclusive(&dir).unwrap_err().to_string();
        assert!(e.contains(&format!("process {} on", std::process::id())), "{e}");
        assert!(FolderLock::shared(&dir).is_err());
        assert!(FolderLock::is_held(&dir));
        drop(lock);
        assert!(dir.join(LOCK_FILE).exists(), "the file stays, holding nothing");
        assert!(!FolderLock::is_held(&dir));
        // A lock file left behind by a killed holder holds nothing.
        fs::write(dir.join(LOCK_FILE), "4294967294 elsewhere\n").unwrap();
        drop(FolderLock::exclusive(&dir).unwrap());
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn shared_holders_run_together_and_keep_out_an_exclusive_one() {
        let dir = temp("shared");
        let a = FolderLock::shared(&dir).unwrap();
        let b = FolderLock::shared(&dir).unwrap();
        let e = FolderLock::exclusive(&dir).unwrap_err().to_string();
        assert!(e.contains("runs that are still going"), "{e}");
        drop((a, b));
        drop(FolderLock::exclusive(&dir).unwrap());
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_folder_inside_one_held_elsewhere_is_refused_and_inside_ones_own_is_not() {
        let dir = temp("nested");
        let inner = dir.join("cells").join("naive-bc-seed0");
        let outer = FolderLock::exclusive(&dir).unwrap();
        // This process holds the outer folder: its own inner folders are free to take.
        let own = FolderLock::exclusive(&inner).unwrap();
        drop(own);
        // Another holder of the outer folder (a second open file, as another process would
        // have): its inner folders are refused.
        drop(outer);
        let path = dir.join(LOCK_FILE);
        let other = fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .open(&path)
            .unwrap();
        other.try_lock().unwrap();
        fs::write(&path, "4242 node7\n").unwrap();
        let e = FolderLock::exclusive(&inner).unwrap_err().to_string();
        assert!(e.contains("lies inside") && e.contains("process 4242 on node7"), "{e}");
        drop(other);
        drop(FolderLock::exclusive(&inner).unwrap());
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_refused_folder_is_not_created_inside_the_held_one() {
        let dir = temp("uncreated");
        fs::create_dir_all(&dir).unwrap();
        let other = fs::File::create(dir.join(LOCK_FILE)).unwrap();
        other.try_lock().unwrap();
        let deep = dir.join("cells").join("deep");
        assert!(FolderLock::exclusive(&deep).is_err());
        assert!(!dir.join("cells").exists());
        drop(other);
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_file_lock_keeps_one_writer_and_goes_with_its_lock() {
        let dir = temp("file");
        let target = dir.join("live.rrd");
        let lock = FileLock::exclusive(&target).unwrap();
        let e = FileLock::exclusive(&dir.join(".").join("live.rrd"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("is being written by") && e.contains(&std::process::id().to_string()),
            "{e}"
        );
        // Another file beside it is free.
        drop(FileLock::exclusive(&dir.join("other.rrd")).unwrap());
        drop(lock);
        assert!(!dir.join(".live.rrd.lock").exists());
        drop(FileLock::exclusive(&target).unwrap());
        // A file inside a folder another holder writes is refused.
        let other = fs::File::create(dir.join(LOCK_FILE)).unwrap();
        other.try_lock().unwrap();
        let e = FileLock::exclusive(&target).unwrap_err().to_string();
        assert!(e.contains("lies inside"), "{e}");
        drop(other);
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_linked_lock_file_is_refused_and_its_target_untouched() {
        let dir = temp("linked");
        fs::create_dir_all(&dir).unwrap();
        fs::write(dir.join("notes.txt"), b"mine").unwrap();
        std::os::unix::fs::symlink(dir.join("notes.txt"), dir.join(LOCK_FILE)).unwrap();
        let e = FolderLock::exclusive(&dir).unwrap_err().to_string();
        assert!(e.contains("not a regular file"), "{e}");
        assert_eq!(fs::read(dir.join("notes.txt")).unwrap(), b"mine");
        let _ = fs::remove_dir_all(&dir);
    }
}
