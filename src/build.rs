//! Build script: with feature `sdp`, link the system OpenBLAS (BLAS and LAPACK for clarabel's
//! PSD cone), or stop with the package to install. Without it, nothing.
//! (`tests/build_script.rs` runs [`openblas_dir`] as a module.)

use std::path::Path;

/// The directories searched for libopenblas: `OPENBLAS_LIB_DIR` (if set) first, then the
/// usual system ones.
pub fn search_dirs(openblas_lib_dir: Option<String>) -> Vec<String> {
    let mut dirs: Vec<String> = openblas_lib_dir.into_iter().collect();
    dirs.extend(
        [
            "/usr/lib/x86_64-linux-gnu",
            "/usr/lib/aarch64-linux-gnu",
            "/usr/lib64",
            "/usr/lib",
            "/usr/local/lib",
            "/opt/homebrew/opt/openblas/lib",
        ]
        .map(String::from),
    );
    dirs
}

/// The first of `dirs` holding libopenblas, or the build error: what is missing, where it was
/// looked for, and the package to install.
pub fn openblas_dir(dirs: &[String]) -> Result<&str, String> {
    dirs.iter()
        .find(|dir| {
            ["libopenblas.so", "libopenblas.dylib", "libopenblas.a"]
                .iter()
                .any(|name| Path::new(dir).join(name).exists())
        })
        .map(String::as_str)
        .ok_or_else(|| {
            format!(
                "error: feature `sdp` needs a system OpenBLAS (BLAS and LAPACK for clarabel's PSD \
                 cone), and none was found in {}.\n       On Debian or Ubuntu: apt-get install \
                 libopenblas-dev (or set OPENBLAS_LIB_DIR to the directory holding libopenblas).",
                dirs.join(", ")
            )
        })
}

fn main() {
    println!("cargo:rerun-if-changed=src/build.rs");
    println!("cargo:rerun-if-env-changed=OPENBLAS_LIB_DIR");
    if std::env::var_os("CARGO_FEATURE_SDP").is_none() {
        return;
    }
    let dirs = search_dirs(std::env::var("OPENBLAS_LIB_DIR").ok());
    match openblas_dir(&dirs) {
        Ok(dir) => {
            println!("cargo:rustc-link-search=native={dir}");
            println!("cargo:rustc-link-lib=openblas");
        }
        Err(message) => {
            eprintln!("{message}");
            std::process::exit(1);
        }
    }
}
