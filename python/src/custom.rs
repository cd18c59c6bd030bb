//! Factors whose residual is written in Python, with central-difference Jacobians.
//!
//! One at a time, `residual(values) -> (D,)` gets the factor's values (`Pose2`, `Pose3`,
//! numpy points). Vectorised, `residual(arrays, rows) -> (n, D)` gets one `(n, w)` array per
//! key slot for `n` factors of the batch it was added with, and `rows` (n,), those factors'
//! rows in that batch (to index their measurements) — `(x, y, θ)` for `Pose2`,
//! `(x, y, z, qx, qy, qz, qw)` (`qw ≥ 0`) for `Pose3`, the coordinates for points — so a linearisation
//! of the block costs `1 + 2 Σ dᵢ` Python calls whatever `N` (`dᵢ` the slots' tangent sizes).
//! The Jacobian column `k` of slot `s` is `(r(x_s ⊞ h eₖ) − r(x_s ⊞ −h eₖ)) / 2h`, `h = 1e-6`,
//! the library's numeric Jacobian.

use crate::values::{pose3_row, to_python};
use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods, ToPyArray};
use pyo3::prelude::*;
use pyo3::types::PyList;
use std::sync::Arc;
use tether::graph::{Factor, FactorError, Key, Variable};

/// Step of the central differences, as the library's `numeric_jacobian`.
const STEP: f64 = 1e-6;

/// The Python function of one or many factors.
pub struct Callback {
    pub function: Py<PyAny>,
    /// Whether it takes `(N, w)` arrays per slot and returns `(N, D)`.
    pub vectorised: bool,
    /// The function's `__name__`, for messages.
    pub name: String,
}

/// A factor whose residual is a Python function.
pub struct PythonFactor {
    pub keys: Vec<Key>,
    pub dim: usize,
    /// `Ω`, column-major.
    pub information: Vec<f64>,
    pub callback: Arc<Callback>,
    /// The factor's row in the batch of a vectorised callback (0 for a single factor).
    pub row: usize,
}

/// A variable's row: `(x, y, θ)`, `(x, y, z, qx, qy, qz, qw)` or its coordinates.
fn row(v: &Variable) -> Vec<f64> {
    match v {
        Variable::Pose2(p) => vec![p.t.x, p.t.y, p.theta],
        Variable::Pose3(p) => pose3_row(p).to_vec(),
        Variable::Point2(p) => p.as_slice().to_vec(),
        Variable::Point3(p) => p.as_slice().to_vec(),
        Variable::Vector(v) => v.as_slice().to_vec(),
    }
}

impl Callback {
    fn failed(&self, what: impl std::fmt::Display) -> FactorError {
        FactorError::Failed(format!("Python factor `{}`: {what}", self.name))
    }

    /// `r` of `n` factors whose slot `s` variables are `slots[s]` (each of length `n`),
    /// written back to back into `out` (`n × dim`).
    fn evaluate(
        &self,
        py: Python<'_>,
        slots: &[Vec<Variable>],
        rows: &[usize],
        dim: usize,
        out: &mut [f64],
    ) -> Result<(), FactorError> {
        let n = slots.first().map_or(0, Vec::len);
        let arguments = PyList::empty(py);
        for (s, vars) in slots.iter().enumerate() {
            if self.vectorised {
                let width = row(&vars[0]).len();
                let mut data = Vec::with_capacity(n * width);
                for v in vars {
                    if v.kind() != vars[0].kind() {
                        return Err(self.failed(format!(
                            "slot {s} mixes a {:?} and a {:?}",
                            vars[0].kind(),
                            v.kind()
                        )));
                    }
                    data.extend(row(v));
                }
                let array = data
                    .to_pyarray(py)
                    .reshape([n, width])
                    .map_err(|e| self.failed(e))?;
                arguments.append(array).map_err(|e| self.failed(e))?;
            } else {
                let value = to_python(py, &vars[0]).map_err(|e| self.failed(e))?;
                arguments.append(value).map_err(|e| self.failed(e))?;
            }
        }
        let function = self.function.bind(py);
        let result = if self.vectorised {
            let rows: Vec<i64> = rows.iter().map(|&r| r as i64).collect();
            function.call1((arguments, rows.to_pyarray(py)))
        } else {
            function.call1((arguments,))
        }
        .map_err(|e| self.failed(e))?;
        let numpy = py.import("numpy").map_err(|e| self.failed(e))?;
        let array = numpy
            .call_method1(
                "asarray",
                (
                    result,
                    numpy.getattr("float64").map_err(|e| self.failed(e))?,
                ),
            )
            .map_err(|e| self.failed(e))?;
        let array = array
            .cast::<PyArrayDyn<f64>>()
            .map_err(|e| self.failed(e))?
            .readonly();
        let expected: Vec<usize> = if self.vectorised {
            vec![n, dim]
        } else {
            vec![dim]
        };
        if array.shape() != expected.as_slice() {
            return Err(self.failed(format!(
                "returned shape {:?}, expected {:?}",
                array.shape(),
                expected
            )));
        }
        for (o, v) in out.iter_mut().zip(array.as_array().iter()) {
            *o = *v;
        }
        if out.iter().any(|v| !v.is_finite()) {
            return Err(FactorError::NonFinite);
        }
        Ok(())
    }
}

