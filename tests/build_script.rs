//! The build script's OpenBLAS search for feature `sdp` (`src/build.rs`, included as a module):
//! without the library the build stops with a message naming the Debian package; a directory
//! holding it, `OPENBLAS_LIB_DIR`'s first, is the one linked.

#[allow(dead_code)] // `main` is the build script's entry point, not called here.
#[path = "../src/build.rs"]
mod build_script;

use build_script::{openblas_dir, search_dirs};

#[test]
fn missing_openblas_stops_the_build_naming_the_package() {
    let dir = std::env::temp_dir().join(format!("tether-openblas-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let dirs = vec![dir.display().to_string()];
    let message = openblas_dir(&dirs).unwrap_err();
    assert!(
        message.contains("apt-get install libopenblas-dev") && message.contains("OPENBLAS_LIB_DIR"),
        "{message}"
    );
    assert!(
        message.contains(&dirs[0]),
        "names where it looked: {message}"
    );

    std::fs::write(dir.join("libopenblas.so"), b"").unwrap();
    assert_eq!(openblas_dir(&dirs), Ok(dirs[0].as_str()));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn openblas_lib_dir_is_searched_first() {
    let dirs = search_dirs(Some("/opt/blas".into()));
    assert_eq!(dirs[0], "/opt/blas");
    assert!(dirs.iter().any(|d| d == "/usr/lib/x86_64-linux-gnu"));
    assert_eq!(search_dirs(None).len(), dirs.len() - 1);
}
