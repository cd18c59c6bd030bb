//! `ClosureGate`: the gate-then-add recipe for loop closures streamed into a `Smoother`
//! (`tether::pipeline::ClosureGate`), and `innovation_distance`, its test.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use tether::pipeline::{self, AdmittedKernel, GateError, GateOptions};

use crate::errors::solve_error;
use crate::graph::FactorGraph;
use crate::smoother::Smoother;

fn gate_error(e: GateError) -> PyErr {
    match e {
        GateError::Smoother(e) => solve_error(e),
        other => PyValueError::new_err(other.to_string()),
    }
}

/// What the gate decided over the run: the tags of the admitted and held-back closures.
#[pyclass(module = "tether", frozen, get_all)]
pub struct GateReport {
    pub admitted: Vec<usize>,
    pub held_back: Vec<usize>,
    /// Closures admitted on a retest after being held back.
    pub readmitted: usize,
    /// Innovation tests run.
    pub tests: usize,
}

#[pymethods]
impl GateReport {
    fn __repr__(&self) -> String {
        format!(
            "GateReport({} admitted, {} held back, {} readmitted, {} tests)",
            self.admitted.len(),
            self.held_back.len(),
            self.readmitted,
            self.tests
        )
    }
}

/// Loop closures tested by their innovation against the smoother's joint marginal: admitted
/// with DCS (`φ = dcs_per_dimension · dim r`; `None`: plain least squares) inside the χ²
/// `probability` quantile, held back and retested every `retest_every` updates otherwise.
#[pyclass(module = "tether")]
pub struct ClosureGate(Option<pipeline::ClosureGate>);

impl ClosureGate {
    fn gate(&mut self) -> PyResult<&mut pipeline::ClosureGate> {
        self.0
            .as_mut()
            .ok_or_else(|| PyValueError::new_err("the gate has finished"))
    }
}

#[pymethods]
impl ClosureGate {
    #[new]
    #[pyo3(signature = (probability = 0.9999, retest_every = 50, dcs_per_dimension = Some(2.0)))]
    fn new(
        probability: f64,
        retest_every: usize,
        dcs_per_dimension: Option<f64>,
    ) -> PyResult<Self> {
        let kernel = match dcs_per_dimension {
            Some(k) if k.is_finite() && k > 0.0 => AdmittedKernel::DcsPerDimension(k),
            Some(k) => {
                return Err(PyValueError::new_err(format!(
                    "dcs_per_dimension {k}: expected a positive number or None"
                )));
            }
            None => AdmittedKernel::None,
        };
        let options = GateOptions {
            probability,
            kernel,
            retest_every,
        };
        Ok(Self(Some(
            pipeline::ClosureGate::new(options).map_err(gate_error)?,
        )))
    }

    /// Queues the one factor of `graph` (which is left empty) under `tag`.
    fn offer(&mut self, tag: usize, graph: &mut FactorGraph) -> PyResult<()> {
        if graph.graph.len() != 1 {
            return Err(gate_error(GateError::NotOneFactor(graph.graph.len())));
        }
        let closure = std::mem::take(&mut graph.graph);
        self.gate()?.offer(tag, closure);
        Ok(())
    }

    /// Tests the closures offered since the last update (and, every `retest_every` updates,
    /// the held-back ones) and adds the admitted ones to `smoother`.
    fn update(&mut self, py: Python<'_>, smoother: &mut Smoother) -> PyResult<()> {
        let gate = self.gate()?;
        py.detach(|| gate.update(&mut smoother.0))
            .map_err(gate_error)
    }

    /// Retests every held-back closure, adds the admitted ones and reports the run; the gate
    /// is finished afterwards.
    fn finish(&mut self, py: Python<'_>, smoother: &mut Smoother) -> PyResult<GateReport> {
        let gate = self
            .0
            .take()
            .ok_or_else(|| PyValueError::new_err("the gate has finished"))?;
        let report = py
            .detach(|| gate.finish(&mut smoother.0))
            .map_err(gate_error)?;
        Ok(GateReport {
            admitted: report.admitted,
            held_back: report.held_back,
            readmitted: report.readmitted,
            tests: report.tests,
        })
    }
}

/// `d² = rᵀ (J Σ Jᵀ + Ω⁻¹)⁻¹ r` of the one factor in `graph` at `smoother`'s estimate, with `Σ`
/// the joint marginal of the variables it names.
#[pyfunction]
pub fn innovation_distance(smoother: &Smoother, graph: &FactorGraph) -> PyResult<f64> {
    pipeline::innovation_distance(&smoother.0, &graph.graph).map_err(gate_error)
}
