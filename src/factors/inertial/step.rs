//! The integrals of a rotation turning at a constant rate over one IMU sample, which make the
//! preintegration exact for piecewise-constant (zero-order-hold) samples.
//!
//! Over a sample of length `Δt` with body rate `ω` and specific force `a` held constant, the
//! rotation is `Exp(θ s/Δt)` at time `s` with `θ = ω Δt`, so
//!
//! ```text
//! ∫₀^Δt Exp(θ s/Δt) a ds          = Δt  Γ₁(θ) a,    Γ₁(θ) = Σₙ [θ]ₓⁿ / (n+1)!   (= Jl(θ))
//! ∫₀^Δt ∫₀^s Exp(θ u/Δt) a du ds  = Δt² Γ₂(θ) a,    Γ₂(θ) = Σₙ [θ]ₓⁿ / (n+2)!
//! ```
//!
//! The series are summed until their terms vanish in double precision, together with the
//! derivatives `D₁ = ∂(Γ₁(θ) a)/∂θ` and `D₂ = ∂(Γ₂(θ) a)/∂θ` that the gyro-bias Jacobians and
//! the covariance need: with `uₙ = [θ]ₓⁿ a`, `uₙ₊₁ = θ × uₙ` and
//! `∂uₙ₊₁/∂θ = −[uₙ]ₓ + [θ]ₓ ∂uₙ/∂θ`.

use nalgebra::{Matrix3, Vector3};

use crate::geometry::so3::hat;

/// `Γ₁`, `Γ₂`, `Γ₁ a`, `Γ₂ a` and their derivatives in `θ` (module docs).
#[derive(Clone, Copy, Debug)]
pub(super) struct RotationIntegrals {
    pub gamma1: Matrix3<f64>,
    pub gamma2: Matrix3<f64>,
    pub gamma1_a: Vector3<f64>,
    pub gamma2_a: Vector3<f64>,
    pub d_gamma1_a: Matrix3<f64>,
    pub d_gamma2_a: Matrix3<f64>,
}

/// More terms than any rotation of up to 2π per sample needs (the terms fall as `|θ|ⁿ/n!`).
const MAX_TERMS: usize = 80;

/// The integrals for the rotation vector `theta = ω Δt` and the specific force `a`.
pub(super) fn rotation_integrals(theta: &Vector3<f64>, a: &Vector3<f64>) -> RotationIntegrals {
    let w = hat(theta);
    let angle = theta.norm();
    let (mut power, mut u, mut du) = (Matrix3::identity(), *a, Matrix3::zeros());
    // 1/(n+1)! and 1/(n+2)! for n = 0.
    let (mut f1, mut f2) = (1.0, 0.5);
    let mut out = RotationIntegrals {
        gamma1: power,
        gamma2: power * f2,
        gamma1_a: u,
        gamma2_a: u * f2,
        d_gamma1_a: du,
        d_gamma2_a: du,
    };
    // |θ|ⁿ: bounds the next terms, |[θ]ₓⁿ⁺¹| ≤ |θ|ⁿ⁺¹ and |∂uₙ₊₁/∂θ| ≤ (n+1)|θ|ⁿ |a|.
    let mut angle_power = 1.0;
    for n in 1..MAX_TERMS {
        f1 /= (n + 1) as f64;
        f2 /= (n + 2) as f64;
        du = w * du - hat(&u);
        u = w * u;
        power *= w;
        out.gamma1 += power * f1;
        out.gamma2 += power * f2;
        out.gamma1_a += u * f1;
        out.gamma2_a += u * f2;
        out.d_gamma1_a += du * f1;
        out.d_gamma2_a += du * f2;
        angle_power *= angle;
        if n >= 2 && angle_power * f1 * angle.max(1.0) < 1e-18 {
            break;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::so3;

    #[test]
    fn gamma1_is_the_left_jacobian_and_the_derivatives_match_differences() {
        let a = Vector3::new(0.3, -1.2, 9.7);
        for theta in [
            Vector3::zeros(),
            Vector3::new(1e-4, -2e-4, 3e-4),
            Vector3::new(0.02, 0.01, -0.03),
            Vector3::new(1.0, -2.0, 0.5),
        ] {
            let s = rotation_integrals(&theta, &a);
            // (`right_jacobian`'s closed form loses digits to `1 − cos θ` at small angles.)
            assert!((s.gamma1 - so3::right_jacobian(&-theta)).norm() < 1e-11);
            assert!((s.gamma1 * a - s.gamma1_a).norm() < 1e-13);
            assert!((s.gamma2 * a - s.gamma2_a).norm() < 1e-13);
            let h = 1e-6;
            for k in 0..3 {
                let mut e = Vector3::zeros();
                e[k] = h;
                let (p, m) = (
                    rotation_integrals(&(theta + e), &a),
                    rotation_integrals(&(theta - e), &a),
                );
                let d1 = (p.gamma1_a - m.gamma1_a) / (2.0 * h);
                let d2 = (p.gamma2_a - m.gamma2_a) / (2.0 * h);
                assert!((d1 - s.d_gamma1_a.column(k)).norm() < 1e-8, "{theta} {k}");
                assert!((d2 - s.d_gamma2_a.column(k)).norm() < 1e-8, "{theta} {k}");
            }
        }
    }
}
