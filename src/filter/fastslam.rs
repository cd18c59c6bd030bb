//! FastSLAM 1.0 and 2.0 (Probabilistic Robotics ch. 13; Montemerlo et al. 2002, 2003): the
//! posterior factored by the path, `p(x₁:t, m | z, u) = p(x₁:t | z, u) Πⱼ p(mⱼ | x₁:t, z)`.
//! Each of M particles carries one sampled pose and one 2×2 EKF per landmark, kept in a
//! [`LandmarkTree`] shared copy-on-write with the particle's siblings, so that a step costs
//! `O(M K log N)` for K sightings and N landmarks (EKF-SLAM: `O(N²)`).
//!
//! Per particle and step, with the motion model's `x̂ = g(u, x)` and `R` ([`Motion::apply`])
//! and the range-bearing model's `ẑ, Hₓ, Hₘ` at the landmark's mean:
//! - **Proposal.** FastSLAM 1.0 samples `x ~ N(x̂, R)` before looking at the sightings.
//!   FastSLAM 2.0 folds the sightings of known landmarks into the proposal first (Table 13.3,
//!   sequentially, one sighting at a time): `L = Hₓ Σₓ Hₓᵀ + Hₘ Σⱼ Hₘᵀ + Q`,
//!   `K = Σₓ Hₓᵀ L⁻¹`, `μₓ ← μₓ + K(z − ẑ)`, `Σₓ ← (I − K Hₓ) Σₓ`, starting from `(x̂, R)`,
//!   and samples `x ~ N(μₓ, Σₓ)`. (For 1.0, `Σₓ = 0` at the sampled pose and the same
//!   formulas give its weight.)
//! - **Weight.** The product of `N(z − ẑ; 0, L)` over the sightings (the marginal likelihood
//!   of the sightings under the proposal), and `p₀` for a sighting that starts a landmark
//!   with unknown correspondences. Weights are kept as logarithms, so that no step underflows.
//! - **Landmarks**, at the sampled pose: `S = Hₘ Σⱼ Hₘᵀ + Q`, `K = Σⱼ Hₘᵀ S⁻¹`,
//!   `μⱼ ← μⱼ + K(z − ẑ)`, `Σⱼ ← (I − K Hₘ) Σⱼ (I − K Hₘ)ᵀ + K Q Kᵀ`; a new landmark enters
//!   from the inverse model with `Σⱼ = J_z Q J_zᵀ`.
//! - **Association** (unknown correspondences), per particle: the landmark of the largest
//!   likelihood, or a new landmark when every likelihood is below `p₀`. `p₀` is the likelihood
//!   of a sighting at the gate's Mahalanobis distance from a landmark known exactly:
//!   `ln p₀ = −½ gate − ln 2π − ½ ln det Q`. A landmark in view but not seen loses one from its
//!   existence counter and leaves the particle's map below zero (clutter dies that way).
//! - **Resampling**, low-variance (Table 4.4), when the effective sample size
//!   `1 / Σ wᵢ²` falls below `threshold · M`.
//!
//! The estimate is the mixture of the particles' own pose beliefs — for 2.0 the proposal
//! each draw came from, for 1.0 the draw itself — with the heaviest particle's map.
//!
//! A landmark started by sighting `k` of a step gets the same id in every particle that starts
//! it, so that the decisions and maps of different particles name landmarks alike.

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::association::{Association, AssociationOptions, Correspondence, Observation};
use super::landmark_tree::LandmarkTree;
use super::online::{Motion, OnlineSlam};
use super::sampling::{
    effective_sample_size, low_variance_indices, mixture, normalised_weights, sample_gaussian,
};
use crate::geometry::{SE2, wrap_angle};
use crate::models::{
    RangeBearing, RangeBearingNoise, innovation, inverse_range_bearing, log_gaussian2,
    range_bearing,
};

/// Which proposal the particles are drawn from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum FastSlamVersion {
    /// The motion model alone (FastSLAM 1.0).
    MotionProposal,
    /// The motion model updated by the step's sightings (FastSLAM 2.0).
    MeasurementProposal,
}

