//! SEIF against EKF-SLAM on the same simulated runs: without sparsification and with exact
//! mean recovery the information form is the moment form, to 1e-9; with a bounded active set
//! its error stays within a small factor of the EKF's.

use nalgebra::Matrix3;
use tether::eval::accuracy;
use tether::filter::{
    Correspondence, EkfSlam, MeanRecovery, Seif, SeifOptions, run_ekf, run_seif, run_steps,
    simulated_steps,
};
use tether::sim::{SimConfig, simulate};

fn world(landmarks: usize, steps: usize, seed: u64) -> tether::sim::SimRun {
    simulate(&SimConfig {
        landmarks,
        steps,
        seed,
        ..SimConfig::default()
    })
}

#[test]
fn seif_without_sparsification_equals_ekf_slam() {
    let run = world(15, 120, 4);
    let steps = simulated_steps(&run);
    let noise = run.config.measurement_noise;
    let prior = Matrix3::from_diagonal_element(1e-4);
    let mut ekf = EkfSlam::new(&run.true_poses[0], prior, noise, Correspondence::Known);
    let options = SeifOptions {
        active_landmarks: None,
        recovery: MeanRecovery::Exact,
        ..SeifOptions::default()
    };
    let mut seif = Seif::new(&run.true_poses[0], &prior, noise, options).unwrap();
    let ekf_trace = run_steps(&mut ekf, true, &steps);
    let seif_trace = run_steps(&mut seif, true, &steps);
    let mut worst_pose = 0.0f64;
    for (a, b) in ekf_trace.poses.iter().zip(&seif_trace.poses) {
        worst_pose = worst_pose.max((a.to_vector() - b.to_vector()).amax());
    }
    assert!(worst_pose < 1e-9, "poses differ by {worst_pose:e}");
    let (mean, covariance) = seif.dense_moments().unwrap();
    assert_eq!(mean.len(), ekf.mean().len());
    assert!(ekf.landmarks().len() >= 8, "most landmarks were mapped");
    let mean_gap = (&mean - ekf.mean()).amax();
    let cov_gap = (&covariance - ekf.covariance()).amax() / ekf.covariance().amax();
    assert!(mean_gap < 1e-9, "means differ by {mean_gap:e}");
    assert!(
        cov_gap < 1e-9,
        "covariances differ by {cov_gap:e} (relative)"
    );
}

/// With the default bounded active set (8 landmarks, while about 10 are in view per step),
/// SEIF's trajectory error stays within 2.5× EKF-SLAM's on every one of ten runs, and about
/// equal on average.
#[test]
fn sparse_seif_stays_close_to_ekf_slam() {
    let mut ratios = Vec::new();
    for seed in 1..=10 {
        let run = world(100, 1000, seed);
        let ekf = accuracy_of(&run, &run_ekf(&run, Correspondence::Known));
        let seif = accuracy_of(&run, &run_seif(&run, SeifOptions::default()));
        ratios.push(seif / ekf);
    }
    let mean_ratio = ratios.iter().sum::<f64>() / ratios.len() as f64;
    assert!(
        ratios.iter().all(|&r| r < 2.5) && mean_ratio < 1.25,
        "SEIF/EKF trajectory error ratios {ratios:?}"
    );
}

fn accuracy_of(run: &tether::sim::SimRun, trace: &tether::filter::FilterTrace) -> f64 {
    let truth: Vec<_> = run.true_poses.clone();
    accuracy(&trace.poses, &truth, &[], &[]).ate
}

