//! `tether filter`: an online SLAM filter over a simulated run (JSON), a tether log or the
//! SLAM course's `sensor_data.dat`, with evaluation against whatever ground truth the input
//! has and the estimate exported for other tools.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::{Vector2, Vector3};
use serde::Serialize;

use tether::eval::{
    Accuracy, Alignment, StampedPose, TrajectoryErrors, accuracy, average_chi_square_band,
    chi_square_quantile, map_rmse, median_and_max, planar_pose, pose_nees, trajectory_errors,
    umeyama,
};
use tether::filter::{
    AssociationOptions, AssociationStats, Correspondence, FastSlamOptions, FastSlamVersion,
    FilterStep, FilterTrace, Motion, SeifOptions, UnscentedParams, run_ekf_steps,
    run_fastslam_steps, run_seif_steps, run_ukf_steps, simulated_steps,
};
use tether::geometry::SE2;
use tether::io::{self, TimedPose};
use tether::models::{OdometryNoise, RangeBearingNoise};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum FilterMethod {
    /// EKF-SLAM (Probabilistic Robotics ch. 10).
    Ekf,
    /// SEIF, the sparse extended information filter (ch. 12), with a bounded active set.
    Seif,
    /// UKF-SLAM: the joint Gaussian propagated by the unscented transform (known
    /// correspondences).
    Ukf,
    /// FastSLAM 1.0 (ch. 13): particles drawn from the motion model, one EKF per landmark.
    Fastslam1,
    /// FastSLAM 2.0: particles drawn from the motion model updated by the sightings.
    Fastslam2,
}

impl FilterMethod {
    fn label(self) -> &'static str {
        match self {
            FilterMethod::Ekf => "EKF-SLAM",
            FilterMethod::Seif => "SEIF",
            FilterMethod::Ukf => "UKF-SLAM",
            FilterMethod::Fastslam1 => "FastSLAM 1.0",
            FilterMethod::Fastslam2 => "FastSLAM 2.0",
        }
    }

    fn key(self) -> &'static str {
        match self {
            FilterMethod::Ekf => "ekf",
            FilterMethod::Seif => "seif",
            FilterMethod::Ukf => "ukf",
            FilterMethod::Fastslam1 => "fastslam1",
            FilterMethod::Fastslam2 => "fastslam2",
        }
    }
}

#[derive(clap::Args)]
pub struct FilterArgs {
    #[arg(value_enum)]
    method: FilterMethod,
    /// A simulated run (.json), a tether log (first line `tether-log 1`) or a SLAM-course
    /// `sensor_data.dat`.
    input: PathBuf,
    /// Landmark ground truth (world.dat, `id x y` text, a map JSON or a log); every mapped id
    /// must be in it.
    #[arg(long)]
    world: Option<PathBuf>,
    /// Associate sightings by maximum likelihood instead of using the given landmark ids.
    #[arg(long)]
    unknown_correspondences: bool,
    #[arg(long)]
    report: Option<PathBuf>,
    /// Draw the estimate, the truth and 95 % landmark ellipses.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// SEIF: the largest number of active landmarks.
    #[arg(long, default_value_t = 8)]
    active: usize,
    #[command(flatten)]
    particles: ParticleArgs,
    /// Write the pose estimate after every step in the TUM format (`t x y z qx qy qz qw`).
    /// Simulated runs are stamped `k·dt`; course logs, which have no times, `k`.
    #[arg(long)]
    export_trajectory: Option<PathBuf>,
    /// Write the final map as JSON: `{"landmarks": [{id, position, covariance, label}]}`.
    #[arg(long)]
    export_map: Option<PathBuf>,
    #[command(flatten)]
    noise: crate::log_tools::NoiseArgs,
    /// Unknown correspondences: the probability of the association gate (χ², 2 dof).
    #[arg(long, default_value_t = 0.99)]
    gate_probability: f64,
    /// Unknown correspondences: consistent sightings before a provisional landmark is mapped.
    #[arg(long, default_value_t = AssociationOptions::default().confirmations)]
    confirmations: usize,
    /// Unknown correspondences: seconds after which an unconfirmed landmark is forgotten
    /// (default: 20 scans); converted to scans with the input's median time between scans.
    #[arg(long)]
    provisional_timeout: Option<f64>,
    /// Unknown correspondences: missed sightings a mapped landmark survives.
    #[arg(long, default_value_t = AssociationOptions::default().max_existence)]
    max_existence: i32,
    /// Unknown correspondences: the sensor's range (m); default: the run's, or the longest
    /// sighting in a log.
    #[arg(long)]
    max_range: Option<f64>,
    /// Unknown correspondences: the sensor's full field of view (rad); default: the run's, or
    /// twice the widest bearing in a log.
    #[arg(long)]
    field_of_view: Option<f64>,
    /// Largest time difference (s) for associating estimated and true poses.
    #[arg(long, default_value_t = 0.01)]
    max_diff: f64,
}

