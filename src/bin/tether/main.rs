//! The `tether` command line: optimise, inspect, convert and generate pose graphs.

/// See `Cargo.toml`: freed memory stays with the process for the next allocation.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use tether::factors::ResidualConvention;
use tether::io::{self, Format, InformationPolicy, LoadOptions};
use tether::pipeline;
use tether::sim::{
    LandmarkLayout, PoseGraphWorld, SimConfig, TrajectoryShape, generate_pose_graph, simulate,
};

/// `println!` that ignores a closed stdout (e.g. `tether ... | head`) instead of panicking.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

mod calibrate;
mod certify;
mod compare;
mod eval;
mod filter;
mod inertial;
mod linearize;
mod localize;
mod log_tools;
mod optimize;
mod progress;
mod replay;
mod robust;

#[derive(Parser)]
#[command(
    name = "tether",
    version,
    about = "Pose-graph SLAM: optimise g2o/TORO graphs with sparse Gauss-Newton / Levenberg-Marquardt"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Optimise a pose graph and optionally write the result.
    Optimize(optimize::OptimizeArgs),
    /// Write the linear system (H, J, g, Ω) at the file's values or the optimum, as Matrix Market.
    Linearize(linearize::LinearizeArgs),
    /// Stream a file pose by pose through the incremental smoother (the protocol of GTSAM's
    /// ISAM2 baseline) and report the time per step and the final chi2 against the batch optimum.
    Replay(replay::ReplayArgs),
    /// Add random false loop closures (the standard test of robust back ends).
    Corrupt {
        input: PathBuf,
        output: PathBuf,
        /// False closures as a fraction of the existing edges.
        #[arg(long, default_value_t = 0.1)]
        outliers: f64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Counts per tag, connected components and fixed vertices.
    Info {
        input: PathBuf,
        #[arg(long, value_enum, default_value_t = InformationPolicy::Reject)]
        information: InformationPolicy,
        /// The input's format when its content cannot tell (EDGE2 lines alone: TORO or iSAM).
        #[arg(long, value_enum)]
        format: Option<Format>,
    },
    /// Convert between g2o (.g2o) and TORO (.graph), chosen by the output extension.
    Convert {
        input: PathBuf,
        output: PathBuf,
        #[arg(long, value_enum, default_value_t = InformationPolicy::Reject)]
        information: InformationPolicy,
        /// The input's format when its content cannot tell (EDGE2 lines alone: TORO or iSAM).
        #[arg(long, value_enum)]
        format: Option<Format>,
    },
    /// Simulate a landmark-SLAM run (seeded) and write it as JSON (.json), as a tether log
    /// (.log) or as a g2o graph (.g2o); with --world, a laser run in a floor of rooms, written
    /// as a log with scans beside its occupancy map (ROS map_server YAML + PGM).
    Simulate {
        /// A laser run in an occupancy-grid world instead of a landmark run: `rooms` (doors at
        /// seeded places) or `symmetric` (doors centred, every room alike). The landmark
        /// settings do not apply; --kidnap carries the robot to another room's middle.
        #[arg(long, value_enum)]
        world: Option<tether::sim::World>,
        /// With --world: where the map goes (default: the output with the extension .yaml;
        /// the image beside it with .pgm).
        #[arg(long)]
        map_output: Option<PathBuf>,
        #[arg(long, default_value_t = 50)]
        landmarks: usize,
        #[arg(long, default_value_t = 500)]
        steps: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, value_enum, default_value_t = LandmarkLayout::Random)]
        layout: LandmarkLayout,
        #[arg(long, value_enum, default_value_t = TrajectoryShape::Loop)]
        trajectory: TrajectoryShape,
        /// Spurious sightings as a fraction of the real ones.
        #[arg(long, default_value_t = 0.0)]
        clutter: f64,
        /// Probability of detecting a landmark in view.
        #[arg(long, default_value_t = 1.0)]
        detection: f64,
        /// Radius of the loop / figure-eight, size of the lawn-mower field (m).
        #[arg(long, default_value_t = 10.0)]
        size: f64,
        /// A .log output: write the commands as a logger sampling at this rate (Hz) would
        /// (default: one record per simulated step).
        #[arg(long)]
        log_rate: Option<f64>,
        /// Kidnap the robot after this step: move it by --kidnap-offset without odometry.
        #[arg(long)]
        kidnap: Option<usize>,
        /// The kidnapping's displacement `X,Y,THETA` in the world frame (m, m, rad).
        #[arg(long, value_delimiter = ',', default_value = "4,-3,1.5")]
        kidnap_offset: Vec<f64>,
        #[command(flatten)]
        inertial: inertial::InertialSimArgs,
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Fuse an inertial log (IMU samples, GPS fixes) in the incremental smoother: keyframes
    /// tied by preintegrated IMU factors, GPS factors on them; export the keyframes (TUM) and
    /// evaluate against the log's truth.
    Fuse(inertial::FuseArgs),
    /// Run an online SLAM filter over a simulated run (.json), a tether log or a SLAM-course
    /// log (sensor_data.dat); evaluate against the input's ground truth; export the estimate.
    Filter(filter::FilterArgs),
    /// Localise the robot against a known landmark map (EKF, UKF, grid, Monte Carlo or
    /// multi-hypothesis), with position tracking, global localisation and kidnapping.
    Localize(localize::LocalizeArgs),
    /// An estimated trajectory (TUM) against ground truth (TUM): ATE and RPE after alignment
    /// (evo's conventions), and a landmark map against a true map.
    Eval(eval::EvalArgs),
    /// A tether log as a pose + landmark graph (g2o): poses at sighting times, odometry
    /// preintegrated between them, landmarks with the log's ids.
    Graph(log_tools::GraphArgs),
    /// Optimise SE-Sync's F and certify the result globally optimal (or refute it), or certify
    /// the estimate stored in the file.
    Certify(certify::CertifyArgs),
    /// Fit the motion and sensor noise from a log's ground truth; prints the log header lines.
    Calibrate(calibrate::CalibrateArgs),
    /// A published dataset as a tether log.
    #[command(subcommand)]
    Import(log_tools::ImportCommand),
    /// EKF-SLAM, SEIF and GraphSLAM on the same simulated run: accuracy, consistency, time, memory.
    Compare(compare::CompareArgs),
    /// Generate a synthetic pose graph with a seeded random generator.
    Generate {
        #[arg(value_enum)]
        world: PoseGraphWorld,
        #[arg(long, default_value_t = 500)]
        poses: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(short, long)]
        output: PathBuf,
    },
}

