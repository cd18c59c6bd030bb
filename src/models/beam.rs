//! The beam model of a range finder (Probabilistic Robotics §6.3, Tables 6.1 and 6.2): a
//! measured range `z` against the range `z*` ray casting predicts is a mixture of four causes,
//!
//! `p(z | z*) = z_hit p_hit + z_short p_short + z_max p_max + z_rand p_rand`, with
//! - `p_hit = η N(z; z*, σ²_hit)` on `[0, z_max]` (η renormalises the truncated Gaussian),
//! - `p_short = λ e^{−λz} / (1 − e^{−λz*})` on `[0, z*]` (an unexpected object in front),
//! - `p_max = 1` at `z = z_max` (a missed return: a probability, not a density),
//! - `p_rand = 1 / z_max` on `[0, z_max)`.
//!
//! [`BeamModel::learn`] is the chapter's `learn_intrinsic_parameters`: expectation
//! maximisation of the four weights, `σ_hit` and `λ_short` from pairs `(z, z*)` (with the
//! exact M-step for the truncated exponential's λ).
//!
//! ```
//! use rand::SeedableRng;
//! use tether::models::BeamModel;
//!
//! let truth = BeamModel { weights: [0.7, 0.1, 0.05, 0.15], sigma_hit: 0.1, lambda_short: 0.5, max_range: 10.0 };
//! let mut rng = rand::rngs::StdRng::seed_from_u64(1);
//! let beams: Vec<(f64, f64)> = (0..20000)
//!     .map(|k| { let expected = 1.0 + (k % 80) as f64 * 0.1; (truth.sample(expected, &mut rng), expected) })
//!     .collect();
//! let learned = BeamModel::learn(&beams, &BeamModel { sigma_hit: 0.5, lambda_short: 1.0, ..BeamModel::uniform(10.0) }, 100).unwrap();
//! assert!((learned.sigma_hit - 0.1).abs() < 0.01);
//! ```

use rand::Rng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Exp, Normal};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A laser range finder's geometry (ROS `sensor_msgs/LaserScan`'s convention).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Laser {
    /// Readings per scan.
    pub beams: usize,
    /// The first beam's direction in the robot frame (rad).
    pub angle_min: f64,
    /// The angle between consecutive beams (rad).
    pub angle_increment: f64,
    /// Readings at or beyond it are "no return" (m).
    pub max_range: f64,
}

impl Laser {
    /// `beams` beams spread evenly over `field_of_view`, centred on the heading.
    pub fn spread(beams: usize, field_of_view: f64, max_range: f64) -> Self {
        let increment = if beams > 1 {
            field_of_view / (beams - 1) as f64
        } else {
            0.0
        };
        Self {
            beams,
            angle_min: if beams > 1 { -field_of_view / 2.0 } else { 0.0 },
            angle_increment: increment,
            max_range,
        }
    }

    /// The direction of beam `k` in the robot frame, `angle_min + k · angle_increment`.
    pub fn bearing(&self, k: usize) -> f64 {
        self.angle_min + k as f64 * self.angle_increment
    }

    /// A scan's readings as `(bearing, range)` pairs.
    pub fn beams_of(&self, ranges: &[f64]) -> Vec<(f64, f64)> {
        ranges
            .iter()
            .enumerate()
            .map(|(k, &r)| (self.bearing(k), r))
            .collect()
    }
}

/// The beam model's intrinsic parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BeamModel {
    /// `z_hit, z_short, z_max, z_rand`: non-negative, summing to one.
    pub weights: [f64; 4],
    /// The measurement noise of a correct return (m).
    pub sigma_hit: f64,
    /// The rate of unexpected objects (1/m).
    pub lambda_short: f64,
    /// The sensor's largest range (m).
    pub max_range: f64,
}

/// Parameters the beam model cannot have, or data it cannot learn from.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum BeamModelError {
    /// The mixture weights must be a distribution.
    #[error("the beam model's weights must be non-negative and sum to 1, found {0:?}")]
    Weights([f64; 4]),
    /// σ_hit, λ_short and the range must be positive.
    #[error(
        "the beam model needs sigma_hit, lambda_short and max_range positive, found {0}, {1}, {2}"
    )]
    Scale(f64, f64, f64),
    /// A beam outside `[0, z_max]`, or not finite.
    #[error("beam {index}: range {z} (expected {expected}) outside [0, {max_range}]")]
    Beam {
        /// Its place in the data.
        index: usize,
        /// The measured range.
        z: f64,
        /// The ray-cast range.
        expected: f64,
        /// The sensor's largest range.
        max_range: f64,
    },
    /// No beams to learn from.
    #[error("no beams to learn the beam model from")]
    NoBeams,
}

/// `Φ(x)`, the standard normal distribution function.
fn normal_cdf(x: f64) -> f64 {
    0.5 * (1.0 + erf(x / std::f64::consts::SQRT_2))
}

