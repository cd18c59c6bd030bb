//! `FactorGraph`: the built-in factors, added one at a time or in bulk from numpy arrays.
//!
//! A noise model is an information matrix `Ω` (numpy, `D × D`), or an object with an
//! `information` attribute and, for a robust one, a `kernel` string (`tether.noise`).
//! Every `Ω` is checked where it enters: finite, symmetric and positive definite.

use crate::arrays::{Stack, keys, matrix, square};
use crate::custom::{Callback, PythonFactor};
use crate::errors::graph_error;
use crate::geometry::{Pose2, Pose3};
use crate::values::{Values, pose3_of_row};
use nalgebra::SMatrix;
use numpy::{IntoPyArray, PyArray1, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use std::sync::Arc;
use tether::factors::{
    BearingFactor, BetweenSE2, BetweenSE3, PointInPoseSE2, PointInPoseSE3, PositionPriorSE2,
    PriorSE2, PriorSE3, RangeBearingFactor, ResidualConvention,
};
use tether::geometry::{SE2, SE3};
use tether::graph::{self, Factor, FactorId, Key, RobustKernel};
use tether::models::RangeBearing;

/// A factor graph of tether's built-in factors, and the variables it holds fixed.
#[pyclass(module = "tether")]
#[derive(Default)]
pub struct FactorGraph {
    pub graph: graph::FactorGraph,
    /// Variables the solvers hold at their values (a g2o file's `FIX` lines).
    #[pyo3(get, set)]
    pub fixed: Vec<u64>,
}

/// An information matrix and an optional robust kernel.
struct Noise<const D: usize> {
    information: SMatrix<f64, D, D>,
    kernel: Option<RobustKernel>,
}

fn kernel_of(text: &str) -> PyResult<RobustKernel> {
    text.parse()
        .map_err(|e| PyValueError::new_err(format!("`kernel`: {e}")))
}

/// `noise` as `Ω` (and a kernel): an array, or an object with `information` (and `kernel`).
fn noise<const D: usize>(noise: &Bound<'_, PyAny>) -> PyResult<Noise<D>> {
    if let Ok(information) = noise.getattr("information") {
        let kernel = match noise.getattr("kernel") {
            Ok(k) if !k.is_none() => Some(kernel_of(&k.extract::<String>()?)?),
            _ => None,
        };
        return Ok(Noise {
            information: matrix::<D, D>(&information, "noise.information")?,
            kernel,
        });
    }
    Ok(Noise {
        information: matrix::<D, D>(noise, "noise")?,
        kernel: None,
    })
}

/// `noise` of any size: `((D, Ω column-major), kernel)`.
#[allow(clippy::type_complexity)]
fn noise_any(noise: &Bound<'_, PyAny>) -> PyResult<((usize, Vec<f64>), Option<RobustKernel>)> {
    if let Ok(information) = noise.getattr("information") {
        let kernel = match noise.getattr("kernel") {
            Ok(k) if !k.is_none() => Some(kernel_of(&k.extract::<String>()?)?),
            _ => None,
        };
        return Ok((square(&information, "noise.information")?, kernel));
    }
    Ok((square(noise, "noise")?, None))
}

/// A Python callable as a factor's residual.
fn callback(function: &Bound<'_, PyAny>, vectorised: bool) -> PyResult<Arc<Callback>> {
    if !function.is_callable() {
        return Err(pyo3::exceptions::PyTypeError::new_err(format!(
            "`residual`: expected a function, got {}",
            crate::arrays::type_name(function)
        )));
    }
    let name = function
        .getattr("__name__")
        .and_then(|n| n.extract::<String>())
        .unwrap_or_else(|_| "residual".into());
    Ok(Arc::new(Callback {
        function: function.clone().unbind(),
        vectorised,
        name,
    }))
}

/// `"g2o"` or `"lie"`: the residual of the pose factors (and of a file's edges).
pub fn convention(residual: &str) -> PyResult<ResidualConvention> {
    match residual {
        "g2o" => Ok(ResidualConvention::G2o),
        "lie" => Ok(ResidualConvention::Lie),
        other => Err(PyValueError::new_err(format!(
            "`residual`: expected \"g2o\" or \"lie\", got {other:?}"
        ))),
    }
}

impl FactorGraph {
    /// Adds `factor` with `kernel`; the factor's id.
    fn push<F: Factor>(&mut self, factor: F, kernel: Option<RobustKernel>) -> PyResult<u64> {
        let id = self.graph.add(factor).map_err(graph_error)?;
        if kernel.is_some() {
            self.graph
                .set_factor_kernel(id, kernel)
                .map_err(graph_error)?;
        }
        Ok(id.0)
    }

    /// Adds `factor(i)` for `i < n` to a new graph first, so that a refused row adds nothing.
    fn push_all<F: Factor>(
        &mut self,
        py: Python<'_>,
        n: usize,
        kernel: Option<&str>,
        factor: impl Fn(usize) -> F,
    ) -> PyResult<Py<PyArray1<u64>>> {
        let kernel = kernel.map(kernel_of).transpose()?;
        let mut batch = graph::FactorGraph::new();
        for i in 0..n {
            let id = batch
                .add(factor(i))
                .map_err(|e| PyValueError::new_err(format!("row {i}: {}", graph_error(e))))?;
            if kernel.is_some() {
                batch.set_factor_kernel(id, kernel).map_err(graph_error)?;
            }
        }
        let ids: Vec<u64> = self
            .graph
            .append(batch)
            .into_iter()
            .map(|id| id.0)
            .collect();
        Ok(ids.into_pyarray(py).unbind())
    }
}

#[pymethods]
impl FactorGraph {
    #[new]
    fn new() -> Self {
        Self::default()
    }

    fn __len__(&self) -> usize {
        self.graph.len()
    }

    fn __repr__(&self) -> String {
        format!("FactorGraph({} factors)", self.graph.len())
    }

    /// A prior `Z` on pose `key`; the factor's id.
    #[pyo3(signature = (key, pose, noise, residual = "g2o"))]
    fn add_prior_pose2(
        &mut self,
        key: u64,
        pose: &Pose2,
        noise: &Bound<'_, PyAny>,
        residual: &str,
    ) -> PyResult<u64> {
        let n = self::noise::<3>(noise)?;
        self.push(
            PriorSE2::new(Key(key), pose.0, n.information, convention(residual)?),
            n.kernel,
        )
    }

    /// The measurement `Z` of pose `j` in the frame of pose `i` (odometry, loop closure).
    #[pyo3(signature = (i, j, pose, noise, residual = "g2o"))]
    fn add_between_pose2(
        &mut self,
        i: u64,
        j: u64,
        pose: &Pose2,
        noise: &Bound<'_, PyAny>,
        residual: &str,
    ) -> PyResult<u64> {
        let n = self::noise::<3>(noise)?;
        self.push(
            BetweenSE2::new(Key(i), Key(j), pose.0, n.information, convention(residual)?),
            n.kernel,
        )
    }

    /// A prior on an SE(3) pose; `Ω` over `(ρ, φ)`, translation first.
    #[pyo3(signature = (key, pose, noise, residual = "g2o"))]
    fn add_prior_pose3(
        &mut self,
        key: u64,
        pose: &Pose3,
        noise: &Bound<'_, PyAny>,
        residual: &str,
    ) -> PyResult<u64> {
        let n = self::noise::<6>(noise)?;
        self.push(
            PriorSE3::new(Key(key), pose.0, n.information, convention(residual)?),
            n.kernel,
        )
    }

    /// `Z` of SE(3) pose `j` in the frame of `i`; `Ω` over `(ρ, φ)`, translation first.
    #[pyo3(signature = (i, j, pose, noise, residual = "g2o"))]
    fn add_between_pose3(
        &mut self,
        i: u64,
        j: u64,
        pose: &Pose3,
        noise: &Bound<'_, PyAny>,
        residual: &str,
    ) -> PyResult<u64> {
        let n = self::noise::<6>(noise)?;
        self.push(
            BetweenSE3::new(Key(i), Key(j), pose.0, n.information, convention(residual)?),
            n.kernel,
        )
    }

    /// 2D point `point` measured at `measurement` (2,) in the frame of pose `pose` (g2o `EDGE_SE2_XY`).
    fn add_point_in_pose2(
        &mut self,
        pose: u64,
        point: u64,
        measurement: &Bound<'_, PyAny>,
        noise: &Bound<'_, PyAny>,
    ) -> PyResult<u64> {
        let n = self::noise::<2>(noise)?;
        let z = matrix::<2, 1>(measurement, "measurement")?;
        self.push(
            PointInPoseSE2::new(Key(pose), Key(point), z, n.information),
            n.kernel,
        )
    }

    /// 3D point `point` measured at `measurement` (3,) in the frame of pose `pose`.
    fn add_point_in_pose3(
        &mut self,
        pose: u64,
        point: u64,
        measurement: &Bound<'_, PyAny>,
        noise: &Bound<'_, PyAny>,
    ) -> PyResult<u64> {
        let n = self::noise::<3>(noise)?;
        let z = matrix::<3, 1>(measurement, "measurement")?;
        self.push(
            PointInPoseSE3::new(Key(pose), Key(point), z, SE3::identity(), n.information),
            n.kernel,
        )
    }

    /// The position `(x, y)` of pose `key` (a GPS-like fix on an SE(2) pose).
    fn add_position_prior2(
        &mut self,
        key: u64,
        position: &Bound<'_, PyAny>,
        noise: &Bound<'_, PyAny>,
    ) -> PyResult<u64> {
        let n = self::noise::<2>(noise)?;
        let z = matrix::<2, 1>(position, "position")?;
        self.push(PositionPriorSE2::new(Key(key), z, n.information), n.kernel)
    }

    /// Landmark `landmark` seen from pose `pose` at `range` and `bearing` (rad, from the
    /// heading); `Ω` over `(range, bearing)`.
    fn add_range_bearing(
        &mut self,
        pose: u64,
        landmark: u64,
        range: f64,
        bearing: f64,
        noise: &Bound<'_, PyAny>,
    ) -> PyResult<u64> {
        if !(range.is_finite() && bearing.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "range {range}, bearing {bearing}: not finite"
            )));
        }
        let n = self::noise::<2>(noise)?;
        self.push(
            RangeBearingFactor::new(
                Key(pose),
                Key(landmark),
                RangeBearing { range, bearing },
                n.information,
            ),
            n.kernel,
        )
    }

    /// Landmark `landmark` seen from pose `pose` at `bearing` (rad, from the heading), with
    /// scalar noise (a 1 × 1 information or a model of dimension 1).
    fn add_bearing(
        &mut self,
        pose: u64,
        landmark: u64,
        bearing: f64,
        noise: &Bound<'_, PyAny>,
    ) -> PyResult<u64> {
        if !bearing.is_finite() {
            return Err(PyValueError::new_err(format!(
                "bearing {bearing}: not finite"
            )));
        }
        let n = self::noise::<1>(noise)?;
        self.push(
            BearingFactor::new(Key(pose), Key(landmark), bearing, n.information[(0, 0)]),
            n.kernel,
        )
    }

    /// `N` SE(2) between factors at once: `i`, `j` (N,), `measurements` (N, 3) of
    /// `(x, y, θ)`, `information` (N, 3, 3) or one (3, 3) for all. All or none are added;
    /// returns the ids (N,).
    #[pyo3(signature = (i, j, measurements, information, residual = "g2o", kernel = None))]
    #[allow(clippy::too_many_arguments)]
    fn add_between_pose2_many(
        &mut self,
        py: Python<'_>,
        i: &Bound<'_, PyAny>,
        j: &Bound<'_, PyAny>,
        measurements: &Bound<'_, PyAny>,
        information: &Bound<'_, PyAny>,
        residual: &str,
        kernel: Option<&str>,
    ) -> PyResult<Py<PyArray1<u64>>> {
        let (is, js) = (keys(i, "i")?, keys(j, "j")?);
        same_length(&is, &js)?;
        let z = Stack::new(measurements, is.len(), 3, None, false, "measurements")?;
        let omega = Stack::new(information, is.len(), 3, Some(3), true, "information")?;
        let convention = convention(residual)?;
        self.push_all(py, is.len(), kernel, |r| {
            let v = z.row::<3, 1>(r);
            BetweenSE2::new(
                Key(is[r]),
                Key(js[r]),
                SE2::new(v.x, v.y, v.z),
                omega.row::<3, 3>(r),
                convention,
            )
        })
    }

    /// `N` SE(3) between factors at once: `measurements` (N, 7) of
    /// `(x, y, z, qx, qy, qz, qw)`, `information` (N, 6, 6) or (6, 6) over `(ρ, φ)`.
    #[pyo3(signature = (i, j, measurements, information, residual = "g2o", kernel = None))]
    #[allow(clippy::too_many_arguments)]
    fn add_between_pose3_many(
        &mut self,
        py: Python<'_>,
        i: &Bound<'_, PyAny>,
        j: &Bound<'_, PyAny>,
        measurements: &Bound<'_, PyAny>,
        information: &Bound<'_, PyAny>,
        residual: &str,
        kernel: Option<&str>,
    ) -> PyResult<Py<PyArray1<u64>>> {
        let (is, js) = (keys(i, "i")?, keys(j, "j")?);
        same_length(&is, &js)?;
        let z = Stack::new(measurements, is.len(), 7, None, false, "measurements")?;
        for r in 0..is.len() {
            if z.row::<7, 1>(r).fixed_rows::<4>(3).norm() < 1e-9 {
                return Err(PyValueError::new_err(format!(
                    "`measurements`: row {r} has a zero quaternion"
                )));
            }
        }
        let omega = Stack::new(information, is.len(), 6, Some(6), true, "information")?;
        let convention = convention(residual)?;
        self.push_all(py, is.len(), kernel, |r| {
            BetweenSE3::new(
                Key(is[r]),
                Key(js[r]),
                pose3_of_row(&z.row::<7, 1>(r)),
                omega.row::<6, 6>(r),
                convention,
            )
        })
    }

    /// A factor whose residual is the Python function `residual(values) -> (D,)`, called with
    /// the list of the factors' values (`Pose2`, `Pose3`, numpy points) in `keys`' order;
    /// Jacobians by central differences. `noise` is `D × D`.
    fn add_custom(
        &mut self,
        keys: Vec<u64>,
        residual: &Bound<'_, PyAny>,
        noise: &Bound<'_, PyAny>,
    ) -> PyResult<u64> {
        let callback = callback(residual, false)?;
        let (information, kernel) = noise_any(noise)?;
        let factor = PythonFactor {
            keys: keys.into_iter().map(Key).collect(),
            dim: information.0,
            information: information.1,
            callback,
            row: 0,
        };
        self.push(factor, kernel)
    }

    /// `N` factors of one vectorised residual `residual(arrays, rows) -> (n, D)`, called for
    /// `n` of them with one `(n, w)` array per key slot (rows `(x, y, θ)` for `Pose2`,
    /// `(x, y, z, qx, qy, qz, qw)` for `Pose3`, coordinates for points) and `rows` (n,), their
    /// rows in this batch (to index their measurements): `keys` (N, K), `information`
    /// (N, D, D) or (D, D). A linearisation calls it `1 + 2 Σ dᵢ` times for all of them at
    /// once. All or none are added.
    #[pyo3(signature = (keys, residual, information, kernel = None))]
    fn add_custom_many(
        &mut self,
        py: Python<'_>,
        keys: &Bound<'_, PyAny>,
        residual: &Bound<'_, PyAny>,
        information: &Bound<'_, PyAny>,
        kernel: Option<&str>,
    ) -> PyResult<Py<PyArray1<u64>>> {
        let callback = callback(residual, true)?;
        let table = crate::arrays::f64_array(keys, "keys")?;
        let (n, arity) = match table.shape() {
            [n, k] if *k > 0 => (*n, *k),
            shape => {
                return Err(PyValueError::new_err(format!(
                    "`keys`: expected shape (N, K), got {shape:?}"
                )));
            }
        };
        let flat = crate::arrays::keys(&keys.call_method0("ravel")?, "keys")?;
        let info = crate::arrays::f64_array(information, "information")?;
        let d = info.shape().last().copied().unwrap_or(0);
        let blocks: Vec<Vec<f64>> = match info.shape() {
            [a, b] if a == b => vec![crate::arrays::square(information, "information")?.1],
            [m, a, b] if a == b && *m == n => {
                crate::arrays::check_finite(&info, "information")?;
                let view = info.as_array();
                (0..n)
                    .map(|i| (0..d * d).map(|k| view[&[i, k % d, k / d][..]]).collect())
                    .collect()
            }
            shape => {
                return Err(PyValueError::new_err(format!(
                    "`information`: expected shape ({n}, D, D) or (D, D), got {shape:?}"
                )));
            }
        };
        self.push_all(py, n, kernel, |i| PythonFactor {
            keys: flat[i * arity..(i + 1) * arity]
                .iter()
                .map(|&k| Key(k))
                .collect(),
            dim: d,
            information: blocks[if blocks.len() == 1 { 0 } else { i }].clone(),
            callback: callback.clone(),
            row: i,
        })
    }

    /// Removes factor `id`; a `KeyError` if there is none.
    fn remove(&mut self, id: u64) -> PyResult<()> {
        self.graph.remove(FactorId(id)).map_err(graph_error)
    }

    /// Sets factor `id`'s robust kernel (`"huber:1.345"`, `"dcs:1"`, …; `None`: none).
    #[pyo3(signature = (id, kernel))]
    fn set_kernel(&mut self, id: u64, kernel: Option<&str>) -> PyResult<()> {
        let kernel = kernel.map(kernel_of).transpose()?;
        self.graph
            .set_factor_kernel(FactorId(id), kernel)
            .map_err(graph_error)
    }

    /// The ids of the factors, in the graph's order.
    fn ids<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u64>> {
        self.graph
            .ids()
            .map(|id| id.0)
            .collect::<Vec<_>>()
            .into_pyarray(py)
    }

    /// `Σ rᵀ Ω r` at `values` (robust kernels applied), g2o's chi2.
    fn chi2(&self, values: &Values) -> PyResult<f64> {
        self.graph
            .chi2(&values.0)
            .map_err(|e| PyValueError::new_err(e.to_string()))
    }

    /// GTSAM's `error`: half the chi2.
    fn error(&self, values: &Values) -> PyResult<f64> {
        Ok(self.chi2(values)? / 2.0)
    }
}

fn same_length(i: &[u64], j: &[u64]) -> PyResult<()> {
    if i.len() == j.len() {
        return Ok(());
    }
    Err(PyValueError::new_err(format!(
        "`i` has {} keys and `j` {}",
        i.len(),
        j.len()
    )))
}
