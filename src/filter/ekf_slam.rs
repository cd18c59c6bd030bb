//! EKF-SLAM (Probabilistic Robotics ch. 10): the joint Gaussian over the robot pose and all
//! landmarks, `μ = (x, y, θ, m₁ₓ, m₁ᵧ, …)`, `Σ` dense.
//!
//! - Motion (`EKF_SLAM` lines 2–5): only the robot block and the robot–landmark cross terms
//!   change, `Σ_rr ← G Σ_rr Gᵀ + R`, `Σ_rm ← G Σ_rm`: O(N).
//! - Correction: `S = H Σ Hᵀ + Q`, `K = Σ Hᵀ S⁻¹`, `μ ← μ + K (z − ẑ)`, and the Joseph form
//!   `Σ ← (I − K H) Σ (I − K H)ᵀ + K Q Kᵀ`, evaluated in O(N²) through `P = H Σ` (H has five
//!   non-zero columns): `Σ − K P − Pᵀ Kᵀ + K S Kᵀ`, then symmetrised.
//! - New landmarks are initialised with the inverse measurement model and its full
//!   cross-covariance (`Σ_mm = Jₓ Σ_rr Jₓᵀ + J_z Q J_zᵀ`, `Σ_m· = Jₓ Σ_r·`).
//! - `Correspondence::Known` is `EKF_SLAM_known_correspondences` (Table 10.1);
//!   `Correspondence::MaximumLikelihood` is `EKF_SLAM` with unknown correspondences (Table 10.2):
//!   nearest neighbour in Mahalanobis distance with a gate, plus a provisional landmark list
//!   and a landmark existence counter against spurious sightings (the lecture notes' remedies).

use nalgebra::{DMatrix, DVector, Matrix2, Matrix2x3, Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::association::{
    Association, AssociationOptions, Correspondence, Observation, ProvisionalList,
    ProvisionalOutcome, nearest,
};
use crate::geometry::{SE2, wrap_angle};
use crate::models::{
    RangeBearing, RangeBearingNoise, innovation, inverse_range_bearing, range_bearing,
};

/// A landmark in the state.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct MapLandmark {
    /// The external id (known correspondences) or a running number (unknown).
    pub id: usize,
    existence: i32,
}

/// EKF-SLAM's motion update of a joint Gaussian `(μ, Σ)` whose first three entries are the
/// robot: `μ_r ← g(u, μ)`, `Σ_rr ← G Σ_rr Gᵀ + R`, `Σ_rm ← G Σ_rm` (O(N)). UKF-SLAM falls
/// back to it when its sigma points do not exist.
pub(super) fn linearised_motion_update(
    mean: &mut DVector<f64>,
    covariance: &mut DMatrix<f64>,
    robot: &Vector3<f64>,
    g: &Matrix3<f64>,
    r: &Matrix3<f64>,
) {
    let n = mean.len();
    mean[0] = robot.x;
    mean[1] = robot.y;
    mean[2] = wrap_angle(robot.z);
    let rr: Matrix3<f64> = covariance.fixed_view::<3, 3>(0, 0).into_owned();
    covariance
        .fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(g * rr * g.transpose() + r));
    if n > 3 {
        let cross = g * covariance.view((0, 3), (3, n - 3));
        covariance.view_mut((0, 3), (3, n - 3)).copy_from(&cross);
        covariance
            .view_mut((3, 0), (n - 3, 3))
            .copy_from(&cross.transpose());
    }
}

/// The EKF-SLAM estimator.
#[derive(Clone)]
pub struct EkfSlam {
    mean: DVector<f64>,
    covariance: DMatrix<f64>,
    landmarks: Vec<MapLandmark>,
    provisional: ProvisionalList,
    noise: RangeBearingNoise,
    correspondence: Correspondence,
    step: usize,
    created: usize,
    removed: usize,
    /// Normalised innovation squared `νᵀ S⁻¹ ν` of every correction so far.
    nis: Vec<f64>,
}

/// The 2×2 innovation covariance and the blocks needed for landmark `j` (robot + landmark only).
struct Prediction {
    z: RangeBearing,
    hx: Matrix2x3<f64>,
    hm: Matrix2<f64>,
    s: Matrix2<f64>,
}

impl EkfSlam {
    /// Starts at a known pose with covariance `initial_covariance` and no landmarks.
    pub fn new(
        initial: &SE2,
        initial_covariance: Matrix3<f64>,
        noise: RangeBearingNoise,
        correspondence: Correspondence,
    ) -> Self {
        let mut covariance = DMatrix::zeros(3, 3);
        covariance.copy_from(&initial_covariance);
        Self {
            mean: DVector::from_column_slice(initial.to_vector().as_slice()),
            covariance,
            landmarks: Vec::new(),
            provisional: ProvisionalList::default(),
            noise,
            correspondence,
            step: 0,
            created: 0,
            removed: 0,
            nis: Vec::new(),
        }
    }

