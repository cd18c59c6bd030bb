//! Multi-hypothesis localisation (Jensfelt & Kristensen, 2001; Probabilistic Robotics §7.8):
//! a set of Gaussian hypotheses `N(μᵢ, Σᵢ)` with probabilities `pᵢ`, each one an EKF
//! localiser. With unknown correspondences a sighting can fit several landmarks: a hypothesis
//! then splits into one child per landmark inside the gate, each corrected with it and
//! weighted by Bayes' rule, `pᵢⱼ ∝ pᵢ N(z; ẑⱼ, Sⱼ)`; a sighting no landmark explains weighs
//! the hypothesis by the density of a random sighting. Hypotheses closer than the merge
//! distance (Mahalanobis, `(μₐ − μ_b)ᵀ (Σₐ + Σ_b)⁻¹ (μₐ − μ_b)`) are merged by moment matching;
//! those far less probable than the best are pruned, and at most `max_hypotheses` are kept.
//!
//! Global localisation starts from the first sighting: for every landmark and `initial_headings`
//! headings, the pose that sees the landmark as sighted, with the spread of the heading
//! sampling — the hypotheses that the rest of the run confirms or prunes.

use nalgebra::{Matrix3, Vector2, Vector3};

use super::ekf::{kalman_update, linearise};
use super::{LandmarkMap, Localizer};
use crate::filter::{Motion, Observation};
use crate::geometry::{SE2, wrap_angle};
use crate::models::RangeBearingNoise;
use crate::models::{innovation, log_gaussian2};

/// Multi-hypothesis localisation's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MhtOptions {
    /// χ² (2 dof) gate of a landmark candidate.
    pub gate: f64,
    /// Most hypotheses kept.
    pub max_hypotheses: usize,
    /// Hypotheses less probable than this times the best are dropped.
    pub prune_ratio: f64,
    /// Merge distance (Mahalanobis², 3 dof).
    pub merge_distance: f64,
    /// Global localisation: headings tried per landmark for the first sighting.
    pub initial_headings: usize,
    /// The density of a sighting no landmark explains (per m·rad): 1/(range × field of view)
    /// of the sensor.
    pub unexplained_density: f64,
}

