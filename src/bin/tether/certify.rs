//! `tether certify`: optimise SE-Sync's F from the chordal initialisation (or take the file's
//! estimate) and test it for global optimality with the dual certificate.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use tether::certify::{
    Certificate, CertifyOptions, Staircase, StaircaseOptions, certify, staircase,
};
use tether::factors::ResidualConvention;
use tether::graph::Values;
use tether::init::{PointSighting, RelativePose};
use tether::io::{self, Format, InformationPolicy};
use tether::pipeline;
use tether::solve::{Algorithm, Options};

use crate::progress::Progress;

#[derive(clap::Args)]
pub struct CertifyArgs {
    input: PathBuf,
    /// Certify the estimate stored in INPUT (for example another tool's output) instead of
    /// optimising F first.
    #[arg(long)]
    estimate_only: bool,
    /// Tolerance: certified when λ_min(S) > −ETA·max(κ, τ).
    #[arg(long, default_value_t = CertifyOptions::default().eta)]
    eta: f64,
    /// Where F's optimisation starts: SE-Sync's chordal initialisation, or the file's values.
    #[arg(long, value_enum, default_value_t = Start::Chordal)]
    start: Start,
    /// Compute λ_min(S) by Lanczos even when the factorisation test passes.
    #[arg(long)]
    lambda_min: bool,
    /// Report a refuted estimate instead of escaping from it by the Riemannian staircase.
    #[arg(long)]
    no_staircase: bool,
    /// Also solve SE-Sync's dual SDP with clarabel, an independent lower bound on F* (small
    /// graphs; needs the `sdp` feature).
    #[cfg(feature = "sdp")]
    #[arg(long)]
    sdp: bool,
    /// Threads of the certificate's, the staircase's and the SDP oracle's factorisations and
    /// solves (faer's; default: every core). `--threads 1` runs on one thread throughout.
    #[arg(long)]
    threads: Option<usize>,
    /// Write the certified estimate (same format as the input unless the extension says
    /// otherwise).
    #[arg(short, long)]
    output: Option<PathBuf>,
    #[arg(long)]
    report: Option<PathBuf>,
    /// The input's format when its content cannot tell (EDGE2 lines alone: TORO or iSAM).
    #[arg(long, value_enum)]
    format: Option<Format>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Start {
    Chordal,
    File,
}

#[derive(Serialize)]
struct CertifyReport<'a> {
    input: String,
    certified: bool,
    lambda_min: Option<f64>,
    suboptimality_bound: Option<f64>,
    sesync_f: f64,
    /// Optimisation plus certification.
    time_s: f64,
    optimisation_s: f64,
    certificate: &'a Certificate,
    /// The staircase's levels when the first certificate failed and it ran.
    staircase: Option<&'a Staircase>,
    /// The clarabel oracle's bound (`--sdp`).
    #[cfg(feature = "sdp")]
    sdp: Option<&'a tether::certify::SdpBound>,
}

/// F optimised to a tight critical point: the certificate's multipliers come from the
/// first-order conditions, so the gradient must be small.
fn tight_options() -> Options {
    Options {
        algorithm: Algorithm::LevenbergMarquardt,
        max_iterations: 200,
        function_tolerance: 1e-14,
        gradient_tolerance: 1e-12,
        step_tolerance: 1e-14,
        ..Options::default()
    }
}

/// Prints the verdict; shared with `tether optimize --certify`.
pub fn print(c: &Certificate) {
    say!(
        "certificate        {} ({} poses, SE({})): F = {:.10e}, dual Σ tr Λ = {:.10e}, stationarity {:.1e}",
        if c.certified {
            "CERTIFIED globally optimal"
        } else {
            "NOT certified"
        },
        c.poses,
        c.dimension,
        c.sesync_f,
        c.dual_value,
        c.stationarity
    );
    match (c.suboptimality_bound, c.lambda_min) {
        (Some(bound), lambda) => say!(
            "                   S′ + ηD factored down to η = {:.1e}; suboptimality F − F* ≤ {bound:.3e} (F − Σ tr Λ = {:.3e}){} in {:.3} s",
            c.certified_eta.unwrap_or(c.eta_abs),
            c.duality_gap,
            lambda.map_or(String::new(), |l| if c.lambda_min_converged {
                format!(", λ_min(S) off its null space = {l:.3e}")
            } else {
                format!(", λ_min(S) off its null space ≤ {l:.3e} (Lanczos did not converge in {} steps)", c.lanczos_iterations)
            }),
            c.verification_s + c.eigen_s
        ),
        (None, Some(lambda)) if lambda < -c.eta_abs => say!(
            "                   λ_min(S) = {lambda:.6e} < −η = {:.1e} (Lanczos: {} steps, residual {:.1e}): a saddle or local minimum; its eigenvector is a descent direction",
            -c.eta_abs,
            c.lanczos_iterations,
            c.lambda_min_residual.unwrap_or(f64::NAN)
        ),
        (None, Some(lambda)) => say!(
            "                   S′ + ηD did not factor at η = {:.1e}, although Lanczos gives λ_min(S) ≈ {lambda:.3e} ({} steps, residual {:.1e}): S is at best nearly positive semidefinite, its smallest eigenvalue within Lanczos' resolution of −η",
            c.eta_abs,
            c.lanczos_iterations,
            c.lambda_min_residual.unwrap_or(f64::NAN)
        ),
        (None, None) => {}
    }
}

