//! The `tether` command line: optimise, inspect, convert and generate pose graphs.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};
use serde::Serialize;

use tether::factors::ResidualConvention;
use tether::init::{Initialisation, chordal_initialisation_with_points, odometry_initialisation};
use tether::io::{self, Format, InformationPolicy, LoadOptions, Objectives};
use tether::linear::{Elimination, Ordering};
use tether::sim::{
    LandmarkLayout, PoseGraphWorld, SimConfig, TrajectoryShape, generate_pose_graph, simulate,
};
use tether::solve::{Algorithm, NonFinitePolicy, Options, StopReason, Summary, optimize_with};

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
mod linearize;
mod localize;
mod log_tools;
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
        #[arg(short, long)]
        output: PathBuf,
    },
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
    #[arg(long, value_enum, default_value_t = Initialisation::Auto)]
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
    /// Write the optimised poses in the TUM format, stamped from `INPUT.times` (written by
    /// `tether graph`) or `--times`, else by vertex id.
    #[arg(long)]
    export_trajectory: Option<PathBuf>,
    /// Write the optimised landmarks (points) as a map JSON with their vertex ids.
    #[arg(long)]
    export_map: Option<PathBuf>,
    /// The poses' times (`id t` lines) for `--export-trajectory`.
    #[arg(long)]
    times: Option<PathBuf>,
    /// Draw the optimised poses and landmarks (SVG, in the x-y plane).
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Test the result for global optimality of SE-Sync's F (SE-Sync's dual certificate;
    /// meaningful with `--residual chordal`, which optimises F).
    #[arg(long)]
    certify: bool,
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
    /// The sparse Cholesky's fill-reducing ordering: auto takes AMD below 20000 variables and
    /// otherwise the cheaper factor of AMD and METIS's nested dissection (the summary says
    /// which, with both factors' sizes).
    #[arg(long, value_enum, default_value_t = Ordering::Auto)]
    ordering: Ordering,
    /// Threads of the numeric factorisation (faer's parallel supernodal Cholesky; default 1:
    /// on this project's 2-core machine 2 threads factor 1.4–1.7× slower, on 1e5 and 3e5 poses).
    #[arg(long)]
    threads: Option<usize>,
    /// Refuse, before allocating it, a Cholesky factor larger than this many GiB (default: the
    /// machine's available memory).
    #[arg(long)]
    memory_limit: Option<f64>,
    /// An edge whose residual or Jacobian is not finite: stop with an error naming it, or drop
    /// it with a warning and go on.
    #[arg(long, value_enum, default_value_t = NonFinitePolicy::Error)]
    non_finite: NonFinitePolicy,
    /// Graduated non-convexity over the loop closures (truncated least squares or
    /// Geman-McClure; pose graphs), each weighted solve from the weighted chordal start; the
    /// final weights stay as kernels for the solve that follows, and the report lists the
    /// closures rejected (weight below ½).
    #[arg(long, value_enum)]
    gnc: Option<GncChoice>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum GncChoice {
    Tls,
    GemanMcclure,
}