/// The process's peak resident set size so far (Linux `/proc/self/status` `VmHWM`); `None`
/// where the system does not report it.
fn max_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// An explicit `--threads`: refused outside 1..=cores, else the cap on everything that does
/// not take it directly (`tether::linear::limit_threads`).
fn limit_threads(threads: Option<usize>) -> Result<(), String> {
    let cores = tether::solve::available_cores();
    match threads {
        Some(t) if t == 0 || t > cores => {
            Err(tether::solve::OptionsError::Threads { threads: t, cores }.to_string())
        }
        Some(t) => {
            tether::linear::limit_threads(t);
            Ok(())
        }
        None => Ok(()),
    }
}

/// The output format: by extension (`.g2o`, `.graph`), else the input's — except that iSAM files
/// hold no vertex values, so optimised iSAM input is written as g2o.
fn format_for(path: &Path, fallback: Format) -> Format {
    match path.extension().and_then(|e| e.to_str()) {
        Some("graph") => Format::Toro,
        Some("g2o") => Format::G2o,
        _ if fallback == Format::Isam => Format::G2o,
        _ => fallback,
    }
}

fn load(
    input: &Path,
    information: InformationPolicy,
    format: Option<Format>,
) -> Result<(io::Dataset, io::LoadReport), String> {
    let (dataset, report) = io::load(
        input,
        &LoadOptions {
            information_policy: information,
            format,
        },
    )
    .map_err(|e| e.to_string())?;
    for w in &report.warnings {
        eprintln!("warning: {}: {w}", input.display());
    }
    Ok((dataset, report))
}

fn run_corrupt(input: &Path, output: &Path, fraction: f64, seed: u64) -> Result<(), String> {
    if !(0.0..1.0).contains(&fraction) {
        return Err(format!(
            "--outliers {fraction}: expected a fraction of the edges in [0, 1)"
        ));
    }
    let (mut dataset, _) = load(input, InformationPolicy::Reject, None)?;
    let added = tether::sim::add_false_loop_closures(&mut dataset, fraction, seed);
    let format = format_for(output, dataset.format);
    io::save(output, &dataset, None, format)
        .map_err(|e| format!("{}: cannot write: {e}", output.display()))?;
    say!(
        "wrote {} with {added} false loop closures added to {} edges (seed {seed})",
        output.display(),
        dataset.edges.len() - added
    );
    Ok(())
}

