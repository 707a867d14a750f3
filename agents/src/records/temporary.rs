//! The one rule for what deconfound may remove: its own temporary files, and nothing else.
//!
//! Every file is written under a temporary name in its own folder and renamed into place
//! (`checkpoint::write_via`). That name is `.deconfound-tmp-<target>-<origin>-<pid>[.<ext>]`:
//! `<target>` is 16 hex digits hashed from the final file's name (so the name has the same
//! length whatever the final name's), `<origin>` 8 hex digits hashed from the host name and
//! the PID namespace of the writer, `<pid>` the writer's process id, and `.<ext>` the final
//! name's extension for writers that choose the format by it. No user's file is mistaken
//! for one: the name must match that shape exactly, be a regular file (never a link, whose
//! target could be anyone's) and lie directly in a folder deconfound writes into. Nothing is
//! ever removed by walking a tree.

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

const PREFIX: &str = ".deconfound-tmp-";

/// FNV-1a: a stable hash (std's hasher may change between releases, and the names must
/// mean the same to every build on a shared folder).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Where this process runs: the host name and PID namespace, hashed. A PID means something
/// only to a process with the same origin.
pub fn origin() -> u32 {
    static ORIGIN: OnceLock<u32> = OnceLock::new();
    *ORIGIN.get_or_init(|| {
        let mut id = host_name().into_bytes();
        id.push(0);
        if let Ok(ns) = fs::read_link("/proc/self/ns/pid") {
            id.extend_from_slice(ns.to_string_lossy().as_bytes());
        }
        let h = fnv1a(&id);
        (h ^ (h >> 32)) as u32
    })
}

/// The host's name (`unknown` where the kernel does not say).
pub fn host_name() -> String {
    fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .ok()
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "unknown".into())
}

fn target_hash(path: &Path) -> u64 {
    fnv1a(path.file_name().map(|n| n.as_encoded_bytes()).unwrap_or_default())
}

/// The temporary name beside `path` under which this process writes it.
pub fn path_for(path: &Path, extension: Option<&str>) -> PathBuf {
    let mut name = format!(
        "{PREFIX}{:016x}-{:08x}-{}",
        target_hash(path),
        origin(),
        std::process::id()
    );
    if let Some(extension) = extension {
        name.push('.');
        name.push_str(extension);
    }
    path.with_file_name(name)
}

/// A temporary file's name, taken apart.
#[derive(Debug, PartialEq, Eq)]
struct Temporary {
    target: u64,
    origin: u32,
    pid: u32,
}

fn parse(name: &str) -> Option<Temporary> {
    let rest = name.strip_prefix(PREFIX)?;
    let (target, rest) = rest.split_once('-')?;
    let (origin, rest) = rest.split_once('-')?;
    let (pid, extension) = rest.split_once('.').unwrap_or((rest, ""));
    let hex = |s: &str, len: usize| s.len() == len && s.bytes().all(|b| b.is_ascii_hexdigit());
    let extension_ok = extension.len() <= 8 && extension.bytes().all(|b| b.is_ascii_alphanumeric());
    if !hex(target, 16)
        || !hex(origin, 8)
        || !extension_ok
        || pid.is_empty()
        || !pid.bytes().all(|b| b.is_ascii_digit())
    {
        return None;
    }
    Some(Temporary {
        target: u64::from_str_radix(target, 16).ok()?,
        origin: u32::from_str_radix(origin, 16).ok()?,
        pid: pid.parse().ok()?,
    })
}

/// Whether `name` is a temporary file's name (of any writer).
pub fn is_temporary(name: &str) -> bool {
    parse(name).is_some()
}

/// Whether `pid`, of this process's origin, is a running process.
fn running(pid: u32) -> bool {
    pid == std::process::id() || Path::new(&format!("/proc/{pid}")).exists()
}

