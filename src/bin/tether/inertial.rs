//! `tether fuse` (an inertial log through the incremental smoother) and `tether simulate
//! --inertial` (a seeded inertial run as such a log).

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use tether::eval::{Alignment, StampedPose, TrajectoryErrors, trajectory_errors};
use tether::io;
use tether::pipeline::{FusionOptions, InertialFusion};
use tether::sim::{InertialRunConfig, simulate_inertial_run};

#[derive(clap::Args)]
pub struct FuseArgs {
    /// An inertial log (`noise imu`, `start`, `imu` and `gps` records).
    input: PathBuf,
    /// The keyframes' trajectory, TUM format.
    #[arg(short, long)]
    output: Option<PathBuf>,
    /// Without a GPS fix, a keyframe every this many seconds.
    #[arg(long, default_value_t = 1.0)]
    keyframe_interval: f64,
    /// The longest time between two IMU samples (s).
    #[arg(long, default_value_t = 0.5)]
    max_imu_gap: f64,
    /// The start's prior standard deviations: rotation (rad), position (m), velocity (m/s),
    /// accelerometer and gyro bias (default: those of the library's `FusionOptions`).
    #[arg(long)]
    prior_rotation_sigma: Option<f64>,
    /// See --prior-rotation-sigma.
    #[arg(long)]
    prior_position_sigma: Option<f64>,
    /// See --prior-rotation-sigma.
    #[arg(long)]
    prior_velocity_sigma: Option<f64>,
    /// See --prior-rotation-sigma.
    #[arg(long)]
    prior_accel_bias_sigma: Option<f64>,
    /// See --prior-rotation-sigma.
    #[arg(long)]
    prior_gyro_bias_sigma: Option<f64>,
    /// Relinearise a variable when its |δ|∞ exceeds this (ISAM2's relinearizeThreshold).
    #[arg(long)]
    relinearize_threshold: Option<f64>,
    /// Check relinearisation every K updates (ISAM2's relinearizeSkip).
    #[arg(long)]
    relinearize_skip: Option<usize>,
    /// Back-substitution skips subtrees whose separator moved less than this (0: all).
    #[arg(long)]
    wildfire_threshold: Option<f64>,
    /// Extra relinearise-and-solve passes after each keyframe.
    #[arg(long)]
    extra_iterations: Option<usize>,
    /// A JSON report of the run.
    #[arg(long)]
    report: Option<PathBuf>,
}

#[derive(Serialize)]
struct FuseReport {
    input: String,
    imu_samples: usize,
    gps_fixes: usize,
    keyframes: usize,
    irregular_intervals: usize,
    final_chi2: f64,
    /// The whole run (preintegration included) over the keyframes.
    mean_keyframe_ms: f64,
    total_s: f64,
    /// Against the log's truth, without alignment (the GPS fixes the frame).
    errors: Option<TrajectoryErrors>,
    smoother: tether::pipeline::FusionStats,
}