/// Certifies `values`; when the certificate refutes them and `escape` holds, climbs the
/// Riemannian staircase from them and replaces them with its certified estimate. Shared
/// with `tether optimize --certify`; `progress` names the stage while it runs.
pub fn certify_or_escape(
    relative: &[RelativePose],
    sightings: &[PointSighting],
    values: &mut Values,
    options: &CertifyOptions,
    escape: bool,
    progress: &Progress,
) -> Result<(Certificate, Option<Staircase>), String> {
    progress.set("certifying: factorisation of S + ηD, Lanczos if it fails");
    let first = certify(relative, sightings, values, options).map_err(|e| e.to_string())?;
    progress.suspend(|| print(&first));
    if first.certified || !escape {
        if !first.certified {
            progress.suspend(|| say!(
                "                   (tether certify without --estimate-only or --no-staircase escapes by the Riemannian staircase)"
            ));
        }
        return Ok((first, None));
    }
    progress.set(format!(
        "Riemannian staircase from F = {:.6e} (refuted)",
        first.sesync_f
    ));
    let result = staircase(
        relative,
        sightings,
        values,
        &StaircaseOptions {
            certify: *options,
            ..StaircaseOptions::default()
        },
    )
    .map_err(|e| e.to_string())?;
    progress.suspend(|| print_staircase(&result));
    *values = result.values.clone();
    let certificate = result.certificate.clone();
    progress.suspend(|| print(&certificate));
    Ok((certificate, Some(result)))
}

/// Prints what the staircase did: each rank's solve and verdict, and the bound it proved.
pub fn print_staircase(result: &Staircase) {
    for level in &result.levels {
        say!(
            "staircase          rank {}: F = {:.10e} after {} trust-region iterations ({} inner), stationarity {:.1e}, {}{} in {:.3} s",
            level.rank,
            level.solve.f,
            level.solve.iterations,
            level.solve.inner_iterations,
            level.solve.stationarity,
            if level.certified {
                "certified".to_string()
            } else {
                level.lambda_min.map_or("not certified".to_string(), |l| {
                    format!("λ_min(S) = {l:.3e}")
                })
            },
            level.escape_step.map_or(String::new(), |a| if level.random_escape {
                format!(", climbed from a random lift of size {a:.3} (Lanczos found no negative direction to follow)")
            } else {
                format!(", escaped with step {a:.3}")
            }),
            level.seconds
        );
    }
    if let Some(why) = &result.stopped {
        say!("staircase          stopped: {why}");
    }
    if let (Some(lower), Some(bound)) = (result.lower_bound, result.suboptimality_bound) {
        say!(
            "staircase          lower bound F* ≥ {lower:.10e} from the certified relaxation; the rounded estimate is within {bound:.3e} of it ({:.3} s in all)",
            result.time_s
        );
        if !result.certificate.certified {
            say!(
                "staircase          the rounded estimate is not certified: the relaxation is not tight on this graph (its certified optimum lies below every rank-d point tried), or the rounding missed; the bound above is what is proved"
            );
        }
    }
}

pub fn run(args: &CertifyArgs) -> Result<(), String> {
    crate::limit_threads(args.threads)?;
    let start = Instant::now();
    let input = args.input.as_path();
    let progress = Progress::start();
    progress.set(format!("reading {}", input.display()));
    let (dataset, _) = io::load(
        input,
        &io::LoadOptions {
            information_policy: InformationPolicy::Reject,
            format: args.format,
        },
    )
    .map_err(|e| e.to_string())?;
    let mut problem = pipeline::build_problem(&dataset, ResidualConvention::Chordal)
        .map_err(|e| format!("{}: {e}", input.display()))?;
    check_supported(&dataset, input)?;
    let t0 = Instant::now();
    if !args.estimate_only {
        optimise_f(args, &dataset, &mut problem, &progress)?;
    }
    let optimisation_s = t0.elapsed().as_secs_f64();
    let options = CertifyOptions {
        eta: args.eta,
        lambda_min: args.lambda_min,
        ..CertifyOptions::default()
    };
    let (certificate, escaped) = certify_or_escape(
        &problem.relative_poses,
        &problem.point_sightings,
        &mut problem.values,
        &options,
        !args.estimate_only && !args.no_staircase,
        &progress,
    )
    .map_err(|e| format!("{}: {e}", input.display()))?;
    #[cfg(feature = "sdp")]
    let sdp = args
        .sdp
        .then(|| sdp_oracle(&problem, certificate.sesync_f, input, &progress))
        .flatten();
    if let Some(out) = &args.output {
        progress.set(format!("writing {}", out.display()));
        write_estimate(&dataset, &problem.values, out)?;
        progress.suspend(|| say!("wrote {}", out.display()));
    }
    if let Some(path) = &args.report {
        let report = CertifyReport {
            input: input.display().to_string(),
            certified: certificate.certified,
            lambda_min: certificate.lambda_min,
            suboptimality_bound: certificate.suboptimality_bound,
            sesync_f: certificate.sesync_f,
            time_s: start.elapsed().as_secs_f64(),
            optimisation_s,
            certificate: &certificate,
            staircase: escaped.as_ref(),
            #[cfg(feature = "sdp")]
            sdp: sdp.as_ref(),
        };
        io::write_json(path, &report)
            .map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
    }
    Ok(())
}

