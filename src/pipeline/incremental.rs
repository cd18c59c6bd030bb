//! Incremental initialisation of a recorded graph (odometry chain, loop closures, sightings):
//! the graph is grown in pose-id order and re-optimised every `every` poses, each stage warm-
//! started from the previous optimum. Variables that arrive with a stage are placed by moving
//! their initial guess rigidly with the latest pose already estimated (`T = X̂ₖ · Xₖ⁻¹`, applied
//! to the new poses and points) — dead reckoning from the current estimate, whatever the
//! measurement types. A landmark arrives with its first sighting, an edge when all its
//! variables have. What an incremental smoother (iSAM) sees, so the batch solve that follows
//! starts in the basin the data favour rather than the one the raw odometry points to.

use std::collections::HashMap;

use thiserror::Error;

use super::{ProblemError, build_problem};
use crate::dataset::{Dataset, Edge};
use crate::factors::ResidualConvention;
use crate::graph::{Key, Values, Variable};
use crate::solve::{Options, SolveError, optimize};

/// Why the incremental initialisation stopped.
#[derive(Debug, Error)]
pub enum IncrementalError {
    /// The dataset cannot become a problem.
    #[error(transparent)]
    Problem(#[from] ProblemError),
    /// The solve of the stage ending at `pose` failed.
    #[error("stage ending at pose {pose}: {source}")]
    Solve {
        /// The last pose of the stage.
        pose: u64,
        /// The solver's error.
        source: SolveError,
    },
}

/// What the stages did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct IncrementalReport {
    /// Re-optimisations run.
    pub stages: usize,
    /// Solver iterations, summed over the stages.
    pub iterations: usize,
}

/// `T · v` for a pose correction `T` of the same dimension (identity otherwise).
fn moved(correction: &Variable, v: &Variable) -> Variable {
    match (correction, v) {
        (Variable::Pose2(t), Variable::Pose2(p)) => Variable::Pose2(t.compose(p)),
        (Variable::Pose2(t), Variable::Point2(l)) => Variable::Point2(t.act(l)),
        (Variable::Pose3(t), Variable::Pose3(p)) => Variable::Pose3(t.compose(p)),
        (Variable::Pose3(t), Variable::Point3(l)) => Variable::Point3(t.act(l)),
        _ => *v,
    }
}

/// `X̂ · X⁻¹` between an estimate and the initial guess of the same pose.
fn correction(estimate: &Variable, guess: &Variable) -> Option<Variable> {
    match (estimate, guess) {
        (Variable::Pose2(e), Variable::Pose2(g)) => Some(Variable::Pose2(e.compose(&g.inverse()))),
        (Variable::Pose3(e), Variable::Pose3(g)) => Some(Variable::Pose3(e.compose(&g.inverse()))),
        _ => None,
    }
}

/// Fills `values` (whose keys are the variables wanted): estimated ones from `current`, the
/// others from `guess` moved by the correction of the last estimated pose in `order`.
fn place(values: &mut Values, current: &Values, guess: &Values, order: &[u64]) {
    let anchor = order
        .iter()
        .rev()
        .find_map(|&p| correction(current.get(Key(p))?, guess.get(Key(p))?));
    let keys: Vec<Key> = values.keys().to_vec();
    for key in keys {
        let value = match (current.get(key), guess.get(key)) {
            (Some(v), _) => *v,
            (None, Some(g)) => anchor.as_ref().map_or(*g, |t| moved(t, g)),
            (None, None) => continue,
        };
        values.insert(key, value);
    }
}

/// Optimised values of every variable of `dataset` after growing it `every` poses at a time.
pub fn incremental_initialisation(
    dataset: &Dataset,
    convention: ResidualConvention,
    options: &Options,
    every: usize,
) -> Result<(Values, IncrementalReport), IncrementalError> {
    let guess = build_problem(dataset, convention)?.values;
    // Rank of each pose in id order; a landmark takes the rank of its first sighting's pose.
    let mut poses: Vec<u64> = dataset
        .edges
        .iter()
        .filter(|e| !e.measurement.is_landmark())
        .flat_map(|e| [e.from, e.to])
        .collect();
    poses.sort_unstable();
    poses.dedup();
    let mut rank: HashMap<u64, usize> = poses.iter().enumerate().map(|(r, &p)| (p, r)).collect();
    for e in &dataset.edges {
        if e.measurement.is_landmark()
            && let Some(&r) = rank.get(&e.from)
        {
            let entry = rank.entry(e.to).or_insert(r);
            *entry = (*entry).min(r);
        }
    }
    let arrival = |e: &Edge| {
        let from = rank.get(&e.from).copied().unwrap_or(usize::MAX);
        let to = rank.get(&e.to).copied().unwrap_or(usize::MAX);
        from.max(to)
    };
    let every = every.max(1);
    let mut current = Values::new();
    let mut report = IncrementalReport::default();
    let mut end = every.min(poses.len());
    while end < poses.len() {
        let stage = Dataset {
            edges: dataset
                .edges
                .iter()
                .filter(|e| arrival(e) < end)
                .cloned()
                .collect(),
            vertices: Vec::new(),
            fixed: dataset
                .fixed
                .iter()
                .copied()
                .filter(|id| rank.get(id).is_some_and(|&r| r < end))
                .collect(),
            format: dataset.format,
            offsets: dataset.offsets.clone(),
        };
        let mut problem = build_problem(&stage, convention)?;
        place(&mut problem.values, &current, &guess, &poses[..end]);
        let summary = optimize(&problem.graph, &mut problem.values, &problem.fixed, options)
            .map_err(|source| IncrementalError::Solve {
                pose: poses[end - 1],
                source,
            })?;
        report.stages += 1;
        report.iterations += summary.iterations;
        for (key, value) in problem.values.iter() {
            current.insert(key, *value);
        }
        end = (end + every).min(poses.len());
    }
    // The full graph: estimated variables as they are, the last arrivals moved along.
    let mut values = guess.clone();
    place(&mut values, &current, &guess, &poses);
    Ok((values, report))
}
