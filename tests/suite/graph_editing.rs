//! The editable graph: factor ids, removal, per-factor and per-type kernels, per-factor errors.

use std::path::PathBuf;

use crate::common::{load, problem};
use nalgebra::Matrix3;
use tether::factors::{BetweenSE2, ResidualConvention};
use tether::geometry::SE2;
use tether::graph::{FactorId, GraphError, Key, RobustKernel};
use tether::io::{self, Dataset};
use tether::solve::{Options, SolveError, optimize};

fn manhattan() -> Dataset {
    load(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("datasets/manhattan1000.g2o"))
}

#[test]
fn removing_a_factor_gives_the_optimum_of_the_graph_built_without_it() {
    let dataset = manhattan();
    let mut edited = problem(&dataset, ResidualConvention::G2o);
    // Take out three loop closures, and compare with the file without those edges.
    let removed: Vec<usize> = [3usize, 40, 200]
        .iter()
        .map(|&k| {
            let id = edited.loop_closures[k];
            edited.edge_factors.iter().position(|&e| e == id).unwrap()
        })
        .collect();
    for &e in &removed {
        edited.graph.remove(edited.edge_factors[e]).unwrap();
    }
    let mut without = dataset.clone();
    for &e in removed.iter().rev() {
        without.edges.remove(e);
    }
    let mut reference = problem(&without, ResidualConvention::G2o);
    assert_eq!(edited.graph.len(), reference.graph.len());
    let options = Options::default();
    let a = optimize(&edited.graph, &mut edited.values, &edited.fixed, &options).unwrap();
    let b = optimize(
        &reference.graph,
        &mut reference.values,
        &reference.fixed,
        &options,
    )
    .unwrap();
    assert_eq!(a.final_chi2, b.final_chi2);
    assert_eq!(a.iterations, b.iterations);
    assert_eq!(edited.values.variables(), reference.values.variables());
    let full = optimize(
        &problem(&dataset, ResidualConvention::G2o).graph,
        &mut problem(&dataset, ResidualConvention::G2o).values,
        &[],
        &options,
    )
    .unwrap();
    assert_ne!(
        full.final_chi2, a.final_chi2,
        "the removal changed the problem"
    );
}

#[test]
fn removing_an_unknown_or_removed_factor_is_an_error_and_changes_nothing() {
    let mut p = problem(&manhattan(), ResidualConvention::G2o);
    let (len, chi2) = (p.graph.len(), p.graph.chi2(&p.values).unwrap());
    let id = p.loop_closures[10];
    let errors = p.graph.factor_errors(&p.values).unwrap();
    let error = errors.iter().find(|e| e.id == id).unwrap().squared_error;
    assert!(error > 0.0);
    p.graph.remove(id).unwrap();
    assert_eq!(p.graph.remove(id), Err(GraphError::UnknownFactor(id)));
    let never = FactorId(u64::MAX);
    assert_eq!(p.graph.remove(never), Err(GraphError::UnknownFactor(never)));
    assert_eq!(p.graph.len(), len - 1);
    assert!(!p.graph.contains(id) && p.graph.get(id).is_none());
    let after = p.graph.chi2(&p.values).unwrap();
    assert!(
        (after - (chi2 - error)).abs() <= 1e-9 * chi2,
        "{after} vs {chi2} - {error}"
    );
}

#[test]
fn a_variable_is_removed_with_the_factors_that_use_it() {
    let mut p = problem(&manhattan(), ResidualConvention::G2o);
    let key = Key(999);
    let users = p
        .graph
        .iter()
        .filter(|(_, f)| f.keys().contains(&key))
        .count();
    assert!(users > 0);
    let removed = p.graph.remove_variable(&mut p.values, key).unwrap();
    assert_eq!(removed.len(), users);
    assert!(!p.values.contains(key));
    assert!(p.graph.factors().all(|f| !f.keys().contains(&key)));
    // The other variables keep their values and lookups.
    assert!(p.values.get(Key(998)).is_some() && p.values.index_of(Key(0)) == Some(0));
    optimize(&p.graph, &mut p.values, &p.fixed, &Options::default()).unwrap();
    assert_eq!(
        p.graph.remove_variable(&mut p.values, key),
        Err(GraphError::UnknownVariable(key))
    );
}

