//! The one rule for what a run may replace. A run that takes a place to write (a folder it
//! locks, a recording it streams or writes) claims it: the files there at that moment, or
//! their absence, are what it may replace, and so are the files it writes itself. A file
//! that appears there afterwards, or that another process puts in place of one of them,
//! belongs to someone else: [`checkpoint::write_via`](super::checkpoint::write_via) refuses
//! to replace it and says so. Paths no run claimed keep the checks their command made at
//! its start.

use crate::{AgentError, Result};
use std::collections::HashMap;
use std::fs;
use std::os::unix::fs::MetadataExt;
use std::path::{Component, Path, PathBuf};
use std::sync::Mutex;

/// What tells one file from another at a path: a file put in place of another has another
/// inode, and a file rewritten in place another size or modification time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Identity {
    dev: u64,
    ino: u64,
    len: u64,
    mtime_ns: i128,
}

fn identity(path: &Path) -> Option<Identity> {
    let m = fs::symlink_metadata(path).ok()?;
    Some(Identity {
        dev: m.dev(),
        ino: m.ino(),
        len: m.len(),
        mtime_ns: i128::from(m.mtime()) * 1_000_000_000 + i128::from(m.mtime_nsec()),
    })
}

#[derive(Default)]
struct Claims {
    /// Each claimed file (by its real path): the file this process may replace there, or
    /// `None` where it found none.
    files: HashMap<PathBuf, Option<Identity>>,
    /// Claimed folders (real paths): a file inside one that is not in `files` appeared
    /// after the claim.
    folders: Vec<PathBuf>,
}

static CLAIMS: Mutex<Option<Claims>> = Mutex::new(None);

fn with_claims<T>(f: impl FnOnce(&mut Claims) -> T) -> T {
    let mut guard = CLAIMS.lock().unwrap_or_else(|p| p.into_inner());
    f(guard.get_or_insert_with(Claims::default))
}

