//! The whole recipe, from a loaded problem to the answer: initialise (the `auto` policy by
//! default) → graduated non-convexity (optional) → solve → certify (optional) → objectives,
//! degrees of freedom and free directions. `tether optimize` is this function plus printing;
//! [`solve::optimize`](crate::solve::optimize) is its low-level solve step alone.

use std::ops::ControlFlow;
use std::time::Instant;

use thiserror::Error;

use super::{GncError, GncLoss, GncOptions, GncSummary, InitialiseError, Initialised};
use super::{InitialiseOptions, degrees_of_freedom, graduated_non_convexity, initialise};
use super::{Objectives, Problem, ProblemError, objectives_knowing};
use crate::certify::{Certificate, CertifyError, CertifyOptions, Staircase, StaircaseOptions};
use crate::dataset::{Dataset, LoadReport};
use crate::factors::ResidualConvention;
use crate::graph::FactorError;
use crate::init::Initialisation;
use crate::solve::{
    FreeDirection, IterationRecord, Options, OptionsError, SolveError, Solver, Summary,
    free_directions, optimize_with,
};

/// What [`optimize`] runs, each step's settings in one place.
#[derive(Clone, Debug)]
pub struct PipelineOptions {
    /// The initial guess: `Auto` (the default) keeps a consistent guess and otherwise starts
    /// from SE-Sync's chordal relaxation or grows a landmark graph incrementally.
    pub init: Initialisation,
    /// Settings of the incremental initialisation.
    pub initialise: InitialiseOptions,
    /// Graduated non-convexity over the loop closures before the solve (pose graphs); its final
    /// weights stay on the graph as kernels for the solve.
    pub gnc: Option<GncLoss>,
    /// The solve (and GNC's inner solves).
    pub solve: Options,
    /// Test the estimate for global optimality of SE-Sync's F; when the problem's convention
    /// is [`ResidualConvention::Chordal`] (which optimises F) a refuted estimate is replaced by the Riemannian
    /// staircase's certified one.
    pub certify: bool,
    /// Solve this many times from the same start and keep the fastest summary (the time of a
    /// warm process, as the peers' harnesses time their repeats); every solve ends at the same
    /// estimate. At least 1.
    pub repeat: usize,
}

impl Default for PipelineOptions {
    fn default() -> Self {
        PipelineOptions {
            init: Initialisation::Auto,
            initialise: InitialiseOptions::default(),
            gnc: None,
            solve: Options::default(),
            certify: false,
            repeat: 1,
        }
    }
}