    /// The robot's mean pose.
    pub fn pose(&self) -> SE2 {
        SE2::new(self.mean[0], self.mean[1], self.mean[2])
    }

    /// The robot's 3 × 3 covariance block.
    pub fn pose_covariance(&self) -> Matrix3<f64> {
        self.covariance.fixed_view::<3, 3>(0, 0).into_owned()
    }

    /// The joint mean `[x, y, θ, m₁ₓ, m₁ᵧ, …]`.
    pub fn mean(&self) -> &DVector<f64> {
        &self.mean
    }

    /// The joint covariance, in the mean's order.
    pub fn covariance(&self) -> &DMatrix<f64> {
        &self.covariance
    }

    /// The mapped landmarks, in the state's order.
    pub fn landmarks(&self) -> &[MapLandmark] {
        &self.landmarks
    }

    /// Position and covariance of the k-th mapped landmark.
    pub fn landmark(&self, k: usize) -> (Vector2<f64>, Matrix2<f64>) {
        let o = 3 + 2 * k;
        (
            Vector2::new(self.mean[o], self.mean[o + 1]),
            self.covariance.fixed_view::<2, 2>(o, o).into_owned(),
        )
    }

    /// Landmarks added to and removed from the map so far.
    pub fn landmark_counts(&self) -> (usize, usize) {
        (self.created, self.removed)
    }

    /// The motion update given the model's output: new robot mean `g(u, μ)`, `G = ∂g/∂x` and
    /// the motion covariance `R` in state space (`V M Vᵀ` plus any floor).
    pub fn predict(&mut self, robot: &Vector3<f64>, g: &Matrix3<f64>, r: &Matrix3<f64>) {
        linearised_motion_update(&mut self.mean, &mut self.covariance, robot, g, r);
        self.step += 1;
    }

    fn predict_sighting(&self, k: usize) -> Option<Prediction> {
        let o = 3 + 2 * k;
        let x = Vector3::new(self.mean[0], self.mean[1], self.mean[2]);
        let (z, hx, hm) = range_bearing(&x, &Vector2::new(self.mean[o], self.mean[o + 1]))?;
        let rr = self.pose_covariance();
        let rm: nalgebra::Matrix3x2<f64> = self.covariance.fixed_view::<3, 2>(0, o).into_owned();
        let mm: Matrix2<f64> = self.covariance.fixed_view::<2, 2>(o, o).into_owned();
        let s = hx * rr * hx.transpose()
            + hx * rm * hm.transpose()
            + hm * rm.transpose() * hx.transpose()
            + hm * mm * hm.transpose()
            + self.noise.covariance();
        Some(Prediction { z, hx, hm, s })
    }

    /// The EKF correction with the sighting of mapped landmark `k`.
    /// Skipped (false) when the landmark is predicted too close to linearise
    /// ([`RangeBearingNoise::linearisable`]).
    fn correct_with(&mut self, k: usize, z: &RangeBearing, p: &Prediction) -> bool {
        if !self.noise.linearisable(&p.z) {
            return false;
        }
        let q = self.noise.covariance();
        let nu = innovation(z, &p.z);
        if let Some(s_inv) = p.s.try_inverse() {
            self.nis.push((nu.transpose() * s_inv * nu)[(0, 0)]);
        }
        self.update(k, &p.hx, &p.hm, &nu, &q)
    }

    /// `νᵀ S⁻¹ ν` of every range-bearing correction so far (chi-square with 2 dof if consistent).
    pub fn nis(&self) -> &[f64] {
        &self.nis
    }

