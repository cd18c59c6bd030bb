//! Maximum-likelihood data association shared by EKF-SLAM and SEIF (Probabilistic Robotics
//! Tables 10.2 and 12.6): a sighting goes to the mapped landmark nearest in Mahalanobis
//! distance `νᵀ S⁻¹ ν` if that is inside the gate; one far from every landmark starts a
//! *provisional* landmark, which joins the map only after further consistent sightings (the
//! lecture notes' remedy against spurious measurements). The filters differ only in how they
//! obtain `ẑ` and `S`: EKF-SLAM from its covariance, SEIF from its local information.

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

use super::ekf_slam::AssociationOptions;
use crate::geometry::wrap_angle;
use crate::models::{RangeBearing, inverse_range_bearing, range_bearing};

/// `z − ẑ` with the bearing wrapped.
pub(super) fn innovation(z: &RangeBearing, predicted: &RangeBearing) -> Vector2<f64> {
    Vector2::new(
        z.range - predicted.range,
        wrap_angle(z.bearing - predicted.bearing),
    )
}

/// `νᵀ S⁻¹ ν`, `None` if `S` is singular.
pub(super) fn mahalanobis(
    z: &RangeBearing,
    predicted: &RangeBearing,
    s: &Matrix2<f64>,
) -> Option<f64> {
    let nu = innovation(z, predicted);
    s.try_inverse()
        .map(|s_inv| (nu.transpose() * s_inv * nu)[(0, 0)])
}

/// Of `candidates` — `(landmark, payload, ẑ, S)` — the one nearest to `z` in Mahalanobis
/// distance, with that distance.
pub(super) fn nearest<P>(
    z: &RangeBearing,
    candidates: impl Iterator<Item = (usize, P, RangeBearing, Matrix2<f64>)>,
) -> Option<(usize, f64, P)> {
    let mut best: Option<(usize, f64, P)> = None;
    for (k, payload, predicted, s) in candidates {
        let Some(d2) = mahalanobis(z, &predicted, &s) else {
            continue;
        };
        if best.as_ref().is_none_or(|(_, b, _)| d2 < *b) {
            best = Some((k, d2, payload));
        }
    }
    best
}

#[derive(Clone, Copy, Debug)]
struct Provisional {
    position: Vector2<f64>,
    covariance: Matrix2<f64>,
    sightings: usize,
    last_seen: usize,
    id: usize,
}

/// What a sighting did to the provisional list.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum ProvisionalOutcome {
    /// Matched provisional landmark `id`, which needs more sightings.
    Matched(usize),
    /// Matched provisional landmark `id` often enough: the filter maps it now.
    Confirmed(usize),
    /// Started provisional landmark `id`.
    Started(usize),
}

/// Landmarks seen but not yet mapped, and the running landmark number.
#[derive(Clone, Debug, Default)]
pub(super) struct ProvisionalList {
    items: Vec<Provisional>,
    next_id: usize,
}

impl ProvisionalList {
    /// A list whose new landmarks are numbered from `next_id`.
    pub(super) fn numbered_from(next_id: usize) -> Self {
        Self {
            items: Vec::new(),
            next_id,
        }
    }

    /// The next landmark number, for landmarks mapped outside the list.
    pub(super) fn take_id(&mut self) -> usize {
        self.next_id += 1;
        self.next_id - 1
    }

    /// Matches `z`, seen at `step` from a robot at `x` with covariance `rr`, against the list
    /// (gated in Mahalanobis distance); refines the match as a 2D Kalman update with the robot
    /// taken as known, or starts a new entry from the inverse measurement model.
    pub(super) fn observe(
        &mut self,
        z: &RangeBearing,
        x: &Vector3<f64>,
        rr: &Matrix3<f64>,
        q: &Matrix2<f64>,
        step: usize,
        options: &AssociationOptions,
    ) -> ProvisionalOutcome {
        let innovation_covariance = |p: &Provisional| {
            range_bearing(x, &p.position).map(|(zp, hx, hm)| {
                let s = hx * rr * hx.transpose() + hm * p.covariance * hm.transpose() + q;
                (zp, hm, s)
            })
        };
        let best = self
            .items
            .iter()
            .enumerate()
            .filter_map(|(i, p)| {
                let (zp, _, s) = innovation_covariance(p)?;
                let d2 = mahalanobis(z, &zp, &s)?;
                (d2 < options.gate).then_some((i, d2))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1));
        let Some((i, _)) = best else {
            let (m, jx, jz) = inverse_range_bearing(x, z);
            let id = self.take_id();
            self.items.push(Provisional {
                position: m,
                covariance: jx * rr * jx.transpose() + jz * q * jz.transpose(),
                sightings: 1,
                last_seen: step,
                id,
            });
            return ProvisionalOutcome::Started(id);
        };
        let p = self.items[i];
        let mut refined = p;
        if let Some((zp, hm, s)) = innovation_covariance(&p)
            && let Some(s_inv) = s.try_inverse()
        {
            let k = p.covariance * hm.transpose() * s_inv;
            refined.position += k * innovation(z, &zp);
            refined.covariance = (Matrix2::identity() - k * hm) * p.covariance;
        }
        refined.sightings += 1;
        refined.last_seen = step;
        if refined.sightings >= options.confirmations {
            self.items.remove(i);
            ProvisionalOutcome::Confirmed(p.id)
        } else {
            self.items[i] = refined;
            ProvisionalOutcome::Matched(p.id)
        }
    }

    /// Forgets entries not seen for `provisional_timeout` steps.
    pub(super) fn forget(&mut self, step: usize, options: &AssociationOptions) {
        self.items
            .retain(|p| step - p.last_seen <= options.provisional_timeout);
    }
}
