//! The `tether` command line: optimise, inspect, convert and generate pose graphs.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};
use serde::Serialize;

use tether::eval::{
    Accuracy, accuracy, align_se2, average_chi_square_band, median_and_max, pose_nees_series,
};
use tether::factors::ResidualConvention;
use tether::filter::{
    AssociationOptions, AssociationStats, Correspondence, FilterStep, FilterTrace, Motion,
    SeifOptions, run_ekf_steps, run_seif_steps, simulated_steps,
};
use tether::geometry::SE2;
use tether::init::{Initialisation, chordal_initialisation, odometry_initialisation};
use tether::io::{self, Format, InformationPolicy, LoadOptions, Objectives};
use tether::linear::Elimination;
use tether::models::{OdometryNoise, RangeBearingNoise};
use tether::sim::{
    LandmarkLayout, PoseGraphWorld, SimConfig, SimRun, TrajectoryShape, generate_pose_graph,
    simulate,
};
use tether::solve::{Algorithm, NonFinitePolicy, Options, StopReason, Summary, optimize_with};

/// `println!` that ignores a closed stdout (e.g. `tether ... | head`) instead of panicking.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

mod compare;
mod linearize;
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
    Optimize(OptimizeArgs),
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
    /// Simulate a landmark-SLAM run (seeded) and write it as JSON (.json) or as a g2o graph (.g2o).
    Simulate {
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
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Run an online SLAM filter over a simulated run (.json) or a SLAM-course log (sensor_data.dat).
    Filter {
        #[arg(value_enum)]
        method: FilterMethod,
        input: PathBuf,
        /// Landmark ground truth for a course log (world.dat).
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
    },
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

#[derive(clap::Args)]
struct OptimizeArgs {
    input: PathBuf,
    /// Output graph (same format as the input unless the extension says otherwise).
    #[arg(short, long)]
    output: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = Algorithm::LevenbergMarquardt)]
    solver: Algorithm,
    #[arg(long, default_value_t = 100)]
    max_iterations: usize,
    /// LM's starting damping, relative to diag(H): tiny (Gauss-Newton steps) suits a good
    /// guess; larger (g2o starts near 1e-5) takes shorter first steps from a poor one.
    #[arg(long, default_value_t = Options::default().initial_lambda)]
    initial_lambda: f64,
    /// The dogleg's first trust radius (tangent units).
    #[arg(long, default_value_t = Options::default().initial_trust_radius)]
    initial_trust_radius: f64,
    #[arg(long, value_enum, default_value_t = Initialisation::None)]
    init: Initialisation,
    /// `--init incremental`: poses added between re-optimisations.
    #[arg(long, default_value_t = 200)]
    init_every: usize,
    #[arg(long, value_enum, default_value_t = ResidualConvention::G2o)]
    residual: ResidualConvention,
    /// What to do with information matrices that are not positive definite.
    #[arg(long, value_enum, default_value_t = InformationPolicy::Reject)]
    information: InformationPolicy,
    /// Write a JSON report (counts, costs, iterations, timings).
    #[arg(long)]
    report: Option<PathBuf>,
    /// Wall-clock limit for the iterations, in seconds.
    #[arg(long)]
    time_limit: Option<f64>,
    /// Print the time split of every iteration.
    #[arg(short, long)]
    verbose: bool,
    /// The input's format when its content cannot tell (EDGE2 lines alone: TORO or iSAM).
    #[arg(long, value_enum)]
    format: Option<Format>,
    /// Write the marginal covariance of every free pose (JSON), from the selected inverse.
    #[arg(long)]
    covariances: Option<PathBuf>,
    /// Robust kernel: huber, cauchy, tukey, geman-mcclure or dcs, with an optional width
    /// (`huber:1.345`; widths apply to the Mahalanobis distance), for every edge or, as
    /// `TYPE=KERNEL`, for one factor type (`BetweenSE2=dcs`), or as `loop-closures=KERNEL`
    /// for every relative-pose edge between non-consecutive pose ids; repeatable, later ones
    /// win, and a loop-closure kernel wins over the others.
    #[arg(long)]
    robust: Vec<robust::RobustSpec>,
    /// Eliminate landmarks by Schur complement before factoring: auto decides from the
    /// symbolic analysis (the summary says which solver ran).
    #[arg(long, value_enum, default_value_t = Elimination::Auto)]
    schur: Elimination,
    /// An edge whose residual or Jacobian is not finite: stop with an error naming it, or drop
    /// it with a warning and go on.
    #[arg(long, value_enum, default_value_t = NonFinitePolicy::Error)]
    non_finite: NonFinitePolicy,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum FilterMethod {
    /// EKF-SLAM (Probabilistic Robotics ch. 10).
    Ekf,
    /// SEIF, the sparse extended information filter (ch. 12), with a bounded active set.
    Seif,
}

