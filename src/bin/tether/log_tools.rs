//! Logs in and graphs out: `tether import mrclam` (a published dataset as a tether log) and
//! `tether graph` (a log as a pose + landmark graph with the poses' times beside it).

use std::path::{Path, PathBuf};

use tether::io::{self, Format};
use tether::models::{RangeBearingNoise, VelocityNoiseDensity};
use tether::pipeline;
use tether::pipeline::LogGraphOptions;

#[derive(clap::Subcommand)]
pub enum ImportCommand {
    /// The UTIAS MRCLAM dataset (a directory of RobotN_*.dat, Barcodes.dat,
    /// Landmark_Groundtruth.dat): one robot's odometry, landmark sightings (by subject number)
    /// and ground truth.
    Mrclam {
        dir: PathBuf,
        #[arg(long, default_value_t = 1)]
        robot: u32,
        #[arg(short, long)]
        output: PathBuf,
    },
    /// A ROS 2 recording in MCAP (feature `mcap`): nav_msgs/Odometry into a planar log, or
    /// sensor_msgs/Imu (and NavSatFix) into an inertial log.
    #[cfg(feature = "mcap")]
    Mcap {
        input: PathBuf,
        /// The nav_msgs/msg/Odometry topic (an inertial log takes its first pose as the start).
        #[arg(long)]
        odometry_topic: Option<String>,
        /// The sensor_msgs/msg/Imu topic: the output is an inertial log.
        #[arg(long)]
        imu_topic: Option<String>,
        /// The sensor_msgs/msg/NavSatFix topic (with --imu-topic).
        #[arg(long, requires = "imu_topic")]
        gps_topic: Option<String>,
        /// With --imu-topic: the IMU's noise densities and bias random walks
        /// `SIGMA_A,SIGMA_G,SIGMA_BA,SIGMA_BG` for the log's `noise imu` record.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "0.01,0.000175,0.00167,0.000029"
        )]
        imu_noise: Vec<f64>,
        #[arg(short, long)]
        output: PathBuf,
    },
    /// The KITTI IMU and GPS files GTSAM ships in `gtsam/Data/` (those of its
    /// IMUKittiExampleGPS) as an inertial log for `tether fuse`.
    GtsamKitti {
        /// `KittiEquivBiasedImu.txt`.
        imu: PathBuf,
        /// `KittiGps_converted.txt`.
        gps: PathBuf,
        /// `KittiEquivBiasedImu_metadata.txt`.
        metadata: PathBuf,
        /// A fix's standard deviation per axis (m); the example's is √0.07.
        #[arg(long, default_value_t = 0.07f64.sqrt())]
        gps_sigma: f64,
        /// The fix the run starts at (the example's `first_gps_pose`).
        #[arg(long, default_value_t = 1)]
        first_fix: usize,
        #[arg(short, long)]
        output: PathBuf,
    },
}

