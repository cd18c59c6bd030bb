//! Gauss-Newton, Levenberg-Marquardt and Powell's dogleg over one workspace; the callback
//! that can stop a solve; options validated before any work.

use std::ops::ControlFlow;
use std::path::PathBuf;

use crate::common::{load, problem, relative_difference, shared_dataset};
use tether::factors::ResidualConvention;
use tether::solve::{
    Algorithm, IterationRecord, Options, OptionsError, SolveError, StopReason, optimize,
    optimize_with,
};

fn solve(
    path: &std::path::Path,
    convention: ResidualConvention,
    algorithm: Algorithm,
) -> (f64, usize, bool) {
    let mut p = problem(&load(path), convention);
    let options = Options {
        algorithm,
        ..Options::default()
    };
    let s = optimize(&p.graph, &mut p.values, &p.fixed, &options).unwrap();
    (s.final_chi2, s.iterations, s.converged)
}

fn shipped(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(rel)
}

#[test]
fn dogleg_reaches_the_gauss_newton_optimum_on_the_shipped_files() {
    for (file, convention) in [
        ("datasets/manhattan1000.g2o", ResidualConvention::G2o),
        ("datasets/sphere400.g2o", ResidualConvention::G2o),
        ("datasets/sphere400.g2o", ResidualConvention::Lie),
    ] {
        let path = shipped(file);
        let (gn, _, gn_converged) = solve(&path, convention, Algorithm::GaussNewton);
        let (dl, dl_iterations, dl_converged) = solve(&path, convention, Algorithm::Dogleg);
        assert!(gn_converged && dl_converged, "{file}");
        assert!(
            relative_difference(dl, gn) < 1e-8,
            "{file} {convention:?}: dogleg {dl} in {dl_iterations}, GN {gn}"
        );
    }
}

/// From the poor guesses where every method stops in a local minimum, the dogleg ends at
/// least as low as LM (MIT: 770.66 both; M3500b: 9973 against LM's 11794 after 100).
#[test]
fn dogleg_from_poor_guesses_ends_at_least_as_low_as_levenberg_marquardt() {
    for file in ["se-sync/MIT.g2o", "carlone/M3500b.g2o"] {
        let Some(path) = shared_dataset(file) else {
            return;
        };
        let (lm, _, _) = solve(
            &path,
            ResidualConvention::G2o,
            Algorithm::LevenbergMarquardt,
        );
        let (dl, _, _) = solve(&path, ResidualConvention::G2o, Algorithm::Dogleg);
        assert!(dl <= lm * (1.0 + 1e-6), "{file}: dogleg {dl}, LM {lm}");
    }
}

#[test]
fn dogleg_never_accepts_a_step_that_raises_the_cost() {
    let mut p = problem(
        &load(&shipped("datasets/manhattan1000.g2o")),
        ResidualConvention::G2o,
    );
    // A poor start: every heading disturbed.
    for (k, v) in p.values.variables_mut().iter_mut().enumerate() {
        if let tether::graph::Variable::Pose2(x) = v {
            *x = tether::geometry::SE2::new(x.t.x, x.t.y, x.theta + 0.3 * (k as f64 * 1.3).sin());
        }
    }
    let options = Options {
        algorithm: Algorithm::Dogleg,
        initial_trust_radius: 1.0,
        ..Options::default()
    };
    let mut records: Vec<IterationRecord> = Vec::new();
    let s = optimize_with(&p.graph, &mut p.values, &p.fixed, &options, &mut |r| {
        records.push(r.clone());
        ControlFlow::Continue(())
    })
    .unwrap();
    let mut last = s.initial_chi2;
    for r in &records {
        assert!(r.chi2 <= last && r.trust_radius.is_some() && r.lambda.is_none());
        last = r.chi2;
    }
    assert!(
        records
            .iter()
            .any(|r| r.trust_radius != records[0].trust_radius)
    );
    assert!(s.final_chi2 < 0.01 * s.initial_chi2, "{s}");
}

#[test]
fn the_callback_stops_a_solve_and_keeps_its_progress() {
    let path = shipped("datasets/manhattan1000.g2o");
    let mut p = problem(&load(&path), ResidualConvention::G2o);
    let mut seen = 0;
    let s = optimize_with(
        &p.graph,
        &mut p.values,
        &p.fixed,
        &Options::default(),
        &mut |_| {
            seen += 1;
            if seen == 2 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        },
    )
    .unwrap();
    assert_eq!(
        (s.iterations, s.stop_reason),
        (2, StopReason::UserRequested)
    );
    assert!(!s.converged);
    // The values are those after the second step, whose chi2 the summary reports.
    assert_eq!(p.graph.chi2(&p.values).unwrap(), s.final_chi2);
    assert!(s.final_chi2 < s.initial_chi2);
}

#[test]
fn invalid_options_are_refused_before_any_work() {
    let mut p = problem(
        &load(&shipped("datasets/manhattan1000.g2o")),
        ResidualConvention::G2o,
    );
    let before = p.values.variables().to_vec();
    for (options, expected) in [
        (
            Options {
                max_iterations: 0,
                ..Options::default()
            },
            OptionsError::NoIterations,
        ),
        (
            Options {
                function_tolerance: -1e-6,
                ..Options::default()
            },
            OptionsError::OutOfRange {
                name: "function_tolerance",
                bound: "≥ 0",
                value: -1e-6,
            },
        ),
        (
            Options {
                step_tolerance: f64::NAN,
                ..Options::default()
            },
            OptionsError::OutOfRange {
                name: "step_tolerance",
                bound: "≥ 0",
                value: f64::NAN,
            },
        ),
        (
            Options {
                initial_trust_radius: 0.0,
                ..Options::default()
            },
            OptionsError::OutOfRange {
                name: "initial_trust_radius",
                bound: "> 0",
                value: 0.0,
            },
        ),
        (
            Options {
                time_limit_s: Some(-1.0),
                ..Options::default()
            },
            OptionsError::OutOfRange {
                name: "time_limit_s",
                bound: "> 0",
                value: -1.0,
            },
        ),
        (
            Options {
                retry_lambda: 1e20,
                ..Options::default()
            },
            OptionsError::RetryAboveMaximum {
                retry: 1e20,
                max: 1e16,
            },
        ),
    ] {
        let err = optimize(&p.graph, &mut p.values, &p.fixed, &options).unwrap_err();
        match err {
            SolveError::InvalidOptions(e) => {
                // NaN compares unequal: compare the messages.
                assert_eq!(e.to_string(), expected.to_string());
            }
            other => panic!("expected invalid options, got {other}"),
        }
        assert_eq!(p.values.variables(), before.as_slice());
    }
}
