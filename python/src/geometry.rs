//! `Rot2`, `Rot3`, `Pose2` and `Pose3`: tether's SO(2), SO(3), SE(2) and SE(3) with GTSAM's
//! operations.
//!
//! Tangent vectors are tether's (and g2o's): `(x, y, θ)` on SE(2) and `(ρ, φ)` — translation
//! first, then rotation — on SE(3), where GTSAM's `Pose3.Logmap` puts the rotation first.

use crate::arrays::matrix;
use nalgebra::{Matrix2, Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector2, Vector3, Vector6};
use numpy::{IntoPyArray, PyArray1, PyArray2, ToPyArray};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use tether::geometry::{SE2, SE3, wrap_angle};

/// A rigid motion in the plane, `(x, y, θ)`.
#[pyclass(module = "tether", frozen, from_py_object)]
#[derive(Clone, Copy)]
pub struct Pose2(pub SE2);

#[pymethods]
impl Pose2 {
    #[new]
    #[pyo3(signature = (x = 0.0, y = 0.0, theta = 0.0))]
    fn new(x: f64, y: f64, theta: f64) -> PyResult<Self> {
        if !(x.is_finite() && y.is_finite() && theta.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "Pose2({x}, {y}, {theta}): not finite"
            )));
        }
        Ok(Self(SE2::new(x, y, theta)))
    }

    /// The pose of homogeneous matrix `[[R, t], [0, 1]]` (3 × 3).
    #[staticmethod]
    fn from_matrix(m: &Bound<'_, PyAny>) -> PyResult<Self> {
        let m = matrix::<3, 3>(m, "m")?;
        Ok(Self(SE2::new(
            m[(0, 2)],
            m[(1, 2)],
            m[(1, 0)].atan2(m[(0, 0)]),
        )))
    }

    /// `Exp(ξ)` of a tangent vector `ξ = (x, y, θ)` (GTSAM's `Expmap`).
    #[staticmethod]
    fn exp(xi: &Bound<'_, PyAny>) -> PyResult<Self> {
        Ok(Self(SE2::exp(&matrix::<3, 1>(xi, "xi")?)))
    }

    #[getter]
    fn x(&self) -> f64 {
        self.0.t.x
    }
    #[getter]
    fn y(&self) -> f64 {
        self.0.t.y
    }
    #[getter]
    fn theta(&self) -> f64 {
        self.0.theta
    }

    /// `(x, y, θ)`.
    fn vector<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.0.to_vector().as_slice().to_pyarray(py)
    }
    /// `t`, shape (2,).
    fn translation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.0.t.as_slice().to_pyarray(py)
    }
    /// The heading as a `Rot2`.
    fn rotation(&self) -> Rot2 {
        Rot2(self.0.theta)
    }
    /// The homogeneous 3 × 3 matrix.
    fn matrix<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let r = self.0.rotation();
        let m = Matrix3::new(
            r[(0, 0)],
            r[(0, 1)],
            self.0.t.x,
            r[(1, 0)],
            r[(1, 1)],
            self.0.t.y,
            0.0,
            0.0,
            1.0,
        );
        m.to_pyarray(py)
    }
    /// `self ∘ other`.
    fn compose(&self, other: &Pose2) -> Pose2 {
        Pose2(self.0.compose(&other.0))
    }
    fn __mul__(&self, other: &Pose2) -> Pose2 {
        self.compose(other)
    }
    fn inverse(&self) -> Pose2 {
        Pose2(self.0.inverse())
    }
    /// `self⁻¹ ∘ other`: `other` in the frame of `self`.
    fn between(&self, other: &Pose2) -> Pose2 {
        Pose2(self.0.between(&other.0))
    }
    /// `R p + t` (GTSAM's `transformFrom`).
    fn transform_from<'py>(
        &self,
        py: Python<'py>,
        point: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let p: Vector2<f64> = matrix::<2, 1>(point, "point")?;
        Ok(self.0.act(&p).as_slice().to_pyarray(py))
    }
    /// `Log(self)`, shape (3,) (GTSAM's `Logmap`).
    fn log<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.0.log().as_slice().to_pyarray(py)
    }
    fn __eq__(&self, other: &Pose2) -> bool {
        self.0 == other.0
    }
    fn __repr__(&self) -> String {
        format!(
            "Pose2(x={}, y={}, theta={})",
            self.0.t.x, self.0.t.y, self.0.theta
        )
    }
}

/// A rigid motion in space: a rotation (a unit quaternion) and a translation.
#[pyclass(module = "tether", frozen, from_py_object)]
#[derive(Clone, Copy)]
pub struct Pose3(pub SE3);

/// `(qx, qy, qz, qw)` of `q` with `qw ≥ 0` (g2o's and TUM's order and sign).
pub fn quaternion_xyzw(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    [s * q.i, s * q.j, s * q.k, s * q.w]
}