/// With unknown correspondences and 5 % clutter, SEIF's maximum-likelihood association (the
/// EKF's gate and provisional list, with `S` from SEIF's local information) stays precise, uses
/// most sightings, and keeps the trajectory close to SEIF with known correspondences.
#[test]
fn seif_with_unknown_correspondences_associates_reliably() {
    use tether::filter::AssociationOptions;
    let config = SimConfig {
        landmarks: 40,
        steps: 400,
        seed: 7,
        clutter: 0.05,
        ..SimConfig::default()
    };
    let run = simulate(&config);
    let association = AssociationOptions {
        max_range: config.max_range,
        field_of_view: config.field_of_view,
        ..AssociationOptions::default()
    };
    let unknown = run_seif(
        &run,
        SeifOptions {
            correspondence: Correspondence::MaximumLikelihood(association),
            ..SeifOptions::default()
        },
    );
    let known = run_seif(&run, SeifOptions::default());
    let s = unknown.stats;
    assert!(s.clutter_sightings > 0);
    assert!(s.precision() > 0.97 && s.recall() > 0.8, "{s:?}");
    let (a, b) = (accuracy_of(&run, &unknown), accuracy_of(&run, &known));
    eprintln!(
        "precision {:.4} recall {:.4}, ATE unknown {a:.4} m, known {b:.4} m",
        s.precision(),
        s.recall()
    );
    assert!(a < 2.0 * b, "ATE unknown {a} vs known {b}");
}

/// SEIF with the default sparsification at the start of a 60-landmark, 300-step run, with the
/// run's steps and its active-set bound.
fn sparse_seif_on_a_run() -> (Seif, Vec<tether::filter::FilterStep>, usize) {
    let run = world(60, 300, 2);
    let prior = Matrix3::from_diagonal_element(tether::filter::SEIF_INITIAL_VARIANCE);
    let options = SeifOptions::default();
    let seif = Seif::new(
        &run.true_poses[0],
        &prior,
        run.config.measurement_noise,
        options,
    )
    .unwrap();
    (
        seif,
        simulated_steps(&run),
        options.active_landmarks.unwrap(),
    )
}

/// Sparsification bounds the active set after every step, whatever the number in view.
#[test]
fn sparsification_bounds_the_active_landmarks() {
    let (mut seif, steps, limit) = sparse_seif_on_a_run();
    let mut most_in_view = 0;
    for step in &steps {
        let observed = tether::filter::observations(step, true);
        most_in_view = most_in_view.max(observed.len());
        tether::filter::advance(&mut seif, &step.motion, &observed);
        assert!(seif.active_landmarks() <= limit);
    }
    assert!(
        most_in_view > limit,
        "the bound was exercised ({most_in_view} in view)"
    );
}

#[test]
fn the_sparse_information_matrix_is_the_dense_one_with_the_robot_linked_to_active_landmarks_only() {
    let (mut seif, steps, limit) = sparse_seif_on_a_run();
    for step in &steps {
        let observed = tether::filter::observations(step, true);
        tether::filter::advance(&mut seif, &step.motion, &observed);
    }
    let sparse = seif.information();
    let (dense, _) = seif.dense_information();
    let n = dense.nrows();
    assert_eq!(sparse.shape(), (n, n));
    let mut from_sparse = nalgebra::DMatrix::<f64>::zeros(n, n);
    for (&v, (r, c)) in sparse.iter() {
        from_sparse[(r, c)] += v;
    }
    assert!(
        from_sparse == dense,
        "the sparse Ω differs from the dense one by {}",
        (&from_sparse - &dense).abs().max()
    );
    // The links are stored in both directions and updated apart: symmetric to rounding.
    let asymmetry = (&from_sparse - from_sparse.transpose()).abs().max();
    assert!(
        asymmetry <= 1e-12 * dense.abs().max(),
        "Ω is not symmetric: {asymmetry}"
    );
    // The robot's rows reach its own block and at most `limit` landmarks (2 columns each).
    let robot_columns = (0..n)
        .filter(|&c| (0..3).any(|r| sparse.get(r, c).is_some()))
        .count();
    assert!(
        robot_columns <= 3 + 2 * limit,
        "{robot_columns} columns in the robot's rows"
    );
    assert!(
        sparse.nnz() < n * n / 2,
        "{} of {} entries stored",
        sparse.nnz(),
        n * n
    );
}