pub fn run_import(command: &ImportCommand) -> Result<(), String> {
    match command {
        ImportCommand::Mrclam { dir, robot, output } => {
            if !(1..=5).contains(robot) {
                return Err(format!("--robot: MRCLAM has robots 1 to 5, found {robot}"));
            }
            let (log, report) = io::load_mrclam(dir, *robot).map_err(|e| e.to_string())?;
            for w in &report.warnings {
                eprintln!("warning: {w}");
            }
            io::write_log(output, &log)
                .map_err(|e| format!("{}: cannot write: {e}", output.display()))?;
            say!(
                "wrote {} (robot {robot}: {} odometry records, {} landmark sightings, {} true poses, {} landmarks; skipped {} out-of-order records, {} sightings before the odometry, {} robot sightings, {} unknown barcodes)",
                output.display(),
                report.odometry_records,
                report.sightings,
                log.truth.len(),
                log.landmarks.len(),
                report.out_of_order_skipped,
                report.before_odometry_skipped,
                report.robot_sightings_skipped,
                report.unknown_barcodes_skipped
            );
            Ok(())
        }
        #[cfg(feature = "mcap")]
        ImportCommand::Mcap {
            input,
            odometry_topic,
            imu_topic,
            gps_topic,
            imu_noise,
            output,
        } => run_import_mcap(
            input,
            odometry_topic,
            imu_topic,
            gps_topic,
            imu_noise,
            output,
        ),
        ImportCommand::GtsamKitti {
            imu,
            gps,
            metadata,
            gps_sigma,
            first_fix,
            output,
        } => {
            if !(gps_sigma.is_finite() && *gps_sigma > 0.0) {
                return Err(format!(
                    "--gps-sigma: expected a positive number, found {gps_sigma}"
                ));
            }
            let (log, report) = io::load_gtsam_kitti(imu, gps, metadata, *gps_sigma, *first_fix)
                .map_err(|e| e.to_string())?;
            io::write_inertial_log(output, &log)
                .map_err(|e| format!("{}: cannot write: {e}", output.display()))?;
            say!(
                "wrote {} ({} IMU samples, {} GPS fixes; skipped {} samples and {} fixes before the start)",
                output.display(),
                log.imu.len(),
                log.gps.len(),
                report.samples_skipped,
                report.fixes_skipped
            );
            Ok(())
        }
    }
}

#[cfg(feature = "mcap")]
fn run_import_mcap(
    input: &std::path::Path,
    odometry_topic: &Option<String>,
    imu_topic: &Option<String>,
    gps_topic: &Option<String>,
    imu_noise: &[f64],
    output: &std::path::Path,
) -> Result<(), String> {
    let noise: [f64; 4] = imu_noise
        .try_into()
        .ok()
        .filter(|n: &[f64; 4]| n.iter().all(|v| v.is_finite() && *v > 0.0))
        .ok_or_else(|| {
            format!("--imu-noise: expected four positive numbers, found {imu_noise:?}")
        })?;
    if odometry_topic.is_none() && imu_topic.is_none() {
        return Err("expected --odometry-topic or --imu-topic (or both)".into());
    }
    let topics = io::McapTopics {
        odometry: odometry_topic.clone(),
        imu: imu_topic.clone(),
        gps: gps_topic.clone(),
    };
    let (log, report) = io::import_mcap(input, &topics, noise).map_err(|e| e.to_string())?;
    let counts: Vec<String> = report
        .messages
        .iter()
        .map(|(t, n)| format!("{t} {n}"))
        .collect();
    let written = match &log {
        io::ImportedLog::Planar(log) => io::write_log(output, log)
            .map(|()| format!("{} odometry poses", log.velocity_controls().len())),
        io::ImportedLog::Inertial(log) => io::write_inertial_log(output, log)
            .map(|()| format!("{} IMU samples, {} GPS fixes", log.imu.len(), log.gps.len())),
    }
    .map_err(|e| format!("{}: cannot write: {e}", output.display()))?;
    say!(
        "wrote {} ({written}; skipped {} out-of-order messages and {} fixes without a fix or covariance; odometry at most {:.3} m off the plane, tilted {:.4} rad); messages per topic: {}",
        output.display(),
        report.out_of_order,
        report.fixes_skipped,
        report.largest_height,
        report.largest_tilt,
        counts.join(", ")
    );
    Ok(())
}

#[derive(clap::Args)]
pub struct GraphArgs {
    /// A tether log.
    input: PathBuf,
    /// The graph (g2o); the poses' times go to `OUTPUT.times`, which `tether optimize` reads
    /// back for `--export-trajectory`.
    #[arg(short, long)]
    output: PathBuf,
    /// A pose at every sighting time and at least every this many seconds.
    #[arg(long, default_value_t = 1.0)]
    max_pose_spacing: f64,
    #[command(flatten)]
    noise: NoiseArgs,
}