/// The rotation of `(qx, qy, qz, qw)` (normalised), refused when it is zero.
fn unit_quaternion(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<UnitQuaternion<f64>> {
    let q = matrix::<4, 1>(obj, name)?;
    if q.norm() < 1e-9 {
        return Err(PyValueError::new_err(format!("`{name}`: zero")));
    }
    Ok(UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        q[3], q[0], q[1], q[2],
    )))
}

/// The unit quaternion of a rotation matrix, refused when `R` is not one to 1e-6.
fn rotation_of(m: Matrix3<f64>) -> PyResult<UnitQuaternion<f64>> {
    let orthogonality = (m.transpose() * m - Matrix3::identity()).abs().max();
    if orthogonality > 1e-6 || m.determinant() <= 0.0 {
        return Err(PyValueError::new_err(format!(
            "`rotation`: not a rotation matrix (|RᵀR − I| = {orthogonality:.1e}, det = {:.6})",
            m.determinant()
        )));
    }
    Ok(UnitQuaternion::from_rotation_matrix(
        &Rotation3::from_matrix_unchecked(m),
    ))
}

#[pymethods]
impl Pose3 {
    /// `Pose3(rotation=I, translation=0)`: a 3 × 3 rotation matrix and a 3-vector.
    #[new]
    #[pyo3(signature = (rotation = None, translation = None))]
    fn new(
        rotation: Option<&Bound<'_, PyAny>>,
        translation: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let r = match rotation {
            Some(r) => rotation_of(matrix::<3, 3>(r, "rotation")?)?,
            None => UnitQuaternion::identity(),
        };
        let t = match translation {
            Some(t) => matrix::<3, 1>(t, "translation")?,
            None => Vector3::zeros(),
        };
        Ok(Self(SE3::new(r, t)))
    }

    /// The pose of quaternion `(qx, qy, qz, qw)` (normalised) and translation.
    #[staticmethod]
    fn from_quaternion(
        quaternion: &Bound<'_, PyAny>,
        translation: &Bound<'_, PyAny>,
    ) -> PyResult<Self> {
        Ok(Self(SE3::new(
            unit_quaternion(quaternion, "quaternion")?,
            matrix::<3, 1>(translation, "translation")?,
        )))
    }

    /// The pose of homogeneous matrix `[[R, t], [0, 1]]` (4 × 4).
    #[staticmethod]
    fn from_matrix(m: &Bound<'_, PyAny>) -> PyResult<Self> {
        let m: Matrix4<f64> = matrix::<4, 4>(m, "m")?;
        let r = rotation_of(m.fixed_view::<3, 3>(0, 0).into_owned())?;
        Ok(Self(SE3::new(r, m.fixed_view::<3, 1>(0, 3).into_owned())))
    }

    /// `Exp(ξ)` of `ξ = (ρ, φ)`, translation part first.
    #[staticmethod]
    fn exp(xi: &Bound<'_, PyAny>) -> PyResult<Self> {
        let xi: Vector6<f64> = matrix::<6, 1>(xi, "xi")?;
        Ok(Self(SE3::exp(&xi)))
    }

    /// The rotation as a `Rot3`.
    fn rotation(&self) -> Rot3 {
        Rot3(self.0.rotation)
    }
    /// `(qx, qy, qz, qw)`, `qw ≥ 0`.
    fn quaternion<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        quaternion_xyzw(&self.0.rotation).to_vec().into_pyarray(py)
    }
    /// `t`, shape (3,).
    fn translation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.0.translation.as_slice().to_pyarray(py)
    }
    /// The homogeneous 4 × 4 matrix.
    fn matrix<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&self.0.rotation_matrix());
        m.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&self.0.translation);
        m.to_pyarray(py)
    }
    fn compose(&self, other: &Pose3) -> Pose3 {
        Pose3(self.0.compose(&other.0))
    }
    fn __mul__(&self, other: &Pose3) -> Pose3 {
        self.compose(other)
    }
    fn inverse(&self) -> Pose3 {
        Pose3(self.0.inverse())
    }
    /// `self⁻¹ ∘ other`.
    fn between(&self, other: &Pose3) -> Pose3 {
        Pose3(self.0.between(&other.0))
    }
    /// `R p + t`.
    fn transform_from<'py>(
        &self,
        py: Python<'py>,
        point: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let p = matrix::<3, 1>(point, "point")?;
        Ok(self.0.act(&p).as_slice().to_pyarray(py))
    }
    /// `Log(self) = (ρ, φ)`, shape (6,).
    fn log<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.0.log().as_slice().to_pyarray(py)
    }
    fn __eq__(&self, other: &Pose3) -> bool {
        self.0 == other.0
    }
    fn __repr__(&self) -> String {
        let t = self.0.translation;
        let q = self.0.rotation.quaternion();
        format!(
            "Pose3(t=[{}, {}, {}], q=[{}, {}, {}, {}])",
            t.x, t.y, t.z, q.i, q.j, q.k, q.w
        )
    }
}