/// `path` resolved through every link of its longest existing ancestor, and its `.` and
/// `..` after that resolved by name (`path` itself, and folders a command will create,
/// need not exist): two names of one file compare equal, `b/../x` and `x` included.
pub fn real_path(path: &Path) -> Option<PathBuf> {
    let absolute = std::path::absolute(path).ok()?;
    let components: Vec<Component> = absolute.components().collect();
    // The longest prefix that exists, through its links.
    let (mut real, rest) = (0..=components.len()).rev().find_map(|n| {
        let prefix: PathBuf = components[..n].iter().collect();
        fs::canonicalize(&prefix).ok().map(|real| (real, &components[n..]))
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

/// The path a claim is kept under: the file's folder resolved, the file's own name kept
/// (a link named as the output is refused elsewhere, never followed).
fn key(path: &Path) -> PathBuf {
    match (path.parent(), path.file_name()) {
        (Some(dir), Some(name)) => real_path(if dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            dir
        })
        .map(|d| d.join(name))
        .unwrap_or_else(|| path.to_path_buf()),
        _ => real_path(path).unwrap_or_else(|| path.to_path_buf()),
    }
}

/// This run will write `path`: what is there now (or nothing) is what it may replace (a
/// new claim of a path takes what is there at its moment).
pub fn claim(path: &Path) {
    let key = key(path);
    let found = identity(&key);
    with_claims(|c| {
        c.files.insert(key, found);
    });
}

/// This run writes into `dir`: every file under it now may be replaced by it; a file that
/// appears later may not.
pub fn claim_folder(dir: &Path) {
    let Some(real) = real_path(dir) else { return };
    let mut found = Vec::new();
    let mut pending = vec![real.clone()];
    while let Some(d) = pending.pop() {
        let Ok(entries) = fs::read_dir(&d) else { continue };
        for entry in entries.flatten() {
            let path = entry.path();
            match entry.file_type() {
                Ok(t) if t.is_dir() => pending.push(path),
                Ok(_) => found.push((path.clone(), identity(&path))),
                Err(_) => {}
            }
        }
    }
    with_claims(|c| {
        for (path, id) in found {
            c.files.insert(path, id);
        }
        if !c.folders.contains(&real) {
            c.folders.push(real);
        }
    });
}

fn refused(path: &Path, detail: &str) -> AgentError {
    AgentError::Checkpoint {
        path: path.display().to_string(),
        detail: detail.to_string(),
    }
}

/// Whether this run may replace what is at `path` now (see the module's rule).
pub(crate) fn check(path: &Path) -> Result<()> {
    let key = key(path);
    let Some(now) = identity(&key) else { return Ok(()) };
    with_claims(|c| match c.files.get(&key) {
        Some(Some(mine)) if *mine == now => Ok(()),
        Some(Some(_)) => Err(refused(
            path,
            "was replaced by another process while this run was writing it; that file is kept: move it away and rerun",
        )),
        Some(None) => Err(refused(
            path,
            "appeared while this run was writing here (another process made it); it is kept: move it away and rerun",
        )),
        None if c.folders.iter().any(|f| key.starts_with(f)) => Err(refused(
            path,
            "appeared while this run was writing here (another process made it); it is kept: move it away and rerun",
        )),
        None => Ok(()),
    })
}

/// `path` now holds what this run wrote: the run may replace it again.
pub(crate) fn wrote(path: &Path) {
    let key = key(path);
    let id = identity(&key);
    with_claims(|c| {
        c.files.insert(key, id);
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("deconfound-replace-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_run_replaces_what_was_there_and_what_it_wrote_but_not_what_appeared_or_was_swapped() {
        let dir = temp("rule");
        fs::write(dir.join("old.json"), b"before").unwrap();
        claim_folder(&dir);
        // There when the folder was claimed: replaceable, then again after this run's write.
        crate::records::checkpoint::write_atomic(&dir.join("old.json"), b"mine").unwrap();
        crate::records::checkpoint::write_atomic(&dir.join("old.json"), b"mine again").unwrap();
        // Written by this run first: replaceable.
        crate::records::checkpoint::write_atomic(&dir.join("new.json"), b"mine").unwrap();
        crate::records::checkpoint::write_atomic(&dir.join("new.json"), b"mine again").unwrap();
        // Made by someone else after the claim: kept.
        fs::write(dir.join("theirs.json"), b"theirs").unwrap();
        let e = crate::records::checkpoint::write_atomic(&dir.join("theirs.json"), b"mine").unwrap_err();
        assert!(e.to_string().contains("appeared while this run"), "{e}");
        assert_eq!(fs::read(dir.join("theirs.json")).unwrap(), b"theirs");
        // Put in place of this run's file by someone else: kept.
        fs::remove_file(dir.join("new.json")).unwrap();
        fs::write(dir.join("new.json"), b"swapped in").unwrap();
        let e = crate::records::checkpoint::write_atomic(&dir.join("new.json"), b"mine").unwrap_err();
        assert!(e.to_string().contains("was replaced by another process"), "{e}");
        assert_eq!(fs::read(dir.join("new.json")).unwrap(), b"swapped in");
        // A file this run's claim found removed meanwhile: written afresh.
        fs::remove_file(dir.join("old.json")).unwrap();
        crate::records::checkpoint::write_atomic(&dir.join("old.json"), b"mine").unwrap();
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_claimed_file_is_compared_under_any_of_its_names() {
        let dir = temp("names");
        fs::create_dir_all(dir.join("sub")).unwrap();
        let file = dir.join("live.rrd");
        claim(&dir.join("sub").join("..").join("live.rrd"));
        fs::write(&file, b"theirs").unwrap();
        let e = crate::records::checkpoint::write_atomic(&file, b"mine").unwrap_err();
        assert!(e.to_string().contains("appeared while this run"), "{e}");
        let _ = fs::remove_dir_all(&dir);
    }
}
