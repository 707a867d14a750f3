//! The library loaded at runtime must be the one whose headers generated the bindings:
//! the struct layouts in [`crate::ffi`] are only valid for that version.

use crate::{ffi, MjError};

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
        crate::ensure_version().expect("system MuJoCo must match its headers");
    }
}
