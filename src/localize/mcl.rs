//! Monte Carlo localisation (Probabilistic Robotics Tables 8.2 and 8.3): M particles, each a
//! pose; the motion update draws every particle from the motion model, the correction weighs
//! it by the scan's likelihood and resamples (low variance). The sensor is a
//! [`SensorModel`]: landmark sightings on a [`LandmarkMap`] ([`LandmarkSensor`], the
//! [`Localizer`]) or range scans on an occupancy grid's likelihood field ([`RangeScanSensor`]).
//!
//! **Augmented MCL** adds random particles when the scans become less likely than they used
//! to be: with `w_avg` the particles' average likelihood, a short- and a long-term average
//! `w_fast ← w_fast + α_fast (w_avg − w_fast)`, `w_slow ← w_slow + α_slow (w_avg − w_slow)`,
//! each resampled particle is replaced by a random pose with probability
//! `max(0, 1 − w_fast / w_slow)` — the recovery from a kidnapping or a failed global
//! localisation. Random poses come from the poses the current scan allows where the sensor
//! can say (sensor resetting, Lenser & Veloso 2000: two landmark sightings matched to every
//! pair of landmarks as far apart), which the chapter recommends over uniform draws
//! (§8.3.5), and uniformly from free space otherwise; global localisation starts from them
//! too. The likelihood a scan of K readings contributes to `w_avg` is its geometric mean per
//! reading, `exp(ℓ / K)`, so that scans of different sizes are comparable and the averages stay
//! far from underflow.
//!
//! An accurate sensor against a finite particle set gives weights that are zero almost
//! everywhere — the chapter's "overly confident sensor" problem (§8.3.7): the landmark sensor
//! weighs with its deviations times `sensor_inflation` (3 by default, chosen on the global
//! localisations of `tests/localize.rs`).
//!
//! A 72-beam laser scan is sharper still: with `tempering`, a scan is weighed with the power
//! of its likelihood that keeps the effective sample size at a fraction of the particles, and
//! resampled copies are roughened, so that the cloud concentrates over several scans (the
//! floor-of-rooms tests of `tests/localize.rs` compare it with and without).
//!
//! The estimate is the weighted mean and spread at the last correction, before resampling
//! puts in random particles that have not been weighed, carried through the motion updates
//! since.

