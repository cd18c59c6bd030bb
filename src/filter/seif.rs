//! The sparse extended information filter (Probabilistic Robotics ch. 12, Tables 12.2–12.5):
//! the SLAM posterior in information form `Ω y = ξ` over `y = (x, m₁, …, m_N)`, stored by
//! blocks: the robot block, robot–landmark links (the *active* landmarks) and landmark–landmark
//! links. Motion and measurements come from the same `models/` as EKF-SLAM and the graph.
//!
//! - Motion (`SEIF_motion_update`), exact for the linearised model: with `A = G⁻¹`,
//!   `Φ = Ω` except `Φ_xx = Aᵀ Ω_xx A`, `Φ_xk = Aᵀ Ω_xk`, and `C = (R⁻¹ + Φ_xx)⁻¹ = R (I + Φ_xx R)⁻¹`:
//!   `Ω̄ = Φ − Φ_{·x} C Φ_{x·}`, `ξ̄ = ξ + (Ω̄ − Ω) μ + Ω̄_{·x} δ` with `δ = g(u, μ) − μ_x`.
//!   Only the robot and the active landmarks are touched: constant time for a bounded active set.
//! - Measurement (`SEIF_measurement_update`): `Ω += Hᵀ Q⁻¹ H`, `ξ += Hᵀ Q⁻¹ (z − ẑ + H μ)`,
//!   `H` non-zero on the robot and the landmark only. A new landmark enters through the inverse
//!   model `m = m̂ + Jₓ (x − μₓ) + J_z n`, i.e. the factor `m − Jₓ x = c` with information
//!   `P = (J_z Q J_zᵀ)⁻¹` — the information form of EKF-SLAM's initialisation.
//! - Sparsification (`SEIF_sparsification`): when more than `k` landmarks are active, the
//!   least recently seen ones (`m₀`) are deactivated on the local block `S = {x, m⁺, m₀}`:
//!   `Ω̃ = Ω − Ω⁰_{·m₀}(Ω⁰_{m₀m₀})⁻¹Ω⁰_{m₀·} + Ω⁰_{·xm₀}(Ω⁰_{xm₀,xm₀})⁻¹Ω⁰_{xm₀·} − Ω_{·x}(Ω_xx)⁻¹Ω_{x·}`,
//!   `ξ̃ = ξ + (Ω̃ − Ω) μ`, after which the robot–`m₀` links are zero and are dropped.
//! - Mean recovery (`SEIF_update_state_estimate`): Gauss-Seidel relaxation
//!   `μᵢ ← Ω_ii⁻¹ (ξᵢ − Σ_{j≠i} Ω_ij μⱼ)` over the robot, the active landmarks, the landmarks
//!   about to be observed and a round-robin share of the passive ones; or the exact `μ = Ω⁻¹ ξ`
//!   (dense, a reference for tests).
//! - Unknown correspondences (`SEIF_correspondence_test`): `ẑ` and `S = H Σ Hᵀ + Q` with `Σ` the
//!   covariance of the robot and the candidate conditioned outside the active set, then the
//!   gate and provisional list shared with EKF-SLAM (`filter/association.rs`).

use std::collections::{BTreeMap, HashMap};

use nalgebra::{DMatrix, DVector, Matrix2, Matrix3, Matrix3x2, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::association::{
    Association, AssociationOptions, Correspondence, Observation, ProvisionalList,
    ProvisionalOutcome, nearest,
};
use crate::geometry::{SE2, wrap_angle};
use crate::models::{RangeBearing, RangeBearingNoise, inverse_range_bearing, range_bearing};

/// How the mean is recovered from `(Ω, ξ)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum MeanRecovery {
    /// Solve `Ω μ = ξ` after every update (dense: O(N³), for tests and small maps).
    Exact,
    /// Gauss-Seidel sweeps over the robot, the active landmarks and `passive_per_step` passive
    /// landmarks in turn.
    Relaxation {
        /// Gauss-Seidel sweeps per update.
        sweeps: usize,
        /// Passive landmarks relaxed per step, in round-robin order.
        passive_per_step: usize,
    },
}