/// A step of [`optimize_observed`], reported as it happens (for progress and logging).
#[derive(Debug)]
pub enum Stage<'a> {
    /// The initial guess is in place.
    Initialised {
        /// What ran.
        done: &'a Initialised,
        /// Its wall-clock time.
        seconds: f64,
    },
    /// Graduated non-convexity has weighted the loop closures.
    Gnc {
        /// Its outcome.
        summary: &'a GncSummary,
        /// Its wall-clock time.
        seconds: f64,
    },
    /// An iteration of the (first) solve ended; `ControlFlow::Break` stops the solve.
    Iteration(&'a IterationRecord),
    /// The solve ended (the fastest of the repeats).
    Solved(&'a Summary),
    /// SE-Sync's certificate of the solve's estimate.
    Certified(&'a Certificate),
    /// The staircase escaped from a refuted estimate; its certificate is the final one.
    Escaped(&'a Staircase),
}

/// The answer and how it was reached.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// What the initialisation did (`Auto` resolved, with its reason).
    pub initialised: Initialised,
    /// The initialisation's wall-clock time.
    pub init_s: f64,
    /// Graduated non-convexity's outcome, when it ran.
    pub gnc: Option<GncSummary>,
    /// The solve's summary (the fastest of the repeats).
    pub summary: Summary,
    /// The final certificate, when asked for.
    pub certificate: Option<Certificate>,
    /// The staircase, when the first certificate refuted the estimate and it escaped.
    pub staircase: Option<Staircase>,
    /// chi2 of the final estimate under the graph's residuals, without kernels (the robust
    /// objective is [`final_cost`](Self::final_cost)).
    pub final_chi2: f64,
    /// The dataset's objectives at the estimate (its edges only, without kernels).
    pub objectives: Objectives,
    /// `Σ residual dimensions − Σ free variable dimensions` ([`degrees_of_freedom`]).
    pub degrees_of_freedom: usize,
    /// Variables whose own information block is singular (directions no factor constrains).
    pub free_directions: Vec<FreeDirection>,
}

impl Outcome {
    /// The objective the solve minimised, at the estimate: `Σ ρ(rᵀ Ω r)` when robust kernels
    /// (or GNC's final weights) were on, else the chi2.
    pub fn final_cost(&self) -> f64 {
        if self.staircase.is_some() {
            self.final_chi2
        } else {
            self.summary.final_cost
        }
    }

    /// `final_cost / degrees_of_freedom` when it says "local minimum": above 2 and beyond the
    /// χ² 99.9 % quantile of the degrees of freedom (or the noise models are too tight).
    /// Judged on the robust cost, so that a run whose kernels rightly down-weighted its false
    /// measurements is not flagged for their residuals.
    pub fn likely_local_minimum(&self) -> Option<f64> {
        super::likely_local_minimum(self.final_cost(), self.degrees_of_freedom)
    }
}

/// Why [`optimize`] stopped without an answer.
#[derive(Debug, Error)]
pub enum PipelineError {
    /// The options are inconsistent (checked before any work).
    #[error("invalid options: {0}")]
    Options(#[from] OptionsError),
    /// `repeat` is 0.
    #[error("repeat: expected at least 1 solve, found 0")]
    NoRepeat,
    /// The graph has no factor: there is nothing to optimise.
    #[error("the graph has no factors: nothing to optimise")]
    EmptyGraph,
    /// The initialisation failed.
    #[error("initialisation: {0}")]
    Initialise(#[from] InitialiseError),
    /// Graduated non-convexity failed.
    #[error("graduated non-convexity: {0}")]
    Gnc(#[from] GncError),
    /// The solve failed (a factor on a variable without value, a non-finite residual, …).
    #[error(transparent)]
    Solve(#[from] SolveError),
    /// The certificate (or the staircase) could not be computed.
    #[error("certification: {0}")]
    Certify(#[from] CertifyError),
    /// A factor could not be evaluated at the estimate.
    #[error("cannot evaluate the estimate: {0}")]
    Evaluation(#[from] FactorError),
    /// The dataset's objectives could not be evaluated.
    #[error(transparent)]
    Objectives(#[from] ProblemError),
}

/// Runs the recipe on `problem` (built from `dataset`, with `report` from its loading):
/// `problem.values` become the estimate, and GNC's weights stay on `problem.graph`.
///
/// A poor guess is replaced as `tether optimize` replaces it (`Initialisation::Auto`); the
/// outcome says what ran and why, and whether the estimate looks like a local minimum.
///
/// ```
/// use tether::io;
/// use tether::pipeline::{self, PipelineOptions, optimize};
///
/// let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/manhattan1000.g2o");
/// let (dataset, report) = io::load(&path, &io::LoadOptions::default()).unwrap();
/// let mut problem = pipeline::build_problem(&dataset, Default::default()).unwrap();
/// let outcome = optimize(&dataset, &report, &mut problem, &PipelineOptions::default()).unwrap();
/// assert!(outcome.summary.converged);
/// assert!(outcome.likely_local_minimum().is_none());
/// ```
pub fn optimize(
    dataset: &Dataset,
    report: &LoadReport,
    problem: &mut Problem,
    options: &PipelineOptions,
) -> Result<Outcome, PipelineError> {
    optimize_observed(dataset, report, problem, options, &mut |_| {
        ControlFlow::Continue(())
    })
}

/// [`optimize`], reporting each [`Stage`] to `observe` as it ends.
pub fn optimize_observed(
    dataset: &Dataset,
    report: &LoadReport,
    problem: &mut Problem,
    options: &PipelineOptions,
    observe: &mut dyn FnMut(Stage<'_>) -> ControlFlow<()>,
) -> Result<Outcome, PipelineError> {
    options.solve.validate()?;
    if options.repeat == 0 {
        return Err(PipelineError::NoRepeat);
    }
    if problem.graph.is_empty() {
        return Err(PipelineError::EmptyGraph);
    }
    let t_init = Instant::now();
    let init_options = InitialiseOptions {
        suspect_closures: options.initialise.suspect_closures || options.gnc.is_some(),
        ..options.initialise.clone()
    };
    let initialised = initialise(dataset, report, problem, options.init, &init_options)?;
    let init_s = t_init.elapsed().as_secs_f64();
    let _ = observe(Stage::Initialised {
        done: &initialised,
        seconds: init_s,
    });
    let gnc = match options.gnc {
        Some(loss) => Some(run_gnc(dataset, problem, loss, &options.solve, observe)?),
        None => None,
    };
    let summary = solve_repeatedly(problem, options, observe)?;
    let _ = observe(Stage::Solved(&summary));
    let (certificate, staircase) = if options.certify {
        let chordal = problem.convention == ResidualConvention::Chordal;
        let (c, s) = certify_or_escape(problem, chordal, observe)?;
        (Some(c), s)
    } else {
        (None, None)
    };
    // The staircase replaces the estimate: the chi2 reported is the final estimate's.
    let final_chi2 = if staircase.is_some() {
        problem.graph.chi2(&problem.values)?
    } else {
        summary.final_chi2
    };
    // The solve's chi2 is the dataset's plain objective when the graph holds the dataset's
    // edges alone, without kernels, and none was dropped.
    let plain = problem.graph.len() == problem.edge_factors.len()
        && problem.graph.robust_kernels().all(|k| k.is_none())
        && summary.dropped.is_empty();
    let known = plain.then_some((problem.convention, final_chi2));
    let objectives = objectives_knowing(dataset, &problem.values, known)?;
    let degrees_of_freedom = degrees_of_freedom(problem, &summary.fixed);
    let free_directions = free_directions(&problem.graph, &problem.values, &summary.fixed)?;
    Ok(Outcome {
        initialised,
        init_s,
        gnc,
        summary,
        certificate,
        staircase,
        final_chi2,
        objectives,
        degrees_of_freedom,
        free_directions,
    })
}

/// Graduated non-convexity with `solve` as its inner solve.
fn run_gnc(
    dataset: &Dataset,
    problem: &mut Problem,
    loss: GncLoss,
    solve: &Options,
    observe: &mut dyn FnMut(Stage<'_>) -> ControlFlow<()>,
) -> Result<GncSummary, PipelineError> {
    let t0 = Instant::now();
    let options = GncOptions {
        loss,
        inner: solve.clone(),
        ..GncOptions::default()
    };
    let summary = graduated_non_convexity(dataset, problem, &options)?;
    let _ = observe(Stage::Gnc {
        summary: &summary,
        seconds: t0.elapsed().as_secs_f64(),
    });
    Ok(summary)
}

/// The solve, `options.repeat` times from the same start; the first takes its ordering from
/// the problem's [`Problem::orderings`] (chosen by the chordal initialisation, if it ran),
/// each repeat analyses the problem anew. The first reports its iterations, the fastest's
/// summary is kept.
fn solve_repeatedly(
    problem: &mut Problem,
    options: &PipelineOptions,
    observe: &mut dyn FnMut(Stage<'_>) -> ControlFlow<()>,
) -> Result<Summary, PipelineError> {
    let start = (options.repeat > 1).then(|| problem.values.clone());
    let mut summary = Solver::remembering(
        &problem.graph,
        &problem.values,
        &problem.fixed,
        &options.solve,
        Some(&problem.orderings),
    )?
    .solve(
        &problem.graph,
        &mut problem.values,
        &options.solve,
        &mut |r| observe(Stage::Iteration(r)),
    )?;
    for _ in 1..options.repeat {
        let mut values = start.clone().expect("kept for the repeats");
        let again = optimize_with(
            &problem.graph,
            &mut values,
            &problem.fixed,
            &options.solve,
            &mut |_| ControlFlow::Continue(()),
        )?;
        if again.total_s < summary.total_s {
            summary = again;
        }
    }
    Ok(summary)
}

/// SE-Sync's certificate of the estimate; when it refutes it and `escape` holds, the
/// Riemannian staircase replaces the estimate by its certified one.
fn certify_or_escape(
    problem: &mut Problem,
    escape: bool,
    observe: &mut dyn FnMut(Stage<'_>) -> ControlFlow<()>,
) -> Result<(Certificate, Option<Staircase>), PipelineError> {
    let options = CertifyOptions::default();
    let first = crate::certify::certify(
        &problem.relative_poses,
        &problem.point_sightings,
        &problem.values,
        &options,
    )?;
    let _ = observe(Stage::Certified(&first));
    if first.certified || !escape {
        return Ok((first, None));
    }
    let result = crate::certify::staircase(
        &problem.relative_poses,
        &problem.point_sightings,
        &problem.values,
        &StaircaseOptions {
            certify: options,
            ..StaircaseOptions::default()
        },
    )?;
    let _ = observe(Stage::Escaped(&result));
    problem.values = result.values.clone();
    let certificate = result.certificate.clone();
    let _ = observe(Stage::Certified(&certificate));
    Ok((certificate, Some(result)))
}
