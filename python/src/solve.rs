//! `optimize(graph, values, options)` with Ceres-style `Options` and `Summary`, and
//! `Marginals`. The GIL is released while tether solves or factors.

use crate::errors::{key_error, solve_error};
use crate::graph::FactorGraph;
use crate::values::Values;
use numpy::{PyArray2, ToPyArray};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use tether::graph::{Key, VariableKind};
use tether::solve::{self, Algorithm};

/// How `optimize` iterates (tether's `solve::Options`; the defaults are the library's).
#[pyclass(module = "tether", get_all, set_all)]
#[derive(Clone)]
pub struct Options {
    /// `"lm"` (Levenberg-Marquardt), `"gn"` (Gauss-Newton) or `"dogleg"`.
    pub algorithm: String,
    /// Linear solves at most.
    pub max_iterations: usize,
    /// Stop when an accepted step lowers chi2 by less than this fraction of it.
    pub function_tolerance: f64,
    /// Stop when `max |g|` falls below this.
    pub gradient_tolerance: f64,
    /// Stop when `‖δ‖` falls below this.
    pub step_tolerance: f64,
    /// LM's first λ (relative to `diag(H)`).
    pub initial_lambda: f64,
    /// Dogleg's first trust radius.
    pub initial_trust_radius: f64,
    /// Seconds of iterations at most (`None`: no limit).
    pub time_limit: Option<f64>,
    /// Threads of the linearisation and factorisation (1: sequential).
    pub threads: usize,
}

#[pymethods]
impl Options {
    #[new]
    #[pyo3(signature = (**kwargs))]
    fn new(kwargs: Option<&Bound<'_, pyo3::types::PyDict>>) -> PyResult<Self> {
        let d = solve::Options::default();
        let mut options = Options {
            algorithm: "lm".into(),
            max_iterations: d.max_iterations,
            function_tolerance: d.function_tolerance,
            gradient_tolerance: d.gradient_tolerance,
            step_tolerance: d.step_tolerance,
            initial_lambda: d.initial_lambda,
            initial_trust_radius: d.initial_trust_radius,
            time_limit: d.time_limit_s,
            threads: d.threads,
        };
        if let Some(kwargs) = kwargs {
            let this = Bound::new(kwargs.py(), options.clone())?;
            for (name, value) in kwargs.iter() {
                let name: String = name.extract()?;
                this.setattr(name.as_str(), value).map_err(|_| {
                    PyValueError::new_err(format!(
                        "Options: no option `{name}` (algorithm, max_iterations, function_tolerance, gradient_tolerance, step_tolerance, initial_lambda, initial_trust_radius, time_limit, threads)"
                    ))
                })?;
            }
            options = this.borrow().clone();
        }
        options.to_solve()?;
        Ok(options)
    }

    fn __repr__(&self) -> String {
        format!(
            "Options(algorithm={:?}, max_iterations={}, function_tolerance={:e}, gradient_tolerance={:e}, step_tolerance={:e}, threads={})",
            self.algorithm,
            self.max_iterations,
            self.function_tolerance,
            self.gradient_tolerance,
            self.step_tolerance,
            self.threads
        )
    }
}

impl Options {
    /// tether's options, checked.
    pub fn to_solve(&self) -> PyResult<solve::Options> {
        let algorithm = match self.algorithm.as_str() {
            "lm" => Algorithm::LevenbergMarquardt,
            "gn" => Algorithm::GaussNewton,
            "dogleg" => Algorithm::Dogleg,
            other => {
                return Err(PyValueError::new_err(format!(
                    "`algorithm`: expected \"lm\", \"gn\" or \"dogleg\", got {other:?}"
                )));
            }
        };
        let options = solve::Options {
            algorithm,
            max_iterations: self.max_iterations,
            function_tolerance: self.function_tolerance,
            gradient_tolerance: self.gradient_tolerance,
            step_tolerance: self.step_tolerance,
            initial_lambda: self.initial_lambda,
            initial_trust_radius: self.initial_trust_radius,
            time_limit_s: self.time_limit,
            threads: self.threads,
            ..Default::default()
        };
        options
            .validate()
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(options)
    }
}

/// What a solve did (tether's `solve::Summary`); `str()` is its one-screen report.
#[pyclass(module = "tether", frozen)]
pub struct Summary(pub solve::Summary);