/// FastSLAM's settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FastSlamOptions {
    /// 1.0 or 2.0.
    pub version: FastSlamVersion,
    /// Number of particles M (≥ 1).
    pub particles: usize,
    /// Resample when the effective sample size falls below `resample_threshold · M`; in (0, 1].
    pub resample_threshold: f64,
    /// Known ids, or per-particle maximum likelihood (its `gate` sets `p₀`; its range, field of
    /// view and existence cap drive the existence counters).
    pub correspondence: Correspondence,
    /// Seed of the sampling: the same seed gives the same run.
    pub seed: u64,
}

impl Default for FastSlamOptions {
    fn default() -> Self {
        Self {
            version: FastSlamVersion::MeasurementProposal,
            particles: 100,
            resample_threshold: 0.5,
            correspondence: Correspondence::Known,
            seed: 1,
        }
    }
}

/// Settings FastSLAM cannot run with.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FastSlamError {
    /// No particles.
    #[error("FastSLAM needs at least one particle (found --particles 0)")]
    NoParticles,
    /// The resampling threshold is a fraction of the particle count.
    #[error("the resampling threshold must be in (0, 1] (a fraction of the particles), found {0}")]
    ResampleThreshold(f64),
    /// The association gate sets `p₀` and must be positive.
    #[error("the association gate must be positive and finite, found {0}")]
    Gate(f64),
}

impl FastSlamOptions {
    /// Checks the settings (see [`FastSlamError`]).
    pub fn validate(&self) -> Result<(), FastSlamError> {
        if self.particles == 0 {
            return Err(FastSlamError::NoParticles);
        }
        if !(self.resample_threshold > 0.0 && self.resample_threshold <= 1.0) {
            return Err(FastSlamError::ResampleThreshold(self.resample_threshold));
        }
        if let Correspondence::MaximumLikelihood(a) = self.correspondence
            && !(a.gate > 0.0 && a.gate.is_finite())
        {
            return Err(FastSlamError::Gate(a.gate));
        }
        Ok(())
    }
}

/// One landmark's EKF inside a particle.
#[derive(Clone, Copy, Debug)]
struct Landmark {
    mean: Vector2<f64>,
    covariance: Matrix2<f64>,
    /// Unknown correspondences: sightings minus misses while in view, capped.
    existence: i32,
}

#[derive(Clone, Debug)]
struct Particle {
    pose: Vector3<f64>,
    /// FastSLAM 2.0: the motion covariance of a pose not yet sampled (the step's sightings
    /// shape the proposal first); `pose` is then the motion model's mean.
    pending: Option<Matrix3<f64>>,
    /// The particle's own distribution of the current pose given its path and map: the
    /// proposal `N(μₓ, Σₓ)` that `pose` was drawn from (FastSLAM 2.0), or the sampled pose
    /// itself with zero spread (1.0). The reported estimate averages these means, not the
    /// draws (Rao-Blackwellised: the same expectation without the sampling noise).
    belief: (Vector3<f64>, Matrix3<f64>),
    log_weight: f64,
    map: LandmarkTree<Landmark>,
    created: usize,
    removed: usize,
}

/// What a particle does with one sighting once it has decided.
#[derive(Clone, Copy, Debug)]
enum Plan {
    Update(usize),
    Create(usize),
    Ignore,
}

/// A particle's decisions for one step and the proposal they give.
struct Proposal {
    plans: Vec<Plan>,
    /// The pose distribution to draw from: `N(μₓ, Σₓ)` (1.0: the draw, with zero spread).
    mean: Vector3<f64>,
    covariance: Matrix3<f64>,
    log_likelihood: f64,
    nis: Vec<f64>,
}

/// A step where the weights would have underflowed, or were lost.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Degeneracy {
    /// The step (1 = the first motion).
    pub step: usize,
    /// The largest log-likelihood of the step's sightings over the particles.
    pub max_log_likelihood: f64,
    /// True when no particle had a finite likelihood, so the weights were reset to uniform;
    /// false when only the linear weights would have underflowed (kept by the log-weights).
    pub reset: bool,
}

