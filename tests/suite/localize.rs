//! Localisation on a known map: EKF and UKF consistent in position tracking, Monte Carlo and
//! grid localisation finding the robot from nowhere where an EKF started wrong does not, the
//! kidnapped robot recovered by random-particle injection and lost without it, the
//! multi-hypothesis tracker holding the symmetric twin until the odd landmark settles it, and
//! settings no localiser can run with refused.

use nalgebra::Matrix3;
use tether::filter::{FilterStep, UnscentedParams, simulated_steps};
use tether::geometry::SE2;
use tether::localize::{
    EkfLocalizer, GridLocalizer, GridOptions, LandmarkMap, LocalizeError, Localizer, MclOptions,
    MhtOptions, MonteCarloLocalizer, MultiHypothesisLocalizer, SightingModel, Tolerance,
    UkfLocalizer, localize, score_localization,
};
use tether::sim::{Kidnap, LandmarkLayout, SimConfig, SimRun, simulate};

const GATE: f64 = 9.21;

fn map(run: &SimRun) -> LandmarkMap {
    LandmarkMap::from_points(&run.landmarks)
}

fn model(run: &SimRun) -> SightingModel {
    SightingModel::new(
        &run.config.measurement_noise,
        run.config.max_range,
        run.config.field_of_view,
    )
}

fn steps(run: &SimRun) -> Vec<FilterStep> {
    simulated_steps(run)
}

#[test]
fn ekf_and_ukf_localisation_are_consistent_in_position_tracking() {
    let checkpoints = [50, 100, 150, 200];
    let runs = 30;
    let (lo, hi) = tether::eval::average_chi_square_band(3.0, runs);
    for name in ["EKF", "UKF"] {
        let mut sums = vec![0.0; checkpoints.len()];
        for seed in 200..200 + runs as u64 {
            let run = simulate(&SimConfig {
                seed,
                steps: 200,
                landmarks: 30,
                ..SimConfig::default()
            });
            let start = run.true_poses[0];
            let prior = Matrix3::identity() * 1e-6;
            let noise = run.config.measurement_noise;
            let mut localizer: Box<dyn Localizer> = if name == "EKF" {
                Box::new(EkfLocalizer::new(&start, prior, map(&run), noise, GATE))
            } else {
                Box::new(
                    UkfLocalizer::new(
                        &start,
                        prior,
                        map(&run),
                        noise,
                        UnscentedParams::default(),
                        GATE,
                    )
                    .unwrap(),
                )
            };
            let trace = localize(localizer.as_mut(), &steps(&run), true);
            for (c, &t) in checkpoints.iter().enumerate() {
                sums[c] += tether::eval::pose_nees(
                    &trace.poses[t],
                    &trace.covariances[t],
                    &run.true_poses[t],
                )
                .unwrap()
                    / runs as f64;
            }
        }
        eprintln!(
            "{name} localisation: average NEES at steps {checkpoints:?}: {sums:.3?} (95 % band [{lo:.3}, {hi:.3}])"
        );
        for avg in sums {
            assert!(avg > lo && avg < hi, "{name}: {avg} outside [{lo}, {hi}]");
        }
    }
}

fn global_world(seed: u64) -> SimRun {
    simulate(&SimConfig {
        seed,
        steps: 300,
        ..SimConfig::default()
    })
}