#[pymethods]
impl Summary {
    #[getter]
    fn initial_chi2(&self) -> f64 {
        self.0.initial_chi2
    }
    #[getter]
    fn final_chi2(&self) -> f64 {
        self.0.final_chi2
    }
    /// GTSAM's error (half the chi2) at the start.
    #[getter]
    fn initial_error(&self) -> f64 {
        self.0.initial_chi2 / 2.0
    }
    /// GTSAM's error at the end.
    #[getter]
    fn final_error(&self) -> f64 {
        self.0.final_chi2 / 2.0
    }
    #[getter]
    fn iterations(&self) -> usize {
        self.0.iterations
    }
    #[getter]
    fn accepted_iterations(&self) -> usize {
        self.0.accepted_iterations
    }
    #[getter]
    fn converged(&self) -> bool {
        self.0.converged
    }
    /// `"function_tolerance"`, `"max_iterations"`, … (tether's `StopReason`).
    #[getter]
    fn stop_reason(&self) -> PyResult<String> {
        serde_json::to_value(self.0.stop_reason)
            .ok()
            .and_then(|v| v.as_str().map(str::to_owned))
            .ok_or_else(|| PyValueError::new_err("stop reason without a name"))
    }
    /// Seconds of the whole solve.
    #[getter]
    fn total_time(&self) -> f64 {
        self.0.total_s
    }
    /// chi2 after each iteration.
    #[getter]
    fn chi2_per_iteration(&self) -> Vec<f64> {
        self.0.records.iter().map(|r| r.chi2).collect()
    }
    /// The whole summary as JSON (the CLI's `--report` fields).
    fn to_json(&self) -> PyResult<String> {
        serde_json::to_string(&self.0).map_err(|e| PyValueError::new_err(e.to_string()))
    }
    fn __str__(&self) -> String {
        self.0.to_string()
    }
    fn __repr__(&self) -> PyResult<String> {
        Ok(format!(
            "Summary(final_chi2={:.10e}, iterations={}, stop_reason='{}', converged={})",
            self.0.final_chi2,
            self.0.iterations,
            self.stop_reason()?,
            if self.0.converged { "True" } else { "False" }
        ))
    }
}

/// The fixed keys: `fixed` if given, else the graph's own (a file's `FIX` lines).
fn fixed_keys(graph: &FactorGraph, fixed: Option<Vec<u64>>) -> Vec<Key> {
    fixed
        .unwrap_or_else(|| graph.fixed.clone())
        .into_iter()
        .map(Key)
        .collect()
}

/// Minimises `Σ rᵀ Ω r` from `values`; returns `(result, summary)` and leaves `values` as
/// they were. `fixed` (default: `graph.fixed`) are held at their values; the gauge of an
/// unanchored graph is fixed automatically. Raises `SolveError` when the solve fails.
#[pyfunction]
#[pyo3(signature = (graph, values, options = None, fixed = None))]
pub fn optimize(
    py: Python<'_>,
    graph: &FactorGraph,
    values: &Values,
    options: Option<&Options>,
    fixed: Option<Vec<u64>>,
) -> PyResult<(Values, Summary)> {
    let options = match options {
        Some(o) => o.to_solve()?,
        None => solve::Options::default(),
    };
    let fixed = fixed_keys(graph, fixed);
    let mut result = values.0.clone();
    let summary = py
        .detach(|| solve::optimize(&graph.graph, &mut result, &fixed, &options))
        .map_err(solve_error)?;
    Ok((Values(result), Summary(summary)))
}

/// Marginal covariances at `values` (the inverse of the Gauss-Newton Hessian), in each
/// variable's tangent coordinates; `marginal_world` gives an SE(2) pose's in world `(x, y, θ)`.
#[pyclass(module = "tether", frozen)]
pub struct Marginals {
    inner: solve::Marginals,
    kinds: std::collections::HashMap<u64, VariableKind>,
}

#[pymethods]
impl Marginals {
    #[new]
    #[pyo3(signature = (graph, values, fixed = None))]
    fn new(
        py: Python<'_>,
        graph: &FactorGraph,
        values: &Values,
        fixed: Option<Vec<u64>>,
    ) -> PyResult<Self> {
        let fixed = fixed_keys(graph, fixed);
        let inner = py
            .detach(|| solve::Marginals::new(&graph.graph, &values.0, &fixed))
            .map_err(solve_error)?;
        let kinds = values.0.iter().map(|(k, v)| (k.0, v.kind())).collect();
        Ok(Self { inner, kinds })
    }

    /// The covariance of `key` (D × D).
    fn marginal<'py>(&self, py: Python<'py>, key: u64) -> PyResult<Bound<'py, PyArray2<f64>>> {
        self.known(key)?;
        let m = self.inner.covariance(Key(key)).map_err(solve_error)?;
        Ok(m.to_pyarray(py))
    }

    /// An SE(2) pose's covariance in world `(x, y, θ)`.
    fn marginal_world<'py>(
        &self,
        py: Python<'py>,
        key: u64,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        self.known(key)?;
        if self.kinds[&key] != VariableKind::Pose2 {
            return Err(PyValueError::new_err(format!("{}: not a Pose2", Key(key))));
        }
        let m = self.inner.pose2_world(Key(key)).map_err(solve_error)?;
        Ok(m.to_pyarray(py))
    }

    /// The joint covariance of `keys`, stacked in their order.
    fn joint<'py>(&self, py: Python<'py>, keys: Vec<u64>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        for &k in &keys {
            self.known(k)?;
        }
        let ks: Vec<Key> = keys.into_iter().map(Key).collect();
        let m = self.inner.joint(&ks).map_err(solve_error)?;
        Ok(m.to_pyarray(py))
    }
}

impl Marginals {
    fn known(&self, key: u64) -> PyResult<()> {
        if self.kinds.contains_key(&key) {
            Ok(())
        } else {
            Err(key_error(key, "has no value"))
        }
    }
}