/// The error function (Abramowitz & Stegun 7.1.26, |error| < 1.5e-7).
fn erf(x: f64) -> f64 {
    let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
    let y = 1.0
        - t * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))))
            * (-x * x).exp();
    if x >= 0.0 { y } else { -y }
}

/// The rate λ maximising `Σ eᵢ ln p_short(zᵢ | z*ᵢ)` for the exponential truncated at each
/// beam's `z*`: the root of `Σ eᵢ (1/λ − zᵢ − z*ᵢ / (e^{λz*ᵢ} − 1))`, which decreases in λ, by
/// bisection on `ln λ`. (Table 6.2's closed form `Σ e / Σ e z` ignores the truncation, and
/// doubled λ on the module's test data.) `None` without short readings.
fn truncated_exponential_rate(short: &[(f64, f64, f64)]) -> Option<f64> {
    if short.is_empty() {
        return None;
    }
    let slope = |lambda: f64| -> f64 {
        short
            .iter()
            .map(|&(e, z, zs)| e * (1.0 / lambda - z - zs / (lambda * zs).exp_m1()))
            .sum()
    };
    let (mut lo, mut hi) = (1e-6f64.ln(), 1e4f64.ln());
    if slope(lo.exp()) <= 0.0 {
        return Some(lo.exp());
    }
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if slope(mid.exp()) > 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some((0.5 * (lo + hi)).exp())
}

impl BeamModel {
    /// Equal weights, σ = 0.2 m, λ = 1/m: a neutral start for [`BeamModel::learn`].
    pub fn uniform(max_range: f64) -> Self {
        Self {
            weights: [0.25; 4],
            sigma_hit: 0.2,
            lambda_short: 1.0,
            max_range,
        }
    }

    /// Checks the parameters (see [`BeamModelError`]).
    pub fn validate(&self) -> Result<(), BeamModelError> {
        let sum: f64 = self.weights.iter().sum();
        if self.weights.iter().any(|w| w.is_nan() || *w < 0.0) || (sum - 1.0).abs() > 1e-9 {
            return Err(BeamModelError::Weights(self.weights));
        }
        let positive = |v: f64| v > 0.0 && v.is_finite();
        if !(positive(self.sigma_hit) && positive(self.lambda_short) && positive(self.max_range)) {
            return Err(BeamModelError::Scale(
                self.sigma_hit,
                self.lambda_short,
                self.max_range,
            ));
        }
        Ok(())
    }

    /// The four causes' likelihoods `[p_hit, p_short, p_max, p_rand]` of `z` given `z*`.
    pub fn components(&self, z: f64, expected: f64) -> [f64; 4] {
        let (sigma, lambda, z_max) = (self.sigma_hit, self.lambda_short, self.max_range);
        let inside = (0.0..=z_max).contains(&z);
        let hit = if inside {
            let eta = normal_cdf((z_max - expected) / sigma) - normal_cdf(-expected / sigma);
            let d = (z - expected) / sigma;
            (-0.5 * d * d).exp() / (sigma * (std::f64::consts::TAU).sqrt()) / eta.max(1e-300)
        } else {
            0.0
        };
        let short = if (0.0..=expected).contains(&z) && expected > 0.0 {
            lambda * (-lambda * z).exp() / (1.0 - (-lambda * expected).exp())
        } else {
            0.0
        };
        let max = if z >= z_max { 1.0 } else { 0.0 };
        let random = if (0.0..z_max).contains(&z) {
            1.0 / z_max
        } else {
            0.0
        };
        [hit, short, max, random]
    }

    /// `p(z | z*)` (module docs).
    pub fn likelihood(&self, z: f64, expected: f64) -> f64 {
        self.components(z, expected)
            .iter()
            .zip(&self.weights)
            .map(|(p, w)| p * w)
            .sum()
    }

    /// A range drawn from the model: a cause by its weight, then the cause's distribution.
    pub fn sample(&self, expected: f64, rng: &mut StdRng) -> f64 {
        let u = rng.random::<f64>();
        let [hit, short, max, _] = self.weights;
        let z_max = self.max_range;
        if u < hit {
            let n = Normal::new(expected, self.sigma_hit).expect("a positive sigma");
            // The truncated Gaussian by rejection (η is close to one away from the ends).
            loop {
                let z = n.sample(rng);
                if (0.0..=z_max).contains(&z) {
                    return z;
                }
            }
        } else if u < hit + short {
            if expected <= 0.0 {
                return 0.0;
            }
            let e = Exp::new(self.lambda_short).expect("a positive rate");
            loop {
                let z: f64 = e.sample(rng);
                if z <= expected {
                    return z;
                }
            }
        } else if u < hit + short + max {
            z_max
        } else {
            rng.random_range(0.0..z_max)
        }
    }

