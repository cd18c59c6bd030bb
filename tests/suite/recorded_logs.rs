//! Recorded data end to end: the timestamped log format (round trip, bad input), its timeline
//! and per-second noise (the answer does not depend on the control rate), the MRCLAM reader,
//! TUM files, and the trajectory and map evaluation.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{UnitQuaternion, Vector3};
use tether::eval::{Alignment, StampedPose, map_rmse, planar_pose, trajectory_errors};
use tether::filter::{Correspondence, FilterStep, Motion, run_ekf_steps};
use tether::geometry::SE3;
use tether::io;
use tether::models::{VelocityControl, VelocityNoiseDensity, velocity_motion};
use tether::pipeline;
use tether::pipeline::LogGraphOptions;
use tether::sim::{SimConfig, simulate};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tether-logs-{name}-{}", std::process::id()));
    // Emptied first: a process id comes round again, and a file an earlier run left would
    // pass for this run's output.
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn run(seed: u64) -> tether::sim::SimRun {
    simulate(&SimConfig {
        seed,
        steps: 300,
        ..SimConfig::default()
    })
}

/// The EKF over a log's timeline, with the log's noise; returns the stamped estimate.
fn ekf_on_log(log: &io::Log) -> Vec<StampedPose> {
    let noise = log.motion_noise.unwrap();
    let timeline = io::log_steps(log, None);
    let steps: Vec<FilterStep> = timeline
        .iter()
        .map(|s| FilterStep {
            motion: Motion::VelocityDensity {
                control: s.control,
                noise,
            },
            sightings: s
                .sightings
                .iter()
                .map(|(id, z)| (id.map(|i| i as usize), *z))
                .collect(),
            scan: !s.sightings.is_empty(),
        })
        .collect();
    let trace = run_ekf_steps(
        &log.start_pose(),
        log.measurement_noise.unwrap(),
        Correspondence::Known,
        &steps,
    );
    let times = std::iter::once(log.start_time().unwrap()).chain(timeline.iter().map(|s| s.t));
    times
        .zip(&trace.poses)
        .map(|(t, p)| StampedPose {
            t,
            pose: planar_pose(p.t.x, p.t.y, p.theta),
        })
        .collect()
}

fn truth(log: &io::Log) -> Vec<StampedPose> {
    log.truth
        .iter()
        .map(|p| StampedPose {
            t: p.t,
            pose: planar_pose(p.pose.t.x, p.pose.t.y, p.pose.theta),
        })
        .collect()
}

#[test]
fn a_log_round_trips_byte_for_byte_and_value_for_value() {
    let sim = run(3);
    for rate in [None, Some(65.0)] {
        let mut log = tether::sim::run_to_log(&sim, rate);
        // Every fifth sighting as a bearing alone, the last of them unlabelled.
        log.bearings = log
            .sightings
            .iter()
            .step_by(5)
            .map(|s| io::TimedBearing {
                t: s.t,
                landmark: s.landmark,
                bearing: s.z.bearing,
            })
            .collect();
        log.bearings.last_mut().unwrap().landmark = None;
        // A five-beam laser scanning at every tenth sighting's time and between them.
        log.laser = Some(tether::models::Laser::spread(5, 3.0, 8.0));
        let mut times: Vec<f64> = log
            .sightings
            .iter()
            .step_by(10)
            .flat_map(|s| [s.t, s.t + 0.037])
            .collect();
        times.sort_by(f64::total_cmp);
        times.dedup();
        log.scans = times
            .into_iter()
            .map(|t| io::TimedScan {
                t,
                ranges: (0..5)
                    .map(|k| (t * (k + 1) as f64).sin().abs() * 8.0)
                    .collect(),
            })
            .collect();
        assert!(log.scans.len() > 4);
        let text = io::log_text(&log);
        let back = io::parse_log(&text, Path::new("run.log")).unwrap();
        assert_eq!(back, log, "values after a round trip (rate {rate:?})");
        assert_eq!(io::log_text(&back), text, "bytes after a round trip");
    }
}

