//! UKF-SLAM with known correspondences: the joint Gaussian of EKF-SLAM,
//! `μ = (x, y, θ, m₁ₓ, m₁ᵧ, …)`, propagated by the unscented transform instead of Jacobians
//! (Probabilistic Robotics ch. 3.4 and 7.7; the state grows with the landmarks).
//!
//! - Motion: the `2n + 1` sigma points of the whole state go through `g(u, x)` (landmarks
//!   unchanged), `μ′` and `Σ′` are their weighted mean (circular for θ) and spread, plus the
//!   motion noise `R` of the model at the mean in the robot block. (The seed's
//!   `UKF_localization` augments the state with the control and measurement noise instead;
//!   with additive noise the two agree to second order.)
//! - Correction, one sighting at a time: the sigma points through `h(x, mⱼ)` give `ẑ`, `S`
//!   (plus `Q`) and the cross covariance `C`; `K = C S⁻¹`, `μ ← μ + K(z − ẑ)`,
//!   `Σ ← Σ − K S Kᵀ`.
//! - A landmark seen for the first time enters from the inverse measurement model with its
//!   linearised covariance and cross covariance, as in EKF-SLAM.

use std::collections::HashMap;

use nalgebra::{DMatrix, DVector, Matrix2, Matrix3, Vector2, Vector3};

use super::association::{Association, Observation};
use super::ekf_slam::linearised_motion_update;
use super::online::{Motion, OnlineSlam};
use super::unscented::{UnscentedError, UnscentedParams, unscented_transform};
use crate::geometry::{SE2, wrap_angle};
use crate::models::{RangeBearingNoise, inverse_range_bearing, range_bearing};

/// The UKF-SLAM estimator (known correspondences).
#[derive(Clone)]
pub struct UkfSlam {
    mean: DVector<f64>,
    covariance: DMatrix<f64>,
    noise: RangeBearingNoise,
    params: UnscentedParams,
    /// External landmark id → slot in the state.
    slots: HashMap<usize, usize>,
    ids: Vec<usize>,
    nis: Vec<f64>,
    /// Steps where the covariance had lost positive definiteness numerically, so that no
    /// sigma points existed, and the step was linearised instead (EKF-SLAM's formulas).
    linearised_steps: usize,
}

impl UkfSlam {
    /// Starts at `initial` with robot covariance `covariance` (it may be zero: a tiny floor
    /// keeps the sigma points defined). `params`' `angles` are set by the filter.
    pub fn new(
        initial: &SE2,
        covariance: Matrix3<f64>,
        noise: RangeBearingNoise,
        params: UnscentedParams,
    ) -> Result<Self, UnscentedError> {
        // Check the parameters once on a 3-dimensional state.
        super::unscented::sigma_points(&DVector::zeros(3), &DMatrix::identity(3, 3), &params)?;
        let mut c = DMatrix::zeros(3, 3);
        c.copy_from(&covariance);
        Ok(Self {
            mean: DVector::from_column_slice(&[initial.t.x, initial.t.y, initial.theta]),
            covariance: c,
            noise,
            params,
            slots: HashMap::new(),
            ids: Vec::new(),
            nis: Vec::new(),
            linearised_steps: 0,
        })
    }

    /// A filter over a given Gaussian whose state already holds landmarks with external ids
    /// `ids` (`mean` is the pose then two entries per landmark).
    pub fn from_gaussian(
        mean: DVector<f64>,
        covariance: DMatrix<f64>,
        ids: &[usize],
        noise: RangeBearingNoise,
        params: UnscentedParams,
    ) -> Result<Self, UnscentedError> {
        assert_eq!(
            mean.len(),
            3 + 2 * ids.len(),
            "state is the pose and two entries per landmark"
        );
        let initial = SE2::new(mean[0], mean[1], mean[2]);
        let mut ukf = Self::new(&initial, Matrix3::zeros(), noise, params)?;
        ukf.mean = mean;
        ukf.covariance = covariance;
        ukf.slots = ids.iter().enumerate().map(|(k, &id)| (id, k)).collect();
        ukf.ids = ids.to_vec();
        Ok(ukf)
    }

