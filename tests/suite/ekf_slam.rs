//! EKF-SLAM: exactness on a linear-Gaussian problem, consistency over Monte Carlo runs, data
//! association with clutter, and the lazy (graph) versus proactive (filter) comparison.

use nalgebra::{DMatrix, DVector, Matrix2, Matrix2x3, Matrix3, Vector2, Vector3};
use tether::eval::{accuracy, average_chi_square_band};
use tether::filter::{AssociationOptions, Correspondence, EkfSlam, run_ekf};
use tether::models::RangeBearingNoise;
use tether::sim::{SimConfig, factor_graph_from_run, simulate};
use tether::solve::{Options, optimize};

/// A linear-Gaussian SLAM toy: the robot translates by known offsets (G = I) and measures the
/// relative position of two landmarks (z = m − t). The EKF's updates must equal the Kalman
/// filter's closed form, step after step.
#[test]
fn ekf_equals_the_kalman_filter_on_a_linear_gaussian_problem() {
    let noise = RangeBearingNoise {
        sigma_range: 0.1,
        sigma_bearing: 0.1,
    };
    let mean = DVector::from_vec(vec![0.0, 0.0, 0.0, 5.0, 1.0, -2.0, 4.0]);
    let mut cov = DMatrix::<f64>::identity(7, 7) * 0.5;
    cov[(0, 3)] = 0.1;
    cov[(3, 0)] = 0.1;
    let mut ekf = EkfSlam::from_gaussian(
        mean.clone(),
        cov.clone(),
        &[0, 1],
        noise,
        Correspondence::Known,
    );
    let (mut mu, mut sigma) = (mean, cov);
    let r = Matrix3::from_diagonal(&Vector3::new(0.01, 0.02, 0.0));
    let q = Matrix2::new(0.04, 0.01, 0.01, 0.09);
    let hx = Matrix2x3::new(-1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
    for step in 0..20 {
        let u = Vector3::new(0.3, -0.1 * step as f64, 0.0);
        // Kalman filter prediction: μ ← μ + B u, Σ ← Σ + B R Bᵀ (B selects the robot).
        let mut r_full = DMatrix::zeros(7, 7);
        r_full.view_mut((0, 0), (3, 3)).copy_from(&r);
        let moved = mu.rows(0, 3) + u;
        mu.rows_mut(0, 3).copy_from(&moved);
        sigma += r_full;
        let robot = Vector3::new(ekf.mean()[0], ekf.mean()[1], ekf.mean()[2]) + u;
        ekf.predict(&robot, &Matrix3::identity(), &r);
        for k in 0..2 {
            let z = Vector2::new(1.0 + 0.2 * step as f64, 3.0 - 0.1 * k as f64);
            let mut h = DMatrix::zeros(2, 7);
            h.view_mut((0, 0), (2, 3)).copy_from(&hx);
            h.view_mut((0, 3 + 2 * k), (2, 2))
                .copy_from(&Matrix2::identity());
            let nu_kf = DVector::from_column_slice(z.as_slice()) - &h * &mu;
            let s = &h * &sigma * h.transpose() + DMatrix::from_column_slice(2, 2, q.as_slice());
            let gain = &sigma * h.transpose() * s.try_inverse().unwrap();
            mu += &gain * nu_kf;
            sigma = (DMatrix::identity(7, 7) - &gain * &h) * &sigma;
            let nu = z
                - (Vector2::new(ekf.mean()[3 + 2 * k], ekf.mean()[4 + 2 * k])
                    - ekf.mean().rows(0, 2));
            assert!(ekf.update(k, &hx, &Matrix2::identity(), &nu, &q));
        }
        assert!(
            (ekf.mean() - &mu).amax() < 1e-12,
            "step {step}: mean differs by {}",
            (ekf.mean() - &mu).amax()
        );
        assert!(
            (ekf.covariance() - &sigma).amax() < 1e-12,
            "step {step}: covariance differs by {}",
            (ekf.covariance() - &sigma).amax()
        );
    }
}

fn small_world(seed: u64) -> SimConfig {
    SimConfig {
        landmarks: 20,
        steps: 200,
        seed,
        size: 6.0,
        ..SimConfig::default()
    }
}

/// Over 30 seeded runs the average robot-pose NEES stays inside the 95 % chi-square band.
#[test]
fn robot_pose_nees_is_consistent_over_monte_carlo_runs() {
    let checkpoints = [50, 100, 150, 200];
    let (averages, (lo, hi)) =
        crate::common::average_pose_nees(100..130, &checkpoints, small_world, |run| {
            run_ekf(run, Correspondence::Known)
        });
    for (&t, &avg) in checkpoints.iter().zip(&averages) {
        eprintln!("step {t}: average NEES {avg:.3} (95 % band [{lo:.3}, {hi:.3}])");
        assert!(
            avg > lo && avg < hi,
            "step {t}: average NEES {avg} outside [{lo}, {hi}]"
        );
    }
}

/// With unknown correspondences and clutter, associations stay precise and most sightings are used.
#[test]
fn unknown_correspondences_with_clutter_associate_reliably() {
    let config = SimConfig {
        clutter: 0.05,
        ..small_world(7)
    };
    let run = simulate(&config);
    let options = AssociationOptions {
        max_range: config.max_range,
        field_of_view: config.field_of_view,
        ..AssociationOptions::default()
    };
    let trace = run_ekf(&run, Correspondence::MaximumLikelihood(options));
    let s = trace.stats;
    eprintln!(
        "precision {:.4} recall {:.4} {:?}",
        s.precision(),
        s.recall(),
        s
    );
    assert!(s.clutter_sightings > 0);
    assert!(s.precision() > 0.98, "{s:?}");
    assert!(s.recall() > 0.8, "{s:?}");
    let mapped: Vec<(usize, Vector2<f64>)> = trace
        .landmarks
        .iter()
        .filter_map(|(t, m, _)| t.map(|t| (t, *m)))
        .collect();
    let a = accuracy(&trace.poses, &run.true_poses, &mapped, &run.landmarks);
    let known = run_ekf(&run, Correspondence::Known);
    let b = accuracy(
        &known.poses,
        &run.true_poses,
        &known
            .landmarks
            .iter()
            .filter_map(|(t, m, _)| t.map(|t| (t, *m)))
            .collect::<Vec<_>>(),
        &run.landmarks,
    );
    eprintln!(
        "unknown: ATE {:.4} landmark RMSE {:.4}; known: ATE {:.4} landmark RMSE {:.4}",
        a.ate, a.landmark_rmse, b.ate, b.landmark_rmse
    );
    assert!(a.ate < 2.0 * b.ate + 0.05, "unknown {a:?} known {b:?}");
}

/// The figures of the issue: 200 landmarks, 2000 steps, known correspondences; the same world
/// with 5 % clutter and unknown correspondences; and the graph solution of the clean run.
/// `cargo test --release --test suite ekf_slam:: -- --ignored --nocapture`
#[test]
#[ignore]
fn large_run_figures() {
    for seed in 1..=3 {
        let config = SimConfig {
            landmarks: 200,
            steps: 2000,
            seed,
            size: 20.0,
            ..SimConfig::default()
        };
        let run = simulate(&config);
        let labelled = |t: &tether::filter::FilterTrace| {
            t.landmarks
                .iter()
                .filter_map(|(l, m, _)| l.map(|l| (l, *m)))
                .collect::<Vec<_>>()
        };
        let known = run_ekf(&run, Correspondence::Known);
        let k = accuracy(
            &known.poses,
            &run.true_poses,
            &labelled(&known),
            &run.landmarks,
        );
        let mut g = factor_graph_from_run(&run);
        let s = optimize(&g.graph, &mut g.values, &g.fixed, &Options::default()).unwrap();
        let poses: Vec<_> = (0..g.poses)
            .map(|i| {
                *g.values
                    .get(tether::graph::Key(i as u64))
                    .unwrap()
                    .as_pose2()
                    .unwrap()
            })
            .collect();
        let landmarks: Vec<_> = (0..run.landmarks.len())
            .filter_map(|id| {
                g.values
                    .get(g.landmark_key(id))
                    .and_then(|v| v.as_point2())
                    .map(|m| (id, *m))
            })
            .collect();
        let gr = accuracy(&poses, &run.true_poses, &landmarks, &run.landmarks);
        let cluttered = simulate(&SimConfig {
            clutter: 0.05,
            ..config.clone()
        });
        let options = AssociationOptions {
            max_range: config.max_range,
            field_of_view: config.field_of_view,
            ..AssociationOptions::default()
        };
        let unknown = run_ekf(&cluttered, Correspondence::MaximumLikelihood(options));
        let u = accuracy(
            &unknown.poses,
            &cluttered.true_poses,
            &labelled(&unknown),
            &cluttered.landmarks,
        );
        let known_c = run_ekf(&cluttered, Correspondence::Known);
        let kc = accuracy(
            &known_c.poses,
            &cluttered.true_poses,
            &labelled(&known_c),
            &cluttered.landmarks,
        );
        println!(
            "seed {seed}: known EKF ATE {:.3} m final {:.3} m landmark RMSE {:.3} m ({} mapped) | graph ATE {:.3} m landmark RMSE {:.3} m ({} its, {:.3} s) | \
             5% clutter: known EKF ATE {:.3} m; unknown EKF ATE {:.3} m final {:.3} m landmark RMSE {:.3} m, precision {:.4} recall {:.4}",
            k.ate,
            k.final_position_error,
            k.landmark_rmse,
            k.landmarks_mapped,
            gr.ate,
            gr.landmark_rmse,
            s.iterations,
            s.total_s,
            kc.ate,
            u.ate,
            u.final_position_error,
            u.landmark_rmse,
            unknown.stats.precision(),
            unknown.stats.recall()
        );
    }
}

/// The innovations are consistent too: the average NIS of a short run is inside its band.
#[test]
fn normalised_innovations_are_consistent() {
    let run = simulate(&small_world(3));
    let trace = run_ekf(&run, Correspondence::Known);
    let avg = trace.nis.iter().sum::<f64>() / trace.nis.len() as f64;
    let (lo, hi) = average_chi_square_band(2.0, trace.nis.len());
    assert!(
        avg > lo && avg < hi,
        "average NIS {avg} outside [{lo}, {hi}] over {} corrections",
        trace.nis.len()
    );
}