/// A loop closure GNC rejected, as the file names it.
#[derive(Serialize)]
struct RejectedEdge {
    from: u64,
    to: u64,
    line: usize,
    weight: f64,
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
    /// Residual dimensions minus free variable dimensions.
    degrees_of_freedom: usize,
    /// Variables whose own information block is singular (directions no factor constrains).
    free_directions: Vec<tether::solve::FreeDirection>,
    /// `--certify`: the verdict at the top level, the details in `certificate`.
    certified: Option<bool>,
    lambda_min: Option<f64>,
    suboptimality_bound: Option<f64>,
    certificate: Option<&'a tether::certify::Certificate>,
    /// The staircase's levels when `--certify` refuted the estimate and escaped from it.
    #[serde(skip_serializing_if = "Option::is_none")]
    staircase: Option<&'a tether::certify::Staircase>,
    /// `--gnc`: the loop closures it rejected.
    #[serde(skip_serializing_if = "Option::is_none")]
    gnc_rejected: Option<Vec<RejectedEdge>>,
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
        export_trajectory,
        export_map,
        times,
        plot,
        certify,
        schur,
        ordering,
        threads,
        memory_limit,
        non_finite,
        initial_lambda,
        initial_trust_radius,
        init_every,
        gnc,
    } = args;
    let (input, output, report_path) = (input.as_path(), output.as_deref(), report_path.as_deref());
    if let Some(gib) = memory_limit.filter(|g| !(g.is_finite() && *g > 0.0)) {
        return Err(format!(
            "--memory-limit: expected a positive size in GiB, found {gib}"
        ));
    }
    // Checked before any work: the solver's own check comes after loading and initialising.
    if let Some(t) = threads.filter(|&t| t == 0 || t > tether::solve::available_cores()) {
        return Err(tether::solve::OptionsError::Threads {
            threads: t,
            cores: tether::solve::available_cores(),
        }
        .to_string());
    }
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
    let mut auto_values = None;
    let init = if init == Initialisation::Auto {
        let choice = tether::pipeline::auto_initialisation(&dataset, &load_report, &problem);
        say!("init auto: {:?}: {}", choice.chosen, choice.reason);
        auto_values = choice.values;
        choice.chosen
    } else {
        init
    };
    // The initialisers give poses; the landmarks are then placed from them (below).
    let poses = match init {
        Initialisation::Chordal if auto_values.is_some() => auto_values.take(),
        // `Auto` was resolved above.
        Initialisation::None | Initialisation::Auto => None,
        Initialisation::Odometry => Some(odometry_initialisation(
            &problem.relative_poses,
            &problem.values,
            &problem.fixed,
        )),
        Initialisation::Chordal => Some(
            chordal_initialisation_with_points(
                &problem.relative_poses,
                &problem.point_sightings,
                &problem.values,
                &problem.fixed,
            )
            .map_err(|e| format!("{}: {e}", input.display()))?,
        ),
        Initialisation::Incremental => {
            let stage_options = Options {
                algorithm: solver,
                ..Options::default()
            };
            let (values, report) = tether::pipeline::incremental_initialisation(
                &dataset,
                residual,
                &stage_options,
                *init_every,
            )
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
    if let Some(solved) = &poses {
        problem.values = if matches!(init, Initialisation::Odometry | Initialisation::Chordal) {
            tether::pipeline::with_initialised_poses(&dataset, &problem.values, solved)
        } else {
            let mut values = problem.values.clone();
            for (key, value) in solved.iter() {
                values.insert(key, *value);
            }
            values
        };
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
        ordering: *ordering,
        threads: threads.unwrap_or(1),
        memory_limit_bytes: memory_limit.map(|gib| (gib * (1u64 << 30) as f64) as u64),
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
    let gnc_rejected = match gnc {
        None => None,
        Some(choice) => {
            let loss = match choice {
                GncChoice::Tls => tether::pipeline::GncLoss::TruncatedLeastSquares,
                GncChoice::GemanMcclure => tether::pipeline::GncLoss::GemanMcClure,
            };
            let t0 = Instant::now();
            let gnc_summary = tether::pipeline::graduated_non_convexity(
                &dataset,
                &mut problem,
                &tether::pipeline::GncOptions {
                    loss,
                    inner: options.clone(),
                    ..Default::default()
                },
            )
            .map_err(|e| format!("{}: {e}", input.display()))?;
            say!(
                "gnc: {:?}, {} iterations{}, rejected {} of {} loop closures (weight < ½) in {:.3} s",
                loss,
                gnc_summary.iterations,
                if gnc_summary.converged {
                    ""
                } else {
                    " (weights not yet binary)"
                },
                gnc_summary.rejected_count,
                problem.loop_closures.len(),
                t0.elapsed().as_secs_f64()
            );
            let edge_of: std::collections::HashMap<tether::graph::FactorId, &io::Edge> = problem
                .edge_factors
                .iter()
                .copied()
                .zip(&dataset.edges)
                .collect();
            Some(
                gnc_summary
                    .weights
                    .iter()
                    .filter(|(_, w)| *w < 0.5)
                    .map(|(id, w)| {
                        let e = edge_of[id];
                        RejectedEdge {
                            from: e.from,
                            to: e.to,
                            line: e.line,
                            weight: *w,
                        }
                    })
                    .collect::<Vec<_>>(),
            )
        }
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
    let (certificate, staircase) = if *certify {
        if residual != ResidualConvention::Chordal {
            eprintln!(
                "warning: {}: the certificate tests SE-Sync's F, which --residual {residual:?} does not optimise; expect `NOT certified` unless the optima coincide (use --residual chordal, which also escapes a refuted estimate by the staircase)",
                input.display()
            );
        }
        say!("{}", summary.to_string().trim_end());
        let (c, s) = certify::certify_or_escape(
            &problem.relative_poses,
            &problem.point_sightings,
            &mut problem.values,
            &tether::certify::CertifyOptions::default(),
            residual == ResidualConvention::Chordal,
        )
        .map_err(|e| format!("{}: {e}", input.display()))?;
        (Some(c), s)
    } else {
        say!("{}", summary.to_string().trim_end());
        (None, None)
    };
    // The staircase replaces the estimate: the chi2 reported is the final estimate's.
    let final_chi2 = if staircase.is_some() {
        problem
            .graph
            .chi2(&problem.values)
            .map_err(|e| format!("{}: {e}", input.display()))?
    } else {
        summary.final_chi2
    };
    let objectives = io::objectives(&dataset, &problem.values)
        .map_err(|e| format!("{}: {e}", input.display()))?;
    let dof = tether::pipeline::degrees_of_freedom(&problem, &summary.fixed);
    let free = tether::solve::free_directions(&problem.graph, &problem.values, &summary.fixed)
        .map_err(|e| format!("{}: {e}", input.display()))?;
    for f in free.iter().take(10) {
        eprintln!(
            "warning: {}: {}; the solver's damping picked an arbitrary value along it",
            input.display(),
            f.describe()
        );
    }
    if free.len() > 10 {
        eprintln!(
            "warning: {}: {} more variables with free directions (tether info lists them all)",
            input.display(),
            free.len() - 10
        );
    }
    if let Some(warning) = local_minimum_warning(final_chi2, dof) {
        eprintln!("warning: {}: {warning}", input.display());
    }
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
    let times = times.clone().or_else(|| {
        Some(log_tools::times_path(input)).filter(|p| export_trajectory.is_some() && p.exists())
    });
    log_tools::export_graph_estimate(
        &problem.values,
        times.as_deref(),
        export_trajectory.as_deref(),
        export_map.as_deref(),
    )?;
    if let Some(path) = plot {
        log_tools::plot_graph_estimate(
            &problem.values,
            format!("tether optimize {}", input.display()),
            path,
        )?;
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
            final_chi2,
            degrees_of_freedom: dof,
            free_directions: free,
            certified: certificate.as_ref().map(|c| c.certified),
            lambda_min: certificate.as_ref().and_then(|c| c.lambda_min),
            suboptimality_bound: certificate.as_ref().and_then(|c| c.suboptimality_bound),
            certificate: certificate.as_ref(),
            staircase: staircase.as_ref(),
            gnc_rejected,
            final_half_chi2: final_chi2 / 2.0,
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

/// A final chi2 far above its degrees of freedom (more than 2× and beyond the χ² 99.9 %
/// quantile) says the optimiser stopped in a local minimum or the noise is set too small.
fn local_minimum_warning(chi2: f64, dof: usize) -> Option<String> {
    let bound = tether::eval::chi_square_quantile(0.999, dof as f64);
    (dof > 0 && chi2 > 2.0 * dof as f64 && chi2 > bound).then(|| {
        format!(
            "the final chi2 {chi2:.6e} is {:.1}× its {dof} degrees of freedom: likely a local minimum, or noise set too small. Try --init chordal (pose graphs), --init incremental (landmark graphs from odometry), a robust kernel (--robust cauchy) if some measurements are wrong, or larger noise (tether graph --motion-noise/--range-sigma/--bearing-sigma)",
            chi2 / dof as f64
        )
    })
}

fn run_corrupt(input: &Path, output: &Path, fraction: f64, seed: u64) -> Result<(), String> {
    if !(fraction.is_finite() && fraction >= 0.0) {
        return Err("--outliers must be a non-negative fraction".into());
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
        Some("g2o") => io::save(output, &io::run_to_dataset(&run), None, Format::G2o),
        Some("log") => io::write_log(output, &io::run_to_log(&run, log_rate)),
        _ => io::save_run(output, &run),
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