/// Global localisation with unknown correspondences (the landmarks look alike) on the default
/// world: (MCL's, the grid's, a wrongly started EKF's) scores.
fn global_localisation(seed: u64) -> [tether::localize::LocalizationScore; 3] {
    let tolerance = Tolerance::default();
    let run = global_world(seed);
    let steps = steps(&run);
    let mut mcl = MonteCarloLocalizer::global(
        map(&run),
        model(&run),
        MclOptions {
            seed,
            ..MclOptions::default()
        },
    )
    .unwrap();
    let mcl = score_localization(
        &localize(&mut mcl, &steps, false),
        &run.true_poses,
        tolerance,
    );
    let mut grid = GridLocalizer::global(map(&run), model(&run), GridOptions::default()).unwrap();
    let grid = score_localization(
        &localize(&mut grid, &steps, false),
        &run.true_poses,
        tolerance,
    );
    // An EKF that believes the robot is at the map's centre, facing the other way.
    let (lo, hi) = map(&run).bounds(0.0);
    let centre = (lo + hi) / 2.0;
    let wrong = SE2::new(centre.x, centre.y, run.true_poses[0].theta + 3.0);
    let mut ekf = EkfLocalizer::new(
        &wrong,
        Matrix3::from_diagonal(&nalgebra::Vector3::new(4.0, 4.0, 1.0)),
        map(&run),
        run.config.measurement_noise,
        GATE,
    );
    let ekf = score_localization(
        &localize(&mut ekf, &steps, false),
        &run.true_poses,
        tolerance,
    );
    eprintln!(
        "seed {seed}: MCL converged at step {:?} (final {:.3} m), grid at {:?} (final {:.3} m), \
         EKF started wrong {:?} (final {:.2} m)",
        mcl.converged_at_step,
        mcl.final_position_error_m,
        grid.converged_at_step,
        grid.final_position_error_m,
        ekf.converged_at_step,
        ekf.final_position_error_m
    );
    [mcl, grid, ekf]
}

/// Steps within which global localisation must have converged (of 300).
const MCL_STEPS: usize = 150;
const GRID_STEPS: usize = 299;

fn check_global_localisation(seeds: std::ops::RangeInclusive<u64>) {
    for seed in seeds {
        let [mcl, grid, ekf] = global_localisation(seed);
        assert!(
            mcl.converged_at_step.is_some_and(|k| k <= MCL_STEPS),
            "seed {seed}: MCL {:?}",
            mcl.converged_at_step
        );
        assert!(
            grid.converged_at_step.is_some_and(|k| k <= GRID_STEPS),
            "seed {seed}: grid {:?}",
            grid.converged_at_step
        );
        assert!(ekf.converged_at_step.is_none() && ekf.final_position_error_m > 1.0);
    }
}

#[test]
fn monte_carlo_and_grid_localisation_find_the_robot_from_nowhere_and_an_ekf_started_wrong_does_not()
{
    check_global_localisation(1..=2);
}

/// The ten seeds of the issue (about a minute in a debug build):
/// `cargo test --release --test suite localize:: -- --ignored`.
#[test]
#[ignore]
fn global_localisation_on_ten_seeds() {
    check_global_localisation(1..=10);
}

/// Steps after the kidnapping within which MCL with injection must have recovered.
const RECOVERY_STEPS: usize = 100;

#[test]
fn the_kidnapped_robot_is_recovered_by_injection_and_lost_without_it() {
    let kidnap = 150;
    for seed in 1..=3 {
        let run = simulate(&SimConfig {
            seed,
            steps: 350,
            kidnap: Some(Kidnap {
                step: kidnap,
                offset: [4.0, -3.0, 1.5],
            }),
            ..SimConfig::default()
        });
        let steps = steps(&run);
        for inject in [true, false] {
            let mut mcl = MonteCarloLocalizer::tracking(
                &run.true_poses[0],
                &(Matrix3::identity() * 0.01),
                map(&run),
                model(&run),
                MclOptions {
                    seed,
                    inject,
                    ..MclOptions::default()
                },
            )
            .unwrap();
            let trace = localize(&mut mcl, &steps, false);
            let score = score_localization(&trace, &run.true_poses, Tolerance::default());
            eprintln!(
                "seed {seed}, injection {inject}: error before the kidnapping {:.3} m, \
                 converged at step {:?}, final {:.3} m, {} particles injected",
                score.position_errors[kidnap - 1],
                score.converged_at_step,
                score.final_position_error_m,
                mcl.injected()
            );
            assert!(score.position_errors[kidnap - 1] < 0.3, "tracking before");
            assert!((run.true_poses[kidnap].t - run.true_poses[kidnap - 1].t).norm() > 3.0);
            if inject {
                assert!(
                    score
                        .converged_at_step
                        .is_some_and(|k| k > kidnap && k <= kidnap + RECOVERY_STEPS),
                    "seed {seed}: {:?}",
                    score.converged_at_step
                );
            } else {
                assert_eq!(mcl.injected(), 0);
                assert!(score.converged_at_step.is_none() && score.final_position_error_m > 1.0);
            }
        }
    }
}

