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

fn temp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(format!(".tmp{}", std::process::id()));
    path.with_file_name(name)
}

/// Writes `bytes` to `path` atomically (temporary file in the same folder, then rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        fs::create_dir_all(dir).map_err(|e| err(dir, format!("cannot create folder: {e}")))?;
    }
    let tmp = temp_path(path);
    fs::write(&tmp, bytes).map_err(|e| err(path, format!("cannot write: {e}")))?;
    fs::rename(&tmp, path).map_err(|e| {
        let _ = fs::remove_file(&tmp);
        err(path, format!("cannot rename into place: {e}"))
    })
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
    let tmp = temp_path(path);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        fs::create_dir_all(dir).map_err(|e| err(dir, format!("cannot create folder: {e}")))?;
    }
    candle_core::safetensors::save(tensors, &tmp).map_err(|e| err(path, format!("cannot write: {e}")))?;
    fs::rename(&tmp, path).map_err(|e| {
        let _ = fs::remove_file(&tmp);
        err(path, format!("cannot rename into place: {e}"))
    })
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
        var.set(&t.to_dtype(var.dtype())?)?;
    }
    Ok(())
}