/// The FastSLAM estimator (module docs).
#[derive(Clone)]
pub struct FastSlam {
    particles: Vec<Particle>,
    options: FastSlamOptions,
    noise: RangeBearingNoise,
    rng: StdRng,
    step: usize,
    /// Unknown correspondences: the id of the landmark started by the step's first sighting.
    next_id: usize,
    nis: Vec<f64>,
    /// The estimate after the last correction, from the weights before resampling (a
    /// resampled set has the same mean in expectation, plus resampling noise); `None` after a
    /// motion update, when the particles' own mixture is the estimate.
    corrected: Option<(Vector3<f64>, Matrix3<f64>)>,
    /// The normalised weights of the last correction before resampling.
    pre_resampling_weights: Vec<f64>,
    effective_sample_sizes: Vec<f64>,
    resamplings: usize,
    degeneracies: Vec<Degeneracy>,
}

impl FastSlam {
    /// M particles at `initial`, all with weight 1/M and empty maps.
    pub fn new(
        initial: &SE2,
        noise: RangeBearingNoise,
        options: FastSlamOptions,
    ) -> Result<Self, FastSlamError> {
        options.validate()?;
        let particle = Particle {
            pose: initial.to_vector(),
            pending: None,
            belief: (initial.to_vector(), Matrix3::zeros()),
            log_weight: 0.0,
            map: LandmarkTree::new(),
            created: 0,
            removed: 0,
        };
        Ok(Self {
            particles: vec![particle; options.particles],
            options,
            noise,
            rng: StdRng::seed_from_u64(options.seed),
            step: 0,
            next_id: 0,
            nis: Vec::new(),
            corrected: None,
            pre_resampling_weights: Vec::new(),
            effective_sample_sizes: Vec::new(),
            resamplings: 0,
            degeneracies: Vec::new(),
        })
    }

    /// The particles' normalised weights `wᵢ = exp(ℓᵢ − max ℓ) / Σ`.
    pub fn weights(&self) -> Vec<f64> {
        let log_weights: Vec<f64> = self.particles.iter().map(|p| p.log_weight).collect();
        normalised_weights(&log_weights)
    }

    /// The particles' poses (the proposal's mean for a pose not yet sampled).
    pub fn particle_poses(&self) -> Vec<SE2> {
        self.particles
            .iter()
            .map(|p| SE2::new(p.pose.x, p.pose.y, p.pose.z))
            .collect()
    }

    /// The effective sample size `1/Σ wᵢ²` after every correction, before any resampling.
    pub fn effective_sample_sizes(&self) -> &[f64] {
        &self.effective_sample_sizes
    }

    /// How many corrections ended in resampling.
    pub fn resamplings(&self) -> usize {
        self.resamplings
    }

    /// The steps whose weights underflowed or were lost ([`Degeneracy`]).
    pub fn degeneracies(&self) -> &[Degeneracy] {
        &self.degeneracies
    }

    fn heaviest(&self) -> &Particle {
        self.particles
            .iter()
            .max_by(|a, b| a.log_weight.total_cmp(&b.log_weight))
            .expect("at least one particle")
    }

    /// The estimate: after a correction, the mixture formed before resampling; otherwise the
    /// mixture of the particles' beliefs.
    fn estimate(&self) -> (Vector3<f64>, Matrix3<f64>) {
        self.corrected.unwrap_or_else(|| {
            mixture(
                &self.weights(),
                self.particles.iter().map(|p| (&p.belief.0, &p.belief.1)),
            )
        })
    }

    /// Samples the pose a particle left pending (a motion not followed by sightings).
    fn settle(particle: &mut Particle, rng: &mut StdRng) {
        if let Some(r) = particle.pending.take() {
            particle.pose = sample_gaussian(&particle.pose, &r, rng);
            particle.belief = (particle.pose, Matrix3::zeros());
        }
    }

    /// The motion update: FastSLAM 1.0 samples every particle from the motion model; 2.0
    /// keeps the model's mean and covariance until the sightings have shaped the proposal.
    pub fn predict_motion(&mut self, motion: &Motion) {
        let version = self.options.version;
        self.corrected = None;
        for p in &mut self.particles {
            Self::settle(p, &mut self.rng);
            let (next, _, r) = motion.apply(&p.pose);
            match version {
                FastSlamVersion::MotionProposal => {
                    p.pose = sample_gaussian(&next, &r, &mut self.rng);
                    p.belief = (p.pose, Matrix3::zeros());
                }
                FastSlamVersion::MeasurementProposal => {
                    p.pose = Vector3::new(next.x, next.y, wrap_angle(next.z));
                    p.pending = Some(r);
                    p.belief = (p.pose, r);
                }
            }
        }
        self.step += 1;
    }

