//! `tether optimize`: load → initialise → (GNC) → solve → (certify) → write, each step its
//! own function; the library steps are `tether::pipeline`'s.

mod output;

use std::fmt::Display;
use std::path::{Path, PathBuf};
use std::time::Instant;

use tether::factors::ResidualConvention;
use tether::init::Initialisation;
use tether::io::{self, Format, InformationPolicy};
use tether::linear::{Elimination, Factorisation, Ordering};
use tether::pipeline;
use tether::pipeline::Objectives;
use tether::pipeline::{GncLoss, InitialiseOptions, Outcome, PipelineOptions, Stage};
use tether::solve::{Algorithm, IterationRecord, NonFinitePolicy, Options, Summary};

use crate::progress::Progress;
use crate::{certify, load, max_rss_bytes, robust};

use output::{Loaded, write_covariances, write_estimates, write_report};

#[derive(clap::Args)]
pub(crate) struct OptimizeArgs {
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
    /// The numeric factorisation of the full system: auto factors by variable blocks where the
    /// factor is sparse (pose graphs up to city10000) and supernodal on faer's symbolic
    /// structure where it is dense; blocks or faer force one (the summary's `linear solver`
    /// line says which ran).
    #[arg(long, value_enum, default_value_t = Factorisation::Auto)]
    factorisation: Factorisation,
    /// Threads of the factors' evaluation and of the supernodal factorisation, which splits its
    /// elimination tree between two threads (default: every core; the standard files' results
    /// are the same on one and two). Given, it also caps the one-off work that otherwise uses every core on
    /// large graphs (the orderings weighed side by side, the chordal start's overlapped
    /// factorisations): `--threads 1` runs on one thread throughout.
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
    /// Geman-McClure; pose graphs), each weighted solve the weighted chordal relaxation; at
    /// the end a closure is in (weight ≥ ½) or switched off, the solve that follows is on the
    /// inliers, and the report lists the closures rejected (weight below ½).
    #[arg(long, value_enum)]
    gnc: Option<GncChoice>,
    /// Solve this many times from the same start in this process and report the fastest: the
    /// time of a warm process (a back end that runs on), as the peers' harnesses time their
    /// repeats. Each solve analyses the problem anew (no ordering remembered from the one
    /// before); all end at the same estimate.
    #[arg(long, default_value_t = 1)]
    repeat: usize,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum GncChoice {
    Tls,
    GemanMcclure,
}

/// `error` prefixed with the input's name.
fn in_file<E: Display>(input: &Path) -> impl Fn(E) -> String + '_ {
    move |e| format!("{}: {e}", input.display())
}

/// Runs `tether optimize`.
pub(crate) fn run(args: &OptimizeArgs) -> Result<(), String> {
    check_arguments(args)?;
    let input = args.input.as_path();
    let start = Instant::now();
    let progress = Progress::start();
    progress.set(format!("reading {}", input.display()));
    let (dataset, load_report) = load(input, args.information, args.format)?;
    let mut problem = pipeline::build_problem(&dataset, args.residual).map_err(in_file(input))?;
    for warning in robust::apply(&mut problem, &args.robust).map_err(in_file(input))? {
        eprintln!("warning: {}: {warning}", input.display());
    }
    let load_s = start.elapsed().as_secs_f64();
    progress.suspend(|| say_loaded(input, &dataset, &load_report, &problem, load_s));
    progress.set(format!("initialising ({:?})", args.init));
    let edges = problem.graph.len();
    let closures = problem.loop_closures.len();
    let options = pipeline_options(args);
    let mut log_iteration = iteration_logger(edges, args.verbose, &progress);
    let outcome = tether::pipeline::optimize_observed(
        &dataset,
        &load_report,
        &mut problem,
        &options,
        &mut |stage| {
            match stage {
                Stage::Iteration(r) => return log_iteration(r),
                stage => say_stage(&stage, args, closures, &progress),
            }
            std::ops::ControlFlow::Continue(())
        },
    )
    .map_err(in_file(input))?;
    drop(log_iteration);
    drop(progress);
    warn_about_estimate(input, &outcome);
    say_objectives(&outcome.objectives);
    write_estimates(args, &dataset, &problem)?;
    if let Some(path) = &args.covariances {
        write_covariances(path, input, &problem, &outcome.summary.fixed)?;
    }
    if let Some(path) = &args.report {
        let loaded = Loaded {
            dataset: &dataset,
            warnings: &load_report.warnings,
            problem: &problem,
            edges,
            load_s,
        };
        write_report(path, args, &loaded, &outcome, start)?;
    }
    if !outcome.summary.converged {
        eprintln!(
            "warning: {}: stopped without converging ({:?})",
            input.display(),
            outcome.summary.stop_reason
        );
    }
    Ok(())
}