/// FastSLAM's particle settings, shared by `filter` and `compare`.
#[derive(clap::Args, Clone, Copy, Debug)]
pub struct ParticleArgs {
    /// FastSLAM: the number of particles.
    #[arg(long, default_value_t = FastSlamOptions::default().particles)]
    pub particles: usize,
    /// FastSLAM: resample when the effective sample size falls below this fraction of the
    /// particles, in (0, 1].
    #[arg(long, default_value_t = FastSlamOptions::default().resample_threshold)]
    pub resample_threshold: f64,
    /// FastSLAM: the seed of the sampling.
    #[arg(long, default_value_t = FastSlamOptions::default().seed)]
    pub particle_seed: u64,
}

impl ParticleArgs {
    /// FastSLAM's options with these settings, checked.
    pub fn options(
        &self,
        version: FastSlamVersion,
        correspondence: Correspondence,
    ) -> Result<FastSlamOptions, String> {
        let options = FastSlamOptions {
            version,
            particles: self.particles,
            resample_threshold: self.resample_threshold,
            correspondence,
            seed: self.particle_seed,
        };
        options.validate().map_err(|e| e.to_string())?;
        Ok(options)
    }
}

/// Noise assumed for the SLAM-course log (its robot is not documented): odometry α and floor,
/// and range-bearing noise.
const COURSE_ODOMETRY_NOISE: OdometryNoise = OdometryNoise {
    alpha: [0.05, 0.01, 0.01, 0.05],
};
const COURSE_MOTION_FLOOR: f64 = 0.02;
const COURSE_MEASUREMENT_NOISE: RangeBearingNoise = RangeBearingNoise {
    sigma_range: 0.1,
    sigma_bearing: 0.05,
};

/// The ground truth an input carries.
pub(crate) enum Truth {
    None,
    /// A simulated run: one true pose per step.
    Run(Box<tether::sim::SimRun>),
    /// A log's timestamped truth and landmarks.
    Log {
        poses: Vec<TimedPose>,
        landmarks: Vec<(u64, [f64; 2])>,
    },
}

/// What the filter (or a localiser) runs over.
pub(crate) struct FilterInput {
    pub(crate) steps: Vec<FilterStep>,
    /// The time of the first pose and after each step (step numbers for a course log).
    pub(crate) times: Vec<f64>,
    /// Whether `times` are seconds (a course log has none).
    pub(crate) timestamped: bool,
    pub(crate) initial: SE2,
    pub(crate) noise: RangeBearingNoise,
    pub(crate) truth: Truth,
    /// The sensor's range and field of view, when the input states them.
    pub(crate) sensor: Option<(f64, f64)>,
    /// A log's laser and the scan that ends each step (`None` on steps without one).
    pub(crate) laser_scans: Option<(tether::models::Laser, Vec<Option<Vec<f64>>>)>,
}

