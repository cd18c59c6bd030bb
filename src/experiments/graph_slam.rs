//! GraphSLAM over a simulated run (Probabilistic Robotics ch. 11), the "lazy" member of the
//! comparison: every control and sighting is kept as a soft constraint ([`RunGraph`]) and the
//! full-SLAM posterior's mode is found by the pose-graph solver. `GraphSLAM_reduce` and
//! `GraphSLAM_solve` are the solver's Schur elimination of the landmarks
//! ([`crate::linear::SchurComplement`]); the pose covariances are the marginals of the
//! optimum ([`Marginals::pose2_world`]), i.e. the blocks of `Ω̃⁻¹` of the reduced system.
//!
//! Incremental mode: the graph grows one step at a time (new poses predicted from the current
//! estimate, new landmarks from the inverse model) and is re-optimised, warm-started from the
//! previous optimum, every `K` steps, so that it can be compared per step with the filters.

use std::time::Instant;

use nalgebra::{Matrix3, Vector2};
use serde::{Deserialize, Serialize};

use crate::factors::{PriorSE2, ResidualConvention};
use crate::geometry::SE2;
use crate::graph::{Key, Variable};
use crate::incremental::{Smoother, SmootherError, SmootherOptions};
use crate::sim::{RunGraph, SimRun};
use crate::solve::{Marginals, Options, SolveError, Summary, optimize};

/// How batch GraphSLAM solves.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GraphSlamOptions {
    /// The pose-graph solver's options.
    pub solver: Options,
    /// Re-optimise every this many steps (incremental); `None`: once, after the last step.
    pub reoptimise_every: Option<usize>,
    /// Compute the marginal covariance of every pose at the end.
    pub pose_covariances: bool,
}

impl Default for GraphSlamOptions {
    fn default() -> Self {
        Self {
            solver: Options::default(),
            reoptimise_every: None,
            pose_covariances: true,
        }
    }
}

/// What GraphSLAM produced on a run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GraphSlamTrace {
    /// The final estimate of every pose (smoothed), `x₀` first.
    pub poses: Vec<SE2>,
    /// The estimate of pose `t` available right after step `t` (online view; equal to the
    /// dead-reckoned prediction between re-optimisations).
    pub online_poses: Vec<SE2>,
    /// Marginal covariances of the final poses in world coordinates `(x, y, θ)` (the solver's
    /// are in the tangent space of `x ⊞ δ`; with `J = ∂(x ⊞ δ)/∂δ = blockdiag(R(θ), 1)` they are
    /// `J Σ Jᵀ`), zero for the fixed first pose; empty unless asked for.
    pub pose_covariances: Vec<Matrix3<f64>>,
    /// Mapped landmarks: (id, position).
    pub landmarks: Vec<(usize, Vector2<f64>)>,
    /// Seconds per step: adding the step's factors plus any re-optimisation.
    pub step_times: Vec<f64>,
    /// The last solve's summary.
    pub summary: Option<Summary>,
    /// Solves run (incremental: one per update).
    pub solves: usize,
    /// Seconds for the marginal covariances (not part of the step times).
    pub covariance_s: f64,
    /// The largest estimator state over the run: values plus `H` and `L` (bytes).
    pub peak_state_bytes: usize,
}

/// Runs GraphSLAM over `run` with known correspondences.
pub fn graph_slam(run: &SimRun, options: &GraphSlamOptions) -> Result<GraphSlamTrace, SolveError> {
    let mut g = RunGraph::start(run);
    let mut online_poses = vec![g.pose(0)];
    let mut step_times = Vec::with_capacity(run.steps.len());
    let (mut summary, mut solves, mut peak) = (None, 0, 0);
    let every = options.reoptimise_every.unwrap_or(run.steps.len()).max(1);
    for t in 1..=run.steps.len() {
        let t0 = Instant::now();
        g.add_step(run);
        if t % every == 0 || t == run.steps.len() {
            let s = optimize(&g.graph, &mut g.values, &g.fixed, &options.solver)?;
            let f = std::mem::size_of::<f64>();
            let bytes = g.values.len() * std::mem::size_of::<Variable>()
                + f * (s.hessian_nonzeros + s.factor_nonzeros);
            peak = usize::max(peak, bytes);
            summary = Some(s);
            solves += 1;
        }
        step_times.push(t0.elapsed().as_secs_f64());
        online_poses.push(g.pose(t));
    }
    let poses: Vec<SE2> = (0..g.poses).map(|k| g.pose(k)).collect();
    let landmarks = mapped_landmarks(run, &g, |key| g.values.get(key).copied());
    let t0 = Instant::now();
    let pose_covariances = if options.pose_covariances {
        let marginals = Marginals::new(&g.graph, &g.values, &g.fixed)?;
        let world = (1..g.poses)
            .map(|k| marginals.pose2_world(Key(k as u64)))
            .collect::<Result<Vec<_>, _>>()?;
        std::iter::once(Matrix3::zeros()).chain(world).collect()
    } else {
        Vec::new()
    };
    Ok(GraphSlamTrace {
        poses,
        online_poses,
        pose_covariances,
        landmarks,
        step_times,
        summary,
        solves,
        covariance_s: t0.elapsed().as_secs_f64(),
        peak_state_bytes: peak,
    })
}