#[test]
fn the_estimate_does_not_depend_on_the_control_rate() {
    // The same run logged at 10 Hz (one record per simulated step) and at 65 Hz (a logger
    // that does not see the step boundaries): with noise densities the EKF's estimates agree
    // to well within their own errors.
    for seed in [1, 2] {
        let sim = run(seed);
        let slow = tether::sim::run_to_log(&sim, None);
        let fast = tether::sim::run_to_log(&sim, Some(65.0));
        let (a, b) = (ekf_on_log(&slow), ekf_on_log(&fast));
        assert!(
            b.len() > 6 * a.len(),
            "65 Hz has more steps: {} vs {}",
            b.len(),
            a.len()
        );
        let gt = truth(&slow);
        let (ea, _) = trajectory_errors(&a, &gt, Alignment::Se2, 1e-6).unwrap();
        let (eb, _) = trajectory_errors(&b, &gt, Alignment::Se2, 1e-6).unwrap();
        assert!(
            (ea.ate_rmse - eb.ate_rmse).abs() < 0.1 * ea.ate_rmse,
            "seed {seed}: ATE {} at 10 Hz, {} at 65 Hz",
            ea.ate_rmse,
            eb.ate_rmse
        );
        // The estimates against each other: far below the error against the truth.
        let (between, _) = trajectory_errors(&b, &a, Alignment::None, 1e-6).unwrap();
        assert!(
            between.ate_rmse < 0.25 * ea.ate_rmse,
            "seed {seed}: the two estimates differ by {} m, the error is {} m",
            between.ate_rmse,
            ea.ate_rmse
        );
        // The graph at both rates: the same preintegrated odometry, so the same optimum.
        let options = LogGraphOptions {
            max_pose_spacing: 1.0,
            motion_noise: slow.motion_noise.unwrap(),
            measurement_noise: slow.measurement_noise.unwrap(),
        };
        let chi2 = |log: &io::Log| {
            let graph = pipeline::log_to_graph(log, &options);
            let mut problem =
                pipeline::build_problem(&graph.dataset, tether::factors::ResidualConvention::G2o)
                    .unwrap();
            problem
                .optimize(&tether::solve::Options::default())
                .unwrap()
                .final_chi2
        };
        let (ca, cb) = (chi2(&slow), chi2(&fast));
        assert!(
            (ca - cb).abs() < 0.02 * ca,
            "seed {seed}: graph chi2 {ca} at 10 Hz, {cb} at 65 Hz"
        );
    }
}

#[test]
fn a_log_at_the_simulators_rate_gives_the_simulators_answer() {
    // Densities from the per-step noise reproduce the per-step model exactly at that step.
    let sim = run(4);
    let log = tether::sim::run_to_log(&sim, None);
    let from_log = ekf_on_log(&log);
    let direct = tether::filter::run_ekf(&sim, Correspondence::Known);
    assert_eq!(from_log.len(), direct.poses.len());
    for (a, b) in from_log.iter().zip(&direct.poses) {
        assert!((a.pose.translation.xy() - b.t).norm() < 1e-9);
    }
}

#[test]
fn noise_densities_add_up_over_any_slicing() {
    // One second of a turning command in 10 and in 1000 steps: the propagated covariances
    // agree to the linearisation error (per-step noise would differ a hundredfold).
    let noise = VelocityNoiseDensity {
        alpha: [0.05, 0.01, 0.01, 0.05],
        floor: 0.01,
    };
    let propagate = |n: usize| {
        let u = VelocityControl {
            v: 1.0,
            omega: 0.5,
            dt: 1.0 / n as f64,
        };
        let (mut x, mut p) = (Vector3::zeros(), nalgebra::Matrix3::zeros());
        for _ in 0..n {
            let (next, g, v) = velocity_motion(&x, &u);
            p = g * p * g.transpose() + noise.state_noise(&v, &u);
            x = next;
        }
        p
    };
    let (coarse, fine) = (propagate(10), propagate(1000));
    let rel = (coarse - fine).norm() / fine.norm();
    assert!(rel < 0.02, "relative difference {rel}: {coarse} vs {fine}");
}

fn parse_error(text: &str) -> String {
    io::parse_log(text, Path::new("bad.log"))
        .unwrap_err()
        .to_string()
}