    /// The state's covariance with a floor on its diagonal so that the sigma points exist
    /// when a block is exactly zero (the known start).
    fn spread(&self) -> DMatrix<f64> {
        let mut c = self.covariance.clone();
        for i in 0..c.nrows() {
            c[(i, i)] += 1e-12;
        }
        c
    }

    fn params_with_angles(&self, angles: Vec<usize>) -> UnscentedParams {
        UnscentedParams {
            angles,
            ..self.params.clone()
        }
    }

    /// The motion update (module docs).
    pub fn predict_motion(&mut self, motion: &Motion) -> Result<(), UnscentedError> {
        let robot = Vector3::new(self.mean[0], self.mean[1], self.mean[2]);
        let (_, _, r) = motion.apply(&robot);
        let t = unscented_transform(
            &self.mean,
            &self.spread(),
            &self.params_with_angles(vec![2]),
            |x| {
                let (next, _, _) = motion.apply(&Vector3::new(x[0], x[1], x[2]));
                let mut y = x.clone();
                y[0] = next.x;
                y[1] = next.y;
                y[2] = next.z;
                y
            },
        )?;
        self.mean = t.mean;
        self.mean[2] = wrap_angle(self.mean[2]);
        self.covariance = t.covariance;
        let mut rr = self.covariance.view_mut((0, 0), (3, 3));
        rr += r;
        Ok(())
    }

    /// EKF-SLAM's motion update, when the sigma points do not exist.
    fn predict_linearised(&mut self, motion: &Motion) {
        let robot = Vector3::new(self.mean[0], self.mean[1], self.mean[2]);
        let (next, g, r) = motion.apply(&robot);
        linearised_motion_update(&mut self.mean, &mut self.covariance, &next, &g, &r);
    }

    /// How many steps fell back to the linearised formulas (see the field).
    pub fn linearised_steps(&self) -> usize {
        self.linearised_steps
    }

    /// Adds landmark `id` from sighting `z` (inverse model, linearised covariance).
    fn add_landmark(&mut self, id: usize, z: &crate::models::RangeBearing) {
        let robot = Vector3::new(self.mean[0], self.mean[1], self.mean[2]);
        let (m, jx, jz) = inverse_range_bearing(&robot, z);
        let n = self.mean.len();
        let mut mean = self.mean.clone().insert_rows(n, 2, 0.0);
        mean[n] = m.x;
        mean[n + 1] = m.y;
        let mut cov = DMatrix::zeros(n + 2, n + 2);
        cov.view_mut((0, 0), (n, n)).copy_from(&self.covariance);
        let rx = self.covariance.view((0, 0), (3, n)).into_owned();
        let cross = jx * rx; // 2 × n
        cov.view_mut((n, 0), (2, n)).copy_from(&cross);
        cov.view_mut((0, n), (n, 2)).copy_from(&cross.transpose());
        let rr: Matrix3<f64> = self.covariance.fixed_view::<3, 3>(0, 0).into_owned();
        let mm = jx * rr * jx.transpose() + jz * self.noise.covariance() * jz.transpose();
        cov.view_mut((n, n), (2, 2)).copy_from(&mm);
        self.mean = mean;
        self.covariance = cov;
        self.slots.insert(id, self.ids.len());
        self.ids.push(id);
    }