#[test]
fn multi_hypothesis_tracking_keeps_the_symmetric_twin_until_the_odd_landmark_settles_it() {
    let tolerance = Tolerance::default();
    for seed in 1..=3 {
        let run = simulate(&SimConfig {
            seed,
            steps: 250,
            landmarks: 31,
            layout: LandmarkLayout::Symmetric,
            ..SimConfig::default()
        });
        let odd = run.landmarks.len() - 1;
        let first_odd = run
            .steps
            .iter()
            .position(|s| s.sightings.iter().any(|x| x.landmark == Some(odd)))
            .expect("the run passes the odd landmark")
            + 1;
        let mut mht = MultiHypothesisLocalizer::global(
            map(&run),
            run.config.measurement_noise,
            MhtOptions::default(),
        );
        let mut true_probability = vec![0.0];
        let mut counts = vec![0];
        for (k, step) in steps(&run).iter().enumerate() {
            mht.predict(&step.motion);
            mht.correct(&tether::filter::observations(step, false));
            let truth = &run.true_poses[k + 1];
            true_probability.push(
                mht.hypotheses()
                    .iter()
                    .filter(|(h, _)| {
                        (h.t - truth.t).norm() < tolerance.position
                            && tether::geometry::wrap_angle(h.theta - truth.theta).abs()
                                < tolerance.heading
                    })
                    .map(|(_, p)| p)
                    .sum(),
            );
            counts.push(mht.belief_size());
        }
        let settled = 20;
        eprintln!(
            "seed {seed}: odd landmark first seen at step {first_odd}; true hypothesis probability \
             at steps {settled}, {}, {}, {}: {:.3}, {:.3}, {:.3}, {:.3}; hypotheses {:?}",
            first_odd - 1,
            first_odd + 5,
            run.steps.len(),
            true_probability[settled],
            true_probability[first_odd - 1],
            true_probability[first_odd + 5],
            true_probability[run.steps.len()],
            counts.iter().step_by(20).collect::<Vec<_>>()
        );
        assert!(first_odd > settled + 10, "the odd landmark is seen late");
        for (k, &p) in true_probability
            .iter()
            .enumerate()
            .take(first_odd)
            .skip(settled)
        {
            assert!(
                p > 0.3 && p < 0.7,
                "seed {seed}, step {k}: the twin is indistinguishable, yet {p}"
            );
        }
        for (k, p) in true_probability.iter().enumerate().skip(first_odd + 5) {
            assert!(*p > 0.9, "seed {seed}, step {k}: {p}");
        }
    }
}

