//! Monte Carlo localisation (Probabilistic Robotics Tables 8.2 and 8.3): M particles, each a
//! pose; the motion update draws every particle from the motion model, the correction weighs
//! it by the scan's likelihood ([`SightingModel`]) and resamples (low variance).
//!
//! **Augmented MCL** adds random particles when the scans become less likely than they used
//! to be: with `w_avg` the particles' average likelihood, a short- and a long-term average
//! `w_fast ← w_fast + α_fast (w_avg − w_fast)`, `w_slow ← w_slow + α_slow (w_avg − w_slow)`,
//! each resampled particle is replaced by a uniform random pose with probability
//! `max(0, 1 − w_fast / w_slow)` — the recovery from a kidnapping or a failed global
//! localisation. Random particles are drawn from the poses the current scan allows (sensor
//! resetting, Lenser & Veloso 2000: two sightings matched to every pair of landmarks as far
//! apart), which the chapter recommends over uniform draws (§8.3.5); global localisation
//! starts from them too. The likelihood a scan of K sightings contributes to `w_avg` is its geometric
//! mean per sighting, `exp(ℓ / K)`, so that scans of different sizes are comparable and the
//! averages stay far from underflow.
//!
//! An accurate sensor against a finite particle set gives weights that are zero almost
//! everywhere — the chapter's "overly confident sensor" problem (§8.3.7): the weights use the
//! sensor's deviations times `sensor_inflation` (3 by default; 1 and 2 left 4 and 1 of 10
//! global localisations in a wrong place, `tests/localize.rs`).
//!
//! The estimate is the weighted mean and spread at the last correction, before resampling
//! puts in random particles that have not been weighed, carried through the motion updates
//! since.

use nalgebra::{Matrix3, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::{LandmarkMap, LocalizeError, Localizer, SightingModel};
use crate::filter::{
    Motion, Observation, effective_sample_size, low_variance_indices, mixture, normalised_weights,
    sample_gaussian,
};
use crate::geometry::{SE2, wrap_angle};

/// Monte Carlo localisation's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MclOptions {
    /// Number of particles.
    pub particles: usize,
    /// Random-particle injection (augmented MCL).
    pub inject: bool,
    /// The long- and short-term averaging rates, `0 ≤ α_slow ≪ α_fast`.
    pub alpha_slow: f64,
    /// The short-term rate.
    pub alpha_fast: f64,
    /// Factor on the sensor's standard deviations in the weights (module docs).
    pub sensor_inflation: f64,
    /// Margin (m) around the landmarks' bounding box where random particles are drawn.
    pub margin: f64,
    /// Seed of the sampling.
    pub seed: u64,
}

impl Default for MclOptions {
    fn default() -> Self {
        Self {
            particles: 1000,
            inject: true,
            alpha_slow: 0.01,
            alpha_fast: 0.2,
            sensor_inflation: 3.0,
            margin: 2.0,
            seed: 1,
        }
    }
}

/// The Monte Carlo localiser.
#[derive(Clone, Debug)]
pub struct MonteCarloLocalizer {
    particles: Vec<Vector3<f64>>,
    log_weights: Vec<f64>,
    map: LandmarkMap,
    model: SightingModel,
    options: MclOptions,
    rng: StdRng,
    averages: Option<(f64, f64)>,
    injected: usize,
    /// Global localisation before the first scan of two sightings: the particles are then
    /// drawn from the poses that scan allows.
    awaiting_first_scan: bool,
    /// The spread of a pose drawn from a scan: the sensor's accuracy at its range.
    jitter: Matrix3<f64>,
    /// The estimate from the last correction's weights, before resampling put in the random
    /// particles (which have not been weighed yet), carried through later motion updates.
    corrected: Option<(Vector3<f64>, Matrix3<f64>)>,
}

impl MonteCarloLocalizer {
    fn with_particles(
        particles: Vec<Vector3<f64>>,
        map: LandmarkMap,
        mut model: SightingModel,
        options: MclOptions,
        rng: StdRng,
    ) -> Result<Self, LocalizeError> {
        if particles.is_empty() {
            return Err(LocalizeError::NoParticles);
        }
        if map.is_empty() {
            return Err(LocalizeError::EmptyMap);
        }
        model.noise *= options.sensor_inflation.powi(2);
        let jitter = Matrix3::from_diagonal(&Vector3::new(
            4.0 * model.noise[(0, 0)],
            4.0 * model.noise[(0, 0)],
            4.0 * model.noise[(1, 1)],
        ));
        Ok(Self {
            log_weights: vec![0.0; particles.len()],
            particles,
            map,
            model,
            options,
            rng,
            averages: None,
            injected: 0,
            awaiting_first_scan: false,
            jitter,
            corrected: None,
        })
    }

