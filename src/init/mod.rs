//! Initial guesses for pose graphs: odometry along a spanning tree, and chordal
//! initialisation (rotations by linear least squares on the chordal cost, projected back to
//! SO(d), then translations by linear least squares).

mod chordal;
mod odometry;

pub use chordal::{
    InitError, chordal_initialisation, chordal_initialisation_remembering,
    chordal_initialisation_with_points,
};
pub use odometry::{chain_initialisation, component_roots, odometry_initialisation};

use serde::{Deserialize, Serialize};

use crate::graph::{Key, Variable};

/// A relative-pose measurement `Z` from `from` to `to`, with SE-Sync's isotropic weights.
#[derive(Clone, Copy, Debug)]
pub struct RelativePose {
    /// The pose the measurement is taken from.
    pub from: Key,
    /// The pose it measures.
    pub to: Key,
    /// `Variable::Pose2` or `Variable::Pose3`.
    pub measurement: Variable,
    /// Rotational weight κ.
    pub kappa: f64,
    /// Translational weight τ.
    pub tau: f64,
}

impl RelativePose {
    /// Whether the edge joins consecutive ids: sequential odometry, not a loop closure (the
    /// rule `pipeline::build_problem` sorts the file's edges by).
    pub fn is_sequential(&self) -> bool {
        self.from.0.abs_diff(self.to.0) == 1
    }
}

/// A landmark seen from a pose as a relative position `p̃` (g2o `EDGE_SE2_XY` and
/// `EDGE_SE3_TRACKXYZ`, iSAM `LANDMARK` and `POINT3`), with an isotropic weight
/// (`d / tr(Ω⁻¹)`, as SE-Sync's τ), for the chordal initialisation (2D) and the certificate.
#[derive(Clone, Copy, Debug)]
pub struct PointSighting {
    /// The pose it is seen from.
    pub pose: Key,
    /// The landmark.
    pub point: Key,
    /// `p̃` in the pose's frame (a sensor offset already applied): `Variable::Point2` or
    /// `Variable::Point3`.
    pub position: crate::graph::Variable,
    /// The weight.
    pub weight: f64,
}

/// Which initial guess to start from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Initialisation {
    /// Decide per graph ([`crate::pipeline::auto_initialisation`]) and say why.
    #[default]
    Auto,
    /// The values in the file.
    None,
    /// Compose measurements along a breadth-first spanning tree from each component's root.
    Odometry,
    /// Compose the sequential odometry only (edges between consecutive ids): a start no loop
    /// closure can corrupt ([`chain_initialisation`]).
    Chain,
    /// Chordal rotation initialisation, then translations.
    Chordal,
    /// Grow the graph in pose-id order and re-optimise every `--init-every` poses
    /// ([`crate::pipeline::incremental_initialisation`]); for recorded runs with landmarks.
    Incremental,
}
