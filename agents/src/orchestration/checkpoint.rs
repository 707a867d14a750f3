//! Checkpoint files: safetensors weights and JSON metadata, always written to a temporary
//! name and renamed, so that a killed process never leaves a half-written file.

use crate::{AgentError, Result};
use candle_core::{Device, Tensor};
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

fn err(path: &Path, detail: impl std::fmt::Display) -> AgentError {
    AgentError::Checkpoint {
        path: path.display().to_string(),
        detail: detail.to_string(),
    }
}

/// `<name>.tmp<PID>` beside `path`, with `.<extension>` after it for writers that choose
/// the format by the file's extension.
fn temp_path(path: &Path, extension: Option<&str>) -> PathBuf {
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(format!(".tmp{}", std::process::id()));
    if let Some(extension) = extension {
        name.push(format!(".{extension}"));
    }
    path.with_file_name(name)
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
/// (ending in `.<extension>` when given), which is then renamed to `path`; on any failure
/// the temporary file is removed and `path` is left as it was.
pub fn write_via<E: std::fmt::Display>(
    path: &Path,
    extension: Option<&str>,
    write: impl FnOnce(&Path) -> std::result::Result<(), E>,
) -> Result<()> {
    check_replaceable(path)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        fs::create_dir_all(dir).map_err(|e| err(dir, format!("cannot create folder: {e}")))?;
    }
    let tmp = temp_path(path, extension);
    write(&tmp)
        .map_err(|e| e.to_string())
        .and_then(|()| fs::rename(&tmp, path).map_err(|e| e.to_string()))
        .map_err(|e| {
            let _ = fs::remove_file(&tmp);
            err(path, format!("cannot write: {e}"))
        })
}

/// Writes `bytes` to `path` atomically ([`write_via`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_via(path, None, |tmp| fs::write(tmp, bytes))
}

pub fn save_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(|e| err(path, e))?;
    write_atomic(path, text.as_bytes())
}

pub fn load_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = fs::read_to_string(path).map_err(|e| err(path, format!("cannot read: {e}")))?;
    serde_json::from_str(&text).map_err(|e| err(path, format!("corrupt or incompatible metadata: {e}")))
}

pub fn save_tensors(path: &Path, tensors: &HashMap<String, Tensor>) -> Result<()> {
    write_via(path, None, |tmp| candle_core::safetensors::save(tensors, tmp))
}

pub fn load_tensors(path: &Path) -> Result<HashMap<String, Tensor>> {
    if !path.is_file() {
        return Err(err(path, "no such file"));
    }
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