    /// Position tracking: particles drawn from `N(initial, covariance)`.
    pub fn tracking(
        initial: &SE2,
        covariance: &Matrix3<f64>,
        map: LandmarkMap,
        model: SightingModel,
        options: MclOptions,
    ) -> Result<Self, LocalizeError> {
        let mut rng = StdRng::seed_from_u64(options.seed);
        let mean = initial.to_vector();
        let particles = (0..options.particles)
            .map(|_| sample_gaussian(&mean, covariance, &mut rng))
            .collect();
        Self::with_particles(particles, map, model, options, rng)
    }

    /// Global localisation: particles uniform over the map's box and all headings.
    pub fn global(
        map: LandmarkMap,
        model: SightingModel,
        options: MclOptions,
    ) -> Result<Self, LocalizeError> {
        let mut rng = StdRng::seed_from_u64(options.seed);
        let bounds = map.bounds(options.margin);
        let particles = (0..options.particles)
            .map(|_| random_pose(bounds, &mut rng))
            .collect();
        let mut mcl = Self::with_particles(particles, map, model, options, rng)?;
        mcl.awaiting_first_scan = true;
        Ok(mcl)
    }

    /// A pose the scan allows (module docs), or a uniform one when the scan allows none.
    fn sensor_pose(&mut self, candidates: &[Vector3<f64>]) -> Vector3<f64> {
        if candidates.is_empty() {
            return random_pose(self.map.bounds(self.options.margin), &mut self.rng);
        }
        let c = candidates[self.rng.random_range(0..candidates.len())];
        sample_gaussian(&c, &self.jitter, &mut self.rng)
    }

    /// Random particles injected so far.
    pub fn injected(&self) -> usize {
        self.injected
    }

    /// `1/Σ wᵢ²` of the current weights.
    pub fn effective_sample_size(&self) -> f64 {
        effective_sample_size(&normalised_weights(&self.log_weights))
    }
}

/// The weighted mean (circular in θ) and covariance of `particles`.
fn cloud(particles: &[Vector3<f64>], weights: &[f64]) -> (Vector3<f64>, Matrix3<f64>) {
    let point = Matrix3::zeros();
    mixture(weights, particles.iter().map(|p| (p, &point)))
}

/// The poses a scan allows (sensor resetting, Lenser & Veloso 2000): for two sightings `a`,
/// `b` at the points `pₐ`, `p_b` of the robot frame, every ordered pair of landmarks `(j, k)`
/// as far apart as `‖pₐ − p_b‖` (within three deviations of the ranges) fixes the pose:
/// `θ = ∠(m_k − mⱼ) − ∠(p_b − pₐ)`, `t = mⱼ − R(θ) pₐ`. The two sightings are the scan's
/// farthest apart (the best conditioned); a scan of one sighting allows no pose here.
fn scan_poses(
    observations: &[Observation],
    map: &LandmarkMap,
    model: &SightingModel,
) -> Vec<Vector3<f64>> {
    let points: Vec<nalgebra::Vector2<f64>> = observations
        .iter()
        .filter(|o| o.z.range.is_finite() && o.z.bearing.is_finite())
        .map(|o| nalgebra::Vector2::new(o.z.bearing.cos(), o.z.bearing.sin()) * o.z.range)
        .collect();
    let mut pair = None;
    let mut widest = 0.0;
    for (a, pa) in points.iter().enumerate() {
        for (b, pb) in points.iter().enumerate().skip(a + 1) {
            let d = (pa - pb).norm();
            if d > widest {
                widest = d;
                pair = Some((a, b));
            }
        }
    }
    let Some((a, b)) = pair else {
        return Vec::new();
    };
    let (pa, pb) = (points[a], points[b]);
    let tolerance =
        3.0 * (2.0 * model.noise[(0, 0)]).sqrt() + widest * 3.0 * model.noise[(1, 1)].sqrt();
    let seen = (pb - pa).y.atan2((pb - pa).x);
    let mut poses = Vec::new();
    for (j, mj) in map.positions().iter().enumerate() {
        for (k, mk) in map.positions().iter().enumerate() {
            if j == k || ((mk - mj).norm() - widest).abs() > tolerance {
                continue;
            }
            let theta = wrap_angle((mk - mj).y.atan2((mk - mj).x) - seen);
            let (s, c) = theta.sin_cos();
            let t = mj - nalgebra::Vector2::new(c * pa.x - s * pa.y, s * pa.x + c * pa.y);
            poses.push(Vector3::new(t.x, t.y, theta));
        }
    }
    poses
}

