//! Lie groups of rigid motion on nalgebra: SO(2), SE(2), SO(3), SE(3), behind one
//! [`LieGroup`] trait (with ℝ² and ℝ³) for generic factors.
//!
//! Conventions (see DESIGN.md): perturbations act on the right, `x ⊞ δ = x · Exp(δ)`.
//! SE(2) tangent order is `[x, y, θ]`; SE(3) tangent order is `[ρ, φ]` (translation part
//! first, rotation second), which is the order of g2o's `(t, q_xyz)` information matrices.

mod lie;
pub mod se2;
pub mod se3;
pub mod so2;
pub mod so3;

pub use lie::LieGroup;
pub use se2::SE2;
pub use se3::SE3;
pub use so2::SO2;

use std::f64::consts::PI;

/// Wraps an angle to the half-open interval (-π, π].
pub fn wrap_angle(a: f64) -> f64 {
    if a > -PI && a <= PI {
        return a;
    }
    let w = a.rem_euclid(2.0 * PI); // [0, 2π)
    if w > PI { w - 2.0 * PI } else { w }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_angle_stays_in_half_open_interval() {
        for k in -20..=20 {
            let a = k as f64 * 0.7;
            let w = wrap_angle(a);
            assert!(w > -PI && w <= PI, "{a} -> {w}");
            assert!(
                ((a - w) / (2.0 * PI)).fract().abs() < 1e-9
                    || ((a - w) / (2.0 * PI)).fract().abs() > 1.0 - 1e-9
            );
        }
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
        assert_eq!(wrap_angle(3.0 * PI), PI);
    }
}
