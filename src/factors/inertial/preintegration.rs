//! On-manifold IMU preintegration (Forster et al., T-RO 2017): the samples between two
//! keyframes summarised as the relative motion `ΔR, Δp, Δv` in the first keyframe's body
//! frame, independent of its pose and velocity, with the Jacobians of the deltas in the bias
//! (so that a new bias estimate corrects them to first order instead of re-integrating) and
//! their covariance.
//!
//! Per sample (body rate `ω = ω̃ − b̄_g`, specific force `a = ã − b̄ₐ`, both held over `Δt`;
//! `θ = ω Δt`, `Γ₁`, `Γ₂` the rotation integrals of [`step`](super::step)):
//!
//! ```text
//! Δp ← Δp + Δv Δt + ΔR Γ₂(θ) a Δt²
//! Δv ← Δv + ΔR Γ₁(θ) a Δt
//! ΔR ← ΔR Exp(θ)
//! ```
//!
//! which is exact for zero-order-hold samples (GTSAM's Euler step, `ΔR a Δt`, is its
//! first-order truncation). Errors `[δφ, δp, δv]` (with `ΔR̃ = ΔR Exp(δφ)`) propagate as
//! `Σ ← A Σ Aᵀ + B Q Bᵀ`, `Q = diag(σₐ²/Δt, σ_g²/Δt)`, where
//!
//! ```text
//! δφ' = Exp(θ)ᵀ δφ + Jr(θ) Δt δω
//! δp' = δp + Δt δv − ΔR [Γ₂a]ₓ Δt² δφ + ΔR Γ₂ Δt² δa + ΔR D₂ Δt³ δω
//! δv' = δv         − ΔR [Γ₁a]ₓ Δt δφ  + ΔR Γ₁ Δt δa  + ΔR D₁ Δt² δω
//! ```
//!
//! and the bias Jacobians follow the same recursion with `δa = −δbₐ`, `δω = −δb_g`
//! (`∂ΔR/∂b_g` as a right perturbation: `ΔR(b) ≈ ΔR Exp(J_R δb_g)`). The combined
//! covariance (`[δφ, δp, δv, δbₐ, δb_g]`, 15×15) adds the bias random walk, the bias error
//! entering each sample as its noise does.

use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector3};

use super::nav_state::NavState;
use super::params::{ImuBias, ImuError, ImuParams};
use super::step::rotation_integrals;
use crate::geometry::so3::{self, hat};

/// The Jacobians of the preintegrated deltas in the bias, at the bias the samples were
/// integrated with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BiasJacobians {
    /// `∂ΔR/∂b_g` (right perturbation).
    pub rotation_gyro: Matrix3<f64>,
    /// `∂Δp/∂bₐ`.
    pub position_accel: Matrix3<f64>,
    /// `∂Δp/∂b_g`.
    pub position_gyro: Matrix3<f64>,
    /// `∂Δv/∂bₐ`.
    pub velocity_accel: Matrix3<f64>,
    /// `∂Δv/∂b_g`.
    pub velocity_gyro: Matrix3<f64>,
}

/// The preintegrated relative motion `ΔR, Δp, Δv` over `Δt`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Deltas {
    /// `ΔR`.
    pub rotation: UnitQuaternion<f64>,
    /// `Δp`.
    pub position: Vector3<f64>,
    /// `Δv`.
    pub velocity: Vector3<f64>,
}

/// IMU samples between two keyframes, preintegrated (module docs).
///
/// ```
/// use nalgebra::Vector3;
/// use tether::factors::inertial::{ImuBias, ImuParams, NavState, PreintegratedImu};
///
/// let params = ImuParams::z_up(9.81, 1e-3, 1e-4, 1e-4, 1e-5);
/// let mut pim = PreintegratedImu::new(params, ImuBias::default()).unwrap();
/// // At rest, the accelerometer reads the reaction to gravity.
/// for _ in 0..100 {
///     pim.integrate(&Vector3::new(0.0, 0.0, 9.81), &Vector3::zeros(), 0.01).unwrap();
/// }
/// let next = pim.predict(&NavState::default(), &ImuBias::default());
/// assert!(next.pose.translation.norm() < 1e-12 && next.velocity.norm() < 1e-12);
/// assert!((pim.delta_t() - 1.0).abs() < 1e-12);
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct PreintegratedImu {
    params: ImuParams,
    bias: ImuBias,
    samples: usize,
    delta_t: f64,
    deltas: Deltas,
    jacobians: BiasJacobians,
    covariance: SMatrix<f64, 9, 9>,
    combined_covariance: SMatrix<f64, 15, 15>,
}