#[test]
fn bad_logs_are_refused_with_the_line_and_what_was_expected() {
    let h = "tether-log 1\n";
    for (text, expected) in [
        (
            "velocity 0 1 0\n",
            "bad.log:1:1: expected the header `tether-log 1`",
        ),
        (
            &format!("{h}velocity 1 1 0\nvelocity 0.5 1 0\n") as &str,
            "bad.log:3:1: control times must increase",
        ),
        (
            &format!("{h}velocity 1 1 0\nvelocity 1 1 0\n"),
            "bad.log:3:1: control times must increase",
        ),
        (
            &format!("{h}range-bearing 0.5 3 2.0 0.1\nvelocity 1 1 0\n"),
            "bad.log:2:1: a sighting at 0.5 before the first control record",
        ),
        (
            &format!("{h}velocity 0 1 0\nrange-bearing 2 3 2.0 0.1\nrange-bearing 1 3 2.0 0.1\n"),
            "bad.log:4:1: sighting times must not decrease",
        ),
        (
            &format!("{h}velocity 0 1 0\nrange-bearing 2 x 2.0 0.1\n"),
            "bad.log:3:1: expected a landmark id",
        ),
        (
            &format!("{h}velocity 0 1 0\nodometry 1 0 0 0\n"),
            "bad.log:3:1: an odometry record in a log of velocity records",
        ),
        (
            &format!("{h}velocity 0 1\n"),
            "bad.log:2:1: `velocity` expects 3 values (T V OMEGA), found 2",
        ),
        (
            &format!("{h}noise velocity 0.1 0 0 0.1 0\nvelocity 0 1 0\n"),
            "bad.log:2:1: expected a positive floor density SIGMA",
        ),
        (
            &format!("{h}truth 0 0 0 0\n"),
            "bad.log: expected velocity or odometry records",
        ),
        (
            &format!("{h}velocity 0 1 nan\n"),
            "bad.log:2:1: expected a finite number for omega",
        ),
        (&format!("{h}lidar 0 1\n"), "bad.log:2:1: expected a record"),
        (
            &format!("{h}laser 3 -1 1 10\nvelocity 0 1 0\nscan 1 2 2 2 2\n"),
            "bad.log:4:1: expected `scan T` and 3 ranges (the `laser` record on line 2 declares 3 beams), found 4 ranges",
        ),
        (
            &format!("{h}velocity 0 1 0\nscan 1 2 2 2\n"),
            "bad.log:3:1: a scan before the `laser` record",
        ),
        (
            &format!("{h}laser 0 -1 1 10\nvelocity 0 1 0\n"),
            "bad.log:2:1: expected a positive beam count",
        ),
        (
            &format!("{h}laser 2 -1 2 10\nvelocity 0 1 0\nscan 1 2 2\nscan 1 2 2\n"),
            "bad.log:5:1: scan times must increase",
        ),
        (
            &format!("{h}laser 2 -1 2 10\nvelocity 0 1 0\nscan 1 2 -2\n"),
            "bad.log:4:1: expected a non-negative range",
        ),
    ] {
        let message = parse_error(text);
        assert!(message.starts_with(expected), "{text:?}: {message}");
    }
}

#[test]
fn odometry_poses_become_the_arcs_that_join_them() {
    // Wheel-odometry poses sampled along a velocity-model arc: the timeline re-integrates
    // them exactly.
    let u = VelocityControl {
        v: 0.8,
        omega: -0.3,
        dt: 0.25,
    };
    let mut x = Vector3::new(1.0, 2.0, 0.5);
    let mut text = String::from("tether-log 1\n");
    for k in 0..9 {
        if k > 0 {
            x = velocity_motion(&x, &u).0;
        }
        text += &format!("odometry {} {} {} {}\n", k as f64 * 0.25, x.x, x.y, x.z);
    }
    text += "range-bearing 2.0 7 3.0 0.2\n";
    let log = io::parse_log(&text, Path::new("odo.log")).unwrap();
    let mut pose = log.start_pose().to_vector();
    for s in io::log_steps(&log, None) {
        pose = velocity_motion(&pose, &s.control).0;
    }
    assert!((pose - x).norm() < 1e-12, "{pose} vs {x}");
}