/// Removes the stale temporary files of the target file `path` from its folder: those whose
/// writer, of this origin, has ended.
pub fn remove_stale_of(path: &Path) {
    let Some(dir) = path.parent() else { return };
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let target = target_hash(path);
    remove_where(dir, |t| t.target == target && t.origin == origin() && !running(t.pid));
}

/// Removes every temporary file directly in `dir` that is not this process's own: for a
/// caller that holds `dir` exclusively.
pub fn remove_all_but_mine(dir: &Path) {
    remove_where(dir, |t| !(t.origin == origin() && t.pid == std::process::id()));
}

fn remove_where(dir: &Path, stale: impl Fn(&Temporary) -> bool) {
    let Ok(entries) = fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        // The entry's own type: a link named like a temporary file is not followed, and not removed.
        let is_file = entry.file_type().is_ok_and(|t| t.is_file());
        let name = entry.file_name();
        if let Some(t) = name.to_str().and_then(parse) {
            if is_file && stale(&t) {
                let _ = fs::remove_file(entry.path());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_short_exact_and_never_a_users() {
        let long = "x".repeat(250) + ".rrd";
        let tmp = path_for(&Path::new("/some/dir").join(&long), None);
        let name = tmp.file_name().unwrap().to_str().unwrap();
        assert!(name.len() < 60, "{name}");
        assert_eq!(tmp.parent(), Some(Path::new("/some/dir")));
        let t = parse(name).unwrap();
        assert_eq!((t.origin, t.pid), (origin(), std::process::id()));
        let png = path_for(Path::new("curves.png"), Some("png"));
        assert!(parse(png.to_str().unwrap()).is_some());
        for users in [
            "draft.tmp3.tex",
            "pack.tmp42",
            "backup.tmp1",
            "x.tmp1",
            ".deconfound-tmp-",
            ".deconfound-tmp-0123456789abcdef-01234567-",
            ".deconfound-tmp-0123456789abcdef-01234567-12x",
            ".deconfound-tmp-0123456789abcde-01234567-12",
            "a.deconfound-tmp-0123456789abcdef-01234567-12",
            ".deconfound-tmp-0123456789abcdef-01234567-12.tar.gz",
        ] {
            assert_eq!(parse(users), None, "{users}");
        }
    }

    #[test]
    fn only_stale_temporaries_of_the_folder_itself_are_removed() {
        let dir = std::env::temp_dir().join(format!("deconfound-temporary-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(dir.join("sub")).unwrap();
        let target = dir.join("r.rrd");
        // A killed writer of this origin (no such PID), one of another origin, and this process's own.
        let gone = format!(
            "{PREFIX}{:016x}-{:08x}-{}",
            target_hash(&target),
            origin(),
            u32::MAX - 1
        );
        let foreign = format!(
            "{PREFIX}{:016x}-{:08x}-{}",
            target_hash(&target),
            origin() ^ 1,
            u32::MAX - 1
        );
        let mine = path_for(&target, None);
        for name in [gone.as_str(), foreign.as_str(), "x.tmp1"] {
            fs::write(dir.join(name), b"t").unwrap();
        }
        fs::write(&mine, b"t").unwrap();
        fs::write(dir.join("sub").join(&gone), b"t").unwrap();
        let link = format!("{PREFIX}{:016x}-{:08x}-7", 0, origin() ^ 1);
        std::os::unix::fs::symlink(dir.join("x.tmp1"), dir.join(&link)).unwrap();
        remove_stale_of(&target);
        assert!(!dir.join(&gone).exists());
        assert!(dir.join(&foreign).exists() && mine.exists() && dir.join("x.tmp1").exists());
        assert!(dir.join("sub").join(&gone).exists(), "a subfolder is not walked");
        remove_all_but_mine(&dir);
        assert!(!dir.join(&foreign).exists());
        assert!(mine.exists() && dir.join("x.tmp1").exists());
        assert!(fs::symlink_metadata(dir.join(&link)).is_ok(), "a link is never removed");
        let _ = fs::remove_dir_all(&dir);
    }
}