impl FilterMethod {
    fn label(self) -> &'static str {
        match self {
            FilterMethod::Ekf => "EKF-SLAM",
            FilterMethod::Seif => "SEIF",
        }
    }
}

#[derive(Serialize)]
struct TimeReport {
    load: f64,
    init: f64,
    symbolic: f64,
    linearize: f64,
    assemble: f64,
    factor: f64,
    solve: f64,
    retract: f64,
    total: f64,
}

#[derive(Serialize)]
struct Report<'a> {
    input: String,
    format: Format,
    residual: ResidualConvention,
    init: Initialisation,
    vertices: usize,
    edges: usize,
    initial_chi2: f64,
    final_chi2: f64,
    /// GTSAM's "error": half the chi2.
    final_half_chi2: f64,
    iterations: usize,
    converged: bool,
    stop_reason: StopReason,
    sesync_f: f64,
    objectives: Objectives,
    time_s: TimeReport,
    load_warnings: &'a [String],
    summary: &'a Summary,
    /// The process's peak resident memory (Linux `VmHWM`), when the system reports it.
    max_rss_bytes: Option<u64>,
}

/// The process's peak resident set size so far (Linux `/proc/self/status` `VmHWM`); `None`
/// where the system does not report it.
fn max_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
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

fn run_optimize(args: &OptimizeArgs) -> Result<(), String> {
    let OptimizeArgs {
        input,
        output,
        solver,
        max_iterations,
        init,
        residual,
        information,
        report: report_path,
        time_limit,
        verbose,
        robust,
        format,
        covariances,
        schur,
        non_finite,
        initial_lambda,
        initial_trust_radius,
        init_every,
    } = args;
    let (input, output, report_path) = (input.as_path(), output.as_deref(), report_path.as_deref());
    let (solver, max_iterations, init, residual, information, time_limit, verbose) = (
        *solver,
        *max_iterations,
        *init,
        *residual,
        *information,
        *time_limit,
        *verbose,
    );
    let start = Instant::now();
    let (dataset, load_report) = load(input, information, *format)?;
    let mut problem =
        io::build_problem(&dataset, residual).map_err(|e| format!("{}: {e}", input.display()))?;
    robust::apply(&mut problem, robust).map_err(|e| format!("{}: {e}", input.display()))?;
    let load_s = start.elapsed().as_secs_f64();
    say!(
        "{}: {:?}, {} vertices, {} edges{} (read in {:.3} s)",
        input.display(),
        dataset.format,
        problem.values.len(),
        dataset.edges.len(),
        if load_report.vertices_from_odometry {
            ", no vertex lines: initial values from odometry"
        } else {
            ""
        },
        load_s
    );
    let t_init = Instant::now();
    // The initialisers give poses; the landmarks are then placed from them (below).
    let poses = match init {
        Initialisation::None => None,
        Initialisation::Odometry => Some(odometry_initialisation(
            &problem.relative_poses,
            &problem.values,
            &problem.fixed,
        )),
        Initialisation::Chordal => Some(
            chordal_initialisation(&problem.relative_poses, &problem.values, &problem.fixed)
                .map_err(|e| format!("{}: {e}", input.display()))?,
        ),
        Initialisation::Incremental => {
            let stage_options = Options {
                algorithm: solver,
                ..Options::default()
            };
            let (values, report) =
                io::incremental_initialisation(&dataset, residual, &stage_options, *init_every)
                    .map_err(|e| format!("{}: {e}", input.display()))?;
            say!(
                "incremental initialisation: {} stages of {} poses, {} iterations",
                report.stages,
                init_every,
                report.iterations
            );
            Some(values)
        }
    };
    for (key, value) in poses.iter().flat_map(|p| p.iter()) {
        problem.values.insert(key, *value);
    }
    // The landmarks follow the poses an initialiser moved.
    if matches!(init, Initialisation::Odometry | Initialisation::Chordal) {
        io::place_landmarks_at_first_sightings(&dataset, &mut problem.values);
    }
    let init_s = t_init.elapsed().as_secs_f64();
    if init != Initialisation::None {
        say!("initialisation: {init:?} in {init_s:.3} s");
    }
    let options = Options {
        algorithm: solver,
        max_iterations,
        time_limit_s: time_limit,
        elimination: *schur,
        initial_lambda: *initial_lambda,
        initial_trust_radius: *initial_trust_radius,
        non_finite: *non_finite,
        ..Options::default()
    };
    let edges = problem.graph.len();
    let mut log = |r: &tether::solve::IterationRecord| {
        let lambda = r
            .lambda
            .map(|l| format!(" lambda= {l:.6e}"))
            .or(r.trust_radius.map(|d| format!(" delta= {d:.6e}")))
            .unwrap_or_default();
        let rejected = if r.accepted { "" } else { " (step rejected)" };
        say!(
            "iteration= {} chi2= {:.6} time= {:.6} cumTime= {:.6} edges= {edges} schur= {}{lambda}{rejected}",
            r.iteration,
            r.chi2,
            r.time.total(),
            r.cumulative_time_s,
            u8::from(r.schur)
        );
        if verbose {
            let t = &r.time;
            say!(
                "    linearize {:.6} assemble {:.6} factor {:.6} solve {:.6} retract {:.6} |step| {:.3e}",
                t.linearize,
                t.assemble,
                t.factor,
                t.solve,
                t.retract,
                r.step_norm
            );
        }
        std::ops::ControlFlow::Continue(())
    };
    let summary = optimize_with(
        &problem.graph,
        &mut problem.values,
        &problem.fixed,
        &options,
        &mut log,
    )
    .map_err(|e| format!("{}: {e}", input.display()))?;
    for d in &summary.dropped {
        let keys: Vec<String> = d.keys.iter().map(|k| k.to_string()).collect();
        eprintln!(
            "warning: {}: dropped the {} edge between vertices {} at iteration {}: its residual or Jacobian is not finite",
            input.display(),
            d.kind,
            keys.join(", "),
            d.iteration
        );
    }
    for p in &summary.pinned {
        eprintln!(
            "warning: {}: the priors of the component of vertex {} leave {} of its {} rigid-motion directions free; held tangent coordinate(s) {:?} of vertex {} (is a prior missing?)",
            input.display(),
            p.key,
            p.directions.len(),
            p.motion_dim,
            p.directions,
            p.key
        );
    }
    if !summary.gauge_fixed.is_empty() {
        let keys: Vec<String> = summary.gauge_fixed.iter().map(|k| k.to_string()).collect();
        say!(
            "gauge: held vertex {} fixed (the first pose of each of {} component(s) without FIX)",
            keys.join(", "),
            summary.components
        );
        if summary.components > 1 {
            eprintln!(
                "warning: {}: the graph has {} disconnected components; each is held fixed at one vertex",
                input.display(),
                summary.components
            );
        }
    }
    let objectives = io::objectives(&dataset, &problem.values)
        .map_err(|e| format!("{}: {e}", input.display()))?;
    say!("{}", summary.to_string().trim_end());
    if let Some(bytes) = max_rss_bytes() {
        say!(
            "peak memory        {:.1} MiB resident",
            bytes as f64 / (1024.0 * 1024.0)
        );
    }
    say!(
        "objectives         chi2 (g2o) {:.10e}, chi2 (lie) {:.10e} [GTSAM error {:.10e}], SE-Sync F {:.10e}",
        objectives.chi2_g2o,
        objectives.chi2_lie,
        objectives.chi2_lie / 2.0,
        objectives.sesync_f
    );
    if let Some(out) = output {
        io::save(
            out,
            &dataset,
            Some(&problem.values),
            format_for(out, dataset.format),
        )
        .map_err(|e| format!("{}: cannot write: {e}", out.display()))?;
        say!("wrote {}", out.display());
    }
    if let Some(path) = covariances {
        let t0 = Instant::now();
        let keys: Vec<tether::graph::Key> = problem
            .values
            .keys()
            .iter()
            .copied()
            .filter(|k| !summary.fixed.contains(k))
            .collect();
        let blocks = tether::solve::marginal_covariances(
            &problem.graph,
            &problem.values,
            &summary.fixed,
            &keys,
        )
        .map_err(|e| format!("{}: {e}", input.display()))?;
        #[derive(Serialize)]
        struct Marginal {
            key: u64,
            covariance: Vec<Vec<f64>>,
        }
        let out: Vec<Marginal> = keys
            .iter()
            .zip(&blocks)
            .map(|(k, m)| Marginal {
                key: k.0,
                covariance: m.row_iter().map(|r| r.iter().copied().collect()).collect(),
            })
            .collect();
        let json = serde_json::to_string(&out).map_err(|e| e.to_string())?;
        io::write_atomically(path, |w| w.write_all(json.as_bytes()))
            .map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
        say!(
            "wrote {} marginal covariances to {} in {:.3} s (selected inverse)",
            out.len(),
            path.display(),
            t0.elapsed().as_secs_f64()
        );
    }
    if let Some(path) = report_path {
        let t = &summary.time;
        let report = Report {
            input: input.display().to_string(),
            format: dataset.format,
            residual,
            init,
            vertices: problem.values.len(),
            edges,
            initial_chi2: summary.initial_chi2,
            final_chi2: summary.final_chi2,
            final_half_chi2: summary.final_chi2 / 2.0,
            iterations: summary.iterations,
            converged: summary.converged,
            stop_reason: summary.stop_reason,
            sesync_f: objectives.sesync_f,
            objectives,
            time_s: TimeReport {
                load: load_s,
                init: init_s,
                symbolic: summary.symbolic_s,
                linearize: t.linearize,
                assemble: t.assemble,
                factor: t.factor,
                solve: t.solve,
                retract: t.retract,
                total: start.elapsed().as_secs_f64(),
            },
            load_warnings: &load_report.warnings,
            summary: &summary,
            max_rss_bytes: max_rss_bytes(),
        };
        io::write_json(path, &report)
            .map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
    }
    if !summary.converged {
        eprintln!(
            "warning: {}: stopped without converging ({:?})",
            input.display(),
            summary.stop_reason
        );
    }
    Ok(())
}