use nalgebra::{Matrix3, Vector2, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::{KldSampling, LandmarkMap, LocalizeError, Localizer, SightingModel};
use crate::filter::{
    Motion, Observation, effective_sample_size, low_variance_indices, mixture, normalised_weights,
    sample_gaussian,
};
use crate::geometry::{SE2, wrap_angle};
use crate::models::{LikelihoodField, OccupancyGrid};

/// What Monte Carlo and grid localisation weigh poses with, and where the robot can be.
pub trait SensorModel {
    /// One scan of the sensor.
    type Scan: ?Sized;
    /// `ln p(scan | pose, map)`.
    fn log_likelihood(&self, pose: &Vector3<f64>, scan: &Self::Scan) -> f64;
    /// The readings of `scan` the likelihood uses (0: the scan says nothing).
    fn readings(&self, scan: &Self::Scan) -> usize;
    /// A pose uniform over the space the robot can be in, all headings.
    fn random_pose(&self, rng: &mut StdRng) -> Vector3<f64>;
    /// The corners of the box the robot can be in.
    fn extent(&self) -> (Vector2<f64>, Vector2<f64>);
    /// The poses `scan` allows, for sensor resetting; empty when the sensor cannot say.
    fn scan_poses(&self, _scan: &Self::Scan) -> Vec<Vector3<f64>> {
        Vec::new()
    }
    /// The spread of a pose drawn around one of [`SensorModel::scan_poses`].
    fn scan_pose_spread(&self) -> Matrix3<f64> {
        Matrix3::zeros()
    }
    /// `p(x | m)` of the map-consistent motion model (Table 5.5): 0 where the robot cannot be
    /// (occupied space), 1 elsewhere; 1 everywhere for a map that says nothing of free space.
    fn map_prior(&self, _pose: &Vector3<f64>) -> f64 {
        1.0
    }
}

/// Range-bearing sightings of a landmark map ([`SightingModel`]), with the deviations
/// inflated; random poses over the landmarks' box widened by a margin.
#[derive(Clone, Debug)]
pub struct LandmarkSensor {
    map: LandmarkMap,
    model: SightingModel,
    margin: f64,
}

impl LandmarkSensor {
    /// The sensor of `model` on `map`, its deviations times `inflation`, random poses within
    /// `margin` of the landmarks' box.
    pub fn new(
        map: LandmarkMap,
        mut model: SightingModel,
        inflation: f64,
        margin: f64,
    ) -> Result<Self, LocalizeError> {
        if map.is_empty() {
            return Err(LocalizeError::EmptyMap);
        }
        model.noise *= inflation.powi(2);
        Ok(Self { map, model, margin })
    }

    /// The same sensor with `extra` added to its noise covariance.
    pub fn widened(mut self, extra: nalgebra::Matrix2<f64>) -> Self {
        self.model.noise += extra;
        self
    }

    /// The sensor's range.
    pub fn max_range(&self) -> f64 {
        self.model.max_range
    }
}

impl SensorModel for LandmarkSensor {
    type Scan = [Observation];

    fn log_likelihood(&self, pose: &Vector3<f64>, scan: &[Observation]) -> f64 {
        self.model.scan_log_likelihood(pose, scan, &self.map)
    }

    fn readings(&self, scan: &[Observation]) -> usize {
        scan.iter()
            .filter(|o| o.z.range.is_finite() && o.z.bearing.is_finite())
            .count()
    }

    fn random_pose(&self, rng: &mut StdRng) -> Vector3<f64> {
        let (lo, hi) = self.map.bounds(self.margin);
        Vector3::new(
            rng.random_range(lo.x..=hi.x),
            rng.random_range(lo.y..=hi.y),
            rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
        )
    }

    fn extent(&self) -> (Vector2<f64>, Vector2<f64>) {
        self.map.bounds(self.margin)
    }

    fn scan_poses(&self, scan: &[Observation]) -> Vec<Vector3<f64>> {
        scan_poses(scan, &self.map, &self.model)
    }

    /// The sensor's accuracy: twice its (inflated) deviations.
    fn scan_pose_spread(&self) -> Matrix3<f64> {
        let q = self.model.noise;
        Matrix3::from_diagonal(&Vector3::new(
            4.0 * q[(0, 0)],
            4.0 * q[(0, 0)],
            4.0 * q[(1, 1)],
        ))
    }
}

/// A laser's range scans `(bearing, range)` on an occupancy grid, weighed by its likelihood
/// field ([`LikelihoodField`]); random poses in the grid's free cells.
#[derive(Clone, Debug)]
pub struct RangeScanSensor {
    field: LikelihoodField,
    free: Vec<Vector2<f64>>,
    resolution: f64,
}

impl RangeScanSensor {
    /// The likelihood field of `grid` with `z_hit`, `z_rand`, `sigma_hit` and the sensor's
    /// range; fails on a grid without a free cell.
    pub fn new(
        grid: OccupancyGrid,
        z_hit: f64,
        z_rand: f64,
        sigma_hit: f64,
        max_range: f64,
    ) -> Result<Self, LocalizeError> {
        let free = grid.free_cells();
        if free.is_empty() {
            return Err(LocalizeError::NoFreeCell);
        }
        let resolution = grid.resolution();
        Ok(Self {
            field: LikelihoodField::new(grid, z_hit, z_rand, sigma_hit, max_range),
            free,
            resolution,
        })
    }
}

impl SensorModel for RangeScanSensor {
    type Scan = [(f64, f64)];

    fn log_likelihood(&self, pose: &Vector3<f64>, scan: &[(f64, f64)]) -> f64 {
        self.field.scan_log_likelihood(pose, scan)
    }

    fn readings(&self, scan: &[(f64, f64)]) -> usize {
        scan.iter()
            .filter(|(_, z)| z.is_finite() && *z < self.field.max_range)
            .count()
    }

    fn extent(&self) -> (Vector2<f64>, Vector2<f64>) {
        self.field.extent()
    }

    fn map_prior(&self, pose: &Vector3<f64>) -> f64 {
        if self.field.grid().is_occupied(&pose.xy()) {
            0.0
        } else {
            1.0
        }
    }

    fn random_pose(&self, rng: &mut StdRng) -> Vector3<f64> {
        let c = self.free[rng.random_range(0..self.free.len())];
        let half = self.resolution / 2.0;
        Vector3::new(
            c.x + rng.random_range(-half..half),
            c.y + rng.random_range(-half..half),
            rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
        )
    }
}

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
    /// Landmark sensor: the factor on the sensor's standard deviations (module docs).
    pub sensor_inflation: f64,
    /// Landmark sensor: margin (m) around the landmarks' box where random particles are drawn.
    pub margin: f64,
    /// Adaptive tempering (`Some(fraction)`): a scan is weighed with the power `β ≤ 1` of
    /// its likelihood that keeps the effective sample size at `fraction · M`, and resampled
    /// copies are jittered by the cloud's spread times `M^{-1/3}` (roughening), so that a
    /// sharp sensor does not collapse a spread-out cloud onto its first look-alike.
    pub tempering: Option<f64>,
    /// The map-consistent motion model (Table 5.6): a particle's motion is redrawn while it
    /// ends where [`SensorModel::map_prior`] is 0 (up to [`MAP_MOTION_DRAWS`] draws; a particle
    /// still in a wall then gets weight 0).
    pub map_consistent_motion: bool,
    /// KLD-sampling: resampling keeps as many particles as the belief's spread needs, at most
    /// `particles` ([`KldSampling`]).
    pub kld: Option<KldSampling>,
    /// Seed of the sampling.
    pub seed: u64,
}