fn run_info(
    input: &Path,
    information: InformationPolicy,
    format: Option<Format>,
) -> Result<(), String> {
    let (dataset, report) = load(input, information, format)?;
    let problem =
        pipeline::build_problem(&dataset, ResidualConvention::G2o).map_err(|e| e.to_string())?;
    let choice = tether::solve::choose_gauge(
        &problem.graph,
        &problem.values,
        &problem.fixed,
        &tether::solve::Gauge::Auto,
    );
    let (gauge, components) = (&choice.added, choice.components);
    say!("file        {}", input.display());
    say!(
        "format      {:?}{}",
        report.format,
        if dataset.is_3d() { " (3D)" } else { " (2D)" }
    );
    for (tag, count) in &report.tag_counts {
        say!("  {tag:<18} {count}");
    }
    for (tag, count) in &report.unknown_tags {
        say!("  {tag:<18} {count} (unknown, skipped)");
    }
    say!(
        "vertices    {}{}",
        problem.values.len(),
        if report.vertices_from_odometry {
            " (from edges; initial values by odometry)"
        } else {
            ""
        }
    );
    say!("edges       {}", dataset.edges.len());
    say!("components  {components}");
    let fixed_by_file: Vec<String> = dataset.fixed.iter().map(|k| k.to_string()).collect();
    say!(
        "fixed       {}",
        if fixed_by_file.is_empty() {
            "none in the file".to_string()
        } else {
            fixed_by_file.join(" ")
        }
    );
    let gauge: Vec<String> = gauge.iter().map(|k| k.to_string()).collect();
    if !gauge.is_empty() {
        say!(
            "gauge       {} (held fixed by the optimiser)",
            gauge.join(" ")
        );
    }
    let o = pipeline::objectives(&dataset, &problem.values).map_err(|e| e.to_string())?;
    say!(
        "chi2        g2o {:.10e}  lie {:.10e}  SE-Sync F {:.10e}",
        o.chi2_g2o,
        o.chi2_lie,
        o.sesync_f
    );
    let mut held: Vec<tether::graph::Key> = problem.fixed.clone();
    held.extend(choice.added.iter().copied());
    let free = tether::solve::free_directions(&problem.graph, &problem.values, &held)
        .map_err(|e| e.to_string())?;
    if free.is_empty() {
        say!("free        none: every variable is constrained in all its directions");
    }
    for f in &free {
        say!("free        {}", f.describe());
    }
    if report.non_positive_definite > 0 {
        say!(
            "information {} not positive definite (policy {:?})",
            report.non_positive_definite,
            report.information_policy
        );
    }
    Ok(())
}

fn run_convert(
    input: &Path,
    output: &Path,
    information: InformationPolicy,
    format: Option<Format>,
) -> Result<(), String> {
    let (dataset, _) = load(input, information, format)?;
    let values = if dataset.vertices.is_empty() {
        Some(
            pipeline::build_problem(&dataset, ResidualConvention::G2o)
                .map_err(|e| e.to_string())?
                .values,
        )
    } else {
        None
    };
    let format = format_for(
        output,
        if dataset.format == Format::G2o {
            Format::Toro
        } else {
            Format::G2o
        },
    );
    if format == Format::Toro && !dataset.fixed.is_empty() {
        eprintln!(
            "warning: TORO has no FIX line: the {} fixed vertex id(s) are not written",
            dataset.fixed.len()
        );
    }
    io::save(output, &dataset, values.as_ref(), format)
        .map_err(|e| format!("{}: cannot write: {e}", output.display()))?;
    say!("wrote {} ({format:?})", output.display());
    Ok(())
}

fn run_generate(
    world: PoseGraphWorld,
    poses: usize,
    seed: u64,
    output: &Path,
) -> Result<(), String> {
    let dataset = generate_pose_graph(world, poses, seed);
    io::save(output, &dataset, None, Format::G2o)
        .map_err(|e| format!("{}: cannot write: {e}", output.display()))?;
    say!(
        "wrote {} ({} vertices, {} edges, seed {seed})",
        output.display(),
        dataset.vertices.len(),
        dataset.edges.len()
    );
    Ok(())
}

fn run_laser_simulate(
    config: &tether::sim::LaserRunConfig,
    log_rate: bool,
    output: &Path,
    map_output: Option<&Path>,
) -> Result<(), String> {
    if output.extension().and_then(|e| e.to_str()) != Some("log") {
        return Err(format!(
            "{}: a laser run (--world) is written as a tether log: expected a .log output",
            output.display()
        ));
    }
    if log_rate {
        return Err("--log-rate: a laser run logs one command and one scan per step".into());
    }
    if let Some(step) = config.kidnap.filter(|k| *k == 0 || *k > config.steps) {
        return Err(format!(
            "--kidnap {step}: expected a step in 1..={}",
            config.steps
        ));
    }
    let run = tether::sim::simulate_laser_run(config).map_err(|e| e.to_string())?;
    let map_path = map_output.map_or_else(|| output.with_extension("yaml"), Path::to_path_buf);
    io::write_occupancy_map(&map_path, &run.grid)
        .map_err(|e| format!("{}: cannot write: {e}", map_path.display()))?;
    io::write_log(output, &run.log)
        .map_err(|e| format!("{}: cannot write: {e}", output.display()))?;
    let (w, h) = run.grid.size();
    say!(
        "wrote {} ({} steps, {} scans of {} beams, seed {}) and its map {} ({w} × {h} cells of {} m)",
        output.display(),
        config.steps,
        run.log.scans.len(),
        config.laser.beams,
        config.seed,
        map_path.display(),
        run.grid.resolution()
    );
    Ok(())
}