    /// Learns the parameters from beams `(z, z*)` by expectation maximisation (Table 6.2),
    /// starting from `initial`, for `iterations` rounds (or until the weights move less than
    /// 1e-9).
    pub fn learn(
        beams: &[(f64, f64)],
        initial: &BeamModel,
        iterations: usize,
    ) -> Result<BeamModel, BeamModelError> {
        initial.validate()?;
        if beams.is_empty() {
            return Err(BeamModelError::NoBeams);
        }
        let z_max = initial.max_range;
        for (index, &(z, expected)) in beams.iter().enumerate() {
            if !(z.is_finite() && expected.is_finite() && (0.0..=z_max).contains(&z)) {
                return Err(BeamModelError::Beam {
                    index,
                    z,
                    expected,
                    max_range: z_max,
                });
            }
        }
        let mut model = *initial;
        for _ in 0..iterations {
            // E-step: each beam's responsibilities e = η z_c p_c.
            let mut sums = [0.0; 4];
            let mut hit_sq = 0.0;
            let mut short = Vec::with_capacity(beams.len());
            for &(z, expected) in beams {
                let p = model.components(z, expected);
                let weighted: Vec<f64> = p.iter().zip(&model.weights).map(|(p, w)| p * w).collect();
                let total: f64 = weighted.iter().sum();
                if total <= 0.0 {
                    continue;
                }
                for (s, w) in sums.iter_mut().zip(&weighted) {
                    *s += w / total;
                }
                hit_sq += weighted[0] / total * (z - expected).powi(2);
                if weighted[1] > 0.0 {
                    short.push((weighted[1] / total, z, expected));
                }
            }
            // M-step.
            let n: f64 = sums.iter().sum();
            let weights = sums.map(|s| s / n);
            let sigma_hit = if sums[0] > 0.0 {
                (hit_sq / sums[0]).sqrt().max(1e-6)
            } else {
                model.sigma_hit
            };
            let lambda_short = truncated_exponential_rate(&short).unwrap_or(model.lambda_short);
            let moved = weights
                .iter()
                .zip(&model.weights)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            model = BeamModel {
                weights,
                sigma_hit,
                lambda_short,
                max_range: z_max,
            };
            if moved < 1e-9 {
                break;
            }
        }
        Ok(model)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn truth() -> BeamModel {
        BeamModel {
            weights: [0.7, 0.1, 0.05, 0.15],
            sigma_hit: 0.08,
            lambda_short: 0.6,
            max_range: 8.0,
        }
    }

    #[test]
    fn the_density_integrates_to_one_with_the_max_range_mass() {
        let m = truth();
        for expected in [0.5, 3.0, 7.9] {
            let n = 200_000;
            let h = m.max_range / n as f64;
            let continuous: f64 = (0..n)
                .map(|k| m.likelihood((k as f64 + 0.5) * h, expected) * h)
                .sum();
            let total = continuous + m.weights[2];
            assert!((total - 1.0).abs() < 1e-3, "z* = {expected}: {total}");
        }
    }

    #[test]
    fn learning_from_sampled_beams_recovers_the_parameters() {
        let m = truth();
        let mut rng = StdRng::seed_from_u64(3);
        let beams: Vec<(f64, f64)> = (0..40_000)
            .map(|k| {
                let expected = 0.5 + (k % 70) as f64 * 0.1;
                (m.sample(expected, &mut rng), expected)
            })
            .collect();
        let learned = BeamModel::learn(&beams, &BeamModel::uniform(m.max_range), 200).unwrap();
        eprintln!("learned {learned:?} against {m:?}");
        for (a, b) in learned.weights.iter().zip(&m.weights) {
            assert!((a - b).abs() / b < 0.1, "{learned:?}");
        }
        assert!(
            (learned.sigma_hit - m.sigma_hit).abs() / m.sigma_hit < 0.1,
            "{learned:?}"
        );
        assert!(
            (learned.lambda_short - m.lambda_short).abs() / m.lambda_short < 0.1,
            "{learned:?}"
        );
    }

    #[test]
    fn bad_parameters_and_beams_are_refused() {
        let bad = BeamModel {
            weights: [0.5, 0.5, 0.5, 0.0],
            ..truth()
        };
        assert!(matches!(bad.validate(), Err(BeamModelError::Weights(_))));
        let bad = BeamModel {
            sigma_hit: 0.0,
            ..truth()
        };
        assert!(matches!(bad.validate(), Err(BeamModelError::Scale(..))));
        let e = BeamModel::learn(&[(1.0, 1.0), (9.0, 2.0)], &truth(), 10).unwrap_err();
        assert_eq!(e.to_string(), "beam 1: range 9 (expected 2) outside [0, 8]");
        assert_eq!(
            BeamModel::learn(&[], &truth(), 10),
            Err(BeamModelError::NoBeams)
        );
    }
}
