//! The file model: the content of a pose-graph file as read (vertices, edges, fixed ids,
//! sensor offsets) and a load report. It sits below the factors and the readers, so that
//! `io` reads and writes it, `sim` produces it and factors describe themselves as its records.
//!
//! Numbers are kept exactly as they were read (quaternions unnormalised, information as its
//! upper triangle in g2o order), so that read → write → read is lossless.

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Matrix6};
use serde::{Deserialize, Serialize};

/// File syntax.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Format {
    /// g2o tags: `VERTEX_SE2`, `EDGE_SE2`, `VERTEX_SE3:QUAT`, `EDGE_SE3:QUAT`, `FIX`.
    G2o,
    /// TORO / HOG-Man tags: `VERTEX2`, `EDGE2`, `VERTEX3`, `EDGE3`.
    Toro,
    /// iSAM's text format: `ODOMETRY`/`EDGE2`, `LANDMARK`, `EDGE3` with square-root information
    /// and no vertex lines.
    Isam,
}

/// A vertex's value as written in the file.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum VertexValue {
    /// `x y θ`.
    SE2([f64; 3]),
    /// `x y z qx qy qz qw` (TORO's `x y z roll pitch yaw` is converted on reading).
    SE3([f64; 7]),
    /// A 2D point `x y` (g2o `VERTEX_XY`).
    XY([f64; 2]),
    /// A 3D point `x y z` (g2o `VERTEX_TRACKXYZ`).
    XYZ([f64; 3]),
}

impl Measurement {
    /// What the measurement is, for messages (the g2o tag family).
    pub fn kind_name(&self) -> &'static str {
        match self {
            Measurement::SE2 { .. } => "a relative SE2 pose",
            Measurement::SE3 { .. } => "a relative SE3 pose",
            Measurement::SE2XY { .. } => "a landmark position (EDGE_SE2_XY)",
            Measurement::PriorSE2 { .. } => "a pose prior (EDGE_PRIOR_SE2)",
            Measurement::PriorSE2XY { .. } => "a position prior (EDGE_PRIOR_SE2_XY)",
            Measurement::BearingSE2XY { .. } => "a landmark bearing (EDGE_BEARING_SE2_XY)",
            Measurement::SE3XYZ { .. } => "a landmark position (EDGE_SE3_TRACKXYZ)",
            Measurement::PointInPose3 { .. } => "a landmark position (iSAM POINT3)",
            Measurement::PriorSE3 { .. } => "a pose prior (EDGE_SE3_PRIOR)",
            Measurement::BearingRange { .. } => "a landmark bearing and range (BR)",
        }
    }
}

impl VertexValue {
    /// The tag family's name of the value (`SE2`, `SE3`, `XY`, `XYZ`), for messages.
    pub fn kind_name(&self) -> &'static str {
        match self {
            VertexValue::SE2(_) => "SE2",
            VertexValue::SE3(_) => "SE3",
            VertexValue::XY(_) => "XY",
            VertexValue::XYZ(_) => "XYZ",
        }
    }
}

/// A vertex line: an id and its initial value.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Vertex {
    /// The id.
    pub id: u64,
    /// The value.
    pub value: VertexValue,
    /// 1-based line in the file (0 if not read from a file).
    pub line: usize,
}

