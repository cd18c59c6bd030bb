//! `Values`: the variables' values by key, with bulk access as numpy tables.

use crate::arrays::{Stack, matrix};
use crate::errors::key_error;
use crate::geometry::{Pose2, Pose3};
use nalgebra::Vector3;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use tether::geometry::{SE2, SE3};
use tether::graph::{self, Key, Variable};

/// `(keys (N,), rows (N, width))`.
type KeyedTable<'py> = (Bound<'py, PyArray1<u64>>, Bound<'py, PyArray2<f64>>);

/// The variables' values: `Pose2`, `Pose3`, and points as numpy vectors of 2 or 3.
#[pyclass(module = "tether")]
#[derive(Clone, Default)]
pub struct Values(pub graph::Values);

/// A Python value as a variable: a `Pose2`, a `Pose3` or a point of 2 or 3 coordinates.
fn variable(value: &Bound<'_, PyAny>) -> PyResult<Variable> {
    if let Ok(p) = value.cast::<Pose2>() {
        return Ok(Variable::Pose2(p.get().0));
    }
    if let Ok(p) = value.cast::<Pose3>() {
        return Ok(Variable::Pose3(p.get().0));
    }
    let array = crate::arrays::f64_array(value, "value").map_err(|_| {
        PyTypeError::new_err(format!(
            "`value`: expected a Pose2, a Pose3 or a point (2 or 3 numbers), got {}",
            crate::arrays::type_name(value)
        ))
    })?;
    match array.len() {
        2 => Ok(Variable::Point2(matrix::<2, 1>(value, "value")?)),
        3 => Ok(Variable::Point3(matrix::<3, 1>(value, "value")?)),
        n => Err(PyValueError::new_err(format!(
            "`value`: a point has 2 or 3 coordinates, got {n}"
        ))),
    }
}

/// A variable as a Python object.
pub fn to_python(py: Python<'_>, v: &Variable) -> PyResult<Py<PyAny>> {
    Ok(match v {
        Variable::Pose2(p) => Py::new(py, Pose2(*p))?.into_any(),
        Variable::Pose3(p) => Py::new(py, Pose3(*p))?.into_any(),
        Variable::Point2(p) => p.as_slice().to_vec().into_pyarray(py).into_any().unbind(),
        Variable::Point3(p) => p.as_slice().to_vec().into_pyarray(py).into_any().unbind(),
        Variable::Vector(v) => v.as_slice().to_vec().into_pyarray(py).into_any().unbind(),
    })
}

#[pymethods]
impl Values {
    #[new]
    fn new() -> Self {
        Self::default()
    }

    /// Adds `key`'s value; a `KeyError` if it has one (use `update`).
    fn insert(&mut self, key: u64, value: &Bound<'_, PyAny>) -> PyResult<()> {
        if self.0.contains(Key(key)) {
            return Err(key_error(key, "already has a value (use update)"));
        }
        self.0.insert(Key(key), variable(value)?);
        Ok(())
    }

    /// Replaces `key`'s value by one of the same kind; a `KeyError` if it has none.
    fn update(&mut self, key: u64, value: &Bound<'_, PyAny>) -> PyResult<()> {
        let new = variable(value)?;
        match self.0.get(Key(key)) {
            None => Err(key_error(key, "has no value (use insert)")),
            Some(old) if old.kind() != new.kind() => Err(PyTypeError::new_err(format!(
                "key {}: is a {:?}, not a {:?}",
                Key(key),
                old.kind(),
                new.kind()
            ))),
            Some(_) => {
                self.0.insert(Key(key), new);
                Ok(())
            }
        }
    }

    /// `key`'s value; a `KeyError` if it has none.
    fn at(&self, py: Python<'_>, key: u64) -> PyResult<Py<PyAny>> {
        match self.0.get(Key(key)) {
            Some(v) => to_python(py, v),
            None => Err(key_error(key, "has no value")),
        }
    }

    fn __getitem__(&self, py: Python<'_>, key: u64) -> PyResult<Py<PyAny>> {
        self.at(py, key)
    }
    fn __contains__(&self, key: u64) -> bool {
        self.0.contains(Key(key))
    }
    fn __len__(&self) -> usize {
        self.0.len()
    }
    fn exists(&self, key: u64) -> bool {
        self.0.contains(Key(key))
    }

    /// The keys in insertion order, `uint64`.
    fn keys<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u64>> {
        self.0
            .keys()
            .iter()
            .map(|k| k.0)
            .collect::<Vec<_>>()
            .into_pyarray(py)
    }

    /// Inserts `N` SE(2) poses from `keys (N,)` and `poses (N, 3)` of `(x, y, θ)`.
    fn insert_poses2(&mut self, keys: &Bound<'_, PyAny>, poses: &Bound<'_, PyAny>) -> PyResult<()> {
        let ks = crate::arrays::keys(keys, "keys")?;
        let table = Stack::new(poses, ks.len(), 3, None, false, "poses")?;
        self.insert_all(&ks, |i| {
            let v = table.row::<3, 1>(i);
            Variable::Pose2(SE2::new(v.x, v.y, v.z))
        })
    }

