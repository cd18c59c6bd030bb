//! `tether localize`: the robot's pose against a known landmark map — EKF, UKF, grid (Markov),
//! Monte Carlo or multi-hypothesis localisation — over a simulated run, a tether log or the
//! SLAM course's log, scored against the input's truth.

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector2, Vector3};
use serde::Serialize;
use tether::filter::UnscentedParams;
use tether::geometry::SE2;
use tether::io::{self, SvgPlot};
use tether::localize::{
    EkfLocalizer, GridLocalizer, GridOptions, KldSampling, LandmarkMap, LocalizationScore,
    LocalizationTrace, Localizer, MclOptions, MhtOptions, MonteCarloLocalizer,
    MultiHypothesisLocalizer, RangeScanSensor, SightingModel, Tolerance, UkfLocalizer, localize,
    localize_scans, score_localization,
};

use crate::filter::{FilterInput, Truth, read_input};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LocalizeMethod {
    /// EKF localisation (Probabilistic Robotics Tables 7.2, 7.3).
    Ekf,
    /// UKF localisation on the state augmented with the noise (Table 7.4).
    Ukf,
    /// Histogram localisation on an (x, y, θ) grid (Table 8.1).
    Markov,
    /// Monte Carlo localisation with random-particle injection (Tables 8.2, 8.3).
    Mcl,
    /// Multi-hypothesis tracking (Jensfelt & Kristensen).
    Mht,
}

#[derive(clap::Args)]
pub struct LocalizeArgs {
    /// A simulated run (.json), a tether log or a SLAM-course `sensor_data.dat`.
    input: PathBuf,
    #[arg(long, value_enum)]
    method: LocalizeMethod,
    /// The map: landmarks (world.dat, `id x y` text, a map JSON or a log; default: the input's
    /// own), or an occupancy grid (ROS map_server `.yaml` + its image), localised against by
    /// the input's laser scans with --method mcl or markov.
    #[arg(long)]
    map: Option<PathBuf>,
    /// Unknown start: MCL and the grid spread over the map, MHT seeds its hypotheses from the
    /// first sighting; EKF and UKF start at the map's centre with a wide covariance (to show
    /// that they do not recover).
    #[arg(long)]
    global: bool,
    /// Do not use the sightings' landmark ids (look-alike landmarks).
    #[arg(long)]
    unknown_correspondences: bool,
    /// MCL: the number of particles.
    #[arg(long, default_value_t = MclOptions::default().particles)]
    particles: usize,
    /// MCL: no random-particle injection.
    #[arg(long)]
    no_injection: bool,
    /// MCL: KLD-sampling, resampling as many particles as the belief's spread needs (at most
    /// --particles; ε 0.05, δ 0.01, bins of 0.5 m × 0.5 m × 10°).
    #[arg(long)]
    kld: bool,
    /// MCL with --kld: never fewer particles than this.
    #[arg(long, default_value_t = KldSampling::default().min_particles)]
    min_particles: usize,
    /// MCL: weigh each scan with the power of its likelihood that keeps the effective sample
    /// size at this fraction of the particles, and roughen the copies (default: 0.5 for a
    /// laser's global localisation, off otherwise; 1 turns it off).
    #[arg(long)]
    tempering: Option<f64>,
    /// MCL and Markov: do not use the map-consistent motion model (by default a pose moved
    /// into occupied space is redrawn, or its cell emptied).
    #[arg(long)]
    no_map_consistent_motion: bool,
    /// Occupancy maps: the likelihood field's standard deviation of a hit (m; default 0.2 for
    /// MCL, 0.25 for Markov, whose cells stand for poses spread over them).
    #[arg(long)]
    sigma_hit: Option<f64>,
    /// Markov: the cell side (m; default 0.5 on a landmark map, 0.2 on an occupancy map).
    #[arg(long)]
    resolution: Option<f64>,
    /// Markov: heading bins (default 36 on a landmark map, 90 on an occupancy map: a laser's
    /// beam ends 8 m out move 0.35 m across a 5° bin, enough to prefer a look-alike room).
    #[arg(long)]
    heading_bins: Option<usize>,
    /// MCL: the seed of the sampling.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[command(flatten)]
    noise: crate::log_tools::NoiseArgs,
    #[arg(long)]
    report: Option<PathBuf>,
    /// The truth, the estimate and the belief (particles, cells or hypotheses) at four instants.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Write the pose estimate after every step in the TUM format, stamped as `tether filter`
    /// stamps it (for `tether eval`).
    #[arg(long)]
    export_trajectory: Option<PathBuf>,
}