/// A relative-pose measurement with its information matrix (upper triangle, row-major, g2o order).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Measurement {
    /// `dx dy dθ`; information over `[x, y, θ]`.
    SE2 {
        /// `x y θ`.
        pose: [f64; 3],
        /// The information's upper triangle, row-major (6 entries).
        information: [f64; 6],
    },
    /// `x y z qx qy qz qw`; information over `[x, y, z, qx, qy, qz]`.
    SE3 {
        /// `x y z qx qy qz qw`.
        pose: [f64; 7],
        /// The information's upper triangle, row-major (21 entries).
        #[serde(with = "serde_big_array_21")]
        information: [f64; 21],
    },
    /// A point `x y` in the frame of the `from` pose (g2o `EDGE_SE2_XY`, iSAM `LANDMARK`);
    /// information over `[x, y]`. iSAM numbers landmarks apart from poses, so the reader gives
    /// iSAM landmark `l` the id [`Dataset::isam_point_base`] `+ l`.
    SE2XY {
        /// `x y`.
        point: [f64; 2],
        /// The information's upper triangle, row-major (3 entries).
        information: [f64; 3],
    },
    /// g2o `EDGE_PRIOR_SE2 id x y θ I(6)`: an absolute pose (unary: `from == to`).
    PriorSE2 {
        /// `x y θ`.
        pose: [f64; 3],
        /// The information's upper triangle, row-major (6 entries).
        information: [f64; 6],
    },
    /// g2o `EDGE_PRIOR_SE2_XY id x y I(3)`: an absolute position of a pose (unary).
    PriorSE2XY {
        /// `x y`.
        point: [f64; 2],
        /// The information's upper triangle, row-major (3 entries).
        information: [f64; 3],
    },
    /// g2o `EDGE_BEARING_SE2_XY i l bearing I`: the bearing of point `l` from pose `i`.
    BearingSE2XY {
        /// Bearing (rad).
        bearing: f64,
        /// Its information (1 / σ²).
        information: f64,
    },
    /// g2o `EDGE_SE3_TRACKXYZ i l offset x y z I(6)`: a 3D point in the frame of the sensor at
    /// offset `offset` (a `PARAMS_SE3OFFSET` id) on pose `i`; information over `[x, y, z]`.
    SE3XYZ {
        /// The `PARAMS_SE3OFFSET` id of the sensor.
        offset: u64,
        /// `x y z`.
        point: [f64; 3],
        /// The information's upper triangle, row-major (6 entries).
        information: [f64; 6],
    },
    /// iSAM's `POINT3 i p x y z` + square-root information: a 3D point in the frame of pose `i`
    /// (no sensor offset). iSAM numbers points apart from poses, so the reader gives point `p`
    /// the id [`Dataset::isam_point_base`] `+ p`; information over `[x, y, z]`.
    PointInPose3 {
        /// `x y z`.
        point: [f64; 3],
        /// The information's upper triangle, row-major (6 entries).
        information: [f64; 6],
    },
    /// g2o `EDGE_SE3_PRIOR id offset x y z qx qy qz qw I(21)`: an absolute pose of the sensor at
    /// offset `offset` on the pose (unary).
    PriorSE3 {
        /// The `PARAMS_SE3OFFSET` id of the sensor.
        offset: u64,
        /// `x y z qx qy qz qw`.
        #[serde(with = "serde_array_7")]
        pose: [f64; 7],
        /// The information's upper triangle, row-major (21 entries).
        #[serde(with = "serde_big_array_21")]
        information: [f64; 21],
    },
    /// GTSAM's `BR i l bearing range σ_bearing σ_range`: a range-bearing sighting of point `l`
    /// from pose `i`, with independent noise.
    BearingRange {
        /// Bearing (rad).
        bearing: f64,
        /// Range (m).
        range: f64,
        /// Standard deviation of the bearing (rad).
        sigma_bearing: f64,
        /// Standard deviation of the range (m).
        sigma_range: f64,
    },
}

mod serde_array_7 {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &[f64; 7], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 7], D::Error> {
        let v = Vec::<f64>::deserialize(d)?;
        v.try_into()
            .map_err(|_| serde::de::Error::custom("expected 7 pose entries"))
    }
}

mod serde_big_array_21 {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &[f64; 21], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 21], D::Error> {
        let v = Vec::<f64>::deserialize(d)?;
        v.try_into()
            .map_err(|_| serde::de::Error::custom("expected 21 information entries"))
    }
}

/// Expands a row-major upper triangle of an N×N symmetric matrix.
pub(crate) fn symmetric_from_upper<const N: usize>(upper: &[f64]) -> nalgebra::SMatrix<f64, N, N> {
    let mut m = nalgebra::SMatrix::<f64, N, N>::zeros();
    let mut k = 0;
    for r in 0..N {
        for c in r..N {
            m[(r, c)] = upper[k];
            m[(c, r)] = upper[k];
            k += 1;
        }
    }
    m
}

