//! The replay protocol: a dataset streamed pose by pose into a [`Smoother`], exactly as
//! `../shared/peers/gtsam_isam2.py` streams a g2o file into GTSAM's ISAM2, so the two can be
//! timed side by side.
//!
//! Step `n` brings the `n`-th pose `k` in id order with every edge whose newest pose is `k`
//! (for a landmark sighting, the pose that sees it). Pose `k` starts at the estimate of the pose
//! before it (`k − 1` in a g2o file; iSAM files may skip ids) composed with the odometry edge
//! between them, or at the file's value when there is no such edge; a landmark starts at its first sighting from the current estimate of the pose
//! (or at the file's value when the sighting cannot place it). The first pose starts at the
//! file's value, or at the origin when the file has no vertices (iSAM); it gets the
//! protocol's tight prior (variances 1e-6 m², 1e-8 rad² in 2D; 1e-6 rad², 1e-4 m² in 3D).

use std::collections::HashMap;

use nalgebra::{Matrix3, Matrix6, Vector6};
use thiserror::Error;

use super::{
    ProblemError, SensorOffsets, add_edge_factor, initial_values_from_vertices,
    landmark_from_sighting, se2_of, se3_of,
};
use crate::dataset::{Dataset, Edge, Measurement};
use crate::factors::{PriorSE2, PriorSE3, ResidualConvention};
use crate::geometry::{SE2, SE3};
use crate::graph::{FactorGraph, Key, Values, Variable};
use crate::incremental::Smoother;

/// Why a dataset cannot be replayed.
#[derive(Debug, Error)]
pub enum ReplayError {
    /// No pose in the file.
    #[error("the file has no pose to stream")]
    NoPoses,
    /// A pose with neither a value in the file nor an odometry edge from the previous pose.
    #[error(
        "pose {pose} has no VERTEX line and no odometry edge from pose {previous}, so the replay cannot initialise it"
    )]
    NoInitialValue {
        /// The pose.
        pose: u64,
        /// The pose before it in id order.
        previous: u64,
    },
    /// A landmark the first sighting cannot place and the file gives no value for.
    #[error(
        "line {line}: landmark {landmark} has no value in the file and this sighting cannot place it"
    )]
    NoLandmarkValue {
        /// The landmark.
        landmark: u64,
        /// The line of the sighting.
        line: usize,
    },
    /// An edge whose factor cannot be built.
    #[error(transparent)]
    Problem(#[from] ProblemError),
    /// The smoother refused a step's update.
    #[error("step {step} (pose {pose}): {source}")]
    Update {
        /// The step.
        step: usize,
        /// The pose it brings.
        pose: u64,
        /// Why the smoother refused it.
        source: crate::incremental::SmootherError,
    },
}

/// One step of the replay.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayStep {
    /// The pose the step brings.
    pub pose: u64,
    /// The edges that arrive with it (indices into the dataset's edges).
    pub edges: Vec<usize>,
}

/// A step's new factors with its loop closures apart, for a caller that gates them
/// ([`super::ClosureGate`]).
pub struct StepParts {
    /// The prior (first step), the odometry and the landmark sightings.
    pub factors: FactorGraph,
    /// The values of the step's new variables.
    pub values: Values,
    /// The step's other relative-pose edges (every one but the pose's odometry), each as a
    /// graph of one factor, with its index among the dataset's edges.
    pub closures: Vec<(usize, FactorGraph)>,
}

/// A dataset cut into the protocol's steps.
pub struct Replay<'a> {
    dataset: &'a Dataset,
    convention: ResidualConvention,
    steps: Vec<ReplayStep>,
    file_values: Values,
    offsets: SensorOffsets,
    /// The odometry edge `(k − 1, k)` of each pose `k`.
    odometry: HashMap<u64, usize>,
}

impl<'a> Replay<'a> {
    /// Cuts `dataset` into steps; factors will use `convention`.
    pub fn new(dataset: &'a Dataset, convention: ResidualConvention) -> Result<Self, ReplayError> {
        let file_values = initial_values_from_vertices(dataset);
        let mut poses: Vec<u64> = file_values
            .iter()
            .filter(|(_, v)| matches!(v, Variable::Pose2(_) | Variable::Pose3(_)))
            .map(|(k, _)| k.0)
            .collect();
        let mut by_pose: HashMap<u64, Vec<usize>> = HashMap::new();
        let mut odometry = HashMap::new();
        for (i, e) in dataset.edges.iter().enumerate() {
            let step = if e.measurement.is_landmark() {
                e.from
            } else {
                poses.push(e.to);
                e.from.max(e.to)
            };
            poses.push(e.from);
            by_pose.entry(step).or_default().push(i);
        }
        poses.sort_unstable();
        poses.dedup();
        if poses.is_empty() {
            return Err(ReplayError::NoPoses);
        }
        // Odometry of pose k: a relative-pose edge from the pose before it in id order (k − 1
        // in g2o files; iSAM files can skip ids).
        let previous: HashMap<u64, u64> = poses.windows(2).map(|w| (w[1], w[0])).collect();
        for (i, e) in dataset.edges.iter().enumerate() {
            let relative = matches!(
                e.measurement,
                Measurement::SE2 { .. } | Measurement::SE3 { .. }
            );
            if relative && previous.get(&e.to) == Some(&e.from) {
                odometry.entry(e.to).or_insert(i);
            }
        }
        let steps = poses
            .into_iter()
            .map(|pose| ReplayStep {
                pose,
                edges: by_pose.remove(&pose).unwrap_or_default(),
            })
            .collect();
        Ok(Self {
            dataset,
            convention,
            steps,
            file_values,
            offsets: SensorOffsets::of(dataset),
            odometry,
        })
    }

