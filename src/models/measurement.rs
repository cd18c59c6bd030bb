//! The range-bearing measurement model (Probabilistic Robotics §6.6, §10.2):
//! `h(x, m) = (√q, atan2(m_y − y, m_x − x) − θ)` with `q = ‖m − t‖²`.

use nalgebra::{Matrix2, Matrix2x3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::geometry::wrap_angle;

/// A range-bearing sighting `z = (r, φ)`, bearing in the robot frame, wrapped to (-π, π].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RangeBearing {
    /// Range (m).
    pub range: f64,
    /// Bearing (rad), relative to the robot's heading.
    pub bearing: f64,
}

impl RangeBearing {
    /// `[range, bearing]`.
    pub fn as_vector(&self) -> Vector2<f64> {
        Vector2::new(self.range, self.bearing)
    }
}

/// Measurement noise `Q = diag(σ_r², σ_φ²)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RangeBearingNoise {
    /// Standard deviation of the range (m).
    pub sigma_range: f64,
    /// Standard deviation of the bearing (rad).
    pub sigma_bearing: f64,
}

/// Predicted ranges below this many range deviations are not linearised by the filters: the
/// bearing's Jacobian grows as `1/r`, so a landmark the robot (nearly) stands on gives an
/// information of order `1/(σ_φ r)²` along a direction its linearisation gets wrong.
pub const MIN_LINEARISED_RANGE_SIGMAS: f64 = 3.0;

impl RangeBearingNoise {
    /// Whether a sighting predicted at `predicted` is far enough to be linearised
    /// (range above [`MIN_LINEARISED_RANGE_SIGMAS`] range deviations).
    pub fn linearisable(&self, predicted: &RangeBearing) -> bool {
        predicted.range > MIN_LINEARISED_RANGE_SIGMAS * self.sigma_range
    }

    /// `Q = diag(σ_r², σ_b²)`.
    pub fn covariance(&self) -> Matrix2<f64> {
        Matrix2::new(
            self.sigma_range.powi(2),
            0.0,
            0.0,
            self.sigma_bearing.powi(2),
        )
    }
}

/// `h(x, m)` with `H_x = ∂h/∂x = [[−δx/r, −δy/r, 0], [δy/q, −δx/q, −1]]` and
/// `H_m = ∂h/∂m = [[δx/r, δy/r], [−δy/q, δx/q]]`. `None` when the landmark sits on the robot.
pub fn range_bearing(
    x: &Vector3<f64>,
    m: &Vector2<f64>,
) -> Option<(RangeBearing, Matrix2x3<f64>, Matrix2<f64>)> {
    let (dx, dy) = (m.x - x.x, m.y - x.y);
    let q = dx * dx + dy * dy;
    if q < 1e-18 {
        return None;
    }
    let r = q.sqrt();
    let z = RangeBearing {
        range: r,
        bearing: wrap_angle(dy.atan2(dx) - x.z),
    };
    let hx = Matrix2x3::new(-dx / r, -dy / r, 0.0, dy / q, -dx / q, -1.0);
    let hm = Matrix2::new(dx / r, dy / r, -dy / q, dx / q);
    Some((z, hx, hm))
}

/// The landmark position that explains `z` from `x`: `m = t + r (cos(θ + φ), sin(θ + φ))`,
/// with `∂m/∂x` and `∂m/∂z` (for initialising a new landmark and its covariance).
pub fn inverse_range_bearing(
    x: &Vector3<f64>,
    z: &RangeBearing,
) -> (Vector2<f64>, Matrix2x3<f64>, Matrix2<f64>) {
    let (s, c) = (x.z + z.bearing).sin_cos();
    let m = Vector2::new(x.x + z.range * c, x.y + z.range * s);
    let jx = Matrix2x3::new(1.0, 0.0, -z.range * s, 0.0, 1.0, z.range * c);
    let jz = Matrix2::new(c, -z.range * s, s, z.range * c);
    (m, jx, jz)
}

/// The innovation `ν = z − ẑ` of a range-bearing sighting, the bearing wrapped to (−π, π].
pub fn innovation(z: &RangeBearing, predicted: &RangeBearing) -> Vector2<f64> {
    Vector2::new(
        z.range - predicted.range,
        wrap_angle(z.bearing - predicted.bearing),
    )
}

/// `ln N(ν; 0, S) = −½ νᵀ S⁻¹ ν − ln 2π − ½ ln det S` and the Mahalanobis distance
/// `νᵀ S⁻¹ ν` of a 2-vector innovation; `None` if `S` is not positive definite or the distance
/// is not finite.
pub fn log_gaussian2(nu: &Vector2<f64>, s: &Matrix2<f64>) -> Option<(f64, f64)> {
    let det = s.determinant();
    if det.is_nan() || det <= 0.0 {
        return None;
    }
    let d2 = (nu.transpose() * s.try_inverse()? * nu)[(0, 0)];
    d2.is_finite()
        .then(|| (-0.5 * d2 - std::f64::consts::TAU.ln() - 0.5 * det.ln(), d2))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn jacobians_match_finite_differences(x in -5.0..5.0f64, y in -5.0..5.0f64, th in -3.1..3.1f64, mx in -9.0..9.0f64, my in -9.0..9.0f64) {
            let s = Vector3::new(x, y, th);
            let m = Vector2::new(mx, my);
            prop_assume!((m - s.xy()).norm() > 0.5);
            let (z, hx, hm) = range_bearing(&s, &m).unwrap();
            let h = 1e-6;
            let diff = |a: RangeBearing, b: RangeBearing| Vector2::new(a.range - b.range, wrap_angle(a.bearing - b.bearing)) / (2.0 * h);
            for k in 0..3 {
                let mut d = Vector3::zeros();
                d[k] = h;
                let col = diff(range_bearing(&(s + d), &m).unwrap().0, range_bearing(&(s - d), &m).unwrap().0);
                prop_assert!((col - hx.column(k)).norm() < 1e-6);
            }
            for k in 0..2 {
                let mut d = Vector2::zeros();
                d[k] = h;
                let col = diff(range_bearing(&s, &(m + d)).unwrap().0, range_bearing(&s, &(m - d)).unwrap().0);
                prop_assert!((col - hm.column(k)).norm() < 1e-6);
            }
            // The inverse model recovers the landmark.
            let (back, _, jz) = inverse_range_bearing(&s, &z);
            prop_assert!((back - m).norm() < 1e-9);
            prop_assert!((jz * hm - Matrix2::identity()).norm() < 1e-9, "∂m/∂z is the inverse of ∂h/∂m");
        }
    }
}
