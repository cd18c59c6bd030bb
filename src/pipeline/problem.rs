//! From a [`Dataset`] to a [`Problem`]: factors under a residual convention, initial values,
//! and the relative measurements that the initialisers use.

use rustc_hash::FxHashMap as HashMap;

use nalgebra::Vector3;
use thiserror::Error;

use crate::dataset::{Dataset, Edge, Measurement, VertexValue, symmetric_from_upper};
use crate::factors::{
    BearingFactor, BetweenSE2, BetweenSE3, ChordalSE2, ChordalSE3, PointInPoseSE2, PointInPoseSE3,
    PositionPriorSE2, PriorSE2, PriorSE3, RangeBearingFactor, ResidualConvention,
    sesync_weights_se2, sesync_weights_se3,
};
use crate::geometry::{SE2, SE3, so3};
use crate::graph::{Factor, FactorGraph, FactorId, Key, Values, Variable, squared_error_at};
use crate::init::{PointSighting, RelativePose, odometry_initialisation};
use crate::linear::OrderingMemory;
use crate::models::{RangeBearing, inverse_range_bearing};

/// A pose-graph optimisation problem.
pub struct Problem {
    /// The factors, one per edge of the file (and any a user adds).
    pub graph: FactorGraph,
    /// The residual convention the edges' factors were built under.
    pub convention: ResidualConvention,
    /// Initial values (from the file, or from odometry when the file has no vertices).
    pub values: Values,
    /// Variables named by `FIX`.
    pub fixed: Vec<Key>,
    /// The edges as relative poses with SE-Sync weights, for the initialisers.
    pub relative_poses: Vec<RelativePose>,
    /// The `EDGE_SE2_XY` sightings with isotropic weights, for the chordal initialisation
    /// of landmark graphs.
    pub point_sightings: Vec<PointSighting>,
    /// The factor of every edge of the file, in file order.
    pub edge_factors: Vec<FactorId>,
    /// The loop closures: relative-pose edges (SE2, SE3) between poses whose ids are not
    /// consecutive, i.e. every between-edge that is not sequential odometry.
    pub loop_closures: Vec<FactorId>,
    /// The orderings chosen for this problem's block graph: the chordal initialisation's
    /// linear systems and the solves after it analyse the same graph and order it once.
    pub orderings: OrderingMemory,
}

impl Problem {
    /// Optimises the problem in place from its current values, holding its `FIX`ed variables
    /// (`solve::optimize(&self.graph, &mut self.values, &self.fixed, options)`, ordered
    /// through [`Problem::orderings`]).
    ///
    /// ```
    /// use tether::factors::ResidualConvention;
    /// use tether::io;
    ///
    /// let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/manhattan1000.g2o");
    /// let (dataset, _) = io::load(&path, &io::LoadOptions::default()).unwrap();
    /// let mut problem = tether::pipeline::build_problem(&dataset, ResidualConvention::G2o).unwrap();
    /// let summary = problem.optimize(&tether::solve::Options::default()).unwrap();
    /// assert!(summary.final_chi2 < summary.initial_chi2);
    /// ```
    pub fn optimize(
        &mut self,
        options: &crate::solve::Options,
    ) -> Result<crate::solve::Summary, crate::solve::SolveError> {
        crate::solve::Solver::remembering(
            &self.graph,
            &self.values,
            &self.fixed,
            options,
            Some(&self.orderings),
        )?
        .solve(&self.graph, &mut self.values, options, &mut |_| {
            std::ops::ControlFlow::Continue(())
        })
    }
}