    /// The steps, in order.
    pub fn steps(&self) -> &[ReplayStep] {
        &self.steps
    }

    /// Number of steps.
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    /// Whether there is no step.
    pub fn is_empty(&self) -> bool {
        self.steps.is_empty()
    }

    /// Streams every step into `smoother`, in order.
    pub fn stream(&self, smoother: &mut Smoother) -> Result<(), ReplayError> {
        for (n, step) in self.steps.iter().enumerate() {
            let (factors, values) = self.step(n, smoother)?;
            smoother
                .update(factors, values, &[])
                .map_err(|source| ReplayError::Update {
                    step: n,
                    pose: step.pose,
                    source,
                })?;
        }
        Ok(())
    }

    /// The new factors and values of step `n`, initialised from `smoother`'s current estimate.
    pub fn step(
        &self,
        n: usize,
        smoother: &Smoother,
    ) -> Result<(FactorGraph, Values), ReplayError> {
        let parts = self.build_step(n, smoother, false)?;
        Ok((parts.factors, parts.values))
    }

    /// [`Replay::step`] with the loop closures apart: adding `factors` and `values` first gives
    /// the new pose an estimate and a marginal against which the closures can be tested.
    pub fn step_parts(&self, n: usize, smoother: &Smoother) -> Result<StepParts, ReplayError> {
        self.build_step(n, smoother, true)
    }

    fn build_step(
        &self,
        n: usize,
        smoother: &Smoother,
        closures_apart: bool,
    ) -> Result<StepParts, ReplayError> {
        let step = &self.steps[n];
        let mut factors = FactorGraph::new();
        let mut values = Values::new();
        let mut closures = Vec::new();
        let pose = self.initial_pose(n, smoother)?;
        if n == 0 {
            match pose {
                Variable::Pose3(x) => {
                    let variances = Vector6::new(1e-4, 1e-4, 1e-4, 1e-6, 1e-6, 1e-6);
                    let info = Matrix6::from_diagonal(&variances.map(|v| 1.0 / v));
                    factors
                        .add(PriorSE3::new(Key(step.pose), x, info, self.convention))
                        .expect("a positive diagonal is positive definite");
                }
                Variable::Pose2(x) => {
                    let info = Matrix3::from_diagonal(&nalgebra::Vector3::new(1e6, 1e6, 1e8));
                    factors
                        .add(PriorSE2::new(Key(step.pose), x, info, self.convention))
                        .expect("a positive diagonal is positive definite");
                }
                _ => unreachable!("initial_pose returns a pose"),
            }
        }
        if !smoother.linearization_point().contains(Key(step.pose)) {
            values.insert(Key(step.pose), pose);
        }
        let offset_of = |id| self.offsets.get(id);
        for &i in &step.edges {
            let e = &self.dataset.edges[i];
            let relative = matches!(
                e.measurement,
                Measurement::SE2 { .. } | Measurement::SE3 { .. }
            );
            if closures_apart && relative && self.odometry.get(&e.to) != Some(&i) {
                let mut closure = FactorGraph::new();
                add_edge_factor(&mut closure, e, self.convention, &offset_of)?;
                closures.push((i, closure));
                continue;
            }
            add_edge_factor(&mut factors, e, self.convention, &offset_of)?;
            if e.measurement.is_landmark() {
                self.place_landmark(e, smoother, &mut values, &offset_of)?;
            }
        }
        Ok(StepParts {
            factors,
            values,
            closures,
        })
    }

    fn initial_pose(&self, n: usize, smoother: &Smoother) -> Result<Variable, ReplayError> {
        let pose = self.steps[n].pose;
        if let Some(v) = smoother.value(Key(pose)) {
            return Ok(v);
        }
        let previous = if n > 0 { self.steps[n - 1].pose } else { pose };
        let from_odometry = self.odometry.get(&pose).and_then(|&i| {
            if n == 0 {
                return None;
            }
            let last = smoother.value(Key(previous))?;
            match (&self.dataset.edges[i].measurement, last) {
                (Measurement::SE2 { pose: z, .. }, Variable::Pose2(x)) => {
                    Some(Variable::Pose2(x.compose(&se2_of(z))))
                }
                (Measurement::SE3 { pose: z, .. }, Variable::Pose3(x)) => {
                    Some(Variable::Pose3(x.compose(&se3_of(z))))
                }
                _ => None,
            }
        });
        // The first pose of a file without vertices (iSAM) starts at the origin.
        let origin = (n == 0).then(|| {
            if self.dataset.is_3d() {
                Variable::Pose3(SE3::identity())
            } else {
                Variable::Pose2(SE2::identity())
            }
        });
        from_odometry
            .or_else(|| self.file_values.get(Key(pose)).copied())
            .or(origin)
            .ok_or(ReplayError::NoInitialValue { pose, previous })
    }

    fn place_landmark(
        &self,
        e: &Edge,
        smoother: &Smoother,
        values: &mut Values,
        offset_of: &dyn Fn(u64) -> SE3,
    ) -> Result<(), ReplayError> {
        let landmark = Key(e.to);
        if values.contains(landmark) || smoother.linearization_point().contains(landmark) {
            return Ok(());
        }
        let pose = values
            .get(Key(e.from))
            .copied()
            .or_else(|| smoother.value(Key(e.from)));
        let placed = pose
            .and_then(|x| landmark_from_sighting(e, &x, offset_of))
            .or_else(|| self.file_values.get(landmark).copied())
            .ok_or(ReplayError::NoLandmarkValue {
                landmark: e.to,
                line: e.line,
            })?;
        values.insert(landmark, placed);
        Ok(())
    }
}