/// Reads a simulated run (.json), a tether log or a SLAM-course `sensor_data.dat`.
pub(crate) fn read_input(
    input: &Path,
    noise_args: &crate::log_tools::NoiseArgs,
) -> Result<FilterInput, String> {
    let text = std::fs::read_to_string(input)
        .map_err(|e| format!("{}: cannot read: {e}", input.display()))?;
    if io::is_log(&text) {
        let log = io::parse_log(&text, input).map_err(|e| e.to_string())?;
        let noise =
            crate::log_tools::motion_noise(noise_args.motion_noise.as_deref(), log.motion_noise)?;
        if !log.bearings.is_empty() {
            eprintln!(
                "warning: {}: skipped {} bearing-only sightings: the filters need a range (tether graph uses them)",
                input.display(),
                log.bearings.len()
            );
        }
        let mut timeline = io::log_steps(&log, None);
        let mut times = vec![log.start_time().unwrap_or(0.0)];
        times.extend(timeline.iter().map(|s| s.t));
        let laser_scans = log
            .laser
            .map(|laser| (laser, timeline.iter_mut().map(|s| s.scan.take()).collect()));
        let steps = timeline
            .into_iter()
            .map(|s| FilterStep {
                motion: Motion::VelocityDensity {
                    control: s.control,
                    noise,
                },
                // A log records detections only: a step that ends at a sighting time is a scan.
                scan: !s.sightings.is_empty(),
                sightings: s
                    .sightings
                    .into_iter()
                    .map(|(id, z)| (id.map(|id| id as usize), z))
                    .collect(),
            })
            .collect();
        return Ok(FilterInput {
            steps,
            times,
            timestamped: true,
            initial: log.start_pose(),
            noise: log
                .measurement_noise
                .unwrap_or(io::DEFAULT_MEASUREMENT_NOISE),
            truth: Truth::Log {
                poses: log.truth,
                landmarks: log.landmarks,
            },
            sensor: None,
            laser_scans,
        });
    }
    if noise_args.motion_noise.is_some() {
        return Err("--motion-noise applies to tether logs (noise densities per second)".into());
    }
    if input.extension().and_then(|e| e.to_str()) == Some("json") {
        let run = tether::sim::load_run(input).map_err(|e| e.to_string())?;
        let steps = simulated_steps(&run);
        let dt = run.config.dt;
        return Ok(FilterInput {
            times: (0..=steps.len()).map(|k| k as f64 * dt).collect(),
            timestamped: true,
            steps,
            initial: run.true_poses[0],
            noise: run.config.measurement_noise,
            sensor: Some((run.config.max_range, run.config.field_of_view)),
            laser_scans: None,
            truth: Truth::Run(Box::new(run)),
        });
    }
    let (log, warnings) = io::parse_course_log(&text, input).map_err(|e| e.to_string())?;
    for w in warnings {
        eprintln!("warning: {w}");
    }
    let steps: Vec<FilterStep> = log
        .into_iter()
        .map(|s| FilterStep {
            motion: Motion::Odometry {
                reading: s.odometry,
                noise: COURSE_ODOMETRY_NOISE,
                floor: COURSE_MOTION_FLOOR,
            },
            sightings: s
                .sightings
                .into_iter()
                .map(|(id, z)| (Some(id), z))
                .collect(),
            scan: true,
        })
        .collect();
    Ok(FilterInput {
        times: (0..=steps.len()).map(|k| k as f64).collect(),
        timestamped: false,
        steps,
        initial: SE2::identity(),
        noise: COURSE_MEASUREMENT_NOISE,
        truth: Truth::None,
        sensor: None,
        laser_scans: None,
    })
}

#[derive(Serialize)]
struct FilterReport {
    input: String,
    method: &'static str,
    correspondences: &'static str,
    steps: usize,
    /// Index-aligned errors of a simulated run.
    accuracy: Option<Accuracy>,
    /// Timestamp-associated errors (evo's conventions, SE(2) alignment), as `tether eval`
    /// computes them from the exported trajectory.
    trajectory: Option<TrajectoryErrors>,
    ate_rmse: Option<f64>,
    rpe_rmse: Option<f64>,
    /// Landmark RMSE under the trajectory's alignment (inputs with true landmarks).
    map_rmse: Option<f64>,
    /// Time-averaged robot-pose NEES and its 95 % band.
    average_nees: Option<f64>,
    nees_band: Option<(f64, f64)>,
    /// Landmark RMSE against `--world` after aligning the map alone.
    world_landmark_rmse: Option<f64>,
    associations: AssociationStats,
    precision: f64,
    recall: f64,
    median_step_s: f64,
    max_step_s: f64,
    total_s: f64,
    /// Particle filters: the effective sample size averaged over the corrections, and its
    /// smallest value.
    mean_effective_sample_size: Option<f64>,
    min_effective_sample_size: Option<f64>,
    /// What the estimator reported beside the estimate (degenerate weights, fallbacks).
    warnings: Vec<String>,
}