#[test]
fn bearing_only_sightings_become_bearing_edges() {
    let text = "tether-log 1\nnoise range-bearing 0.1 0.01\nvelocity 0 1 0\nbearing 1 7 0.7853981633974483\nbearing 2 7 1.5707963267948966\nbearing 2.5 ? 0.3\nvelocity 3 0 0\n";
    let log = io::parse_log(text, Path::new("b.log")).unwrap();
    let graph = pipeline::log_to_graph(
        &log,
        &LogGraphOptions {
            max_pose_spacing: 1.0,
            motion_noise: io::DEFAULT_MOTION_NOISE,
            measurement_noise: log.measurement_noise.unwrap(),
        },
    );
    let bearings: Vec<(u64, u64, f64)> = graph
        .dataset
        .edges
        .iter()
        .filter_map(|e| match e.measurement {
            io::Measurement::BearingSE2XY {
                bearing,
                information,
            } => {
                assert!((information - 1e4).abs() < 1e-6);
                Some((e.from, e.to, bearing))
            }
            _ => None,
        })
        .collect();
    assert_eq!(bearings.len(), 2, "{bearings:?}");
    assert!(bearings.iter().all(|b| b.1 == 7));
    assert_eq!(graph.unlabelled_sightings, 1);
    // Two bearings from poses 1 m apart cross at (2, 1): the optimum puts the landmark there.
    let mut p =
        pipeline::build_problem(&graph.dataset, tether::factors::ResidualConvention::G2o).unwrap();
    p.optimize(&tether::solve::Options::default()).unwrap();
    let m = p
        .values
        .get(tether::graph::Key(7))
        .unwrap()
        .as_point2()
        .unwrap();
    assert!((m - nalgebra::Vector2::new(2.0, 1.0)).norm() < 1e-3, "{m}");
}

#[test]
fn the_graph_keeps_the_logs_landmark_ids_and_times() {
    let sim = run(5);
    let mut log = tether::sim::run_to_log(&sim, None);
    for s in &mut log.sightings {
        s.landmark = s.landmark.map(|id| id + 6); // MRCLAM-like subject numbers
    }
    let graph = pipeline::log_to_graph(
        &log,
        &LogGraphOptions {
            max_pose_spacing: 0.5,
            motion_noise: log.motion_noise.unwrap(),
            measurement_noise: log.measurement_noise.unwrap(),
        },
    );
    assert_eq!(graph.first_pose_id, 1000);
    let sighted: std::collections::BTreeSet<u64> =
        log.sightings.iter().filter_map(|s| s.landmark).collect();
    let landmarks: std::collections::BTreeSet<u64> = graph
        .dataset
        .vertices
        .iter()
        .filter(|v| matches!(v.value, io::VertexValue::XY(_)))
        .map(|v| v.id)
        .collect();
    assert_eq!(landmarks, sighted);
    // Poses at every sighting time, and never more than the spacing apart.
    let times: Vec<f64> = graph.pose_times.iter().map(|p| p.1).collect();
    for s in &log.sightings {
        assert!(times.contains(&s.t), "no pose at sighting time {}", s.t);
    }
    assert!(
        times
            .windows(2)
            .all(|w| w[1] - w[0] <= 0.5 + 1e-9 && w[1] > w[0])
    );
}

fn write(dir: &Path, name: &str, text: &str) {
    std::fs::write(dir.join(name), text).unwrap();
}