/// Row-major upper triangle of a symmetric matrix, the order g2o files list information in.
pub fn upper_from_symmetric<const N: usize>(m: &nalgebra::SMatrix<f64, N, N>, out: &mut [f64]) {
    let mut k = 0;
    for r in 0..N {
        for c in r..N {
            out[k] = m[(r, c)];
            k += 1;
        }
    }
}

impl Measurement {
    /// The information as a 3×3 matrix (SE2 edges and priors, 3D points), if it is one.
    pub fn information3(&self) -> Option<Matrix3<f64>> {
        match self {
            Measurement::SE2 { information, .. }
            | Measurement::PriorSE2 { information, .. }
            | Measurement::SE3XYZ { information, .. }
            | Measurement::PointInPose3 { information, .. } => {
                Some(symmetric_from_upper::<3>(information))
            }
            _ => None,
        }
    }

    /// The information as a 6×6 matrix (SE3 edges and priors), if it is one.
    pub fn information6(&self) -> Option<Matrix6<f64>> {
        match self {
            Measurement::SE3 { information, .. } | Measurement::PriorSE3 { information, .. } => {
                Some(symmetric_from_upper::<6>(information))
            }
            _ => None,
        }
    }

    /// The information of a 2D point measurement: over `[x, y]` for `SE2XY`, over
    /// `[range, bearing]` (the order of [`crate::models::RangeBearing`]) for `BearingRange`.
    pub fn information2(&self) -> Option<nalgebra::Matrix2<f64>> {
        match self {
            Measurement::SE2XY { information, .. }
            | Measurement::PriorSE2XY { information, .. } => {
                Some(symmetric_from_upper::<2>(information))
            }
            Measurement::BearingRange {
                sigma_bearing,
                sigma_range,
                ..
            } => Some(nalgebra::Matrix2::new(
                1.0 / (sigma_range * sigma_range),
                0.0,
                0.0,
                1.0 / (sigma_bearing * sigma_bearing),
            )),
            _ => None,
        }
    }

    /// A sighting of a landmark (a point), rather than a relative pose.
    pub fn is_landmark(&self) -> bool {
        matches!(
            self,
            Measurement::SE2XY { .. }
                | Measurement::BearingRange { .. }
                | Measurement::BearingSE2XY { .. }
                | Measurement::SE3XYZ { .. }
                | Measurement::PointInPose3 { .. }
        )
    }

    /// A unary edge: a prior on the `from` vertex (`to` repeats it).
    pub fn is_prior(&self) -> bool {
        matches!(
            self,
            Measurement::PriorSE2 { .. }
                | Measurement::PriorSE2XY { .. }
                | Measurement::PriorSE3 { .. }
        )
    }

    /// Whether the measurement is of a 3D pose or point.
    pub fn is_3d(&self) -> bool {
        matches!(
            self,
            Measurement::SE3 { .. }
                | Measurement::SE3XYZ { .. }
                | Measurement::PriorSE3 { .. }
                | Measurement::PointInPose3 { .. }
        )
    }

    /// The `PARAMS_SE3OFFSET` id the edge refers to.
    pub fn offset_parameter(&self) -> Option<u64> {
        match self {
            Measurement::SE3XYZ { offset, .. } | Measurement::PriorSE3 { offset, .. } => {
                Some(*offset)
            }
            _ => None,
        }
    }

    /// The vertex kinds the edge connects (`from`, `to`), as [`VertexValue::kind_name`] names them.
    pub fn endpoint_kinds(&self) -> (&'static str, &'static str) {
        match self {
            Measurement::SE2 { .. } => ("SE2", "SE2"),
            Measurement::SE3 { .. } => ("SE3", "SE3"),
            Measurement::SE2XY { .. }
            | Measurement::BearingRange { .. }
            | Measurement::BearingSE2XY { .. } => ("SE2", "XY"),
            Measurement::PriorSE2 { .. } | Measurement::PriorSE2XY { .. } => ("SE2", "SE2"),
            Measurement::SE3XYZ { .. } | Measurement::PointInPose3 { .. } => ("SE3", "XYZ"),
            Measurement::PriorSE3 { .. } => ("SE3", "SE3"),
        }
    }
}

