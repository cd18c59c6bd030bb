//! Maximum-likelihood data association shared by EKF-SLAM and SEIF (Probabilistic Robotics
//! Tables 10.2 and 12.6): a sighting goes to the mapped landmark nearest in Mahalanobis
//! distance `νᵀ S⁻¹ ν` if that is inside the gate; one far from every landmark starts a
//! *provisional* landmark, which joins the map only after further consistent sightings (the
//! lecture notes' remedy against spurious measurements). The filters differ only in how they
//! obtain `ẑ` and `S`: EKF-SLAM from its covariance, SEIF from its local information.
//! The vocabulary every filter shares lives here too: the settings, the correspondence mode,
//! the observations, the per-sighting decisions and their scoring against the truth.

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::models::{RangeBearing, innovation, inverse_range_bearing, range_bearing};

/// Data association settings for unknown correspondences.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AssociationOptions {
    /// Mahalanobis gate for accepting an association (chi-square, 2 dof; 9.21 = 99 %).
    pub gate: f64,
    /// A sighting farther than this from every landmark starts a provisional landmark.
    pub new_landmark: f64,
    /// Consistent sightings before a provisional landmark joins the map.
    pub confirmations: usize,
    /// A provisional landmark not seen again for this many steps is forgotten.
    pub provisional_timeout: usize,
    /// Existence counter cap; the counter drops by one each step a mapped landmark should have
    /// been seen but was not, and the landmark is removed below zero.
    pub max_existence: i32,
    /// The sensor's range and full field of view, to tell when a landmark should be seen.
    pub max_range: f64,
    /// The sensor's full field of view, in radians.
    pub field_of_view: f64,
}

impl Default for AssociationOptions {
    fn default() -> Self {
        Self {
            gate: 9.21,
            new_landmark: 25.0,
            confirmations: 3,
            provisional_timeout: 20,
            max_existence: 6,
            max_range: 6.0,
            field_of_view: std::f64::consts::PI,
        }
    }
}

/// How sightings are matched to landmarks.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Correspondence {
    /// The sighting's true landmark is given (the simulator's or the log's label).
    Known,
    /// Maximum likelihood with a Mahalanobis gate and provisional landmarks, under these settings.
    MaximumLikelihood(AssociationOptions),
}

/// One sighting given to the filter; `landmark` is the correspondence when it is known.
#[derive(Clone, Copy, Debug)]
pub struct Observation {
    /// The range-bearing reading.
    pub z: RangeBearing,
    /// The true landmark, when the correspondence is known.
    pub landmark: Option<usize>,
}

/// What the filter did with one sighting; landmarks are named by their id (a provisional
/// landmark keeps its id when it joins the map).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Association {
    /// Used to correct the state with this mapped landmark.
    Mapped(usize),
    /// Matched this provisional landmark.
    Provisional(usize),
    /// Started this landmark (provisional with unknown correspondences, mapped with known ones).
    New(usize),
    /// Ambiguous or unusable: ignored.
    Ignored,
}

/// Association quality against the ground truth. Each landmark is labelled with the true
/// landmark behind most of the sightings it was given; an association is correct when the
/// sighting's truth is that label.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub struct AssociationStats {
    /// Sightings of a true landmark.
    pub real_sightings: usize,
    /// Sightings of clutter (no landmark).
    pub clutter_sightings: usize,
    /// Sightings associated with a landmark of the map.
    pub associations: usize,
    /// Of those, associated with the landmark that carries their truth's label.
    pub correct_associations: usize,
    /// Clutter sightings associated with a landmark.
    pub clutter_associated: usize,
    /// Landmarks that joined the map.
    pub landmarks_created: usize,
    /// Landmarks removed by the existence counter.
    pub landmarks_removed: usize,
}

impl AssociationStats {
    /// Correct associations over all associations.
    pub fn precision(&self) -> f64 {
        if self.associations == 0 {
            1.0
        } else {
            self.correct_associations as f64 / self.associations as f64
        }
    }

    /// Correct associations over real sightings.
    pub fn recall(&self) -> f64 {
        if self.real_sightings == 0 {
            1.0
        } else {
            self.correct_associations as f64 / self.real_sightings as f64
        }
    }
}

/// Majority truth label of every landmark id that the decisions name.
pub fn landmark_labels(
    decisions: &[(Option<usize>, Association)],
) -> std::collections::HashMap<usize, Option<usize>> {
    let mut votes: std::collections::HashMap<
        usize,
        std::collections::HashMap<Option<usize>, usize>,
    > = Default::default();
    for (truth, d) in decisions {
        if let Association::Mapped(id) | Association::Provisional(id) | Association::New(id) = d {
            *votes.entry(*id).or_default().entry(*truth).or_default() += 1;
        }
    }
    votes
        .into_iter()
        .map(|(id, v)| {
            (
                id,
                v.into_iter()
                    .max_by_key(|(label, n)| (*n, label.is_some()))
                    .and_then(|(l, _)| l),
            )
        })
        .collect()
}

/// Scores `(truth, decision)` pairs.
pub fn score_associations(
    decisions: &[(Option<usize>, Association)],
    created: usize,
    removed: usize,
) -> AssociationStats {
    let labels = landmark_labels(decisions);
    let mut stats = AssociationStats {
        landmarks_created: created,
        landmarks_removed: removed,
        ..Default::default()
    };
    for (truth, d) in decisions {
        if truth.is_some() {
            stats.real_sightings += 1
        } else {
            stats.clutter_sightings += 1
        }
        if let Association::Mapped(id) | Association::Provisional(id) = d {
            stats.associations += 1;
            if truth.is_none() {
                stats.clutter_associated += 1;
            } else if labels.get(id).copied().flatten() == *truth {
                stats.correct_associations += 1;
            }
        }
    }
    stats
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