/// The settings of a [`Seif`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeifOptions {
    /// The largest number of active landmarks (`None`: no sparsification).
    pub active_landmarks: Option<usize>,
    /// How the mean is recovered from the information form.
    pub recovery: MeanRecovery,
    /// Known landmark ids, or maximum-likelihood association (`SEIF_correspondence_test`) with
    /// the EKF's gate and provisional list.
    pub correspondence: Correspondence,
}

impl Default for SeifOptions {
    fn default() -> Self {
        Self {
            correspondence: Correspondence::Known,
            active_landmarks: Some(8),
            recovery: MeanRecovery::Relaxation {
                sweeps: 2,
                passive_per_step: 10,
            },
        }
    }
}

/// The SEIF estimator (known correspondences).
#[derive(Clone)]
pub struct Seif {
    omega_xx: Matrix3<f64>,
    /// `Ω_xk` of the active landmarks.
    robot_links: BTreeMap<usize, Matrix3x2<f64>>,
    omega_mm: Vec<Matrix2<f64>>,
    /// `Ω_kj` for `j ≠ k`, stored in both directions (`Ω_jk = Ω_kjᵀ`).
    landmark_links: Vec<BTreeMap<usize, Matrix2<f64>>>,
    xi_x: Vector3<f64>,
    xi_m: Vec<Vector2<f64>>,
    mu_x: Vector3<f64>,
    mu_m: Vec<Vector2<f64>>,
    ids: Vec<usize>,
    /// State index of each landmark id.
    index_of: HashMap<usize, usize>,
    last_seen: Vec<usize>,
    noise: RangeBearingNoise,
    options: SeifOptions,
    step: usize,
    next_passive: usize,
    provisional: ProvisionalList,
}

/// `0.5 (M + Mᵀ)`.
fn symmetric(m: Matrix3<f64>) -> Matrix3<f64> {
    0.5 * (m + m.transpose())
}

/// `Ω̃ − Ω` on the local block `S = {x, m⁺, m₀}` (robot in rows 0..3, `m₀` from row `m0_start`):
/// `−Ω_{·m₀}(Ω_{m₀m₀})⁻¹Ω_{m₀·} + Ω_{·xm₀}(Ω_{xm₀,xm₀})⁻¹Ω_{xm₀·} − Ω_{·x}(Ω_xx)⁻¹Ω_{x·}`.
/// `None` if a block is not positive definite.
fn sparsification_delta(omega: &DMatrix<f64>, m0_start: usize) -> Option<DMatrix<f64>> {
    let n = omega.nrows();
    let m0_rows: Vec<usize> = (m0_start..n).collect();
    let xm0_rows: Vec<usize> = (0..3).chain(m0_start..n).collect();
    // Ω_{·R} (Ω_RR)⁻¹ Ω_{R·} for a row set R.
    let schur_term = |rows: &[usize]| -> Option<DMatrix<f64>> {
        let cols = omega.select_columns(rows);
        let inverse = cols.select_rows(rows).cholesky()?.inverse();
        Some(&cols * inverse * cols.transpose())
    };
    Some(-schur_term(&m0_rows)? + schur_term(&xm0_rows)? - schur_term(&[0, 1, 2])?)
}

