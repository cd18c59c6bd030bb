//! The solve's entry points: [`optimize`] and [`Solver`], which analyses a graph's structure
//! once (gauge, pattern, ordering, symbolic factorisation) and then runs the iterations
//! ([`super::iteration`]) as often as asked.

use std::ops::ControlFlow;
use std::time::Instant;

use super::error::SolveError;
use super::gauge::{GaugeChoice, choose_gauge};
use super::iteration::{Analysis, iterate};
use super::options::Options;
use super::summary::{IterationRecord, Summary};
use super::workspace::Workspace;
use crate::graph::{FactorGraph, Key, Values, Variable};
use crate::linear::{Elimination, LinearSolver, OrderingMemory};

/// Minimises `Σ rᵀΩr` over `values` (updated in place), holding `fixed` and a gauge fixed.
///
/// ```
/// use nalgebra::Matrix3;
/// use tether::factors::{BetweenSE2, PriorSE2, ResidualConvention::Lie};
/// use tether::geometry::SE2;
/// use tether::graph::{FactorGraph, Key, Values, Variable};
///
/// let mut graph = FactorGraph::new();
/// graph.add(PriorSE2::new(Key(0), SE2::new(0.0, 0.0, 0.0), Matrix3::identity(), Lie)).unwrap();
/// graph.add(BetweenSE2::new(Key(0), Key(1), SE2::new(1.0, 0.0, 0.5), Matrix3::identity(), Lie)).unwrap();
/// let mut values = Values::new();
/// values.insert(Key(0), Variable::Pose2(SE2::new(0.2, -0.1, 0.1)));
/// values.insert(Key(1), Variable::Pose2(SE2::new(0.0, 1.0, 0.0)));
/// let summary = tether::solve::optimize(&graph, &mut values, &[], &Default::default()).unwrap();
/// assert!(summary.converged && summary.final_chi2 < 1e-12);
/// let x1 = values.get(Key(1)).unwrap().as_pose2().unwrap();
/// assert!((x1.t.x - 1.0).abs() < 1e-6 && (x1.theta - 0.5).abs() < 1e-6);
/// ```
pub fn optimize(
    graph: &FactorGraph,
    values: &mut Values,
    fixed: &[Key],
    options: &Options,
) -> Result<Summary, SolveError> {
    optimize_with(graph, values, fixed, options, &mut |_| {
        ControlFlow::Continue(())
    })
}

/// As [`optimize`], calling `on_iteration` after every linear solve (for progress logs).
pub fn optimize_with(
    graph: &FactorGraph,
    values: &mut Values,
    fixed: &[Key],
    options: &Options,
    on_iteration: &mut dyn FnMut(&IterationRecord) -> ControlFlow<()>,
) -> Result<Summary, SolveError> {
    Solver::new(graph, values, fixed, options)?.solve(graph, values, options, on_iteration)
}

/// A solver bound to one graph's structure — its factors, the variables each one names, the
/// fixed set and the gauge. [`Solver::new`] builds the pattern of `H`, the ordering and the
/// symbolic factorisation once; every [`Solver::solve`] on a graph of that structure (new
/// values, new measurements or information, other robust kernels) reuses them and does only
/// numeric work.
///
/// The callback sees every iteration and can stop the solve (Ceres' `CallbackReturnType`):
///
/// ```
/// use std::ops::ControlFlow;
/// use tether::solve::{Options, Solver, StopReason};
///
/// let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/manhattan1000.g2o");
/// let (dataset, _) = tether::io::load(&path, &Default::default()).unwrap();
/// let mut p = tether::pipeline::build_problem(&dataset, Default::default()).unwrap();
/// let options = Options::default();
/// let mut solver = Solver::new(&p.graph, &p.values, &p.fixed, &options).unwrap();
/// // Stop after the first iteration, then go on from there with the same symbolic analysis.
/// let first = solver
///     .solve(&p.graph, &mut p.values, &options, &mut |_| ControlFlow::Break(()))
///     .unwrap();
/// assert_eq!((first.iterations, first.stop_reason), (1, StopReason::UserRequested));
/// let rest = solver
///     .solve(&p.graph, &mut p.values, &options, &mut |_| ControlFlow::Continue(()))
///     .unwrap();
/// assert!(rest.converged && rest.final_chi2 <= first.final_chi2);
/// ```
pub struct Solver {
    ws: Workspace,
    chol: LinearSolver,
    gauge: GaugeChoice,
    /// The analysis time, reported by the first solve.
    symbolic_s: Option<f64>,
}