#[test]
fn a_factor_on_a_key_without_value_is_an_error_naming_the_key() {
    let mut p = problem(&manhattan(), ResidualConvention::G2o);
    p.graph
        .add(BetweenSE2::new(
            Key(0),
            Key(5000),
            SE2::identity(),
            Matrix3::identity(),
            ResidualConvention::G2o,
        ))
        .unwrap();
    let err = optimize(&p.graph, &mut p.values, &p.fixed, &Options::default()).unwrap_err();
    assert!(matches!(
        err,
        SolveError::MissingVariable { key: Key(5000), .. }
    ));
    assert!(err.to_string().contains("variable 5000"), "{err}");
}

#[test]
fn kernels_per_factor_win_over_per_type_settings_that_also_cover_later_factors() {
    let mut p = problem(&manhattan(), ResidualConvention::G2o);
    let dcs = RobustKernel::Dcs(1.0);
    let huber = RobustKernel::Huber(1.0);
    // A type setting made before any factor of that type exists still applies to it.
    let mut graph = tether::graph::FactorGraph::new();
    assert!(!graph.set_robust_kernel::<BetweenSE2>(Some(huber)));
    let id = graph
        .add(BetweenSE2::new(
            Key(0),
            Key(1),
            SE2::identity(),
            Matrix3::identity(),
            ResidualConvention::G2o,
        ))
        .unwrap();
    assert_eq!(graph.robust_kernel_of(id), Ok(Some(huber)));
    // On the file: DCS on the loop closures only, odometry untouched.
    for &id in &p.loop_closures {
        p.graph.set_factor_kernel(id, Some(dcs)).unwrap();
    }
    p.graph.set_robust_kernel_by_name("BetweenSE2", Some(huber));
    let odometry = p
        .edge_factors
        .iter()
        .find(|id| !p.loop_closures.contains(id))
        .copied()
        .unwrap();
    assert_eq!(p.graph.robust_kernel_of(odometry), Ok(Some(huber)));
    assert_eq!(p.graph.robust_kernel_of(p.loop_closures[0]), Ok(Some(dcs)));
    p.graph.set_robust_kernel_all(None);
    assert_eq!(p.graph.robust_kernel_of(odometry), Ok(None));
    assert_eq!(p.graph.robust_kernel_of(p.loop_closures[0]), Ok(Some(dcs)));
}

/// With DCS on the loop closures only, the false closures injected into the file end with
/// small weights and the true ones near 1; the per-factor errors add up to the chi2.
#[test]
fn factor_errors_report_the_weights_of_a_robust_solve() {
    let mut dataset = manhattan();
    let clean_edges = dataset.edges.len();
    let added = tether::sim::add_false_loop_closures(&mut dataset, 0.02, 7);
    assert!(added > 10);
    let mut p = problem(&dataset, ResidualConvention::G2o);
    for &id in &p.loop_closures {
        p.graph
            .set_factor_kernel(id, Some(RobustKernel::Dcs(1.0)))
            .unwrap();
    }
    let s = optimize(&p.graph, &mut p.values, &p.fixed, &Options::default()).unwrap();
    let errors = p.graph.factor_errors(&p.values).unwrap();
    assert_eq!(errors.len(), p.graph.len());
    let total: f64 = errors.iter().map(|e| e.squared_error).sum();
    assert!((total - s.final_chi2).abs() <= 1e-9 * s.final_chi2);
    let weight_of = |id: FactorId| errors.iter().find(|e| e.id == id).unwrap().weight;
    let false_ids = &p.edge_factors[clean_edges..];
    let rejected = false_ids.iter().filter(|&&id| weight_of(id) < 0.1).count();
    assert_eq!(rejected, added, "every false closure down-weighted");
    // And the estimate stays near the clean graph's optimum, unlike least squares.
    let mut clean = problem(&manhattan(), ResidualConvention::G2o);
    optimize(
        &clean.graph,
        &mut clean.values,
        &clean.fixed,
        &Options::default(),
    )
    .unwrap();
    let distance = |values: &tether::graph::Values| {
        clean
            .values
            .iter()
            .map(|(k, v)| {
                (v.as_pose2().unwrap().t - values.get(k).unwrap().as_pose2().unwrap().t).norm()
            })
            .fold(0.0f64, f64::max)
    };
    let mut plain = problem(&dataset, ResidualConvention::G2o);
    optimize(
        &plain.graph,
        &mut plain.values,
        &plain.fixed,
        &Options::default(),
    )
    .unwrap();
    let (robust, least_squares) = (distance(&p.values), distance(&plain.values));
    assert!(
        robust < 0.1 * least_squares,
        "{robust} m from the clean optimum, least squares {least_squares} m"
    );
    assert!(errors.iter().all(|e| e.kind == "BetweenSE2"));
}