/// The association options from the flags; seconds become steps at the input's median step.
fn association(args: &FilterArgs, input: &FilterInput) -> Result<AssociationOptions, String> {
    if !(args.gate_probability > 0.0 && args.gate_probability < 1.0) {
        return Err(format!(
            "--gate-probability: expected a probability in (0, 1), found {}",
            args.gate_probability
        ));
    }
    // Without a stated sensor: the longest sighting and the widest bearing seen.
    let (longest, widest) = input
        .steps
        .iter()
        .flat_map(|s| &s.sightings)
        .fold((0.0, 0.0), |(r, b): (f64, f64), (_, z)| {
            (r.max(z.range), b.max(z.bearing.abs()))
        });
    let (max_range, field_of_view) = input
        .sensor
        .unwrap_or((longest, (2.0 * widest).min(std::f64::consts::TAU)));
    let mut options = AssociationOptions {
        gate: chi_square_quantile(args.gate_probability, 2.0),
        confirmations: args.confirmations,
        max_existence: args.max_existence,
        max_range: args.max_range.unwrap_or(max_range),
        field_of_view: args.field_of_view.unwrap_or(field_of_view),
        ..AssociationOptions::default()
    };
    if let Some(seconds) = args.provisional_timeout {
        if !input.timestamped {
            return Err("--provisional-timeout: a course log has no timestamps".into());
        }
        let scan_times: Vec<f64> = std::iter::once(input.times[0])
            .chain(
                input
                    .steps
                    .iter()
                    .zip(&input.times[1..])
                    .filter(|(s, _)| s.scan)
                    .map(|(_, t)| *t),
            )
            .collect();
        let mut dts: Vec<f64> = scan_times.windows(2).map(|w| w[1] - w[0]).collect();
        dts.sort_by(f64::total_cmp);
        let median = dts.get(dts.len() / 2).copied().unwrap_or(1.0).max(1e-9);
        options.provisional_timeout = (seconds / median).ceil().max(1.0) as usize;
    }
    Ok(options)
}

/// Writes `estimate` as a TUM trajectory and says so; shared with `tether localize`.
pub(crate) fn write_trajectory(path: &Path, estimate: &[StampedPose]) -> Result<(), String> {
    io::write_tum(path, estimate).map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
    say!(
        "wrote {} ({} poses, TUM format)",
        path.display(),
        estimate.len()
    );
    Ok(())
}

/// Poses stamped with `times`, as the TUM writer takes them.
pub(crate) fn stamped(times: &[f64], poses: &[SE2]) -> Vec<StampedPose> {
    times
        .iter()
        .zip(poses)
        .map(|(t, p)| StampedPose {
            t: *t,
            pose: planar_pose(p.t.x, p.t.y, p.theta),
        })
        .collect()
}

