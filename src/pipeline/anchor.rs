//! Moving a relative-only initial guess into the frame of the graph's absolute measurements.
//!
//! The chordal initialisation uses the relative poses alone and holds its gauge at the first
//! pose, so with position priors (GPS-like fixes) in another frame it starts the solve a rigid
//! motion away from the optimum, which Gauss-Newton cannot always undo (the rotation of the whole
//! map is the most non-linear direction there is). The rigid motion `T = (R, t)` that best
//! maps the guessed positions `aᵢ` onto the priors' `bᵢ` minimises `Σ wᵢ ‖R aᵢ + t − bᵢ‖²`
//! (Kabsch/Umeyama without scale): with centroids `ā, b̄` and `H = Σ wᵢ (aᵢ − ā)(bᵢ − b̄)ᵀ`,
//! `R = V diag(1, …, det(V Uᵀ)) Uᵀ` from `H = U Σ Vᵀ`, `t = b̄ − R ā` (in 2D, `θ = atan2(Σ wᵢ
//! aᵢ × bᵢ, Σ wᵢ aᵢ · bᵢ)` on the centred points).

use nalgebra::{Matrix3, Rotation2, SVector, UnitQuaternion, Vector2, Vector3};

use crate::factors::{PositionPriorSE2, PriorSE2, PriorSE3};
use crate::geometry::{SE2, SE3};
use crate::graph::{Factor, FactorGraph, Values, Variable};

/// One absolute position: the guess's, the measurement's, and its weight (the trace of its
/// information).
struct Correspondence<V> {
    guess: V,
    measured: V,
    weight: f64,
}

/// Moves `values` rigidly (every pose and point) onto the graph's absolute position
/// measurements (`PositionPriorSE2`, and the positions of `PriorSE2`/`PriorSE3` on the pose
/// itself) in the weighted least-squares sense; returns whether it moved them. Nothing moves
/// with fewer than two distinct positions in 2D, or three not on one line in 3D, since they do
/// not determine the rotation.
pub fn align_to_absolute_positions(graph: &FactorGraph, values: &mut Values) -> bool {
    if let Some(motion) = planar_alignment(graph, values) {
        for (key, value) in values.clone().iter() {
            match value {
                Variable::Pose2(x) => values.insert(key, Variable::Pose2(motion.compose(x))),
                Variable::Point2(p) => values.insert(key, Variable::Point2(motion.act(p))),
                _ => continue,
            };
        }
        return true;
    }
    if let Some(motion) = spatial_alignment(graph, values) {
        for (key, value) in values.clone().iter() {
            match value {
                Variable::Pose3(x) => values.insert(key, Variable::Pose3(motion.compose(x))),
                Variable::Point3(p) => values.insert(key, Variable::Point3(motion.act(p))),
                _ => continue,
            };
        }
        return true;
    }
    false
}

/// The trace of a factor's information, its weight in the alignment.
fn weight(factor: &dyn Factor) -> f64 {
    let d = factor.residual_dim();
    (0..d).map(|i| factor.information()[i * d + i]).sum()
}

fn planar_alignment(graph: &FactorGraph, values: &Values) -> Option<SE2> {
    let guess = |f: &dyn Factor| {
        values
            .get(f.keys()[0])
            .and_then(Variable::as_pose2)
            .map(|x| x.t)
    };
    let mut pairs: Vec<Correspondence<Vector2<f64>>> = Vec::new();
    for (_, f) in graph.of_type::<PositionPriorSE2>() {
        if let Some(guess) = guess(f) {
            let (measured, weight) = (*f.measurement(), weight(f));
            pairs.push(Correspondence {
                guess,
                measured,
                weight,
            });
        }
    }
    for (_, f) in graph.of_type::<PriorSE2>() {
        if let Some(guess) = guess(f).filter(|_| *f.offset() == SE2::identity()) {
            let (measured, weight) = (f.measurement().t, weight(f));
            pairs.push(Correspondence {
                guess,
                measured,
                weight,
            });
        }
    }
    let (a, b) = centroids(&pairs)?;
    let (mut dot, mut cross, mut spread) = (0.0, 0.0, 0.0);
    for c in &pairs {
        let (p, q) = (c.guess - a, c.measured - b);
        dot += c.weight * p.dot(&q);
        cross += c.weight * (p.x * q.y - p.y * q.x);
        spread += c.weight * p.norm_squared();
    }
    // Coincident guesses do not determine the rotation.
    if spread <= 0.0 {
        return None;
    }
    let rotation = Rotation2::new(cross.atan2(dot));
    let t = b - rotation * a;
    Some(SE2::new(t.x, t.y, rotation.angle()))
}

