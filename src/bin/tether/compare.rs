//! `tether compare`: the filters (EKF-SLAM, UKF-SLAM, SEIF, FastSLAM) and GraphSLAM on one
//! simulated run, one table.

use std::path::PathBuf;

use serde::Serialize;
use tether::experiments::compare::{CompareOptions, Method, MethodResult, compare};
use tether::experiments::graph_slam::GraphSlamOptions;
use tether::filter::{AssociationOptions, Correspondence, FastSlamVersion, SeifOptions};
use tether::io::{self, Chart, SvgPlot};
use tether::sim::{LandmarkLayout, SimConfig, SimRun, TrajectoryShape, simulate};

#[derive(clap::Args)]
pub struct CompareArgs {
    #[arg(long, default_value_t = 100)]
    landmarks: usize,
    #[arg(long, default_value_t = 1000)]
    steps: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long, value_delimiter = ',', default_value = "ekf,seif,graph")]
    methods: Vec<Method>,
    #[arg(long, value_enum, default_value_t = LandmarkLayout::Random)]
    layout: LandmarkLayout,
    #[arg(long, value_enum, default_value_t = TrajectoryShape::Loop)]
    trajectory: TrajectoryShape,
    /// Radius of the loop / figure-eight, size of the lawn-mower field (m).
    #[arg(long, default_value_t = 10.0)]
    size: f64,
    /// SEIF: the largest number of active landmarks.
    #[arg(long, default_value_t = 8)]
    active: usize,
    #[command(flatten)]
    particles: crate::filter::ParticleArgs,
    /// GraphSLAM: re-optimise every K steps (incremental) instead of once at the end.
    #[arg(long)]
    every: Option<usize>,
    /// Spurious sightings as a fraction of the real ones.
    #[arg(long, default_value_t = 0.0)]
    clutter: f64,
    /// The filters associate by maximum likelihood instead of the known ids (GraphSLAM keeps
    /// the ids).
    #[arg(long)]
    unknown_correspondences: bool,
    #[arg(long)]
    report: Option<PathBuf>,
    /// Ground truth, each method's trajectory and landmarks, and the position error over time.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Write `truth.tum`, the run as `run.log`, and per method `METHOD.tum` (stamped k·dt) and
    /// `METHOD.map.json` (landmarks with their true ids) into this directory, for `tether eval`.
    #[arg(long)]
    export_dir: Option<PathBuf>,
}

/// `--export-dir`: the truth, the run, and every method's trajectory and map.
fn export(
    dir: &std::path::Path,
    run: &tether::sim::SimRun,
    results: &[MethodResult],
) -> Result<(), String> {
    use tether::eval::{StampedPose, planar_pose};
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: cannot create: {e}", dir.display()))?;
    let dt = run.config.dt;
    let stamped = |poses: &[tether::geometry::SE2]| -> Vec<StampedPose> {
        poses
            .iter()
            .enumerate()
            .map(|(k, p)| StampedPose {
                t: k as f64 * dt,
                pose: planar_pose(p.t.x, p.t.y, p.theta),
            })
            .collect()
    };
    let write_err =
        |p: &std::path::Path, e: std::io::Error| format!("{}: cannot write: {e}", p.display());
    let path = dir.join("truth.tum");
    io::write_tum(&path, &stamped(&run.true_poses)).map_err(|e| write_err(&path, e))?;
    let path = dir.join("run.log");
    io::write_log(&path, &tether::sim::run_to_log(run, None)).map_err(|e| write_err(&path, e))?;
    for r in results {
        let name = r.method.key();
        let path = dir.join(format!("{name}.tum"));
        io::write_tum(&path, &stamped(&r.poses)).map_err(|e| write_err(&path, e))?;
        let map = io::MapFile {
            landmarks: r
                .landmarks
                .iter()
                .map(|(id, m)| io::MapRecord {
                    id: *id as u64,
                    position: vec![m.x, m.y],
                    covariance: None,
                    label: None,
                })
                .collect(),
        };
        let path = dir.join(format!("{name}.map.json"));
        io::write_map(&path, &map).map_err(|e| write_err(&path, e))?;
    }
    println!(
        "wrote truth.tum, run.log and each method's .tum and .map.json to {}",
        dir.display()
    );
    Ok(())
}

#[derive(Serialize)]
struct Report<'a> {
    config: &'a SimConfig,
    options: &'a CompareOptions,
    results: &'a [MethodResult],
}

const COLOURS: [&str; 7] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf",
];