/// How one sample's specific force and rate in the body frame move with the sensor-frame
/// ones: `δa = Mₐ δaₛ + M_ag δωₛ`, `δω = M_g δωₛ`.
struct SampleInBody {
    accel: Vector3<f64>,
    rate: Vector3<f64>,
    m_a: Matrix3<f64>,
    m_ag: Matrix3<f64>,
    m_g: Matrix3<f64>,
}

impl SampleInBody {
    fn new(params: &ImuParams, accel: Vector3<f64>, rate: Vector3<f64>) -> Self {
        match &params.body_from_sensor {
            None => Self {
                accel,
                rate,
                m_a: Matrix3::identity(),
                m_ag: Matrix3::zeros(),
                m_g: Matrix3::identity(),
            },
            Some(pose) => {
                let r = pose.rotation_matrix();
                let t = pose.translation;
                let w = r * rate;
                // a_b = R aₛ − ω × (ω × t);  ∂a_b/∂ω = [ω × t]ₓ + [ω]ₓ [t]ₓ.
                let d_centripetal = hat(&w.cross(&t)) + hat(&w) * hat(&t);
                Self {
                    accel: r * accel - w.cross(&w.cross(&t)),
                    rate: w,
                    m_a: r,
                    m_ag: d_centripetal * r,
                    m_g: r,
                }
            }
        }
    }
}

/// One sample's `A` (the `δφ` couplings) and `B` (the noise inputs) blocks, module docs.
struct StepMatrices {
    exp_theta: UnitQuaternion<f64>,
    /// `∂δφ'/∂δω`, `∂δp'/∂δφ`, `∂δv'/∂δφ`.
    phi_g: Matrix3<f64>,
    p_phi: Matrix3<f64>,
    v_phi: Matrix3<f64>,
    /// `∂δp'/∂δaₛ`, `∂δp'/∂δωₛ`, `∂δv'/∂δaₛ`, `∂δv'/∂δωₛ`.
    p_a: Matrix3<f64>,
    p_g: Matrix3<f64>,
    v_a: Matrix3<f64>,
    v_g: Matrix3<f64>,
    /// `ΔR Γ₂ a Δt²` and `ΔR Γ₁ a Δt`.
    position_increment: Vector3<f64>,
    velocity_increment: Vector3<f64>,
}

impl StepMatrices {
    /// `A x` for `A = [[Exp(θ)ᵀ, 0, 0], [∂δp'/∂δφ, I, Δt I], [∂δv'/∂δφ, 0, I]]` by blocks.
    fn left<const N: usize>(&self, x: &SMatrix<f64, 9, N>, dt: f64) -> SMatrix<f64, 9, N> {
        let e_t = self.exp_theta.to_rotation_matrix().into_inner().transpose();
        let (phi, pos, vel) = (
            x.fixed_rows::<3>(0),
            x.fixed_rows::<3>(3),
            x.fixed_rows::<3>(6),
        );
        let mut out = SMatrix::<f64, 9, N>::zeros();
        out.fixed_rows_mut::<3>(0).copy_from(&(e_t * phi));
        out.fixed_rows_mut::<3>(3)
            .copy_from(&(self.p_phi * phi + pos + vel * dt));
        out.fixed_rows_mut::<3>(6)
            .copy_from(&(self.v_phi * phi + vel));
        out
    }

    /// `A S Aᵀ = (A (A S)ᵀ)ᵀ` for a symmetric `S`.
    fn sandwich(&self, s: &SMatrix<f64, 9, 9>, dt: f64) -> SMatrix<f64, 9, 9> {
        let half = self.left(s, dt).transpose();
        let out = self.left(&half, dt);
        (out + out.transpose()) * 0.5
    }
}

impl PreintegratedImu {
    /// No samples yet, to be integrated with the bias estimate `bias` (the linearisation
    /// point of the bias correction).
    pub fn new(params: ImuParams, bias: ImuBias) -> Result<Self, ImuError> {
        params.validate()?;
        Ok(Self {
            params,
            bias,
            samples: 0,
            delta_t: 0.0,
            deltas: Deltas {
                rotation: UnitQuaternion::identity(),
                position: Vector3::zeros(),
                velocity: Vector3::zeros(),
            },
            jacobians: BiasJacobians {
                rotation_gyro: Matrix3::zeros(),
                position_accel: Matrix3::zeros(),
                position_gyro: Matrix3::zeros(),
                velocity_accel: Matrix3::zeros(),
                velocity_gyro: Matrix3::zeros(),
            },
            covariance: SMatrix::zeros(),
            combined_covariance: SMatrix::zeros(),
        })
    }

