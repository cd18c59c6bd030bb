//! Inertial fusion of simulated runs: accuracy against the truth, the smoother against the
//! batch optimum of the same graph, consistency (NEES) over 30 runs, and refused input.

use nalgebra::{DMatrix, DVector, Vector3, Vector6};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use tether::eval::chi_square_quantile;
use tether::factors::GpsFix;
use tether::factors::inertial::ImuSample;
use tether::factors::inertial::{ImuBias, NavState};
use tether::geometry::SE3;
use tether::graph::Variable;
use tether::pipeline::{FusionError, FusionOptions, InertialFusion, keyframe_keys};
use tether::sim::{InertialRun, InertialRunConfig, TrueState, simulate_inertial_run};
use tether::solve;

fn truth_at(run: &InertialRun, t: f64) -> &TrueState {
    let k = (t * run.config.imu_rate).round() as usize;
    let s = &run.truth[k];
    assert!((s.t - t).abs() < 1e-9, "no truth at {t}");
    s
}

fn fused(
    run: &InertialRun,
    start: NavState,
    bias: ImuBias,
    options: FusionOptions,
) -> InertialFusion {
    let mut fusion = InertialFusion::new(run.config.imu, start, bias, 0.0, options).unwrap();
    fusion.fuse(&run.imu, &run.gps).unwrap();
    fusion
}

#[test]
fn a_fused_run_follows_the_truth_and_learns_the_biases() {
    let run = simulate_inertial_run(&InertialRunConfig {
        duration: 60.0,
        ..InertialRunConfig::default()
    });
    let start = run.truth[0];
    // The biases start unknown (zero); the GPS and the IMU factors find them.
    let fusion = fused(
        &run,
        start.state,
        ImuBias::default(),
        FusionOptions::default(),
    );
    let keyframes = fusion.keyframes();
    assert_eq!(keyframes.len(), 61);
    let squared: f64 = keyframes
        .iter()
        .map(|k| {
            (k.state.pose.translation - truth_at(&run, k.t).state.pose.translation).norm_squared()
        })
        .sum();
    let rms = (squared / keyframes.len() as f64).sqrt();
    let last = keyframes.last().unwrap();
    let truth = truth_at(&run, last.t);
    let (gyro_error, accel_error) = (
        (last.bias.gyro - truth.bias.gyro).norm(),
        (last.bias.accel - truth.bias.accel).norm(),
    );
    let velocity_error = (last.state.velocity - truth.state.velocity).norm();
    let k = keyframes.len() as u64 - 1;
    let velocity_sigma = fusion
        .smoother()
        .marginal_covariance(keyframe_keys(k)[1])
        .unwrap()
        .trace()
        .sqrt();
    eprintln!(
        "position RMS {rms:.3} m over {} keyframes; last velocity error {velocity_error:.3} m/s (σ {velocity_sigma:.3}); \
         bias errors: accel {accel_error:.2e} of {:.2e}, gyro {gyro_error:.2e} of {:.2e}",
        keyframes.len(),
        truth.bias.accel.norm(),
        truth.bias.gyro.norm()
    );
    // GPS alone (σ 0.5 m per axis) would leave 0.87 m RMS.
    assert!(rms < 0.3, "position RMS {rms} m");
    assert!(
        velocity_error < 3.0 * velocity_sigma,
        "velocity error {velocity_error} m/s"
    );
    // The biases, unknown (zero) at the start, are learnt: most of each is found.
    assert!(
        gyro_error < 0.3 * truth.bias.gyro.norm(),
        "gyro bias error {gyro_error}"
    );
    assert!(
        accel_error < 0.5 * truth.bias.accel.norm(),
        "accel bias error {accel_error}"
    );
}

#[test]
fn the_smoother_ends_at_the_batch_optimum_of_its_graph() {
    let run = simulate_inertial_run(&InertialRunConfig {
        duration: 30.0,
        seed: 5,
        ..InertialRunConfig::default()
    });
    let start = run.truth[0];
    let fusion = fused(&run, start.state, start.bias, FusionOptions::default());
    let graph = fusion.smoother().graph();
    let incremental = graph.chi2(&fusion.smoother().estimate()).unwrap();
    let mut batch = fusion.smoother().estimate();
    solve::optimize(graph, &mut batch, &[], &solve::Options::default()).unwrap();
    let optimum = graph.chi2(&batch).unwrap();
    eprintln!("chi2 incremental {incremental:.6}, batch {optimum:.6}");
    assert!(
        incremental / optimum - 1.0 < 1e-3,
        "{incremental} vs {optimum}"
    );
}

/// `[Log(x̂⁻¹ x), v − v̂, b − b̂]` of the truth against keyframe `k`'s estimate.
fn state_error(fusion: &InertialFusion, k: u64, truth: &TrueState) -> DVector<f64> {
    let [x, v, b] = keyframe_keys(k);
    let s = fusion.smoother();
    let pose = *s.value(x).unwrap().as_pose3().unwrap();
    let velocity = Vector3::from_column_slice(s.value(v).unwrap().as_vector().unwrap());
    let bias = Vector6::from_column_slice(s.value(b).unwrap().as_vector().unwrap());
    let mut e = DVector::zeros(15);
    e.rows_mut(0, 6)
        .copy_from(&pose.between(&truth.state.pose).log());
    e.rows_mut(6, 3)
        .copy_from(&(truth.state.velocity - velocity));
    e.rows_mut(9, 6).copy_from(&(truth.bias.to_vector() - bias));
    e
}