#[derive(Serialize)]
struct Report<'a> {
    input: String,
    method: &'static str,
    global: bool,
    /// Landmark sightings: "known" or "unknown"; null for laser scans.
    correspondences: Option<&'static str>,
    steps: usize,
    final_position_error_m: Option<f64>,
    final_heading_error_rad: Option<f64>,
    converged_at_step: Option<usize>,
    score: Option<&'a LocalizationScore>,
    median_step_s: f64,
    max_step_s: f64,
    belief_sizes: &'a [usize],
    best_probabilities: &'a [f64],
    /// Steps after which the belief had collapsed and was re-initialised.
    recoveries: &'a [usize],
}

fn method_key(m: LocalizeMethod) -> &'static str {
    match m {
        LocalizeMethod::Ekf => "ekf",
        LocalizeMethod::Ukf => "ukf",
        LocalizeMethod::Markov => "markov",
        LocalizeMethod::Mcl => "mcl",
        LocalizeMethod::Mht => "mht",
    }
}

/// The map from `--map`, or the one the input carries.
fn load_landmarks(args: &LocalizeArgs, truth: &Truth) -> Result<LandmarkMap, String> {
    let map = match (&args.map, truth) {
        (Some(path), _) => {
            let points = io::load_map(path).map_err(|e| e.to_string())?;
            LandmarkMap::from_ids(
                points
                    .into_iter()
                    .map(|(id, p)| (id as usize, Vector2::new(p.x, p.y))),
            )
        }
        (None, Truth::Run(run)) => LandmarkMap::from_points(&run.landmarks),
        (None, Truth::Log { landmarks, .. }) if !landmarks.is_empty() => LandmarkMap::from_ids(
            landmarks
                .iter()
                .map(|(id, p)| (*id as usize, Vector2::new(p[0], p[1]))),
        ),
        _ => {
            return Err(format!(
                "{}: no map to localise against (give --map MAP)",
                args.input.display()
            ));
        }
    };
    if map.is_empty() {
        return Err("the map has no landmark to localise against".into());
    }
    Ok(map)
}

/// The true pose after every step, where the input has one.
fn true_poses(truth: &Truth, times: &[f64]) -> Option<Vec<SE2>> {
    match truth {
        Truth::Run(run) => Some(run.true_poses.clone()),
        Truth::Log { poses, .. } if !poses.is_empty() => times
            .iter()
            .map(|t| io::interpolate_pose(poses, *t))
            .collect(),
        _ => None,
    }
}

/// Whether `path` names an occupancy map (ROS map_server's YAML) rather than landmarks.
fn is_occupancy_map(path: &Path) -> bool {
    matches!(
        path.extension().and_then(|e| e.to_str()),
        Some("yaml" | "yml")
    )
}

/// Whether the run localises by laser on an occupancy map.
fn is_occupancy_map_run(args: &LocalizeArgs) -> bool {
    args.map.as_deref().is_some_and(is_occupancy_map)
}

