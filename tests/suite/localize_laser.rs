//! Localisation by laser on occupancy maps, over simulated laser runs (`sim::simulate_laser_run`,
//! the runs `tether simulate --world` writes): KLD-sampling shrinking a global cloud once it
//! has converged, the map-consistent motion model keeping particles out of walls, and beliefs
//! that collapse re-initialised and reported.

use nalgebra::{Matrix3, Vector2, Vector3};
use rand::Rng;
use rand::rngs::StdRng;
use tether::filter::Motion;
use tether::geometry::SE2;
use tether::io::log_steps;
use tether::localize::{
    GridLocalizer, GridOptions, KldSampling, Localizer, MclOptions, MonteCarloLocalizer,
    RangeScanSensor, SensorModel, Tolerance, localize_scans, score_localization,
};
use tether::sim::{LaserRun, LaserRunConfig, World, simulate_laser_run};

fn laser_run(world: World, seed: u64, steps: usize) -> LaserRun {
    simulate_laser_run(&LaserRunConfig {
        world,
        seed,
        steps,
        ..LaserRunConfig::default()
    })
    .unwrap()
}

/// A laser scan as `(bearing, range)` readings.
type Scan = Vec<(f64, f64)>;

/// The run's steps: the motion of each (the log's densities) and its scan.
fn scan_steps(run: &LaserRun) -> Vec<(Motion, Option<Scan>)> {
    let laser = run.log.laser.unwrap();
    let noise = run.log.motion_noise.unwrap();
    log_steps(&run.log, None)
        .into_iter()
        .map(|s| {
            (
                Motion::VelocityDensity {
                    control: s.control,
                    noise,
                },
                s.scan.map(|r| laser.beams_of(&r)),
            )
        })
        .collect()
}

fn truth(run: &LaserRun) -> Vec<SE2> {
    run.log.truth.iter().map(|p| p.pose).collect()
}

fn sensor(run: &LaserRun) -> RangeScanSensor {
    RangeScanSensor::new(run.grid.clone(), 0.8, 0.2, 0.2, 8.0).unwrap()
}

/// Global MCL with KLD-sampling (at most 20000 particles, tempering at half the particles) over
/// the first `steps` of the laser run of `seed` in `world`: the score and the particle counts.
fn kld_global(
    world: World,
    seed: u64,
    steps: usize,
) -> (tether::localize::LocalizationScore, Vec<usize>) {
    let run = laser_run(world, seed, steps);
    let steps = scan_steps(&run);
    let mut mcl = MonteCarloLocalizer::global_with(
        sensor(&run),
        MclOptions {
            particles: 20000,
            tempering: Some(0.5),
            kld: Some(KldSampling::default()),
            seed,
            ..MclOptions::default()
        },
    )
    .unwrap();
    let trace = localize_scans(&mut mcl, steps.iter().map(|(m, s)| (m, s.as_deref())));
    let score = score_localization(&trace, &truth(&run), Tolerance::default());
    let sizes = trace.belief_sizes;
    eprintln!(
        "{world:?}, seed {seed}: converged at {:?}, final {:.3} m; particles {} → {} (step 10) → {} (end)",
        score.converged_at_step,
        score.final_position_error_m,
        sizes[0],
        sizes[10],
        sizes[sizes.len() - 1]
    );
    (score, sizes)
}

#[test]
fn kld_sampling_localises_globally_and_shrinks_the_cloud_once_converged() {
    for seed in [1, 2] {
        let (score, sizes) = kld_global(World::Rooms, seed, 150);
        assert!(
            score.converged_at_step.is_some_and(|k| k < 100),
            "seed {seed}"
        );
        assert!(score.final_position_error_m < 0.1, "seed {seed}");
        assert_eq!(sizes[0], 20000);
        // Converged: a few bins of 0.5 m × 0.5 m × 10° hold the cloud.
        assert!(
            sizes[sizes.len() - 1] <= 400,
            "seed {seed}: {} particles at the end",
            sizes[sizes.len() - 1]
        );
    }
}

/// The README's figures: ten seeds of 300 steps in the rooms and in the office (about 20 s in
/// release).
#[test]
#[ignore]
fn kld_sampling_on_ten_seeds() {
    for (world, at_least) in [(World::Rooms, 10), (World::Office, 8)] {
        let converged: Vec<usize> = (1..=10)
            .filter_map(|seed| kld_global(world, seed, 300).0.converged_at_step)
            .collect();
        eprintln!(
            "{world:?}: converged on {} of 10, at steps {converged:?}",
            converged.len()
        );
        assert!(converged.len() >= at_least, "{world:?}");
    }
}

