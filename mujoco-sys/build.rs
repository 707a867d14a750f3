//! Generates the raw MuJoCo bindings from the system headers with bindgen.
//!
//! `MUJOCO_INCLUDE_DIR` is the folder that holds `mujoco/mujoco.h` (default `/usr/include`),
//! `MUJOCO_LIB_DIR` the folder that holds `libmujoco.so` (default: the linker's search path).

use std::env;
use std::path::PathBuf;
use std::process::exit;

const INSTALL_HINT: &str = "install Debian's MuJoCo 2.2.2 headers with `apt-get install libmujoco-dev libclang-dev` \
     (or point MUJOCO_INCLUDE_DIR / MUJOCO_LIB_DIR at another install)";

fn main() {
    println!("cargo:rerun-if-env-changed=MUJOCO_INCLUDE_DIR");
    println!("cargo:rerun-if-env-changed=MUJOCO_LIB_DIR");

    let include_dir = PathBuf::from(env::var("MUJOCO_INCLUDE_DIR").unwrap_or_else(|_| "/usr/include".into()));
    let header = include_dir.join("mujoco").join("mujoco.h");
    if !header.is_file() {
        fail(&format!("MuJoCo header {} not found: {INSTALL_HINT}", header.display()));
    }
    println!("cargo:rerun-if-changed={}", header.display());

    if let Ok(lib_dir) = env::var("MUJOCO_LIB_DIR") {
        println!("cargo:rustc-link-search=native={lib_dir}");
    }
    println!("cargo:rustc-link-lib=dylib=mujoco");

    let bindings = bindgen::Builder::default()
        .header(header.to_string_lossy())
        .clang_arg(format!("-I{}", include_dir.display()))
        // The engine API (`mj_*`), its types and constants, and the two global
        // error / warning hooks; the renderer and UI are not used.
        .allowlist_function("mj_.*")
        .allowlist_type("mjt.*|mjModel|mjData|mjVFS")
        .allowlist_var("mjVERSION_HEADER|mjMAX.*|mjN.*|mju_user_error|mju_user_warning")
        .prepend_enum_name(false)
        .derive_default(false)
        .layout_tests(false)
        .generate_comments(false)
        .generate();
    let bindings = match bindings {
        Ok(b) => b,
        Err(e) => fail(&format!(
            "bindgen could not read the MuJoCo headers ({e}): {INSTALL_HINT}"
        )),
    };
    let out = PathBuf::from(env::var("OUT_DIR").expect("cargo sets OUT_DIR")).join("bindings.rs");
    if let Err(e) = bindings.write_to_file(&out) {
        fail(&format!("cannot write {}: {e}", out.display()));
    }
}

/// One line on stderr, then a failing build: no panic trace from a build script.
fn fail(msg: &str) -> ! {
    eprintln!("error: {msg}");
    println!("cargo:warning={msg}");
    exit(1);
}
