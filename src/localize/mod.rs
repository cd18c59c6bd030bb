//! Localisation on a known landmark map (Probabilistic Robotics ch. 7–8): the robot's pose
//! alone is estimated, against a map given in advance ("localisation mode"), from the same
//! motion and range-bearing models as the SLAM filters.
//!
//! - [`EkfLocalizer`]: EKF localisation with known or maximum-likelihood correspondences
//!   (Tables 7.2, 7.3).
//! - [`UkfLocalizer`]: UKF localisation on the state augmented with the control and the
//!   measurement noise (Table 7.4).
//! - [`MonteCarloLocalizer`]: Monte Carlo localisation with low-variance resampling and
//!   random-particle injection driven by short- and long-term likelihood averages (Tables 8.2,
//!   8.3): position tracking, global localisation, the kidnapped robot.
//! - [`GridLocalizer`]: histogram (Markov) localisation on an `(x, y, θ)` grid (Table 8.1).
//! - [`MultiHypothesisLocalizer`]: a set of Kalman hypotheses with probabilities, split on
//!   ambiguous sightings, merged and pruned (Jensfelt & Kristensen, 2001).
//!
//! All implement [`Localizer`]; [`localize`] runs one over the steps of a run and
//! [`score_localization`] scores the result against the truth.

mod ekf;
mod kld;
mod markov;
mod mcl;
mod mht;
mod runner;
mod ukf;

pub use ekf::EkfLocalizer;
pub use kld::KldSampling;
pub use markov::{GridLocalizer, GridOptions};
pub use mcl::{
    LandmarkSensor, MAP_MOTION_DRAWS, MclOptions, MonteCarloLocalizer, RangeScanSensor, SensorModel,
};
pub use mht::{MhtOptions, MultiHypothesisLocalizer};
pub use runner::{
    LocalizationScore, LocalizationTrace, Tolerance, localize, localize_scans, score_localization,
};
pub use ukf::UkfLocalizer;

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

use crate::filter::{Motion, Observation};
use crate::geometry::SE2;
use crate::models::{RangeBearingNoise, innovation, range_bearing};

/// Settings a localiser cannot run with.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LocalizeError {
    /// A grid cell must have a positive size.
    #[error("the grid resolution must be a positive length in metres, found {0}")]
    Resolution(f64),
    /// A grid needs heading bins.
    #[error("the grid needs at least one heading bin")]
    HeadingBins,
    /// A particle filter needs particles.
    #[error("Monte Carlo localisation needs at least one particle (found --particles 0)")]
    NoParticles,
    /// Nothing to localise against.
    #[error("the map has no landmark to localise against")]
    EmptyMap,
    /// An occupancy grid where the robot cannot be.
    #[error("the occupancy grid has no free cell for the robot")]
    NoFreeCell,
}

/// The known map: landmark positions and their ids (any ids, as a map file numbers them).
#[derive(Clone, Debug, PartialEq, Default)]
pub struct LandmarkMap {
    positions: Vec<Vector2<f64>>,
    ids: Vec<usize>,
    index: std::collections::HashMap<usize, usize>,
}

impl LandmarkMap {
    /// A map from `[x, y]` pairs with ids `0, 1, …` (a simulated run's landmarks).
    pub fn from_points(points: &[[f64; 2]]) -> Self {
        Self::from_ids(
            points
                .iter()
                .enumerate()
                .map(|(id, p)| (id, Vector2::new(p[0], p[1]))),
        )
    }

    /// A map from `(id, position)` pairs; a repeated id keeps its last position.
    pub fn from_ids(landmarks: impl IntoIterator<Item = (usize, Vector2<f64>)>) -> Self {
        let mut map = Self::default();
        for (id, m) in landmarks {
            match map.index.get(&id) {
                Some(&k) => map.positions[k] = m,
                None => {
                    map.index.insert(id, map.positions.len());
                    map.positions.push(m);
                    map.ids.push(id);
                }
            }
        }
        map
    }

    /// The positions, in the map's order (the order of [`LandmarkMap::ids`]).
    pub fn positions(&self) -> &[Vector2<f64>] {
        &self.positions
    }

    /// The ids, in the map's order.
    pub fn ids(&self) -> &[usize] {
        &self.ids
    }

    /// The place in the map's order of landmark `id`.
    pub fn slot(&self, id: usize) -> Option<usize> {
        self.index.get(&id).copied()
    }

    /// Number of landmarks.
    pub fn len(&self) -> usize {
        self.positions.len()
    }

    /// Whether the map has no landmark.
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// The corners of the landmarks' bounding box, widened by `margin` on every side: where
    /// global localisation looks for the robot.
    pub fn bounds(&self, margin: f64) -> (Vector2<f64>, Vector2<f64>) {
        let mut lo = Vector2::repeat(f64::INFINITY);
        let mut hi = Vector2::repeat(f64::NEG_INFINITY);
        for m in &self.positions {
            lo = lo.inf(m);
            hi = hi.sup(m);
        }
        if self.positions.is_empty() {
            (lo, hi) = (Vector2::zeros(), Vector2::zeros());
        }
        (lo - Vector2::repeat(margin), hi + Vector2::repeat(margin))
    }
}

