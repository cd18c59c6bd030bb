//! Incremental smoothing benches: a whole file streamed pose by pose through the smoother (the
//! replay protocol of `tether replay`), on the shipped datasets and, when present, public ones,
//! and a batch re-solve of the same final graph for scale. Run with
//! `cargo bench --bench incremental`; `python3 benches/compare_isam2.py FILE...` times the same
//! protocol beside GTSAM's ISAM2.

use std::path::{Path, PathBuf};
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use tether::factors::ResidualConvention;
use tether::incremental::{Smoother, SmootherOptions};
use tether::io::{self, Dataset, LoadOptions};
use tether::pipeline;
use tether::pipeline::Replay;
use tether::solve::{Options, optimize};

/// (name, path relative to the repository, residual convention).
const DATASETS: &[(&str, &str, ResidualConvention)] = &[
    (
        "manhattan1000",
        "datasets/manhattan1000.g2o",
        ResidualConvention::Lie,
    ),
    (
        "sphere400",
        "datasets/sphere400.g2o",
        ResidualConvention::Lie,
    ),
    (
        "intel_sesync",
        "../shared/datasets/se-sync/intel.g2o",
        ResidualConvention::Lie,
    ),
    (
        "M3500",
        "../shared/datasets/carlone/input_M3500_g2o.g2o",
        ResidualConvention::Lie,
    ),
];

fn load(rel: &str) -> Option<Dataset> {
    let path: PathBuf = Path::new(env!("CARGO_MANIFEST_DIR")).join(rel);
    if !path.exists() {
        eprintln!("skipped: {} is absent", path.display());
        return None;
    }
    Some(
        io::load(&path, &LoadOptions::default())
            .expect("dataset loads")
            .0,
    )
}

/// Streams the whole dataset; returns the final chi2 so the work cannot be optimised away.
fn replay(dataset: &Dataset, convention: ResidualConvention) -> f64 {
    let replay = Replay::new(dataset, convention).expect("replayable");
    let mut smoother = Smoother::new(SmootherOptions::default());
    replay.stream(&mut smoother).expect("streams");
    smoother.chi2().expect("finite")
}

fn benches(c: &mut Criterion) {
    let mut group = c.benchmark_group("incremental");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(10));
    for &(name, rel, convention) in DATASETS {
        let Some(dataset) = load(rel) else { continue };
        group.bench_function(format!("replay/{name}"), |b| {
            b.iter(|| replay(&dataset, convention))
        });
        let problem = pipeline::build_problem(&dataset, convention).expect("problem");
        group.bench_function(format!("batch/{name}"), |b| {
            b.iter(|| {
                let mut values = problem.values.clone();
                optimize(
                    &problem.graph,
                    &mut values,
                    &problem.fixed,
                    &Options::default(),
                )
                .expect("solves")
                .final_chi2
            })
        });
    }
    group.finish();
}

criterion_group!(incremental, benches);
criterion_main!(incremental);