pub fn run(args: &CompareArgs) -> Result<(), String> {
    let config = SimConfig {
        landmarks: args.landmarks,
        steps: args.steps,
        seed: args.seed,
        layout: args.layout,
        trajectory: args.trajectory,
        size: args.size,
        clutter: args.clutter,
        ..SimConfig::default()
    };
    let run = simulate(&config);
    let options = CompareOptions {
        seif: SeifOptions {
            active_landmarks: Some(args.active),
            ..SeifOptions::default()
        },
        graph: GraphSlamOptions {
            reoptimise_every: args.every,
            ..GraphSlamOptions::default()
        },
        fastslam: args
            .particles
            .options(FastSlamVersion::MeasurementProposal, Correspondence::Known)?,
        isam: tether::incremental::SmootherOptions::default(),
        correspondence: if args.unknown_correspondences {
            Correspondence::MaximumLikelihood(AssociationOptions {
                max_range: config.max_range,
                field_of_view: config.field_of_view,
                ..AssociationOptions::default()
            })
        } else {
            Correspondence::Known
        },
    };
    let results = compare(&run, &args.methods, &options).map_err(|e| e.to_string())?;
    print_table(args, &config, &results);
    if let Some(dir) = &args.export_dir {
        export(dir, &run, &results)?;
    }
    if let Some(path) = &args.report {
        let report = Report {
            config: &config,
            options: &options,
            results: &results,
        };
        io::write_json(path, &report).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    if let Some(path) = &args.plot {
        let plot = comparison_plot(&config, &run, &results);
        io::write_svg(path, &plot).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    Ok(())
}

/// The table of the methods side by side, with the settings above it and the notes below.
fn print_table(args: &CompareArgs, config: &SimConfig, results: &[MethodResult]) {
    println!(
        "{} landmarks, {} steps, seed {} ({} correspondences for the filters; SEIF active set {}; GraphSLAM {})",
        config.landmarks,
        config.steps,
        config.seed,
        if args.unknown_correspondences {
            "unknown"
        } else {
            "known"
        },
        args.active,
        args.every.map_or("batch".to_string(), |k| format!(
            "re-optimised every {k} steps"
        ))
    );
    println!(
        "{:<18} {:>9} {:>9} {:>10} {:>10} {:>8} {:>6} {:>9} {:>11} {:>11} {:>11}",
        "method",
        "ATE [m]",
        "RPE [m]",
        "RPE [rad]",
        "map [m]",
        "NEES",
        "ESS",
        "total [s]",
        "median [ms]",
        "max [ms]",
        "state [KiB]"
    );
    for r in results {
        let a = &r.accuracy;
        println!(
            "{:<18} {:>9.4} {:>9.4} {:>10.5} {:>10.4} {:>8} {:>6} {:>9.3} {:>11.4} {:>11.3} {:>11.1}",
            r.method.label(),
            a.ate,
            a.rpe_translation,
            a.rpe_rotation,
            a.landmark_rmse,
            r.average_nees.map_or("-".into(), |n| format!("{n:.2}")),
            r.mean_effective_sample_size
                .map_or("-".into(), |n| format!("{n:.1}")),
            r.total_s,
            r.step_median_s * 1e3,
            r.step_max_s * 1e3,
            r.peak_state_bytes as f64 / 1024.0
        );
    }
    println!(
        "NEES: time average of the robot pose's (3 dof; 3 if consistent); filters use their online covariance (SEIF: conditioned on its Markov blanket; FastSLAM: the particle cloud's), GraphSLAM its smoothed marginals"
    );
    if args
        .methods
        .iter()
        .any(|m| matches!(m, Method::FastSlam1 | Method::FastSlam2))
    {
        println!(
            "ESS: FastSLAM's effective sample size 1/Σw² of {} particles, averaged over the steps",
            args.particles.particles
        );
    }
}

/// The trajectories and maps of every method over the truth, and their position errors over
/// time below.
fn comparison_plot(config: &SimConfig, run: &SimRun, results: &[MethodResult]) -> SvgPlot {
    let mut plot = SvgPlot {
        title: format!(
            "{} landmarks, {} steps, seed {}",
            config.landmarks, config.steps, config.seed
        ),
        ..Default::default()
    };
    plot.paths.push((
        "truth".into(),
        "#999999".into(),
        run.true_poses.iter().map(|p| [p.t.x, p.t.y]).collect(),
    ));
    plot.points.push((
        "true landmarks".into(),
        "#000000".into(),
        run.landmarks.clone(),
    ));
    let mut chart = Chart {
        title: "position error over time".into(),
        x_label: "step".into(),
        y_label: "error [m]".into(),
        ..Default::default()
    };
    for (r, colour) in results.iter().zip(COLOURS) {
        let label = r.method.label();
        plot.paths.push((
            label.into(),
            colour.into(),
            r.poses.iter().map(|p| [p.t.x, p.t.y]).collect(),
        ));
        plot.points.push((
            format!("{label} landmarks"),
            colour.into(),
            r.landmarks.iter().map(|(_, m)| [m.x, m.y]).collect(),
        ));
        chart.lines.push((
            label.into(),
            colour.into(),
            r.position_errors
                .iter()
                .enumerate()
                .map(|(k, e)| [k as f64, *e])
                .collect(),
        ));
    }
    plot.chart = Some(chart);
    plot
}
