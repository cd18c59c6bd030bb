//! UKF-SLAM: consistent over Monte Carlo runs (robot-pose NEES in its 95 % band), as accurate
//! as EKF-SLAM on the same runs, and refusing sigma-point parameters that cannot work.

use tether::eval::accuracy;
use tether::filter::{Correspondence, UnscentedParams, run_ekf, run_ukf_steps, simulated_steps};
use tether::sim::{SimConfig, SimRun, simulate};

fn world(seed: u64) -> SimConfig {
    SimConfig {
        landmarks: 20,
        steps: 200,
        seed,
        ..SimConfig::default()
    }
}

fn ukf(run: &SimRun) -> tether::filter::FilterTrace {
    run_ukf_steps(
        &run.true_poses[0],
        run.config.measurement_noise,
        UnscentedParams::default(),
        &simulated_steps(run),
    )
    .unwrap()
}

#[test]
fn robot_pose_nees_is_consistent_over_monte_carlo_runs() {
    let checkpoints = [50, 100, 150, 200];
    let (averages, (lo, hi)) = crate::common::average_pose_nees(100..130, &checkpoints, world, ukf);
    for (&t, &avg) in checkpoints.iter().zip(&averages) {
        eprintln!("UKF step {t}: average NEES {avg:.3} (95 % band [{lo:.3}, {hi:.3}])");
        assert!(
            avg > lo && avg < hi,
            "step {t}: average NEES {avg} outside [{lo}, {hi}]"
        );
    }
}

#[test]
fn as_accurate_as_ekf_slam_on_the_same_runs() {
    let (mut ukf_ate, mut ekf_ate) = (0.0, 0.0);
    for seed in 1..=5 {
        let run = simulate(&SimConfig {
            seed,
            ..SimConfig::default()
        });
        let u = ukf(&run);
        let e = run_ekf(&run, Correspondence::Known);
        let labelled = |t: &tether::filter::FilterTrace| -> Vec<(usize, nalgebra::Vector2<f64>)> {
            t.landmarks
                .iter()
                .filter_map(|(l, m, _)| l.map(|l| (l, *m)))
                .collect()
        };
        ukf_ate += accuracy(&u.poses, &run.true_poses, &labelled(&u), &run.landmarks).ate;
        ekf_ate += accuracy(&e.poses, &run.true_poses, &labelled(&e), &run.landmarks).ate;
    }
    eprintln!(
        "mean ATE over 5 runs: UKF {:.4} m, EKF {:.4} m",
        ukf_ate / 5.0,
        ekf_ate / 5.0
    );
    assert!(
        ukf_ate < 1.2 * ekf_ate,
        "UKF {ukf_ate} against EKF {ekf_ate}"
    );
}

#[test]
fn sigma_point_parameters_that_cannot_work_are_refused() {
    let run = simulate(&world(1));
    let bad = UnscentedParams {
        alpha: 1.5,
        ..UnscentedParams::default()
    };
    let err = run_ukf_steps(
        &run.true_poses[0],
        run.config.measurement_noise,
        bad,
        &simulated_steps(&run),
    )
    .map(|_| ())
    .unwrap_err();
    assert!(err.to_string().contains("alpha must be in (0, 1]"), "{err}");
}