    /// `ln p₀` of a sighting that starts a landmark (module docs).
    fn log_new_landmark_likelihood(&self, gate: f64) -> f64 {
        -0.5 * gate - std::f64::consts::TAU.ln() - 0.5 * self.noise.covariance().determinant().ln()
    }

    /// The corrections of one step (module docs): every particle decides what each sighting
    /// is and builds its proposal; the weights are updated and, if the effective sample size
    /// is low, resampled; then each particle draws its pose and updates its landmarks.
    ///
    /// FastSLAM 2.0's weight does not depend on the draw (only on the proposal), so it
    /// resamples *before* drawing: copies of one heavy particle then draw distinct poses
    /// instead of sharing one. FastSLAM 1.0's weight is a function of the draw, which it makes
    /// first. Returns the decisions of the heaviest particle.
    pub fn correct_sightings(&mut self, observations: &[Observation]) -> Vec<Association> {
        let base_id = self.next_id;
        let mut proposals = Vec::with_capacity(self.particles.len());
        let mut max_log_likelihood = f64::NEG_INFINITY;
        let mut particles = std::mem::take(&mut self.particles);
        for p in &mut particles {
            let proposal = self.propose(p, observations, base_id);
            let ll = if proposal.log_likelihood.is_nan() {
                f64::NEG_INFINITY
            } else {
                proposal.log_likelihood
            };
            p.log_weight += ll;
            max_log_likelihood = max_log_likelihood.max(ll);
            proposals.push(proposal);
        }
        self.particles = particles;
        if matches!(
            self.options.correspondence,
            Correspondence::MaximumLikelihood(_)
        ) {
            self.next_id += observations.len();
        }
        let heaviest = (0..self.particles.len())
            .max_by(|&a, &b| {
                self.particles[a]
                    .log_weight
                    .total_cmp(&self.particles[b].log_weight)
            })
            .expect("at least one particle");
        let decisions = proposals[heaviest]
            .plans
            .iter()
            .map(|plan| match *plan {
                Plan::Update(id) => Association::Mapped(id),
                Plan::Create(id) => Association::New(id),
                Plan::Ignore => Association::Ignored,
            })
            .collect();
        self.nis
            .extend(std::mem::take(&mut proposals[heaviest].nis));
        let parents = self.reweight(max_log_likelihood, !observations.is_empty());
        // Weights after the update, before any resampling reset them.
        self.corrected = Some(mixture(
            &self.pre_resampling_weights,
            proposals.iter().map(|p| (&p.mean, &p.covariance)),
        ));
        let old = std::mem::take(&mut self.particles);
        let unknown = match self.options.correspondence {
            Correspondence::Known => None,
            Correspondence::MaximumLikelihood(a) => Some(a),
        };
        self.particles = parents
            .into_iter()
            .map(|i| {
                let mut p = old[i].clone();
                let proposal = &proposals[i];
                p.belief = (proposal.mean, proposal.covariance);
                p.pose = match self.options.version {
                    FastSlamVersion::MeasurementProposal => {
                        sample_gaussian(&proposal.mean, &proposal.covariance, &mut self.rng)
                    }
                    FastSlamVersion::MotionProposal => proposal.mean,
                };
                for (plan, o) in proposal.plans.iter().zip(observations) {
                    self.apply_plan(&mut p, *plan, &o.z, unknown.is_some());
                }
                if let Some(a) = unknown {
                    self.update_existence(&mut p, &proposal.plans, &a);
                }
                p
            })
            .collect();
        decisions
    }

    /// Keeps the log-weights bounded, records degeneracies and the effective sample size, and
    /// returns the particle each of the next generation descends from: all of them in order,
    /// or a low-variance resample when the effective sample size is low (weights reset).
    fn reweight(&mut self, max_log_likelihood: f64, sighted: bool) -> Vec<usize> {
        let max = self
            .particles
            .iter()
            .map(|p| p.log_weight)
            .fold(f64::NEG_INFINITY, f64::max);
        if !max.is_finite() {
            for p in &mut self.particles {
                p.log_weight = 0.0;
            }
            self.degeneracies.push(Degeneracy {
                step: self.step,
                max_log_likelihood,
                reset: true,
            });
        } else {
            for p in &mut self.particles {
                p.log_weight -= max;
            }
            // Below ln(f64::MIN_POSITIVE) every linear weight product would have been zero.
            if sighted && max_log_likelihood < f64::MIN_POSITIVE.ln() {
                self.degeneracies.push(Degeneracy {
                    step: self.step,
                    max_log_likelihood,
                    reset: false,
                });
            }
        }
        let w = self.weights();
        let ess = effective_sample_size(&w);
        self.pre_resampling_weights.clone_from(&w);
        self.effective_sample_sizes.push(ess);
        let m = self.particles.len();
        if ess >= self.options.resample_threshold * m as f64 {
            return (0..m).collect();
        }
        self.resamplings += 1;
        for p in &mut self.particles {
            p.log_weight = 0.0;
        }
        low_variance_indices(&w, &mut self.rng)
    }