/// How many times the map-consistent motion model redraws a particle that ended in a wall.
pub const MAP_MOTION_DRAWS: usize = 20;

impl Default for MclOptions {
    fn default() -> Self {
        Self {
            particles: 1000,
            inject: true,
            alpha_slow: 0.01,
            alpha_fast: 0.2,
            sensor_inflation: 3.0,
            margin: 2.0,
            tempering: None,
            map_consistent_motion: true,
            kld: None,
            seed: 1,
        }
    }
}

/// The Monte Carlo localiser over sensor `S`.
#[derive(Clone, Debug)]
pub struct MonteCarloLocalizer<S: SensorModel = LandmarkSensor> {
    particles: Vec<Vector3<f64>>,
    log_weights: Vec<f64>,
    sensor: S,
    options: MclOptions,
    rng: StdRng,
    averages: Option<(f64, f64)>,
    injected: usize,
    /// Corrections that found every particle impossible and redrew the cloud.
    recoveries: usize,
    /// Global localisation before its first scan: the particles are then redrawn from the
    /// poses the scan allows, where the sensor can say.
    awaiting_first_scan: bool,
    /// The estimate from the last correction's weights, before resampling put in the random
    /// particles (which have not been weighed yet), carried through later motion updates.
    corrected: Option<(Vector3<f64>, Matrix3<f64>)>,
}

impl MonteCarloLocalizer<LandmarkSensor> {
    /// Position tracking on a landmark map: particles drawn from `N(initial, covariance)`.
    pub fn tracking(
        initial: &SE2,
        covariance: &Matrix3<f64>,
        map: LandmarkMap,
        model: SightingModel,
        options: MclOptions,
    ) -> Result<Self, LocalizeError> {
        let sensor = LandmarkSensor::new(map, model, options.sensor_inflation, options.margin)?;
        Self::tracking_with(initial, covariance, sensor, options)
    }

    /// Global localisation on a landmark map: particles over the map's box and all headings,
    /// redrawn from the first scan's poses.
    pub fn global(
        map: LandmarkMap,
        model: SightingModel,
        options: MclOptions,
    ) -> Result<Self, LocalizeError> {
        let sensor = LandmarkSensor::new(map, model, options.sensor_inflation, options.margin)?;
        Self::global_with(sensor, options)
    }
}

impl<S: SensorModel> MonteCarloLocalizer<S> {
    fn with_particles(
        particles: Vec<Vector3<f64>>,
        sensor: S,
        options: MclOptions,
        rng: StdRng,
    ) -> Result<Self, LocalizeError> {
        if particles.is_empty() {
            return Err(LocalizeError::NoParticles);
        }
        Ok(Self {
            log_weights: vec![0.0; particles.len()],
            particles,
            sensor,
            options,
            rng,
            averages: None,
            injected: 0,
            recoveries: 0,
            awaiting_first_scan: false,
            corrected: None,
        })
    }