fn run_simulate(config: &SimConfig, log_rate: Option<f64>, output: &Path) -> Result<(), String> {
    if !(0.0..=1.0).contains(&config.clutter)
        || !(0.0..=1.0).contains(&config.detection_probability)
    {
        return Err("--clutter and --detection must lie in [0, 1]".into());
    }
    if let Some(rate) = log_rate.filter(|r| !(r.is_finite() && *r > 0.0)) {
        return Err(format!(
            "--log-rate: expected a positive rate in Hz, found {rate}"
        ));
    }
    let run = simulate(config);
    let extension = output.extension().and_then(|e| e.to_str());
    if log_rate.is_some() && extension != Some("log") {
        return Err("--log-rate applies to a .log output".into());
    }
    let write = match extension {
        Some("g2o") => io::save(
            output,
            &tether::sim::run_to_dataset(&run),
            None,
            Format::G2o,
        ),
        Some("log") => io::write_log(output, &tether::sim::run_to_log(&run, log_rate)),
        _ => tether::sim::save_run(output, &run),
    };
    write.map_err(|e| format!("{}: cannot write: {e}", output.display()))?;
    let sightings: usize = run.steps.iter().map(|s| s.sightings.len()).sum();
    let clutter = run
        .steps
        .iter()
        .flat_map(|s| &s.sightings)
        .filter(|s| s.landmark.is_none())
        .count();
    say!(
        "wrote {} ({} landmarks, {} steps, {sightings} sightings of which {clutter} clutter, seed {})",
        output.display(),
        run.landmarks.len(),
        run.steps.len(),
        config.seed
    );
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Optimize(args) => optimize::run(args),
        Command::Linearize(args) => linearize::run(args),
        Command::Replay(args) => replay::run(args),
        Command::Compare(args) => compare::run(args),
        Command::Corrupt {
            input,
            output,
            outliers,
            seed,
        } => run_corrupt(input, output, *outliers, *seed),
        Command::Info {
            input,
            information,
            format,
        } => run_info(input, *information, *format),
        Command::Convert {
            input,
            output,
            information,
            format,
        } => run_convert(input, output, *information, *format),
        Command::Generate {
            world,
            poses,
            seed,
            output,
        } => run_generate(*world, *poses, *seed, output),
        Command::Simulate {
            inertial,
            seed,
            output,
            ..
        } if inertial.inertial => inertial::run_simulate(inertial, *seed, output),
        Command::Simulate {
            world: Some(world),
            map_output,
            steps,
            seed,
            kidnap,
            log_rate,
            output,
            ..
        } => run_laser_simulate(
            &tether::sim::LaserRunConfig {
                world: *world,
                steps: *steps,
                seed: *seed,
                kidnap: *kidnap,
                ..Default::default()
            },
            log_rate.is_some(),
            output,
            map_output.as_deref(),
        ),
        Command::Simulate {
            landmarks,
            steps,
            seed,
            layout,
            trajectory,
            clutter,
            detection,
            size,
            log_rate,
            kidnap,
            kidnap_offset,
            output,
            ..
        } => {
            let kidnap = match (kidnap, kidnap_offset.as_slice()) {
                (None, _) => None,
                (Some(step), [x, y, theta]) if *step >= 1 && *step <= *steps => {
                    Some(tether::sim::Kidnap {
                        step: *step,
                        offset: [*x, *y, *theta],
                    })
                }
                (Some(step), [_, _, _]) => {
                    eprintln!("error: --kidnap {step}: expected a step in 1..={steps}");
                    return ExitCode::FAILURE;
                }
                (Some(_), other) => {
                    eprintln!(
                        "error: --kidnap-offset: expected X,Y,THETA (three numbers), found {} values",
                        other.len()
                    );
                    return ExitCode::FAILURE;
                }
            };
            let config = SimConfig {
                kidnap,
                landmarks: *landmarks,
                steps: *steps,
                seed: *seed,
                layout: *layout,
                trajectory: *trajectory,
                clutter: *clutter,
                detection_probability: *detection,
                size: *size,
                ..SimConfig::default()
            };
            run_simulate(&config, *log_rate, output)
        }
        Command::Fuse(args) => inertial::run_fuse(args),
        Command::Filter(args) => filter::run(args),
        Command::Localize(args) => localize::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Calibrate(args) => calibrate::run(args),
        Command::Certify(args) => certify::run(args),
        Command::Graph(args) => log_tools::run_graph(args),
        Command::Import(command) => log_tools::run_import(command),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}