impl Solver {
    /// Chooses the gauge and builds the pattern, ordering and symbolic factorisation of `graph` at `values` with `fixed` held.
    pub fn new(
        graph: &FactorGraph,
        values: &Values,
        fixed: &[Key],
        options: &Options,
    ) -> Result<Self, SolveError> {
        Self::remembering(graph, values, fixed, options, None)
    }

    /// [`Solver::new`] taking the ordering from `memory` when it has seen the graph's block
    /// graph (a chordal initialisation of the same problem, say) and remembering it there
    /// otherwise.
    pub fn remembering(
        graph: &FactorGraph,
        values: &Values,
        fixed: &[Key],
        options: &Options,
        memory: Option<&OrderingMemory>,
    ) -> Result<Self, SolveError> {
        options.validate()?;
        let start = Instant::now();
        let gauge = choose_gauge(graph, values, fixed, &options.gauge);
        let eliminable: Vec<bool> = values
            .variables()
            .iter()
            .map(|v| matches!(v, Variable::Point2(_) | Variable::Point3(_)))
            .collect();
        let analyse = |eliminable: &[bool]| -> Result<(Workspace, LinearSolver), SolveError> {
            let ws = Workspace::new(graph, values, &gauge, eliminable)?;
            let chol =
                LinearSolver::analyse(&ws.normal, options.ordering, options.factorisation, memory)?;
            Ok((ws, chol))
        };
        let (ws, mut chol) = match options.elimination {
            Elimination::Off => analyse(&[])?,
            Elimination::On => analyse(&eliminable)?,
            // Both analysed when the bound leaves elimination a chance; the cheaper is kept.
            Elimination::Auto => {
                let full = analyse(&[])?;
                if full.1.elimination_may_pay(&full.0.normal, &eliminable) {
                    let reduced = analyse(&eliminable)?;
                    match reduced.1 {
                        LinearSolver::Schur(_)
                            if reduced.1.cost_estimate() < full.1.cost_estimate() =>
                        {
                            reduced
                        }
                        _ => full,
                    }
                } else {
                    full
                }
            }
        };
        chol.set_threads(options.threads);
        chol.set_memory_limit(options.memory_limit_bytes);
        Ok(Self {
            ws,
            chol,
            gauge,
            symbolic_s: Some(start.elapsed().as_secs_f64()),
        })
    }

    /// Minimises over `values` (updated in place) on a graph of the structure the solver was
    /// built for; [`SolveError::StructureChanged`] otherwise.
    pub fn solve(
        &mut self,
        graph: &FactorGraph,
        values: &mut Values,
        options: &Options,
        on_iteration: &mut dyn FnMut(&IterationRecord) -> ControlFlow<()>,
    ) -> Result<Summary, SolveError> {
        options.validate()?;
        if !self.ws.matches(graph, values) {
            return Err(SolveError::StructureChanged);
        }
        let symbolic_s = self.symbolic_s.take().unwrap_or(0.0);
        let (ws, chol) = (&mut self.ws, &mut self.chol);
        ws.threads = options.threads;
        ws.dropped.fill(false);
        ws.refresh_kernels(graph);
        iterate(
            graph,
            values,
            options,
            on_iteration,
            ws,
            chol,
            Analysis {
                gauge: self.gauge.clone(),
                symbolic_s,
            },
        )
    }
}