pub fn run(args: &FilterArgs) -> Result<(), String> {
    let mut input = read_input(&args.input, &args.noise)?;
    input.noise = args.noise.measurement(input.noise)?;
    let unknown = args.unknown_correspondences;
    let correspondence = if unknown {
        Correspondence::MaximumLikelihood(association(args, &input)?)
    } else {
        Correspondence::Known
    };
    let method = args.method;
    let start = Instant::now();
    let trace = run_method(args, &input, correspondence)?;
    for warning in &trace.warnings {
        eprintln!("warning: {warning}");
    }
    let total_s = start.elapsed().as_secs_f64();
    let name = method.label();
    let mapped: Vec<(usize, Vector2<f64>)> = trace
        .landmarks
        .iter()
        .filter_map(|(t, m, _)| t.map(|t| (t, *m)))
        .collect();
    let unlabelled = trace.landmarks.len() - mapped.len();
    let (median, max) = median_and_max(&trace.step_times);
    let label = if unknown {
        "unknown (maximum likelihood)"
    } else {
        "known"
    };
    say!(
        "{name}, {label} correspondences, {} steps: {} landmarks mapped{}",
        input.steps.len(),
        trace.landmarks.len(),
        if unlabelled > 0 {
            format!(" ({unlabelled} of them from clutter alone)")
        } else {
            String::new()
        }
    );
    let estimate = stamped(&input.times, &trace.poses);
    let mut report = FilterReport {
        input: args.input.display().to_string(),
        method: method.key(),
        correspondences: if unknown { "unknown" } else { "known" },
        steps: input.steps.len(),
        accuracy: None,
        trajectory: None,
        ate_rmse: None,
        rpe_rmse: None,
        map_rmse: None,
        average_nees: None,
        nees_band: None,
        world_landmark_rmse: None,
        associations: trace.stats,
        precision: trace.stats.precision(),
        recall: trace.stats.recall(),
        median_step_s: median,
        max_step_s: max,
        total_s,
        mean_effective_sample_size: None,
        min_effective_sample_size: None,
        warnings: trace.warnings.clone(),
    };
    let ess = &trace.effective_sample_sizes;
    if !ess.is_empty() {
        let mean = ess.iter().sum::<f64>() / ess.len() as f64;
        let min = ess.iter().copied().fold(f64::INFINITY, f64::min);
        say!(
            "particles {} particles, effective sample size mean {mean:.1}, smallest {min:.1} over {} corrections",
            args.particles.particles,
            ess.len()
        );
        report.mean_effective_sample_size = Some(mean);
        report.min_effective_sample_size = Some(min);
    }
    let truth_poses = score_against_truth(args, &input, &trace, &estimate, &mapped, &mut report)?;
    if !trace.nis.is_empty() {
        let nis = trace.nis.iter().sum::<f64>() / trace.nis.len() as f64;
        let nb = average_chi_square_band(2.0, trace.nis.len());
        say!(
            "NIS      average over {} corrections {nis:.3} (95 % band [{:.3}, {:.3}])",
            trace.nis.len(),
            nb.0,
            nb.1
        );
    }
    if let Some(world) = &args.world {
        score_against_world(world, &mapped, &mut report)?;
    }
    let s = trace.stats;
    if unknown {
        say!(
            "assoc    precision {:.4}, recall {:.4} ({} sightings, {} clutter, {} associated clutter, {} landmarks created, {} removed)",
            s.precision(),
            s.recall(),
            s.real_sightings + s.clutter_sightings,
            s.clutter_sightings,
            s.clutter_associated,
            s.landmarks_created,
            s.landmarks_removed
        );
    }
    say!(
        "time     {total_s:.3} s in all, per step median {:.1} µs, max {:.1} µs",
        median * 1e6,
        max * 1e6
    );
    if let Some(path) = &args.export_trajectory {
        write_trajectory(path, &estimate)?;
    }
    if let Some(path) = &args.export_map {
        export_map(path, &trace, unknown)?;
    }
    if let Some(path) = &args.plot {
        plot(args, name, label, &input, &truth_poses, &trace, path)?;
    }
    if let Some(path) = &args.report {
        io::write_json(path, &report)
            .map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
    }
    Ok(())
}

/// Runs the chosen estimator over the input's steps.
fn run_method(
    args: &FilterArgs,
    input: &FilterInput,
    correspondence: Correspondence,
) -> Result<FilterTrace, String> {
    let method = args.method;
    let unknown = args.unknown_correspondences;
    Ok(match method {
        FilterMethod::Ekf => {
            run_ekf_steps(&input.initial, input.noise, correspondence, &input.steps)
        }
        FilterMethod::Seif => {
            let options = SeifOptions {
                correspondence,
                active_landmarks: Some(args.active),
                ..SeifOptions::default()
            };
            run_seif_steps(&input.initial, input.noise, options, &input.steps)
        }
        FilterMethod::Ukf => {
            if unknown {
                return Err(
                    "tether filter ukf: UKF-SLAM runs with known correspondences only (drop --unknown-correspondences, or use ekf or seif)"
                        .into(),
                );
            }
            run_ukf_steps(
                &input.initial,
                input.noise,
                UnscentedParams::default(),
                &input.steps,
            )
            .map_err(|e| format!("UKF-SLAM: {e}"))?
        }
        FilterMethod::Fastslam1 | FilterMethod::Fastslam2 => {
            let version = if method == FilterMethod::Fastslam1 {
                FastSlamVersion::MotionProposal
            } else {
                FastSlamVersion::MeasurementProposal
            };
            let options = args
                .particles
                .options(version, correspondence)
                .map_err(|e| format!("tether filter {}: {e}", method.key()))?;
            run_fastslam_steps(&input.initial, input.noise, options, &input.steps)
                .map_err(|e| format!("tether filter {}: {e}", method.key()))?
        }
    })
}

