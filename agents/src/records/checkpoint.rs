//! Checkpoint files: safetensors weights and JSON metadata, always written to a temporary
//! name and renamed, so that a killed process never leaves a half-written file.

use crate::{AgentError, Result};
use candle_core::{Device, Tensor};
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::collections::HashMap;
use std::fs;
use std::path::Path;

fn err(path: &Path, detail: impl std::fmt::Display) -> AgentError {
    AgentError::Checkpoint {
        path: path.display().to_string(),
        detail: detail.to_string(),
    }
}

/// Refuses a `path` that exists and is not a regular file: the atomic rename would replace
/// a device, a symbolic link or a folder with a file.
pub fn check_replaceable(path: &Path) -> Result<()> {
    match fs::symlink_metadata(path) {
        Ok(m) if !m.file_type().is_file() => Err(err(
            path,
            "exists and is not a regular file (a device, a link or a folder); refusing to replace it",
        )),
        _ => Ok(()),
    }
}

/// The one way every file is written: `write` fills a temporary file in the same folder
/// (`temporary::path_for`, ending in `.<extension>` when given), which is then renamed to
/// `path`; on any failure the temporary file is removed and `path` is left as it was. The
/// temporary files of `path` that a killed earlier write left go first. A file this run
/// may not replace (`replace`: one that someone else made there while it ran) is kept.
pub fn write_via<E: std::fmt::Display>(
    path: &Path,
    extension: Option<&str>,
    write: impl FnOnce(&Path) -> std::result::Result<(), E>,
) -> Result<()> {
    check_replaceable(path)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        fs::create_dir_all(dir).map_err(|e| err(dir, format!("cannot create folder: {e}")))?;
    }
    crate::records::temporary::remove_stale_of(path);
    let tmp = crate::records::temporary::path_for(path, extension);
    if let Err(e) = write(&tmp) {
        let _ = fs::remove_file(&tmp);
        return Err(err(path, format!("cannot write: {e}")));
    }
    // Checked last, right before the rename: a file someone else put there meanwhile stays.
    if let Err(e) = crate::records::replace::check(path) {
        let _ = fs::remove_file(&tmp);
        return Err(e);
    }
    fs::rename(&tmp, path).map_err(|e| {
        let _ = fs::remove_file(&tmp);
        err(path, format!("cannot write: {e}"))
    })?;
    crate::records::replace::wrote(path);
    Ok(())
}

/// Writes `bytes` to `path` atomically ([`write_via`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_via(path, None, |tmp| fs::write(tmp, bytes))
}

pub fn save_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(|e| err(path, e))?;
    write_atomic(path, text.as_bytes())
}

/// The largest JSON file read (a cell with its curve is some kB; a device or a huge file
/// given by mistake must not be read without end).
pub const MAX_JSON_BYTES: u64 = 64 << 20;

/// The text of the JSON file at `path`: a regular file of at most [`MAX_JSON_BYTES`].
pub fn read_json_text(path: &Path) -> Result<String> {
    let meta = fs::metadata(path).map_err(|e| err(path, format!("cannot read: {e}")))?;
    if !meta.is_file() {
        return Err(err(
            path,
            "is not a regular file (a folder, a device or a pipe); give a JSON file",
        ));
    }
    if meta.len() > MAX_JSON_BYTES {
        return Err(err(
            path,
            format!(
                "is {} bytes, more than the {MAX_JSON_BYTES} a JSON file of deconfound's can be",
                meta.len()
            ),
        ));
    }
    fs::read_to_string(path).map_err(|e| err(path, format!("cannot read: {e}")))
}

pub fn load_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = read_json_text(path)?;
    serde_json::from_str(&text).map_err(|e| err(path, format!("corrupt or incompatible metadata: {e}")))
}

/// [`load_json`] refusing keys that `T` does not have: a typo in an edited checkpoint
/// record is named, not ignored.
pub fn load_json_strict<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = read_json_text(path)?;
    from_json_strict(&text).map_err(|e| err(path, format!("corrupt or incompatible metadata: {e}")))
}

pub fn save_tensors(path: &Path, tensors: &HashMap<String, Tensor>) -> Result<()> {
    write_via(path, None, |tmp| candle_core::safetensors::save(tensors, tmp))
}

