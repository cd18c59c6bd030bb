//! A simulated run as a factor graph (GraphSLAM's soft constraints): one velocity factor per
//! step and one range-bearing factor per sighting with a known correspondence, with the known
//! first pose held fixed. The graph grows a step at a time, so the same code builds the batch
//! problem and the incremental one; each new pose is predicted by the motion model from the
//! current estimate of the previous one, and each new landmark is placed by the inverse
//! measurement model — from unoptimised values that is dead reckoning.

use nalgebra::{Matrix2, Vector3};

use super::slam_run::SimRun;
use crate::factors::{RangeBearingFactor, VelocityFactor};
use crate::geometry::SE2;
use crate::graph::{FactorGraph, Key, Values, Variable};
use crate::models::{inverse_range_bearing, velocity_motion};

/// The graph of (a prefix of) a run and where its variables are.
pub struct RunGraph {
    /// The factors added so far.
    pub graph: FactorGraph,
    /// The values: true first pose, odometry-composed poses, landmarks at their first sighting.
    pub values: Values,
    /// The first pose (known, as for the filters).
    pub fixed: Vec<Key>,
    /// Poses in the whole run: pose `k` is `Key(k)`; landmark `id` is `Key(poses + id)`.
    pub poses: usize,
    /// Steps added so far.
    pub steps: usize,
    measurement_information: Matrix2<f64>,
}

impl RunGraph {
    /// The graph before the first step: the known first pose alone.
    pub fn start(run: &SimRun) -> Self {
        let mut values = Values::new();
        values.insert(Key(0), Variable::Pose2(run.true_poses[0]));
        Self {
            graph: FactorGraph::new(),
            values,
            fixed: vec![Key(0)],
            poses: run.steps.len() + 1,
            steps: 0,
            measurement_information: run
                .config
                .measurement_noise
                .covariance()
                .try_inverse()
                .expect("measurement noise is positive"),
        }
    }

    /// The key of landmark `id`.
    pub fn landmark_key(&self, id: usize) -> Key {
        Key((self.poses + id) as u64)
    }

    /// The current estimate of pose `k` (added already).
    pub fn pose(&self, k: usize) -> SE2 {
        *self
            .values
            .get(Key(k as u64))
            .and_then(Variable::as_pose2)
            .expect("pose k was added")
    }

    /// Adds the next step of `run`: its velocity factor, its pose and its sightings.
    pub fn add_step(&mut self, run: &SimRun) {
        let values = &self.values;
        let (factors, new_values) =
            self.step_factors(run, self.steps, self.pose(self.steps), &|key| {
                values.contains(key)
            });
        self.graph.append(factors);
        for (key, value) in new_values.iter() {
            self.values.insert(key, *value);
        }
        self.steps += 1;
    }

    /// The factors and new values of step `k` of `run` from pose `k`'s estimate `from`: the
    /// velocity factor to pose `k + 1` (predicted by the motion model), and a range-bearing
    /// factor per sighting, with a value for each landmark `has_value` does not know (from the
    /// inverse measurement model).
    pub fn step_factors(
        &self,
        run: &SimRun,
        k: usize,
        from: SE2,
        has_value: &dyn Fn(Key) -> bool,
    ) -> (FactorGraph, Values) {
        let step = &run.steps[k];
        let from = from.to_vector();
        // The motion noise at heading 0: VelocityFactor rotates its residual instead.
        let r = run
            .config
            .motion_covariance(&Vector3::zeros(), &step.control);
        let info = r
            .try_inverse()
            .expect("the motion floor keeps R positive definite");
        let next: Vector3<f64> = velocity_motion(&from, &step.control).0;
        let (pose, next_key) = (Key(k as u64), Key(k as u64 + 1));
        let mut graph = FactorGraph::new();
        let mut values = Values::new();
        values.insert(next_key, Variable::Pose2(SE2::new(next.x, next.y, next.z)));
        graph
            .add(VelocityFactor::new(pose, next_key, step.control, info))
            .expect("the inverse of the floored motion covariance is positive definite");
        for s in &step.sightings {
            let Some(id) = s.landmark else { continue };
            let key = self.landmark_key(id);
            if !has_value(key) && !values.contains(key) {
                let m = inverse_range_bearing(&next, &s.z).0;
                values.insert(key, Variable::Point2(m));
            }
            graph
                .add(RangeBearingFactor::new(
                    next_key,
                    key,
                    s.z,
                    self.measurement_information,
                ))
                .expect("the inverse of the measurement covariance is positive definite");
        }
        (graph, values)
    }
}

/// Builds the graph of the whole `run` (clutter is left out: correspondences are known),
/// initialised by dead reckoning.
pub fn factor_graph_from_run(run: &SimRun) -> RunGraph {
    let mut graph = RunGraph::start(run);
    for _ in 0..run.steps.len() {
        graph.add_step(run);
    }
    graph
}
