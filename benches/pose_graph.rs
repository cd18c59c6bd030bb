//! Pose-graph optimisation benches: reading a file and a full Gauss-Newton / LM solve from the
//! file's guess, on the generated datasets in datasets/ and (when present) the public ones in
//! ../shared/datasets, and landmark elimination against the full factorisation on generated
//! landmark graphs. Run with `cargo bench --bench pose_graph` (`-- elimination` for the last).

/// The CLI's allocator (`Cargo.toml`), so that a sample's solve finds the previous sample's
/// freed memory as a program's second solve would. With glibc's malloc the heap was often
/// trimmed between `schur` samples (`strace -e brk`: 18 shrinks of up to 70 MB in a 3-s run),
/// which then faulted their ~50 MB in again; `full`'s heap shrank 3 times, by at most 5 MB.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Duration;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use tether::factors::ResidualConvention;
use tether::io::{self, LoadOptions};
use tether::linear::{Elimination, Factorisation, Ordering, OrderingMemory};
use tether::pipeline;
use tether::solve::{Algorithm, Options, Solver, optimize};

/// (name, path relative to the repository, residual convention).
const DATASETS: &[(&str, &str, ResidualConvention)] = &[
    (
        "manhattan1000",
        "datasets/manhattan1000.g2o",
        ResidualConvention::G2o,
    ),
    (
        "sphere400",
        "datasets/sphere400.g2o",
        ResidualConvention::G2o,
    ),
    (
        "intel_sesync",
        "../shared/datasets/se-sync/intel.g2o",
        ResidualConvention::G2o,
    ),
    (
        "M3500",
        "../shared/datasets/carlone/input_M3500_g2o.g2o",
        ResidualConvention::G2o,
    ),
    (
        "city10000",
        "../shared/datasets/se-sync/city10000.g2o",
        ResidualConvention::G2o,
    ),
    (
        "sphere2500_g2o",
        "../shared/datasets/se-sync/sphere2500.g2o",
        ResidualConvention::G2o,
    ),
    (
        "sphere2500_lie",
        "../shared/datasets/se-sync/sphere2500.g2o",
        ResidualConvention::Lie,
    ),
];

fn available() -> Vec<(&'static str, PathBuf, ResidualConvention)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    DATASETS
        .iter()
        .filter_map(|&(name, rel, conv)| {
            let path = root.join(rel);
            if path.exists() {
                Some((name, path, conv))
            } else {
                eprintln!("skipping {name}: {} is absent", path.display());
                None
            }
        })
        .collect()
}

fn bench_load(c: &mut Criterion) {
    let mut group = c.benchmark_group("load");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(3));
    for (name, path, _) in available() {
        group.bench_function(name, |b| {
            b.iter(|| io::load(&path, &LoadOptions::default()).expect("load"))
        });
    }
    group.finish();
}

fn bench_optimize(c: &mut Criterion) {
    let mut group = c.benchmark_group("optimize");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(5));
    for (name, path, conv) in available() {
        let (dataset, _) = io::load(&path, &LoadOptions::default()).expect("load");
        let problem = pipeline::build_problem(&dataset, conv).expect("problem");
        for algorithm in [Algorithm::GaussNewton, Algorithm::LevenbergMarquardt] {
            let options = Options {
                algorithm,
                ..Options::default()
            };
            let label = format!(
                "{name}/{}",
                if algorithm == Algorithm::GaussNewton {
                    "gn"
                } else {
                    "lm"
                }
            );
            group.bench_function(label, |b| {
                b.iter_batched(
                    || problem.values.clone(),
                    |mut values| {
                        optimize(&problem.graph, &mut values, &problem.fixed, &options)
                            .expect("solve")
                    },
                    BatchSize::LargeInput,
                )
            });
        }
    }
    group.finish();
}