impl PythonFactor {
    /// Residuals (and, with `jacobians`, their central-difference Jacobians) of `factors`,
    /// which share one callback, laid out back to back.
    fn run(
        factors: &[PythonFactor],
        variables: &[Variable],
        var_indices: &[usize],
        residuals: &mut [f64],
        jacobians: Option<&mut [f64]>,
    ) -> Result<(), FactorError> {
        let first = &factors[0];
        let (arity, d, n) = (first.keys.len(), first.dim, factors.len());
        let mut slots: Vec<Vec<Variable>> = (0..arity)
            .map(|s| {
                (0..n)
                    .map(|i| variables[var_indices[i * arity + s]])
                    .collect()
            })
            .collect();
        let rows: Vec<usize> = factors.iter().map(|f| f.row).collect();
        Python::attach(|py| {
            first.callback.evaluate(py, &slots, &rows, d, residuals)?;
            let Some(jacobians) = jacobians else {
                return Ok(());
            };
            let dims: Vec<usize> = slots.iter().map(|v| v[0].dim()).collect();
            let cols: usize = dims.iter().sum();
            let (mut plus, mut minus) = (vec![0.0; n * d], vec![0.0; n * d]);
            let mut col = 0;
            for s in 0..arity {
                let original = slots[s].clone();
                for k in 0..dims[s] {
                    let mut delta = vec![0.0; dims[s]];
                    for (sign, out) in [(1.0, &mut plus), (-1.0, &mut minus)] {
                        delta[k] = sign * STEP;
                        for (slot, v) in slots[s].iter_mut().zip(&original) {
                            *slot = v.retract(&delta);
                        }
                        first.callback.evaluate(py, &slots, &rows, d, out)?;
                    }
                    for i in 0..n {
                        for r in 0..d {
                            jacobians[i * d * cols + col * d + r] =
                                (plus[i * d + r] - minus[i * d + r]) / (2.0 * STEP);
                        }
                    }
                    col += 1;
                }
                slots[s] = original;
            }
            if jacobians.iter().any(|v| !v.is_finite()) {
                return Err(FactorError::NonFinite);
            }
            Ok(())
        })
    }

    /// Runs of consecutive factors with the same vectorised callback, arity and dimension
    /// (every other factor alone): `(start, end)` in `factors`, with their offsets.
    fn runs(factors: &[PythonFactor]) -> Vec<std::ops::Range<usize>> {
        let mut runs = Vec::new();
        let mut start = 0;
        for i in 1..=factors.len() {
            let same = i < factors.len()
                && factors[i].callback.vectorised
                && Arc::ptr_eq(&factors[i].callback, &factors[start].callback)
                && factors[i].keys.len() == factors[start].keys.len()
                && factors[i].dim == factors[start].dim;
            if !same {
                runs.push(start..i);
                start = i;
            }
        }
        runs
    }

    /// [`Factor::linearize_many`] and [`Factor::residual_many`] over [`runs`](Self::runs).
    fn many(
        factors: &[Self],
        variables: &[Variable],
        var_indices: &[usize],
        residuals: &mut [f64],
        mut jacobians: Option<&mut [f64]>,
    ) -> Result<(), (usize, FactorError)> {
        let (mut vi, mut ri, mut ji) = (0, 0, 0);
        for run in Self::runs(factors) {
            let group = &factors[run.clone()];
            let arity = group[0].keys.len();
            let d = group[0].dim;
            let indices = &var_indices[vi..vi + arity * group.len()];
            let cols: usize = indices[..arity].iter().map(|&i| variables[i].dim()).sum();
            let rows = d * group.len();
            let jac = jacobians
                .as_deref_mut()
                .map(|j| &mut j[ji..ji + rows * cols]);
            Self::run(
                group,
                variables,
                indices,
                &mut residuals[ri..ri + rows],
                jac,
            )
            .map_err(|e| (run.start, e))?;
            vi += arity * group.len();
            ri += rows;
            ji += rows * cols;
        }
        Ok(())
    }
}

impl Factor for PythonFactor {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        self.dim
    }
    fn information(&self) -> &[f64] {
        &self.information
    }
    fn type_name(&self) -> &'static str {
        "PythonFactor"
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        let slots: Vec<Vec<Variable>> = vars.iter().map(|v| vec![*v]).collect();
        Python::attach(|py| self.callback.evaluate(py, &slots, &[self.row], self.dim, r))
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        let indices: Vec<usize> = (0..vars.len()).collect();
        Self::run(
            std::slice::from_ref(self),
            vars,
            &indices,
            r,
            Some(jacobian),
        )
    }
    fn linearize_many(
        factors: &[Self],
        variables: &[Variable],
        var_indices: &[usize],
        residuals: &mut [f64],
        jacobians: &mut [f64],
        _scratch: &mut Vec<Variable>,
    ) -> Result<(), (usize, FactorError)> {
        Self::many(factors, variables, var_indices, residuals, Some(jacobians))
    }
    fn residual_many(
        factors: &[Self],
        variables: &[Variable],
        var_indices: &[usize],
        residuals: &mut [f64],
        _scratch: &mut Vec<Variable>,
    ) -> Result<(), (usize, FactorError)> {
        Self::many(factors, variables, var_indices, residuals, None)
    }
}