pub fn run(args: &LocalizeArgs) -> Result<(), String> {
    let mut input = read_input(&args.input, &args.noise)?;
    input.noise = args.noise.measurement(input.noise)?;
    if let Some(path) = args.map.as_deref().filter(|_| is_occupancy_map_run(args)) {
        return run_on_grid(args, &input, path);
    }
    let map = load_landmarks(args, &input.truth)?;
    let (max_range, field_of_view) = input.sensor.unwrap_or_else(|| {
        // A log's sensor: its longest range and twice its widest bearing.
        let sightings = input.steps.iter().flat_map(|s| &s.sightings);
        let range = sightings.clone().map(|(_, z)| z.range).fold(0.0, f64::max);
        let bearing = sightings.map(|(_, z)| z.bearing.abs()).fold(0.0, f64::max);
        (
            range.max(1.0),
            (2.0 * bearing).clamp(0.1, std::f64::consts::TAU),
        )
    });
    let model = SightingModel::new(&input.noise, max_range, field_of_view);
    let gate = 9.21;
    let start = input.initial;
    let (lo, hi) = map.bounds(0.0);
    let centre = (lo + hi) / 2.0;
    // An EKF/UKF "global" start: the map's centre, the spread of the map.
    let (initial, covariance) = if args.global {
        let half = (hi - lo) / 2.0;
        (
            SE2::new(centre.x, centre.y, 0.0),
            Matrix3::from_diagonal(&Vector3::new(half.x.powi(2), half.y.powi(2), 3.0)),
        )
    } else {
        (start, Matrix3::identity() * 1e-6)
    };
    let mut localizer: Box<dyn Localizer> = match args.method {
        LocalizeMethod::Ekf => Box::new(EkfLocalizer::new(
            &initial,
            covariance,
            map.clone(),
            input.noise,
            gate,
        )),
        LocalizeMethod::Ukf => Box::new(
            UkfLocalizer::new(
                &initial,
                covariance,
                map.clone(),
                input.noise,
                UnscentedParams::default(),
                gate,
            )
            .map_err(|e| e.to_string())?,
        ),
        LocalizeMethod::Markov => {
            if !args.global {
                return Err("--method markov localises globally: add --global".into());
            }
            Box::new(
                GridLocalizer::global(
                    map.clone(),
                    model,
                    GridOptions {
                        resolution: args.resolution.unwrap_or(GridOptions::default().resolution),
                        heading_bins: args
                            .heading_bins
                            .unwrap_or(GridOptions::default().heading_bins),
                        ..GridOptions::default()
                    },
                )
                .map_err(|e| e.to_string())?,
            )
        }
        LocalizeMethod::Mcl => {
            let options = mcl_options(args, None)?;
            Box::new(
                if args.global {
                    MonteCarloLocalizer::global(map.clone(), model, options)
                } else {
                    MonteCarloLocalizer::tracking(
                        &start,
                        &(Matrix3::identity() * 0.01),
                        map.clone(),
                        model,
                        options,
                    )
                }
                .map_err(|e| e.to_string())?,
            )
        }
        LocalizeMethod::Mht => Box::new(if args.global {
            MultiHypothesisLocalizer::global(map.clone(), input.noise, MhtOptions::default())
        } else {
            MultiHypothesisLocalizer::tracking(
                &[(start, Matrix3::identity() * 1e-6)],
                map.clone(),
                input.noise,
                MhtOptions::default(),
            )
        }),
    };
    let trace = localize(
        localizer.as_mut(),
        &input.steps,
        !args.unknown_correspondences,
    );
    let points = map.positions().iter().map(|m| [m.x, m.y]).collect();
    finish(
        args,
        &input,
        &trace,
        &format!("{} landmarks in the map", map.len()),
        points,
    )
}

/// The grid's default cells on an occupancy map: 0.2 m × 4° (`--heading-bins` docs).
const LASER_GRID: GridOptions = GridOptions {
    resolution: 0.2,
    heading_bins: 90,
    margin: 0.0,
    map_consistent_motion: true,
};

/// The settings of Monte Carlo localisation from the flags.
fn mcl_options(args: &LocalizeArgs, default_tempering: Option<f64>) -> Result<MclOptions, String> {
    let tempering = match args.tempering {
        Some(f) if !(f > 0.0 && f <= 1.0) => {
            return Err(format!(
                "--tempering: expected a fraction in (0, 1], found {f}"
            ));
        }
        Some(1.0) => None,
        Some(f) => Some(f),
        None => default_tempering,
    };
    Ok(MclOptions {
        particles: args.particles,
        inject: !args.no_injection,
        seed: args.seed,
        tempering,
        kld: args.kld.then_some(KldSampling {
            min_particles: args.min_particles,
            ..KldSampling::default()
        }),
        map_consistent_motion: !args.no_map_consistent_motion,
        ..MclOptions::default()
    })
}