/// Landmark elimination against the full factorisation, LM from the initial guess: a
/// bundle-adjustment-like graph (300 SE(3) poses, 20 000 points seen three times each), where
/// elimination shrinks the factor 44×, and a 2D simulated run with many landmarks seen from few
/// poses (3000 landmarks, 300 steps, 2 m range), where the two are close.
fn bench_elimination(c: &mut Criterion) {
    let mut group = c.benchmark_group("elimination");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(8));
    let tracks = pipeline::build_problem(
        &tether::sim::generate_point_tracks(300, 20_000, 3, 1),
        ResidualConvention::G2o,
    )
    .expect("problem");
    let run = tether::sim::simulate(&tether::sim::SimConfig {
        landmarks: 3000,
        steps: 300,
        max_range: 2.0,
        seed: 7,
        ..tether::sim::SimConfig::default()
    });
    let sim = tether::sim::factor_graph_from_run(&run);
    let problems = [
        (
            "point_tracks_300x20000",
            &tracks.graph,
            &tracks.values,
            &tracks.fixed,
        ),
        ("sim2d_3000_landmarks", &sim.graph, &sim.values, &sim.fixed),
    ];
    for (name, graph, values, fixed) in problems {
        // `full_faer`: the full system by faer's scalar supernodal Cholesky, the kind of
        // factorisation peers' full solves use, beside the block factorisation `auto` picks.
        // `schur_2_threads`: the reduction split over two threads (the others run on one).
        // Every sample is a first solve, as one `tether optimize` is: the ordering chosen by
        // the sample before is forgotten (outside the timing). `full_ordering_remembered`
        // keeps it, as a second solve of the same graph in one process would.
        let two = tether::linear::available_cores().min(2);
        for (label, elimination, factorisation, threads, forget) in [
            ("full", Elimination::Off, Factorisation::Auto, 1, true),
            (
                "full_ordering_remembered",
                Elimination::Off,
                Factorisation::Auto,
                1,
                false,
            ),
            ("full_faer", Elimination::Off, Factorisation::Faer, 1, true),
            ("schur", Elimination::On, Factorisation::Auto, 1, true),
            (
                "schur_2_threads",
                Elimination::On,
                Factorisation::Auto,
                two,
                true,
            ),
        ] {
            let options = Options {
                elimination,
                factorisation,
                threads,
                ..Options::default()
            };
            // `forget`: every sample orders the graph anew; otherwise the samples share the
            // first one's ordering, as the solves of one `tether optimize` do.
            let memory = OrderingMemory::new();
            let memory = (!forget).then_some(&memory);
            group.bench_function(format!("{name}/{label}"), |b| {
                b.iter_batched(
                    || values.clone(),
                    |mut v| solve_remembering(graph, &mut v, fixed, &options, memory),
                    BatchSize::LargeInput,
                )
            });
        }
    }
    group.finish();
}

/// The scale group: a 1e5-pose Manhattan graph (`tether generate manhattan --poses 100000`),
/// its chordal start (`--init chordal`; after the first sample the ordering choice is
/// remembered, as it is within one `tether optimize`), and LM from that start under each
/// ordering; the 1e6 case is `benches/million.sh`.
fn bench_scale(c: &mut Criterion) {
    let mut group = c.benchmark_group("scale");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(20));
    // Built on first use: criterion calls a routine only when its name passes the filter, so
    // `cargo bench -- elimination` does not generate the graph and its chordal start.
    let graph = std::cell::OnceCell::new();
    let graph = || {
        graph.get_or_init(|| {
            let dataset = tether::sim::generate_pose_graph(
                tether::sim::PoseGraphWorld::Manhattan,
                100_000,
                1,
            );
            let problem =
                pipeline::build_problem(&dataset, ResidualConvention::G2o).expect("problem");
            (dataset, problem)
        })
    };
    let start = std::cell::OnceCell::new();
    let start = || {
        start.get_or_init(|| {
            let (dataset, problem) = graph();
            tether::pipeline::chordal_start(dataset, problem).expect("chordal")
        })
    };
    group.bench_function("manhattan_1e5/chordal_init", |b| {
        let (dataset, problem) = graph();
        b.iter(|| tether::pipeline::chordal_start(dataset, problem).expect("chordal"))
    });
    for ordering in [Ordering::Auto, Ordering::Amd, Ordering::NestedDissection] {
        let options = Options {
            ordering,
            ..Options::default()
        };
        group.bench_function(format!("manhattan_1e5/lm_{ordering:?}"), |b| {
            let (_, problem) = graph();
            b.iter_batched(
                || start().clone(),
                |mut values| {
                    let memory = Some(&problem.orderings);
                    solve_remembering(
                        &problem.graph,
                        &mut values,
                        &problem.fixed,
                        &options,
                        memory,
                    )
                },
                BatchSize::LargeInput,
            )
        });
    }
    group.finish();
}

/// One solve whose ordering comes from `memory` when it has seen the graph.
fn solve_remembering(
    graph: &tether::graph::FactorGraph,
    values: &mut tether::graph::Values,
    fixed: &[tether::graph::Key],
    options: &Options,
    memory: Option<&OrderingMemory>,
) -> tether::solve::Summary {
    Solver::remembering(graph, values, fixed, options, memory)
        .and_then(|mut s| s.solve(graph, values, options, &mut |_| ControlFlow::Continue(())))
        .expect("solve")
}

criterion_group!(
    benches,
    bench_load,
    bench_optimize,
    bench_elimination,
    bench_scale
);
criterion_main!(benches);