#[test]
fn the_mrclam_reader_maps_barcodes_to_subjects_and_skips_what_is_not_a_landmark() {
    let dir = temp_dir("mrclam");
    write(
        &dir,
        "Barcodes.dat",
        "# Subject #    Barcode #\n1 5\n2 14\n3 41\n4 32\n5 23\n6 72\n7 27\n8 54\n",
    );
    write(
        &dir,
        "Landmark_Groundtruth.dat",
        "# Subject #  x [m]  y [m]  x std-dev [m]  y std-dev [m]\n6 1.0 2.0 0.001 0.001\n7 -1.5 0.5 0.001 0.001\n8 3.0 -2.0 0.001 0.001\n",
    );
    write(
        &dir,
        "Robot1_Odometry.dat",
        "# Time [s] forward velocity [m/s] angular velocity [rad/s]\n100.00 0.1 0.0\n100.02 0.1 0.05\n100.02 0.1 0.05\n101.50 0.0 0.0\n",
    );
    write(
        &dir,
        "Robot1_Measurement.dat",
        "# Time [s] Subject # range [m] bearing [rad]\n99.0 72 1.0 0.0\n100.5 72 2.2 0.3\n100.5 14 1.0 -0.2\n100.7 27 1.7 0.1\n100.9 99 1.0 0.0\n101.0 54 3.1 -0.5\n",
    );
    write(
        &dir,
        "Robot1_Groundtruth.dat",
        "# Time [s] x [m] y [m] orientation [rad]\n99.99 0.0 0.0 0.0\n100.01 0.002 0.0 0.0\n101.0 0.1 0.02 0.05\n",
    );
    let (log, report) = io::load_mrclam(&dir, 1).unwrap();
    let ids: Vec<Option<u64>> = log.sightings.iter().map(|s| s.landmark).collect();
    assert_eq!(
        ids,
        vec![Some(6), Some(7), Some(8)],
        "barcodes 72, 27, 54 are subjects 6, 7, 8"
    );
    assert_eq!(report.robot_sightings_skipped, 1, "barcode 14 is robot 2");
    assert_eq!(
        report.unknown_barcodes_skipped, 1,
        "barcode 99 is not listed"
    );
    assert_eq!(report.before_odometry_skipped, 1);
    assert_eq!(report.out_of_order_skipped, 1, "the repeated odometry time");
    assert_eq!(report.odometry_records, 3);
    assert_eq!(
        log.landmarks.iter().map(|l| l.0).collect::<Vec<_>>(),
        vec![6, 7, 8]
    );
    // The start is the ground truth interpolated at the first odometry time.
    assert!((log.start.unwrap().t.x - 0.001).abs() < 1e-12);
    // The import writes a log that reads back as the same data.
    let text = io::log_text(&log);
    assert_eq!(io::parse_log(&text, Path::new("m.log")).unwrap(), log);
    // Ground truth that does not overlap the odometry is an error naming both spans.
    write(&dir, "Robot1_Groundtruth.dat", "200.0 0 0 0\n201.0 0 0 0\n");
    let message = io::load_mrclam(&dir, 1).unwrap_err().to_string();
    assert!(
        message.contains("does not overlap the odometry in time"),
        "{message}"
    );
}

#[test]
fn tum_files_round_trip_and_malformed_lines_are_refused() {
    let poses: Vec<StampedPose> = (0..5)
        .map(|k| StampedPose {
            t: 1.5 + k as f64 * 0.1,
            pose: SE3::new(
                UnitQuaternion::from_euler_angles(0.1 * k as f64, -0.2, 0.3),
                Vector3::new(k as f64, 0.5, -1.0 / 3.0),
            ),
        })
        .collect();
    let text = io::tum_text(&poses);
    let back = io::parse_tum(&text, Path::new("a.tum")).unwrap();
    assert_eq!(io::tum_text(&back), text);
    for (p, q) in poses.iter().zip(&back) {
        assert_eq!(p.t, q.t);
        assert!(p.pose.rotation.angle_to(&q.pose.rotation) < 1e-15);
    }
    for (bad, expected) in [
        ("1 2 3\n", "a.tum:1:1: expected 8 values"),
        (
            "# c\n1 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n",
            "a.tum:3:1: timestamps must increase",
        ),
        (
            "1 0 0 0 0 0 0 0\n",
            "a.tum:1:1: expected a non-zero quaternion",
        ),
        (
            "1 0 0 x 0 0 0 1\n",
            "a.tum:1:1: expected a finite number, found `x`",
        ),
    ] {
        let message = io::parse_tum(bad, Path::new("a.tum"))
            .unwrap_err()
            .to_string();
        assert!(message.starts_with(expected), "{bad:?}: {message}");
    }
}

/// A 3D trajectory, and the same moved by a known similarity with a known per-pose offset.
fn trajectory_pair() -> (Vec<StampedPose>, Vec<StampedPose>) {
    let truth: Vec<StampedPose> = (0..20)
        .map(|k| {
            let a = k as f64 * 0.3;
            StampedPose {
                t: k as f64,
                pose: SE3::new(
                    UnitQuaternion::from_euler_angles(0.0, 0.05 * a, a),
                    Vector3::new(3.0 * a.cos(), 2.0 * a.sin(), 0.1 * k as f64),
                ),
            }
        })
        .collect();
    let moved = SE3::new(
        UnitQuaternion::from_euler_angles(0.2, -0.1, 1.0),
        Vector3::new(5.0, -2.0, 1.0),
    );
    let estimate = truth
        .iter()
        .enumerate()
        .map(|(k, p)| {
            // Offsets that sum to zero and are orthogonal to the positions' spread keep the
            // alignment exact; alternate ±0.1 m along x in the truth frame.
            let sign = if k % 2 == 0 { 0.1 } else { -0.1 };
            let off = SE3::new(UnitQuaternion::identity(), Vector3::new(0.0, 0.0, sign));
            StampedPose {
                t: p.t + 0.001,
                pose: moved.compose(&p.pose.compose(&off)),
            }
        })
        .collect();
    (estimate, truth)
}