    /// Adds a sample: the accelerometer's specific force `accel` (m/s²) and the gyro's rate
    /// `gyro` (rad/s), both in the sensor frame, held for `dt` seconds. A refused sample
    /// changes nothing.
    pub fn integrate(
        &mut self,
        accel: &Vector3<f64>,
        gyro: &Vector3<f64>,
        dt: f64,
    ) -> Result<(), ImuError> {
        let sample = self.samples;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(ImuError::NonPositiveStep { sample, dt });
        }
        if !accel.iter().all(|v| v.is_finite()) {
            return Err(ImuError::NonFinite {
                sample,
                what: "acceleration",
            });
        }
        if !gyro.iter().all(|v| v.is_finite()) {
            return Err(ImuError::NonFinite {
                sample,
                what: "angular rate",
            });
        }
        let input = SampleInBody::new(&self.params, accel - self.bias.accel, gyro - self.bias.gyro);
        let m = self.step_matrices(&input, dt);
        self.propagate_covariances(&m, dt);
        self.advance(&m, dt);
        Ok(())
    }

    /// [`integrate`](Self::integrate) without the covariances or checks (the Monte Carlo
    /// test's many noisy runs).
    #[cfg(test)]
    pub(super) fn integrate_mean(&mut self, accel: &Vector3<f64>, gyro: &Vector3<f64>, dt: f64) {
        let input = SampleInBody::new(&self.params, accel - self.bias.accel, gyro - self.bias.gyro);
        let m = self.step_matrices(&input, dt);
        self.advance(&m, dt);
    }

    /// The matrices of one step at the current deltas.
    fn step_matrices(&self, input: &SampleInBody, dt: f64) -> StepMatrices {
        let theta = input.rate * dt;
        let s = rotation_integrals(&theta, &input.accel);
        let r = self.deltas.rotation.to_rotation_matrix().into_inner();
        let (dt2, dt3) = (dt * dt, dt * dt * dt);
        let (v_w, p_w) = (r * s.d_gamma1_a * dt2, r * s.d_gamma2_a * dt3);
        let (v_acc, p_acc) = (r * s.gamma1 * dt, r * s.gamma2 * dt2);
        StepMatrices {
            exp_theta: so3::exp(&theta),
            // Jr(θ) = Jl(θ)ᵀ = Γ₁ᵀ, from the series (no cancellation at small angles).
            phi_g: s.gamma1.transpose() * dt * input.m_g,
            p_phi: -r * hat(&s.gamma2_a) * dt2,
            v_phi: -r * hat(&s.gamma1_a) * dt,
            p_a: p_acc * input.m_a,
            p_g: p_acc * input.m_ag + p_w * input.m_g,
            v_a: v_acc * input.m_a,
            v_g: v_acc * input.m_ag + v_w * input.m_g,
            position_increment: r * s.gamma2_a * dt2,
            velocity_increment: r * s.gamma1_a * dt,
        }
    }

    /// `Σ ← A Σ Aᵀ + B Q Bᵀ` for both covariances. The combined one, `[[S, C], [Cᵀ, P]]` with
    /// `F = [[A, B], [0, I]]` (the bias errors enter as the sample's noise does), becomes
    /// `[[A S Aᵀ + M Bᵀ + B (A C)ᵀ, M], [Mᵀ, P]]` with `M = A C + B P`; products with `A`
    /// use its blocks ([`StepMatrices::left`]).
    fn propagate_covariances(&mut self, m: &StepMatrices, dt: f64) {
        let mut b = SMatrix::<f64, 9, 6>::zeros();
        b.fixed_view_mut::<3, 3>(0, 3).copy_from(&m.phi_g);
        b.fixed_view_mut::<3, 3>(3, 0).copy_from(&m.p_a);
        b.fixed_view_mut::<3, 3>(3, 3).copy_from(&m.p_g);
        b.fixed_view_mut::<3, 3>(6, 0).copy_from(&m.v_a);
        b.fixed_view_mut::<3, 3>(6, 3).copy_from(&m.v_g);

        let p = &self.params;
        let (qa, qg) = (
            p.accel_noise_density.powi(2) / dt,
            p.gyro_noise_density.powi(2) / dt,
        );
        let mut bq = b;
        bq.columns_mut(0, 3).scale_mut(qa);
        bq.columns_mut(3, 3).scale_mut(qg);
        let noise = bq * b.transpose();

        self.covariance = m.sandwich(&self.covariance, dt) + noise;

        let c = &mut self.combined_covariance;
        let s = c.fixed_view::<9, 9>(0, 0).into_owned();
        let cross = c.fixed_view::<9, 6>(0, 9).into_owned();
        let bias = c.fixed_view::<6, 6>(9, 9).into_owned();
        let a_cross = m.left(&cross, dt);
        let top_right = a_cross + b * bias;
        let top_left =
            m.sandwich(&s, dt) + top_right * b.transpose() + b * a_cross.transpose() + noise;
        c.fixed_view_mut::<9, 9>(0, 0).copy_from(&top_left);
        c.fixed_view_mut::<9, 6>(0, 9).copy_from(&top_right);
        c.fixed_view_mut::<6, 9>(9, 0)
            .copy_from(&top_right.transpose());
        let (wa, wg) = (
            p.accel_bias_random_walk.powi(2) * dt,
            p.gyro_bias_random_walk.powi(2) * dt,
        );
        for k in 0..3 {
            c[(9 + k, 9 + k)] += wa;
            c[(12 + k, 12 + k)] += wg;
        }
    }

    /// The deltas and the bias Jacobians after the sample.
    fn advance(&mut self, m: &StepMatrices, dt: f64) {
        let j = &mut self.jacobians;
        let d = &mut self.deltas;
        // Each update reads the others' values before the sample.
        j.position_accel += j.velocity_accel * dt - m.p_a;
        j.position_gyro += j.velocity_gyro * dt + m.p_phi * j.rotation_gyro - m.p_g;
        j.velocity_accel -= m.v_a;
        j.velocity_gyro += m.v_phi * j.rotation_gyro - m.v_g;
        j.rotation_gyro =
            m.exp_theta.to_rotation_matrix().into_inner().transpose() * j.rotation_gyro - m.phi_g;
        d.position += d.velocity * dt + m.position_increment;
        d.velocity += m.velocity_increment;
        d.rotation *= m.exp_theta;
        self.delta_t += dt;
        self.samples += 1;
    }
}