/// Why a dataset cannot become a [`Problem`], or its objectives be evaluated.
#[derive(Debug, Error)]
pub enum ProblemError {
    /// An edge's information gives no SE-Sync weights (the line in the file).
    #[error(
        "line {line}: the translational or rotational block of the information matrix is singular, so SE-Sync's weights are undefined"
    )]
    SingularWeights {
        /// The edge's line in the file.
        line: usize,
    },
    /// A factor could not be evaluated.
    #[error("cannot evaluate the objective: {0}")]
    Evaluation(crate::graph::FactorError),
    /// The graph refused an edge's factor (its information matrix, after the file's
    /// information policy and the convention's weighting).
    #[error("line {line}: {source}")]
    Refused {
        /// The edge's line in the file.
        line: usize,
        /// Why the graph refused it.
        source: crate::graph::GraphError,
    },
}

/// An SE(2) pose from a file's `x y θ`.
pub(crate) fn se2_of(p: &[f64; 3]) -> SE2 {
    SE2::new(p[0], p[1], p[2])
}

/// An SE(3) pose from a file's `x y z qx qy qz qw`.
pub(crate) fn se3_of(p: &[f64; 7]) -> SE3 {
    // The reader rejected zero-norm quaternions.
    let q = so3::quaternion_from_xyzw(p[3], p[4], p[5], p[6])
        .expect("reader guarantees a non-zero quaternion");
    SE3::new(q, Vector3::new(p[0], p[1], p[2]))
}

/// The vertices' values as the file gives them (SE(2) angles wrapped, quaternions normalised).
pub fn initial_values_from_vertices(dataset: &Dataset) -> Values {
    let mut values = Values::new();
    for v in &dataset.vertices {
        let var = match &v.value {
            VertexValue::SE2(p) => Variable::Pose2(se2_of(p)),
            VertexValue::SE3(p) => Variable::Pose3(se3_of(p)),
            VertexValue::XY(p) => Variable::Point2(nalgebra::Vector2::new(p[0], p[1])),
            VertexValue::XYZ(p) => Variable::Point3(Vector3::new(p[0], p[1], p[2])),
        };
        values.insert(Key(v.id), var);
    }
    values
}

/// Under the chordal convention, a position's information `Ω` replaced by SE-Sync's isotropic
/// `τ I`, `τ = d / tr Ω⁻¹` (as for poses): it keeps a landmark's term `τ ‖ℓ − t − R p̃‖²`
/// quadratic in the poses, which the certificate needs. Other conventions keep `Ω`.
fn chordal_isotropic<const D: usize>(
    information: nalgebra::SMatrix<f64, D, D>,
    convention: ResidualConvention,
) -> nalgebra::SMatrix<f64, D, D> {
    if convention != ResidualConvention::Chordal {
        return information;
    }
    let tau = information
        .try_inverse()
        .map_or(0.0, |covariance| D as f64 / covariance.trace());
    nalgebra::SMatrix::<f64, D, D>::identity() * tau
}

/// The relative-position sighting of a landmark edge (2D or 3D, the sensor offset applied)
/// with SE-Sync's isotropic weight `d / tr Ω⁻¹`; `None` for other edges.
fn point_sighting(e: &Edge, offset_of: &dyn Fn(u64) -> SE3) -> Option<PointSighting> {
    let (position, covariance_trace) = match e.measurement {
        Measurement::SE2XY { point, .. } => (
            Variable::Point2(nalgebra::Vector2::new(point[0], point[1])),
            e.measurement.information2()?.try_inverse()?.trace() / 2.0,
        ),
        Measurement::SE3XYZ { offset, point, .. } => {
            let offset = offset_of(offset);
            let z = Vector3::new(point[0], point[1], point[2]);
            (
                Variable::Point3(offset.rotation_matrix() * z + offset.translation),
                e.measurement.information3()?.try_inverse()?.trace() / 3.0,
            )
        }
        Measurement::PointInPose3 { point, .. } => (
            Variable::Point3(Vector3::new(point[0], point[1], point[2])),
            e.measurement.information3()?.try_inverse()?.trace() / 3.0,
        ),
        _ => return None,
    };
    Some(PointSighting {
        pose: Key(e.from),
        point: Key(e.to),
        position,
        weight: 1.0 / covariance_trace,
    })
}