#[test]
fn evaluation_undoes_the_alignment_and_associates_by_time() {
    let (estimate, truth) = trajectory_pair();
    let (e, align) = trajectory_errors(&estimate, &truth, Alignment::Se3, 0.01).unwrap();
    assert_eq!(e.pairs, 20);
    // The per-pose offsets are ±0.1 m along each pose's own z axis.
    let offsets: Vec<Vector3<f64>> = truth
        .iter()
        .enumerate()
        .map(|(k, p)| p.pose.rotation * Vector3::new(0.0, 0.0, if k % 2 == 0 { 0.1 } else { -0.1 }))
        .collect();
    let moved_back: Vec<Vector3<f64>> = estimate
        .iter()
        .map(|p| align.act(&p.pose.translation))
        .collect();
    let direct_ate = (moved_back
        .iter()
        .zip(&truth)
        .map(|(p, q)| (p - q.pose.translation).norm_squared())
        .sum::<f64>()
        / 20.0)
        .sqrt();
    assert!((e.ate_rmse - direct_ate).abs() < 1e-12);
    assert!(
        e.ate_rmse <= 0.1 + 1e-9,
        "the alignment cannot do worse than the true one: {}",
        e.ate_rmse
    );
    assert!(offsets.iter().all(|o| (o.norm() - 0.1).abs() < 1e-12));
    // Associating within 0.5 ms finds nothing (the stamps are 1 ms apart).
    assert!(trajectory_errors(&estimate, &truth, Alignment::Se3, 0.0005).is_none());
    // A scaled copy: Sim(3) recovers the scale and the error vanishes.
    let scaled: Vec<StampedPose> = truth
        .iter()
        .map(|p| StampedPose {
            t: p.t,
            pose: SE3::new(
                p.pose.rotation,
                p.pose.translation * 0.5 + Vector3::new(1.0, 1.0, 1.0),
            ),
        })
        .collect();
    let (s, _) = trajectory_errors(&scaled, &truth, Alignment::Sim3, 0.01).unwrap();
    assert!((s.scale - 2.0).abs() < 1e-9 && s.ate_rmse < 1e-9, "{s:?}");
}

#[test]
fn a_map_with_ids_the_truth_lacks_is_an_error_naming_them() {
    let truth: BTreeMap<u64, Vector3<f64>> = [
        (6, Vector3::new(1.0, 0.0, 0.0)),
        (7, Vector3::new(0.0, 1.0, 0.0)),
    ]
    .into();
    let estimate: BTreeMap<u64, Vector3<f64>> = [
        (6, Vector3::new(1.0, 0.0, 0.0)),
        (9, Vector3::zeros()),
        (12, Vector3::zeros()),
    ]
    .into();
    let error = map_rmse(&estimate, &truth, &tether::eval::Similarity::identity()).unwrap_err();
    assert_eq!(
        error,
        tether::eval::MapError::UnknownIds {
            missing: vec![9, 12],
            known: vec![6, 7]
        }
    );
    assert_eq!(
        error.to_string(),
        "the ground-truth map has no landmark with id 9, 12 (it has 6, 7)"
    );
}