/// A graph built from a file and written back through its factors' records is the file: in
/// 2D the same text as writing the file model itself, byte for byte; in 3D (quaternions are
/// normalised when the graph is built) a file with the same objective.
#[test]
fn a_graph_built_in_code_is_written_through_its_factors_records() {
    let text = |d: &Dataset| {
        let mut out = Vec::new();
        io::write_dataset(&mut out, d, None, io::Format::G2o).unwrap();
        String::from_utf8(out).unwrap()
    };
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let dataset = load(&root.join("datasets/manhattan1000.g2o"));
    let p = problem(&dataset, ResidualConvention::G2o);
    let written = text(&io::graph_dataset(&p.graph, &p.values).unwrap());
    assert!(written == text(&dataset), "2D text differs");
    let dataset = load(&root.join("datasets/sphere400.g2o"));
    let p = problem(&dataset, ResidualConvention::G2o);
    let written = text(&io::graph_dataset(&p.graph, &p.values).unwrap());
    let (back, _) = io::parse(
        &written,
        std::path::Path::new("back.g2o"),
        &Default::default(),
    )
    .unwrap();
    let q = problem(&back, ResidualConvention::G2o);
    let (a, b) = (
        p.graph.chi2(&p.values).unwrap(),
        q.graph.chi2(&q.values).unwrap(),
    );
    assert!((a - b).abs() <= 1e-12 * a, "{a} vs {b}");
    assert_eq!(
        (back.vertices.len(), back.edges.len()),
        (dataset.vertices.len(), dataset.edges.len())
    );
}

/// A user factor without a record is named, and nothing is written.
#[test]
fn a_graph_with_factors_that_have_no_record_is_refused_by_type() {
    struct Gps([f64; 2]);
    impl tether::graph::AutoDiffResidual for Gps {
        const DIM: usize = 2;
        fn evaluate<T: tether::graph::Real>(&self, x: &[&[T]], r: &mut [T]) {
            r[0] = x[0][0] - self.0[0];
            r[1] = x[0][1] - self.0[1];
        }
    }
    let mut p = problem(&manhattan(), ResidualConvention::G2o);
    for k in [3u64, 30] {
        p.graph
            .add(tether::graph::Measured::new(
                Gps([1.0, 2.0]),
                [Key(k)],
                &[1.0, 0.0, 0.0, 1.0],
            ))
            .unwrap();
    }
    let path = std::env::temp_dir().join(format!("tether-unwritable-{}.g2o", std::process::id()));
    let err = io::save_graph(&path, &p.graph, &p.values).unwrap_err();
    assert!(
        matches!(&err, io::SaveGraphError::NotWritable { count: 2, types } if types == &["Gps"]),
        "{err}"
    );
    assert!(err.to_string().contains("Gps") && !path.exists());
}

