//! What `tether optimize` writes: the `--report` JSON, the estimates and the covariances.

use std::path::Path;
use std::time::Instant;

use serde::Serialize;

use tether::factors::ResidualConvention;
use tether::init::Initialisation;
use tether::io::{self, Format};
use tether::pipeline;
use tether::pipeline::Objectives;
use tether::pipeline::Outcome;
use tether::solve::{StopReason, Summary};

use crate::{format_for, log_tools, max_rss_bytes};

use super::{OptimizeArgs, in_file};

/// A loop closure GNC rejected, as the file names it.
#[derive(Serialize)]
pub(super) struct RejectedEdge {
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
    free_directions: &'a [tether::solve::FreeDirection],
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
    /// Without `--gnc`, when a `--robust` kernel is on a loop closure: the loop closures whose
    /// final robust weight `ρ′(s)` is below ½ (the kernel's outliers).
    #[serde(skip_serializing_if = "Option::is_none")]
    down_weighted: Option<Vec<RejectedEdge>>,
    /// GTSAM's "error": half the chi2.
    final_half_chi2: f64,
    iterations: usize,
    converged: bool,
    stop_reason: StopReason,
    sesync_f: f64,
    objectives: &'a Objectives,
    time_s: TimeReport,
    load_warnings: &'a [String],
    summary: &'a Summary,
    /// The process's peak resident memory (Linux `VmHWM`), when the system reports it.
    max_rss_bytes: Option<u64>,
}

/// What the report needs of the loading, beside the outcome.
pub(super) struct Loaded<'a> {
    pub(super) dataset: &'a io::Dataset,
    pub(super) warnings: &'a [String],
    pub(super) problem: &'a pipeline::Problem,
    /// Factors in the graph.
    pub(super) edges: usize,
    pub(super) load_s: f64,
}

/// `--report`: counts, costs, iterations and timings as JSON.
pub(super) fn write_report(
    path: &Path,
    args: &OptimizeArgs,
    loaded: &Loaded,
    outcome: &Outcome,
    start: Instant,
) -> Result<(), String> {
    let (summary, certificate) = (&outcome.summary, outcome.certificate.as_ref());
    let t = &summary.time;
    let report = Report {
        input: args.input.display().to_string(),
        format: loaded.dataset.format,
        residual: args.residual,
        init: outcome.initialised.chosen,
        vertices: loaded.problem.values.len(),
        edges: loaded.edges,
        initial_chi2: summary.initial_chi2,
        final_chi2: outcome.final_chi2,
        degrees_of_freedom: outcome.degrees_of_freedom,
        free_directions: &outcome.free_directions,
        certified: certificate.map(|c| c.certified),
        lambda_min: certificate.and_then(|c| c.lambda_min),
        suboptimality_bound: certificate.and_then(|c| c.suboptimality_bound),
        certificate,
        staircase: outcome.staircase.as_ref(),
        gnc_rejected: outcome
            .gnc
            .as_ref()
            .map(|gnc| edges_below_half(&gnc.weights, loaded.dataset, loaded.problem)),
        down_weighted: match outcome.gnc {
            None => down_weighted_closures(loaded.problem)?
                .map(|weights| edges_below_half(&weights, loaded.dataset, loaded.problem)),
            Some(_) => None,
        },
        final_half_chi2: outcome.final_chi2 / 2.0,
        iterations: summary.iterations,
        converged: summary.converged,
        stop_reason: summary.stop_reason,
        sesync_f: outcome.objectives.sesync_f,
        objectives: &outcome.objectives,
        time_s: TimeReport {
            load: loaded.load_s,
            init: outcome.init_s,
            symbolic: summary.symbolic_s,
            linearize: t.linearize,
            assemble: t.assemble,
            factor: t.factor,
            solve: t.solve,
            retract: t.retract,
            total: start.elapsed().as_secs_f64(),
        },
        load_warnings: loaded.warnings,
        summary,
        max_rss_bytes: max_rss_bytes(),
    };
    io::write_json(path, &report).map_err(|e| format!("{}: cannot write: {e}", path.display()))
}

/// The factors of `weights` whose weight is below ½, as the file names their edges.
pub(super) fn edges_below_half(
    weights: &[(tether::graph::FactorId, f64)],
    dataset: &io::Dataset,
    problem: &pipeline::Problem,
) -> Vec<RejectedEdge> {
    let edge_of: std::collections::HashMap<tether::graph::FactorId, &io::Edge> = problem
        .edge_factors
        .iter()
        .copied()
        .zip(&dataset.edges)
        .collect();
    weights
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
        .collect()
}

/// The loop closures' robust weights `ρ′(s)` at the estimate, when a kernel is on one of them.
fn down_weighted_closures(
    problem: &pipeline::Problem,
) -> Result<Option<Vec<(tether::graph::FactorId, f64)>>, String> {
    let robust = problem
        .loop_closures
        .iter()
        .any(|&id| matches!(problem.graph.robust_kernel_of(id), Ok(Some(_))));
    if !robust {
        return Ok(None);
    }
    let closures: std::collections::HashSet<_> = problem.loop_closures.iter().copied().collect();
    let errors = problem
        .graph
        .factor_errors(&problem.values)
        .map_err(|e| format!("cannot evaluate the estimate: {e}"))?;
    Ok(Some(
        errors
            .into_iter()
            .filter(|r| closures.contains(&r.id))
            .map(|r| (r.id, r.weight))
            .collect(),
    ))
}

/// `-o`, `--export-trajectory`, `--export-map` and `--plot`.
pub(super) fn write_estimates(
    args: &OptimizeArgs,
    dataset: &io::Dataset,
    problem: &pipeline::Problem,
) -> Result<(), String> {
    if let Some(out) = &args.output {
        io::save(
            out,
            dataset,
            Some(&problem.values),
            format_for(out, dataset.format),
        )
        .map_err(|e| format!("{}: cannot write: {e}", out.display()))?;
        say!("wrote {}", out.display());
    }
    let times = args.times.clone().or_else(|| {
        Some(log_tools::times_path(&args.input))
            .filter(|p| args.export_trajectory.is_some() && p.exists())
    });
    log_tools::export_graph_estimate(
        &problem.values,
        times.as_deref(),
        args.export_trajectory.as_deref(),
        args.export_map.as_deref(),
    )?;
    if let Some(path) = &args.plot {
        log_tools::plot_graph_estimate(
            &problem.values,
            format!("tether optimize {}", args.input.display()),
            path,
        )?;
    }
    Ok(())
}

/// `--covariances`: the marginal covariance of every free variable (JSON, tangent
/// coordinates), from one selected inverse.
pub(super) fn write_covariances(
    path: &Path,
    input: &Path,
    problem: &pipeline::Problem,
    fixed: &[tether::graph::Key],
) -> Result<(), String> {
    let t0 = Instant::now();
    let keys: Vec<tether::graph::Key> = problem
        .values
        .keys()
        .iter()
        .copied()
        .filter(|k| !fixed.contains(k))
        .collect();
    let blocks = tether::solve::marginal_covariances(&problem.graph, &problem.values, fixed, &keys)
        .map_err(in_file(input))?;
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
    Ok(())
}