/// A small 3D pair (the estimate rotated 0.3 rad about z, shifted, with 5 cm noise and 3 ms
/// stamp offsets) and what evo 1.x computes on it:
/// `evo_ape tum gt.tum est.tum -a` → rmse 0.069310; `-as` → 0.068637 with scale correction
/// 1.0038749358; `evo_rpe tum gt.tum est.tum -a` → 0.108023; `-r angle_deg` → 0.844669°.
const EVO_TRUTH: &str = "\
10.000 3.0 0.0 0.0 -0.000000000 0.000000000 0.706825181 0.707388269\n\
10.500 2.7632 0.7788 0.05 -0.008332582 0.005528539 0.833230427 0.552835472\n\
11.000 2.0901 1.4347 0.1 -0.018528746 0.007525439 0.926313777 0.376221795\n\
11.500 1.0871 1.8641 0.15 -0.029479261 0.005541045 0.982347235 0.184646092\n\
12.000 -0.0876 1.9991 0.2 -0.039985300 -0.000567976 0.999099317 -0.014191835\n\
12.500 -1.2484 1.8186 0.25 -0.048836944 -0.010624040 0.975924801 -0.212303712\n\
13.000 -2.2122 1.3509 0.3 -0.054893276 -0.024133178 0.913789809 -0.401736858\n\
13.500 -2.8267 0.67 0.35 -0.057159577 -0.040308617 0.815231233 -0.574896543\n\
14.000 -2.9949 -0.1167 0.4 -0.054857257 -0.058112303 0.684252222 -0.724853460\n\
14.500 -2.6903 -0.885 0.45 -0.047482499 -0.076312292 0.526158072 -0.845623752\n\
15.000 -1.9609 -1.5136 0.5 -0.034850176 -0.093553067 0.347339307 -0.932410154\n\
15.500 -0.922 -1.9032 0.55 -0.017120306 -0.108435098 0.155010895 -0.981794452\n\
";
const EVO_ESTIMATE: &str = "\
10.003 3.8532 0.4122 0.1887 -0.000000000 0.000000000 0.803662613 0.595085208\n\
10.503 3.3631 1.0499 0.3056 -0.009074122 0.004202020 0.907381995 0.420187957\n\
11.003 2.6246 1.5007 0.3197 -0.019449597 0.004654015 0.972350172 0.232669717\n\
11.503 1.4044 1.6449 0.3753 -0.029978869 0.000998733 0.998995815 0.033281099\n\
12.003 0.2409 1.2967 0.3555 -0.039466626 -0.006444556 0.986139367 -0.161027956\n\
12.503 -0.7148 0.8661 0.476 -0.046757848 -0.017652789 0.934377541 -0.352761525\n\
13.003 -1.4972 0.1565 0.4669 -0.050393236 -0.032499290 0.838879158 -0.541004691\n\
13.503 -1.8706 -0.6354 0.519 -0.050672702 -0.048210779 0.722712990 -0.687600125\n\
14.003 -1.8439 -1.5018 0.6316 -0.045475484 -0.065714068 0.567230352 -0.819672721\n\
14.503 -1.331 -2.1883 0.624 -0.035040754 -0.082766534 0.388289918 -0.917143820\n\
15.003 -0.4664 -2.5133 0.7213 -0.021205693 -0.097555265 0.211349602 -0.972298635\n\
15.503 0.684 -2.5254 0.6493 -0.000900240 -0.109774610 0.008150968 -0.993922676\n\
";

#[test]
fn evaluation_agrees_with_evo() {
    let truth = io::parse_tum(EVO_TRUTH, Path::new("gt.tum")).unwrap();
    let estimate = io::parse_tum(EVO_ESTIMATE, Path::new("est.tum")).unwrap();
    let (se3, _) = trajectory_errors(&estimate, &truth, Alignment::Se3, 0.01).unwrap();
    assert_eq!(se3.pairs, 12);
    assert!((se3.ate_rmse - 0.069310).abs() < 5e-7, "{}", se3.ate_rmse);
    assert!((se3.rpe_rmse - 0.108023).abs() < 5e-7, "{}", se3.rpe_rmse);
    assert!(
        (se3.rpe_rotation_rmse.to_degrees() - 0.844669).abs() < 5e-6,
        "{}",
        se3.rpe_rotation_rmse.to_degrees()
    );
    let (sim3, _) = trajectory_errors(&estimate, &truth, Alignment::Sim3, 0.01).unwrap();
    assert!((sim3.ate_rmse - 0.068637).abs() < 5e-7, "{}", sim3.ate_rmse);
    assert!(
        (sim3.scale - 1.0038749358204555).abs() < 1e-9,
        "{}",
        sim3.scale
    );
}