/// A rotation in the plane, by its angle in (−π, π].
#[pyclass(module = "tether", frozen, from_py_object)]
#[derive(Clone, Copy)]
pub struct Rot2(pub f64);

#[pymethods]
impl Rot2 {
    #[new]
    #[pyo3(signature = (theta = 0.0))]
    fn new(theta: f64) -> PyResult<Self> {
        if !theta.is_finite() {
            return Err(PyValueError::new_err(format!("Rot2({theta}): not finite")));
        }
        Ok(Self(wrap_angle(theta)))
    }
    #[staticmethod]
    fn from_degrees(degrees: f64) -> PyResult<Self> {
        Self::new(degrees.to_radians())
    }
    /// `Exp(θ)` (GTSAM's `Expmap`).
    #[staticmethod]
    fn exp(theta: f64) -> PyResult<Self> {
        Self::new(theta)
    }
    #[getter]
    fn theta(&self) -> f64 {
        self.0
    }
    /// `Log(self)`: the angle.
    fn log(&self) -> f64 {
        self.0
    }
    fn matrix<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let (s, c) = self.0.sin_cos();
        Matrix2::new(c, -s, s, c).to_pyarray(py)
    }
    fn compose(&self, other: &Rot2) -> Rot2 {
        Rot2(wrap_angle(self.0 + other.0))
    }
    fn __mul__(&self, other: &Rot2) -> Rot2 {
        self.compose(other)
    }
    fn inverse(&self) -> Rot2 {
        Rot2(wrap_angle(-self.0))
    }
    fn between(&self, other: &Rot2) -> Rot2 {
        Rot2(wrap_angle(other.0 - self.0))
    }
    /// `R p`.
    fn rotate<'py>(
        &self,
        py: Python<'py>,
        point: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let p: Vector2<f64> = matrix::<2, 1>(point, "point")?;
        let (s, c) = self.0.sin_cos();
        Ok(vec![c * p.x - s * p.y, s * p.x + c * p.y].into_pyarray(py))
    }
    fn __eq__(&self, other: &Rot2) -> bool {
        self.0 == other.0
    }
    fn __repr__(&self) -> String {
        format!("Rot2(theta={})", self.0)
    }
}

/// A rotation in space (a unit quaternion).
#[pyclass(module = "tether", frozen, from_py_object)]
#[derive(Clone, Copy)]
pub struct Rot3(pub UnitQuaternion<f64>);

#[pymethods]
impl Rot3 {
    /// `Rot3(matrix=I)`: from a 3 × 3 rotation matrix.
    #[new]
    #[pyo3(signature = (matrix = None))]
    fn new(matrix: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        match matrix {
            Some(m) => Ok(Self(rotation_of(self::matrix::<3, 3>(m, "matrix")?)?)),
            None => Ok(Self(UnitQuaternion::identity())),
        }
    }
    /// From `(qx, qy, qz, qw)` (normalised).
    #[staticmethod]
    fn from_quaternion(quaternion: &Bound<'_, PyAny>) -> PyResult<Self> {
        Ok(Self(unit_quaternion(quaternion, "quaternion")?))
    }
    /// `Exp(ω)` of a rotation vector `ω` (3,).
    #[staticmethod]
    fn exp(omega: &Bound<'_, PyAny>) -> PyResult<Self> {
        let w: Vector3<f64> = self::matrix::<3, 1>(omega, "omega")?;
        Ok(Self(UnitQuaternion::from_scaled_axis(w)))
    }
    /// `Log(self)`: the rotation vector, shape (3,).
    fn log<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.0.scaled_axis().as_slice().to_pyarray(py)
    }
    fn matrix<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        self.0.to_rotation_matrix().into_inner().to_pyarray(py)
    }
    /// `(qx, qy, qz, qw)`, `qw ≥ 0`.
    fn quaternion<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        quaternion_xyzw(&self.0).to_vec().into_pyarray(py)
    }
    fn compose(&self, other: &Rot3) -> Rot3 {
        Rot3(self.0 * other.0)
    }
    fn __mul__(&self, other: &Rot3) -> Rot3 {
        self.compose(other)
    }
    fn inverse(&self) -> Rot3 {
        Rot3(self.0.inverse())
    }
    fn between(&self, other: &Rot3) -> Rot3 {
        Rot3(self.0.inverse() * other.0)
    }
    /// `R p`.
    fn rotate<'py>(
        &self,
        py: Python<'py>,
        point: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let p = self::matrix::<3, 1>(point, "point")?;
        Ok((self.0 * p).as_slice().to_pyarray(py))
    }
    fn __eq__(&self, other: &Rot3) -> bool {
        self.0 == other.0
    }
    fn __repr__(&self) -> String {
        let q = self.0.quaternion();
        format!("Rot3(q=[{}, {}, {}, {}])", q.i, q.j, q.k, q.w)
    }
}