fn spatial_alignment(graph: &FactorGraph, values: &Values) -> Option<SE3> {
    let mut pairs: Vec<Correspondence<Vector3<f64>>> = Vec::new();
    for (_, f) in graph.of_type::<PriorSE3>() {
        let guess = values.get(f.keys()[0]).and_then(Variable::as_pose3);
        if let Some(x) = guess.filter(|_| *f.offset() == SE3::identity()) {
            let (measured, weight) = (f.measurement().translation, weight(f));
            pairs.push(Correspondence {
                guess: x.translation,
                measured,
                weight,
            });
        }
    }
    let (a, b) = centroids(&pairs)?;
    let h: Matrix3<f64> = pairs
        .iter()
        .map(|c| (c.guess - a) * (c.measured - b).transpose() * c.weight)
        .sum();
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    // Three points on one line leave the rotation about it free: two singular values vanish.
    let mut s = svd.singular_values;
    s.as_mut_slice().sort_by(|x, y| y.total_cmp(x));
    if s[1] <= 1e-12 * s[0] || s[0] == 0.0 {
        return None;
    }
    let v = v_t.transpose();
    let mut correction = Matrix3::identity();
    correction[(2, 2)] = (v * u.transpose()).determinant().signum();
    let r = v * correction * u.transpose();
    let rotation = UnitQuaternion::from_matrix(&r);
    Some(SE3::new(rotation, b - rotation * a))
}

/// The weighted centroids of the guesses and the measurements; `None` below two
/// correspondences or without weight.
fn centroids<const D: usize>(
    pairs: &[Correspondence<SVector<f64, D>>],
) -> Option<(SVector<f64, D>, SVector<f64, D>)> {
    let total: f64 = pairs.iter().map(|c| c.weight).sum();
    if pairs.len() < 2 || total.is_nan() || total <= 0.0 {
        return None;
    }
    let sum = |f: &dyn Fn(&Correspondence<SVector<f64, D>>) -> SVector<f64, D>| {
        pairs
            .iter()
            .fold(SVector::zeros(), |acc, c| acc + f(c) * c.weight)
            / total
    };
    Some((sum(&|c| c.guess), sum(&|c| c.measured)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::factors::ResidualConvention;
    use crate::graph::Key;
    use nalgebra::Matrix6;

    /// Poses moved by a known rigid motion come back onto their priors; two priors (on a
    /// line) do not determine the rotation and move nothing.
    #[test]
    fn a_rigidly_moved_guess_is_moved_back_onto_its_position_priors() {
        let truth = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(4.0, 0.5, 0.0),
            Vector3::new(3.0, 5.0, 1.0),
            Vector3::new(-1.0, 2.0, -2.0),
        ];
        let motion = SE3::new(
            UnitQuaternion::from_euler_angles(0.4, -1.1, 2.6),
            Vector3::new(10.0, -3.0, 7.0),
        );
        let mut graph = FactorGraph::new();
        let mut values = Values::new();
        for (i, p) in truth.iter().enumerate() {
            let key = Key(i as u64);
            let pose = SE3::new(
                UnitQuaternion::from_euler_angles(0.1 * i as f64, 0.0, 0.0),
                *p,
            );
            values.insert(key, Variable::Pose3(motion.compose(&pose)));
            let information = Matrix6::identity() * (1.0 + i as f64);
            let prior = PriorSE3::new(key, pose, information, ResidualConvention::G2o);
            if i < 2 {
                graph.add(prior.clone()).unwrap();
            }
            if i == 1 {
                let mut two = values.clone();
                assert!(!align_to_absolute_positions(&graph, &mut two));
            }
            if i >= 2 {
                graph.add(prior).unwrap();
            }
        }
        assert!(align_to_absolute_positions(&graph, &mut values));
        for (i, p) in truth.iter().enumerate() {
            let x = values.get(Key(i as u64)).unwrap().as_pose3().unwrap();
            assert!((x.translation - p).norm() < 1e-9, "{i}: {}", x.translation);
        }
    }
}