/// The landmarks of `run` that have a value, `(id, position)`.
fn mapped_landmarks(
    run: &SimRun,
    g: &RunGraph,
    value: impl Fn(Key) -> Option<Variable>,
) -> Vec<(usize, Vector2<f64>)> {
    (0..run.landmarks.len())
        .filter_map(|id| {
            value(g.landmark_key(id))
                .as_ref()
                .and_then(Variable::as_point2)
                .map(|m| (id, *m))
        })
        .collect()
}

/// GraphSLAM online on the incremental smoother: every step's factors go into a
/// [`Smoother`] as they arrive (iSAM2), so each step costs a partial refactorisation instead
/// of a solve. The first pose is known, as for the filters (a tight prior). The pose
/// covariances are the smoother's marginals at the end, in world coordinates.
pub fn graph_slam_incremental(
    run: &SimRun,
    options: &SmootherOptions,
) -> Result<GraphSlamTrace, SmootherError> {
    let g = RunGraph::start(run);
    let mut smoother = Smoother::new(*options);
    let mut first = crate::graph::FactorGraph::new();
    let known = Matrix3::from_diagonal(&nalgebra::Vector3::new(1e12, 1e12, 1e12));
    first
        .add(PriorSE2::new(
            Key(0),
            run.true_poses[0],
            known,
            ResidualConvention::Lie,
        ))
        .expect("a diagonal of 1e12 is positive definite");
    smoother.update(first, g.values.clone(), &[])?;
    let pose = |s: &Smoother, k: usize| {
        *s.value(Key(k as u64))
            .as_ref()
            .and_then(Variable::as_pose2)
            .expect("pose k was added")
    };
    let mut online_poses = vec![pose(&smoother, 0)];
    let mut step_times = Vec::with_capacity(run.steps.len());
    let mut peak = 0;
    for k in 0..run.steps.len() {
        let t0 = Instant::now();
        let has = |key| smoother.linearization_point().contains(key);
        let (factors, values) = g.step_factors(run, k, pose(&smoother, k), &has);
        smoother.update(factors, values, &[])?;
        step_times.push(t0.elapsed().as_secs_f64());
        online_poses.push(pose(&smoother, k + 1));
        peak = peak.max(smoother.tree_stats().bytes);
    }
    let poses: Vec<SE2> = (0..g.poses).map(|k| pose(&smoother, k)).collect();
    let landmarks = mapped_landmarks(run, &g, |key| smoother.value(key));
    let t0 = Instant::now();
    let theta = smoother.linearization_point();
    let mut pose_covariances = vec![Matrix3::zeros()];
    for k in 1..g.poses {
        let sigma = smoother.marginal_covariance(Key(k as u64))?;
        let at = theta
            .get(Key(k as u64))
            .and_then(Variable::as_pose2)
            .expect("pose");
        let j = at.coordinates_jacobian();
        let sigma = Matrix3::from_fn(|i, c| sigma[(i, c)]);
        pose_covariances.push(j * sigma * j.transpose());
    }
    Ok(GraphSlamTrace {
        poses,
        online_poses,
        pose_covariances,
        landmarks,
        step_times,
        summary: None,
        solves: run.steps.len(),
        covariance_s: t0.elapsed().as_secs_f64(),
        peak_state_bytes: peak,
    })
}
