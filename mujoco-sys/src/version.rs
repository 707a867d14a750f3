//! The library loaded at runtime must be the one whose headers generated the bindings:
//! the struct layouts in [`crate::ffi`] are only valid for that version.

use crate::{ffi, MjError};
use std::sync::OnceLock;

/// The MuJoCo version of the headers the bindings were generated from (222 for 2.2.2).
pub const HEADER_VERSION: i32 = ffi::mjVERSION_HEADER as i32;

/// Pure check: does the library version match the header version?
pub fn check_version(header: i32, library: i32) -> Result<(), MjError> {
    if header == library {
        Ok(())
    } else {
        Err(MjError::VersionMismatch { header, library })
    }
}

/// Checks the loaded library once per process and installs MuJoCo's error and warning
/// hooks. Every entry point of the safe layer calls this first.
pub fn ensure_version() -> Result<(), MjError> {
    static CHECKED: OnceLock<Result<(), MjError>> = OnceLock::new();
    CHECKED
        .get_or_init(|| {
            // SAFETY: mj_version takes no arguments and only returns a constant.
            let library = unsafe { ffi::mj_version() };
            check_version(HEADER_VERSION, library)?;
            crate::model::install_hooks();
            Ok(())
        })
        .clone()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matching_versions_pass() {
        assert_eq!(check_version(222, 222), Ok(()));
    }

    #[test]
    fn mismatched_versions_are_refused_with_both_numbers() {
        let err = check_version(222, 310).unwrap_err();
        assert_eq!(
            err,
            MjError::VersionMismatch {
                header: 222,
                library: 310
            }
        );
        let text = err.to_string();
        assert!(text.contains("222") && text.contains("310"), "{text}");
    }

    #[test]
    fn installed_library_matches_headers() {
        assert_eq!(HEADER_VERSION, 222);
        ensure_version().expect("system MuJoCo must match its headers");
    }
}
