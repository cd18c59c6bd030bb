//! A pose estimate as each crate returns it, written as g2o vertex lines so that one
//! independent evaluator (`../shared/peers/objectives.py`) scores every library the same way.

use std::fmt::Write as _;

/// One pose: SE(2) `(x, y, θ)` or SE(3) translation and unit quaternion `(x, y, z, w)`.
pub enum Pose {
    Se2 { x: f64, y: f64, theta: f64 },
    Se3 { t: [f64; 3], q: [f64; 4] },
}

/// The vertices of `poses` (id, pose) in g2o's syntax, by increasing id.
pub fn g2o_vertices(mut poses: Vec<(usize, Pose)>) -> String {
    poses.sort_by_key(|(id, _)| *id);
    let mut out = String::new();
    for (id, pose) in poses {
        match pose {
            Pose::Se2 { x, y, theta } => {
                writeln!(out, "VERTEX_SE2 {id} {x:.17e} {y:.17e} {theta:.17e}")
            }
            Pose::Se3 { t, q } => writeln!(
                out,
                "VERTEX_SE3:QUAT {id} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e} {:.17e}",
                t[0], t[1], t[2], q[0], q[1], q[2], q[3]
            ),
        }
        .expect("writing to a String");
    }
    out
}
