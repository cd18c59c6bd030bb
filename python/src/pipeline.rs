//! `optimize_file`: what `tether optimize FILE` runs — the `auto` initial guess (chordal when
//! the file's guess is inconsistent), optionally GNC over the loop closures, the solve, an
//! optional certificate of global optimality, and the objectives under every convention.

use crate::errors::{load_error, solve_error};
use crate::graph::FactorGraph;
use crate::solve::{Options, Summary};
use crate::values::Values;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use std::path::PathBuf;
use tether::factors::ResidualConvention;
use tether::init::Initialisation;
use tether::io;
use tether::pipeline::{self, GncLoss, PipelineOptions};

/// What the pipeline did, beside the solve's `summary`.
#[pyclass(module = "tether", frozen, get_all)]
pub struct PipelineResult {
    /// The initialisation that ran: `"none"`, `"odometry"`, `"chain"`, `"chordal"` or
    /// `"incremental"`.
    pub init: String,
    /// Why `auto` chose it (when it chose).
    pub init_reason: Option<String>,
    /// Seconds of the initialisation.
    pub init_time: f64,
    /// The solve's summary.
    pub summary: Py<Summary>,
    /// chi2 of the estimate under the graph's residuals (without kernels).
    pub final_chi2: f64,
    /// The objective minimised at the estimate: `Σ ρ(rᵀ Ω r)` with kernels, else the chi2.
    pub final_cost: f64,
    /// The file's objectives at the estimate: `chi2_g2o`, `chi2_lie`, `sesync_f`.
    pub objectives: std::collections::HashMap<String, f64>,
    /// `Σ residual dimensions − Σ free variable dimensions`.
    pub degrees_of_freedom: usize,
    /// `final_cost / degrees_of_freedom` when that says "likely a local minimum".
    pub likely_local_minimum: Option<f64>,
    /// Loop closures GNC rejected (when it ran).
    pub gnc_rejected: Option<usize>,
    /// Whether the certificate proved the estimate globally optimal (when asked for).
    pub certified: Option<bool>,
    /// The certificate as JSON (when asked for).
    pub certificate_json: Option<String>,
}

#[pymethods]
impl PipelineResult {
    fn __repr__(&self) -> String {
        let certified = match self.certified {
            None => "None",
            Some(true) => "True",
            Some(false) => "False",
        };
        format!(
            "PipelineResult(init='{}', final_chi2={:.10e}, iterations={}, certified={certified})",
            self.init,
            self.final_chi2,
            self.summary.get().0.iterations,
        )
    }
}

fn initialisation(init: &str) -> PyResult<Initialisation> {
    Ok(match init {
        "auto" => Initialisation::Auto,
        "none" => Initialisation::None,
        "odometry" => Initialisation::Odometry,
        "chain" => Initialisation::Chain,
        "chordal" => Initialisation::Chordal,
        "incremental" => Initialisation::Incremental,
        other => {
            return Err(PyValueError::new_err(format!(
                "`init`: expected \"auto\", \"none\", \"odometry\", \"chain\", \"chordal\" or \"incremental\", got {other:?}"
            )));
        }
    })
}

/// Reads `path` and runs `tether optimize`'s recipe on it: `(graph, estimate, result)`.
/// `init` as the CLI's `--init`, `gnc` `None`, `"tls"` or `"geman-mcclure"`, `certify` tests
/// global optimality (SE-Sync's certificate).
#[pyfunction]
#[pyo3(signature = (path, options = None, init = "auto", gnc = None, certify = false, residual = "g2o"))]
pub fn optimize_file(
    py: Python<'_>,
    path: PathBuf,
    options: Option<&Options>,
    init: &str,
    gnc: Option<&str>,
    certify: bool,
    residual: &str,
) -> PyResult<(FactorGraph, Values, PipelineResult)> {
    let convention = match residual {
        "chordal" => ResidualConvention::Chordal,
        other => crate::graph::convention(other).map_err(|_| {
            PyValueError::new_err(format!(
                "`residual`: expected \"g2o\", \"lie\" or \"chordal\", got {other:?}"
            ))
        })?,
    };
    let gnc = match gnc {
        None => None,
        Some("tls") => Some(GncLoss::TruncatedLeastSquares),
        Some("geman-mcclure") => Some(GncLoss::GemanMcClure),
        Some(other) => {
            return Err(PyValueError::new_err(format!(
                "`gnc`: expected None, \"tls\" or \"geman-mcclure\", got {other:?}"
            )));
        }
    };
    let options = PipelineOptions {
        init: initialisation(init)?,
        gnc,
        solve: match options {
            Some(o) => o.to_solve()?,
            None => Default::default(),
        },
        certify,
        ..Default::default()
    };
    let (problem, outcome) = py.detach(|| -> PyResult<_> {
        let (dataset, report) = io::load(&path, &io::LoadOptions::default()).map_err(load_error)?;
        let mut problem = pipeline::build_problem(&dataset, convention)
            .map_err(|e| crate::errors::LoadError::new_err(format!("{}: {e}", path.display())))?;
        let outcome =
            pipeline::optimize(&dataset, &report, &mut problem, &options).map_err(solve_error)?;
        Ok((problem, outcome))
    })?;
    let objectives = [
        ("chi2_g2o", outcome.objectives.chi2_g2o),
        ("chi2_lie", outcome.objectives.chi2_lie),
        ("sesync_f", outcome.objectives.sesync_f),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let result = PipelineResult {
        init: format!("{:?}", outcome.initialised.chosen).to_lowercase(),
        init_reason: outcome.initialised.auto_reason.clone(),
        init_time: outcome.init_s,
        final_chi2: outcome.final_chi2,
        final_cost: outcome.final_cost(),
        objectives,
        degrees_of_freedom: outcome.degrees_of_freedom,
        likely_local_minimum: outcome.likely_local_minimum(),
        gnc_rejected: outcome.gnc.as_ref().map(|g| g.rejected_count),
        certified: outcome.certificate.as_ref().map(|c| c.certified),
        certificate_json: outcome
            .certificate
            .as_ref()
            .and_then(|c| serde_json::to_string(c).ok()),
        summary: Py::new(py, Summary(outcome.summary))?,
    };
    let graph = FactorGraph {
        graph: problem.graph,
        fixed: problem.fixed.iter().map(|k| k.0).collect(),
    };
    Ok((graph, Values(problem.values), result))
}
