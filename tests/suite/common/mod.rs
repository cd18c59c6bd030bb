//! Helpers shared by the integration tests.
#![allow(dead_code)]

pub mod fuzz_checks;

use std::path::PathBuf;

use tether::factors::ResidualConvention;
use tether::io::{self, Dataset, LoadOptions};
use tether::pipeline;
use tether::pipeline::Problem;

/// Set (to anything) by `.ci/run` when `../shared/datasets` is present: a test that would skip
/// for want of a shared file then fails instead.
pub const REQUIRE_SHARED_DATASETS: &str = "TETHER_REQUIRE_SHARED_DATASETS";

/// `../shared/datasets/<rel>` if it is there. Otherwise the test is skipped: `None`, and a line
/// on the process's own stderr (written past the test harness's capture, so the skip shows in
/// `cargo test`'s output even when the test reports `ok`). A file missing from a folder that is
/// present, or any skip under [`REQUIRE_SHARED_DATASETS`], fails the test instead.
pub fn shared_dataset(rel: &str) -> Option<PathBuf> {
    let folder = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/datasets");
    let path = folder.join(rel);
    if path.exists() {
        return Some(path);
    }
    assert!(
        !folder.exists(),
        "{} is missing from the shared datasets folder",
        path.display()
    );
    assert!(
        std::env::var_os(REQUIRE_SHARED_DATASETS).is_none(),
        "{REQUIRE_SHARED_DATASETS} is set but {} is absent",
        folder.display()
    );
    use std::io::Write;
    // Not `eprintln!`: the harness captures that for passing tests.
    let _ = writeln!(
        std::io::stderr(),
        "SKIPPED (shared data absent): {} needs {}",
        std::thread::current().name().unwrap_or("a test"),
        path.display()
    );
    None
}

pub fn load(path: &std::path::Path) -> Dataset {
    io::load(path, &LoadOptions::default())
        .unwrap_or_else(|e| panic!("{e}"))
        .0
}

pub fn problem(dataset: &Dataset, convention: ResidualConvention) -> Problem {
    pipeline::build_problem(dataset, convention).expect("problem")
}

pub fn relative_difference(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-300)
}

/// Gauss-Newton run to machine precision, to compare an estimate with "the" batch optimum.
pub fn tight_gauss_newton() -> tether::solve::Options {
    tether::solve::Options {
        algorithm: tether::solve::Algorithm::GaussNewton,
        max_iterations: 50,
        function_tolerance: 1e-16,
        gradient_tolerance: 1e-12,
        step_tolerance: 1e-13,
        ..tether::solve::Options::default()
    }
}

/// The average robot-pose NEES at each of `checkpoints` over the runs `world(seed)` for
/// `seeds`, estimated by `estimate`, with the 95 % band of that average.
pub fn average_pose_nees(
    seeds: std::ops::Range<u64>,
    checkpoints: &[usize],
    world: impl Fn(u64) -> tether::sim::SimConfig,
    estimate: impl Fn(&tether::sim::SimRun) -> tether::filter::FilterTrace,
) -> (Vec<f64>, (f64, f64)) {
    let runs = seeds.end - seeds.start;
    let mut sums = vec![0.0; checkpoints.len()];
    for seed in seeds {
        let run = tether::sim::simulate(&world(seed));
        let trace = estimate(&run);
        for (c, &t) in checkpoints.iter().enumerate() {
            sums[c] += tether::eval::pose_nees(
                &trace.poses[t],
                &trace.pose_covariances[t],
                &run.true_poses[t],
            )
            .expect("a positive definite pose covariance");
        }
    }
    let band = tether::eval::average_chi_square_band(3.0, runs as usize);
    (sums.iter().map(|s| s / runs as f64).collect(), band)
}

/// A fresh scratch folder for the test `name` (emptied if a previous run left it).
pub fn scratch_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tether-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a scratch folder");
    dir
}

/// Runs the `tether` binary with `args` and returns its output, failing the test (with its
/// stderr) when it does not succeed.
pub fn tether_ok<I, S>(args: I) -> std::process::Output
where
    I: IntoIterator<Item = S>,
    S: AsRef<std::ffi::OsStr>,
{
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_tether"))
        .args(args)
        .output()
        .expect("the tether binary runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// The shipped manhattan1000 with `fraction` false loop closures (`seed`) written to
/// `dir/corrupted.g2o`: the file, the dataset, the number of real edges (the planted ones are
/// the edges after them) and the number planted.
pub fn corrupted_manhattan1000(
    dir: &std::path::Path,
    fraction: f64,
    seed: u64,
) -> (PathBuf, Dataset, usize, usize) {
    let mut dataset =
        load(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("datasets/manhattan1000.g2o"));
    let real = dataset.edges.len();
    let added = tether::sim::add_false_loop_closures(&mut dataset, fraction, seed);
    let path = dir.join("corrupted.g2o");
    io::save(&path, &dataset, None, io::Format::G2o).expect("the corrupted graph is written");
    (path, dataset, real, added)
}