impl Seif {
    /// Starts at `initial` with a positive definite `initial_covariance` and no landmarks.
    /// Returns `None` if the covariance cannot be inverted.
    pub fn new(
        initial: &SE2,
        initial_covariance: &Matrix3<f64>,
        noise: RangeBearingNoise,
        options: SeifOptions,
    ) -> Option<Self> {
        let omega_xx = initial_covariance.try_inverse()?;
        let mu_x = initial.to_vector();
        Some(Self {
            omega_xx,
            robot_links: BTreeMap::new(),
            omega_mm: Vec::new(),
            landmark_links: Vec::new(),
            xi_x: omega_xx * mu_x,
            xi_m: Vec::new(),
            mu_x,
            mu_m: Vec::new(),
            ids: Vec::new(),
            index_of: HashMap::new(),
            last_seen: Vec::new(),
            noise,
            options,
            step: 0,
            next_passive: 0,
            provisional: ProvisionalList::default(),
        })
    }

    /// The robot's mean pose (from the recovered mean).
    pub fn pose(&self) -> SE2 {
        SE2::new(self.mu_x.x, self.mu_x.y, self.mu_x.z)
    }

    /// Landmark ids in state order and their mean positions.
    pub fn landmarks(&self) -> impl Iterator<Item = (usize, Vector2<f64>)> + '_ {
        self.ids.iter().copied().zip(self.mu_m.iter().copied())
    }

    /// The landmarks linked to the robot.
    pub fn active_landmarks(&self) -> usize {
        self.robot_links.len()
    }

    /// Bytes held by the estimator's state (information blocks, ξ, μ), not counting map overhead.
    pub fn state_bytes(&self) -> usize {
        let f = std::mem::size_of::<f64>();
        f * (9
            + 6 * self.robot_links.len()
            + 4 * self.omega_mm.len()
            + 4 * self.landmark_links.iter().map(BTreeMap::len).sum::<usize>()
            + 6
            + 4 * self.mu_m.len())
    }

    fn dim(&self) -> usize {
        3 + 2 * self.mu_m.len()
    }

    /// The information matrix and vector, dense (for tests and exact recovery).
    pub fn dense_information(&self) -> (DMatrix<f64>, DVector<f64>) {
        let n = self.dim();
        let mut omega = DMatrix::zeros(n, n);
        let mut xi = DVector::zeros(n);
        omega.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.omega_xx);
        xi.fixed_rows_mut::<3>(0).copy_from(&self.xi_x);
        for (&k, l) in &self.robot_links {
            omega.fixed_view_mut::<3, 2>(0, 3 + 2 * k).copy_from(l);
            omega
                .fixed_view_mut::<2, 3>(3 + 2 * k, 0)
                .copy_from(&l.transpose());
        }
        for k in 0..self.mu_m.len() {
            let o = 3 + 2 * k;
            omega
                .fixed_view_mut::<2, 2>(o, o)
                .copy_from(&self.omega_mm[k]);
            xi.fixed_rows_mut::<2>(o).copy_from(&self.xi_m[k]);
            for (&j, l) in &self.landmark_links[k] {
                omega.fixed_view_mut::<2, 2>(o, 3 + 2 * j).copy_from(l);
            }
        }
        (omega, xi)
    }

    /// The information matrix `Ω` as a sparse matrix (both triangles, CSC), holding only the
    /// blocks SEIF keeps: the robot's, the robot's links to the active landmarks, each
    /// landmark's own and the landmark-landmark links. State order `[x, y, θ, m₁ₓ, m₁ᵧ, …]`,
    /// landmarks in the order they joined the map (that of [`Seif::landmarks`]); its `nnz`
    /// is what sparsification bounds. With [`crate::solve::write_matrix_market`] it goes to
    /// a Matrix Market file.
    pub fn information(&self) -> sprs::CsMat<f64> {
        let n = self.dim();
        let mut t = sprs::TriMat::new((n, n));
        let mut block = |row: usize, col: usize, m: nalgebra::DMatrixView<f64>| {
            for c in 0..m.ncols() {
                for r in 0..m.nrows() {
                    t.add_triplet(row + r, col + c, m[(r, c)]);
                }
            }
        };
        block(0, 0, self.omega_xx.as_view());
        for (&k, l) in &self.robot_links {
            block(0, 3 + 2 * k, l.as_view());
            block(3 + 2 * k, 0, l.transpose().as_view());
        }
        for (k, own) in self.omega_mm.iter().enumerate() {
            block(3 + 2 * k, 3 + 2 * k, own.as_view());
            for (&j, l) in &self.landmark_links[k] {
                block(3 + 2 * k, 3 + 2 * j, l.as_view());
            }
        }
        t.to_csc()
    }

    /// `Σ = Ω⁻¹` and `μ` (dense), `None` if `Ω` is not positive definite.
    pub fn dense_moments(&self) -> Option<(DVector<f64>, DMatrix<f64>)> {
        let (omega, xi) = self.dense_information();
        let chol = omega.cholesky()?;
        Some((chol.solve(&xi), chol.inverse()))
    }

    /// `(Ω_SS)⁻¹` for `S` = the robot and `landmarks` (sorted, distinct): the covariance of
    /// those variables conditioned on all the others at their means.
    fn conditional_covariance(&self, landmarks: &[usize]) -> Option<DMatrix<f64>> {
        let n = 3 + 2 * landmarks.len();
        let mut omega = DMatrix::zeros(n, n);
        omega.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.omega_xx);
        for (a, &k) in landmarks.iter().enumerate() {
            let o = 3 + 2 * a;
            if let Some(l) = self.robot_links.get(&k) {
                omega.fixed_view_mut::<3, 2>(0, o).copy_from(l);
                omega.fixed_view_mut::<2, 3>(o, 0).copy_from(&l.transpose());
            }
            omega
                .fixed_view_mut::<2, 2>(o, o)
                .copy_from(&self.omega_mm[k]);
            for (b, &j) in landmarks.iter().enumerate() {
                if let Some(l) = self.landmark_links[k].get(&j) {
                    omega.fixed_view_mut::<2, 2>(o, 3 + 2 * b).copy_from(l);
                }
            }
        }
        omega.cholesky().map(|c| c.inverse())
    }

    /// The robot's covariance conditioned on the landmarks outside its Markov blanket (the
    /// active landmarks and their neighbours), as the chapter's local covariance recovery
    /// does: `[(Ω_BB)⁻¹]_xx`. Smaller than the true marginal when the map is correlated.
    pub fn pose_covariance(&self) -> Matrix3<f64> {
        let mut blanket: Vec<usize> = self.robot_links.keys().copied().collect();
        for &k in self.robot_links.keys() {
            blanket.extend(self.landmark_links[k].keys());
        }
        blanket.sort_unstable();
        blanket.dedup();
        self.conditional_covariance(&blanket)
            .map_or_else(Matrix3::zeros, |c| c.fixed_view::<3, 3>(0, 0).into_owned())
    }

    /// `SEIF_correspondence_test`'s prediction of a sighting of landmark `k`: `ẑ` and
    /// `S = H Σ Hᵀ + Q` with `Σ` over the robot and `k` conditioned outside the robot's and
    /// `k`'s blanket (the active landmarks).
    fn predicted_sighting(&self, k: usize) -> Option<(RangeBearing, Matrix2<f64>)> {
        let (z, hx, hm) = range_bearing(&self.mu_x, &self.mu_m[k])?;
        let mut set: Vec<usize> = self.robot_links.keys().copied().collect();
        if !set.contains(&k) {
            set.push(k);
        }
        set.sort_unstable();
        let sigma = self.conditional_covariance(&set)?;
        let o = 3 + 2 * set.iter().position(|&j| j == k).expect("k is in the set");
        let rr: Matrix3<f64> = sigma.fixed_view::<3, 3>(0, 0).into_owned();
        let rk: Matrix3x2<f64> = sigma.fixed_view::<3, 2>(0, o).into_owned();
        let kk: Matrix2<f64> = sigma.fixed_view::<2, 2>(o, o).into_owned();
        let s = hx * rr * hx.transpose()
            + hx * rk * hm.transpose()
            + hm * rk.transpose() * hx.transpose()
            + hm * kk * hm.transpose()
            + self.noise.covariance();
        Some((z, s))
    }

    fn add_landmark_link(&mut self, k: usize, j: usize, block: &Matrix2<f64>) {
        if k == j {
            self.omega_mm[k] += 0.5 * (block + block.transpose());
            return;
        }
        *self.landmark_links[k]
            .entry(j)
            .or_insert_with(Matrix2::zeros) += block;
        *self.landmark_links[j]
            .entry(k)
            .or_insert_with(Matrix2::zeros) += block.transpose();
    }

    /// The motion update given the model's output: the new robot mean `g(u, μ)`, `G = ∂g/∂x`
    /// (invertible for the motion models here) and the motion covariance `R`.
    pub fn predict(&mut self, robot: &Vector3<f64>, g: &Matrix3<f64>, r: &Matrix3<f64>) {
        let a = g
            .try_inverse()
            .expect("the motion models' Jacobians have determinant 1");
        let active: Vec<usize> = self.robot_links.keys().copied().collect();
        let phi_xx = symmetric(a.transpose() * self.omega_xx * a);
        let phi_xk: Vec<Matrix3x2<f64>> = active
            .iter()
            .map(|k| a.transpose() * self.robot_links[k])
            .collect();
        let c = r
            * (Matrix3::identity() + phi_xx * r)
                .try_inverse()
                .expect("I + Φ R is invertible for positive semi-definite Φ and R");
        let new_xx = symmetric(phi_xx - phi_xx * c * phi_xx);
        let new_xk: Vec<Matrix3x2<f64>> = phi_xk.iter().map(|p| p - phi_xx * c * p).collect();
        let delta = Vector3::new(
            robot.x - self.mu_x.x,
            robot.y - self.mu_x.y,
            wrap_angle(robot.z) - self.mu_x.z,
        );
        // ξ̄ = ξ + (Ω̄ − Ω) μ + Ω̄_{·x} δ, row by row over the robot and the active landmarks.
        let d_xx = new_xx - self.omega_xx;
        let mut xi_x = self.xi_x + d_xx * self.mu_x + new_xx * delta;
        let mut xi_k: Vec<Vector2<f64>> = Vec::with_capacity(active.len());
        for (i, &k) in active.iter().enumerate() {
            let d_xk = new_xk[i] - self.robot_links[&k];
            xi_x += d_xk * self.mu_m[k];
            let mut xi =
                self.xi_m[k] + d_xk.transpose() * self.mu_x + new_xk[i].transpose() * delta;
            for (j, &m) in active.iter().enumerate() {
                let d_km = -phi_xk[i].transpose() * c * phi_xk[j];
                xi += d_km * self.mu_m[m];
            }
            xi_k.push(xi);
        }
        for (i, &k) in active.iter().enumerate() {
            for (j, &m) in active.iter().enumerate().skip(i) {
                let d_km = -phi_xk[i].transpose() * c * phi_xk[j];
                self.add_landmark_link(k, m, &d_km);
            }
            self.xi_m[k] = xi_k[i];
            self.robot_links.insert(k, new_xk[i]);
        }
        self.omega_xx = new_xx;
        self.xi_x = xi_x;
        self.mu_x = Vector3::new(robot.x, robot.y, wrap_angle(robot.z));
        self.step += 1;
        self.recover_mean();
    }

    /// The measurement updates of one step (known correspondences), then sparsification and
    /// mean recovery. Returns what was done with each sighting.
    pub fn correct(&mut self, observations: &[Observation]) -> Vec<Association> {
        let decisions = match self.options.correspondence {
            Correspondence::Known => self.correct_known(observations),
            Correspondence::MaximumLikelihood(options) => {
                self.correct_unknown(observations, &options)
            }
        };
        self.sparsify();
        self.recover_mean();
        decisions
    }

    fn correct_known(&mut self, observations: &[Observation]) -> Vec<Association> {
        self.relax_observed(observations);
        observations
            .iter()
            .map(|o| {
                let Some(id) = o.landmark else {
                    return Association::Ignored;
                };
                match self.index_of.get(&id).copied() {
                    None if self.add_landmark(&o.z, id) => Association::New(id),
                    Some(k) if self.update(k, &o.z) => Association::Mapped(id),
                    _ => Association::Ignored,
                }
            })
            .collect()
    }

    /// Maximum-likelihood association: the nearest landmark within the sensor's reach (in
    /// Mahalanobis distance, gated), else the provisional list shared with EKF-SLAM.
    fn correct_unknown(
        &mut self,
        observations: &[Observation],
        options: &AssociationOptions,
    ) -> Vec<Association> {
        let reach = options.max_range + 2.0;
        let mut decisions = Vec::with_capacity(observations.len());
        for o in observations {
            let candidates = (0..self.mu_m.len())
                .filter(|&k| (self.mu_m[k] - self.mu_x.xy()).norm() < reach)
                .filter_map(|k| self.predicted_sighting(k).map(|(z, s)| (k, (), z, s)));
            let best = nearest(&o.z, candidates);
            let d2 = best.as_ref().map_or(f64::INFINITY, |b| b.1);
            let decision = match best {
                Some((k, d2, ())) if d2 < options.gate => match self.update(k, &o.z) {
                    true => Association::Mapped(self.ids[k]),
                    false => Association::Ignored,
                },
                _ if d2 < options.new_landmark => Association::Ignored,
                _ => {
                    let (rr, q) = (self.pose_covariance(), self.noise.covariance());
                    let x = self.mu_x;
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
            };
            decisions.push(decision);
        }
        self.provisional.forget(self.step, options);
        decisions
    }

    /// Appends a landmark from the inverse model; false (nothing changes) at zero range.
    fn add_landmark(&mut self, z: &RangeBearing, id: usize) -> bool {
        let (m, jx, jz) = inverse_range_bearing(&self.mu_x, z);
        let Some(p) = (jz * self.noise.covariance() * jz.transpose()).try_inverse() else {
            return false;
        };
        let c = m - jx * self.mu_x;
        let k = self.mu_m.len();
        self.omega_xx = symmetric(self.omega_xx + jx.transpose() * p * jx);
        self.xi_x -= jx.transpose() * p * c;
        self.robot_links.insert(k, -jx.transpose() * p);
        self.omega_mm.push(p);
        self.landmark_links.push(BTreeMap::new());
        self.xi_m.push(p * c);
        self.mu_m.push(m);
        self.ids.push(id);
        self.index_of.insert(id, k);
        self.last_seen.push(self.step);
        self.recover_after_update();
        true
    }

    /// `Ω += Hᵀ Q⁻¹ H`, `ξ += Hᵀ Q⁻¹ (ν + H μ)` for a sighting of landmark `k`.
    fn update(&mut self, k: usize, z: &RangeBearing) -> bool {
        let Some((predicted, hx, hm)) = range_bearing(&self.mu_x, &self.mu_m[k]) else {
            return false;
        };
        let Some(q_inv) = self.noise.covariance().try_inverse() else {
            return false;
        };
        if !self.noise.linearisable(&predicted) {
            return false;
        }
        let nu = Vector2::new(
            z.range - predicted.range,
            wrap_angle(z.bearing - predicted.bearing),
        );
        let y = q_inv * (nu + hx * self.mu_x + hm * self.mu_m[k]);
        self.omega_xx = symmetric(self.omega_xx + hx.transpose() * q_inv * hx);
        *self.robot_links.entry(k).or_insert_with(Matrix3x2::zeros) += hx.transpose() * q_inv * hm;
        let mm = hm.transpose() * q_inv * hm;
        self.omega_mm[k] += 0.5 * (mm + mm.transpose());
        self.xi_x += hx.transpose() * y;
        self.xi_m[k] += hm.transpose() * y;
        self.last_seen[k] = self.step;
        self.recover_after_update();
        true
    }

    /// Exact recovery relinearises every sighting at the updated mean, as the EKF does.
    fn recover_after_update(&mut self) {
        if self.options.recovery == MeanRecovery::Exact {
            self.recover_mean();
        }
    }

    /// Deactivates the least recently seen landmarks until at most `k` are active.
    fn sparsify(&mut self) {
        let Some(limit) = self.options.active_landmarks else {
            return;
        };
        if self.robot_links.len() <= limit {
            return;
        }
        let mut by_age: Vec<usize> = self.robot_links.keys().copied().collect();
        by_age.sort_by_key(|&k| (self.last_seen[k], k));
        let (m0, keep) = by_age.split_at(by_age.len() - limit);
        // The local block S = {x, m⁺, m₀}, dense.
        let set: Vec<usize> = keep.iter().chain(m0).copied().collect();
        let n = 3 + 2 * set.len();
        let mut omega = DMatrix::zeros(n, n);
        omega.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.omega_xx);
        for (a, &k) in set.iter().enumerate() {
            let o = 3 + 2 * a;
            let l = self.robot_links[&k];
            omega.fixed_view_mut::<3, 2>(0, o).copy_from(&l);
            omega.fixed_view_mut::<2, 3>(o, 0).copy_from(&l.transpose());
            omega
                .fixed_view_mut::<2, 2>(o, o)
                .copy_from(&self.omega_mm[k]);
            for (b, &j) in set.iter().enumerate() {
                if let Some(l) = self.landmark_links[k].get(&j) {
                    omega.fixed_view_mut::<2, 2>(o, 3 + 2 * b).copy_from(l);
                }
            }
        }
        let Some(delta) = sparsification_delta(&omega, 3 + 2 * keep.len()) else {
            return;
        };
        let mut mu = DVector::zeros(n);
        mu.fixed_rows_mut::<3>(0).copy_from(&self.mu_x);
        for (a, &k) in set.iter().enumerate() {
            mu.fixed_rows_mut::<2>(3 + 2 * a).copy_from(&self.mu_m[k]);
        }
        let dxi = &delta * mu;
        self.omega_xx = symmetric(self.omega_xx + delta.fixed_view::<3, 3>(0, 0));
        self.xi_x += dxi.fixed_rows::<3>(0);
        for (a, &k) in set.iter().enumerate() {
            let o = 3 + 2 * a;
            self.xi_m[k] += dxi.fixed_rows::<2>(o);
            if a < keep.len() {
                *self.robot_links.get_mut(&k).expect("active") += delta.fixed_view::<3, 2>(0, o);
            } else {
                self.robot_links.remove(&k);
            }
            for (b, &j) in set.iter().enumerate().skip(a) {
                let block: Matrix2<f64> = delta.fixed_view::<2, 2>(o, 3 + 2 * b).into_owned();
                self.add_landmark_link(k, j, &block);
            }
        }
    }

    /// `SEIF_update_state_estimate`: relaxation or the exact solve, per the options.
    fn recover_mean(&mut self) {
        match self.options.recovery {
            MeanRecovery::Exact => {
                let (omega, xi) = self.dense_information();
                if let Some(chol) = omega.cholesky() {
                    let mu = chol.solve(&xi);
                    self.mu_x = mu.fixed_rows::<3>(0).into_owned();
                    for (k, m) in self.mu_m.iter_mut().enumerate() {
                        *m = mu.fixed_rows::<2>(3 + 2 * k).into_owned();
                    }
                }
            }
            MeanRecovery::Relaxation {
                sweeps,
                passive_per_step,
            } => {
                let mut order: Vec<usize> = self.robot_links.keys().copied().collect();
                let n = self.mu_m.len();
                for _ in 0..passive_per_step.min(n) {
                    order.push(self.next_passive % n);
                    self.next_passive = (self.next_passive + 1) % n;
                }
                for _ in 0..sweeps {
                    for &k in &order {
                        self.relax_landmark(k);
                    }
                    self.relax_robot();
                }
            }
        }
    }

    /// Relaxes the landmarks about to be observed, and the robot, so that a landmark seen again
    /// after a passive spell is linearised at a current mean rather than a stale one.
    fn relax_observed(&mut self, observations: &[Observation]) {
        let MeanRecovery::Relaxation { sweeps, .. } = self.options.recovery else {
            return;
        };
        let seen: Vec<usize> = observations
            .iter()
            .filter_map(|o| o.landmark.and_then(|id| self.index_of.get(&id).copied()))
            .collect();
        for _ in 0..sweeps {
            for &k in &seen {
                self.relax_landmark(k);
            }
            self.relax_robot();
        }
    }

    fn relax_robot(&mut self) {
        let mut rhs = self.xi_x;
        for (&k, l) in &self.robot_links {
            rhs -= l * self.mu_m[k];
        }
        if let Some(c) = self.omega_xx.cholesky() {
            self.mu_x = c.solve(&rhs);
        }
    }

    fn relax_landmark(&mut self, k: usize) {
        let mut rhs = self.xi_m[k];
        if let Some(l) = self.robot_links.get(&k) {
            rhs -= l.transpose() * self.mu_x;
        }
        for (&j, l) in &self.landmark_links[k] {
            rhs -= l * self.mu_m[j];
        }
        if let Some(c) = self.omega_mm[k].cholesky() {
            self.mu_m[k] = c.solve(&rhs);
        }
    }
}

