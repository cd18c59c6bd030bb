//! The smoother's options (with ISAM2's meanings) and the report of one update.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::graph::FactorId;

/// How the [`Smoother`](super::Smoother) relinearises and back-substitutes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SmootherOptions {
    /// A variable is relinearised when its `|δ|∞` exceeds this (ISAM2's
    /// `relinearizeThreshold`); 0 relinearises every variable at every check.
    pub relinearize_threshold: f64,
    /// Relinearisation is checked every this many updates (ISAM2's `relinearizeSkip`).
    pub relinearize_skip: usize,
    /// Back-substitution skips a subtree while its root's separator `δ` has moved by at most
    /// this since that clique was last solved (wildfire); 0 back-substitutes the whole tree.
    /// Default 1e-4 (ISAM2 uses 1e-3): on Victoria Park (`tether replay … --residual lie
    /// --wildfire-threshold T`) 1e-3 leaves the replay 1.1 % above the optimum, 1e-4 0.01 %;
    /// on M3500 1e-4 back-substitutes 768k cliques over the replay against 594k.
    pub wildfire_threshold: f64,
    /// After each update, up to this many more relinearise-and-solve passes (each checks
    /// relinearisation, whatever the skip), stopping early at `convergence_tolerance`.
    pub extra_iterations: usize,
    /// An extra pass stops the iterations when no variable's `|δ|∞` exceeds this.
    pub convergence_tolerance: f64,
    /// Reorder and refactor everything when the factor's entries per variable exceed this
    /// multiple of their number after the last full reorder (the incremental orderings' fill).
    pub reorder_fill_ratio: f64,
}

impl Default for SmootherOptions {
    fn default() -> Self {
        Self {
            relinearize_threshold: 0.1,
            relinearize_skip: 10,
            wildfire_threshold: 1e-4,
            extra_iterations: 0,
            convergence_tolerance: 1e-10,
            reorder_fill_ratio: 3.0,
        }
    }
}

impl SmootherOptions {
    /// Relinearise everything and back-substitute fully at every update, iterating until
    /// `|δ|∞ ≤ tolerance` (at most `max_iterations` passes): the batch Gauss-Newton optimum of
    /// the graph so far after every update, at batch cost.
    pub fn exact(max_iterations: usize, tolerance: f64) -> Self {
        Self {
            relinearize_threshold: 0.0,
            relinearize_skip: 1,
            wildfire_threshold: 0.0,
            extra_iterations: max_iterations,
            convergence_tolerance: tolerance,
            ..Self::default()
        }
    }
}

/// Where an update spent its time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateTiming {
    /// Linearising new and relinearised factors.
    pub relinearize: Duration,
    /// Marking the top, ordering it and its symbolic analysis.
    pub symbolic: Duration,
    /// Numeric factorisation of the top's cliques.
    pub factor: Duration,
    /// Back-substitution.
    pub solve: Duration,
}

impl std::ops::AddAssign<&UpdateTiming> for UpdateTiming {
    fn add_assign(&mut self, other: &UpdateTiming) {
        self.relinearize += other.relinearize;
        self.symbolic += other.symbolic;
        self.factor += other.factor;
        self.solve += other.solve;
    }
}

/// What one [`Smoother::update`](super::Smoother::update) did.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateReport {
    /// The smoother's ids of the new factors, in the order they were added to the graph
    /// passed in (use them to remove a factor later).
    pub factor_ids: Vec<FactorId>,
    /// Relinearise-and-solve passes (1 plus the extra iterations run).
    pub iterations: usize,
    /// Variables whose linearisation point moved.
    pub variables_relinearized: usize,
    /// Variables re-eliminated (the top's frontal variables).
    pub variables_reeliminated: usize,
    /// Cliques refactored.
    pub cliques_refactored: usize,
    /// Scalar columns of `L` refactored.
    pub columns_refactored: usize,
    /// Cliques visited by the back-substitution.
    pub cliques_solved: usize,
    /// Whether the whole tree was reordered and refactored.
    pub full_reorder: bool,
    /// Time split.
    pub timing: UpdateTiming,
}