fn run_corrupt(input: &Path, output: &Path, fraction: f64, seed: u64) -> Result<(), String> {
    if !(fraction.is_finite() && fraction >= 0.0) {
        return Err("--outliers must be a non-negative fraction".into());
    }
    let (mut dataset, _) = load(input, InformationPolicy::Reject, None)?;
    let added = io::add_false_loop_closures(&mut dataset, fraction, seed);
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
        io::build_problem(&dataset, ResidualConvention::G2o).map_err(|e| e.to_string())?;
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
    let o = io::objectives(&dataset, &problem.values).map_err(|e| e.to_string())?;
    say!(
        "chi2        g2o {:.10e}  lie {:.10e}  SE-Sync F {:.10e}",
        o.chi2_g2o,
        o.chi2_lie,
        o.sesync_f
    );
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
            io::build_problem(&dataset, ResidualConvention::G2o)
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

fn run_simulate(config: &SimConfig, output: &Path) -> Result<(), String> {
    if !(0.0..=1.0).contains(&config.clutter)
        || !(0.0..=1.0).contains(&config.detection_probability)
    {
        return Err("--clutter and --detection must lie in [0, 1]".into());
    }
    let run = simulate(config);
    let write = if output.extension().and_then(|e| e.to_str()) == Some("g2o") {
        io::save(output, &io::run_to_dataset(&run), None, Format::G2o)
    } else {
        io::save_run(output, &run)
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

#[derive(Serialize)]
struct FilterReport {
    input: String,
    method: &'static str,
    correspondences: &'static str,
    steps: usize,
    accuracy: Option<Accuracy>,
    /// Time-averaged robot-pose NEES and its 95 % band (simulated runs).
    average_nees: Option<f64>,
    nees_band: Option<(f64, f64)>,
    /// Landmark RMSE against world.dat after aligning the map (course logs).
    world_landmark_rmse: Option<f64>,
    associations: AssociationStats,
    precision: f64,
    recall: f64,
    median_step_s: f64,
    max_step_s: f64,
    total_s: f64,
}

fn run_filter(
    method: FilterMethod,
    active: usize,
    input: &Path,
    world: Option<&Path>,
    unknown: bool,
    report_path: Option<&Path>,
    plot_path: Option<&Path>,
) -> Result<(), String> {
    let is_json = input.extension().and_then(|e| e.to_str()) == Some("json");
    let (run, steps, noise): (Option<SimRun>, Vec<FilterStep>, RangeBearingNoise) = if is_json {
        let run = io::load_run(input).map_err(|e| e.to_string())?;
        let steps = simulated_steps(&run);
        let noise = run.config.measurement_noise;
        (Some(run), steps, noise)
    } else {
        let (log, warnings) = io::load_course_log(input).map_err(|e| e.to_string())?;
        for w in warnings {
            eprintln!("warning: {w}");
        }
        let steps = log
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
            })
            .collect();
        (None, steps, COURSE_MEASUREMENT_NOISE)
    };
    let correspondence = if unknown {
        // A course log does not state its sensor: take its longest sighting and all-round view.
        let longest = steps
            .iter()
            .flat_map(|s| &s.sightings)
            .map(|(_, z)| z.range)
            .fold(0.0, f64::max);
        let (max_range, field_of_view) =
            run.as_ref().map_or((longest, std::f64::consts::TAU), |r| {
                (r.config.max_range, r.config.field_of_view)
            });
        Correspondence::MaximumLikelihood(AssociationOptions {
            max_range,
            field_of_view,
            ..AssociationOptions::default()
        })
    } else {
        Correspondence::Known
    };
    let start = Instant::now();
    let initial = run.as_ref().map_or_else(SE2::identity, |r| r.true_poses[0]);
    let trace: FilterTrace = match method {
        FilterMethod::Ekf => run_ekf_steps(&initial, noise, correspondence, &steps),
        FilterMethod::Seif => {
            let options = SeifOptions {
                correspondence,
                active_landmarks: Some(active),
                ..SeifOptions::default()
            };
            run_seif_steps(&initial, noise, options, &steps)
        }
    };
    let name = method.label();
    let total_s = start.elapsed().as_secs_f64();
    let mapped: Vec<(usize, nalgebra::Vector2<f64>)> = trace
        .landmarks
        .iter()
        .filter_map(|(t, m, _)| t.map(|t| (t, *m)))
        .collect();
    let (median, max) = median_and_max(&trace.step_times);
    let label = if unknown {
        "unknown (maximum likelihood)"
    } else {
        "known"
    };
    say!(
        "{name}, {label} correspondences, {} steps: {} landmarks mapped",
        steps.len(),
        trace.landmarks.len()
    );
    let (mut acc, mut nees, mut band, mut world_rmse) = (None, None, None, None);
    if let Some(run) = &run {
        let a = accuracy(&trace.poses, &run.true_poses, &mapped, &run.landmarks);
        let values = pose_nees_series(&trace.poses, &trace.pose_covariances, &run.true_poses);
        let avg = values.iter().sum::<f64>() / values.len().max(1) as f64;
        let b = average_chi_square_band(3.0, values.len().max(1));
        say!(
            "pose     ATE {:.4} m, RPE {:.4} m / {:.5} rad, final position error {:.4} m",
            a.ate,
            a.rpe_translation,
            a.rpe_rotation,
            a.final_position_error
        );
        say!(
            "map      landmark RMSE {:.4} m over {} estimates of {} of the {} true landmarks",
            a.landmark_rmse,
            a.landmarks_mapped,
            a.distinct_landmarks_mapped,
            run.landmarks.len()
        );
        say!(
            "NEES     robot pose, time average {avg:.3} (95 % band for {} independent steps [{:.3}, {:.3}])",
            values.len(),
            b.0,
            b.1
        );
        let nis = trace.nis.iter().sum::<f64>() / trace.nis.len().max(1) as f64;
        let nb = average_chi_square_band(2.0, trace.nis.len().max(1));
        say!(
            "NIS      average over {} corrections {nis:.3} (95 % band [{:.3}, {:.3}])",
            trace.nis.len(),
            nb.0,
            nb.1
        );
        (acc, nees, band) = (Some(a), Some(avg), Some(b));
    }
    if let Some(world) = world {
        let truth = io::load_world(world).map_err(|e| e.to_string())?;
        let pairs: Vec<(nalgebra::Vector2<f64>, nalgebra::Vector2<f64>)> = mapped
            .iter()
            .filter_map(|(id, m)| {
                truth
                    .iter()
                    .find(|(t, _)| t == id)
                    .map(|(_, p)| (*m, nalgebra::Vector2::new(p[0], p[1])))
            })
            .collect();
        let (est, gt): (Vec<_>, Vec<_>) = pairs.iter().copied().unzip();
        let t = align_se2(&est, &gt);
        let rmse = (pairs
            .iter()
            .map(|(m, p)| (t.act(m) - p).norm_squared())
            .sum::<f64>()
            / pairs.len().max(1) as f64)
            .sqrt();
        say!(
            "map      landmark RMSE against {} after alignment: {rmse:.4} m over {} of {} landmarks",
            world.display(),
            pairs.len(),
            truth.len()
        );
        world_rmse = Some(rmse);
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
    if let Some(path) = plot_path {
        let mut plot = io::SvgPlot {
            title: format!("{name} ({label} correspondences): {}", input.display()),
            ..Default::default()
        };
        if let Some(run) = &run {
            plot.paths.push((
                "true path".into(),
                "#999999".into(),
                run.true_poses.iter().map(|p| [p.t.x, p.t.y]).collect(),
            ));
            plot.points.push((
                "true landmarks".into(),
                "#000000".into(),
                run.landmarks.clone(),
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
    }
    if let Some(path) = report_path {
        let report = FilterReport {
            input: input.display().to_string(),
            method: match method {
                FilterMethod::Ekf => "ekf",
                FilterMethod::Seif => "seif",
            },
            correspondences: if unknown { "unknown" } else { "known" },
            steps: steps.len(),
            accuracy: acc,
            average_nees: nees,
            nees_band: band,
            world_landmark_rmse: world_rmse,
            associations: s,
            precision: s.precision(),
            recall: s.recall(),
            median_step_s: median,
            max_step_s: max,
            total_s,
        };
        io::write_json(path, &report)
            .map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Optimize(args) => run_optimize(args),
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
            landmarks,
            steps,
            seed,
            layout,
            trajectory,
            clutter,
            detection,
            size,
            output,
        } => {
            let config = SimConfig {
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
            run_simulate(&config, output)
        }
        Command::Filter {
            method,
            input,
            world,
            unknown_correspondences,
            report,
            plot,
            active,
        } => run_filter(
            *method,
            *active,
            input,
            world.as_deref(),
            *unknown_correspondences,
            report.as_deref(),
            plot.as_deref(),
        ),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}
