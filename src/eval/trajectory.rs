//! Timestamped trajectories against ground truth, with evo's conventions: poses associated
//! by nearest timestamp, the estimate aligned to the truth (SE(2), SE(3) or Sim(3) by Umeyama's
//! method), ATE as the RMSE of the aligned positions and RPE over consecutive associated
//! pairs; and the error of a landmark map under the same alignment.

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::align_se2;
use crate::geometry::SE3;

/// A pose at a time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StampedPose {
    /// Seconds.
    pub t: f64,
    /// The pose (planar poses through [`planar_pose`]).
    pub pose: SE3,
}

/// Which transformation aligns the estimate to the truth before the errors are taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Alignment {
    /// No alignment.
    None,
    /// A rotation about z and a translation in the plane (planar robots; SE(3) could mirror
    /// a planar trajectory by a half turn about an axis in the plane).
    Se2,
    /// A rigid motion (evo's `--align`).
    Se3,
    /// A rigid motion and a scale (evo's `--align --correct_scale`; monocular estimates).
    Sim3,
}

/// `q ≈ s R p + t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    /// `R`.
    pub rotation: Matrix3<f64>,
    /// `t`.
    pub translation: Vector3<f64>,
    /// `s` (1 for a rigid alignment).
    pub scale: f64,
}

impl Similarity {
    /// The identity.
    pub fn identity() -> Self {
        Similarity {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
            scale: 1.0,
        }
    }

    /// `s R p + t`.
    pub fn act(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p * self.scale + self.translation
    }

    /// The pose moved by the alignment: rotation `R Rₚ`, position `s R tₚ + t`.
    pub fn apply(&self, pose: &SE3) -> SE3 {
        let r =
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(self.rotation));
        SE3::new(r * pose.rotation, self.act(&pose.translation))
    }
}

/// Umeyama's least-squares similarity (1991) taking `from` onto `to`: with centred
/// point sets and `Σ = (1/n) Σᵢ (qᵢ − μq)(pᵢ − μp)ᵀ = U D Vᵀ`, `R = U S Vᵀ` where
/// `S = diag(1, 1, det U det V)`, `s = tr(D S) / σₚ²` (or 1 without scale), `t = μq − s R μp`.
pub fn umeyama(from: &[Vector3<f64>], to: &[Vector3<f64>], with_scale: bool) -> Similarity {
    let n = from.len().min(to.len());
    if n == 0 {
        return Similarity::identity();
    }
    let mean = |v: &[Vector3<f64>]| v[..n].iter().sum::<Vector3<f64>>() / n as f64;
    let (mp, mq) = (mean(from), mean(to));
    let mut sigma = Matrix3::zeros();
    let mut var_p = 0.0;
    for (p, q) in from.iter().zip(to).take(n) {
        sigma += (q - mq) * (p - mp).transpose();
        var_p += (p - mp).norm_squared();
    }
    sigma /= n as f64;
    var_p /= n as f64;
    let svd = sigma.svd(true, true);
    let (u, v_t) = (svd.u.expect("U"), svd.v_t.expect("Vᵀ"));
    let mut s = Matrix3::identity();
    if u.determinant() * v_t.determinant() < 0.0 {
        s[(2, 2)] = -1.0;
    }
    let rotation = u * s * v_t;
    let scale = if with_scale && var_p > 0.0 {
        (svd.singular_values.component_mul(&s.diagonal())).sum() / var_p
    } else {
        1.0
    };
    Similarity {
        rotation,
        translation: mq - rotation * mp * scale,
        scale,
    }
}

/// The planar alignment ([`align_se2`]) as a similarity in space.
fn planar(from: &[Vector3<f64>], to: &[Vector3<f64>]) -> Similarity {
    let xy = |v: &[Vector3<f64>]| v.iter().map(|p| p.xy()).collect::<Vec<Vector2<f64>>>();
    let t = align_se2(&xy(from), &xy(to));
    Similarity {
        // blockdiag(R(θ), 1): the planar rotation about z.
        rotation: t.coordinates_jacobian(),
        translation: Vector3::new(t.t.x, t.t.y, 0.0),
        scale: 1.0,
    }
}

/// evo's association: for every pose of the shorter trajectory, the pose of the longer one
/// nearest in time (the first on a tie) if it is within `max_diff` seconds. Returns index
/// pairs `(estimate, truth)`, in the order of the shorter trajectory.
pub fn associate(
    estimate: &[StampedPose],
    truth: &[StampedPose],
    max_diff: f64,
) -> Vec<(usize, usize)> {
    let est_shorter = estimate.len() <= truth.len();
    let (short, long) = if est_shorter {
        (estimate, truth)
    } else {
        (truth, estimate)
    };
    let mut pairs = Vec::new();
    for (i, s) in short.iter().enumerate() {
        // `long` is sorted by time: the nearest is at the insertion point or just before it.
        let at = long.partition_point(|p| p.t < s.t);
        let mut best: Option<(usize, f64)> = None;
        for j in [at.wrapping_sub(1), at] {
            if let Some(p) = long.get(j) {
                let d = (p.t - s.t).abs();
                if best.is_none_or(|(_, bd)| d < bd) {
                    best = Some((j, d));
                }
            }
        }
        if let Some((j, _)) = best.filter(|&(_, d)| d <= max_diff) {
            pairs.push(if est_shorter { (i, j) } else { (j, i) });
        }
    }
    pairs
}

