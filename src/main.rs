//! The `tether` command line: optimise, inspect, convert and generate pose graphs.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};
use serde::Serialize;

use tether::factors::ResidualConvention;
use tether::init::{Initialisation, chordal_initialisation, odometry_initialisation};
use tether::io::{self, Format, InformationPolicy, LoadOptions, Objectives};
use tether::sim::{PoseGraphWorld, generate_pose_graph};
use tether::solve::{Algorithm, Options, StopReason, Summary, optimize_with};

/// `println!` that ignores a closed stdout (e.g. `tether ... | head`) instead of panicking.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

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
    Optimize {
        input: PathBuf,
        /// Output graph (same format as the input unless the extension says otherwise).
        #[arg(short, long)]
        output: Option<PathBuf>,
        #[arg(long, value_enum, default_value_t = Algorithm::LevenbergMarquardt)]
        solver: Algorithm,
        #[arg(long, default_value_t = 100)]
        max_iterations: usize,
        #[arg(long, value_enum, default_value_t = Initialisation::None)]
        init: Initialisation,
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
    },
    /// Counts per tag, connected components and fixed vertices.
    Info {
        input: PathBuf,
        #[arg(long, value_enum, default_value_t = InformationPolicy::Reject)]
        information: InformationPolicy,
    },
    /// Convert between g2o (.g2o) and TORO (.graph), chosen by the output extension.
    Convert {
        input: PathBuf,
        output: PathBuf,
        #[arg(long, value_enum, default_value_t = InformationPolicy::Reject)]
        information: InformationPolicy,
    },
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
}

fn format_for(path: &Path, fallback: Format) -> Format {
    match path.extension().and_then(|e| e.to_str()) {
        Some("graph") => Format::Toro,
        Some("g2o") => Format::G2o,
        _ => fallback,
    }
}

fn load(
    input: &Path,
    information: InformationPolicy,
) -> Result<(io::Dataset, io::LoadReport), String> {
    let (dataset, report) = io::load(
        input,
        &LoadOptions {
            information_policy: information,
        },
    )
    .map_err(|e| e.to_string())?;
    for w in &report.warnings {
        eprintln!("warning: {}: {w}", input.display());
    }
    Ok((dataset, report))
}

#[allow(clippy::too_many_arguments)]
fn run_optimize(
    input: &Path,
    output: Option<&Path>,
    solver: Algorithm,
    max_iterations: usize,
    init: Initialisation,
    residual: ResidualConvention,
    information: InformationPolicy,
    report_path: Option<&Path>,
    time_limit: Option<f64>,
    verbose: bool,
) -> Result<(), String> {
    let start = Instant::now();
    let (dataset, load_report) = load(input, information)?;
    let mut problem =
        io::build_problem(&dataset, residual).map_err(|e| format!("{}: {e}", input.display()))?;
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
    match init {
        Initialisation::None => {}
        Initialisation::Odometry => {
            problem.values =
                odometry_initialisation(&problem.relative_poses, &problem.values, &problem.fixed)
        }
        Initialisation::Chordal => {
            problem.values =
                chordal_initialisation(&problem.relative_poses, &problem.values, &problem.fixed)
                    .map_err(|e| format!("{}: {e}", input.display()))?
        }
    }
    let init_s = t_init.elapsed().as_secs_f64();
    if init != Initialisation::None {
        say!("initialisation: {init:?} in {init_s:.3} s");
    }
    let options = Options {
        algorithm: solver,
        max_iterations,
        time_limit_s: time_limit,
        ..Options::default()
    };
    let edges = problem.graph.len();
    let mut log = |r: &tether::solve::IterationRecord| {
        let lambda = r
            .lambda
            .map(|l| format!(" lambda= {l:.6e}"))
            .unwrap_or_default();
        let rejected = if r.accepted { "" } else { " (step rejected)" };
        say!(
            "iteration= {} chi2= {:.6} time= {:.6} cumTime= {:.6} edges= {edges} schur= 0{lambda}{rejected}",
            r.iteration,
            r.chi2,
            r.time.total(),
            r.cumulative_time_s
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
    };
    let summary = optimize_with(
        &problem.graph,
        &mut problem.values,
        &problem.fixed,
        &options,
        &mut log,
    )
    .map_err(|e| format!("{}: {e}", input.display()))?;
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
        };
        let json = serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?;
        io::write_atomically(path, |w| w.write_all(json.as_bytes()))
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

fn run_info(input: &Path, information: InformationPolicy) -> Result<(), String> {
    let (dataset, report) = load(input, information)?;
    let problem =
        io::build_problem(&dataset, ResidualConvention::G2o).map_err(|e| e.to_string())?;
    let (fixed, gauge, components) =
        tether::solve::choose_gauge(&problem.graph, &problem.values, &problem.fixed);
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
    let _ = fixed;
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

fn run_convert(input: &Path, output: &Path, information: InformationPolicy) -> Result<(), String> {
    let (dataset, _) = load(input, information)?;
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Optimize {
            input,
            output,
            solver,
            max_iterations,
            init,
            residual,
            information,
            report,
            time_limit,
            verbose,
        } => run_optimize(
            input,
            output.as_deref(),
            *solver,
            *max_iterations,
            *init,
            *residual,
            *information,
            report.as_deref(),
            *time_limit,
            *verbose,
        ),
        Command::Info { input, information } => run_info(input, *information),
        Command::Convert {
            input,
            output,
            information,
        } => run_convert(input, output, *information),
        Command::Generate {
            world,
            poses,
            seed,
            output,
        } => run_generate(*world, *poses, *seed, output),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}
