//! tether for Python: the module `tether._tether`, re-exported by `tether/__init__.py`.
//!
//! One file per job: [`arrays`] (numpy in and out), [`geometry`] (`Rot2`, `Rot3`, `Pose2`, `Pose3`), [`evaluate`] (`ate`),
//! [`values`], [`graph`] (`FactorGraph`), [`custom`] (factors written in Python), [`solve`] (`Options`, `Summary`, `optimize`,
//! `Marginals`), [`smoother`] (`Smoother`), [`pipeline`] (`optimize_file`, the CLI's recipe), [`files`] (`load`, `save`), [`filters`] (`simulate`, `compare_methods`: the filters beside GraphSLAM), [`errors`].

use pyo3::prelude::*;

/// Rust's allocations in the extension (Python's own are untouched).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

mod arrays;
mod custom;
mod errors;
mod evaluate;
mod files;
mod filters;
mod gate;
mod geometry;
mod graph;
mod inertial;
mod pipeline;
mod smoother;
mod solve;
mod values;

/// `symbol('x', 17)`: GTSAM's key layout, the letter in the top 8 bits.
#[pyfunction]
fn symbol(letter: char, index: u64) -> PyResult<u64> {
    tether::graph::Key::symbol(letter, index)
        .map(|k| k.0)
        .map_err(|e| pyo3::exceptions::PyValueError::new_err(e.to_string()))
}

/// The key's name: `x17` for a symbol key, the number otherwise.
#[pyfunction]
fn key_name(key: u64) -> String {
    tether::graph::Key(key).to_string()
}

#[pymodule]
fn _tether(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add_class::<geometry::Rot2>()?;
    m.add_class::<geometry::Rot3>()?;
    m.add_class::<geometry::Pose2>()?;
    m.add_class::<geometry::Pose3>()?;
    m.add_class::<values::Values>()?;
    m.add_class::<graph::FactorGraph>()?;
    m.add_class::<solve::Options>()?;
    m.add_class::<solve::Summary>()?;
    m.add_class::<solve::Marginals>()?;
    m.add_class::<smoother::Smoother>()?;
    m.add_class::<smoother::UpdateReport>()?;
    m.add_class::<gate::ClosureGate>()?;
    m.add_class::<gate::GateReport>()?;
    m.add_function(wrap_pyfunction!(gate::innovation_distance, m)?)?;
    m.add_function(wrap_pyfunction!(symbol, m)?)?;
    m.add_function(wrap_pyfunction!(key_name, m)?)?;
    m.add_function(wrap_pyfunction!(solve::optimize, m)?)?;
    m.add_function(wrap_pyfunction!(files::load, m)?)?;
    m.add_function(wrap_pyfunction!(pipeline::optimize_file, m)?)?;
    m.add_function(wrap_pyfunction!(filters::simulate, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate::ate, m)?)?;
    m.add_function(wrap_pyfunction!(filters::compare_methods, m)?)?;
    m.add_class::<filters::Run>()?;
    m.add_class::<filters::MethodResult>()?;
    m.add_class::<pipeline::PipelineResult>()?;
    m.add_function(wrap_pyfunction!(files::save, m)?)?;
    m.add_class::<inertial::PreintegratedImu>()?;
    m.add_class::<inertial::FusedRun>()?;
    m.add_class::<inertial::InertialRun>()?;
    m.add_function(wrap_pyfunction!(inertial::fuse_inertial, m)?)?;
    m.add_function(wrap_pyfunction!(inertial::simulate_inertial, m)?)?;
    m.add("SolveError", py.get_type::<errors::SolveError>())?;
    m.add("LoadError", py.get_type::<errors::LoadError>())?;
    Ok(())
}