/// The line that says what was read.
fn say_loaded(
    input: &Path,
    dataset: &io::Dataset,
    report: &io::LoadReport,
    problem: &pipeline::Problem,
    load_s: f64,
) {
    say!(
        "{}: {:?}, {} vertices, {} edges{} (read in {:.3} s)",
        input.display(),
        dataset.format,
        problem.values.len(),
        dataset.edges.len(),
        if report.vertices_from_odometry {
            ", no vertex lines: initial values from odometry"
        } else {
            ""
        },
        load_s
    )
}

/// The peak memory and the estimate's objectives under every convention.
fn say_objectives(objectives: &Objectives) {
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
}

/// Prints what a step of the pipeline did (the iterations print through
/// [`iteration_logger`]), and names the next step on the progress line.
fn say_stage(stage: &Stage, args: &OptimizeArgs, closures: usize, progress: &Progress) {
    match stage {
        Stage::Initialised { done, seconds } => {
            progress.suspend(|| {
                if let Some(reason) = &done.auto_reason {
                    say!("init auto: {:?}: {reason}", done.chosen);
                }
                if let Some(stages) = &done.incremental {
                    say!(
                        "incremental initialisation: {} stages of {} poses, {} iterations",
                        stages.stages,
                        args.init_every,
                        stages.iterations
                    );
                }
                if done.chosen != Initialisation::None {
                    say!("initialisation: {:?} in {seconds:.3} s", done.chosen);
                }
            });
            progress.set(if args.gnc.is_some() {
                "graduated non-convexity"
            } else {
                "solving"
            });
        }
        Stage::Gnc { summary, .. } if summary.closures == 0 => progress.suspend(|| {
            say!(
                "gnc: the graph has no loop closures to weigh (relative-pose edges between non-consecutive ids): the plain solve"
            )
        }),
        Stage::Gnc { summary, seconds } => progress.suspend(|| {
            say!(
                "gnc: {:?}, {} iterations{}, rejected {} of {closures} loop closures (weight < ½) in {seconds:.3} s",
                gnc_loss(args.gnc).expect("GNC ran because --gnc was given"),
                summary.iterations,
                if summary.converged {
                    ""
                } else {
                    " (weights not yet binary)"
                },
                summary.rejected_count,
            )
        }),
        Stage::Solved(summary) => {
            progress.suspend(|| {
                if args.repeat > 1 {
                    say!(
                        "repeat             {} solves in this process, the fastest reported",
                        args.repeat
                    );
                }
                warn_about_summary(&args.input, summary);
                say!("{}", summary.to_string().trim_end());
            });
            if args.certify {
                if args.residual != ResidualConvention::Chordal {
                    progress.suspend(|| eprintln!(
                        "warning: {}: the certificate tests SE-Sync's F, which --residual {:?} does not optimise; expect `NOT certified` unless the optima coincide (use --residual chordal, which also escapes a refuted estimate by the staircase)",
                        args.input.display(),
                        args.residual
                    ));
                }
                progress.set("certifying: factorisation of S + ηD, Lanczos if it fails");
            } else {
                progress.set("evaluating the objectives");
            }
        }
        Stage::Certified(c) => {
            progress.suspend(|| certify::print(c));
            let escapes = args.residual == ResidualConvention::Chordal;
            if !c.certified && !escapes {
                progress.suspend(|| say!(
                    "                   (tether certify without --estimate-only or --no-staircase escapes by the Riemannian staircase)"
                ));
            }
            progress.set(if c.certified || !escapes {
                "evaluating the objectives".to_string()
            } else {
                format!("Riemannian staircase from F = {:.6e} (refuted)", c.sesync_f)
            });
        }
        Stage::Escaped(staircase) => progress.suspend(|| certify::print_staircase(staircase)),
        Stage::Iteration(_) => {}
    }
}

