//! Running a localiser over the steps of a run, and scoring it against the truth.

use std::borrow::Borrow;
use std::time::Instant;

use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

use super::Localizer;
use crate::eval::pose_nees;
use crate::filter::{FilterStep, Motion, observations};
use crate::geometry::{SE2, wrap_angle};

/// What a localiser produced over a run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LocalizationTrace {
    /// The estimate before the first step, then after every step.
    pub poses: Vec<SE2>,
    /// Their covariances.
    pub covariances: Vec<Matrix3<f64>>,
    /// The belief's size after every step (hypotheses, particles, cells with mass).
    pub belief_sizes: Vec<usize>,
    /// The probability of the most probable hypothesis after every step (beliefs of discrete
    /// hypotheses; empty otherwise).
    pub best_probabilities: Vec<f64>,
    /// The belief at a few instants: (step, weighted poses), for the plots.
    pub snapshots: Vec<(usize, Vec<(SE2, f64)>)>,
    /// Seconds per step (motion and correction).
    pub step_times: Vec<f64>,
    /// The steps after which the belief had collapsed and was re-initialised.
    pub recoveries: Vec<usize>,
}

/// How many belief snapshots a trace keeps.
const SNAPSHOTS: usize = 4;

/// Runs `localizer` over `steps`, with the landmark ids given to it when `known`.
pub fn localize(
    localizer: &mut dyn Localizer,
    steps: &[FilterStep],
    known: bool,
) -> LocalizationTrace {
    localize_scans(
        localizer,
        steps
            .iter()
            .map(|step| (&step.motion, step.scan.then(|| observations(step, known)))),
    )
}

/// Runs `localizer` over steps of a motion and, where the sensor reported, a scan.
pub fn localize_scans<'a, Z: ?Sized, S: Borrow<Z>>(
    localizer: &mut dyn Localizer<Z>,
    steps: impl ExactSizeIterator<Item = (&'a Motion, Option<S>)>,
) -> LocalizationTrace {
    let (pose, cov) = localizer.estimate();
    let mut trace = LocalizationTrace {
        poses: vec![pose],
        covariances: vec![cov],
        belief_sizes: vec![localizer.belief_size()],
        best_probabilities: Vec::new(),
        snapshots: Vec::new(),
        step_times: Vec::with_capacity(steps.len()),
        recoveries: Vec::new(),
    };
    let every = steps.len().div_ceil(SNAPSHOTS).max(1);
    for (k, (motion, scan)) in steps.enumerate() {
        let t0 = Instant::now();
        localizer.predict(motion);
        if let Some(scan) = &scan {
            localizer.correct(scan.borrow());
        }
        trace.step_times.push(t0.elapsed().as_secs_f64());
        let (pose, cov) = localizer.estimate();
        trace.poses.push(pose);
        trace.covariances.push(cov);
        trace.belief_sizes.push(localizer.belief_size());
        let recovered = localizer.recoveries();
        if recovered > trace.recoveries.len() {
            trace.recoveries.resize(recovered, k + 1);
        }
        if let Some(best) = localizer.best_probability() {
            trace.best_probabilities.push(best);
        }
        if k == 0 || (k + 1) % every == 0 {
            trace.snapshots.push((k + 1, localizer.hypotheses()));
        }
    }
    trace
}

/// When an estimate counts as localised.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tolerance {
    /// Largest position error (m).
    pub position: f64,
    /// Largest heading error (rad).
    pub heading: f64,
}

impl Default for Tolerance {
    /// 0.3 m and 10°.
    fn default() -> Self {
        Self {
            position: 0.3,
            heading: 10f64.to_radians(),
        }
    }
}

/// A localisation run scored against the truth.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LocalizationScore {
    /// Position error after every step, the start first.
    pub position_errors: Vec<f64>,
    /// Heading error after every step (absolute, wrapped).
    pub heading_errors: Vec<f64>,
    /// At the last step.
    pub final_position_error_m: f64,
    /// At the last step.
    pub final_heading_error_rad: f64,
    /// The first step from which the estimate stays within the tolerance to the end; `None`
    /// when it is outside at the end.
    pub converged_at_step: Option<usize>,
    /// The time-averaged pose NEES from the step of convergence on (all steps when it never
    /// converged), where it is defined.
    pub average_nees: Option<f64>,
    /// The tolerance `converged_at_step` uses.
    pub tolerance: Tolerance,
}

/// Scores `trace` against `truth` (one pose per trace entry).
pub fn score_localization(
    trace: &LocalizationTrace,
    truth: &[SE2],
    tolerance: Tolerance,
) -> LocalizationScore {
    let (position_errors, heading_errors): (Vec<f64>, Vec<f64>) = trace
        .poses
        .iter()
        .zip(truth)
        .map(|(e, t)| ((e.t - t.t).norm(), wrap_angle(e.theta - t.theta).abs()))
        .unzip();
    let inside = |k: usize| {
        position_errors[k] <= tolerance.position && heading_errors[k] <= tolerance.heading
    };
    let n = position_errors.len();
    let converged_at_step = match (0..n).rev().find(|&k| !inside(k)) {
        None => Some(0),
        Some(last_outside) if last_outside + 1 < n => Some(last_outside + 1),
        Some(_) => None,
    };
    // NEES where the belief is one mode around the truth: from convergence on (a global
    // localisation's spread before it says nothing about consistency).
    let from = converged_at_step.unwrap_or(0).max(1);
    let nees: Vec<f64> = trace
        .poses
        .iter()
        .zip(&trace.covariances)
        .zip(truth)
        .skip(from)
        .filter_map(|((e, c), t)| pose_nees(e, c, t))
        .collect();
    LocalizationScore {
        final_position_error_m: position_errors.last().copied().unwrap_or(f64::NAN),
        final_heading_error_rad: heading_errors.last().copied().unwrap_or(f64::NAN),
        position_errors,
        heading_errors,
        converged_at_step,
        average_nees: (!nees.is_empty()).then(|| nees.iter().sum::<f64>() / nees.len() as f64),
        tolerance,
    }
}
