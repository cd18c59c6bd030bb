//! UKF localisation (Probabilistic Robotics Table 7.4): sigma points of the pose augmented
//! with the noise, so that the noise goes through the models instead of being linearised.
//!
//! - Motion: the sigma points of `(x, δu) ~ N((μ, 0), diag(Σ, M))` go through
//!   `x′ = g(u + δu, x)`; `μ̄` is their weighted mean (circular in θ), `Σ̄` their spread plus
//!   the model's isotropic floor.
//! - Each sighting: the sigma points of `(x, δz) ~ N((μ̄, 0), diag(Σ̄, Q))` go through
//!   `ẑ = h(x, mⱼ) + δz`; with their mean `ẑ`, spread `S` and cross covariance `Σˣᶻ`,
//!   `K = Σˣᶻ S⁻¹`, `μ ← μ̄ + K(z − ẑ)`, `Σ ← Σ̄ − K S Kᵀ`. (The table reuses the motion's
//!   sigma points for one sighting; a scan of several is processed one sighting at a time,
//!   each from fresh points of the current belief.)
//! - Correspondences: the given id, or EKF localisation's maximum-likelihood choice inside
//!   the gate (which also skips landmarks too close to linearise).

use nalgebra::{DMatrix, DVector, Matrix2, Matrix3, Vector3};

use super::ekf::{correspond, kalman_update};
use super::{LandmarkMap, Localizer};
use crate::filter::{Motion, Observation, UnscentedError, UnscentedParams, unscented_transform};
use crate::geometry::{SE2, wrap_angle};
use crate::models::{RangeBearingNoise, range_bearing};

/// The UKF localiser.
#[derive(Clone, Debug)]
pub struct UkfLocalizer {
    mean: Vector3<f64>,
    covariance: Matrix3<f64>,
    map: LandmarkMap,
    noise: RangeBearingNoise,
    params: UnscentedParams,
    gate: f64,
    /// Motion or sighting updates whose sigma points did not exist (the covariance lost
    /// definiteness numerically); those fell back to EKF localisation's formulas.
    linearised_updates: usize,
}

/// `diag(a, b)`.
fn block_diagonal(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    let n = a.nrows() + b.nrows();
    let mut m = DMatrix::zeros(n, n);
    m.view_mut((0, 0), a.shape()).copy_from(a);
    m.view_mut(a.shape(), b.shape()).copy_from(b);
    m
}

fn dynamic(m: &Matrix3<f64>) -> DMatrix<f64> {
    DMatrix::from_column_slice(3, 3, m.as_slice())
}

impl UkfLocalizer {
    /// Starts from `N(initial, covariance)` on `map`; `gate` as in
    /// [`EkfLocalizer::new`](super::EkfLocalizer::new). Fails on sigma-point parameters that
    /// cannot work.
    pub fn new(
        initial: &SE2,
        covariance: Matrix3<f64>,
        map: LandmarkMap,
        noise: RangeBearingNoise,
        params: UnscentedParams,
        gate: f64,
    ) -> Result<Self, UnscentedError> {
        crate::filter::sigma_points(&DVector::zeros(5), &DMatrix::identity(5, 5), &params)?;
        Ok(Self {
            mean: initial.to_vector(),
            covariance,
            map,
            noise,
            params,
            gate,
            linearised_updates: 0,
        })
    }

    /// How many updates fell back to the linearised formulas (see the field).
    pub fn linearised_updates(&self) -> usize {
        self.linearised_updates
    }

    fn params(&self, angle: usize) -> UnscentedParams {
        UnscentedParams {
            angles: vec![angle],
            ..self.params.clone()
        }
    }

    fn predict_unscented(&mut self, motion: &Motion) -> Result<(), UnscentedError> {
        let (_, m, floor) = motion.control_noise();
        let c = m.nrows();
        let mut mean = DVector::zeros(3 + c);
        mean.rows_mut(0, 3).copy_from(&self.mean);
        let cov = block_diagonal(&dynamic(&self.covariance), &m);
        let t = unscented_transform(&mean, &cov, &self.params(2), |a| {
            let x = Vector3::new(a[0], a[1], a[2]);
            let next = motion.apply_perturbed(&x, a.rows(3, c).as_slice());
            DVector::from_column_slice(next.as_slice())
        })?;
        self.mean = Vector3::new(t.mean[0], t.mean[1], wrap_angle(t.mean[2]));
        self.covariance =
            Matrix3::from_fn(|r, k| t.covariance[(r, k)]) + Matrix3::identity() * floor;
        Ok(())
    }

    fn update_unscented(&mut self, o: &Observation, slot: usize) -> Result<(), UnscentedError> {
        let m = self.map.positions()[slot];
        let mut mean = DVector::zeros(5);
        mean.rows_mut(0, 3).copy_from(&self.mean);
        let q = self.noise.covariance();
        let cov = block_diagonal(
            &dynamic(&self.covariance),
            &DMatrix::from_column_slice(2, 2, q.as_slice()),
        );
        let t = unscented_transform(&mean, &cov, &self.params(1), |a| {
            let x = Vector3::new(a[0], a[1], a[2]);
            let (z, _, _) = range_bearing(&x, &m).map_or(
                (
                    crate::models::RangeBearing {
                        range: 0.0,
                        bearing: 0.0,
                    },
                    Default::default(),
                    Default::default(),
                ),
                |h| h,
            );
            DVector::from_column_slice(&[z.range + a[3], z.bearing + a[4]])
        })?;
        let s = Matrix2::new(
            t.covariance[(0, 0)],
            t.covariance[(0, 1)],
            t.covariance[(1, 0)],
            t.covariance[(1, 1)],
        );
        let Some(s_inv) = s.try_inverse() else {
            return Ok(());
        };
        let cross = nalgebra::Matrix3x2::from_fn(|r, k| t.cross_covariance[(r, k)]);
        let gain = cross * s_inv;
        let nu = nalgebra::Vector2::new(o.z.range - t.mean[0], wrap_angle(o.z.bearing - t.mean[1]));
        self.mean += gain * nu;
        self.mean.z = wrap_angle(self.mean.z);
        self.covariance -= gain * s * gain.transpose();
        self.covariance = (self.covariance + self.covariance.transpose()) * 0.5;
        Ok(())
    }
}

impl Localizer for UkfLocalizer {
    fn predict(&mut self, motion: &Motion) {
        if self.predict_unscented(motion).is_err() {
            self.linearised_updates += 1;
            let (next, g, r) = motion.apply(&self.mean);
            self.mean = Vector3::new(next.x, next.y, wrap_angle(next.z));
            self.covariance = g * self.covariance * g.transpose() + r;
        }
    }

    fn correct(&mut self, observations: &[Observation]) {
        for o in observations {
            let Some((slot, l, _)) = correspond(
                &self.mean,
                &self.covariance,
                o,
                &self.map,
                &self.noise,
                self.gate,
            ) else {
                continue;
            };
            if self.update_unscented(o, slot).is_err() {
                self.linearised_updates += 1;
                kalman_update(&mut self.mean, &mut self.covariance, &o.z, &l);
            }
        }
    }

    fn estimate(&self) -> (SE2, Matrix3<f64>) {
        (
            SE2::new(self.mean.x, self.mean.y, self.mean.z),
            self.covariance,
        )
    }

    fn belief_size(&self) -> usize {
        1
    }
}