fn write_estimate(
    dataset: &io::Dataset,
    values: &tether::graph::Values,
    out: &Path,
) -> Result<(), String> {
    let format = match out.extension().and_then(|e| e.to_str()) {
        Some("g2o") => Format::G2o,
        Some("graph") => Format::Toro,
        _ => dataset.format,
    };
    io::save(out, dataset, Some(values), format)
        .map_err(|e| format!("{}: cannot write: {e}", out.display()))
}

/// Refuses a graph with an edge the certificate does not cover (priors, bearings, …).
fn check_supported(dataset: &io::Dataset, input: &Path) -> Result<(), String> {
    if let Some(edge) = dataset.edges.iter().find(|e| {
        !matches!(
            e.measurement,
            io::Measurement::SE2 { .. }
                | io::Measurement::SE3 { .. }
                | io::Measurement::SE2XY { .. }
                | io::Measurement::SE3XYZ { .. }
                | io::Measurement::PointInPose3 { .. }
        )
    }) {
        return Err(format!(
            "{}:{}: the certificate covers pose graphs (relative SE(2)/SE(3) measurements) and landmarks seen as relative positions (EDGE_SE2_XY, EDGE_SE3_TRACKXYZ, LANDMARK, POINT3); this edge is {}, which it does not support yet",
            input.display(),
            edge.line,
            edge.measurement.kind_name()
        ));
    }
    Ok(())
}

/// Minimises F (SE-Sync's objective) from the chosen start, with a line saying how it went.
fn optimise_f(
    args: &CertifyArgs,
    dataset: &io::Dataset,
    problem: &mut pipeline::Problem,
    progress: &Progress,
) -> Result<(), String> {
    let input = args.input.as_path();
    if args.start == Start::Chordal {
        progress.set("chordal initialisation");
        problem.values = tether::pipeline::chordal_start(dataset, problem)
            .map_err(|e| format!("{}: {e}", input.display()))?;
    }
    progress.set("optimising F (Levenberg-Marquardt)");
    let summary = problem
        .optimize(&tight_options())
        .map_err(|e| format!("{}: {e}", input.display()))?;
    progress.suspend(|| {
        say!(
            "{}: F optimised from {}: {} iterations, F = {:.10e} ({:?})",
            input.display(),
            match args.start {
                Start::Chordal => "the chordal initialisation",
                Start::File => "the file's values",
            },
            summary.iterations,
            summary.final_chi2,
            summary.stop_reason
        )
    });
    Ok(())
}

/// The SDP oracle's dual bound at the estimate (clarabel, then the dense barrier path), with
/// its lines; `None` (and a warning) when it refuses: the certificate stands without it.
#[cfg(feature = "sdp")]
fn sdp_oracle(
    problem: &pipeline::Problem,
    sesync_f: f64,
    input: &Path,
    progress: &Progress,
) -> Option<tether::certify::SdpBound> {
    progress.set("SDP oracle: clarabel's interior point");
    let bound = tether::certify::sdp_dual_bound(
        &problem.relative_poses,
        &problem.point_sightings,
        &problem.values,
    );
    match bound {
        // The certificate stands; the oracle's refusal is reported, not fatal.
        Err(e) => {
            progress.suspend(|| eprintln!("warning: {}: {e}", input.display()));
            None
        }
        Ok(bound) => {
            let below_f = |b: f64| format!("{b:.10e} (F − that = {:.3e})", sesync_f - b);
            progress.suspend(|| {
                match &bound.clarabel {
                    Some(c) => say!(
                        "SDP oracle         clarabel: max Σ tr Λ = {:.10e} ({}, {} iterations, {:.3} s); verified by factorisation F* ≥ {}",
                        c.dual_value,
                        c.status,
                        c.iterations,
                        c.solve_s,
                        c.verified_lower_bound
                            .map_or("(not verified)".to_string(), below_f),
                    ),
                    None => say!(
                        "SDP oracle         clarabel: not run (chordal extension beyond {})",
                        tether::certify::MAX_SDP_WORK
                    ),
                }
                match &bound.refined {
                    Some(r) => say!(
                        "                   dense barrier path: Σ tr Λ = {:.10e}; verified F* ≥ {}; central-path gap {:.2e} ({} Newton steps, {:.3} s)",
                        r.dual_value,
                        r.lower.map_or("(not verified)".to_string(), below_f),
                        r.gap,
                        r.newton_steps,
                        r.seconds
                    ),
                    None => say!(
                        "                   dense barrier path: not run (side {} beyond {})",
                        bound.side,
                        tether::certify::MAX_REFINE_SIDE
                    ),
                }
            });
            Some(bound)
        }
    }
}