/// Localisation by laser scans on an occupancy-grid map.
fn run_on_grid(args: &LocalizeArgs, input: &FilterInput, path: &Path) -> Result<(), String> {
    let method = method_key(args.method);
    if !matches!(args.method, LocalizeMethod::Mcl | LocalizeMethod::Markov) {
        return Err(format!(
            "--method {method} localises against landmarks; on an occupancy map ({}) use --method mcl or markov",
            path.display()
        ));
    }
    let grid = io::load_occupancy_map(path).map_err(|e| e.to_string())?;
    let Some((laser, scans)) = &input.laser_scans else {
        return Err(format!(
            "{}: no laser scans to localise with on an occupancy map (expected a `laser` record and `scan` records)",
            args.input.display()
        ));
    };
    let markov = args.method == LocalizeMethod::Markov;
    let sigma_hit = args.sigma_hit.unwrap_or(if markov { 0.25 } else { 0.2 });
    if !(sigma_hit > 0.0 && sigma_hit.is_finite()) {
        return Err(format!(
            "--sigma-hit: expected a positive length in metres, found {sigma_hit}"
        ));
    }
    let occupied: Vec<[f64; 2]> = occupied_cells(&grid);
    let (w, h) = grid.size();
    let description = format!(
        "an occupancy map of {w} × {h} cells of {} m",
        grid.resolution()
    );
    let sensor = RangeScanSensor::new(grid, 0.8, 0.2, sigma_hit, laser.max_range)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    let mut localizer: Box<dyn Localizer<[(f64, f64)]>> = match args.method {
        LocalizeMethod::Markov => {
            if !args.global {
                return Err("--method markov localises globally: add --global".into());
            }
            Box::new(
                GridLocalizer::global_with(
                    sensor,
                    GridOptions {
                        resolution: args.resolution.unwrap_or(LASER_GRID.resolution),
                        heading_bins: args.heading_bins.unwrap_or(LASER_GRID.heading_bins),
                        margin: 0.0,
                        map_consistent_motion: !args.no_map_consistent_motion,
                    },
                )
                .map_err(|e| e.to_string())?,
            )
        }
        _ => Box::new(
            if args.global {
                MonteCarloLocalizer::global_with(sensor, mcl_options(args, Some(0.5))?)
            } else {
                MonteCarloLocalizer::tracking_with(
                    &input.initial,
                    &(Matrix3::identity() * 0.01),
                    sensor,
                    mcl_options(args, None)?,
                )
            }
            .map_err(|e| e.to_string())?,
        ),
    };
    let steps = input.steps.iter().zip(scans).map(|(step, scan)| {
        (
            &step.motion,
            scan.as_ref().map(|ranges| laser.beams_of(ranges)),
        )
    });
    let trace = localize_scans(localizer.as_mut(), steps);
    finish(args, input, &trace, &description, occupied)
}

/// The centres of a grid's occupied cells (for the plot).
fn occupied_cells(grid: &tether::models::OccupancyGrid) -> Vec<[f64; 2]> {
    let (w, h) = grid.size();
    let (o, r) = (grid.origin(), grid.resolution());
    (0..h)
        .flat_map(|j| (0..w).map(move |i| (i, j)))
        .filter(|&(i, j)| grid.is_occupied_cell(i, j))
        .map(|(i, j)| [o.x + (i as f64 + 0.5) * r, o.y + (j as f64 + 0.5) * r])
        .collect()
}