/// Checks a safetensors file's framing before anything reads it whole: the header's
/// length, and a file exactly as long as the header says (a huge or padded file would
/// otherwise be read into memory before it is refused).
fn check_weights_file(path: &Path) -> Result<()> {
    use std::io::Read;
    let bad = |detail: &str| err(path, format!("corrupt weights file: {detail}"));
    let mut file = fs::File::open(path).map_err(|e| err(path, format!("cannot read: {e}")))?;
    let len = file
        .metadata()
        .map_err(|e| err(path, format!("cannot read: {e}")))?
        .len();
    let mut size = [0u8; 8];
    file.read_exact(&mut size).map_err(|_| bad("shorter than a header"))?;
    let header_len = u64::from_le_bytes(size);
    if header_len > MAX_JSON_BYTES || 8 + header_len > len {
        return Err(bad("its header's length does not fit the file"));
    }
    let mut header = vec![0u8; header_len as usize];
    file.read_exact(&mut header)
        .map_err(|_| bad("its header is cut short"))?;
    let header: serde_json::Value = serde_json::from_slice(&header).map_err(|_| bad("its header is not JSON"))?;
    let data_len = header
        .as_object()
        .ok_or_else(|| bad("its header is not a table of tensors"))?
        .values()
        .filter_map(|t| t.get("data_offsets")?.get(1)?.as_u64())
        .max()
        .unwrap_or(0);
    if 8 + header_len + data_len != len {
        return Err(bad(&format!(
            "it is {len} bytes where its header describes {} (truncated, padded or another file)",
            8 + header_len + data_len
        )));
    }
    Ok(())
}

/// A digest as lower-case hex.
fn hex(digest: &[u8]) -> String {
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// The SHA-256 of a file, in hex (as `sha256sum` prints it).
pub fn sha256_hex(path: &Path) -> Result<String> {
    use sha2::Digest;
    let mut file = fs::File::open(path).map_err(|e| err(path, format!("cannot read: {e}")))?;
    let mut hasher = sha2::Sha256::new();
    std::io::copy(&mut file, &mut hasher).map_err(|e| err(path, format!("cannot read: {e}")))?;
    Ok(hex(&hasher.finalize()))
}

/// Refuses `weights` unless its SHA-256 is the one its record `json` holds (`recorded`;
/// `None` for a record written before the field existed, which is not checked). `what`
/// names the kind of run to train again.
pub fn check_recorded_sha256(weights: &Path, recorded: Option<&str>, json: &Path, what: &str) -> Result<()> {
    let Some(recorded) = recorded else {
        return Ok(());
    };
    let actual = sha256_hex(weights)?;
    if actual != recorded {
        let name = weights.file_name().unwrap_or_default().to_string_lossy();
        return Err(err(
            json,
            format!("{name} is not the file written with this record (SHA-256 {actual}, recorded {recorded}): damaged, or copied from another run; train the {what} again"),
        ));
    }
    Ok(())
}

/// The key under which [`save_sealed_tensors`] stores the checksum of the other tensors.
const SEAL_KEY: &str = "checksum_sha256";

/// SHA-256 over the tensors in name order: each one's name, dtype, shape and values (as
/// f64, which holds every f32, u8 and u32 exactly).
fn tensors_sha256(tensors: &HashMap<String, Tensor>) -> Result<String> {
    use sha2::Digest;
    let mut names: Vec<&String> = tensors.keys().collect();
    names.sort();
    let mut hasher = sha2::Sha256::new();
    for name in names {
        let t = &tensors[name];
        hasher.update((name.len() as u64).to_le_bytes());
        hasher.update(name.as_bytes());
        hasher.update(t.dtype().as_str().as_bytes());
        hasher.update((t.rank() as u64).to_le_bytes());
        for d in t.dims() {
            hasher.update((*d as u64).to_le_bytes());
        }
        for x in t.flatten_all()?.to_dtype(candle_core::DType::F64)?.to_vec1::<f64>()? {
            hasher.update(x.to_le_bytes());
        }
    }
    Ok(hex(&hasher.finalize()))
}

/// [`save_tensors`] with the tensors' checksum stored beside them in the same file, which
/// [`load_sealed_tensors`] checks: a file damaged in place is refused, not resumed from.
pub fn save_sealed_tensors(path: &Path, tensors: &HashMap<String, Tensor>) -> Result<()> {
    let digest = tensors_sha256(tensors)?.into_bytes();
    let n = digest.len();
    let mut sealed = tensors.clone();
    sealed.insert(SEAL_KEY.into(), Tensor::from_vec(digest, n, &Device::Cpu)?);
    save_tensors(path, &sealed)
}

/// [`load_tensors`] of a file written by [`save_sealed_tensors`], refused unless its
/// tensors still match their checksum. A file without one (written before the checksum
/// existed) loads unchecked.
pub fn load_sealed_tensors(path: &Path) -> Result<HashMap<String, Tensor>> {
    let mut tensors = load_tensors(path)?;
    if let Some(seal) = tensors.remove(SEAL_KEY) {
        let recorded = String::from_utf8(seal.to_dtype(candle_core::DType::U8)?.to_vec1::<u8>()?).unwrap_or_default();
        let actual = tensors_sha256(&tensors)?;
        if actual != recorded {
            return Err(err(
                path,
                format!("is damaged: its contents no longer match the checksum written with them (SHA-256 {actual}, recorded {recorded}); remove it to train from the start"),
            ));
        }
    }
    Ok(tensors)
}

pub fn load_tensors(path: &Path) -> Result<HashMap<String, Tensor>> {
    match fs::metadata(path) {
        Err(_) => return Err(err(path, "no such file")),
        Ok(m) if !m.is_file() => return Err(err(path, "is not a regular file (a folder, a device or a pipe)")),
        Ok(_) => {}
    }
    check_weights_file(path)?;
    candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| err(path, format!("corrupt weights file: {e}")))
}

