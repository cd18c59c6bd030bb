//! Lazy against proactive SLAM as the map grows: the cost of one EKF-SLAM step and one SEIF
//! step with N landmarks in the state, and the total cost of batch GraphSLAM on the same run,
//! for N = 50 … 2000. Run with `cargo bench --bench lazy_vs_proactive`; afterwards the table is
//! printed and `target/lazy_vs_proactive.svg` is drawn from criterion's estimates.
//!
//! The worlds keep the sensing constant while the map grows: landmarks along a single loop
//! (corridor layout), 4 steps per landmark, so every step sees about the same number of them.
//! SEIF's state is the one it reaches at the end of the run. EKF-SLAM's cost per step depends
//! only on the size of its dense state, not on the values in it, so its state with all N
//! landmarks is set up directly (true positions, Σ = 0.01 I) instead of by running a
//! quadratic-cost filter over thousands of steps; the step timed is the run's last one.

use std::path::Path;
use std::time::Duration;

use criterion::{BatchSize, BenchmarkId, Criterion};
use nalgebra::{DMatrix, DVector};
use tether::filter::{
    Correspondence, EkfSlam, SEIF_INITIAL_VARIANCE, Seif, SeifOptions, advance, observations,
    run_steps, simulated_steps,
};
use tether::graph_slam::{GraphSlamOptions, graph_slam};
use tether::io::{Chart, write_chart};
use tether::sim::{LandmarkLayout, SimConfig, SimRun, TrajectoryShape, simulate};

const LANDMARKS: [usize; 6] = [50, 100, 200, 500, 1000, 2000];
const STEPS_PER_LANDMARK: usize = 4;

fn world(landmarks: usize) -> SimRun {
    let steps = STEPS_PER_LANDMARK * landmarks;
    let config = SimConfig {
        landmarks,
        steps,
        seed: 7,
        layout: LandmarkLayout::Corridor,
        trajectory: TrajectoryShape::Loop,
        ..SimConfig::default()
    };
    // One lap: circumference = path length.
    let size = steps as f64 * config.speed * config.dt / std::f64::consts::TAU;
    simulate(&SimConfig { size, ..config })
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("lazy_vs_proactive");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    for n in LANDMARKS {
        let run = world(n);
        let steps = simulated_steps(&run);
        let (last, before) = steps.split_last().expect("a run has steps");
        let observed = observations(last, true);
        let noise = run.config.measurement_noise;

        let prior = nalgebra::Matrix3::identity() * SEIF_INITIAL_VARIANCE;
        let mut seif = Seif::new(&run.true_poses[0], &prior, noise, SeifOptions::default())
            .expect("invertible prior");
        run_steps(&mut seif, true, before);
        group.bench_function(BenchmarkId::new("seif_step", n), |b| {
            b.iter_batched(
                || seif.clone(),
                // Returned, so that criterion drops the state outside the timed region.
                |mut s| {
                    advance(&mut s, &last.motion, &observed);
                    s
                },
                BatchSize::LargeInput,
            )
        });

        let pose = run.true_poses[run.steps.len() - 1].to_vector();
        let mean = DVector::from_iterator(
            3 + 2 * n,
            pose.iter()
                .copied()
                .chain(run.landmarks.iter().flat_map(|m| m.iter().copied())),
        );
        let dim = mean.len();
        let ids: Vec<usize> = (0..n).collect();
        let ekf = EkfSlam::from_gaussian(
            mean,
            DMatrix::identity(dim, dim) * 0.01,
            &ids,
            noise,
            Correspondence::Known,
        );
        group.bench_function(BenchmarkId::new("ekf_step", n), |b| {
            b.iter_batched(
                || ekf.clone(),
                |mut e| {
                    advance(&mut e, &last.motion, &observed);
                    e
                },
                BatchSize::LargeInput,
            )
        });

        let options = GraphSlamOptions {
            pose_covariances: false,
            ..GraphSlamOptions::default()
        };
        group.bench_function(BenchmarkId::new("graph_slam_batch", n), |b| {
            b.iter(|| graph_slam(&run, &options).expect("the run's graph solves"))
        });
    }
    group.finish();
}

/// Criterion's mean estimate (seconds) of one bench, if it ran.
fn estimate(root: &Path, function: &str, n: usize) -> Option<f64> {
    let path = root
        .join("lazy_vs_proactive")
        .join(function)
        .join(n.to_string())
        .join("new/estimates.json");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()?;
    Some(json["mean"]["point_estimate"].as_f64()? * 1e-9)
}

/// The table and the chart from criterion's estimates.
fn summarise() {
    let target = Path::new(env!("CARGO_MANIFEST_DIR")).join("target");
    let root = target.join("criterion");
    println!(
        "\n| landmarks | EKF-SLAM step [ms] | SEIF step [ms] | EKF / SEIF | GraphSLAM batch [s] | steps |"
    );
    println!("|---:|---:|---:|---:|---:|---:|");
    let mut lines: Vec<(String, String, Vec<[f64; 2]>)> = vec![
        ("EKF-SLAM step".into(), "#1f77b4".into(), vec![]),
        ("SEIF step".into(), "#d62728".into(), vec![]),
        ("GraphSLAM batch".into(), "#2ca02c".into(), vec![]),
    ];
    for n in LANDMARKS {
        let (Some(ekf), Some(seif), Some(graph)) = (
            estimate(&root, "ekf_step", n),
            estimate(&root, "seif_step", n),
            estimate(&root, "graph_slam_batch", n),
        ) else {
            continue;
        };
        println!(
            "| {n} | {:.3} | {:.4} | {:.0} | {:.3} | {} |",
            ekf * 1e3,
            seif * 1e3,
            ekf / seif,
            graph,
            STEPS_PER_LANDMARK * n
        );
        for (line, v) in lines.iter_mut().zip([ekf, seif, graph]) {
            line.2.push([n as f64, v]);
        }
    }
    let chart = Chart {
        title: "lazy vs proactive: seconds against landmarks (log-log)".into(),
        x_label: "landmarks in the map".into(),
        y_label: "seconds".into(),
        log_log: true,
        lines,
    };
    let path = target.join("lazy_vs_proactive.svg");
    if let Err(e) = write_chart(&path, &chart) {
        eprintln!("{}: {e}", path.display());
    }
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    bench(&mut c);
    c.final_summary();
    summarise();
}