    /// The EKF correction for a 2D measurement whose Jacobian touches only the robot (`hx`) and
    /// mapped landmark `k` (`hm`), with innovation `nu` and noise `q`. Returns false (and changes
    /// nothing) if the innovation covariance is singular.
    pub fn update(
        &mut self,
        k: usize,
        hx: &Matrix2x3<f64>,
        hm: &Matrix2<f64>,
        nu: &Vector2<f64>,
        q: &Matrix2<f64>,
    ) -> bool {
        let n = self.mean.len();
        let o = 3 + 2 * k;
        // P = H Σ (2 × n), S = P Hᵀ + Q, K = Pᵀ S⁻¹ (n × 2).
        let ph: DMatrix<f64> = DMatrix::from_fn(2, n, |r, c| {
            (0..3)
                .map(|i| hx[(r, i)] * self.covariance[(i, c)])
                .sum::<f64>()
                + (0..2)
                    .map(|i| hm[(r, i)] * self.covariance[(o + i, c)])
                    .sum::<f64>()
        });
        let s = Matrix2::from_fn(|r, c| {
            (0..3).map(|i| ph[(r, i)] * hx[(c, i)]).sum::<f64>()
                + (0..2).map(|i| ph[(r, o + i)] * hm[(c, i)]).sum::<f64>()
        }) + q;
        let Some(s_inv) = s.try_inverse() else {
            return false;
        };
        let k_gain = ph.transpose() * s_inv;
        self.mean += &k_gain * nu;
        self.mean[2] = wrap_angle(self.mean[2]);
        // Joseph form: Σ − K P − Pᵀ Kᵀ + K S Kᵀ.
        let ks = &k_gain * s;
        for i in 0..2 {
            let (kc, pr, ksc) = (
                k_gain.column(i).into_owned(),
                ph.row(i).transpose(),
                ks.column(i).into_owned(),
            );
            self.covariance.ger(-1.0, &kc, &pr, 1.0);
            self.covariance.ger(-1.0, &pr, &kc, 1.0);
            self.covariance.ger(1.0, &ksc, &kc, 1.0);
        }
        true
    }

    /// A filter over a given Gaussian whose state already holds landmarks with external ids `ids`.
    pub fn from_gaussian(
        mean: DVector<f64>,
        covariance: DMatrix<f64>,
        ids: &[usize],
        noise: RangeBearingNoise,
        correspondence: Correspondence,
    ) -> Self {
        assert_eq!(
            mean.len(),
            3 + 2 * ids.len(),
            "state is the pose and two entries per landmark"
        );
        let landmarks = ids
            .iter()
            .map(|&id| MapLandmark { id, existence: 1 })
            .collect();
        let next_id = ids.iter().max().map_or(0, |m| m + 1);
        let provisional = ProvisionalList::numbered_from(next_id);
        Self {
            mean,
            covariance,
            landmarks,
            provisional,
            noise,
            correspondence,
            step: 0,
            created: 0,
            removed: 0,
            nis: Vec::new(),
        }
    }

    /// Appends a landmark initialised from `z` with the full cross-covariance.
    fn add_landmark(&mut self, z: &RangeBearing, id: usize) {
        let n = self.mean.len();
        let x = Vector3::new(self.mean[0], self.mean[1], self.mean[2]);
        let (m, jx, jz) = inverse_range_bearing(&x, z);
        let cross: DMatrix<f64> = DMatrix::from_fn(2, n, |r, c| {
            (0..3).map(|i| jx[(r, i)] * self.covariance[(i, c)]).sum()
        });
        let rr = self.pose_covariance();
        let mut mean = std::mem::take(&mut self.mean).resize_vertically(n + 2, 0.0);
        mean[n] = m.x;
        mean[n + 1] = m.y;
        let mut cov = std::mem::take(&mut self.covariance).resize(n + 2, n + 2, 0.0);
        cov.view_mut((n, 0), (2, n)).copy_from(&cross);
        cov.view_mut((0, n), (n, 2)).copy_from(&cross.transpose());
        cov.fixed_view_mut::<2, 2>(n, n)
            .copy_from(&(jx * rr * jx.transpose() + jz * self.noise.covariance() * jz.transpose()));
        self.mean = mean;
        self.covariance = cov;
        self.landmarks.push(MapLandmark { id, existence: 1 });
        self.created += 1;
    }

    fn remove_landmark(&mut self, k: usize) {
        let o = 3 + 2 * k;
        self.mean = std::mem::take(&mut self.mean).remove_rows(o, 2);
        self.covariance = std::mem::take(&mut self.covariance)
            .remove_rows(o, 2)
            .remove_columns(o, 2);
        self.landmarks.remove(k);
        self.removed += 1;
    }

    /// Processes the sightings of one step; returns what was done with each.
    pub fn correct(&mut self, observations: &[Observation]) -> Vec<Association> {
        let decisions: Vec<Association> = match self.correspondence {
            Correspondence::Known => observations.iter().map(|o| self.correct_known(o)).collect(),
            Correspondence::MaximumLikelihood(options) => {
                self.correct_unknown(observations, &options)
            }
        };
        // Keep Σ exactly symmetric.
        let n = self.covariance.nrows();
        for c in 0..n {
            for r in c + 1..n {
                let v = 0.5 * (self.covariance[(r, c)] + self.covariance[(c, r)]);
                self.covariance[(r, c)] = v;
                self.covariance[(c, r)] = v;
            }
        }
        decisions
    }

