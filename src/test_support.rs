//! Strategies and finite-difference helpers shared by the crate's unit tests.

use std::f64::consts::PI;

use nalgebra::{Matrix3, Matrix6, SMatrix, SVector, Unit, UnitQuaternion, Vector3, Vector6};
use proptest::prelude::*;

use crate::geometry::{SE2, SE3, wrap_angle};

/// A deterministic sequence of numbers in `[−½, ½)` from `seed` (for test matrices whose
/// values only need to be generic, reproducibly).
pub fn unit_sequence(seed: f64) -> impl FnMut() -> f64 {
    let mut x = seed;
    move || {
        x = (x * 7919.0 + 0.12345).fract();
        x - 0.5
    }
}

/// Angles anywhere, and deliberately near 0 and near ±π.
pub fn random_angle() -> impl Strategy<Value = f64> {
    prop_oneof![-PI..PI, -1e-7..1e-7f64, (PI - 1e-7)..PI, -PI..(-PI + 1e-7)]
}

pub fn random_se2() -> impl Strategy<Value = SE2> {
    (-10.0..10.0f64, -10.0..10.0f64, random_angle()).prop_map(|(x, y, th)| SE2::new(x, y, th))
}

pub fn random_rotation() -> impl Strategy<Value = UnitQuaternion<f64>> {
    let axis = (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64)
        .prop_filter("axis must not vanish", |(x, y, z)| {
            x * x + y * y + z * z > 1e-3
        });
    let angle = prop_oneof![0.0..PI, 0.0..1e-7f64, (PI - 1e-7)..PI];
    (axis, angle).prop_map(|((x, y, z), a)| {
        UnitQuaternion::from_axis_angle(&Unit::new_normalize(Vector3::new(x, y, z)), a)
    })
}

pub fn random_se3() -> impl Strategy<Value = SE3> {
    (random_rotation(), proptest::array::uniform3(-10.0..10.0f64))
        .prop_map(|(r, t)| SE3::new(r, Vector3::from_row_slice(&t)))
}

const H: f64 = 1e-6;

/// `∂f(t · Exp(δ))/∂δ` by central differences; the third output component is an angle.
pub fn numeric_right_derivative_se2(t: &SE2, f: impl Fn(&SE2) -> Vector3<f64>) -> Matrix3<f64> {
    let mut j = Matrix3::zeros();
    for k in 0..3 {
        let mut d = Vector3::zeros();
        d[k] = H;
        let mut col = f(&t.retract(&d)) - f(&t.retract(&-d));
        col.z = wrap_angle(col.z);
        j.set_column(k, &(col / (2.0 * H)));
    }
    j
}

pub fn numeric_right_derivative_so3(
    q: &UnitQuaternion<f64>,
    f: impl Fn(&UnitQuaternion<f64>) -> Vector3<f64>,
) -> Matrix3<f64> {
    numeric_columns::<3, 3>(|d| f(&(q * crate::geometry::so3::exp(&d))))
}

pub fn numeric_right_derivative_se3(t: &SE3, f: impl Fn(&SE3) -> Vector6<f64>) -> Matrix6<f64> {
    numeric_columns::<6, 6>(|d| f(&t.retract(&d)))
}

fn numeric_columns<const R: usize, const C: usize>(
    f: impl Fn(SVector<f64, C>) -> SVector<f64, R>,
) -> SMatrix<f64, R, C> {
    let mut j = SMatrix::<f64, R, C>::zeros();
    for k in 0..C {
        let mut d = SVector::<f64, C>::zeros();
        d[k] = H;
        j.set_column(k, &((f(d) - f(-d)) / (2.0 * H)));
    }
    j
}