#[test]
fn the_latest_state_is_consistent_over_30_runs() {
    let runs = 30;
    let options = FusionOptions::default();
    let mut nees_sum = 0.0;
    for seed in 0..runs {
        let run = simulate_inertial_run(&InertialRunConfig {
            duration: 20.0,
            imu_rate: 100.0,
            seed: 100 + seed,
            ..InertialRunConfig::default()
        });
        // The start drawn from the priors the fusion is told.
        let truth0 = run.truth[0];
        let mut rng = StdRng::seed_from_u64(seed);
        let unit = Normal::new(0.0, 1.0).unwrap();
        let mut draw = |sigma: f64| Vector3::from_fn(|_, _| unit.sample(&mut rng) * sigma);
        let delta = Vector6::from_iterator(
            draw(options.prior_position_sigma)
                .iter()
                .chain(draw(options.prior_rotation_sigma).iter())
                .copied(),
        );
        let start = NavState::new(
            truth0.state.pose.retract(&delta),
            truth0.state.velocity + draw(options.prior_velocity_sigma),
        );
        let bias = ImuBias::new(
            truth0.bias.accel + draw(options.prior_accel_bias_sigma),
            truth0.bias.gyro + draw(options.prior_gyro_bias_sigma),
        );
        let mut fusion = fused(&run, start, bias, options.clone());
        // Converge the last linearisation (NEES is about the estimator, not its schedule).
        *fusion.smoother_mut().options_mut() =
            tether::incremental::SmootherOptions::exact(10, 1e-10);
        let last = fusion.keyframes().len() as u64 - 1;
        let t = fusion.keyframes().last().unwrap().t;
        fusion
            .smoother_mut()
            .update(Default::default(), Default::default(), &[])
            .unwrap();
        let e = state_error(&fusion, last, truth_at(&run, t));
        let covariance: DMatrix<f64> = fusion
            .smoother()
            .joint_marginal(&keyframe_keys(last))
            .unwrap();
        let nees = e.dot(&(covariance.cholesky().unwrap().solve(&e)));
        nees_sum += nees;
    }
    let dof = 15.0 * runs as f64;
    let (low, high) = (
        chi_square_quantile(0.025, dof) / runs as f64,
        chi_square_quantile(0.975, dof) / runs as f64,
    );
    let mean = nees_sum / runs as f64;
    eprintln!("mean NEES {mean:.2} over {runs} runs (15 dof; 95 % band {low:.2}–{high:.2})");
    assert!(
        (low..=high).contains(&mean),
        "mean NEES {mean} outside [{low}, {high}]"
    );
}

#[test]
fn bad_samples_and_fixes_are_refused_and_change_nothing() {
    let run = simulate_inertial_run(&InertialRunConfig {
        duration: 3.0,
        ..InertialRunConfig::default()
    });
    let start = run.truth[0];
    let mut fusion = InertialFusion::new(
        run.config.imu,
        start.state,
        start.bias,
        0.0,
        FusionOptions::default(),
    )
    .unwrap();
    for s in &run.imu[..300] {
        fusion.imu(s).unwrap();
    }
    let before = (fusion.keyframes(), fusion.smoother().graph().len());
    let at = |t: f64| ImuSample { t, ..run.imu[300] };
    let refused = [
        fusion.imu(&at(run.imu[299].t)).unwrap_err(),
        fusion.imu(&at(run.imu[100].t)).unwrap_err(),
        fusion
            .imu(&ImuSample {
                accel: Vector3::new(f64::NAN, 0.0, 0.0),
                ..run.imu[300]
            })
            .unwrap_err(),
        fusion.imu(&at(run.imu[299].t + 0.8)).unwrap_err(),
        fusion
            .gps(&GpsFix {
                t: 1.6,
                position: Vector3::zeros(),
                sigma: 0.0,
            })
            .unwrap_err(),
        fusion
            .gps(&GpsFix {
                t: 1.0,
                position: Vector3::zeros(),
                sigma: 1.0,
            })
            .unwrap_err(),
    ];
    assert!(
        matches!(refused[0], FusionError::OutOfOrder { .. }),
        "{}",
        refused[0]
    );
    assert!(
        matches!(refused[1], FusionError::OutOfOrder { .. }),
        "{}",
        refused[1]
    );
    assert!(matches!(refused[2], FusionError::Imu(_)), "{}", refused[2]);
    assert!(
        matches!(refused[3], FusionError::Gap { .. }),
        "{}",
        refused[3]
    );
    assert!(
        matches!(refused[4], FusionError::BadFix { .. }),
        "{}",
        refused[4]
    );
    assert!(
        matches!(refused[5], FusionError::OutOfOrder { .. }),
        "{}",
        refused[5]
    );
    assert_eq!(
        (fusion.keyframes(), fusion.smoother().graph().len()),
        before
    );
    // … and the run goes on as if they had not come.
    for s in &run.imu[300..] {
        fusion.imu(s).unwrap();
    }
    let bad_options = FusionOptions {
        max_imu_gap: 2.0,
        ..FusionOptions::default()
    };
    assert!(matches!(
        InertialFusion::new(run.config.imu, start.state, start.bias, 0.0, bad_options),
        Err(FusionError::InvalidOptions(_))
    ));
    let _ = (SE3::identity(), Variable::Pose3(SE3::identity()));
}