/// What a localiser keeps: its belief of the robot's pose, updated by motion and by the
/// sensor's scans `Z` (by default landmark sightings; a laser's `(bearing, range)` readings for
/// [`RangeScanSensor`]).
pub trait Localizer<Z: ?Sized = [Observation]> {
    /// The motion update.
    fn predict(&mut self, motion: &Motion);
    /// The correction with one scan (sightings: `landmark` is the map id when correspondences
    /// are known).
    fn correct(&mut self, scan: &Z);
    /// The pose estimate and its covariance (of the belief's main mode for a multi-modal one,
    /// as stated by each localiser).
    fn estimate(&self) -> (SE2, Matrix3<f64>);
    /// The size of the belief: hypotheses, particles or grid cells with mass.
    fn belief_size(&self) -> usize;
    /// Weighted pose hypotheses for plots: particles, hypotheses, or the grid's heaviest
    /// cells; empty for a single Gaussian.
    fn hypotheses(&self) -> Vec<(SE2, f64)> {
        Vec::new()
    }
    /// A belief of discrete hypotheses: the probability of the most probable one.
    fn best_probability(&self) -> Option<f64> {
        None
    }
    /// How many times the belief collapsed (nothing explained a scan) and was re-initialised.
    fn recoveries(&self) -> usize {
        0
    }
}

/// The likelihood model of one sighting from a pose known exactly (particles and grid
/// cells): a mixture of the range-bearing Gaussian of the corresponding landmark — the
/// given one, or the most likely one with unknown correspondences — with weight `1 − ε` and a
/// uniform "random measurement" density over the sensor's range and field of view with
/// weight `ε`, so that one unexplained sighting cannot zero a belief (the beam model's
/// `z_rand`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SightingModel {
    /// The sensor's noise `Q` (inflated by a grid's cell size where cells are scored).
    pub noise: Matrix2<f64>,
    /// Weight of the uniform component.
    pub random_weight: f64,
    /// The sensor's range (m) and full field of view (rad), for the uniform density.
    pub max_range: f64,
    /// The sensor's full field of view (rad).
    pub field_of_view: f64,
}

impl SightingModel {
    /// The model of a sensor with `noise`, range and field of view, 5 % random sightings.
    pub fn new(noise: &RangeBearingNoise, max_range: f64, field_of_view: f64) -> Self {
        Self {
            noise: noise.covariance(),
            random_weight: 0.05,
            max_range,
            field_of_view,
        }
    }

    /// `ln p(z | x, m)` of one sighting (type docs). Landmarks whose distance differs from the
    /// sighted range by more than six range deviations are skipped: their Gaussian is below
    /// `e⁻¹⁸` of its peak, far under the uniform component.
    pub fn log_likelihood(&self, x: &Vector3<f64>, o: &Observation, map: &LandmarkMap) -> f64 {
        let Some(information) = self.noise.try_inverse() else {
            return f64::NEG_INFINITY;
        };
        let log_normaliser = -std::f64::consts::TAU.ln() - 0.5 * self.noise.determinant().ln();
        let cutoff = 6.0 * self.noise[(0, 0)].sqrt();
        let gaussian = |m: &Vector2<f64>| {
            let range = (m - x.xy()).norm();
            if (range - o.z.range).abs() > cutoff {
                return f64::NEG_INFINITY;
            }
            range_bearing(x, m).map_or(f64::NEG_INFINITY, |(zp, _, _)| {
                let nu = innovation(&o.z, &zp);
                log_normaliser - 0.5 * (nu.transpose() * information * nu)[(0, 0)]
            })
        };
        let best = match o.landmark {
            Some(id) => map
                .slot(id)
                .map_or(f64::NEG_INFINITY, |k| gaussian(&map.positions[k])),
            None => map
                .positions
                .iter()
                .map(gaussian)
                .fold(f64::NEG_INFINITY, f64::max),
        };
        let uniform = 1.0 / (self.max_range * self.field_of_view);
        let (a, b) = (
            (1.0 - self.random_weight).ln() + best,
            self.random_weight.ln() + uniform.ln(),
        );
        // ln(eᵃ + eᵇ) without overflow.
        a.max(b) + (-(a - b).abs()).exp().ln_1p()
    }

    /// The sum over a scan.
    pub fn scan_log_likelihood(
        &self,
        x: &Vector3<f64>,
        observations: &[Observation],
        map: &LandmarkMap,
    ) -> f64 {
        observations
            .iter()
            .filter(|o| o.z.range.is_finite() && o.z.bearing.is_finite())
            .map(|o| self.log_likelihood(x, o, map))
            .sum()
    }
}
