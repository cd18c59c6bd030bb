//! The recipe the CLI, the tests and library users share, from a loaded graph to the answer:
//! [`optimize`] runs it whole; its steps are [`initialise`] (every `--init` choice), the
//! `--init auto` policy, the incremental initialisation it chooses for recorded landmark
//! graphs, and graduated non-convexity — all of which run the solver, so they live above
//! `io/` and `solve/`. Problem building lives here too: a file's [`Dataset`] becomes a
//! [`Problem`] ([`build_problem`], [`objectives`]), a log becomes a graph ([`log_to_graph`]),
//! and a file streams into the smoother ([`Replay`]); `io/` only reads and writes formats.

mod anchor;
mod fusion;
mod gate;
mod gnc;
mod incremental;
mod initialise;
mod log_graph;
mod optimize;
mod problem;
mod replay;

pub use anchor::align_to_absolute_positions;
pub use fusion::{
    FusionError, FusionOptions, FusionStats, InertialFusion, KeyframeEstimate, keyframe_keys,
};
pub use gate::{
    AdmittedKernel, ClosureGate, GateError, GateOptions, GateReport, innovation_distance,
};
pub use gnc::{GncError, GncLoss, GncOptions, GncSummary, graduated_non_convexity};
pub use incremental::{IncrementalError, IncrementalReport, incremental_initialisation};
pub use initialise::{InitialiseError, InitialiseOptions, Initialised, initialise};
pub use log_graph::{LogGraph, LogGraphOptions, log_to_graph};
pub use optimize::{Outcome, PipelineError, PipelineOptions, Stage, optimize, optimize_observed};
pub use problem::{
    Objectives, Problem, ProblemError, add_edge_factor, build_problem,
    initial_values_from_vertices, landmark_from_sighting, objectives, objectives_knowing,
    place_landmarks_at_first_sightings,
};
pub(crate) use problem::{SensorOffsets, se2_of, se3_of};
pub use replay::{Replay, ReplayError, ReplayStep, StepParts};

use crate::dataset::{Dataset, LoadReport};
use crate::graph::{Key, Values, Variable};
use crate::init::{InitError, Initialisation, RelativePose, chordal_initialisation_remembering};

/// What `--init auto` chose and why.
#[derive(Clone, Debug)]
pub struct AutoChoice {
    /// `None` (the file's values), `Chordal` or `Incremental`.
    pub chosen: Initialisation,
    /// One sentence for the summary.
    pub reason: String,
    /// The chordal start when it was chosen (computed to decide).
    pub values: Option<Values>,
}

/// `values` with the poses (and 2D landmarks) an initialiser `solved` put in place; the other
/// landmarks follow the moved poses from their first sightings.
pub fn with_initialised_poses(dataset: &Dataset, values: &Values, solved: &Values) -> Values {
    let mut merged = values.clone();
    for (key, value) in solved.iter() {
        merged.insert(key, *value);
    }
    // Landmarks the solve did not place (bearings, 3D points) follow their first sighting;
    // those it placed jointly with the poses keep its values.
    place_landmarks_at_first_sightings(dataset, &mut merged);
    for (key, value) in solved
        .iter()
        .filter(|(_, v)| matches!(v, Variable::Point2(_)))
    {
        merged.insert(key, *value);
    }
    merged
}

/// SE-Sync's chordal start of `problem` ([`chordal_initialisation_remembering`]), merged by
/// [`with_initialised_poses`] and, without `FIX`ed variables, moved onto the graph's absolute
/// positions ([`align_to_absolute_positions`]).
pub fn chordal_start(dataset: &Dataset, problem: &Problem) -> Result<Values, InitError> {
    let solved = chordal_initialisation_remembering(
        &problem.relative_poses,
        &problem.point_sightings,
        &problem.values,
        &problem.fixed,
        &problem.orderings,
    )?;
    let mut start = with_initialised_poses(dataset, &problem.values, &solved);
    // The relaxation holds the first pose; `FIX`ed variables already anchor the frame.
    if problem.fixed.is_empty() {
        align_to_absolute_positions(&problem.graph, &mut start);
    }
    Ok(start)
}