/// Global grid localisation over the first `steps` of the laser run of `seed`, cells of
/// `resolution` × `heading_bins` (σ_hit 0.25 m).
fn grid_global(
    seed: u64,
    steps: usize,
    resolution: f64,
    heading_bins: usize,
) -> tether::localize::LocalizationScore {
    let run = laser_run(World::Rooms, seed, steps);
    let sensor = RangeScanSensor::new(run.grid.clone(), 0.8, 0.2, 0.25, 8.0).unwrap();
    let mut grid = GridLocalizer::global_with(
        sensor,
        GridOptions {
            resolution,
            heading_bins,
            margin: 0.0,
            ..GridOptions::default()
        },
    )
    .unwrap();
    let steps = scan_steps(&run);
    let trace = localize_scans(&mut grid, steps.iter().map(|(m, s)| (m, s.as_deref())));
    let score = score_localization(&trace, &truth(&run), Tolerance::default());
    eprintln!(
        "grid {resolution} m × {heading_bins} bins, seed {seed}: converged at {:?}, final {:.3} m",
        score.converged_at_step, score.final_position_error_m
    );
    score
}

#[test]
fn the_grid_needs_cells_fine_enough_for_the_laser() {
    // Seed 4: at 0.25 m × 5° the beam ends 8 m out move 0.35 m across a heading bin, and by
    // the end of the run the floor turned by 180° explains the scans better than the true
    // pose's cell; at 0.2 m × 4° the true pose wins from step 3.
    let coarse = grid_global(4, 300, 0.25, 72);
    let fine = grid_global(4, 60, 0.2, 90);
    assert!(
        coarse.final_position_error_m > 5.0,
        "the twin wins at 0.25 m × 5°"
    );
    assert!(fine.converged_at_step.is_some_and(|k| k <= 10));
    assert!(fine.final_position_error_m < 0.3);
}

/// The README's figures: the grid at 0.2 m × 4° on ten seeds of 300 steps (about 40 s).
#[test]
#[ignore]
fn grid_localisation_on_ten_seeds() {
    let converged: Vec<usize> = (1..=10)
        .filter_map(|seed| grid_global(seed, 300, 0.2, 90).converged_at_step)
        .collect();
    eprintln!(
        "grid: converged on {} of 10, at steps {converged:?}",
        converged.len()
    );
    assert_eq!(converged.len(), 10);
}

#[test]
fn a_kidnapped_robot_is_found_again_with_injection_and_not_without() {
    // Carried to another room's middle after step 150 of 300; MCL tracking from the true start,
    // KLD-sampling up to 20000 particles: injection puts random particles in, and their spread
    // makes KLD grow the cloud until one lands on the robot.
    for seed in [1, 2] {
        let run = simulate_laser_run(&LaserRunConfig {
            seed,
            steps: 300,
            kidnap: Some(150),
            ..LaserRunConfig::default()
        })
        .unwrap();
        let steps = scan_steps(&run);
        let score = |inject: bool| {
            let mut mcl = MonteCarloLocalizer::tracking_with(
                &run.log.truth[0].pose,
                &(Matrix3::identity() * 0.01),
                sensor(&run),
                MclOptions {
                    particles: 20000,
                    inject,
                    kld: Some(KldSampling::default()),
                    seed,
                    ..MclOptions::default()
                },
            )
            .unwrap();
            let trace = localize_scans(&mut mcl, steps.iter().map(|(m, s)| (m, s.as_deref())));
            score_localization(&trace, &truth(&run), Tolerance::default())
        };
        let (with, without) = (score(true), score(false));
        eprintln!(
            "seed {seed}: with injection converged at {:?}, without at {:?} (final {:.2} m)",
            with.converged_at_step, without.converged_at_step, without.final_position_error_m
        );
        assert!(
            with.position_errors[150] > 1.0,
            "seed {seed}: the kidnapping moved it"
        );
        assert!(
            with.converged_at_step.is_some_and(|k| k <= 170),
            "seed {seed}: {:?}",
            with.converged_at_step
        );
        assert!(without.converged_at_step.is_none(), "seed {seed}");
    }
}

