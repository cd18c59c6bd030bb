//! The filter's input: a simulated run, a tether log or the course's files, with the ground
//! truth each one has.

use std::path::Path;

use tether::filter::{FilterStep, Motion, simulated_steps};
use tether::geometry::SE2;
use tether::io::{self, TimedPose};
use tether::models::{OdometryNoise, RangeBearingNoise};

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