/// The largest angle (radians) by which a relative-pose measurement's rotation disagrees with
/// the values: `|θⱼ − θᵢ − θ̃ᵢⱼ|` wrapped in 2D, the angle of `R̃ᵢⱼᵀ Rᵢᵀ Rⱼ` in 3D. None
/// without relative poses between valued poses.
pub fn worst_rotation_residual(problem: &Problem) -> Option<f64> {
    problem
        .relative_poses
        .iter()
        .filter_map(|e| {
            let (from, to) = (problem.values.get(e.from)?, problem.values.get(e.to)?);
            match (from, to, &e.measurement) {
                (Variable::Pose2(a), Variable::Pose2(b), Variable::Pose2(z)) => {
                    Some(a.between(b).between(z).theta.abs())
                }
                (Variable::Pose3(a), Variable::Pose3(b), Variable::Pose3(z)) => {
                    Some(a.between(b).rotation.angle_to(&z.rotation))
                }
                _ => None,
            }
        })
        .reduce(f64::max)
}

/// Levenberg-Marquardt from `problem.values` for up to [`ODOMETRY_TRIAL_ITERATIONS`]: its
/// estimate when it converges to a cost the noise explains, else what went wrong.
fn odometry_trial(problem: &Problem, settings: &InitialiseOptions) -> Result<Values, String> {
    let mut values = problem.values.clone();
    let options = crate::solve::Options {
        algorithm: settings.algorithm,
        threads: settings.threads,
        max_iterations: ODOMETRY_TRIAL_ITERATIONS,
        ..Default::default()
    };
    // The ordering is remembered for the solve that follows.
    let summary = crate::solve::Solver::remembering(
        &problem.graph,
        &values,
        &problem.fixed,
        &options,
        Some(&problem.orderings),
    )
    .and_then(|mut solver| {
        solver.solve(&problem.graph, &mut values, &options, &mut |_| {
            std::ops::ControlFlow::Continue(())
        })
    })
    .map_err(|e| format!("the solve failed ({e})"))?;
    if !summary.converged {
        return Err(format!(
            "LM does not converge in {ODOMETRY_TRIAL_ITERATIONS} iterations"
        ));
    }
    let dof = degrees_of_freedom(problem, &summary.fixed);
    if likely_local_minimum(summary.final_cost, dof).is_some() {
        return Err(format!(
            "LM ends in a likely local minimum (cost {:.6e} over {dof} degrees of freedom)",
            summary.final_cost
        ));
    }
    Ok(values)
}

/// `cost / dof` when a final `cost` over `dof` degrees of freedom says "local minimum": above
/// 2 per degree of freedom and beyond the χ² 99.9 % quantile (or the noise models are too
/// tight).
pub fn likely_local_minimum(cost: f64, dof: usize) -> Option<f64> {
    let bound = crate::eval::chi_square_quantile(0.999, dof as f64);
    (dof > 0 && cost > 2.0 * dof as f64 && cost > bound).then(|| cost / dof as f64)
}

/// `Σ residual dimensions − Σ free variable dimensions`: the expected chi2 at the optimum
/// when the noise models are right.
pub fn degrees_of_freedom(problem: &Problem, fixed: &[Key]) -> usize {
    let residuals: usize = problem.graph.factors().map(|f| f.residual_dim()).sum();
    let free: usize = problem
        .values
        .iter()
        .filter(|(k, _)| !fixed.contains(k))
        .map(|(_, v)| v.dim())
        .sum();
    residuals.saturating_sub(free)
}

/// A starting chi2 at most this many times the degrees of freedom is already consistent with
/// the noise: `--init auto` keeps such a guess without computing the chordal one.
pub const GOOD_GUESS_CHI2_PER_DOF: f64 = 20.0;

/// A guess whose every relative-pose rotation residual is at most this (radians) is kept by
/// `--init auto` whatever its chi2. Local minima come from the rotations: with them fixed the
/// translations are linear least squares. Up to half a radian the geodesic and chordal
/// rotation costs (θ² and 2(1 − cos θ)) differ by at most 2.1 % and sin θ ≈ θ within 4.1 %, so a
/// Gauss-Newton step from the guess sees the landscape the chordal relaxation would start
/// it in. Measured: SE-Sync's CSAIL (0.11) and manhattan (0.41) odometry guesses reach the
/// optimum from the file's values; MIT (3.02), torus3D (3.14) and M3500b (3.14) do not.
pub const CONSISTENT_ROTATION_RESIDUAL: f64 = 0.5;

/// Levenberg-Marquardt iterations `--init auto` gives a landmark graph's odometry guess before
/// it grows the graph incrementally instead: a good guess converges in a few (4 on a simulated
/// 10⁴-step run), a poor one does not in 100 (Victoria Park).
pub const ODOMETRY_TRIAL_ITERATIONS: usize = 10;