    /// Position tracking with `sensor`: particles drawn from `N(initial, covariance)`.
    pub fn tracking_with(
        initial: &SE2,
        covariance: &Matrix3<f64>,
        sensor: S,
        options: MclOptions,
    ) -> Result<Self, LocalizeError> {
        let mut rng = StdRng::seed_from_u64(options.seed);
        let mean = initial.to_vector();
        let particles = (0..options.particles)
            .map(|_| sample_gaussian(&mean, covariance, &mut rng))
            .collect();
        Self::with_particles(particles, sensor, options, rng)
    }

    /// Global localisation with `sensor`: particles uniform where the robot can be (redrawn
    /// from the first scan's poses where the sensor can say).
    pub fn global_with(sensor: S, options: MclOptions) -> Result<Self, LocalizeError> {
        let mut rng = StdRng::seed_from_u64(options.seed);
        let particles = (0..options.particles)
            .map(|_| sensor.random_pose(&mut rng))
            .collect();
        let mut mcl = Self::with_particles(particles, sensor, options, rng)?;
        mcl.awaiting_first_scan = true;
        Ok(mcl)
    }

    fn sensor_pose(&mut self, candidates: &[Vector3<f64>]) -> Vector3<f64> {
        sensor_pose(&self.sensor, candidates, &mut self.rng)
    }

    /// Random particles injected so far.
    pub fn injected(&self) -> usize {
        self.injected
    }

    /// Corrections so far in which no particle could explain the scan (every weight zero):
    /// the cloud was then redrawn from the poses the scan allows, or uniformly.
    pub fn recoveries(&self) -> usize {
        self.recoveries
    }

    /// `1/Σ wᵢ²` of the current weights.
    pub fn effective_sample_size(&self) -> f64 {
        effective_sample_size(&normalised_weights(&self.log_weights))
    }

    /// The motion update: every particle drawn from the motion model.
    pub fn predict_motion(&mut self, motion: &Motion) {
        if let Some((mean, cov)) = self.corrected {
            let (next, g, r) = motion.apply(&mean);
            self.corrected = Some((next, g * cov * g.transpose() + r));
        }
        let (sensor, rng) = (&self.sensor, &mut self.rng);
        for (p, l) in self.particles.iter_mut().zip(&mut self.log_weights) {
            let (next, _, r) = motion.apply(p);
            let mut draw = sample_gaussian(&next, &r, rng);
            if self.options.map_consistent_motion {
                for _ in 1..MAP_MOTION_DRAWS {
                    if sensor.map_prior(&draw) > 0.0 {
                        break;
                    }
                    draw = sample_gaussian(&next, &r, rng);
                }
                *l += sensor.map_prior(&draw).ln();
            }
            *p = draw;
        }
    }

    /// The correction with one scan (module docs).
    pub fn correct_scan(&mut self, scan: &S::Scan) {
        let readings = self.sensor.readings(scan);
        if readings == 0 {
            return;
        }
        let candidates = if self.awaiting_first_scan || self.options.inject {
            self.sensor.scan_poses(scan)
        } else {
            Vec::new()
        };
        if self.awaiting_first_scan && !candidates.is_empty() {
            self.particles = (0..self.particles.len())
                .map(|_| self.sensor_pose(&candidates))
                .collect();
        }
        self.awaiting_first_scan = false;
        let score = |sensor: &S, particles: &[Vector3<f64>]| -> Vec<f64> {
            particles
                .iter()
                .map(|p| sensor.log_likelihood(p, scan))
                .collect()
        };
        let mut scores = score(&self.sensor, &self.particles);
        let possible = |log_weights: &[f64], scores: &[f64]| {
            log_weights
                .iter()
                .zip(scores)
                .any(|(l, s)| (l + s).is_finite())
        };
        if !possible(&self.log_weights, &scores) {
            // The belief collapsed: no particle explains the scan. Start over from it.
            self.recoveries += 1;
            self.particles = (0..self.particles.len())
                .map(|_| self.sensor_pose(&candidates))
                .collect();
            self.log_weights.iter_mut().for_each(|l| *l = 0.0);
            self.averages = None;
            scores = score(&self.sensor, &self.particles);
        }
        let w_avg = scores
            .iter()
            .map(|l| (l / readings as f64).exp())
            .sum::<f64>()
            / scores.len() as f64;
        let (slow, fast) = match self.averages {
            None => (w_avg, w_avg),
            Some((slow, fast)) => (
                slow + self.options.alpha_slow * (w_avg - slow),
                fast + self.options.alpha_fast * (w_avg - fast),
            ),
        };
        self.averages = Some((slow, fast));
        let beta = self.options.tempering.map_or(1.0, |fraction| {
            tempering_power(&self.log_weights, &scores, fraction)
        });
        for (l, s) in self.log_weights.iter_mut().zip(&scores) {
            *l += beta * s;
        }
        let w = normalised_weights(&self.log_weights);
        self.corrected = Some(cloud(&self.particles, &w));
        let inject = if self.options.inject && slow > 0.0 {
            (1.0 - fast / slow).max(0.0)
        } else {
            0.0
        };
        let roughening = (beta < 1.0).then(|| {
            let spread = self.corrected.expect("set above").1;
            spread * (self.particles.len() as f64).powf(-2.0 / 3.0)
        });
        let old = std::mem::take(&mut self.particles);
        let (sensor, injected) = (&self.sensor, &mut self.injected);
        // The resampled particle `i`: a random one with probability `inject`, else a copy
        // (roughened when the scan was tempered).
        let mut draw = |i: usize, rng: &mut StdRng| {
            if inject > 0.0 && rng.random::<f64>() < inject {
                *injected += 1;
                sensor_pose(sensor, &candidates, rng)
            } else if let Some(jitter) = &roughening {
                sample_gaussian(&old[i], jitter, rng)
            } else {
                old[i]
            }
        };
        self.particles = match &self.options.kld {
            None => {
                let picks = low_variance_indices(&w, &mut self.rng);
                picks.into_iter().map(|i| draw(i, &mut self.rng)).collect()
            }
            Some(kld) => kld.resample(&w, self.options.particles, &mut self.rng, draw),
        };
        self.log_weights = vec![0.0; self.particles.len()];
    }