#[test]
fn calibration_recovers_the_simulators_noise() {
    // 1500 steps of the default world, logged at 65 Hz (the fit must not depend on the
    // slicing either).
    let sim = simulate(&SimConfig {
        seed: 11,
        steps: 1500,
        ..SimConfig::default()
    });
    let log = tether::sim::run_to_log(&sim, Some(65.0));
    let truth_noise = log.motion_noise.unwrap();
    let sensor = tether::calibrate::calibrate_sensor(&log).unwrap();
    let q = sim.config.measurement_noise;
    assert!(
        (sensor.sigma_range / q.sigma_range - 1.0).abs() < 0.1,
        "{sensor:?}"
    );
    assert!(
        (sensor.sigma_bearing / q.sigma_bearing - 1.0).abs() < 0.1,
        "{sensor:?}"
    );
    assert!((sensor.inside_95 - 0.95).abs() < 0.02, "{sensor:?}");
    let motion = tether::calibrate::calibrate_motion(&log, 1.0).unwrap();
    // The α's trade off on a run at one speed; the covariance they predict for a second of
    // the run's command does not.
    let (v, omega) = (sim.steps[0].control.v, sim.steps[0].control.omega);
    let fitted = tether::calibrate::predicted_covariance(&motion.noise, v, omega, 1.0, 100);
    let expected = tether::calibrate::predicted_covariance(&truth_noise, v, omega, 1.0, 100);
    for i in 0..3 {
        let ratio = (fitted[(i, i)] / expected[(i, i)]).sqrt();
        assert!(
            (ratio - 1.0).abs() < 0.2,
            "axis {i}: fitted σ {} against {} ({motion:?})",
            fitted[(i, i)].sqrt(),
            expected[(i, i)].sqrt()
        );
    }
    let (lo, hi) = motion.nees_band;
    assert!(
        lo <= motion.average_nees && motion.average_nees <= hi,
        "{motion:?}"
    );
}

#[test]
fn calibration_without_ground_truth_says_what_it_needs() {
    let mut log = tether::sim::run_to_log(&run(1), None);
    log.truth.clear();
    assert_eq!(
        tether::calibrate::calibrate_sensor(&log).unwrap_err(),
        tether::calibrate::CalibrateError::NoTruth
    );
    let log = tether::sim::run_to_log(&run(1), None);
    let message = tether::calibrate::calibrate_motion(&log, 100.0)
        .unwrap_err()
        .to_string();
    assert!(
        message.starts_with("fewer than 10 windows of 100 s"),
        "{message}"
    );
}

#[test]
fn the_chordal_start_solves_landmarks_jointly_with_the_poses() {
    // A nearly noise-free run: the joint linear solve recovers poses and landmarks, where
    // placing the landmarks after the poses is only as good as the first sighting.
    let sim = simulate(&SimConfig {
        seed: 9,
        steps: 300,
        motion_noise: tether::models::VelocityNoise { alpha: [0.0; 4] },
        motion_floor: 1e-7,
        measurement_noise: tether::models::RangeBearingNoise {
            sigma_range: 1e-6,
            sigma_bearing: 1e-7,
        },
        ..SimConfig::default()
    });
    let dataset = tether::sim::run_to_dataset(&sim);
    let p = pipeline::build_problem(&dataset, tether::factors::ResidualConvention::G2o).unwrap();
    assert!(!p.point_sightings.is_empty());
    let values = tether::init::chordal_initialisation_with_points(
        &p.relative_poses,
        &p.point_sightings,
        &p.values,
        &p.fixed,
    )
    .unwrap();
    let poses = sim.steps.len() + 1;
    for (id, truth) in sim.landmarks.iter().enumerate() {
        let Some(v) = values.get(tether::graph::Key((poses + id) as u64)) else {
            continue; // never seen
        };
        let m = v.as_point2().unwrap();
        assert!(
            (m - nalgebra::Vector2::new(truth[0], truth[1])).norm() < 1e-3,
            "landmark {id}: {m}"
        );
    }
    for (k, truth) in sim.true_poses.iter().enumerate() {
        let x = values
            .get(tether::graph::Key(k as u64))
            .unwrap()
            .as_pose2()
            .unwrap();
        assert!((x.t - truth.t).norm() < 1e-3, "pose {k}");
    }
}