/// MCL position tracking (500 particles) over a run whose laser is off from step 50 to 250:
/// (the weighted particles inside a wall after the motion updates, summed over the run; the
/// largest position error of the blind stretch).
fn blind_tracking(run: &LaserRun, map_consistent_motion: bool) -> (usize, f64) {
    let mut mcl = MonteCarloLocalizer::tracking_with(
        &run.log.truth[0].pose,
        &(Matrix3::identity() * 0.01),
        sensor(run),
        MclOptions {
            particles: 500,
            map_consistent_motion,
            ..MclOptions::default()
        },
    )
    .unwrap();
    let truth = truth(run);
    let (mut in_walls, mut worst) = (0, 0.0f64);
    for (k, (motion, scan)) in scan_steps(run).iter().enumerate() {
        mcl.predict_motion(motion);
        in_walls += mcl
            .particles()
            .iter()
            .filter(|(p, w)| *w > 0.0 && run.grid.is_occupied(&p.t))
            .count();
        match scan {
            Some(scan) if !(50..250).contains(&k) => mcl.correct_scan(scan),
            _ => worst = worst.max((mcl.estimate_pose().0.t - truth[k + 1].t).norm()),
        }
    }
    (in_walls, worst)
}

#[test]
fn the_map_consistent_motion_model_keeps_particles_out_of_walls() {
    let run = laser_run(World::Rooms, 3, 300);
    let (with, error_with) = blind_tracking(&run, true);
    let (without, error_without) = blind_tracking(&run, false);
    eprintln!(
        "weighted particles in a wall after the motion updates: {with} with the map-consistent model, {without} without; largest error without the laser {error_with:.3} m and {error_without:.3} m"
    );
    assert_eq!(with, 0);
    assert!(without > 0, "20 s of dead reckoning reach a wall");
}

/// A sensor that cannot be fooled and cannot forgive: a range to a beacon at `(5, 5)` that is
/// possible only within 0.5 m of the truth (no random-reading tail), in a 10 m × 10 m box.
struct Beacon;

impl SensorModel for Beacon {
    type Scan = [f64];

    fn log_likelihood(&self, pose: &Vector3<f64>, scan: &[f64]) -> f64 {
        let range = (pose.xy() - Vector2::new(5.0, 5.0)).norm();
        if scan.iter().all(|z| (range - z).abs() < 0.5) {
            0.0
        } else {
            f64::NEG_INFINITY
        }
    }

    fn readings(&self, scan: &[f64]) -> usize {
        scan.len()
    }

    fn random_pose(&self, rng: &mut StdRng) -> Vector3<f64> {
        Vector3::new(
            rng.random_range(0.0..10.0),
            rng.random_range(0.0..10.0),
            rng.random_range(-3.1..3.1),
        )
    }

    fn extent(&self) -> (Vector2<f64>, Vector2<f64>) {
        (Vector2::zeros(), Vector2::repeat(10.0))
    }
}

#[test]
fn a_belief_that_collapses_is_reinitialised_and_reported() {
    let still = Motion::Velocity {
        control: tether::models::VelocityControl {
            v: 0.0,
            omega: 0.0,
            dt: 0.1,
        },
        noise: tether::models::VelocityNoise { alpha: [0.0; 4] },
        floor: 0.01,
    };
    // The robot at (2, 5), 3 m from the beacon; at step 3 a reading no pose in the box allows.
    let scans: Vec<Vec<f64>> = vec![vec![3.0], vec![3.0], vec![40.0], vec![3.0], vec![3.0]];
    let mut mcl = MonteCarloLocalizer::tracking_with(
        &SE2::new(2.0, 5.0, 0.0),
        &(Matrix3::identity() * 0.01),
        Beacon,
        MclOptions::default(),
    )
    .unwrap();
    let mut grid = GridLocalizer::global_with(
        Beacon,
        GridOptions {
            resolution: 0.5,
            margin: 0.0,
            ..GridOptions::default()
        },
    )
    .unwrap();
    let localizers: [(&str, &mut dyn Localizer<[f64]>); 2] =
        [("MCL", &mut mcl), ("grid", &mut grid)];
    for (name, localizer) in localizers {
        let trace = localize_scans(
            localizer,
            scans.iter().map(|s| (&still, Some(s.as_slice()))),
        );
        assert_eq!(trace.recoveries, [3], "{name}: collapsed at step 3 only");
        for (pose, cov) in trace.poses.iter().zip(&trace.covariances) {
            assert!(
                pose.t.iter().all(|v| v.is_finite()) && cov.iter().all(|v| v.is_finite()),
                "{name}: {pose:?}"
            );
        }
        // After the collapse, the two good readings put the belief back on the beacon's ring.
        let belief = localizer.hypotheses();
        assert!(!belief.is_empty(), "{name}");
        for (pose, w) in belief.iter().filter(|(_, w)| *w > 0.0) {
            let r = (pose.t - Vector2::new(5.0, 5.0)).norm();
            assert!(
                (r - 3.0).abs() < 0.5,
                "{name}: mass {w} at {r} m from the beacon"
            );
        }
        assert_eq!(localizer.recoveries(), 1, "{name}");
    }
    assert_eq!(grid.resets(), 1);
    assert_eq!(mcl.recoveries(), 1);
}