    /// The particles' weighted mean (circular in θ) and spread at the last correction (see
    /// the field), or of the particles as they are before any.
    pub fn estimate_pose(&self) -> (SE2, Matrix3<f64>) {
        let (mean, cov) = self
            .corrected
            .unwrap_or_else(|| cloud(&self.particles, &normalised_weights(&self.log_weights)));
        (SE2::new(mean.x, mean.y, mean.z), cov)
    }

    /// The particles with their weights.
    pub fn particles(&self) -> Vec<(SE2, f64)> {
        let w = normalised_weights(&self.log_weights);
        self.particles
            .iter()
            .zip(w)
            .map(|(p, w)| (SE2::new(p.x, p.y, p.z), w))
            .collect()
    }
}

/// A pose the scan allows (one of `candidates`, spread by the sensor's accuracy), or a uniform
/// one when it allows none.
fn sensor_pose<S: SensorModel>(
    sensor: &S,
    candidates: &[Vector3<f64>],
    rng: &mut StdRng,
) -> Vector3<f64> {
    if candidates.is_empty() {
        return sensor.random_pose(rng);
    }
    let c = candidates[rng.random_range(0..candidates.len())];
    sample_gaussian(&c, &sensor.scan_pose_spread(), rng)
}

/// The largest `β ∈ (0, 1]` for which the weights `log_weights + β scores` keep an effective
/// sample size of at least `fraction · M` (bisection; 1 when the full scan does).
fn tempering_power(log_weights: &[f64], scores: &[f64], fraction: f64) -> f64 {
    let ess = |beta: f64| {
        let tempered: Vec<f64> = log_weights
            .iter()
            .zip(scores)
            .map(|(l, s)| l + beta * s)
            .collect();
        effective_sample_size(&normalised_weights(&tempered))
    };
    let target = fraction * log_weights.len() as f64;
    if ess(1.0) >= target {
        return 1.0;
    }
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if ess(mid) >= target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo.max(1e-6)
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

impl<S: SensorModel> Localizer<S::Scan> for MonteCarloLocalizer<S> {
    fn predict(&mut self, motion: &Motion) {
        self.predict_motion(motion)
    }

    fn correct(&mut self, scan: &S::Scan) {
        self.correct_scan(scan)
    }

    fn estimate(&self) -> (SE2, Matrix3<f64>) {
        self.estimate_pose()
    }

    fn belief_size(&self) -> usize {
        self.particles.len()
    }

    fn hypotheses(&self) -> Vec<(SE2, f64)> {
        self.particles()
    }

    fn recoveries(&self) -> usize {
        self.recoveries()
    }
}
