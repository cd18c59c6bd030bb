//! The IMU factors between two navigation states: [`ImuFactor`] (one bias, held constant over
//! the interval) and [`CombinedImuFactor`] (the bias at both ends, with its random walk).
//!
//! With the bias-corrected deltas `ΔR, Δp, Δv` of [`PreintegratedImu::corrected`]:
//!
//! ```text
//! r_φ = Log(ΔRᵀ Rᵢᵀ Rⱼ)
//! r_p = Rᵢᵀ (pⱼ − pᵢ − vᵢ Δt − ½ g Δt²) − Δp
//! r_v = Rᵢᵀ (vⱼ − vᵢ − g Δt) − Δv
//! ```
//!
//! Under the right perturbation of the poses (`R Exp(φ)`, `p + R ρ`) and additive velocities
//! and biases, with `J⁻¹ = Jr⁻¹(r_φ)`, `wₚ, w_v` the rotated differences above:
//! `∂r_φ/∂φᵢ = −J⁻¹ Rⱼᵀ Rᵢ`, `∂r_φ/∂φⱼ = J⁻¹`,
//! `∂r_φ/∂b_g = −J⁻¹ Exp(r_φ)ᵀ Jr(J_R δb_g) J_R`; `∂r_p/∂ρᵢ = −I`, `∂r_p/∂φᵢ = [wₚ]ₓ`,
//! `∂r_p/∂vᵢ = −Rᵢᵀ Δt`, `∂r_p/∂ρⱼ = Rᵢᵀ Rⱼ`; `∂r_v/∂φᵢ = [w_v]ₓ`, `∂r_v/∂vᵢ = −Rᵢᵀ`,
//! `∂r_v/∂vⱼ = Rᵢᵀ`; the deltas' bias Jacobians, negated, for `bₐ` and `b_g`.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use super::params::{ImuBias, ImuError};
use super::preintegration::PreintegratedImu;
use crate::factors::between::expect_pose3;
use crate::geometry::SE3;
use crate::geometry::so3::{self, hat};
use crate::graph::{Factor, FactorError, Key, Variable};

/// The `N` coordinates of the vector variable in `slot`.
pub(crate) fn expect_vector<const N: usize>(
    vars: &[Variable],
    slot: usize,
) -> Result<SVector<f64, N>, FactorError> {
    crate::factors::vector::coordinates(vars, slot, N).map(SVector::from_column_slice)
}

/// The two states and the bias of the factor's first five variables.
struct Ends {
    pose_i: SE3,
    velocity_i: Vector3<f64>,
    pose_j: SE3,
    velocity_j: Vector3<f64>,
    bias: ImuBias,
}

impl Ends {
    fn read(vars: &[Variable]) -> Result<Self, FactorError> {
        Ok(Self {
            pose_i: *expect_pose3(vars, 0)?,
            velocity_i: expect_vector::<3>(vars, 1)?,
            pose_j: *expect_pose3(vars, 2)?,
            velocity_j: expect_vector::<3>(vars, 3)?,
            bias: ImuBias::from_slice(expect_vector::<6>(vars, 4)?.as_slice()),
        })
    }
}

/// `[r_φ, r_p, r_v]` (module docs) and, if asked, its Jacobian in
/// `[ρᵢ φᵢ | vᵢ | ρⱼ φⱼ | vⱼ | bₐ b_g]` (9×24).
fn navigation_residual(
    pim: &PreintegratedImu,
    x: &Ends,
    jacobian: Option<&mut SMatrix<f64, 9, 24>>,
) -> SVector<f64, 9> {
    let d = pim.corrected(&x.bias);
    let (g, dt) = (pim.params().gravity, pim.delta_t());
    let (qi, qj) = (x.pose_i.rotation, x.pose_j.rotation);
    let r_phi = so3::log(&(d.rotation.inverse() * qi.inverse() * qj));
    let ri_t = qi.to_rotation_matrix().into_inner().transpose();
    let w_p = ri_t
        * (x.pose_j.translation - x.pose_i.translation - x.velocity_i * dt - g * (0.5 * dt * dt));
    let w_v = ri_t * (x.velocity_j - x.velocity_i - g * dt);
    let (r_p, r_v) = (w_p - d.position, w_v - d.velocity);
    if let Some(jac) = jacobian {
        let j = pim.bias_jacobians();
        let rj = qj.to_rotation_matrix().into_inner();
        let j_inv = so3::right_jacobian_inverse(&r_phi);
        let delta_gyro = x.bias.gyro - pim.bias().gyro;
        let exp_r_t = so3::exp(&r_phi)
            .to_rotation_matrix()
            .into_inner()
            .transpose();
        jac.fill(0.0);
        let mut set = |row: usize, col: usize, m: Matrix3<f64>| {
            jac.fixed_view_mut::<3, 3>(row, col).copy_from(&m);
        };
        set(0, 3, -j_inv * rj.transpose() * ri_t.transpose());
        set(0, 12, j_inv);
        set(
            0,
            21,
            -j_inv
                * exp_r_t
                * so3::right_jacobian(&(j.rotation_gyro * delta_gyro))
                * j.rotation_gyro,
        );
        set(3, 0, -Matrix3::identity());
        set(3, 3, hat(&w_p));
        set(3, 6, -ri_t * dt);
        set(3, 9, ri_t * rj);
        set(3, 18, -j.position_accel);
        set(3, 21, -j.position_gyro);
        set(6, 3, hat(&w_v));
        set(6, 6, -ri_t);
        set(6, 15, ri_t);
        set(6, 18, -j.velocity_accel);
        set(6, 21, -j.velocity_gyro);
    }
    let mut r = SVector::<f64, 9>::zeros();
    r.fixed_rows_mut::<3>(0).copy_from(&r_phi);
    r.fixed_rows_mut::<3>(3).copy_from(&r_p);
    r.fixed_rows_mut::<3>(6).copy_from(&r_v);
    r
}

