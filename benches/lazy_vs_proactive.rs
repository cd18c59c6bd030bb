//! Lazy against proactive SLAM as the map grows: the cost of one EKF-SLAM step, one SEIF step
//! and one FastSLAM 2.0 step (100 particles) with N landmarks in the state, and the total cost
//! of batch GraphSLAM on the same run, for N = 50 … 2000; and FastSLAM's step against the
//! number of particles M = 10 … 1000 at N = 200; UKF-SLAM's step (cubic in the state) for
//! N ≤ 500. Run with `cargo bench --bench lazy_vs_proactive`; afterwards the table is
//! printed and `target/lazy_vs_proactive.svg` is drawn from criterion's estimates.
//!
//! The worlds keep the sensing constant while the map grows: landmarks along a single loop
//! (corridor layout), 4 steps per landmark, so every step sees about the same number of them.
//! SEIF's state is the one it reaches at the end of the run. EKF-SLAM's cost per step depends
//! only on the size of its dense state, not on the values in it, so its state with all N
//! landmarks is set up directly (true positions, Σ = 0.01 I) instead of by running a
//! quadratic-cost filter over thousands of steps; the step timed is the run's last one.
//! FastSLAM runs over the whole run (its maps are what the particles made of it, shared as
//! resampling left them); its memory per particle is printed beside the times.

use std::path::Path;
use std::time::Duration;

use criterion::{BatchSize, BenchmarkId, Criterion};
use nalgebra::{DMatrix, DVector};
use tether::experiments::graph_slam::{GraphSlamOptions, graph_slam};
use tether::filter::{
    Correspondence, EkfSlam, FastSlam, FastSlamOptions, FilterStep, OnlineSlam,
    SEIF_INITIAL_VARIANCE, Seif, SeifOptions, UkfSlam, UnscentedParams, advance, observations,
    run_steps, simulated_steps,
};
use tether::io::{Chart, write_chart};
use tether::sim::{LandmarkLayout, SimConfig, SimRun, TrajectoryShape, simulate};

const LANDMARKS: [usize; 6] = [50, 100, 200, 500, 1000, 2000];
const STEPS_PER_LANDMARK: usize = 4;
const PARTICLES: [usize; 3] = [10, 100, 1000];
/// UKF-SLAM's step is cubic in the state: benched on the smaller maps only.
const UKF_LANDMARKS: usize = 500;
/// The map size of the particle-count sweep.
const PARTICLE_SWEEP_LANDMARKS: usize = 200;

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

/// FastSLAM 2.0 with `particles` run over all steps but the last, the last step benched.
/// Returns the state's bytes per particle.
fn bench_fastslam(
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: &str,
    parameter: usize,
    run: &SimRun,
    particles: usize,
) -> usize {
    let steps = simulated_steps(run);
    let (last, before): (&FilterStep, &[FilterStep]) = steps.split_last().expect("a run has steps");
    let observed = observations(last, true);
    let options = FastSlamOptions {
        particles,
        ..FastSlamOptions::default()
    };
    let mut fastslam = FastSlam::new(&run.true_poses[0], run.config.measurement_noise, options)
        .expect("valid options");
    for step in before {
        advance(&mut fastslam, &step.motion, &observations(step, true));
    }
    group.bench_function(BenchmarkId::new(name, parameter), |b| {
        b.iter_batched(
            || fastslam.clone(),
            |mut f| {
                advance(&mut f, &last.motion, &observed);
                f
            },
            BatchSize::LargeInput,
        )
    });
    fastslam.state_bytes() / particles
}

/// Bytes per particle of FastSLAM's state, by landmarks and by particles.
struct Memory {
    by_landmarks: Vec<(usize, usize)>,
    by_particles: Vec<(usize, usize)>,
}

fn bench(c: &mut Criterion) -> Memory {
    let mut memory = Memory {
        by_landmarks: Vec::new(),
        by_particles: Vec::new(),
    };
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
            mean.clone(),
            DMatrix::identity(dim, dim) * 0.01,
            &ids,
            noise,
            Correspondence::Known,
        );
        if n <= UKF_LANDMARKS {
            let ukf = UkfSlam::from_gaussian(
                mean,
                DMatrix::identity(dim, dim) * 0.01,
                &ids,
                noise,
                UnscentedParams::default(),
            )
            .expect("valid sigma-point parameters");
            group.bench_function(BenchmarkId::new("ukf_step", n), |b| {
                b.iter_batched(
                    || ukf.clone(),
                    |mut u| {
                        advance(&mut u, &last.motion, &observed);
                        u
                    },
                    BatchSize::LargeInput,
                )
            });
        }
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

        let bytes = bench_fastslam(&mut group, "fastslam2_step", n, &run, 100);
        memory.by_landmarks.push((n, bytes));
    }
    let run = world(PARTICLE_SWEEP_LANDMARKS);
    for m in PARTICLES {
        let bytes = bench_fastslam(&mut group, "fastslam2_particles", m, &run, m);
        memory.by_particles.push((m, bytes));
    }
    group.finish();
    memory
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

/// The tables and the chart from criterion's estimates.
fn summarise(memory: &Memory) {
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
        ("FastSLAM 2.0 step".into(), "#9467bd".into(), vec![]),
        ("UKF-SLAM step".into(), "#ff7f0e".into(), vec![]),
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
    println!("\n| landmarks | UKF-SLAM step [ms] | UKF / EKF |");
    println!("|---:|---:|---:|");
    for n in LANDMARKS {
        if let (Some(ukf), Some(ekf)) = (
            estimate(&root, "ukf_step", n),
            estimate(&root, "ekf_step", n),
        ) {
            println!("| {n} | {:.3} | {:.1} |", ukf * 1e3, ukf / ekf);
            lines[4].2.push([n as f64, ukf]);
        }
    }
    println!(
        "\n| landmarks | FastSLAM 2.0 step, 100 particles [ms] | EKF-SLAM / FastSLAM | bytes per particle |"
    );
    println!("|---:|---:|---:|---:|");
    for (n, bytes) in &memory.by_landmarks {
        let Some(fast) = estimate(&root, "fastslam2_step", *n) else {
            continue;
        };
        let ratio =
            estimate(&root, "ekf_step", *n).map_or("-".into(), |e| format!("{:.1}", e / fast));
        println!("| {n} | {:.3} | {ratio} | {bytes} |", fast * 1e3);
        lines[3].2.push([*n as f64, fast]);
    }
    println!(
        "\n| particles ({PARTICLE_SWEEP_LANDMARKS} landmarks) | FastSLAM 2.0 step [ms] | per particle [µs] | bytes per particle |"
    );
    println!("|---:|---:|---:|---:|");
    for (m, bytes) in &memory.by_particles {
        if let Some(t) = estimate(&root, "fastslam2_particles", *m) {
            println!(
                "| {m} | {:.3} | {:.2} | {bytes} |",
                t * 1e3,
                t * 1e6 / *m as f64
            );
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
    let memory = bench(&mut c);
    c.final_summary();
    summarise(&memory);
}