    fn correct_known(&mut self, o: &Observation) -> Association {
        let Some(id) = o.landmark else {
            return Association::Ignored;
        };
        match self.landmarks.iter().position(|l| l.id == id) {
            None => {
                self.add_landmark(&o.z, id);
                Association::New(id)
            }
            Some(k) => match self.predict_sighting(k) {
                Some(p) if self.correct_with(k, &o.z, &p) => Association::Mapped(id),
                _ => Association::Ignored,
            },
        }
    }

    fn correct_unknown(
        &mut self,
        observations: &[Observation],
        options: &AssociationOptions,
    ) -> Vec<Association> {
        let mut seen = vec![false; self.landmarks.len()];
        let mut decisions = Vec::with_capacity(observations.len());
        for o in observations {
            // Nearest mapped landmark in Mahalanobis distance.
            let best = nearest(
                &o.z,
                (0..self.landmarks.len()).filter_map(|k| {
                    self.predict_sighting(k)
                        .map(|p| (k, p.z, p.s, p))
                        .map(|(k, z, s, p)| (k, p, z, s))
                }),
            );
            let best_d2 = best.as_ref().map(|(_, d, _)| *d).unwrap_or(f64::INFINITY);
            if let Some((k, d2, p)) = best
                && d2 < options.gate
            {
                let label = self.landmarks[k].id;
                if self.correct_with(k, &o.z, &p) {
                    seen.resize(self.landmarks.len(), true); // landmarks promoted this step count as seen
                    seen[k] = true;
                    let l = &mut self.landmarks[k];
                    l.existence = (l.existence + 1).min(options.max_existence);
                    decisions.push(Association::Mapped(label));
                } else {
                    decisions.push(Association::Ignored);
                }
                continue;
            }
            if best_d2 < options.new_landmark {
                decisions.push(Association::Ignored);
                continue;
            }
            decisions.push(self.match_provisional(o, options));
        }
        seen.resize(self.landmarks.len(), true);
        self.forget(&seen, options);
        decisions
    }

    /// Matches a sighting against the provisional list, mapping a confirmed landmark.
    fn match_provisional(&mut self, o: &Observation, options: &AssociationOptions) -> Association {
        let x = Vector3::new(self.mean[0], self.mean[1], self.mean[2]);
        let (rr, q) = (self.pose_covariance(), self.noise.covariance());
        match self
            .provisional
            .observe(&o.z, &x, &rr, &q, self.step, options)
        {
            ProvisionalOutcome::Matched(id) => Association::Provisional(id),
            ProvisionalOutcome::Confirmed(id) => {
                self.add_landmark(&o.z, id);
                Association::Provisional(id)
            }
            ProvisionalOutcome::Started(id) => Association::New(id),
        }
    }

    /// Existence counters and the provisional timeout.
    fn forget(&mut self, seen: &[bool], options: &AssociationOptions) {
        self.provisional.forget(self.step, options);
        for k in (0..seen.len()).rev() {
            if seen[k] {
                continue;
            }
            let in_view = self.predict_sighting(k).is_some_and(|p| {
                p.z.range < options.max_range * 0.9
                    && p.z.bearing.abs() < options.field_of_view / 2.0 * 0.9
            });
            if in_view {
                self.landmarks[k].existence -= 1;
                if self.landmarks[k].existence < 0 {
                    self.remove_landmark(k);
                }
            }
        }
    }

    /// Innovation covariance `H Σ Hᵀ + Q` of a hypothetical sighting of mapped landmark `k`.
    pub fn innovation_covariance(&self, k: usize) -> Option<Matrix2<f64>> {
        self.predict_sighting(k).map(|p| p.s)
    }
}

impl super::online::OnlineSlam for EkfSlam {
    fn pose(&self) -> SE2 {
        EkfSlam::pose(self)
    }

    fn pose_covariance(&self) -> Matrix3<f64> {
        EkfSlam::pose_covariance(self)
    }

    fn predict(&mut self, motion: &super::online::Motion) {
        let (robot, g, r) = motion.apply(&EkfSlam::pose(self).to_vector());
        EkfSlam::predict(self, &robot, &g, &r)
    }

    fn correct(&mut self, observations: &[Observation]) -> Vec<Association> {
        EkfSlam::correct(self, observations)
    }

    fn map(&self) -> Vec<(usize, Vector2<f64>, Matrix2<f64>)> {
        (0..self.landmarks.len())
            .map(|k| {
                let (m, c) = self.landmark(k);
                (self.landmarks[k].id, m, c)
            })
            .collect()
    }

    fn landmark_counts(&self) -> (usize, usize) {
        EkfSlam::landmark_counts(self)
    }

    fn nis(&self) -> &[f64] {
        EkfSlam::nis(self)
    }

    /// The mean and the dense covariance.
    fn state_bytes(&self) -> usize {
        let n = self.mean.len();
        std::mem::size_of::<f64>() * (n + n * n)
    }
}