/// The errors of an estimated trajectory.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct TrajectoryErrors {
    /// Associated pose pairs.
    pub pairs: usize,
    /// RMSE of the aligned positions (m): evo's APE, translation part.
    pub ate_rmse: f64,
    /// RMSE of the translation of `(Qᵢ⁻¹ Qᵢ₊₁)⁻¹ (Pᵢ⁻¹ Pᵢ₊₁)` over consecutive associated pairs
    /// (m): evo's RPE with delta 1 frame, translation part.
    pub rpe_rmse: f64,
    /// RMSE of the rotation angle of the same relative errors (rad).
    pub rpe_rotation_rmse: f64,
    /// The scale of a Sim(3) alignment (1 otherwise).
    pub scale: f64,
}

/// Associates `estimate` with `truth` ([`associate`]), aligns by `alignment` over the
/// associated positions, and returns the errors with the alignment. `None` when fewer than two
/// poses could be associated.
pub fn trajectory_errors(
    estimate: &[StampedPose],
    truth: &[StampedPose],
    alignment: Alignment,
    max_diff: f64,
) -> Option<(TrajectoryErrors, Similarity)> {
    let pairs = associate(estimate, truth, max_diff);
    if pairs.len() < 2 {
        return None;
    }
    let p: Vec<Vector3<f64>> = pairs
        .iter()
        .map(|&(i, _)| estimate[i].pose.translation)
        .collect();
    let q: Vec<Vector3<f64>> = pairs
        .iter()
        .map(|&(_, j)| truth[j].pose.translation)
        .collect();
    let align = match alignment {
        Alignment::None => Similarity::identity(),
        Alignment::Se2 => planar(&p, &q),
        Alignment::Se3 => umeyama(&p, &q, false),
        Alignment::Sim3 => umeyama(&p, &q, true),
    };
    let rms = |sum: f64, n: usize| (sum / n as f64).sqrt();
    let ate = rms(
        p.iter()
            .zip(&q)
            .map(|(p, q)| (align.act(p) - q).norm_squared())
            .sum(),
        p.len(),
    );
    let aligned: Vec<SE3> = pairs
        .iter()
        .map(|&(i, _)| align.apply(&estimate[i].pose))
        .collect();
    let (mut rt, mut rr) = (0.0, 0.0);
    for k in 1..pairs.len() {
        let dq = truth[pairs[k - 1].1].pose.between(&truth[pairs[k].1].pose);
        let dp = aligned[k - 1].between(&aligned[k]);
        let e = dq.between(&dp);
        rt += e.translation.norm_squared();
        rr += e.rotation.angle().powi(2);
    }
    Some((
        TrajectoryErrors {
            pairs: pairs.len(),
            ate_rmse: ate,
            rpe_rmse: rms(rt, pairs.len() - 1),
            rpe_rotation_rmse: rms(rr, pairs.len() - 1),
            scale: align.scale,
        },
        align,
    ))
}

/// The alignment a trajectory suggests: SE(2) when every pose is planar (z = 0, rotation
/// about z), SE(3) otherwise.
pub fn default_alignment(trajectories: &[&[StampedPose]]) -> Alignment {
    let planar = trajectories.iter().flat_map(|t| t.iter()).all(|p| {
        let axis_z = (p.pose.rotation * Vector3::z() - Vector3::z()).norm() < 1e-9;
        p.pose.translation.z.abs() < 1e-12 && axis_z
    });
    if planar {
        Alignment::Se2
    } else {
        Alignment::Se3
    }
}

/// Why a map cannot be compared with the ground truth.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum MapError {
    /// Estimated landmarks whose ids the truth does not have.
    #[error(
        "the ground-truth map has no landmark with id {} (it has {})",
        join(missing),
        join(known)
    )]
    UnknownIds {
        /// The estimated ids missing from the truth.
        missing: Vec<u64>,
        /// The truth's ids.
        known: Vec<u64>,
    },
    /// The estimate has no landmarks.
    #[error("the estimated map has no landmarks")]
    Empty,
}

fn join(ids: &[u64]) -> String {
    ids.iter()
        .map(u64::to_string)
        .collect::<Vec<_>>()
        .join(", ")
}

/// Landmark map error: RMSE of `align(estimate) − truth` over the estimated landmarks, matched
/// by id. Every estimated id must be in `truth`; otherwise the error lists the ones that are
/// not.
pub fn map_rmse(
    estimate: &BTreeMap<u64, Vector3<f64>>,
    truth: &BTreeMap<u64, Vector3<f64>>,
    align: &Similarity,
) -> Result<f64, MapError> {
    let missing: Vec<u64> = estimate
        .keys()
        .filter(|id| !truth.contains_key(id))
        .copied()
        .collect();
    if !missing.is_empty() {
        return Err(MapError::UnknownIds {
            missing,
            known: truth.keys().copied().collect(),
        });
    }
    if estimate.is_empty() {
        return Err(MapError::Empty);
    }
    let sum: f64 = estimate
        .iter()
        .map(|(id, m)| (align.act(m) - truth[id]).norm_squared())
        .sum();
    Ok((sum / estimate.len() as f64).sqrt())
}

/// A planar pose as a pose in space (z = 0, rotation about z).
pub fn planar_pose(x: f64, y: f64, theta: f64) -> SE3 {
    SE3::new(
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta),
        Vector3::new(x, y, 0.0),
    )
}