    /// A particle's decision for every sighting, its proposal, the log-likelihood of the
    /// sightings and the NIS of the associated ones (module docs). FastSLAM 1.0 draws its
    /// pose here; the particle's map is not changed.
    fn propose(
        &mut self,
        p: &mut Particle,
        observations: &[Observation],
        base_id: usize,
    ) -> Proposal {
        let q = self.noise.covariance();
        let (mut mean, mut cov) = (p.pose, p.pending.take().unwrap_or_else(Matrix3::zeros));
        if self.options.version == FastSlamVersion::MotionProposal {
            mean = sample_gaussian(&mean, &cov, &mut self.rng);
            cov = Matrix3::zeros();
        }
        let ml = match self.options.correspondence {
            Correspondence::Known => None,
            Correspondence::MaximumLikelihood(a) => {
                Some((a, self.log_new_landmark_likelihood(a.gate)))
            }
        };
        // The likelihood of `z` under landmark `m` from the proposal `(mean, cov)`, with what a
        // proposal update needs.
        let evaluate = |mean: &Vector3<f64>, cov: &Matrix3<f64>, m: &Landmark, z: &RangeBearing| {
            let (zp, hx, hm) = range_bearing(mean, &m.mean)?;
            if !self.noise.linearisable(&zp) {
                return None;
            }
            let l = hx * cov * hx.transpose() + hm * m.covariance * hm.transpose() + q;
            let nu = innovation(z, &zp);
            let (ll, d2) = log_gaussian2(&nu, &l)?;
            Some((ll, d2, nu, hx, l))
        };
        let mut plans = Vec::with_capacity(observations.len());
        let mut log_likelihood = 0.0;
        let mut nis = Vec::new();
        for (k, o) in observations.iter().enumerate() {
            if !(o.z.range.is_finite() && o.z.bearing.is_finite()) {
                plans.push(Plan::Ignore);
                continue;
            }
            let best = match ml {
                None => o.landmark.map(|id| {
                    (
                        id,
                        p.map.get(id).and_then(|m| evaluate(&mean, &cov, m, &o.z)),
                    )
                }),
                Some((a, _)) => p
                    .map
                    .iter()
                    .filter(|(_, m)| (m.mean - mean.xy()).norm() < a.max_range * 1.5)
                    .filter_map(|(id, m)| evaluate(&mean, &cov, m, &o.z).map(|e| (id, e)))
                    .max_by(|a, b| a.1.0.total_cmp(&b.1.0))
                    .map(|(id, e)| (id, Some(e))),
            };
            let plan = match (best, ml) {
                // A known id new to this particle.
                (Some((id, None)), None) if !p.map.contains(id) => Plan::Create(id),
                (Some((id, Some((ll, d2, nu, hx, l)))), _)
                    if ml.is_none_or(|(_, log_p0)| ll >= log_p0) =>
                {
                    log_likelihood += ll;
                    nis.push(d2);
                    if self.options.version == FastSlamVersion::MeasurementProposal
                        && let Some(l_inv) = l.try_inverse()
                    {
                        let gain = cov * hx.transpose() * l_inv;
                        mean += gain * nu;
                        mean.z = wrap_angle(mean.z);
                        cov = (Matrix3::identity() - gain * hx) * cov;
                        cov = (cov + cov.transpose()) * 0.5;
                    }
                    Plan::Update(id)
                }
                (_, Some((_, log_p0))) => {
                    log_likelihood += log_p0;
                    Plan::Create(base_id + k)
                }
                _ => Plan::Ignore,
            };
            plans.push(plan);
        }
        Proposal {
            plans,
            mean,
            covariance: cov,
            log_likelihood,
            nis,
        }
    }

