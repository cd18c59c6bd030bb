//! The error `e = f(E)` of a pose discrepancy `E = Z⁻¹ · X̂` under each residual convention,
//! with its right Jacobian `∂f(E · Exp(ξ))/∂ξ` at ξ = 0.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::geometry::{SE2, SE3, so3};

/// How a pose discrepancy becomes a residual vector.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum ResidualConvention {
    /// g2o: SE2 `(x, y, θ)` of `E`; SE3 `(t, q_xyz)` of `E` with `q_w ≥ 0`. A g2o file's
    /// information matrix is defined over this error.
    #[default]
    G2o,
    /// The log map `Log(E)`, as GTSAM 4.3 uses it.
    Lie,
    /// SE-Sync's chordal objective `κ‖Rⱼ − Rᵢ R̃ᵢⱼ‖²_F + τ‖tⱼ − tᵢ − Rᵢ t̃ᵢⱼ‖²` (see [`crate::factors::ChordalSE2`]).
    Chordal,
}

/// `f(E)` for SE(2): the residual alone, without the Jacobian [`se2_error`] adds (a cost
/// evaluation needs no Jacobian, and the g2o one costs a sine and cosine).
pub fn se2_residual(convention: ResidualConvention, e: &SE2) -> Vector3<f64> {
    match convention {
        ResidualConvention::Lie => e.log(),
        ResidualConvention::G2o | ResidualConvention::Chordal => e.to_vector(),
    }
}

/// `f(E)` and `∂f(E Exp ξ)/∂ξ` for SE(2). `Chordal` is not a function of `E`; it falls back to `G2o`.
pub fn se2_error(convention: ResidualConvention, e: &SE2) -> (Vector3<f64>, Matrix3<f64>) {
    let r = se2_residual(convention, e);
    let jacobian = match convention {
        ResidualConvention::Lie => SE2::right_jacobian_inverse(&r),
        // (t, θ) of E · Exp(ξ) ≈ (t + R ρ, θ + φ).
        ResidualConvention::G2o | ResidualConvention::Chordal => e.coordinates_jacobian(),
    };
    (r, jacobian)
}

/// `f(E)` for SE(3), tangent order `[ρ, φ]`: the residual alone (see [`se2_residual`]).
pub fn se3_residual(convention: ResidualConvention, e: &SE3) -> Vector6<f64> {
    match convention {
        ResidualConvention::Lie => e.log(),
        ResidualConvention::G2o | ResidualConvention::Chordal => {
            let (t, v) = (e.translation, so3::canonical(&e.rotation).imag());
            Vector6::new(t.x, t.y, t.z, v.x, v.y, v.z)
        }
    }
}

/// `f(E)` and `∂f(E Exp ξ)/∂ξ` for SE(3), tangent order `[ρ, φ]`.
pub fn se3_error(convention: ResidualConvention, e: &SE3) -> (Vector6<f64>, Matrix6<f64>) {
    let r = se3_residual(convention, e);
    let jacobian = match convention {
        ResidualConvention::Lie => SE3::right_jacobian_inverse(&r),
        ResidualConvention::G2o | ResidualConvention::Chordal => {
            // E · Exp(ξ) ≈ (t + R ρ, q ⊗ (1, φ/2)); the vector part moves by ½(w I + [v]ₓ) φ.
            let q = so3::canonical(&e.rotation);
            let mut j = Matrix6::zeros();
            j.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&e.rotation_matrix());
            j.fixed_view_mut::<3, 3>(3, 3)
                .copy_from(&((Matrix3::identity() * q.w + so3::hat(&q.imag())) * 0.5));
            j
        }
    };
    (r, jacobian)
}
