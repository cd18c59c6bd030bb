//! `Smoother`: tether's incremental smoother (iSAM2's Bayes tree) updated from Python.

use crate::errors::{key_error, solve_error};
use crate::graph::FactorGraph;
use crate::values::{Values, to_python};
use numpy::{PyArray2, ToPyArray};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use tether::graph::{FactorId, Key};
use tether::incremental::{self, SmootherOptions};

/// What one update did.
#[pyclass(module = "tether", frozen, get_all)]
pub struct UpdateReport {
    /// The ids the new factors got, in their order (for `remove` later).
    pub factor_ids: Vec<u64>,
    /// Relinearise-and-solve passes.
    pub iterations: usize,
    pub variables_relinearized: usize,
    pub variables_reeliminated: usize,
    pub cliques_refactored: usize,
    /// Whether the whole tree was reordered and refactored.
    pub full_reorder: bool,
}

#[pymethods]
impl UpdateReport {
    fn __repr__(&self) -> String {
        format!(
            "UpdateReport({} factors, {} reeliminated, {} cliques refactored, full_reorder={})",
            self.factor_ids.len(),
            self.variables_reeliminated,
            self.cliques_refactored,
            self.full_reorder
        )
    }
}

/// The incremental smoother: each `update` adds factors and values (and removes factors) and
/// refactors only the part of the Bayes tree they touch. Options have ISAM2's meanings.
#[pyclass(module = "tether")]
pub struct Smoother(pub(crate) incremental::Smoother);

impl Smoother {
    /// The smoother's own checks of an update that need no solve, made before the factors
    /// move out of `graph`.
    fn check(&self, graph: &FactorGraph, values: &Values, remove: &[u64]) -> PyResult<()> {
        let known = self.0.linearization_point();
        for (key, _) in values.0.iter() {
            if known.contains(key) {
                return Err(key_error(key.0, "already has a value in the smoother"));
            }
        }
        for factor in graph.graph.factors() {
            if let Some(key) = factor
                .keys()
                .iter()
                .find(|&&k| !known.contains(k) && !values.0.contains(k))
            {
                return Err(key_error(
                    key.0,
                    "has no value (in the smoother or the update)",
                ));
            }
        }
        match remove
            .iter()
            .find(|&&id| !self.0.graph().contains(FactorId(id)))
        {
            Some(id) => Err(pyo3::exceptions::PyKeyError::new_err(format!(
                "factor {id} is not in the smoother"
            ))),
            None => Ok(()),
        }
    }
}

#[pymethods]
impl Smoother {
    #[new]
    #[pyo3(signature = (relinearize_threshold = None, relinearize_skip = None, wildfire_threshold = None, extra_iterations = None))]
    fn new(
        relinearize_threshold: Option<f64>,
        relinearize_skip: Option<usize>,
        wildfire_threshold: Option<f64>,
        extra_iterations: Option<usize>,
    ) -> PyResult<Self> {
        let d = SmootherOptions::default();
        let options = SmootherOptions {
            relinearize_threshold: relinearize_threshold.unwrap_or(d.relinearize_threshold),
            relinearize_skip: relinearize_skip.unwrap_or(d.relinearize_skip),
            wildfire_threshold: wildfire_threshold.unwrap_or(d.wildfire_threshold),
            extra_iterations: extra_iterations.unwrap_or(d.extra_iterations),
            ..d
        };
        if !(options.relinearize_threshold >= 0.0 && options.wildfire_threshold >= 0.0) {
            return Err(PyValueError::new_err(
                "relinearize_threshold and wildfire_threshold must be ≥ 0",
            ));
        }
        Ok(Self(incremental::Smoother::new(options)))
    }

    /// Adds `graph`'s factors and `values`' variables and removes the factors `remove`.
    /// The factors move into the smoother: `graph` is left empty (ready for the next
    /// update's factors). A refused update leaves the smoother as it was: a value for a
    /// known variable, a factor on a variable without a value or an unknown factor id is a
    /// `KeyError` before anything moves (`graph` keeps its factors); a system that cannot be
    /// solved is a `SolveError` after they moved (`graph` is then empty).
    #[pyo3(signature = (graph, values, remove = Vec::new()))]
    fn update(
        &mut self,
        py: Python<'_>,
        graph: &mut FactorGraph,
        values: &Values,
        remove: Vec<u64>,
    ) -> PyResult<UpdateReport> {
        self.check(graph, values, &remove)?;
        let factors = std::mem::take(&mut graph.graph);
        let values = values.0.clone();
        let remove: Vec<FactorId> = remove.into_iter().map(FactorId).collect();
        let smoother = &mut self.0;
        let report = py
            .detach(|| smoother.update(factors, values, &remove))
            .map_err(solve_error)?;
        Ok(UpdateReport {
            factor_ids: report.factor_ids.iter().map(|id| id.0).collect(),
            iterations: report.iterations,
            variables_relinearized: report.variables_relinearized,
            variables_reeliminated: report.variables_reeliminated,
            cliques_refactored: report.cliques_refactored,
            full_reorder: report.full_reorder,
        })
    }

    /// The current estimate of every variable.
    fn estimate(&self) -> Values {
        Values(self.0.estimate())
    }

    /// The current estimate of `key`.
    fn at(&self, py: Python<'_>, key: u64) -> PyResult<Py<PyAny>> {
        match self.0.value(Key(key)) {
            Some(v) => to_python(py, &v),
            None => Err(key_error(key, "has no value")),
        }
    }

    /// `Σ rᵀ Ω r` at the estimate.
    fn chi2(&self) -> PyResult<f64> {
        self.0.chi2().map_err(solve_error)
    }

    /// The marginal covariance of `key` from the Bayes tree.
    fn marginal_covariance<'py>(
        &self,
        py: Python<'py>,
        key: u64,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let m = self.0.marginal_covariance(Key(key)).map_err(solve_error)?;
        Ok(m.to_pyarray(py))
    }

    /// The joint marginal covariance of `keys`, stacked in their order.
    fn joint_marginal<'py>(
        &self,
        py: Python<'py>,
        keys: Vec<u64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let ks: Vec<Key> = keys.into_iter().map(Key).collect();
        let m = self.0.joint_marginal(&ks).map_err(solve_error)?;
        Ok(m.to_pyarray(py))
    }

    fn __len__(&self) -> usize {
        self.0.linearization_point().len()
    }
}
