//! A simulated run as a factor graph (GraphSLAM's soft constraints): one velocity factor per
//! step and one range-bearing factor per sighting with a known correspondence, initialised by
//! dead reckoning, with the known first pose held fixed.

use super::slam_run::SimRun;
use crate::factors::{RangeBearingFactor, VelocityFactor};
use crate::graph::{FactorGraph, Key, Values, Variable};

/// The graph of a run and where its variables are.
pub struct RunGraph {
    pub graph: FactorGraph,
    pub values: Values,
    /// The first pose (known, as for the filters).
    pub fixed: Vec<Key>,
    /// Pose `k` is `Key(k)`; landmark `id` is `Key(poses + id)`.
    pub poses: usize,
}

impl RunGraph {
    pub fn landmark_key(&self, id: usize) -> Key {
        Key((self.poses + id) as u64)
    }
}

/// Builds the graph of `run` (clutter is left out: correspondences are known).
pub fn factor_graph_from_run(run: &SimRun) -> RunGraph {
    let config = &run.config;
    let poses = run.steps.len() + 1;
    let (guess, first_sightings) = run.dead_reckoning();
    let mut graph = FactorGraph::new();
    let mut values = Values::new();
    for (k, p) in guess.iter().enumerate() {
        values.insert(Key(k as u64), Variable::Pose2(*p));
    }
    for (id, m) in first_sightings.iter().enumerate() {
        if let Some(m) = m {
            values.insert(Key((poses + id) as u64), Variable::Point2(*m));
        }
    }
    let info_q = config
        .measurement_noise
        .covariance()
        .try_inverse()
        .expect("measurement noise is positive");
    for (k, step) in run.steps.iter().enumerate() {
        let r = config.motion_covariance(&guess[k].to_vector(), &step.control);
        let info = r
            .try_inverse()
            .expect("the motion floor keeps R positive definite");
        graph.add(VelocityFactor::new(
            Key(k as u64),
            Key(k as u64 + 1),
            step.control,
            info,
        ));
        for s in &step.sightings {
            let Some(id) = s.landmark else { continue };
            graph.add(RangeBearingFactor::new(
                Key(k as u64 + 1),
                Key((poses + id) as u64),
                s.z,
                info_q,
            ));
        }
    }
    RunGraph {
        graph,
        values,
        fixed: vec![Key(0)],
        poses,
    }
}