/// The summary lines, the exports, the plot and the report of a localisation run.
fn finish(
    args: &LocalizeArgs,
    input: &FilterInput,
    trace: &LocalizationTrace,
    map_description: &str,
    map_points: Vec<[f64; 2]>,
) -> Result<(), String> {
    let (median, max) = tether::eval::median_and_max(&trace.step_times);
    let correspondences = match (is_occupancy_map_run(args), args.unknown_correspondences) {
        (true, _) => None,
        (false, true) => Some("unknown"),
        (false, false) => Some("known"),
    };
    say!(
        "{} localisation{}, {}, {} steps, {map_description}",
        method_key(args.method).to_uppercase(),
        if args.global { " (global)" } else { "" },
        correspondences.map_or("laser scans".to_string(), |c| format!(
            "{c} correspondences"
        )),
        input.steps.len(),
    );
    let truth = true_poses(&input.truth, &input.times);
    let score = truth
        .as_ref()
        .map(|t| score_localization(trace, t, Tolerance::default()));
    if let Some(s) = &score {
        say!(
            "error    final {:.3} m, {:.4} rad; converged (within {} m and {:.0}°) at step {}",
            s.final_position_error_m,
            s.final_heading_error_rad,
            s.tolerance.position,
            s.tolerance.heading.to_degrees(),
            s.converged_at_step
                .map_or("never".to_string(), |k| k.to_string())
        );
        if let Some(n) = s.average_nees {
            say!("NEES     robot pose, time average {n:.3}");
        }
    }
    if let Some(&last) = trace.belief_sizes.last() {
        say!(
            "belief   {last} at the end (hypotheses, particles or cells with mass){}",
            trace
                .best_probabilities
                .last()
                .map_or(String::new(), |p| format!(
                    ", the most probable hypothesis at {p:.3}"
                ))
        );
    }
    if !trace.recoveries.is_empty() {
        say!(
            "warning  the belief collapsed (nothing explained a scan) and was re-initialised after steps {:?}",
            trace.recoveries
        );
    }
    say!(
        "time     per step median {:.1} µs, max {:.1} µs, all steps {:.3} s",
        median * 1e6,
        max * 1e6,
        trace.step_times.iter().sum::<f64>()
    );
    if let Some(path) = &args.export_trajectory {
        let estimate = crate::filter::stamped(&input.times, &trace.poses);
        crate::filter::write_trajectory(path, &estimate)?;
    }
    if let Some(path) = &args.plot {
        plot(args, map_points, truth.as_deref(), trace, path)?;
    }
    if let Some(path) = &args.report {
        let report = Report {
            input: args.input.display().to_string(),
            method: method_key(args.method),
            global: args.global,
            correspondences,
            steps: input.steps.len(),
            final_position_error_m: score.as_ref().map(|s| s.final_position_error_m),
            final_heading_error_rad: score.as_ref().map(|s| s.final_heading_error_rad),
            converged_at_step: score.as_ref().and_then(|s| s.converged_at_step),
            score: score.as_ref(),
            median_step_s: median,
            max_step_s: max,
            belief_sizes: &trace.belief_sizes,
            best_probabilities: &trace.best_probabilities,
            recoveries: &trace.recoveries,
        };
        io::write_json(path, &report)
            .map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
    }
    Ok(())
}

const SNAPSHOT_COLOURS: [&str; 5] = ["#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf"];

fn plot(
    args: &LocalizeArgs,
    map_points: Vec<[f64; 2]>,
    truth: Option<&[SE2]>,
    trace: &LocalizationTrace,
    path: &Path,
) -> Result<(), String> {
    let mut plot = SvgPlot {
        title: format!(
            "{} localisation: {}",
            method_key(args.method).to_uppercase(),
            args.input.display()
        ),
        ..Default::default()
    };
    plot.points
        .push(("map".into(), "#000000".into(), map_points));
    if let Some(truth) = truth {
        plot.paths.push((
            "true path".into(),
            "#999999".into(),
            truth.iter().map(|p| [p.t.x, p.t.y]).collect(),
        ));
    }
    plot.paths.push((
        "estimate".into(),
        "#1f77b4".into(),
        trace.poses.iter().map(|p| [p.t.x, p.t.y]).collect(),
    ));
    for ((step, belief), colour) in trace.snapshots.iter().zip(SNAPSHOT_COLOURS) {
        if !belief.is_empty() {
            plot.points.push((
                format!("belief at step {step}"),
                colour.into(),
                belief.iter().map(|(p, _)| [p.t.x, p.t.y]).collect(),
            ));
        }
    }
    // The belief's size over time (hypotheses, particles or cells), and for MHT the best
    // hypothesis's probability (×100, on the same axis).
    let mut chart = io::Chart {
        title: "belief over time".into(),
        x_label: "step".into(),
        y_label: "hypotheses, particles or cells".into(),
        ..Default::default()
    };
    chart.lines.push((
        "belief size".into(),
        "#1f77b4".into(),
        trace
            .belief_sizes
            .iter()
            .enumerate()
            .map(|(k, n)| [k as f64, *n as f64])
            .collect(),
    ));
    if !trace.best_probabilities.is_empty() {
        chart.lines.push((
            "best hypothesis probability × 100".into(),
            "#d62728".into(),
            trace
                .best_probabilities
                .iter()
                .enumerate()
                .map(|(k, p)| [(k + 1) as f64, 100.0 * p])
                .collect(),
        ));
    }
    plot.chart = Some(chart);
    io::write_svg(path, &plot).map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
    say!("wrote {}", path.display());
    Ok(())
}