/// A graph refuses a factor whose information is not finite, symmetric and positive definite,
/// names the problem, and is left exactly as it was.
#[test]
fn an_invalid_information_matrix_is_refused_and_the_graph_is_unchanged() {
    use tether::graph::{FactorGraph, InformationProblem};
    let z = SE2::new(1.0, 0.0, 0.1);
    let between =
        |info: Matrix3<f64>| BetweenSE2::new(Key(0), Key(1), z, info, ResidualConvention::G2o);
    let mut graph = FactorGraph::new();
    let kept = graph.add(between(Matrix3::identity())).unwrap();
    let before = format!("{:?}", graph.ids().collect::<Vec<_>>());
    let mut asymmetric = Matrix3::identity();
    asymmetric[(0, 1)] = 0.5;
    let mut not_a_number = Matrix3::identity();
    not_a_number[(2, 1)] = f64::NAN;
    let cases = [
        (
            Matrix3::from_diagonal(&[100.0, 100.0, -1.0].into()),
            InformationProblem::NotPositiveDefinite { pivot: 2 },
        ),
        (
            // Semidefinite: the heading costs nothing.
            Matrix3::from_diagonal(&[1.0, 1.0, 0.0].into()),
            InformationProblem::NotPositiveDefinite { pivot: 2 },
        ),
        (Matrix3::zeros(), InformationProblem::Zero),
        (
            asymmetric,
            InformationProblem::Asymmetric { row: 1, col: 0 },
        ),
        (
            not_a_number,
            InformationProblem::NonFinite { row: 2, col: 1 },
        ),
    ];
    for (info, expected) in cases {
        match graph.add(between(info)) {
            Err(GraphError::InvalidInformation {
                factor_type,
                keys,
                problem,
            }) => {
                assert_eq!(problem, expected, "{info}");
                assert_eq!(keys, vec![Key(0), Key(1)]);
                assert!(!factor_type.is_empty());
            }
            other => panic!("{info} gave {other:?}"),
        }
        assert_eq!(graph.len(), 1);
        assert_eq!(format!("{:?}", graph.ids().collect::<Vec<_>>()), before);
    }
    assert!(graph.contains(kept));
}

/// Symbol keys name variables as GTSAM's do: a square of poses `x0..x3` with a loop closure
/// solves, the typed accessors read the answer, and errors name the variable as `x9`.
#[test]
fn symbol_keys_solve_print_and_read_back_typed() {
    use tether::graph::{FactorGraph, ValueError, Values, Variable};
    let x = |i| Key::symbol('x', i).unwrap();
    let conv = ResidualConvention::G2o;
    let info = Matrix3::identity() * 100.0;
    let step = SE2::new(1.0, 0.0, std::f64::consts::FRAC_PI_2);
    let mut graph = FactorGraph::new();
    let mut values = Values::new();
    let corners = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)];
    for i in 0..4 {
        let (cx, cy) = corners[i as usize];
        let heading = i as f64 * std::f64::consts::FRAC_PI_2 + 0.1;
        let (next, guess) = ((i + 1) % 4, SE2::new(cx + 0.1, cy - 0.05, heading));
        graph
            .add(BetweenSE2::new(x(i), x(next), step, info, conv))
            .unwrap();
        values.insert(x(i), Variable::Pose2(guess));
    }
    let summary = optimize(&graph, &mut values, &[x(0)], &Options::default()).unwrap();
    assert!(summary.final_chi2 < 1e-12, "{summary}");
    // x0 held, so x2 is two sides of the unit square away from it.
    let x0 = *values.pose2(x(0)).unwrap();
    let x2 = values.pose2(x(2)).unwrap();
    assert!((x0.between(x2).t - nalgebra::Vector2::new(1.0, 1.0)).norm() < 1e-6);
    assert!(matches!(
        values.point2(x(2)),
        Err(ValueError::WrongKind { .. })
    ));

    graph
        .add(BetweenSE2::new(x(3), x(9), step, info, conv))
        .unwrap();
    let err = optimize(&graph, &mut values, &[x(0)], &Options::default()).unwrap_err();
    assert!(matches!(err, SolveError::MissingVariable { .. }));
    assert!(err.to_string().contains("x9"), "{err}");
}