/// `--init auto`: a landmark graph whose values came from odometry (no vertex lines, as
/// iSAM's files) is first solved from that guess for up to [`ODOMETRY_TRIAL_ITERATIONS`];
/// when that converges to a chi2 the noise explains (not a likely local minimum) its
/// estimate is the start, else the graph grows incrementally. A guess whose chi2 is within
/// [`GOOD_GUESS_CHI2_PER_DOF`] × its degrees of freedom, or whose rotations all agree with the
/// measurements to [`CONSISTENT_ROTATION_RESIDUAL`], is kept. Otherwise, when the loop
/// closures are suspect (`options.suspect_closures`, as under GNC, or a robust kernel on one of them),
/// the sequential odometry chain ([`Initialisation::Chain`]): the chordal relaxation is a
/// non-robust least squares that false closures corrupt, and a lower chi2 is no test when
/// some measurements are wrong. Else the chordal initialisation replaces the file's values
/// when it starts at a lower cost under the graph's own residual.
pub fn auto_initialisation(
    dataset: &Dataset,
    report: &LoadReport,
    problem: &Problem,
    options: &InitialiseOptions,
) -> AutoChoice {
    let suspect_closures = options.suspect_closures;
    let has_points = problem
        .values
        .iter()
        .any(|(_, v)| matches!(v, Variable::Point2(_) | Variable::Point3(_)));
    if has_points && report.vertices_from_odometry {
        return match odometry_trial(problem, options) {
            Ok(values) => AutoChoice {
                chosen: Initialisation::None,
                reason: "a landmark graph without vertex values whose odometry guess converges: solved from it".into(),
                values: Some(values),
            },
            Err(why) => AutoChoice {
                chosen: Initialisation::Incremental,
                reason: format!(
                    "a landmark graph without vertex values, {why} from its odometry guess: grown incrementally"
                ),
                values: None,
            },
        };
    }
    let file = problem.graph.chi2(&problem.values);
    let dof = degrees_of_freedom(problem, &problem.fixed).max(1) as f64;
    if let Some(f) = file
        .as_ref()
        .ok()
        .copied()
        .filter(|f| *f <= GOOD_GUESS_CHI2_PER_DOF * dof)
    {
        return AutoChoice {
            chosen: Initialisation::None,
            reason: format!(
                "the file's values are a good guess (chi2 {f:.6e}, {:.1}× the {dof} degrees of freedom)",
                f / dof
            ),
            values: None,
        };
    }
    if let Some(worst) =
        worst_rotation_residual(problem).filter(|&w| w <= CONSISTENT_ROTATION_RESIDUAL)
    {
        return AutoChoice {
            chosen: Initialisation::None,
            reason: format!(
                "the file's rotations agree with every measurement to {worst:.3} rad (at most {CONSISTENT_ROTATION_RESIDUAL}): only the translations are off, and they are a convex problem"
            ),
            values: None,
        };
    }
    let kernel_on_closures = problem
        .loop_closures
        .iter()
        .any(|&id| matches!(problem.graph.robust_kernel_of(id), Ok(Some(_))));
    let sequential = problem
        .relative_poses
        .iter()
        .any(RelativePose::is_sequential);
    if (suspect_closures || kernel_on_closures) && !problem.loop_closures.is_empty() && sequential {
        return AutoChoice {
            chosen: Initialisation::Chain,
            reason: format!(
                "the {} loop closures are suspect ({}): the sequential odometry chain, which none of them can corrupt",
                problem.loop_closures.len(),
                if kernel_on_closures {
                    "a robust kernel is on them"
                } else {
                    "GNC will weigh them"
                }
            ),
            values: None,
        };
    }
    let chordal = chordal_start(dataset, problem);
    match (file, chordal) {
        (Ok(f), Ok(values)) => match problem.graph.chi2(&values) {
            Ok(c) if c < f => AutoChoice {
                chosen: Initialisation::Chordal,
                reason: format!(
                    "the chordal initialisation starts lower (chi2 {c:.6e} against the file's {f:.6e})"
                ),
                values: Some(values),
            },
            Ok(c) => AutoChoice {
                chosen: Initialisation::None,
                reason: format!(
                    "the file's values start lower (chi2 {f:.6e} against chordal {c:.6e})"
                ),
                values: None,
            },
            Err(e) => AutoChoice {
                chosen: Initialisation::None,
                reason: format!("the chordal start cannot be evaluated ({e}): the file's values"),
                values: None,
            },
        },
        (_, Err(e)) => AutoChoice {
            chosen: Initialisation::None,
            reason: format!("no chordal initialisation ({e}): the file's values"),
            values: None,
        },
        (Err(e), Ok(values)) => AutoChoice {
            chosen: Initialisation::Chordal,
            reason: format!(
                "the file's values cannot be evaluated ({e}): the chordal initialisation"
            ),
            values: Some(values),
        },
    }
}