/// The noise flags `tether filter` and `tether graph` share.
#[derive(clap::Args)]
pub struct NoiseArgs {
    /// Logs: velocity-noise densities `A1,A2,A3,A4,SIGMA` (overrides the log's header).
    #[arg(long, value_delimiter = ',')]
    pub motion_noise: Option<Vec<f64>>,
    /// Range standard deviation (m), overriding the input's.
    #[arg(long)]
    pub range_sigma: Option<f64>,
    /// Bearing standard deviation (rad), overriding the input's.
    #[arg(long)]
    pub bearing_sigma: Option<f64>,
}

impl NoiseArgs {
    /// `noise` with the flags that are given applied, checked.
    pub fn measurement(&self, noise: RangeBearingNoise) -> Result<RangeBearingNoise, String> {
        for (flag, v) in [
            ("--range-sigma", self.range_sigma),
            ("--bearing-sigma", self.bearing_sigma),
        ] {
            if let Some(v) = v.filter(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(format!(
                    "{flag}: expected a positive standard deviation, found {v}"
                ));
            }
        }
        Ok(RangeBearingNoise {
            sigma_range: self.range_sigma.unwrap_or(noise.sigma_range),
            sigma_bearing: self.bearing_sigma.unwrap_or(noise.sigma_bearing),
        })
    }
}

/// `OUTPUT.times`, the side file with the poses' times.
pub fn times_path(graph: &Path) -> PathBuf {
    let mut s = graph.as_os_str().to_owned();
    s.push(".times");
    PathBuf::from(s)
}

pub fn run_graph(args: &GraphArgs) -> Result<(), String> {
    if !(args.max_pose_spacing.is_finite() && args.max_pose_spacing > 0.0) {
        return Err(format!(
            "--max-pose-spacing: expected a positive number of seconds, found {}",
            args.max_pose_spacing
        ));
    }
    let log = io::load_log(&args.input).map_err(|e| e.to_string())?;
    let motion_noise = motion_noise(args.noise.motion_noise.as_deref(), log.motion_noise)?;
    let measurement_noise = args.noise.measurement(
        log.measurement_noise
            .unwrap_or(io::DEFAULT_MEASUREMENT_NOISE),
    )?;
    let graph = pipeline::log_to_graph(
        &log,
        &LogGraphOptions {
            max_pose_spacing: args.max_pose_spacing,
            motion_noise,
            measurement_noise,
        },
    );
    if graph.unlabelled_sightings > 0 {
        eprintln!(
            "warning: {}: left out {} sightings without a landmark id (a graph needs the association)",
            args.input.display(),
            graph.unlabelled_sightings
        );
    }
    io::save(&args.output, &graph.dataset, None, Format::G2o)
        .map_err(|e| format!("{}: cannot write: {e}", args.output.display()))?;
    let times = times_path(&args.output);
    io::write_pose_times(&times, &graph.pose_times)
        .map_err(|e| format!("{}: cannot write: {e}", times.display()))?;
    let landmarks = graph.dataset.vertices.len() - graph.pose_times.len();
    say!(
        "wrote {} ({} poses numbered from {}, {landmarks} landmarks with the log's ids, {} edges) and {}",
        args.output.display(),
        graph.pose_times.len(),
        graph.first_pose_id,
        graph.dataset.edges.len(),
        times.display()
    );
    Ok(())
}

/// The velocity-noise densities from a `--motion-noise A1,A2,A3,A4,SIGMA` flag, else the
/// log's header, else the default; checked.
pub fn motion_noise(
    flag: Option<&[f64]>,
    header: Option<VelocityNoiseDensity>,
) -> Result<VelocityNoiseDensity, String> {
    let noise = match flag {
        Some(v) if v.len() != 5 => {
            return Err(format!(
                "--motion-noise: expected five values A1,A2,A3,A4,SIGMA, found {}",
                v.len()
            ));
        }
        Some(v) => VelocityNoiseDensity {
            alpha: [v[0], v[1], v[2], v[3]],
            floor: v[4],
        },
        None => header.unwrap_or(io::DEFAULT_MOTION_NOISE),
    };
    if !(noise.alpha.iter().all(|a| a.is_finite() && *a >= 0.0)
        && noise.floor.is_finite()
        && noise.floor > 0.0)
    {
        return Err(format!(
            "--motion-noise: expected four non-negative densities and a positive floor, found {:?} and {}",
            noise.alpha, noise.floor
        ));
    }
    Ok(noise)
}

