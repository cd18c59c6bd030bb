//! `load` and `save`: g2o, TORO and iSAM files (read: the format from the file's tags, as the
//! CLI; written: the format asked for or the extension's).

use crate::errors::load_error;
use crate::graph::FactorGraph;
use crate::values::Values;
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use std::path::PathBuf;
use tether::io;

/// Reads a graph file: `(graph, initial values)`, the file's `FIX`ed variables in
/// `graph.fixed` (GTSAM's `readG2o`). `residual` is `"g2o"` (the file's information is over
/// g2o's error, the default) or `"lie"` (GTSAM's log-map residual).
#[pyfunction]
#[pyo3(signature = (path, residual = "g2o"))]
pub fn load(py: Python<'_>, path: PathBuf, residual: &str) -> PyResult<(FactorGraph, Values)> {
    let convention = crate::graph::convention(residual)?;
    let problem = py.detach(|| -> PyResult<tether::pipeline::Problem> {
        let (dataset, _report) =
            io::load(&path, &io::LoadOptions::default()).map_err(load_error)?;
        tether::pipeline::build_problem(&dataset, convention)
            .map_err(|e| crate::errors::LoadError::new_err(format!("{}: {e}", path.display())))
    })?;
    let graph = FactorGraph {
        graph: problem.graph,
        fixed: problem.fixed.iter().map(|k| k.0).collect(),
    };
    Ok((graph, Values(problem.values)))
}

/// Writes `graph` and `values` atomically (a temporary file renamed) as `format`: `"g2o"`,
/// `"toro"` or `"isam"`, by default from the extension (`.graph` TORO, otherwise g2o).
/// A `ValueError` names a factor or variable the format has no record for.
#[pyfunction]
#[pyo3(signature = (path, graph, values, format = None))]
pub fn save(
    path: PathBuf,
    graph: &FactorGraph,
    values: &Values,
    format: Option<&str>,
) -> PyResult<()> {
    let format = match format {
        Some("g2o") => io::Format::G2o,
        Some("toro") => io::Format::Toro,
        Some("isam") => io::Format::Isam,
        Some(other) => {
            return Err(PyValueError::new_err(format!(
                "`format`: expected \"g2o\", \"toro\" or \"isam\", got {other:?}"
            )));
        }
        None if path.extension().is_some_and(|e| e == "graph") => io::Format::Toro,
        None => io::Format::G2o,
    };
    let dataset = io::graph_dataset(&graph.graph, &values.0)
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    io::save(&path, &dataset, None, format)
        .map_err(|e| PyOSError::new_err(format!("{}: {e}", path.display())))
}