/// A pose uniform over the box `bounds` and all headings.
fn random_pose(
    (lo, hi): (nalgebra::Vector2<f64>, nalgebra::Vector2<f64>),
    rng: &mut StdRng,
) -> Vector3<f64> {
    Vector3::new(
        rng.random_range(lo.x..=hi.x),
        rng.random_range(lo.y..=hi.y),
        rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
    )
}

impl Localizer for MonteCarloLocalizer {
    fn predict(&mut self, motion: &Motion) {
        if let Some((mean, cov)) = self.corrected {
            let (next, g, r) = motion.apply(&mean);
            self.corrected = Some((next, g * cov * g.transpose() + r));
        }
        for p in &mut self.particles {
            let (next, _, r) = motion.apply(p);
            *p = sample_gaussian(&next, &r, &mut self.rng);
        }
    }

    fn correct(&mut self, observations: &[Observation]) {
        let sightings = observations
            .iter()
            .filter(|o| o.z.range.is_finite() && o.z.bearing.is_finite())
            .count();
        if sightings == 0 {
            return;
        }
        let candidates = if self.awaiting_first_scan || self.options.inject {
            scan_poses(observations, &self.map, &self.model)
        } else {
            Vec::new()
        };
        if self.awaiting_first_scan && !candidates.is_empty() {
            self.particles = (0..self.particles.len())
                .map(|_| self.sensor_pose(&candidates))
                .collect();
            self.awaiting_first_scan = false;
        }
        let scan: Vec<f64> = self
            .particles
            .iter()
            .map(|p| self.model.scan_log_likelihood(p, observations, &self.map))
            .collect();
        let w_avg = scan
            .iter()
            .map(|l| (l / sightings as f64).exp())
            .sum::<f64>()
            / scan.len() as f64;
        let (slow, fast) = match self.averages {
            None => (w_avg, w_avg),
            Some((slow, fast)) => (
                slow + self.options.alpha_slow * (w_avg - slow),
                fast + self.options.alpha_fast * (w_avg - fast),
            ),
        };
        self.averages = Some((slow, fast));
        for (l, s) in self.log_weights.iter_mut().zip(&scan) {
            *l += s;
        }
        let w = normalised_weights(&self.log_weights);
        self.corrected = Some(cloud(&self.particles, &w));
        let inject = if self.options.inject && slow > 0.0 {
            (1.0 - fast / slow).max(0.0)
        } else {
            0.0
        };
        let picks = low_variance_indices(&w, &mut self.rng);
        let old = std::mem::take(&mut self.particles);
        self.particles = picks
            .into_iter()
            .map(|i| {
                if inject > 0.0 && self.rng.random::<f64>() < inject {
                    self.injected += 1;
                    self.sensor_pose(&candidates)
                } else {
                    old[i]
                }
            })
            .collect();
        self.log_weights.iter_mut().for_each(|l| *l = 0.0);
    }

    /// The particles' weighted mean (circular in θ) and spread at the last correction (see
    /// the field), or of the particles as they are before any.
    fn estimate(&self) -> (SE2, Matrix3<f64>) {
        let (mean, cov) = self
            .corrected
            .unwrap_or_else(|| cloud(&self.particles, &normalised_weights(&self.log_weights)));
        (SE2::new(mean.x, mean.y, mean.z), cov)
    }

    fn belief_size(&self) -> usize {
        self.particles.len()
    }

    fn hypotheses(&self) -> Vec<(SE2, f64)> {
        let w = normalised_weights(&self.log_weights);
        self.particles
            .iter()
            .zip(w)
            .map(|(p, w)| (SE2::new(p.x, p.y, p.z), w))
            .collect()
    }
}