impl PreintegratedImu {
    /// The parameters the samples were integrated with.
    pub fn params(&self) -> &ImuParams {
        &self.params
    }

    /// The bias estimate the samples were integrated with (`b̄`).
    pub fn bias(&self) -> &ImuBias {
        &self.bias
    }

    /// How many samples were integrated.
    pub fn samples(&self) -> usize {
        self.samples
    }

    /// `Δt`, the integrated time (s).
    pub fn delta_t(&self) -> f64 {
        self.delta_t
    }

    /// The deltas at the integration bias `b̄`.
    pub fn deltas(&self) -> &Deltas {
        &self.deltas
    }

    /// The deltas' Jacobians in the bias, at `b̄`.
    pub fn bias_jacobians(&self) -> &BiasJacobians {
        &self.jacobians
    }

    /// The deltas' covariance, `[δφ, δp, δv]` (9×9; GTSAM's `preintMeasCov` order).
    pub fn covariance(&self) -> &SMatrix<f64, 9, 9> {
        &self.covariance
    }

    /// The covariance of the deltas and the bias change, `[δφ, δp, δv, δbₐ, δb_g]` (15×15),
    /// with the bias random walk ([`CombinedImuFactor`](super::CombinedImuFactor)'s).
    pub fn combined_covariance(&self) -> &SMatrix<f64, 15, 15> {
        &self.combined_covariance
    }

    /// The deltas for the bias `bias`, corrected to first order from `b̄`:
    /// `ΔR Exp(J_R δb_g)`, `Δp + J_pa δbₐ + J_pg δb_g`, `Δv + J_va δbₐ + J_vg δb_g`.
    pub fn corrected(&self, bias: &ImuBias) -> Deltas {
        let (da, dg) = (bias.accel - self.bias.accel, bias.gyro - self.bias.gyro);
        let j = &self.jacobians;
        Deltas {
            rotation: self.deltas.rotation * so3::exp(&(j.rotation_gyro * dg)),
            position: self.deltas.position + j.position_accel * da + j.position_gyro * dg,
            velocity: self.deltas.velocity + j.velocity_accel * da + j.velocity_gyro * dg,
        }
    }

    /// The state at the end of the interval from `start` and `bias`:
    /// `Rⱼ = Rᵢ ΔR`, `pⱼ = pᵢ + vᵢ Δt + ½ g Δt² + Rᵢ Δp`, `vⱼ = vᵢ + g Δt + Rᵢ Δv`.
    pub fn predict(&self, start: &NavState, bias: &ImuBias) -> NavState {
        let d = self.corrected(bias);
        let (g, dt) = (self.params.gravity, self.delta_t);
        let r = start.pose.rotation;
        let position =
            start.pose.translation + start.velocity * dt + g * (0.5 * dt * dt) + r * d.position;
        NavState {
            pose: crate::geometry::SE3::new(r * d.rotation, position),
            velocity: start.velocity + g * dt + r * d.velocity,
        }
    }
}