pub fn run_fuse(args: &FuseArgs) -> Result<(), String> {
    let log = io::load_inertial_log(&args.input).map_err(|e| e.to_string())?;
    if let Some(rate) = log.sample_rate().filter(|r| r.irregular > 0) {
        eprintln!(
            "warning: {} of {} IMU intervals differ from the median {} s by more than 10 % (longest {} s)",
            rate.irregular,
            log.imu.len() - 1,
            rate.median_interval,
            rate.longest
        );
    }
    let (t0, start) = log.start;
    let fixes = log.local_fixes();
    let started = Instant::now();
    let mut fusion = InertialFusion::new(
        log.params(),
        start,
        Default::default(),
        t0,
        fusion_options(args, &log),
    )
    .map_err(|e| e.to_string())?;
    fusion
        .fuse(&log.imu, &fixes)
        .map_err(|e| format!("{}: {e}", args.input.display()))?;
    let total = started.elapsed().as_secs_f64();
    let trajectory: Vec<StampedPose> = fusion
        .keyframes()
        .iter()
        .map(|k| StampedPose {
            t: k.t,
            pose: k.state.pose,
        })
        .collect();
    if let Some(path) = &args.output {
        io::write_tum(path, &trajectory).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    let report = FuseReport {
        input: args.input.display().to_string(),
        imu_samples: log.imu.len(),
        gps_fixes: fixes.len(),
        keyframes: trajectory.len(),
        irregular_intervals: log.sample_rate().map_or(0, |r| r.irregular),
        final_chi2: fusion.smoother().chi2().map_err(|e| e.to_string())?,
        mean_keyframe_ms: 1e3 * total / trajectory.len() as f64,
        total_s: total,
        errors: (!log.truth.is_empty())
            .then(|| {
                trajectory_errors(&trajectory, &log.truth, Alignment::None, 0.01).map(|(e, _)| e)
            })
            .flatten(),
        smoother: fusion.stats().clone(),
    };
    say_report(&report);
    if let Some(path) = &args.report {
        io::write_json(path, &report).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    Ok(())
}

/// The library's defaults, with the options the arguments give.
fn fusion_options(args: &FuseArgs, log: &io::InertialLog) -> FusionOptions {
    let d = FusionOptions::default();
    FusionOptions {
        keyframe_interval: args.keyframe_interval,
        max_imu_gap: args.max_imu_gap,
        lever_arm: log.antenna.unwrap_or_default(),
        prior_rotation_sigma: args.prior_rotation_sigma.unwrap_or(d.prior_rotation_sigma),
        prior_position_sigma: args.prior_position_sigma.unwrap_or(d.prior_position_sigma),
        prior_velocity_sigma: args.prior_velocity_sigma.unwrap_or(d.prior_velocity_sigma),
        prior_accel_bias_sigma: args
            .prior_accel_bias_sigma
            .unwrap_or(d.prior_accel_bias_sigma),
        prior_gyro_bias_sigma: args
            .prior_gyro_bias_sigma
            .unwrap_or(d.prior_gyro_bias_sigma),
        smoother: tether::incremental::SmootherOptions {
            relinearize_threshold: args
                .relinearize_threshold
                .unwrap_or(d.smoother.relinearize_threshold),
            relinearize_skip: args.relinearize_skip.unwrap_or(d.smoother.relinearize_skip),
            wildfire_threshold: args
                .wildfire_threshold
                .unwrap_or(d.smoother.wildfire_threshold),
            extra_iterations: args.extra_iterations.unwrap_or(d.smoother.extra_iterations),
            ..d.smoother
        },
    }
}

fn say_report(report: &FuseReport) {
    println!(
        "fused {} IMU samples and {} GPS fixes into {} keyframes in {:.3} s ({:.2} ms per keyframe); final chi2 {:.6}",
        report.imu_samples,
        report.gps_fixes,
        report.keyframes,
        report.total_s,
        report.mean_keyframe_ms,
        report.final_chi2
    );
    let st = &report.smoother;
    println!(
        "smoother: {} updates in {:.3} s ({:.2} ms each, longest {:.2} ms), {} variables relinearised, {} re-eliminated, {} columns refactored, {} full reorders",
        st.updates,
        st.smoother_seconds,
        1e3 * st.smoother_seconds / st.updates.max(1) as f64,
        1e3 * st.longest_update_seconds,
        st.variables_relinearized,
        st.variables_reeliminated,
        st.columns_refactored,
        st.full_reorders
    );
    if let Some(e) = &report.errors {
        println!(
            "against the log's truth ({} poses, no alignment): ATE {:.4} m, RPE {:.4} m / {:.5} rad",
            e.pairs, e.ate_rmse, e.rpe_rmse, e.rpe_rotation_rmse
        );
    }
}

#[derive(clap::Args)]
pub struct InertialSimArgs {
    /// A 3D inertial run (IMU with wandering biases, GPS on a lever arm, 3D truth) written as
    /// an inertial log, instead of a landmark run; --seed applies, the landmark settings do
    /// not.
    #[arg(long)]
    pub inertial: bool,
    /// With --inertial: seconds of driving.
    #[arg(long, default_value_t = 120.0)]
    duration: f64,
    /// With --inertial: IMU samples per second.
    #[arg(long, default_value_t = 200.0)]
    imu_rate: f64,
    /// With --inertial: GPS fixes per second (0: none).
    #[arg(long, default_value_t = 1.0)]
    gps_rate: f64,
    /// With --inertial: a fix's standard deviation per axis (m).
    #[arg(long, default_value_t = 0.5)]
    gps_sigma: f64,
    /// With --inertial: ground-truth poses per second in the log.
    #[arg(long, default_value_t = 10.0)]
    truth_rate: f64,
}

/// The geodetic origin of simulated runs (Karlsruhe, where KITTI was recorded).
const ORIGIN: [f64; 3] = [49.0114, 8.4164, 115.0];

pub fn run_simulate(args: &InertialSimArgs, seed: u64, output: &Path) -> Result<(), String> {
    let positive = [
        ("--duration", args.duration),
        ("--imu-rate", args.imu_rate),
        ("--gps-sigma", args.gps_sigma),
    ];
    for (name, v) in positive {
        if !(v.is_finite() && v > 0.0) {
            return Err(format!("{name}: expected a positive number, found {v}"));
        }
    }
    for (name, v) in [
        ("--gps-rate", args.gps_rate),
        ("--truth-rate", args.truth_rate),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(format!("{name}: expected a non-negative number, found {v}"));
        }
    }
    let run = simulate_inertial_run(&InertialRunConfig {
        duration: args.duration,
        imu_rate: args.imu_rate,
        gps_rate: args.gps_rate,
        gps_sigma: args.gps_sigma,
        seed,
        ..InertialRunConfig::default()
    });
    let log = run.to_log(ORIGIN, args.truth_rate);
    io::write_inertial_log(output, &log).map_err(|e| format!("{}: {e}", output.display()))?;
    println!(
        "wrote {}: {} IMU samples, {} GPS fixes, {} truth poses over {} s",
        output.display(),
        log.imu.len(),
        log.gps.len(),
        log.truth.len(),
        args.duration
    );
    Ok(())
}