/// Scores the estimate against the input's ground truth (a simulated run's poses and
/// landmarks, or a log's timed poses and landmark map): ATE/RPE, the map's RMSE after the
/// trajectory's alignment, the robot's NEES. Returns the true poses (for the plot).
fn score_against_truth(
    args: &FilterArgs,
    input: &FilterInput,
    trace: &FilterTrace,
    estimate: &[StampedPose],
    mapped: &[(usize, Vector2<f64>)],
    report: &mut FilterReport,
) -> Result<Vec<TimedPose>, String> {
    // Truth as stamped poses and an id → position map, whichever input gave it.
    let (truth_poses, truth_map): (Vec<TimedPose>, BTreeMap<u64, Vector3<f64>>) = match &input.truth
    {
        Truth::None => (Vec::new(), BTreeMap::new()),
        Truth::Run(run) => {
            let a = accuracy(&trace.poses, &run.true_poses, mapped, &run.landmarks);
            say!(
                "map      landmark RMSE {:.4} m over {} estimates of {} of the {} true landmarks",
                a.landmark_rmse,
                a.landmarks_mapped,
                a.distinct_landmarks_mapped,
                run.landmarks.len()
            );
            report.accuracy = Some(a);
            (
                input
                    .times
                    .iter()
                    .zip(&run.true_poses)
                    .map(|(t, p)| TimedPose { t: *t, pose: *p })
                    .collect(),
                BTreeMap::new(),
            )
        }
        Truth::Log { poses, landmarks } => (
            poses.clone(),
            landmarks
                .iter()
                .map(|(id, p)| (*id, Vector3::new(p[0], p[1], 0.0)))
                .collect(),
        ),
    };
    if !truth_poses.is_empty() {
        let truth = stamped(
            &truth_poses.iter().map(|p| p.t).collect::<Vec<_>>(),
            &truth_poses.iter().map(|p| p.pose).collect::<Vec<_>>(),
        );
        let (errors, align) = trajectory_errors(estimate, &truth, Alignment::Se2, args.max_diff)
            .ok_or_else(|| {
                format!(
                    "{}: the ground truth does not overlap the estimate in time (no two poses within --max-diff {} s)",
                    args.input.display(),
                    args.max_diff
                )
            })?;
        say!(
            "pose     ATE {:.4} m, RPE {:.4} m / {:.5} rad over {} poses matched by time",
            errors.ate_rmse,
            errors.rpe_rmse,
            errors.rpe_rotation_rmse,
            errors.pairs
        );
        report.trajectory = Some(errors);
        report.ate_rmse = Some(errors.ate_rmse);
        report.rpe_rmse = Some(errors.rpe_rmse);
        if !truth_map.is_empty() && !mapped.is_empty() {
            let est: BTreeMap<u64, Vector3<f64>> = mapped
                .iter()
                .map(|(id, m)| (*id as u64, Vector3::new(m.x, m.y, 0.0)))
                .collect();
            let rmse = map_rmse(&est, &truth_map, &align)
                .map_err(|e| format!("{}: {e}", args.input.display()))?;
            say!(
                "map      landmark RMSE {rmse:.4} m over {} of the {} true landmarks",
                est.len(),
                truth_map.len()
            );
            report.map_rmse = Some(rmse);
        }
        // NEES at the estimates matched to a true pose (the first pose is known exactly).
        let by_time: BTreeMap<u64, &TimedPose> =
            truth_poses.iter().map(|p| (p.t.to_bits(), p)).collect();
        let values: Vec<f64> = input
            .times
            .iter()
            .zip(trace.poses.iter().zip(&trace.pose_covariances))
            .skip(1)
            .filter_map(|(t, (p, c))| {
                by_time
                    .get(&t.to_bits())
                    .and_then(|g| pose_nees(p, c, &g.pose))
            })
            .collect();
        if !values.is_empty() {
            let avg = values.iter().sum::<f64>() / values.len() as f64;
            let b = average_chi_square_band(3.0, values.len());
            say!(
                "NEES     robot pose, time average {avg:.3} (95 % band for {} independent steps [{:.3}, {:.3}])",
                values.len(),
                b.0,
                b.1
            );
            report.average_nees = Some(avg);
            report.nees_band = Some(b);
        }
    }
    Ok(truth_poses)
}