#[test]
fn beam_model_parameters_learned_from_simulated_scans_recover_the_simulators() {
    use rand::{Rng, SeedableRng};
    use tether::models::BeamModel;
    // Three by two rooms of 5 m, 5 cm cells; a 180-beam scanner of 8 m over 180°.
    let grid = tether::sim::rooms_world(3, 2, 5.0, 0.05).unwrap();
    let simulator = BeamModel {
        weights: [0.75, 0.08, 0.05, 0.12],
        sigma_hit: 0.05,
        lambda_short: 0.8,
        max_range: 8.0,
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let free = grid.free_cells();
    let mut beams = Vec::new();
    for _ in 0..400 {
        let c = free[rng.random_range(0..free.len())];
        let pose = nalgebra::Vector3::new(c.x, c.y, rng.random_range(-3.1..3.1));
        let scan = tether::sim::simulate_scan(
            &grid,
            &pose,
            &tether::models::Laser::spread(180, std::f64::consts::PI, 8.0),
            &simulator,
            &mut rng,
        );
        beams.extend(scan.iter().map(|b| (b.range, b.expected)));
    }
    let learned = BeamModel::learn(&beams, &BeamModel::uniform(8.0), 300).unwrap();
    eprintln!("learned from {} simulated beams: {learned:?}", beams.len());
    for (a, b) in learned.weights.iter().zip(&simulator.weights) {
        assert!((a - b).abs() / b < 0.1, "{learned:?}");
    }
    assert!((learned.sigma_hit / simulator.sigma_hit - 1.0).abs() < 0.1);
    assert!((learned.lambda_short / simulator.lambda_short - 1.0).abs() < 0.1);
}

/// A robot driving a small circle inside a room of a floor whose doors are at seeded places,
/// scanned all round by a 72-beam laser: the floor, the motion, the true poses (the start
/// first) and the scan after every step.
struct RoomsDrive {
    grid: tether::models::OccupancyGrid,
    motion: tether::filter::Motion,
    truth: Vec<SE2>,
    scans: Vec<Vec<(f64, f64)>>,
}

fn rooms_drive(seed: u64, steps: usize) -> RoomsDrive {
    use rand::{Rng, SeedableRng};
    use tether::filter::Motion;
    use tether::models::{BeamModel, VelocityControl, VelocityNoise};
    let grid = tether::sim::random_rooms_world(3, 2, 5.0, 0.1, seed).unwrap();
    let laser = BeamModel {
        weights: [0.9, 0.03, 0.02, 0.05],
        sigma_hit: 0.03,
        lambda_short: 1.0,
        max_range: LASER_RANGE,
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    // Start in the middle third of a random room, heading anywhere.
    let (room_x, room_y) = (rng.random_range(0..3) as f64, rng.random_range(0..2) as f64);
    let mut pose = nalgebra::Vector3::new(
        room_x * 5.0 + rng.random_range(1.8..3.2),
        room_y * 5.0 + rng.random_range(1.8..3.2),
        rng.random_range(-3.1..3.1),
    );
    let motion = Motion::Velocity {
        control: VelocityControl {
            v: 0.3,
            omega: 0.6,
            dt: 0.1,
        },
        noise: VelocityNoise {
            alpha: [0.1, 0.02, 0.02, 0.1],
        },
        floor: 0.002,
    };
    let mut truth = vec![SE2::new(pose.x, pose.y, pose.z)];
    let mut scans = Vec::with_capacity(steps);
    for _ in 0..steps {
        let (next, _, r) = motion.apply(&pose);
        pose = tether::filter::sample_gaussian(&next, &r, &mut rng);
        truth.push(SE2::new(pose.x, pose.y, pose.z));
        let scan = tether::sim::simulate_scan(
            &grid,
            &pose,
            &tether::models::Laser::spread(72, std::f64::consts::TAU * 71.0 / 72.0, LASER_RANGE),
            &laser,
            &mut rng,
        );
        scans.push(scan.iter().map(|b| (b.bearing, b.range)).collect());
    }
    RoomsDrive {
        grid,
        motion,
        truth,
        scans,
    }
}

const LASER_RANGE: f64 = 8.0;

/// `drive` localised by `step` (motion, then scan, giving the estimate), from `start`.
fn score_drive(
    drive: &RoomsDrive,
    start: (SE2, Matrix3<f64>),
    mut step: impl FnMut(&tether::filter::Motion, &[(f64, f64)]) -> (SE2, Matrix3<f64>),
) -> tether::localize::LocalizationScore {
    let mut trace = tether::localize::LocalizationTrace {
        poses: vec![start.0],
        covariances: vec![start.1],
        belief_sizes: Vec::new(),
        best_probabilities: Vec::new(),
        snapshots: Vec::new(),
        step_times: Vec::new(),
        recoveries: Vec::new(),
    };
    for scan in &drive.scans {
        let (p, c) = step(&drive.motion, scan);
        trace.poses.push(p);
        trace.covariances.push(c);
    }
    score_localization(&trace, &drive.truth, Tolerance::default())
}

/// MCL with a likelihood field over 80 steps of the drive. Tracking: 500 particles from a
/// start known to 0.1 m and 0.1 rad. Global: 20000 particles over the free cells with
/// adaptive tempering (the effective sample size kept at half the particles) and roughening.
fn rooms_mcl(seed: u64, global: bool, tempering: bool) -> tether::localize::LocalizationScore {
    use tether::localize::RangeScanSensor;
    let drive = rooms_drive(seed, 80);
    let sensor = RangeScanSensor::new(drive.grid.clone(), 0.8, 0.2, 0.2, LASER_RANGE).unwrap();
    let mut mcl = if global {
        MonteCarloLocalizer::global_with(
            sensor,
            MclOptions {
                particles: 20000,
                tempering: tempering.then_some(0.5),
                seed,
                ..MclOptions::default()
            },
        )
    } else {
        MonteCarloLocalizer::tracking_with(
            &drive.truth[0],
            &(Matrix3::identity() * 0.01),
            sensor,
            MclOptions {
                particles: 500,
                seed,
                ..MclOptions::default()
            },
        )
    }
    .unwrap();
    let start = mcl.estimate_pose();
    score_drive(&drive, start, |motion, scan| {
        mcl.predict_motion(motion);
        mcl.correct_scan(scan);
        mcl.estimate_pose()
    })
}

fn check_rooms_mcl_global(seeds: std::ops::RangeInclusive<u64>) {
    for seed in seeds {
        let score = rooms_mcl(seed, true, true);
        eprintln!(
            "rooms, MCL global, seed {seed}: converged at step {:?}, final {:.3} m, {:.2}°",
            score.converged_at_step,
            score.final_position_error_m,
            score.final_heading_error_rad.to_degrees()
        );
        assert!(
            score.converged_at_step.is_some_and(|k| k <= 40),
            "seed {seed}: {:?}",
            score.converged_at_step
        );
    }
}

#[test]
fn tempered_monte_carlo_localisation_finds_the_robot_in_a_floor_of_rooms_by_its_laser() {
    check_rooms_mcl_global(1..=1);
}

/// Six seeds, and the same 20000 particles without tempering on the first three (about a
/// minute in a release build): `cargo test --release --test suite localize:: -- --ignored`.
#[test]
#[ignore]
fn tempered_monte_carlo_localisation_in_rooms_on_six_seeds() {
    check_rooms_mcl_global(1..=6);
    let plain = (1..=3)
        .filter(|&seed| {
            let score = rooms_mcl(seed, true, false);
            eprintln!(
                "rooms, MCL global without tempering, seed {seed}: converged at step {:?}",
                score.converged_at_step
            );
            score.converged_at_step.is_some_and(|k| k <= 40)
        })
        .count();
    eprintln!("without tempering: {plain} of 3");
    assert!(
        plain < 3,
        "plain MCL found the robot on every seed: tempering shows nothing"
    );
}

/// 40 steps of the drive localised globally by the histogram grid over the laser's
/// likelihood field (0.25 m, 5° cells; the field's σ of 0.25 m covers a cell).
fn rooms_grid_global(seed: u64) -> tether::localize::LocalizationScore {
    use tether::localize::RangeScanSensor;
    let drive = rooms_drive(seed, 40);
    let sensor = RangeScanSensor::new(drive.grid.clone(), 0.8, 0.2, 0.25, LASER_RANGE).unwrap();
    let mut markov = GridLocalizer::global_with(
        sensor,
        GridOptions {
            resolution: 0.25,
            heading_bins: 72,
            margin: 0.0,
            ..GridOptions::default()
        },
    )
    .unwrap();
    let start = markov.estimate_pose();
    score_drive(&drive, start, |motion, scan| {
        markov.predict_motion(motion);
        markov.correct_scan(scan);
        markov.estimate_pose()
    })
}

#[test]
fn grid_localisation_finds_the_robot_in_a_floor_of_rooms_by_its_laser() {
    let mut found = 0;
    for seed in 1..=6 {
        let score = rooms_grid_global(seed);
        eprintln!(
            "rooms, grid, seed {seed}: converged at step {:?}, final {:.3} m, {:.2}°",
            score.converged_at_step,
            score.final_position_error_m,
            score.final_heading_error_rad.to_degrees()
        );
        found += usize::from(score.converged_at_step.is_some_and(|k| k <= 10));
    }
    // Measured: 5 of 6 within 9 steps; seed 2 settles in a room turned by 90° whose doors
    // sit where the true room's do, at this cell size.
    assert!(found >= 5, "{found} of 6");
}

#[test]
fn monte_carlo_localisation_tracks_the_robot_in_a_floor_of_rooms_by_its_laser() {
    for seed in 1..=3 {
        let score = rooms_mcl(seed, false, false);
        let worst = score.position_errors.iter().copied().fold(0.0, f64::max);
        eprintln!(
            "rooms, seed {seed}: largest error {worst:.3} m, final {:.3} m, {:.2}°, NEES {:.2}",
            score.final_position_error_m,
            score.final_heading_error_rad.to_degrees(),
            score.average_nees.unwrap_or(f64::NAN)
        );
        assert_eq!(
            score.converged_at_step,
            Some(0),
            "seed {seed}: lost the robot"
        );
        assert!(score.final_position_error_m < 0.1);
    }
}

#[test]
fn a_scan_nothing_explains_leaves_every_belief_finite_and_alive() {
    let run = simulate(&SimConfig {
        steps: 40,
        ..SimConfig::default()
    });
    let mut steps = steps(&run);
    // At step 20 every sighting is 500 m away: no pose and no landmark explain it.
    for s in &mut steps[19].sightings {
        s.1.range = 500.0;
    }
    let mut localizers: Vec<(&str, Box<dyn Localizer>)> = vec![
        (
            "MCL",
            Box::new(
                MonteCarloLocalizer::tracking(
                    &run.true_poses[0],
                    &(Matrix3::identity() * 0.01),
                    map(&run),
                    model(&run),
                    MclOptions::default(),
                )
                .unwrap(),
            ),
        ),
        (
            "grid",
            Box::new(
                GridLocalizer::global(map(&run), model(&run), GridOptions::default()).unwrap(),
            ),
        ),
        (
            "MHT",
            Box::new(MultiHypothesisLocalizer::global(
                map(&run),
                run.config.measurement_noise,
                MhtOptions::default(),
            )),
        ),
    ];
    for (name, localizer) in &mut localizers {
        let trace = localize(localizer.as_mut(), &steps, false);
        assert!(
            trace
                .poses
                .iter()
                .all(|p| p.t.x.is_finite() && p.t.y.is_finite() && p.theta.is_finite()),
            "{name}: a NaN estimate"
        );
        assert!(
            trace.belief_sizes[20..].iter().all(|n| *n > 0),
            "{name}: the belief died"
        );
        let score = score_localization(&trace, &run.true_poses, Tolerance::default());
        eprintln!(
            "{name}: final error {:.3} m after the unexplained scan",
            score.final_position_error_m
        );
        assert!(score.final_position_error_m < 0.3, "{name}");
    }
}

#[test]
fn settings_no_localiser_can_run_with_are_refused() {
    let run = simulate(&SimConfig {
        steps: 5,
        ..SimConfig::default()
    });
    let zero = MclOptions {
        particles: 0,
        ..MclOptions::default()
    };
    assert_eq!(
        MonteCarloLocalizer::global(map(&run), model(&run), zero).err(),
        Some(LocalizeError::NoParticles)
    );
    for resolution in [0.0, -1.0, f64::NAN] {
        let e = GridLocalizer::global(
            map(&run),
            model(&run),
            GridOptions {
                resolution,
                ..GridOptions::default()
            },
        )
        .err()
        .unwrap();
        assert!(matches!(e, LocalizeError::Resolution(_)), "{e}");
        assert!(e.to_string().contains("positive length"));
    }
    let walls = {
        let mut g =
            tether::models::OccupancyGrid::new(4, 4, 0.5, nalgebra::Vector2::zeros()).unwrap();
        for j in 0..4 {
            for i in 0..4 {
                g.set(i, j, true);
            }
        }
        g
    };
    assert_eq!(
        tether::localize::RangeScanSensor::new(walls, 0.8, 0.2, 0.2, 8.0).err(),
        Some(LocalizeError::NoFreeCell)
    );
    let empty = LandmarkMap::default();
    assert_eq!(
        GridLocalizer::global(empty.clone(), model(&run), GridOptions::default()).err(),
        Some(LocalizeError::EmptyMap)
    );
    assert_eq!(
        MonteCarloLocalizer::global(empty, model(&run), MclOptions::default()).err(),
        Some(LocalizeError::EmptyMap)
    );
}
