//! FastSLAM 1.0 and 2.0 on the shared models: accuracy against EKF-SLAM on the default world,
//! the motion proposal's particle depletion where odometry is poor, per-particle association
//! under clutter, landmark filters equal to EKF-SLAM's when the path is known, maps that share
//! their nodes, underflowing weights kept by the log-weights, and clear refusals of settings it
//! cannot run with.

use nalgebra::{Matrix3, Vector2};
use tether::eval::accuracy;
use tether::filter::{
    AssociationOptions, Correspondence, EkfSlam, FastSlam, FastSlamError, FastSlamOptions,
    FastSlamVersion, FilterStep, FilterTrace, OnlineSlam, run_ekf, run_fastslam,
    run_fastslam_steps, simulated_steps,
};
use tether::models::{RangeBearing, VelocityNoise};
use tether::sim::{SimConfig, SimRun, simulate};

fn labelled(t: &FilterTrace) -> Vec<(usize, Vector2<f64>)> {
    t.landmarks
        .iter()
        .filter_map(|(l, m, _)| l.map(|l| (l, *m)))
        .collect()
}

fn ate(run: &SimRun, t: &FilterTrace) -> f64 {
    accuracy(&t.poses, &run.true_poses, &labelled(t), &run.landmarks).ate
}

fn options(version: FastSlamVersion, seed: u64) -> FastSlamOptions {
    FastSlamOptions {
        version,
        particles: 100,
        seed,
        ..FastSlamOptions::default()
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn fastslam2_with_100_particles_against_ekf_slam_on_the_default_world() {
    let (mut ekf, mut fs1, mut fs2) = (Vec::new(), Vec::new(), Vec::new());
    for seed in 1..=10 {
        let run = simulate(&SimConfig {
            seed,
            ..SimConfig::default()
        });
        ekf.push(ate(&run, &run_ekf(&run, Correspondence::Known)));
        let one = run_fastslam(&run, options(FastSlamVersion::MotionProposal, seed)).unwrap();
        let two = run_fastslam(&run, options(FastSlamVersion::MeasurementProposal, seed)).unwrap();
        assert!(one.warnings.is_empty() && two.warnings.is_empty());
        assert_eq!(two.landmarks.len(), labelled(&two).len());
        fs1.push(ate(&run, &one));
        fs2.push(ate(&run, &two));
    }
    let ratio = mean(&fs2) / mean(&ekf);
    eprintln!(
        "mean ATE over seeds 1-10, 100 particles: EKF-SLAM {:.4} m, FastSLAM 2.0 {:.4} m ({ratio:.2}x), \
         FastSLAM 1.0 {:.4} m",
        mean(&ekf),
        mean(&fs2),
        mean(&fs1),
    );
    // Measured 1.42x here (1.57x, 1.57x, 1.68x with the sampling seeds offset by 100, 200,
    // 300); 1000 particles bring it to 1.1x. The bound leaves room for the sampling.
    assert!(ratio < 1.6, "FastSLAM 2.0 at {ratio} x EKF-SLAM's ATE");
}

/// Odometry 16 times noisier than the default world's, against the same accurate sensor.
fn poor_odometry(seed: u64) -> SimRun {
    let d = SimConfig::default();
    simulate(&SimConfig {
        seed,
        steps: 300,
        motion_noise: VelocityNoise {
            alpha: d.motion_noise.alpha.map(|a| 16.0 * a),
        },
        ..d
    })
}

#[test]
fn the_motion_proposal_depletes_where_odometry_is_poor_and_the_sensor_is_accurate() {
    let (mut ess1, mut ess2, mut min1, mut min2) = (Vec::new(), Vec::new(), f64::MAX, f64::MAX);
    for seed in 1..=5 {
        let run = poor_odometry(seed);
        let one = run_fastslam(&run, options(FastSlamVersion::MotionProposal, seed)).unwrap();
        let two = run_fastslam(&run, options(FastSlamVersion::MeasurementProposal, seed)).unwrap();
        ess1.push(mean(&one.effective_sample_sizes));
        ess2.push(mean(&two.effective_sample_sizes));
        min1 = one
            .effective_sample_sizes
            .iter()
            .copied()
            .fold(min1, f64::min);
        min2 = two
            .effective_sample_sizes
            .iter()
            .copied()
            .fold(min2, f64::min);
    }
    eprintln!(
        "effective sample size of 100 (mean, smallest): FastSLAM 1.0 {:.1}, {min1:.2}; 2.0 {:.1}, {min2:.2}",
        mean(&ess1),
        mean(&ess2)
    );
    assert!(mean(&ess1) < 0.5 * mean(&ess2));
    assert!(min1 < 1.5, "1.0 collapsed onto one particle at some step");
}

#[test]
fn unknown_correspondences_with_clutter_associate_per_particle() {
    let mut stats = Vec::new();
    for seed in 1..=3 {
        let run = simulate(&SimConfig {
            seed,
            clutter: 0.05,
            ..SimConfig::default()
        });
        let association = AssociationOptions {
            max_range: run.config.max_range,
            field_of_view: run.config.field_of_view,
            ..AssociationOptions::default()
        };
        let trace = run_fastslam(
            &run,
            FastSlamOptions {
                correspondence: Correspondence::MaximumLikelihood(association),
                ..options(FastSlamVersion::MeasurementProposal, seed)
            },
        )
        .unwrap();
        let s = trace.stats;
        eprintln!(
            "seed {seed}: precision {:.3}, recall {:.3}, {} clutter sightings, {} associated, \
             {} landmarks mapped of {}, ATE {:.3} m",
            s.precision(),
            s.recall(),
            s.clutter_sightings,
            s.clutter_associated,
            labelled(&trace).len(),
            run.landmarks.len(),
            ate(&run, &trace)
        );
        assert!(s.clutter_sightings > 0);
        stats.push(s);
    }
    for s in stats {
        assert!(s.precision() >= 0.95 && s.recall() >= 0.95, "{s:?}");
    }
}

/// The run with its motion noise removed from the model: every particle follows the commanded
/// path exactly, as EKF-SLAM's robot does with a zero motion covariance.
fn known_path_steps(run: &SimRun) -> Vec<FilterStep> {
    simulated_steps(run)
        .into_iter()
        .map(|mut s| {
            if let tether::filter::Motion::Velocity { noise, floor, .. } = &mut s.motion {
                *noise = VelocityNoise { alpha: [0.0; 4] };
                *floor = 0.0;
            }
            s
        })
        .collect()
}

#[test]
fn with_the_path_known_every_landmark_filter_is_ekf_slams_marginal() {
    let run = simulate(&SimConfig {
        steps: 150,
        ..SimConfig::default()
    });
    let steps = known_path_steps(&run);
    let noise = run.config.measurement_noise;
    let mut ekf = EkfSlam::new(
        &run.true_poses[0],
        Matrix3::zeros(),
        noise,
        Correspondence::Known,
    );
    let ekf_trace = tether::filter::run_steps(&mut ekf, true, &steps);
    for version in [
        FastSlamVersion::MotionProposal,
        FastSlamVersion::MeasurementProposal,
    ] {
        let trace = run_fastslam_steps(
            &run.true_poses[0],
            noise,
            FastSlamOptions {
                particles: 3,
                ..options(version, 1)
            },
            &steps,
        )
        .unwrap();
        assert_eq!(trace.landmarks.len(), ekf_trace.landmarks.len());
        let mut worst: f64 = 0.0;
        let mut ekf_map = ekf_trace.landmarks.clone();
        ekf_map.sort_by_key(|(label, _, _)| *label);
        for ((la, ma, ca), (lb, mb, cb)) in trace.landmarks.iter().zip(&ekf_map) {
            assert_eq!(la, lb);
            worst = worst.max((ma - mb).norm()).max((ca - cb).norm());
        }
        for (a, b) in trace.poses.iter().zip(&ekf_trace.poses) {
            worst = worst.max((a.t - b.t).norm());
        }
        eprintln!("{version:?}: largest difference from EKF-SLAM {worst:.2e}");
        assert!(worst < 1e-9, "{version:?}: {worst}");
    }
}

#[test]
fn particles_share_their_maps() {
    // 1000 landmarks, a short-range sensor, three loops: particles descend from common
    // ancestors within a few hundred steps, and what an ancestor mapped before stays one
    // copy shared by its descendants.
    let run = simulate(&SimConfig {
        landmarks: 1000,
        max_range: 1.5,
        steps: 1500,
        ..SimConfig::default()
    });
    let particles = 100;
    let trace = run_fastslam(
        &run,
        FastSlamOptions {
            particles,
            ..options(FastSlamVersion::MeasurementProposal, 1)
        },
    )
    .unwrap();
    // A landmark filter is a 2-vector, a 2×2 covariance and a counter (56 bytes), copied into
    // every particle without sharing.
    let mapped = trace.landmarks.len();
    let copied = particles * mapped * 56;
    eprintln!(
        "{particles} particles, {mapped} landmarks mapped: peak state {} bytes, {:.1} % of unshared copies",
        trace.peak_state_bytes,
        100.0 * trace.peak_state_bytes as f64 / copied as f64
    );
    // Measured 69.6 %, tree nodes and the particles themselves included.
    assert!(mapped > 400);
    assert!(trace.peak_state_bytes < copied * 4 / 5);
}

#[test]
fn underflowing_weights_are_reported_and_kept_by_the_log_weights() {
    let run = simulate(&SimConfig {
        steps: 60,
        ..SimConfig::default()
    });
    let mut steps = simulated_steps(&run);
    // At step 40 a known landmark is reported 10 km away: every particle's likelihood is
    // exp(−5·10⁹), zero in floating point.
    let k = (0..steps.len())
        .find(|&k| k >= 39 && !steps[k].sightings.is_empty())
        .unwrap();
    steps[k].sightings[0].1 = RangeBearing {
        range: 1e4,
        bearing: 0.0,
    };
    let trace = run_fastslam_steps(
        &run.true_poses[0],
        run.config.measurement_noise,
        options(FastSlamVersion::MeasurementProposal, 1),
        &steps,
    )
    .unwrap();
    // The landmark took the sighting (the correspondence is known), so the steps after it
    // underflow too; none before it does.
    assert!(!trace.warnings.is_empty());
    assert!(
        trace.warnings[0].starts_with(&format!("step {}:", k + 1)),
        "{}",
        trace.warnings[0]
    );
    assert!(trace.warnings[0].contains("underflow"));
    assert!(
        trace
            .poses
            .iter()
            .all(|p| p.t.x.is_finite() && p.theta.is_finite())
    );
    assert!(trace.effective_sample_sizes.iter().all(|e| e.is_finite()));
}

#[test]
fn settings_it_cannot_run_with_are_refused_before_the_run() {
    let run = simulate(&SimConfig {
        steps: 5,
        ..SimConfig::default()
    });
    let try_with = |o: FastSlamOptions| {
        FastSlam::new(&run.true_poses[0], run.config.measurement_noise, o).err()
    };
    let base = FastSlamOptions::default();
    assert_eq!(
        try_with(FastSlamOptions {
            particles: 0,
            ..base
        }),
        Some(FastSlamError::NoParticles)
    );
    for t in [0.0, -0.5, 1.5, f64::NAN] {
        let e = try_with(FastSlamOptions {
            resample_threshold: t,
            ..base
        })
        .unwrap();
        assert!(e.to_string().contains("(0, 1]"), "{e}");
    }
    let gate = Correspondence::MaximumLikelihood(AssociationOptions {
        gate: 0.0,
        ..AssociationOptions::default()
    });
    assert!(matches!(
        try_with(FastSlamOptions {
            correspondence: gate,
            ..base
        }),
        Some(FastSlamError::Gate(_))
    ));
    assert!(
        try_with(FastSlamOptions {
            resample_threshold: 1.0,
            ..base
        })
        .is_none()
    );
    let f = FastSlam::new(&run.true_poses[0], run.config.measurement_noise, base).unwrap();
    assert_eq!(f.particle_poses().len(), 100);
    assert!(OnlineSlam::particle_poses(&f).is_some());
}

/// The README's table beside the default-world test: FastSLAM 2.0 against EKF-SLAM with the
/// sampling seeds offset, and with 1000 particles, with the cloud's NEES at steps 100, 200,
/// 400 (about a minute in a release build): `cargo test --release --test suite fastslam:: --
/// --ignored --nocapture`.
#[test]
#[ignore]
fn particle_count_sampling_seed_and_consistency_table() {
    let runs: Vec<SimRun> = (1..=10)
        .map(|seed| {
            simulate(&SimConfig {
                seed,
                ..SimConfig::default()
            })
        })
        .collect();
    let ekf = mean(
        &runs
            .iter()
            .map(|r| ate(r, &run_ekf(r, Correspondence::Known)))
            .collect::<Vec<_>>(),
    );
    let mut nees_at_200 = Vec::new();
    for (particles, offset) in [(100, 0), (100, 100), (100, 200), (100, 300), (1000, 0)] {
        let (mut ates, mut nees) = (Vec::new(), [0.0; 3]);
        for (k, run) in runs.iter().enumerate() {
            let trace = run_fastslam(
                run,
                FastSlamOptions {
                    particles,
                    ..options(FastSlamVersion::MeasurementProposal, k as u64 + 1 + offset)
                },
            )
            .unwrap();
            ates.push(ate(run, &trace));
            for (n, step) in nees.iter_mut().zip([100, 200, 400]) {
                *n += tether::eval::pose_nees(
                    &trace.poses[step],
                    &trace.pose_covariances[step],
                    &run.true_poses[step],
                )
                .unwrap()
                    / runs.len() as f64;
            }
        }
        eprintln!(
            "{particles} particles, sampling seeds +{offset}: ATE {:.2}x EKF-SLAM's, NEES at steps 100/200/400 {:.1} / {:.1} / {:.1}",
            mean(&ates) / ekf,
            nees[0],
            nees[1],
            nees[2]
        );
        if offset == 0 {
            nees_at_200.push(nees[1]);
        }
    }
    assert!(
        nees_at_200[1] < nees_at_200[0],
        "more particles, a more consistent cloud"
    );
}