    /// A decided sighting applied at the particle's drawn pose.
    fn apply_plan(&self, p: &mut Particle, plan: Plan, z: &RangeBearing, unknown: bool) {
        let q = self.noise.covariance();
        match plan {
            Plan::Ignore => {}
            Plan::Create(id) => {
                let (mean, _, jz) = inverse_range_bearing(&p.pose, z);
                p.map.insert(
                    id,
                    Landmark {
                        mean,
                        covariance: jz * q * jz.transpose(),
                        existence: 0,
                    },
                );
                p.created += 1;
            }
            Plan::Update(id) => {
                let pose = p.pose;
                let Some(m) = p.map.get_mut(id) else {
                    return;
                };
                let Some((zp, _, hm)) = range_bearing(&pose, &m.mean) else {
                    return;
                };
                let s = hm * m.covariance * hm.transpose() + q;
                let Some(s_inv) = s.try_inverse() else {
                    return;
                };
                let gain = m.covariance * hm.transpose() * s_inv;
                let a = Matrix2::identity() - gain * hm;
                m.mean += gain * innovation(z, &zp);
                m.covariance = a * m.covariance * a.transpose() + gain * q * gain.transpose();
                if unknown {
                    m.existence += 1;
                }
            }
        }
    }

    /// Existence counters: a landmark in view and not seen loses one; seen ones gain one up to
    /// the cap; below zero the landmark leaves the particle's map.
    fn update_existence(&self, p: &mut Particle, plans: &[Plan], options: &AssociationOptions) {
        let seen: Vec<usize> = plans
            .iter()
            .filter_map(|plan| match plan {
                Plan::Update(id) | Plan::Create(id) => Some(*id),
                Plan::Ignore => None,
            })
            .collect();
        let mut gone = Vec::new();
        let missed: Vec<usize> = p
            .map
            .iter()
            .filter(|(id, m)| {
                !seen.contains(id)
                    && range_bearing(&p.pose, &m.mean).is_some_and(|(zp, _, _)| {
                        zp.range < options.max_range * 0.9
                            && zp.bearing.abs() < options.field_of_view / 2.0 * 0.9
                    })
            })
            .map(|(id, _)| id)
            .collect();
        for id in missed {
            let m = p.map.get_mut(id).expect("listed");
            m.existence -= 1;
            if m.existence < 0 {
                gone.push(id);
            }
        }
        for id in seen {
            if let Some(m) = p.map.get_mut(id)
                && m.existence > options.max_existence
            {
                m.existence = options.max_existence;
            }
        }
        for id in gone {
            p.map.remove(id);
            p.removed += 1;
        }
    }
}

impl OnlineSlam for FastSlam {
    fn pose(&self) -> SE2 {
        let (m, _) = self.estimate();
        SE2::new(m.x, m.y, m.z)
    }

    /// The particle cloud's covariance (module docs).
    fn pose_covariance(&self) -> Matrix3<f64> {
        self.estimate().1
    }

    fn predict(&mut self, motion: &Motion) {
        self.predict_motion(motion)
    }

    fn correct(&mut self, observations: &[Observation]) -> Vec<Association> {
        self.correct_sightings(observations)
    }

    /// The heaviest particle's map.
    fn map(&self) -> Vec<(usize, Vector2<f64>, Matrix2<f64>)> {
        self.heaviest()
            .map
            .iter()
            .map(|(id, m)| (id, m.mean, m.covariance))
            .collect()
    }

    /// The heaviest particle's counts.
    fn landmark_counts(&self) -> (usize, usize) {
        let p = self.heaviest();
        (p.created, p.removed)
    }

    fn nis(&self) -> &[f64] {
        &self.nis
    }

    fn particle_poses(&self) -> Option<Vec<SE2>> {
        Some(FastSlam::particle_poses(self))
    }

    /// The particles plus the distinct landmark-tree nodes they hold (shared ones once).
    fn state_bytes(&self) -> usize {
        let (_, tree_bytes) = LandmarkTree::shared_footprint(self.particles.iter().map(|p| &p.map));
        tree_bytes + self.particles.len() * std::mem::size_of::<Particle>()
    }
}