/// Copies saved values into existing parameters, checking names and shapes.
pub fn restore_vars(path: &Path, vars: &[(String, candle_core::Var)], saved: &HashMap<String, Tensor>) -> Result<()> {
    for (name, var) in vars {
        let t = saved
            .get(name)
            .ok_or_else(|| err(path, format!("weights lack `{name}`")))?;
        if t.dims() != var.dims() {
            return Err(err(
                path,
                format!(
                    "`{name}` has shape {:?} but the network expects {:?} (a checkpoint for another env or config?)",
                    t.dims(),
                    var.dims()
                ),
            ));
        }
        let t = t.to_dtype(var.dtype())?;
        // A NaN or infinite weight would surface much later as a NaN action, naming
        // neither file nor learner.
        let finite = t
            .flatten_all()?
            .to_dtype(candle_core::DType::F64)?
            .to_vec1::<f64>()?
            .iter()
            .all(|x| x.is_finite());
        if !finite {
            return Err(err(
                path,
                format!("`{name}` holds NaN or infinite values; the file is damaged"),
            ));
        }
        var.set(&t)?;
    }
    Ok(())
}

/// `T` from JSON `text`, refusing keys that `T` does not have (a typo'd key would otherwise
/// be ignored and its default used): the first unknown key is named with its path.
pub fn from_json_strict<T: DeserializeOwned>(text: &str) -> std::result::Result<T, String> {
    let mut unknown: Option<String> = None;
    let mut de = serde_json::Deserializer::from_str(text);
    let value: T = serde_ignored::deserialize(&mut de, |path| {
        unknown.get_or_insert_with(|| path.to_string());
    })
    .map_err(|e| short(&e.to_string()))?;
    de.end().map_err(|e| short(&e.to_string()))?;
    match unknown {
        Some(key) => Err(format!(
            "unknown key `{}` (a typo?); remove it or spell it as the preset's budget does",
            short(&key)
        )),
        None => Ok(value),
    }
}

/// `text` cut to a length one line of an error can carry (a 10 MB string in a file would
/// otherwise be echoed whole).
fn short(text: &str) -> String {
    const MAX: usize = 200;
    match text.char_indices().nth(MAX) {
        Some((cut, _)) => format!("{}…", &text[..cut]),
        None => text.to_string(),
    }
}