    /// Inserts `N` SE(3) poses from `keys (N,)` and `poses (N, 7)` of
    /// `(x, y, z, qx, qy, qz, qw)` (g2o's and TUM's order; quaternions normalised).
    fn insert_poses3(&mut self, keys: &Bound<'_, PyAny>, poses: &Bound<'_, PyAny>) -> PyResult<()> {
        let ks = crate::arrays::keys(keys, "keys")?;
        let table = Stack::new(poses, ks.len(), 7, None, false, "poses")?;
        for i in 0..ks.len() {
            let v = table.row::<7, 1>(i);
            if v.fixed_rows::<4>(3).norm() < 1e-9 {
                return Err(PyValueError::new_err(format!(
                    "`poses`: row {i} has a zero quaternion"
                )));
            }
        }
        self.insert_all(&ks, |i| {
            Variable::Pose3(pose3_of_row(&table.row::<7, 1>(i)))
        })
    }

    /// Inserts `N` points from `keys (N,)` and `points (N, 2)` or `(N, 3)`.
    fn insert_points(
        &mut self,
        keys: &Bound<'_, PyAny>,
        points: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        let ks = crate::arrays::keys(keys, "keys")?;
        let array = crate::arrays::f64_array(points, "points")?;
        let dim = array.shape().get(1).copied().unwrap_or(0);
        if dim == 2 {
            let table = Stack::new(points, ks.len(), 2, None, false, "points")?;
            self.insert_all(&ks, |i| Variable::Point2(table.row::<2, 1>(i)))
        } else {
            let table = Stack::new(points, ks.len(), 3, None, false, "points")?;
            self.insert_all(&ks, |i| Variable::Point3(table.row::<3, 1>(i)))
        }
    }

    /// The SE(2) poses in key order of insertion: `(keys (N,), poses (N, 3))` of `(x, y, θ)`.
    fn poses2<'py>(&self, py: Python<'py>) -> PyResult<KeyedTable<'py>> {
        self.table(py, 3, |v, row| {
            let p = v.as_pose2()?;
            row.copy_from_slice(&[p.t.x, p.t.y, p.theta]);
            Some(())
        })
    }

    /// The SE(3) poses: `(keys (N,), poses (N, 7))` of `(x, y, z, qx, qy, qz, qw)`, `qw ≥ 0`.
    fn poses3<'py>(&self, py: Python<'py>) -> PyResult<KeyedTable<'py>> {
        self.table(py, 7, |v, row| {
            row.copy_from_slice(&pose3_row(v.as_pose3()?));
            Some(())
        })
    }

    /// The 2D points: `(keys (N,), points (N, 2))`.
    fn points2<'py>(&self, py: Python<'py>) -> PyResult<KeyedTable<'py>> {
        self.table(py, 2, |v, row| {
            row.copy_from_slice(v.as_point2()?.as_slice());
            Some(())
        })
    }

    /// The 3D points: `(keys (N,), points (N, 3))`.
    fn points3<'py>(&self, py: Python<'py>) -> PyResult<KeyedTable<'py>> {
        self.table(py, 3, |v, row| {
            row.copy_from_slice(v.as_point3()?.as_slice());
            Some(())
        })
    }

    fn __repr__(&self) -> String {
        format!("Values({} variables)", self.0.len())
    }
}

/// The row `(x, y, z, qx, qy, qz, qw)` of an SE(3) pose, `qw ≥ 0`.
pub fn pose3_row(p: &SE3) -> [f64; 7] {
    let [qx, qy, qz, qw] = crate::geometry::quaternion_xyzw(&p.rotation);
    let t = p.translation;
    [t.x, t.y, t.z, qx, qy, qz, qw]
}

/// The SE(3) pose of a row `(x, y, z, qx, qy, qz, qw)`.
pub fn pose3_of_row(v: &nalgebra::SVector<f64, 7>) -> SE3 {
    let q = nalgebra::Quaternion::new(v[6], v[3], v[4], v[5]);
    SE3::new(
        nalgebra::UnitQuaternion::from_quaternion(q),
        Vector3::new(v[0], v[1], v[2]),
    )
}

impl Values {
    /// Inserts every `(keys[i], value(i))`, or none when a key is repeated or has a value.
    fn insert_all(&mut self, ks: &[u64], value: impl Fn(usize) -> Variable) -> PyResult<()> {
        let mut seen = std::collections::HashSet::with_capacity(ks.len());
        for &k in ks {
            if self.0.contains(Key(k)) || !seen.insert(k) {
                return Err(key_error(k, "already has a value (nothing was inserted)"));
            }
        }
        for (i, &k) in ks.iter().enumerate() {
            self.0.insert(Key(k), value(i));
        }
        Ok(())
    }

    /// The variables `row` accepts, as `(keys, (N, width))`.
    fn table<'py>(
        &self,
        py: Python<'py>,
        width: usize,
        row: impl Fn(&Variable, &mut [f64]) -> Option<()>,
    ) -> PyResult<KeyedTable<'py>> {
        let mut ks = Vec::new();
        let mut data = Vec::new();
        let mut scratch = vec![0.0; width];
        for (k, v) in self.0.iter() {
            if row(v, &mut scratch).is_some() {
                ks.push(k.0);
                data.extend_from_slice(&scratch);
            }
        }
        let n = ks.len();
        let table = data.into_pyarray(py).reshape([n, width])?;
        Ok((ks.into_pyarray(py), table))
    }
}