impl Default for MhtOptions {
    fn default() -> Self {
        Self {
            gate: 9.21,
            max_hypotheses: 100,
            prune_ratio: 1e-4,
            merge_distance: 2.0,
            initial_headings: 16,
            unexplained_density: 1.0 / (6.0 * std::f64::consts::PI),
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct Hypothesis {
    mean: Vector3<f64>,
    covariance: Matrix3<f64>,
    log_probability: f64,
}

/// The multi-hypothesis localiser.
#[derive(Clone, Debug)]
pub struct MultiHypothesisLocalizer {
    hypotheses: Vec<Hypothesis>,
    map: LandmarkMap,
    noise: RangeBearingNoise,
    options: MhtOptions,
    /// Global localisation before its first sighting.
    awaiting_first_sighting: bool,
}

impl MultiHypothesisLocalizer {
    /// Tracking from given hypotheses, equally probable.
    pub fn tracking(
        hypotheses: &[(SE2, Matrix3<f64>)],
        map: LandmarkMap,
        noise: RangeBearingNoise,
        options: MhtOptions,
    ) -> Self {
        Self {
            hypotheses: hypotheses
                .iter()
                .map(|(pose, covariance)| Hypothesis {
                    mean: pose.to_vector(),
                    covariance: *covariance,
                    log_probability: 0.0,
                })
                .collect(),
            map,
            noise,
            options,
            awaiting_first_sighting: false,
        }
    }

    /// Global localisation: the hypotheses come from the first sighting (module docs).
    pub fn global(map: LandmarkMap, noise: RangeBearingNoise, options: MhtOptions) -> Self {
        Self {
            hypotheses: Vec::new(),
            map,
            noise,
            options,
            awaiting_first_sighting: true,
        }
    }

    /// The hypotheses' normalised probabilities, in the order of [`Localizer::hypotheses`].
    fn probabilities(&self) -> Vec<f64> {
        let logs: Vec<f64> = self.hypotheses.iter().map(|h| h.log_probability).collect();
        crate::filter::normalised_weights(&logs)
    }

    /// The poses that see landmark `m` as `z`, one per sampled heading.
    fn seed_from(&mut self, o: &Observation) {
        let n = self.options.initial_headings.max(1);
        let step = std::f64::consts::TAU / n as f64;
        let sigma_theta = step / 2.0;
        let sigma_position = (o.z.range * sigma_theta).max(self.noise.sigma_range);
        let covariance = Matrix3::from_diagonal(&Vector3::new(
            sigma_position.powi(2),
            sigma_position.powi(2),
            sigma_theta.powi(2),
        ));
        for m in self.map.positions() {
            for k in 0..n {
                let theta = -std::f64::consts::PI + (k as f64 + 0.5) * step;
                let direction = theta + o.z.bearing;
                let t = m - Vector2::new(direction.cos(), direction.sin()) * o.z.range;
                self.hypotheses.push(Hypothesis {
                    mean: Vector3::new(t.x, t.y, theta),
                    covariance,
                    log_probability: 0.0,
                });
            }
        }
    }

    /// One sighting: every hypothesis splits over the landmarks in its gate (module docs).
    fn split(&mut self, o: &Observation) {
        let unexplained = self.options.unexplained_density.ln();
        let mut children = Vec::with_capacity(self.hypotheses.len());
        for h in &self.hypotheses {
            let candidates: Vec<usize> = match o.landmark {
                Some(id) => self.map.slot(id).into_iter().collect(),
                None => (0..self.map.len()).collect(),
            };
            let mut explained = false;
            for id in candidates {
                let Some(l) = linearise(
                    &h.mean,
                    &h.covariance,
                    &self.map.positions()[id],
                    &self.noise,
                ) else {
                    continue;
                };
                let Some((ll, d2)) = log_gaussian2(&innovation(&o.z, &l.z), &l.s) else {
                    continue;
                };
                if d2 >= self.options.gate {
                    continue;
                }
                let mut child = *h;
                if kalman_update(&mut child.mean, &mut child.covariance, &o.z, &l) {
                    child.log_probability += ll;
                    children.push(child);
                    explained = true;
                }
            }
            if !explained {
                let mut child = *h;
                child.log_probability += unexplained;
                children.push(child);
            }
        }
        self.hypotheses = children;
        self.merge_and_prune();
    }

    /// Merges close hypotheses, prunes improbable ones, keeps the most probable.
    fn merge_and_prune(&mut self) {
        let mut sorted = std::mem::take(&mut self.hypotheses);
        sorted.sort_by(|a, b| b.log_probability.total_cmp(&a.log_probability));
        let best = sorted.first().map_or(0.0, |h| h.log_probability);
        let floor = best + self.options.prune_ratio.ln();
        let mut kept: Vec<(Hypothesis, f64)> = Vec::new();
        for h in sorted.into_iter().filter(|h| h.log_probability >= floor) {
            let weight = (h.log_probability - best).exp();
            let full = kept.len() >= self.options.max_hypotheses;
            let close = kept.iter_mut().find(|(k, _)| {
                let mut d = h.mean - k.mean;
                d.z = wrap_angle(d.z);
                (k.covariance + h.covariance)
                    .try_inverse()
                    .is_some_and(|s| (d.transpose() * s * d)[(0, 0)] < self.options.merge_distance)
            });
            match close {
                Some((k, w)) => {
                    // Moment matching of the two-component mixture.
                    let total = *w + weight;
                    let (a, b) = (*w / total, weight / total);
                    let mut d = h.mean - k.mean;
                    d.z = wrap_angle(d.z);
                    let mean = k.mean + d * b;
                    let da = k.mean - mean;
                    let mut db = h.mean - mean;
                    db.z = wrap_angle(db.z);
                    k.covariance = (k.covariance + da * da.transpose()) * a
                        + (h.covariance + db * db.transpose()) * b;
                    k.mean = Vector3::new(mean.x, mean.y, wrap_angle(mean.z));
                    *w = total;
                    k.log_probability = best + total.ln();
                }
                None if !full => kept.push((h, weight)),
                None => {}
            }
        }
        self.hypotheses = kept.into_iter().map(|(h, _)| h).collect();
    }

    fn best(&self) -> Option<&Hypothesis> {
        self.hypotheses
            .iter()
            .max_by(|a, b| a.log_probability.total_cmp(&b.log_probability))
    }
}

impl Localizer for MultiHypothesisLocalizer {
    fn predict(&mut self, motion: &Motion) {
        for h in &mut self.hypotheses {
            let (next, g, r) = motion.apply(&h.mean);
            h.mean = Vector3::new(next.x, next.y, wrap_angle(next.z));
            h.covariance = g * h.covariance * g.transpose() + r;
        }
    }

    fn correct(&mut self, observations: &[Observation]) {
        let usable: Vec<&Observation> = observations
            .iter()
            .filter(|o| o.z.range.is_finite() && o.z.bearing.is_finite())
            .collect();
        let mut rest = usable.as_slice();
        if self.awaiting_first_sighting {
            let Some((first, others)) = rest.split_first() else {
                return;
            };
            self.seed_from(first);
            self.awaiting_first_sighting = false;
            rest = others;
        }
        for o in rest {
            self.split(o);
        }
    }

    /// The most probable hypothesis (before the first sighting of a global localisation: the
    /// map's centre with an infinite-looking spread).
    fn estimate(&self) -> (SE2, Matrix3<f64>) {
        match self.best() {
            Some(h) => (SE2::new(h.mean.x, h.mean.y, h.mean.z), h.covariance),
            None => {
                let (lo, hi) = self.map.bounds(0.0);
                let c = (lo + hi) / 2.0;
                (SE2::new(c.x, c.y, 0.0), Matrix3::identity() * 1e6)
            }
        }
    }

    fn belief_size(&self) -> usize {
        self.hypotheses.len()
    }

    fn hypotheses(&self) -> Vec<(SE2, f64)> {
        self.hypotheses
            .iter()
            .zip(self.probabilities())
            .map(|(h, p)| (SE2::new(h.mean.x, h.mean.y, h.mean.z), p))
            .collect()
    }

    fn best_probability(&self) -> Option<f64> {
        self.probabilities().into_iter().reduce(f64::max)
    }
}
