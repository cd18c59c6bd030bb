//! Build script: with feature `sdp`, link the system OpenBLAS (BLAS and LAPACK for clarabel's
//! PSD cone), or stop with the package to install. Without it, nothing.

use std::path::Path;

fn main() {
    println!("cargo:rerun-if-changed=src/build.rs");
    println!("cargo:rerun-if-env-changed=OPENBLAS_LIB_DIR");
    if std::env::var_os("CARGO_FEATURE_SDP").is_none() {
        return;
    }
    let mut dirs: Vec<String> = std::env::var("OPENBLAS_LIB_DIR").into_iter().collect();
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
    let found = dirs.iter().find(|dir| {
        ["libopenblas.so", "libopenblas.dylib", "libopenblas.a"]
            .iter()
            .any(|name| Path::new(dir).join(name).exists())
    });
    let Some(dir) = found else {
        eprintln!(
            "error: feature `sdp` needs a system OpenBLAS (BLAS and LAPACK for clarabel's PSD cone), \
             and none was found in {}.\n       On Debian or Ubuntu: apt-get install libopenblas-dev \
             (or set OPENBLAS_LIB_DIR to the directory holding libopenblas).",
            dirs.join(", ")
        );
        std::process::exit(1);
    };
    println!("cargo:rustc-link-search=native={dir}");
    println!("cargo:rustc-link-lib=openblas");
}