impl super::online::OnlineSlam for Seif {
    fn pose(&self) -> SE2 {
        Seif::pose(self)
    }

    fn pose_covariance(&self) -> Matrix3<f64> {
        Seif::pose_covariance(self)
    }

    fn predict(&mut self, motion: &super::online::Motion) {
        let (robot, g, r) = motion.apply(&Seif::pose(self).to_vector());
        Seif::predict(self, &robot, &g, &r)
    }

    fn correct(&mut self, observations: &[Observation]) -> Vec<Association> {
        Seif::correct(self, observations)
    }

    /// Landmark covariances are the conditional `Ω_kk⁻¹` (a lower bound on the marginal).
    fn map(&self) -> Vec<(usize, Vector2<f64>, Matrix2<f64>)> {
        (0..self.mu_m.len())
            .map(|k| {
                let c = self.omega_mm[k]
                    .try_inverse()
                    .unwrap_or_else(Matrix2::zeros);
                (self.ids[k], self.mu_m[k], c)
            })
            .collect()
    }

    fn landmark_counts(&self) -> (usize, usize) {
        (self.mu_m.len(), 0)
    }

    /// SEIF does not form innovation covariances.
    fn nis(&self) -> &[f64] {
        &[]
    }

    fn state_bytes(&self) -> usize {
        Seif::state_bytes(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// After sparsification the robot and the deactivated landmarks are independent given the
    /// rest, and the information matrix stays positive definite.
    #[test]
    fn sparsification_cuts_the_robot_links_of_the_deactivated_landmarks() {
        let n = 3 + 2 * 4;
        let a = DMatrix::<f64>::from_fn(n, n, |r, c| ((r * 7 + c * 13) % 11) as f64 / 11.0 - 0.4);
        let omega = &a * a.transpose() + DMatrix::identity(n, n) * 0.5;
        let m0_start = 3 + 2 * 2;
        let sparsified = &omega + sparsification_delta(&omega, m0_start).unwrap();
        let link = sparsified.view((0, m0_start), (3, n - m0_start));
        assert!(link.amax() < 1e-12 * omega.amax(), "{link}");
        assert!(sparsified.clone().cholesky().is_some());
    }
}