/// `--world MAP.json`: the map's RMSE against a landmark map, after aligning the map alone.
fn score_against_world(
    world: &Path,
    mapped: &[(usize, Vector2<f64>)],
    report: &mut FilterReport,
) -> Result<(), String> {
    let truth = io::load_map(world).map_err(|e| e.to_string())?;
    let est: BTreeMap<u64, Vector3<f64>> = mapped
        .iter()
        .map(|(id, m)| (*id as u64, Vector3::new(m.x, m.y, 0.0)))
        .collect();
    let (p, q): (Vec<Vector3<f64>>, Vec<Vector3<f64>>) = est
        .iter()
        .filter_map(|(id, m)| truth.get(id).map(|g| (*m, *g)))
        .unzip();
    let rmse = map_rmse(&est, &truth, &umeyama(&p, &q, false))
        .map_err(|e| format!("{}: {e}", world.display()))?;
    say!(
        "map      landmark RMSE against {} after alignment (of the map alone): {rmse:.4} m over {} of {} landmarks",
        world.display(),
        est.len(),
        truth.len()
    );
    report.world_landmark_rmse = Some(rmse);
    Ok(())
}

/// `--export-map`: the mapped landmarks with their covariances; under unknown correspondences
/// numbered in map order and labelled with the true landmark most of their sightings had.
fn export_map(path: &Path, trace: &FilterTrace, unknown: bool) -> Result<(), String> {
    let map = io::MapFile {
        landmarks: trace
            .landmarks
            .iter()
            .enumerate()
            .map(|(k, (label, m, c))| io::MapRecord {
                id: match (unknown, label) {
                    (false, Some(id)) => *id as u64,
                    _ => k as u64,
                },
                position: vec![m.x, m.y],
                covariance: Some(vec![vec![c[(0, 0)], c[(0, 1)]], vec![c[(1, 0)], c[(1, 1)]]]),
                label: label.filter(|_| unknown).map(|id| id as u64),
            })
            .collect(),
    };
    io::write_map(path, &map).map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
    say!(
        "wrote {} ({} landmarks)",
        path.display(),
        map.landmarks.len()
    );
    Ok(())
}

fn plot(
    args: &FilterArgs,
    name: &str,
    label: &str,
    input: &FilterInput,
    truth: &[TimedPose],
    trace: &FilterTrace,
    path: &Path,
) -> Result<(), String> {
    let mut plot = io::SvgPlot {
        title: format!("{name} ({label} correspondences): {}", args.input.display()),
        ..Default::default()
    };
    if !truth.is_empty() {
        plot.paths.push((
            "true path".into(),
            "#999999".into(),
            truth.iter().map(|p| [p.pose.t.x, p.pose.t.y]).collect(),
        ));
    }
    let true_landmarks: Vec<[f64; 2]> = match &input.truth {
        Truth::Run(run) => run.landmarks.clone(),
        Truth::Log { landmarks, .. } => landmarks.iter().map(|(_, p)| *p).collect(),
        Truth::None => Vec::new(),
    };
    if !true_landmarks.is_empty() {
        plot.points
            .push(("true landmarks".into(), "#000000".into(), true_landmarks));
    }
    if !trace.particle_clouds.is_empty() {
        let steps: Vec<String> = trace
            .particle_clouds
            .iter()
            .map(|(k, _)| k.to_string())
            .collect();
        plot.points.push((
            format!("particles at steps {}", steps.join(", ")),
            "#2ca02c".into(),
            trace
                .particle_clouds
                .iter()
                .flat_map(|(_, cloud)| cloud.iter().map(|p| [p.t.x, p.t.y]))
                .collect(),
        ));
    }
    plot.paths.push((
        format!("{name} path"),
        "#1f77b4".into(),
        trace.poses.iter().map(|p| [p.t.x, p.t.y]).collect(),
    ));
    plot.points.push((
        format!("{name} landmarks"),
        "#d62728".into(),
        trace.landmarks.iter().map(|(_, m, _)| [m.x, m.y]).collect(),
    ));
    plot.ellipses = trace
        .landmarks
        .iter()
        .map(|(_, m, c)| ([m.x, m.y], *c, "#d62728".to_string()))
        .collect();
    io::write_svg(path, &plot).map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
    say!("wrote {}", path.display());
    Ok(())
}