/// An edge line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Edge {
    /// The first vertex (the only one of a prior).
    pub from: u64,
    /// The second vertex (the first again for a prior).
    pub to: u64,
    /// What it measures.
    pub measurement: Measurement,
    /// 1-based line in the file (0 if not read from a file).
    pub line: usize,
}

/// A g2o `PARAMS_SE3OFFSET id x y z qx qy qz qw`: a sensor's pose on the robot.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensorOffset {
    /// The id edges refer to.
    pub id: u64,
    /// The sensor's pose `x y z qx qy qz qw` on the robot.
    pub pose: [f64; 7],
    /// 1-based line in the file.
    pub line: usize,
}

/// Everything a pose-graph file said.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Dataset {
    /// The syntax the file was read in (and is written back in).
    pub format: Format,
    /// `PARAMS_SE3OFFSET` lines, in file order.
    #[serde(default)]
    pub offsets: Vec<SensorOffset>,
    /// Vertex lines, in file order.
    pub vertices: Vec<Vertex>,
    /// Edge lines, in file order.
    pub edges: Vec<Edge>,
    /// Ids named by `FIX` lines, in file order.
    pub fixed: Vec<u64>,
}

impl Dataset {
    /// The id of iSAM point 0: one past the largest pose id of the relative-pose edges.
    pub fn isam_point_base(&self) -> u64 {
        isam_point_base(&self.edges)
    }

    /// Whether the file is 3D (from its first edge, or first vertex).
    pub fn is_3d(&self) -> bool {
        self.edges
            .first()
            .map(|e| e.measurement.is_3d())
            .unwrap_or_else(|| {
                matches!(
                    self.vertices.first(),
                    Some(Vertex {
                        value: VertexValue::SE3(_),
                        ..
                    })
                )
            })
    }
}

pub(crate) fn isam_point_base(edges: &[Edge]) -> u64 {
    edges
        .iter()
        .filter(|e| {
            matches!(
                e.measurement,
                Measurement::SE2 { .. } | Measurement::SE3 { .. }
            )
        })
        .map(|e| e.from.max(e.to) + 1)
        .max()
        .unwrap_or(0)
}

/// What to do with an information matrix that is not positive definite.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum InformationPolicy {
    /// Refuse to load the file (the default: such a matrix means the file is not what it claims).
    #[default]
    Reject,
    /// Replace it by the nearest positive-definite matrix (eigenvalues clamped to ≥ 1e-9·λmax).
    Repair,
    /// Drop the edge.
    Drop,
}

/// How to read a file.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct LoadOptions {
    /// What to do with information matrices that are not positive definite.
    pub information_policy: InformationPolicy,
    /// The format, when the content cannot tell (EDGE2 lines alone are TORO or iSAM).
    pub format: Option<Format>,
}

/// What happened while loading a file.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LoadReport {
    /// The file read.
    pub path: String,
    /// The syntax it was read in.
    pub format: Format,
    /// Lines per known tag.
    pub tag_counts: BTreeMap<String, usize>,
    /// Lines per unknown tag (skipped, with a warning).
    pub unknown_tags: BTreeMap<String, usize>,
    /// Information matrices that were not positive definite.
    pub non_positive_definite: usize,
    /// The policy applied to information matrices that were not positive definite.
    pub information_policy: InformationPolicy,
    /// Edges left out, with the reason.
    pub dropped_edges: Vec<String>,
    /// True when the file had no vertex lines (initial values come from odometry).
    pub vertices_from_odometry: bool,
    /// Warnings for the user (unknown tags, repaired matrices, …).
    pub warnings: Vec<String>,
}
