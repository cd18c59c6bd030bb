//! `pipeline::optimize`, the recipe the CLI runs, from a library user's side: it reaches the
//! optimum where the low-level solve from the file's values does not, and refuses bad input
//! with typed errors.

use nalgebra::{Matrix2, Rotation2, Vector2};
use tether::factors::{BetweenSE2, PositionPriorSE2, ResidualConvention};
use tether::geometry::SE2;
use tether::graph::Key;
use tether::init::Initialisation;
use tether::io::{self, LoadOptions};
use tether::pipeline;
use tether::pipeline::{PipelineError, PipelineOptions, optimize};
use tether::solve::{Options, OptionsError, SolveError};

use crate::common::{relative_difference, shared_dataset};

/// M3500 (the noisy odometry start) with 35 position priors that put the map in a frame turned
/// by 2.5 rad and shifted: the priors are the batch optimum's positions mapped into that frame,
/// so the optimum with them is the rotated batch optimum at the same edge cost.
#[test]
fn the_pipeline_reaches_the_optimum_of_m3500_with_rotated_position_priors_from_the_file_values() {
    let Some(path) = shared_dataset("carlone/input_M3500_g2o.g2o") else {
        return;
    };
    let (dataset, report) = io::load(&path, &LoadOptions::default()).unwrap();
    let mut plain = pipeline::build_problem(&dataset, ResidualConvention::G2o).unwrap();
    let reference = optimize(&dataset, &report, &mut plain, &PipelineOptions::default()).unwrap();
    assert!(reference.summary.converged);

    let turn = Rotation2::new(2.5);
    let shift = Vector2::new(40.0, -25.0);
    let mut problem = pipeline::build_problem(&dataset, ResidualConvention::G2o).unwrap();
    let keys: Vec<Key> = plain.values.keys().to_vec();
    for &key in keys.iter().step_by(100) {
        let optimum = plain.values.get(key).unwrap().as_pose2().unwrap().t;
        let information = Matrix2::identity() * 100.0;
        let prior = PositionPriorSE2::new(key, turn * optimum + shift, information);
        problem.graph.add(prior).unwrap();
    }
    assert_eq!(problem.graph.len(), dataset.edges.len() + 35);

    let outcome = optimize(&dataset, &report, &mut problem, &PipelineOptions::default()).unwrap();
    assert_ne!(outcome.initialised.chosen, Initialisation::None);
    assert!(outcome.summary.converged, "{}", outcome.summary);
    // Same edge cost as the batch optimum (the priors cost nothing there) ...
    let edges = outcome.objectives.chi2_g2o;
    assert!(
        relative_difference(edges, reference.final_chi2) < 1e-6,
        "{edges} against {}",
        reference.final_chi2
    );
    assert!(relative_difference(outcome.final_chi2, reference.final_chi2) < 1e-6);
    // ... and every pose is the optimum's in the priors' frame.
    for &key in &keys {
        let a = problem.values.get(key).unwrap().as_pose2().unwrap().t;
        let b = plain.values.get(key).unwrap().as_pose2().unwrap().t;
        assert!(
            (a - (turn * b + shift)).norm() < 1e-4,
            "{key}: {a} against {b}"
        );
    }
}

#[test]
fn the_pipeline_refuses_an_empty_graph_a_missing_variable_and_invalid_options() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/manhattan1000.g2o");
    let (dataset, report) = io::load(&path, &LoadOptions::default()).unwrap();
    let build = || pipeline::build_problem(&dataset, ResidualConvention::G2o).unwrap();

    let mut empty = build();
    empty.graph = tether::graph::FactorGraph::new();
    let err = optimize(&dataset, &report, &mut empty, &PipelineOptions::default()).unwrap_err();
    assert!(matches!(err, PipelineError::EmptyGraph), "{err}");

    let mut missing = build();
    let step = SE2::new(1.0, 0.0, 0.0);
    let info = nalgebra::Matrix3::identity();
    let conv = ResidualConvention::G2o;
    missing
        .graph
        .add(BetweenSE2::new(Key(0), Key(99_999), step, info, conv))
        .unwrap();
    let values = missing.values.clone();
    let none = PipelineOptions {
        init: Initialisation::None,
        ..PipelineOptions::default()
    };
    let err = optimize(&dataset, &report, &mut missing, &none).unwrap_err();
    assert!(
        matches!(
            err,
            PipelineError::Solve(SolveError::MissingVariable {
                key: Key(99_999),
                ..
            })
        ),
        "{err}"
    );
    assert_eq!(missing.values.len(), values.len());

    let mut problem = build();
    let invalid = PipelineOptions {
        solve: Options {
            max_iterations: 0,
            ..Options::default()
        },
        ..PipelineOptions::default()
    };
    let before = problem.values.clone();
    let err = optimize(&dataset, &report, &mut problem, &invalid).unwrap_err();
    assert!(
        matches!(err, PipelineError::Options(OptionsError::NoIterations)),
        "{err}"
    );
    // Refused before any work: the values are the file's.
    for key in before.keys() {
        assert_eq!(before.get(*key), problem.values.get(*key));
    }
    let err = optimize(
        &dataset,
        &report,
        &mut problem,
        &PipelineOptions {
            repeat: 0,
            ..PipelineOptions::default()
        },
    )
    .unwrap_err();
    assert!(matches!(err, PipelineError::NoRepeat), "{err}");
}
