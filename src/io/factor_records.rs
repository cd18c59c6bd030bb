//! Factors as g2o records: the file side of [`crate::io::save_graph`]. The factor types know
//! nothing of files; this module maps each built-in type it can write to its edge record.

use std::any::Any;

use nalgebra::SMatrix;

use crate::dataset::{Measurement, upper_from_symmetric};
use crate::factors::{
    BearingFactor, BetweenSE2, BetweenSE3, PointInPoseSE2, PositionPriorSE2, PriorSE2,
};
use crate::geometry::SE2;
use crate::graph::Factor;

/// The g2o record of `factor` (an edge between its keys), or `None` when its type has none:
/// `EDGE_SE2`, `EDGE_SE3:QUAT`, `EDGE_PRIOR_SE2` (a prior on the pose itself; g2o's SE(3)
/// prior needs a sensor-offset parameter a graph built in code does not have),
/// `EDGE_SE2_XY`, `EDGE_PRIOR_SE2_XY` and `EDGE_BEARING_SE2_XY`.
pub(crate) fn record_of(factor: &dyn Factor) -> Option<Measurement> {
    let any: &dyn Any = factor;
    let information = factor.information();
    if let Some(f) = any.downcast_ref::<BetweenSE2>() {
        let z = f.measurement();
        return Some(Measurement::SE2 {
            pose: [z.t.x, z.t.y, z.theta],
            information: upper::<3, 6>(information),
        });
    }
    if let Some(f) = any.downcast_ref::<BetweenSE3>() {
        let (t, q) = (f.measurement().translation, f.measurement().rotation);
        return Some(Measurement::SE3 {
            pose: [t.x, t.y, t.z, q.i, q.j, q.k, q.w],
            information: upper::<6, 21>(information),
        });
    }
    if let Some(f) = any.downcast_ref::<PriorSE2>() {
        let z = f.measurement();
        return (*f.offset() == SE2::identity()).then(|| Measurement::PriorSE2 {
            pose: [z.t.x, z.t.y, z.theta],
            information: upper::<3, 6>(information),
        });
    }
    if let Some(f) = any.downcast_ref::<PointInPoseSE2>() {
        let z = f.measurement();
        return Some(Measurement::SE2XY {
            point: [z.x, z.y],
            information: upper::<2, 3>(information),
        });
    }
    if let Some(f) = any.downcast_ref::<PositionPriorSE2>() {
        let z = f.measurement();
        return Some(Measurement::PriorSE2XY {
            point: [z.x, z.y],
            information: upper::<2, 3>(information),
        });
    }
    if let Some(f) = any.downcast_ref::<BearingFactor>() {
        return Some(Measurement::BearingSE2XY {
            bearing: f.bearing(),
            information: information[0],
        });
    }
    None
}

/// The upper triangle (row by row, g2o's order) of a column-major `D × D` information.
fn upper<const D: usize, const U: usize>(information: &[f64]) -> [f64; U] {
    let mut out = [0.0; U];
    upper_from_symmetric(
        &SMatrix::<f64, D, D>::from_column_slice(information),
        &mut out,
    );
    out
}