/// `tether optimize --export-trajectory/--export-map`: the optimised poses in the TUM format,
/// stamped from `times` (`tether graph`'s side file) or, without it, by their vertex id; and
/// the optimised points as a map with their vertex ids.
pub fn export_graph_estimate(
    values: &tether::graph::Values,
    times: Option<&Path>,
    trajectory: Option<&Path>,
    map: Option<&Path>,
) -> Result<(), String> {
    use tether::eval::{StampedPose, planar_pose};
    use tether::graph::Variable;
    if let Some(path) = trajectory {
        let stamps = times
            .map(|p| io::load_pose_times(p).map_err(|e| e.to_string()))
            .transpose()?;
        let mut poses = Vec::new();
        for (key, v) in values.iter() {
            let pose = match v {
                Variable::Pose2(p) => planar_pose(p.t.x, p.t.y, p.theta),
                Variable::Pose3(p) => *p,
                _ => continue,
            };
            let t = match &stamps {
                Some(s) => *s.get(&key.0).ok_or_else(|| {
                    format!(
                        "{}: no time for pose {}",
                        times.expect("stamps come from a file").display(),
                        key.0
                    )
                })?,
                None => key.0 as f64,
            };
            poses.push(StampedPose { t, pose });
        }
        poses.sort_by(|a, b| a.t.total_cmp(&b.t));
        io::write_tum(path, &poses)
            .map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
        say!(
            "wrote {} ({} poses, TUM format, stamped {})",
            path.display(),
            poses.len(),
            times.map_or("by vertex id".to_string(), |p| format!(
                "from {}",
                p.display()
            ))
        );
    }
    if let Some(path) = map {
        let landmarks: Vec<io::MapRecord> = values
            .iter()
            .filter_map(|(key, v)| {
                let position = match v {
                    Variable::Point2(p) => vec![p.x, p.y],
                    Variable::Point3(p) => vec![p.x, p.y, p.z],
                    _ => return None,
                };
                Some(io::MapRecord {
                    id: key.0,
                    position,
                    covariance: None,
                    label: None,
                })
            })
            .collect();
        let count = landmarks.len();
        io::write_map(path, &io::MapFile { landmarks })
            .map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
        say!(
            "wrote {} ({count} landmarks with their vertex ids)",
            path.display()
        );
    }
    Ok(())
}

/// `tether optimize --plot`: the optimised poses as a path (in vertex order) and the points
/// as crosses, in the plane (x, y of 3D values).
pub fn plot_graph_estimate(
    values: &tether::graph::Values,
    title: String,
    path: &Path,
) -> Result<(), String> {
    use tether::graph::Variable;
    let (mut poses, mut points) = (Vec::new(), Vec::new());
    for (_, v) in values.iter() {
        match v {
            Variable::Pose2(p) => poses.push([p.t.x, p.t.y]),
            Variable::Pose3(p) => poses.push([p.translation.x, p.translation.y]),
            Variable::Point2(p) => points.push([p.x, p.y]),
            Variable::Point3(p) => points.push([p.x, p.y]),
            Variable::Vector(_) => {}
        }
    }
    let mut plot = io::SvgPlot {
        title,
        ..Default::default()
    };
    plot.paths
        .push(("optimised poses".into(), "#1f77b4".into(), poses));
    if !points.is_empty() {
        plot.points
            .push(("optimised landmarks".into(), "#d62728".into(), points));
    }
    io::write_svg(path, &plot).map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
    say!("wrote {}", path.display());
    Ok(())
}