/// Builds the factor graph of `dataset` under `convention`.
pub fn build_problem(
    dataset: &Dataset,
    convention: ResidualConvention,
) -> Result<Problem, ProblemError> {
    let factors = edge_factors(dataset, convention)?;
    let fixed: Vec<Key> = dataset.fixed.iter().map(|&id| Key(id)).collect();
    let mut values = if dataset.vertices.is_empty() {
        odometry_initialisation(&factors.relative_poses, &Values::new(), &fixed)
    } else {
        initial_values_from_vertices(dataset)
    };
    place_landmarks(
        dataset,
        &|id| factors.offsets.get(id),
        &mut values,
        Placement::WithoutValue,
    );
    Ok(Problem {
        graph: factors.graph,
        convention,
        values,
        fixed,
        relative_poses: factors.relative_poses,
        point_sightings: factors.point_sightings,
        edge_factors: factors.edge_factors,
        loop_closures: factors.loop_closures,
        orderings: OrderingMemory::new(),
    })
}

/// The part of a [`Problem`] that the edges alone determine (an objective needs no more).
struct EdgeFactors {
    graph: FactorGraph,
    /// The sensor offsets the edges' factors were built with.
    offsets: SensorOffsets,
    relative_poses: Vec<RelativePose>,
    point_sightings: Vec<PointSighting>,
    edge_factors: Vec<FactorId>,
    loop_closures: Vec<FactorId>,
}

/// The factors of `dataset`'s edges under `convention`, with the relative poses, point
/// sightings and loop closures among them; no initial values.
fn edge_factors(
    dataset: &Dataset,
    convention: ResidualConvention,
) -> Result<EdgeFactors, ProblemError> {
    let offsets = SensorOffsets::of(dataset);
    let offset_of = |id| offsets.get(id);
    let mut graph = FactorGraph::new();
    let mut relative_poses = Vec::with_capacity(dataset.edges.len());
    let mut point_sightings = Vec::new();
    let mut edge_factors = Vec::with_capacity(dataset.edges.len());
    let mut loop_closures = Vec::new();
    for e in &dataset.edges {
        let (id, relative) = add_edge_factor(&mut graph, e, convention, &offset_of)?;
        relative_poses.extend(relative);
        point_sightings.extend(point_sighting(e, &offset_of));
        edge_factors.push(id);
        let relative_pose = matches!(
            e.measurement,
            Measurement::SE2 { .. } | Measurement::SE3 { .. }
        );
        if relative_pose && e.from.abs_diff(e.to) != 1 {
            loop_closures.push(id);
        }
    }
    Ok(EdgeFactors {
        graph,
        offsets,
        relative_poses,
        point_sightings,
        edge_factors,
        loop_closures,
    })
}

/// Adds the factor of file edge `e` to `graph`; returns its id and, for a relative-pose edge,
/// the edge as a [`RelativePose`] with SE-Sync weights (for the initialisers).
pub fn add_edge_factor(
    graph: &mut FactorGraph,
    e: &Edge,
    convention: ResidualConvention,
    offset_of: &dyn Fn(u64) -> SE3,
) -> Result<(FactorId, Option<RelativePose>), ProblemError> {
    edge_factor_into(graph, e, convention, offset_of)
}

/// Where the factor of a file edge goes: into a graph (validated and kept), or straight into a
/// running cost (the objectives, which need no graph).
trait FactorSink {
    type Taken;
    /// Takes the factor of the edge at `line`.
    fn take<F: Factor>(&mut self, factor: F, line: usize) -> Result<Self::Taken, ProblemError>;
}

impl FactorSink for FactorGraph {
    type Taken = FactorId;
    fn take<F: Factor>(&mut self, factor: F, line: usize) -> Result<FactorId, ProblemError> {
        self.add(factor)
            .map_err(|source| ProblemError::Refused { line, source })
    }
}

/// `Σ rᵀ Ω r` of the factors taken, at `values`.
struct Cost<'a> {
    values: &'a Values,
    total: f64,
    vars: Vec<Variable>,
    r: Vec<f64>,
}