    /// One sighting of mapped landmark slot `k` (module docs).
    fn update(&mut self, k: usize, z: &crate::models::RangeBearing) -> Result<(), UnscentedError> {
        let o = 3 + 2 * k;
        let t = unscented_transform(
            &self.mean,
            &self.spread(),
            &self.params_with_angles(vec![1]),
            |x| {
                let robot = Vector3::new(x[0], x[1], x[2]);
                let m = Vector2::new(x[o], x[o + 1]);
                let (h, _, _) = range_bearing(&robot, &m).unwrap_or((
                    crate::models::RangeBearing {
                        range: 0.0,
                        bearing: 0.0,
                    },
                    Default::default(),
                    Default::default(),
                ));
                DVector::from_column_slice(&[h.range, h.bearing])
            },
        )?;
        let q = self.noise.covariance();
        let s = Matrix2::new(
            t.covariance[(0, 0)] + q[(0, 0)],
            t.covariance[(0, 1)] + q[(0, 1)],
            t.covariance[(1, 0)] + q[(1, 0)],
            t.covariance[(1, 1)] + q[(1, 1)],
        );
        let Some(s_inv) = s.try_inverse() else {
            return Ok(());
        };
        let nu = Vector2::new(z.range - t.mean[0], wrap_angle(z.bearing - t.mean[1]));
        self.nis.push((nu.transpose() * s_inv * nu)[(0, 0)]);
        let s_dyn = DMatrix::from_column_slice(2, 2, s.as_slice());
        let k_gain = &t.cross_covariance * DMatrix::from_column_slice(2, 2, s_inv.as_slice());
        self.mean += &k_gain * DVector::from_column_slice(nu.as_slice());
        self.mean[2] = wrap_angle(self.mean[2]);
        let update = &k_gain * s_dyn * k_gain.transpose();
        self.covariance -= update;
        self.covariance = (&self.covariance + self.covariance.transpose()) * 0.5;
        Ok(())
    }

    /// The corrections of one step (known correspondences; unlabelled sightings are
    /// ignored).
    pub fn correct_known(
        &mut self,
        observations: &[Observation],
    ) -> Result<Vec<Association>, UnscentedError> {
        let mut out = Vec::with_capacity(observations.len());
        for o in observations {
            let Some(id) = o.landmark else {
                out.push(Association::Ignored);
                continue;
            };
            match self.slots.get(&id) {
                Some(&k) => {
                    self.update(k, &o.z)?;
                    out.push(Association::Mapped(id));
                }
                None => {
                    self.add_landmark(id, &o.z);
                    out.push(Association::New(id));
                }
            }
        }
        Ok(out)
    }

    /// The robot pose estimate.
    pub fn pose(&self) -> SE2 {
        SE2::new(self.mean[0], self.mean[1], self.mean[2])
    }
}

impl OnlineSlam for UkfSlam {
    fn pose(&self) -> SE2 {
        UkfSlam::pose(self)
    }

    fn pose_covariance(&self) -> Matrix3<f64> {
        self.covariance.fixed_view::<3, 3>(0, 0).into_owned()
    }

    fn predict(&mut self, motion: &Motion) {
        if self.predict_motion(motion).is_err() {
            self.linearised_steps += 1;
            self.predict_linearised(motion);
        }
    }

    fn correct(&mut self, observations: &[Observation]) -> Vec<Association> {
        match self.correct_known(observations) {
            Ok(decisions) => decisions,
            Err(_) => {
                self.linearised_steps += 1;
                vec![Association::Ignored; observations.len()]
            }
        }
    }

    fn map(&self) -> Vec<(usize, Vector2<f64>, Matrix2<f64>)> {
        self.ids
            .iter()
            .enumerate()
            .map(|(k, &id)| {
                let o = 3 + 2 * k;
                (
                    id,
                    Vector2::new(self.mean[o], self.mean[o + 1]),
                    self.covariance.fixed_view::<2, 2>(o, o).into_owned(),
                )
            })
            .collect()
    }

    fn landmark_counts(&self) -> (usize, usize) {
        (self.ids.len(), 0)
    }

    fn nis(&self) -> &[f64] {
        &self.nis
    }

    fn state_bytes(&self) -> usize {
        let n = self.mean.len();
        std::mem::size_of::<f64>() * (n + n * n)
    }
}
