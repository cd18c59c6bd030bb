//! `tether filter`: an online SLAM filter over a simulated run (JSON), a tether log or the
//! SLAM course's `sensor_data.dat`, with evaluation against whatever ground truth the input
//! has and the estimate exported for other tools.

mod export;
mod input;
mod score;

use std::path::PathBuf;
use std::time::Instant;

use nalgebra::Vector2;
use serde::Serialize;

use tether::eval::{
    Accuracy, TrajectoryErrors, average_chi_square_band, chi_square_quantile, median_and_max,
};
use tether::filter::{
    AssociationOptions, AssociationStats, Correspondence, FastSlamOptions, FastSlamVersion,
    FilterTrace, SeifOptions, UnscentedParams, run_ekf_steps, run_fastslam_steps, run_seif_steps,
    run_ukf_steps,
};
use tether::io::{self};

use export::{export_map, plot};
pub(crate) use export::{stamped, write_trajectory};
pub(crate) use input::{FilterInput, Truth, read_input};
use score::{score_against_truth, score_against_world};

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
    say_particles(args, &trace, &mut report);
    let truth_poses = score_against_truth(args, &input, &trace, &estimate, &mapped, &mut report)?;
    say_nis(&trace);
    if let Some(world) = &args.world {
        score_against_world(world, &mapped, &mut report)?;
    }
    if unknown {
        say_associations(&trace);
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

/// A particle filter's effective sample sizes, said and reported.
fn say_particles(args: &FilterArgs, trace: &FilterTrace, report: &mut FilterReport) {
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
}

/// The average normalised innovation squared, with its 95 % band.
fn say_nis(trace: &FilterTrace) {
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
}

/// The data association's precision and recall, with its counts.
fn say_associations(trace: &FilterTrace) {
    let s = trace.stats;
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