impl FactorSink for Cost<'_> {
    type Taken = ();
    fn take<F: Factor>(&mut self, factor: F, _line: usize) -> Result<(), ProblemError> {
        self.total += squared_error_at(&factor, self.values, &mut self.vars, &mut self.r)
            .map_err(ProblemError::Evaluation)?;
        Ok(())
    }
}

/// The factor of file edge `e` under `convention`, into `sink`; with, for a relative-pose
/// edge, the edge as a [`RelativePose`].
fn edge_factor_into<S: FactorSink>(
    sink: &mut S,
    e: &Edge,
    convention: ResidualConvention,
    offset_of: &dyn Fn(u64) -> SE3,
) -> Result<(S::Taken, Option<RelativePose>), ProblemError> {
    let (i, j, line) = (Key(e.from), Key(e.to), e.line);
    let singular = ProblemError::SingularWeights { line };
    match &e.measurement {
        Measurement::SE2 { pose, information } => {
            let (z, info) = (se2_of(pose), symmetric_from_upper::<3>(information));
            let (kappa, tau) = sesync_weights_se2(&info).ok_or(singular)?;
            let taken = match convention {
                ResidualConvention::Chordal => {
                    sink.take(ChordalSE2::new(i, j, z, kappa, tau), line)
                }
                _ => sink.take(BetweenSE2::new(i, j, z, info, convention), line),
            }?;
            let measurement = Variable::Pose2(z);
            Ok((
                taken,
                Some(RelativePose {
                    from: i,
                    to: j,
                    measurement,
                    kappa,
                    tau,
                }),
            ))
        }
        Measurement::SE3 { pose, information } => {
            let (z, info) = (se3_of(pose), symmetric_from_upper::<6>(information));
            let (kappa, tau) = sesync_weights_se3(&info).ok_or(singular)?;
            let taken = match convention {
                ResidualConvention::Chordal => {
                    sink.take(ChordalSE3::new(i, j, z, kappa, tau), line)
                }
                _ => sink.take(BetweenSE3::new(i, j, z, info, convention), line),
            }?;
            let measurement = Variable::Pose3(z);
            Ok((
                taken,
                Some(RelativePose {
                    from: i,
                    to: j,
                    measurement,
                    kappa,
                    tau,
                }),
            ))
        }
        _ => Ok((other_factor_into(sink, e, convention, offset_of)?, None)),
    }
}

/// [`edge_factor_into`] for the edges that are not relative poses: priors and sightings.
fn other_factor_into<S: FactorSink>(
    sink: &mut S,
    e: &Edge,
    convention: ResidualConvention,
    offset_of: &dyn Fn(u64) -> SE3,
) -> Result<S::Taken, ProblemError> {
    let (i, j, line) = (Key(e.from), Key(e.to), e.line);
    let point3 = |p: &[f64; 3]| Vector3::new(p[0], p[1], p[2]);
    let point2 = |p: &[f64; 2]| nalgebra::Vector2::new(p[0], p[1]);
    match &e.measurement {
        Measurement::SE2 { .. } | Measurement::SE3 { .. } => {
            unreachable!("relative poses are taken by edge_factor_into")
        }
        Measurement::SE2XY { point, information } => {
            let info = chordal_isotropic(symmetric_from_upper::<2>(information), convention);
            sink.take(PointInPoseSE2::new(i, j, point2(point), info), line)
        }
        Measurement::PriorSE2 { pose, information } => {
            let info = symmetric_from_upper::<3>(information);
            sink.take(PriorSE2::new(i, se2_of(pose), info, convention), line)
        }
        Measurement::SE3XYZ {
            offset,
            point,
            information,
        } => {
            let info = chordal_isotropic(symmetric_from_upper::<3>(information), convention);
            let factor = PointInPoseSE3::new(i, j, point3(point), offset_of(*offset), info);
            sink.take(factor, line)
        }
        Measurement::PointInPose3 { point, information } => {
            let info = chordal_isotropic(symmetric_from_upper::<3>(information), convention);
            let factor = PointInPoseSE3::new(i, j, point3(point), SE3::identity(), info);
            sink.take(factor, line)
        }
        Measurement::PriorSE3 {
            offset,
            pose,
            information,
        } => {
            let info = symmetric_from_upper::<6>(information);
            let z = se3_of(pose);
            sink.take(
                PriorSE3::with_offset(i, z, offset_of(*offset), info, convention),
                line,
            )
        }
        Measurement::PriorSE2XY { point, information } => {
            let info = symmetric_from_upper::<2>(information);
            sink.take(PositionPriorSE2::new(i, point2(point), info), line)
        }
        Measurement::BearingSE2XY {
            bearing,
            information,
        } => sink.take(BearingFactor::new(i, j, *bearing, *information), line),
        Measurement::BearingRange {
            bearing,
            range,
            sigma_bearing,
            sigma_range,
        } => {
            let info = nalgebra::Matrix2::new(
                1.0 / (sigma_range * sigma_range),
                0.0,
                0.0,
                1.0 / (sigma_bearing * sigma_bearing),
            );
            let z = RangeBearing {
                range: *range,
                bearing: *bearing,
            };
            sink.take(RangeBearingFactor::new(i, j, z, info), line)
        }
    }
}

