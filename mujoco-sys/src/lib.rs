//! MuJoCo 2.2.2 for Rust: raw FFI in [`ffi`] and a small safe layer ([`Model`], [`Data`]).
//!
//! This is the only crate of the workspace that contains `unsafe`. The safe layer keeps
//! three promises: a `Model` is immutable after loading (so it is shared across threads),
//! each `Data` belongs to exactly one `Model` (it holds an `Arc` to it), and every slice
//! handed out has the length MuJoCo allocated for it.

pub mod ffi;
mod model;
mod version;

pub use model::{ensure_version, Data, GeomType, Model, Warning};
pub use version::{check_version, HEADER_VERSION};

/// Everything that can go wrong when talking to MuJoCo.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum MjError {
    #[error("MuJoCo could not load the model: {0}")]
    Load(String),
    #[error(
        "MuJoCo library version {library} does not match the headers this program was built with \
         ({header}); install libmujoco-dev 2.2.2 or rebuild against the installed version"
    )]
    VersionMismatch { header: i32, library: i32 },
    #[error("unknown {kind} name `{name}` in the model")]
    UnknownName { kind: &'static str, name: String },
}