/// `Σ⁻¹`, or why there is none.
fn information_of<const D: usize>(
    pim: &PreintegratedImu,
    covariance: &SMatrix<f64, D, D>,
) -> Result<SMatrix<f64, D, D>, ImuError> {
    if pim.samples() == 0 {
        return Err(ImuError::Empty);
    }
    let cholesky = covariance.cholesky().ok_or(ImuError::SingularCovariance)?;
    let information = cholesky.inverse();
    let information = (information + information.transpose()) * 0.5;
    if information.iter().all(|v| v.is_finite()) {
        Ok(information)
    } else {
        Err(ImuError::SingularCovariance)
    }
}

/// Preintegrated IMU samples between the states `(poseᵢ, velocityᵢ)` and
/// `(poseⱼ, velocityⱼ)` with one bias over the interval (GTSAM's `ImuFactor`); information
/// `Σ⁻¹` of the preintegrated covariance. Variables: `Pose3`, 3-vector, `Pose3`, 3-vector,
/// 6-vector bias `[bₐ, b_g]`. Pair it with a bias random walk (a
/// [`VectorBetween`](crate::factors::VectorBetween) of the biases) or use
/// [`CombinedImuFactor`].
#[derive(Clone, Debug)]
pub struct ImuFactor {
    keys: [Key; 5],
    preintegrated: PreintegratedImu,
    information: SMatrix<f64, 9, 9>,
}

impl ImuFactor {
    /// The factor of `preintegrated` between `[poseᵢ, velocityᵢ, poseⱼ, velocityⱼ, bias]`;
    /// `Err` for a preintegration of no samples or a singular covariance.
    pub fn new(keys: [Key; 5], preintegrated: PreintegratedImu) -> Result<Self, ImuError> {
        let information = information_of(&preintegrated, preintegrated.covariance())?;
        Ok(Self {
            keys,
            preintegrated,
            information,
        })
    }

    /// The preintegrated samples.
    pub fn preintegrated(&self) -> &PreintegratedImu {
        &self.preintegrated
    }
}

impl Factor for ImuFactor {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        9
    }
    fn information(&self) -> &[f64] {
        self.information.as_slice()
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        let ends = Ends::read(vars)?;
        r.copy_from_slice(navigation_residual(&self.preintegrated, &ends, None).as_slice());
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        let ends = Ends::read(vars)?;
        let mut j = SMatrix::<f64, 9, 24>::zeros();
        r.copy_from_slice(navigation_residual(&self.preintegrated, &ends, Some(&mut j)).as_slice());
        jacobian.copy_from_slice(j.as_slice());
        Ok(())
    }
}

/// [`ImuFactor`] with the bias at both ends (GTSAM's `CombinedImuFactor`): residual
/// `[r_φ, r_p, r_v, bⱼ − bᵢ]` (15), information `Σ⁻¹` of the combined covariance with the bias
/// random walk. Variables: `Pose3`, 3-vector, `Pose3`, 3-vector, bias `bᵢ`, bias `bⱼ`.
#[derive(Clone, Debug)]
pub struct CombinedImuFactor {
    keys: [Key; 6],
    preintegrated: PreintegratedImu,
    information: SMatrix<f64, 15, 15>,
}

impl CombinedImuFactor {
    /// The factor of `preintegrated` between
    /// `[poseᵢ, velocityᵢ, poseⱼ, velocityⱼ, biasᵢ, biasⱼ]`; `Err` for a preintegration of no
    /// samples or a singular covariance (zero noise densities or random walks).
    pub fn new(keys: [Key; 6], preintegrated: PreintegratedImu) -> Result<Self, ImuError> {
        let information = information_of(&preintegrated, preintegrated.combined_covariance())?;
        Ok(Self {
            keys,
            preintegrated,
            information,
        })
    }

    /// The preintegrated samples.
    pub fn preintegrated(&self) -> &PreintegratedImu {
        &self.preintegrated
    }

    fn bias_change(vars: &[Variable]) -> Result<SVector<f64, 6>, FactorError> {
        Ok(expect_vector::<6>(vars, 5)? - expect_vector::<6>(vars, 4)?)
    }
}

impl Factor for CombinedImuFactor {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        15
    }
    fn information(&self) -> &[f64] {
        self.information.as_slice()
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        let ends = Ends::read(vars)?;
        r[..9].copy_from_slice(navigation_residual(&self.preintegrated, &ends, None).as_slice());
        r[9..].copy_from_slice(Self::bias_change(vars)?.as_slice());
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        let ends = Ends::read(vars)?;
        let mut j9 = SMatrix::<f64, 9, 24>::zeros();
        r[..9].copy_from_slice(
            navigation_residual(&self.preintegrated, &ends, Some(&mut j9)).as_slice(),
        );
        r[9..].copy_from_slice(Self::bias_change(vars)?.as_slice());
        let mut j = SMatrix::<f64, 15, 30>::zeros();
        j.fixed_view_mut::<9, 24>(0, 0).copy_from(&j9);
        for k in 0..6 {
            j[(9 + k, 18 + k)] = -1.0;
            j[(9 + k, 24 + k)] = 1.0;
        }
        jacobian.copy_from_slice(j.as_slice());
        Ok(())
    }
}