/// The sensor offsets (`PARAMS_SE3OFFSET`) of a dataset by id.
pub(crate) struct SensorOffsets(HashMap<u64, SE3>);

impl SensorOffsets {
    pub(crate) fn of(dataset: &Dataset) -> Self {
        Self(
            dataset
                .offsets
                .iter()
                .map(|o| (o.id, se3_of(&o.pose)))
                .collect(),
        )
    }

    /// Offset `id` (the identity if undefined: the reader checked that every referenced
    /// offset is defined).
    pub(crate) fn get(&self, id: u64) -> SE3 {
        self.0.get(&id).copied().unwrap_or_else(SE3::identity)
    }
}

/// Places every landmark of `dataset` at its first sighting ([`landmark_from_sighting`]) from
/// the poses in `values` — after an initialiser has moved the poses, so that the landmarks
/// move with them. Landmarks no sighting can place keep their values.
pub fn place_landmarks_at_first_sightings(dataset: &Dataset, values: &mut Values) {
    let offsets = SensorOffsets::of(dataset);
    place_landmarks(dataset, &|id| offsets.get(id), values, Placement::All);
}

/// Which landmarks [`place_landmarks`] places.
#[derive(Clone, Copy, PartialEq)]
enum Placement {
    /// Those without a value.
    WithoutValue,
    /// All of them (replacing their values).
    All,
}

/// Places landmarks at the first sighting that can place them, from the poses in `values`.
fn place_landmarks(
    dataset: &Dataset,
    offset_of: &dyn Fn(u64) -> SE3,
    values: &mut Values,
    which: Placement,
) {
    let mut placed = rustc_hash::FxHashSet::default();
    for e in dataset.edges.iter().filter(|e| e.measurement.is_landmark()) {
        if placed.contains(&e.to)
            || (which == Placement::WithoutValue && values.contains(Key(e.to)))
        {
            continue;
        }
        let Some(pose) = values.get(Key(e.from)).copied() else {
            continue;
        };
        if let Some(l) = landmark_from_sighting(e, &pose, offset_of) {
            values.insert(Key(e.to), l);
            placed.insert(e.to);
        }
    }
}