/// The argument checks that need no input: before any work (the solver's own check of the
/// options comes after loading and initialising).
fn check_arguments(args: &OptimizeArgs) -> Result<(), String> {
    if args.repeat == 0 {
        return Err("--repeat: expected at least 1 solve, found 0".into());
    }
    if let Some(gib) = args.memory_limit.filter(|g| !(g.is_finite() && *g > 0.0)) {
        return Err(format!(
            "--memory-limit: expected a positive size in GiB, found {gib}"
        ));
    }
    crate::limit_threads(args.threads)
}

/// The pipeline's options from the flags.
fn pipeline_options(args: &OptimizeArgs) -> PipelineOptions {
    PipelineOptions {
        init: args.init,
        initialise: InitialiseOptions {
            algorithm: args.solver,
            threads: args.threads.unwrap_or_else(tether::linear::available_cores),
            incremental_every: args.init_every,
            suspect_closures: false,
        },
        gnc: gnc_loss(args.gnc),
        solve: Options {
            algorithm: args.solver,
            max_iterations: args.max_iterations,
            time_limit_s: args.time_limit,
            elimination: args.schur,
            ordering: args.ordering,
            factorisation: args.factorisation,
            threads: args.threads.unwrap_or_else(tether::linear::available_cores),
            memory_limit_bytes: args
                .memory_limit
                .map(|gib| (gib * (1u64 << 30) as f64) as u64),
            initial_lambda: args.initial_lambda,
            initial_trust_radius: args.initial_trust_radius,
            non_finite: args.non_finite,
            ..Options::default()
        },
        certify: args.certify,
        repeat: args.repeat,
    }
}

/// The per-iteration line (g2o's format, plus LM's λ or the dogleg's radius), and with
/// `--verbose` the iteration's time split; the progress line shows the iteration and chi2.
fn iteration_logger(
    edges: usize,
    verbose: bool,
    progress: &Progress,
) -> impl FnMut(&IterationRecord) -> std::ops::ControlFlow<()> + '_ {
    move |r| {
        progress.set(format!("iteration {} chi2 {:.6e}", r.iteration, r.chi2));
        let lambda = r
            .lambda
            .map(|l| format!(" lambda= {l:.6e}"))
            .or(r.trust_radius.map(|d| format!(" delta= {d:.6e}")))
            .unwrap_or_default();
        let rejected = if r.accepted { "" } else { " (step rejected)" };
        progress.suspend(|| say!(
            "iteration= {} chi2= {:.6} time= {:.6} cumTime= {:.6} edges= {edges} schur= {}{lambda}{rejected}",
            r.iteration,
            r.chi2,
            r.time.total(),
            r.cumulative_time_s,
            u8::from(r.schur)
        ));
        if verbose {
            let t = &r.time;
            progress.suspend(|| say!(
                "    linearize {:.6} assemble {:.6} factor {:.6} solve {:.6} retract {:.6} |step| {:.3e}",
                t.linearize,
                t.assemble,
                t.factor,
                t.solve,
                t.retract,
                r.step_norm
            ));
        }
        std::ops::ControlFlow::Continue(())
    }
}

/// The loss `--gnc` names (`None` without `--gnc`).
fn gnc_loss(choice: Option<GncChoice>) -> Option<GncLoss> {
    choice.map(|c| match c {
        GncChoice::Tls => GncLoss::TruncatedLeastSquares,
        GncChoice::GemanMcclure => GncLoss::GemanMcClure,
    })
}

/// Warnings about the solve: dropped non-finite edges, priors that leave directions free, and
/// the gauge the solver chose.
fn warn_about_summary(input: &Path, summary: &Summary) {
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
}

/// Warnings about the estimate: directions no factor constrains, and a chi2 that says
/// "local minimum".
fn warn_about_estimate(input: &Path, outcome: &Outcome) {
    let free = &outcome.free_directions;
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
    if let Some(ratio) = outcome.likely_local_minimum() {
        let cost = outcome.final_cost();
        let what = if cost == outcome.final_chi2 {
            "chi2"
        } else {
            "robust cost"
        };
        eprintln!(
            "warning: {}: the final {what} {cost:.6e} is {ratio:.1}× its {} degrees of freedom: likely a local minimum, or noise set too small. Try --init chordal (pose graphs), --init incremental (landmark graphs from odometry), a robust kernel (--robust cauchy) if some measurements are wrong, or larger noise (tether graph --motion-noise/--range-sigma/--bearing-sigma)",
            input.display(),
            outcome.degrees_of_freedom
        );
    }
}
