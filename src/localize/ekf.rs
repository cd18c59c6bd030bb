//! EKF localisation (Probabilistic Robotics Table 7.2, and Table 7.3 for unknown
//! correspondences): `μ̄ = g(u, μ)`, `Σ̄ = G Σ Gᵀ + R`; for each sighting `ẑ = h(μ̄, mⱼ)`,
//! `S = H Σ̄ Hᵀ + Q`, `K = Σ̄ Hᵀ S⁻¹`, `μ ← μ̄ + K (z − ẑ)`, `Σ ← (I − K H) Σ̄`. With unknown
//! correspondences the landmark is the one of the largest likelihood `N(z; ẑⱼ, Sⱼ)` whose
//! Mahalanobis distance is inside the gate; a sighting no landmark explains is ignored.

use nalgebra::{Matrix3, Vector2, Vector3};

use super::{LandmarkMap, Localizer};
use crate::filter::{Motion, Observation};
use crate::geometry::{SE2, wrap_angle};
use crate::models::{RangeBearing, RangeBearingNoise, range_bearing};
use crate::models::{innovation, log_gaussian2};

/// The EKF localiser.
#[derive(Clone, Debug)]
pub struct EkfLocalizer {
    mean: Vector3<f64>,
    covariance: Matrix3<f64>,
    map: LandmarkMap,
    noise: RangeBearingNoise,
    /// Mahalanobis gate (χ², 2 dof) for unknown correspondences.
    gate: f64,
    nis: Vec<f64>,
}

/// One sighting's linearisation at a pose belief: `ẑ`, `H`, `S`.
pub(super) struct Linearised {
    pub z: RangeBearing,
    pub h: nalgebra::Matrix2x3<f64>,
    pub s: nalgebra::Matrix2<f64>,
}

/// `ẑ`, `H = ∂h/∂x` and `S = H Σ Hᵀ + Q` of landmark `m` from `N(mean, covariance)`; `None`
/// when the landmark is too close to linearise.
pub(super) fn linearise(
    mean: &Vector3<f64>,
    covariance: &Matrix3<f64>,
    m: &Vector2<f64>,
    noise: &RangeBearingNoise,
) -> Option<Linearised> {
    let (z, h, _) = range_bearing(mean, m)?;
    noise.linearisable(&z).then(|| Linearised {
        z,
        h,
        s: h * covariance * h.transpose() + noise.covariance(),
    })
}

/// The landmark `o` corresponds to (its place in the map's order), with its linearisation and
/// Mahalanobis distance: the given id, or the most likely landmark inside `gate`.
pub(super) fn correspond(
    mean: &Vector3<f64>,
    covariance: &Matrix3<f64>,
    o: &Observation,
    map: &LandmarkMap,
    noise: &RangeBearingNoise,
    gate: f64,
) -> Option<(usize, Linearised, f64)> {
    let evaluate = |(id, m): (usize, &Vector2<f64>)| {
        let l = linearise(mean, covariance, m, noise)?;
        let (ll, d2) = log_gaussian2(&innovation(&o.z, &l.z), &l.s)?;
        Some((id, l, ll, d2))
    };
    let best = match o.landmark {
        Some(id) => map
            .slot(id)
            .and_then(|k| evaluate((k, &map.positions()[k]))),
        None => map
            .positions()
            .iter()
            .enumerate()
            .filter_map(evaluate)
            .filter(|(_, _, _, d2)| *d2 < gate)
            .max_by(|a, b| a.2.total_cmp(&b.2)),
    };
    best.map(|(id, l, _, d2)| (id, l, d2))
}

/// The Kalman correction of `N(mean, covariance)` with sighting `z` of a linearised landmark.
pub(super) fn kalman_update(
    mean: &mut Vector3<f64>,
    covariance: &mut Matrix3<f64>,
    z: &RangeBearing,
    l: &Linearised,
) -> bool {
    let Some(s_inv) = l.s.try_inverse() else {
        return false;
    };
    let k = *covariance * l.h.transpose() * s_inv;
    *mean += k * innovation(z, &l.z);
    mean.z = wrap_angle(mean.z);
    *covariance = (Matrix3::identity() - k * l.h) * *covariance;
    *covariance = (*covariance + covariance.transpose()) * 0.5;
    true
}

impl EkfLocalizer {
    /// Starts from `N(initial, covariance)` on `map`; `gate` is the χ² (2 dof) gate of the
    /// unknown-correspondence association (9.21 = 99 %).
    pub fn new(
        initial: &SE2,
        covariance: Matrix3<f64>,
        map: LandmarkMap,
        noise: RangeBearingNoise,
        gate: f64,
    ) -> Self {
        Self {
            mean: initial.to_vector(),
            covariance,
            map,
            noise,
            gate,
            nis: Vec::new(),
        }
    }

    /// `νᵀ S⁻¹ ν` of every correction.
    pub fn nis(&self) -> &[f64] {
        &self.nis
    }
}

impl Localizer for EkfLocalizer {
    fn predict(&mut self, motion: &Motion) {
        let (next, g, r) = motion.apply(&self.mean);
        self.mean = Vector3::new(next.x, next.y, wrap_angle(next.z));
        self.covariance = g * self.covariance * g.transpose() + r;
    }

    fn correct(&mut self, observations: &[Observation]) {
        for o in observations {
            if let Some((_, l, d2)) = correspond(
                &self.mean,
                &self.covariance,
                o,
                &self.map,
                &self.noise,
                self.gate,
            ) && kalman_update(&mut self.mean, &mut self.covariance, &o.z, &l)
            {
                self.nis.push(d2);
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