/// The landmark `e.to` placed by edge `e` from `pose` (the value of `e.from`): `l = X · z` for
/// a point in the pose's frame (`l = X O z` in 3D, with the sensor offset), the inverse
/// range-bearing model for a bearing-range sighting (at 2 m for a bearing alone, as g2o does);
/// `None` when `e` is not a landmark sighting or `pose` is of the wrong kind.
pub fn landmark_from_sighting(
    e: &Edge,
    pose: &Variable,
    offset_of: &dyn Fn(u64) -> SE3,
) -> Option<Variable> {
    let point3 = match e.measurement {
        Measurement::SE3XYZ { offset, point, .. } => Some((offset_of(offset), point)),
        Measurement::PointInPose3 { point, .. } => Some((SE3::identity(), point)),
        _ => None,
    };
    if let Some((offset, point)) = point3 {
        let x = pose.as_pose3()?;
        let z = Vector3::new(point[0], point[1], point[2]);
        return Some(Variable::Point3(x.compose(&offset).act(&z)));
    }
    let x = pose.as_pose2()?;
    let l = match e.measurement {
        Measurement::SE2XY { point, .. } => x.act(&nalgebra::Vector2::new(point[0], point[1])),
        // As g2o's initialEstimate: two metres along the bearing.
        Measurement::BearingSE2XY { bearing, .. } => {
            inverse_range_bearing(
                &x.to_vector(),
                &RangeBearing {
                    range: 2.0,
                    bearing,
                },
            )
            .0
        }
        Measurement::BearingRange { bearing, range, .. } => {
            inverse_range_bearing(&x.to_vector(), &RangeBearing { range, bearing }).0
        }
        _ => return None,
    };
    Some(Variable::Point2(l))
}

/// The cost of `values` under each convention, so results compare with any peer or paper.
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
pub struct Objectives {
    /// `Σ eᵀ Ω e` with g2o's error.
    pub chi2_g2o: f64,
    /// `Σ eᵀ Ω e` with the log-map error (GTSAM 4.3); GTSAM's `error()` is half of it.
    pub chi2_lie: f64,
    /// SE-Sync's objective `F` (no ½).
    pub sesync_f: f64,
}

/// `Σ rᵀ Ω r` of `dataset`'s edges at `values` under `convention`.
fn edges_cost(
    dataset: &Dataset,
    convention: ResidualConvention,
    values: &Values,
) -> Result<f64, ProblemError> {
    let offsets = SensorOffsets::of(dataset);
    let mut cost = Cost {
        values,
        total: 0.0,
        vars: Vec::new(),
        r: Vec::new(),
    };
    for e in &dataset.edges {
        edge_factor_into(&mut cost, e, convention, &|id| offsets.get(id))?;
    }
    Ok(cost.total)
}

/// Evaluates [`Objectives`] of `values` for the edges of `dataset`.
pub fn objectives(dataset: &Dataset, values: &Values) -> Result<Objectives, ProblemError> {
    objectives_knowing(dataset, values, None)
}

/// [`objectives`] when the cost under one convention is known already (a solve's final
/// chi2 at `values`): only the others are evaluated, each edge's factor built and evaluated
/// without a graph (the problem's graph validated them), on two threads when the machine has
/// two cores.
pub fn objectives_knowing(
    dataset: &Dataset,
    values: &Values,
    known: Option<(ResidualConvention, f64)>,
) -> Result<Objectives, ProblemError> {
    let cost = |c: ResidualConvention| -> Result<f64, ProblemError> {
        match known {
            Some((k, chi2)) if k == c => Ok(chi2),
            _ => edges_cost(dataset, c, values),
        }
    };
    use ResidualConvention::{Chordal, G2o, Lie};
    let (g2o, lie, chordal) = if crate::linear::available_cores() < 2 {
        (cost(G2o), cost(Lie), cost(Chordal))
    } else {
        std::thread::scope(|scope| {
            let lie = scope.spawn(|| cost(Lie));
            let (g2o, chordal) = (cost(G2o), cost(Chordal));
            (
                g2o,
                lie.join().expect("the objective thread does not panic"),
                chordal,
            )
        })
    };
    Ok(Objectives {
        chi2_g2o: g2o?,
        chi2_lie: lie?,
        sesync_f: chordal?,
    })
}
