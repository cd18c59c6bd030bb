//! Solver behaviour on generated graphs: both algorithms agree, LM never raises the cost,
//! fixed variables stay put, bad systems are reported rather than turned into NaN.

use std::path::Path;

use nalgebra::Matrix3;
use std::ops::ControlFlow;
use tether::factors::{BetweenSE2, ResidualConvention};
use tether::geometry::SE2;
use tether::graph::{FactorGraph, Key, Values, Variable};
use tether::io::{self, LoadOptions};
use tether::pipeline;
use tether::sim::{PoseGraphWorld, generate_pose_graph};

use tether::solve::{Algorithm, Options, SolveError, StopReason, optimize, optimize_with};

fn generated(world: PoseGraphWorld, poses: usize, conv: ResidualConvention) -> pipeline::Problem {
    pipeline::build_problem(&generate_pose_graph(world, poses, 3), conv).unwrap()
}

#[test]
fn gauss_newton_and_levenberg_marquardt_agree_in_2d_and_3d() {
    for (world, conv) in [
        (PoseGraphWorld::Manhattan, ResidualConvention::G2o),
        (PoseGraphWorld::Manhattan, ResidualConvention::Lie),
        (PoseGraphWorld::Sphere, ResidualConvention::G2o),
        (PoseGraphWorld::Sphere, ResidualConvention::Lie),
        (PoseGraphWorld::City3d, ResidualConvention::G2o),
        (PoseGraphWorld::City3d, ResidualConvention::Lie),
    ] {
        let p = generated(world, 300, conv);
        let mut results = Vec::new();
        for algorithm in [Algorithm::GaussNewton, Algorithm::LevenbergMarquardt] {
            let mut values = p.values.clone();
            let s = optimize(
                &p.graph,
                &mut values,
                &p.fixed,
                &Options {
                    algorithm,
                    ..Options::default()
                },
            )
            .unwrap();
            assert!(s.converged, "{world:?} {conv:?} {algorithm:?}: {s}");
            assert!(s.final_chi2 < s.initial_chi2);
            results.push((s.final_chi2, s.iterations));
        }
        let ((gn, gn_it), (lm, lm_it)) = (results[0], results[1]);
        assert!(
            (gn - lm).abs() <= 1e-6 * gn,
            "{world:?} {conv:?}: GN {gn} LM {lm}"
        );
        assert!(
            lm_it <= gn_it + 2,
            "{world:?} {conv:?}: LM {lm_it} GN {gn_it}"
        );
        // chi2 at the optimum is near its expectation, (residual rows − unknowns).
        let dof = (p.graph.factors().map(|f| f.residual_dim()).sum::<usize>()
            - (p.values.len() - 1) * p.values.variables()[0].dim()) as f64;
        if conv == ResidualConvention::G2o {
            assert!(
                (gn / dof - 1.0).abs() < 0.3,
                "{world:?}: chi2 {gn} for {dof} degrees of freedom"
            );
        }
    }
}

#[test]
fn levenberg_marquardt_never_accepts_a_step_that_raises_the_cost() {
    // A poor start: odometry angles badly corrupted.
    let mut p = generated(PoseGraphWorld::Manhattan, 200, ResidualConvention::G2o);
    for (k, v) in p.values.variables_mut().iter_mut().enumerate() {
        if let Variable::Pose2(x) = v {
            *x = SE2::new(
                x.t.x + 10.0 * (k as f64 * 0.3).cos(),
                x.t.y,
                x.theta + 3.0 * (k as f64 * 1.7).sin(),
            );
        }
    }
    let mut costs = Vec::new();
    let mut log = |r: &tether::solve::IterationRecord| {
        costs.push((r.chi2, r.accepted));
        ControlFlow::Continue(())
    };
    let s = optimize_with(
        &p.graph,
        &mut p.values,
        &p.fixed,
        &Options::default(),
        &mut log,
    )
    .unwrap();
    let mut last = s.initial_chi2;
    for (chi2, _) in &costs {
        assert!(*chi2 <= last, "cost rose from {last} to {chi2}");
        last = *chi2;
    }
    assert!(
        costs.iter().any(|(_, accepted)| !accepted),
        "this start should make LM reject some steps"
    );
    assert_eq!(s.final_chi2, last);
}

#[test]
fn fixed_vertices_stay_put_and_the_gauge_is_reported() {
    let mut p = generated(PoseGraphWorld::Manhattan, 100, ResidualConvention::G2o);
    let before = *p.values.get(Key(42)).unwrap();
    let s = optimize(&p.graph, &mut p.values, &[Key(42)], &Options::default()).unwrap();
    assert_eq!(*p.values.get(Key(42)).unwrap(), before);
    assert!(
        s.gauge_fixed.is_empty(),
        "a fixed vertex already fixes the gauge"
    );
    let s = optimize(&p.graph, &mut p.values.clone(), &[], &Options::default()).unwrap();
    assert_eq!(s.gauge_fixed, vec![Key(0)]);
}

fn two_pose_graph() -> (FactorGraph, Values) {
    let mut graph = FactorGraph::new();
    graph
        .add(BetweenSE2::new(
            Key(0),
            Key(1),
            SE2::new(1.0, 0.0, 0.0),
            Matrix3::identity(),
            ResidualConvention::G2o,
        ))
        .unwrap();
    let mut values = Values::new();
    values.insert(Key(0), Variable::Pose2(SE2::identity()));
    values.insert(Key(1), Variable::Pose2(SE2::new(0.5, 0.2, 0.1)));
    (graph, values)
}

#[test]
fn problems_that_cannot_be_solved_are_errors_not_nan() {
    // A factor naming a variable without a value.
    let (mut graph, mut values) = two_pose_graph();
    graph
        .add(BetweenSE2::new(
            Key(1),
            Key(9),
            SE2::identity(),
            Matrix3::identity(),
            ResidualConvention::G2o,
        ))
        .unwrap();
    assert!(matches!(
        optimize(&graph, &mut values, &[], &Options::default()),
        Err(SolveError::MissingVariable { key: Key(9), .. })
    ));
    // Everything fixed.
    let (graph, mut values) = two_pose_graph();
    assert!(matches!(
        optimize(&graph, &mut values, &[Key(0), Key(1)], &Options::default()),
        Err(SolveError::NothingToOptimise)
    ));
    // A variable of the wrong kind.
    let (graph, mut values) = two_pose_graph();
    values.insert(Key(1), Variable::Point2(nalgebra::Vector2::zeros()));
    let err = optimize(&graph, &mut values, &[], &Options::default()).unwrap_err();
    assert!(err.to_string().contains("must be a Pose2"), "{err}");
    // A rank-deficient system: pose 1 held by a position prior alone, its heading free (a
    // zero information matrix, the old way to build one, is now refused by `add`).
    let mut graph = FactorGraph::new();
    graph
        .add(tether::factors::PositionPriorSE2::new(
            Key(1),
            nalgebra::Vector2::new(1.0, 0.0),
            nalgebra::Matrix2::identity(),
        ))
        .unwrap();
    assert!(matches!(
        graph.add(BetweenSE2::new(
            Key(0),
            Key(1),
            SE2::new(1.0, 0.0, 0.0),
            Matrix3::zeros(),
            ResidualConvention::G2o,
        )),
        Err(tether::graph::GraphError::InvalidInformation { .. })
    ));
    let (_, mut values) = two_pose_graph();
    let gn = optimize(
        &graph,
        &mut values,
        &[Key(0)],
        &Options {
            algorithm: Algorithm::GaussNewton,
            ..Options::default()
        },
    );
    // The gauge pins the free heading instead of factoring a singular system.
    match gn {
        Ok(s) => assert!(s.pinned.len() == 1 && s.final_chi2 < 1e-20, "{s}"),
        Err(e) => panic!("{e}"),
    }
    assert!(values.variables().iter().all(|v| {
        v.as_pose2()
            .unwrap()
            .to_vector()
            .iter()
            .all(|c| c.is_finite())
    }));
}

#[test]
fn iteration_limit_is_honoured() {
    let mut p = generated(PoseGraphWorld::Manhattan, 200, ResidualConvention::G2o);
    let s = optimize(
        &p.graph,
        &mut p.values,
        &p.fixed,
        &Options {
            max_iterations: 2,
            ..Options::default()
        },
    )
    .unwrap();
    assert_eq!(s.iterations, 2);
    assert_eq!(s.stop_reason, StopReason::MaxIterations);
}

#[test]
fn shipped_datasets_optimise() {
    for file in ["datasets/manhattan1000.g2o", "datasets/sphere400.g2o"] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(file);
        let (d, _) = io::load(&path, &LoadOptions::default()).unwrap();
        let mut p = pipeline::build_problem(&d, ResidualConvention::G2o).unwrap();
        let s = optimize(&p.graph, &mut p.values, &p.fixed, &Options::default()).unwrap();
        let rows: usize = p.graph.factors().map(|f| f.residual_dim()).sum();
        let dof = (rows - s.unknowns) as f64;
        assert!(
            s.converged && (s.final_chi2 / dof - 1.0).abs() < 0.2,
            "{file}: chi2 {} for {dof} degrees of freedom: {s}",
            s.final_chi2
        );
    }
}

/// The block factorisation and faer's reach the same optimum in the same iterations: on the
/// shipped 2D and 3D pose graphs (uniform blocks) and on a 3D point-track graph (6- and
/// 3-dimensional blocks, the full system factored without elimination).
#[test]
fn block_and_faer_factorisations_agree() {
    use tether::linear::{Elimination, Factorisation};
    let mut problems: Vec<_> = ["datasets/manhattan1000.g2o", "datasets/sphere400.g2o"]
        .iter()
        .map(|file| {
            let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(file);
            let p = crate::common::problem(&crate::common::load(&path), ResidualConvention::G2o);
            (file.to_string(), p)
        })
        .collect();
    problems.push((
        "point tracks".to_string(),
        pipeline::build_problem(
            &tether::sim::generate_point_tracks(30, 600, 3, 1),
            ResidualConvention::G2o,
        )
        .unwrap(),
    ));
    for (name, p) in &problems {
        let solve = |factorisation| {
            let mut values = p.values.clone();
            let options = Options {
                factorisation,
                elimination: Elimination::Off,
                ..Options::default()
            };
            optimize(&p.graph, &mut values, &p.fixed, &options).unwrap()
        };
        let (blocks, faer) = (solve(Factorisation::Blocks), solve(Factorisation::Faer));
        assert!(blocks.blockwise_factor && !faer.blockwise_factor, "{name}");
        assert_eq!(blocks.iterations, faer.iterations, "{name}");
        assert!(
            crate::common::relative_difference(blocks.final_chi2, faer.final_chi2) < 1e-9,
            "{name}: {} against {}",
            blocks.final_chi2,
            faer.final_chi2
        );
    }
}

/// The selected inverse equals the dense inverse of H on small 2D and 3D graphs.
#[test]
fn marginal_covariances_match_the_dense_inverse() {
    for world in [PoseGraphWorld::Manhattan, PoseGraphWorld::Sphere] {
        let mut p = generated(world, 60, ResidualConvention::G2o);
        optimize(&p.graph, &mut p.values, &p.fixed, &Options::default()).unwrap();
        let keys: Vec<Key> = p
            .values
            .keys()
            .iter()
            .copied()
            .filter(|k| k.0 != 0)
            .collect();
        let marginals =
            tether::solve::marginal_covariances(&p.graph, &p.values, &p.fixed, &keys).unwrap();
        // Dense reference: H from the same factors by finite assembly of JᵀΩJ, fixed vertex 0 removed.
        let d = p.values.variables()[0].dim();
        let n = (p.values.len() - 1) * d;
        let mut h = nalgebra::DMatrix::<f64>::zeros(n, n);
        let mut vars = Vec::new();
        for f in p.graph.factors() {
            vars.clear();
            vars.extend(f.keys().iter().map(|k| *p.values.get(*k).unwrap()));
            let rows = f.residual_dim();
            let cols = vars.len() * d;
            let (mut r, mut j) = (vec![0.0; rows], vec![0.0; rows * cols]);
            f.linearize(&vars, &mut r, &mut j).unwrap();
            let jm = nalgebra::DMatrix::from_column_slice(rows, cols, &j);
            let omega = nalgebra::DMatrix::from_column_slice(rows, rows, f.information());
            let local = jm.transpose() * omega * &jm;
            for (a, ka) in f.keys().iter().enumerate() {
                for (b, kb) in f.keys().iter().enumerate() {
                    if ka.0 == 0 || kb.0 == 0 {
                        continue;
                    }
                    let (oa, ob) = ((ka.0 as usize - 1) * d, (kb.0 as usize - 1) * d);
                    let block = local.view((a * d, b * d), (d, d)).into_owned();
                    let mut target = h.view_mut((oa, ob), (d, d));
                    target += block;
                }
            }
        }
        let inv = h.try_inverse().unwrap();
        for (k, m) in keys.iter().zip(&marginals) {
            let o = (k.0 as usize - 1) * d;
            let dense = inv.view((o, o), (d, d));
            let scale = dense.amax().max(1e-12);
            assert!(
                (m - dense).amax() <= 1e-9 * scale,
                "{world:?} variable {k}: {m} vs {dense}"
            );
        }
        // The gauge has no marginal.
        assert!(
            tether::solve::marginal_covariances(&p.graph, &p.values, &p.fixed, &[Key(0)]).is_err()
        );
    }
}

/// GraphSLAM's reduce/solve: eliminating the landmarks by Schur complement gives the solution
/// of the full system to 1e-9, for Gauss-Newton and for LM (whose damping enters `H_ll` too).
#[test]
fn landmark_elimination_gives_the_full_solution() {
    use tether::linear::Elimination;
    let run = tether::sim::simulate(&tether::sim::SimConfig {
        landmarks: 80,
        steps: 300,
        seed: 11,
        ..tether::sim::SimConfig::default()
    });
    let problem = tether::sim::factor_graph_from_run(&run);
    for algorithm in [Algorithm::GaussNewton, Algorithm::LevenbergMarquardt] {
        let solve = |elimination| {
            let mut values = problem.values.clone();
            let options = Options {
                algorithm,
                elimination,
                ..Options::default()
            };
            let s = optimize(&problem.graph, &mut values, &problem.fixed, &options).unwrap();
            (s, values)
        };
        let (full, full_values) = solve(Elimination::Off);
        let (schur, schur_values) = solve(Elimination::On);
        assert!(full.schur.is_none());
        let report = schur.schur.expect("landmarks were eliminated");
        assert_eq!(
            report.eliminated_variables,
            problem.values.len() - problem.poses
        );
        assert_eq!(full.iterations, schur.iterations);
        assert!(full.converged && schur.converged);
        assert!((full.final_chi2 - schur.final_chi2).abs() <= 1e-9 * full.final_chi2);
        let mut worst = 0.0f64;
        for (a, b) in full_values.variables().iter().zip(schur_values.variables()) {
            let difference = match (a, b) {
                (Variable::Pose2(a), Variable::Pose2(b)) => (a.to_vector() - b.to_vector()).amax(),
                (Variable::Point2(a), Variable::Point2(b)) => (a - b).amax(),
                _ => unreachable!("a run graph has 2D poses and points"),
            };
            worst = worst.max(difference);
        }
        assert!(worst < 1e-9, "{algorithm:?}: largest difference {worst:e}");
    }
}

/// A prior on a 2D pose whose Jacobian is not finite (a broken user factor).
struct BrokenJacobian {
    keys: [Key; 1],
    information: [f64; 9],
}

impl tether::graph::Factor for BrokenJacobian {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        3
    }
    fn information(&self) -> &[f64] {
        &self.information
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), tether::graph::FactorError> {
        r.copy_from_slice(vars[0].as_pose2().unwrap().to_vector().as_slice());
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), tether::graph::FactorError> {
        self.residual(vars, r)?;
        jacobian.fill(f64::NAN);
        Ok(())
    }
}

/// A factor that is not finite stops the solve with its name, or, with the drop policy, is
/// left out with a record in the summary: the solve then equals the one without it.
#[test]
fn non_finite_factors_are_errors_or_dropped_on_request() {
    use tether::solve::NonFinitePolicy;
    let p = generated(PoseGraphWorld::Manhattan, 100, ResidualConvention::G2o);
    let mut reference_values = p.values.clone();
    let reference = optimize(
        &p.graph,
        &mut reference_values,
        &p.fixed,
        &Options::default(),
    )
    .unwrap();
    let keys: Vec<Key> = p.values.keys().to_vec();
    for broken in ["residual", "jacobian"] {
        let mut graph = generated(PoseGraphWorld::Manhattan, 100, ResidualConvention::G2o).graph;
        if broken == "residual" {
            graph
                .add(BetweenSE2::new(
                    keys[3],
                    keys[7],
                    SE2::new(f64::NAN, 0.0, 0.0),
                    Matrix3::identity(),
                    ResidualConvention::G2o,
                ))
                .unwrap();
        } else {
            graph
                .add(BrokenJacobian {
                    keys: [keys[5]],
                    information: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                })
                .unwrap();
        }
        let broken_index = graph.len() - 1;
        let mut values = p.values.clone();
        let err = optimize(&graph, &mut values, &p.fixed, &Options::default()).unwrap_err();
        assert!(
            err.to_string().contains(&format!("factor {broken_index}")),
            "{err}"
        );
        let options = Options {
            non_finite: NonFinitePolicy::Drop,
            ..Options::default()
        };
        let s = optimize(&graph, &mut values, &p.fixed, &options).unwrap();
        assert_eq!(s.dropped.len(), 1, "{broken}: {s}");
        assert_eq!(s.dropped[0].factor, broken_index);
        assert!(s.to_string().contains("dropped"), "{s}");
        assert!(s.converged);
        assert!(
            (s.final_chi2 - reference.final_chi2).abs() < 1e-9 * reference.final_chi2,
            "{broken}: {} vs {}",
            s.final_chi2,
            reference.final_chi2
        );
    }
}

/// The incremental initialisation of a recorded graph (a simulated run written as a g2o pose +
/// landmark graph) ends, after the final batch solve, at the batch optimum, whatever the stage
/// length.
#[test]
fn incremental_initialisation_reaches_the_batch_optimum() {
    let run = tether::sim::simulate(&tether::sim::SimConfig {
        landmarks: 30,
        steps: 300,
        seed: 2,
        ..tether::sim::SimConfig::default()
    });
    let dataset = tether::sim::run_to_dataset(&run);
    let batch = {
        let mut p = pipeline::build_problem(&dataset, ResidualConvention::G2o).unwrap();
        optimize(&p.graph, &mut p.values, &p.fixed, &Options::default()).unwrap()
    };
    for every in [25, 100, 1000] {
        let (values, report) = tether::pipeline::incremental_initialisation(
            &dataset,
            ResidualConvention::G2o,
            &Options::default(),
            every,
        )
        .unwrap();
        // Stages end at every, 2·every, … before the last of the 301 poses.
        assert_eq!(report.stages, 300 / every, "every {every}");
        let mut p = pipeline::build_problem(&dataset, ResidualConvention::G2o).unwrap();
        p.values = values;
        let s = optimize(&p.graph, &mut p.values, &p.fixed, &Options::default()).unwrap();
        assert!(
            (s.final_chi2 - batch.final_chi2).abs() < 1e-6 * batch.final_chi2,
            "every {every}: {} vs {}",
            s.final_chi2,
            batch.final_chi2
        );
        assert!(
            s.initial_chi2 <= batch.initial_chi2,
            "every {every}: start {} vs dead reckoning {}",
            s.initial_chi2,
            batch.initial_chi2
        );
    }
}

/// A `Solver` keeps its symbolic analysis across solves on the same structure: a second solve
/// from other values costs no analysis and reaches the same optimum as a fresh `optimize`; a graph
/// of another structure is refused.
#[test]
fn solver_reuses_its_analysis_while_the_structure_stays() {
    use tether::solve::Solver;
    let p = generated(PoseGraphWorld::Manhattan, 300, ResidualConvention::G2o);
    let options = Options::default();
    let mut solver = Solver::new(&p.graph, &p.values, &p.fixed, &options).unwrap();
    let mut first = p.values.clone();
    let a = solver
        .solve(&p.graph, &mut first, &options, &mut |_| {
            ControlFlow::Continue(())
        })
        .unwrap();
    assert!(a.symbolic_s > 0.0 && a.converged);
    // Start again from a perturbed copy of the optimum.
    let mut second = first.clone();
    for v in second.variables_mut() {
        *v = v.retract(&[0.05, -0.03, 0.02]);
    }
    let b = solver
        .solve(&p.graph, &mut second, &options, &mut |_| {
            ControlFlow::Continue(())
        })
        .unwrap();
    assert_eq!(b.symbolic_s, 0.0, "the analysis is reused");
    let mut fresh = second.clone();
    let c = optimize(&p.graph, &mut fresh, &p.fixed, &options).unwrap();
    assert!(b.converged && (b.final_chi2 - c.final_chi2).abs() < 1e-9 * c.final_chi2);
    assert!((b.final_chi2 - a.final_chi2).abs() < 1e-6 * a.final_chi2);
    // Another structure: one more edge.
    let mut grown = generated(PoseGraphWorld::Manhattan, 300, ResidualConvention::G2o).graph;
    let keys = p.values.keys().to_vec();
    grown
        .add(BetweenSE2::new(
            keys[0],
            keys[9],
            SE2::identity(),
            Matrix3::identity(),
            ResidualConvention::G2o,
        ))
        .unwrap();
    assert!(matches!(
        solver.solve(&grown, &mut second, &options, &mut |_| {
            ControlFlow::Continue(())
        }),
        Err(SolveError::StructureChanged)
    ));
}

/// `Elimination::Auto` eliminates where it pays and not where it does not: a bundle-adjustment-
/// like 3D graph (3000 points, each seen by 3 of 100 poses) is solved through the Schur
/// complement, whose factor is 20× smaller; a 2D run whose landmarks are seen from hundreds of
/// consecutive poses keeps the full factorisation. Both reach the optimum the other way does.
#[test]
fn automatic_elimination_picks_the_cheaper_factorisation() {
    use tether::linear::Elimination;
    let solve = |graph: &FactorGraph, values: &Values, fixed: &[Key], elimination| {
        let mut v = values.clone();
        let options = Options {
            elimination,
            ..Options::default()
        };
        optimize(graph, &mut v, fixed, &options).unwrap()
    };
    // Bundle-adjustment-like: short tracks of 3D points along a chain of poses.
    let points = 3000;
    let tracks = pipeline::build_problem(
        &tether::sim::generate_point_tracks(100, points, 3, 1),
        ResidualConvention::G2o,
    )
    .unwrap();
    let (graph, values) = (&tracks.graph, &tracks.values);
    let (auto, full) = (
        solve(graph, values, &tracks.fixed, Elimination::Auto),
        solve(graph, values, &tracks.fixed, Elimination::Off),
    );
    let report = auto.schur.expect("the points are eliminated");
    assert_eq!(report.eliminated_variables, points);
    assert!(
        auto.factor_nonzeros * 20 < full.factor_nonzeros,
        "{} vs {}",
        auto.factor_nonzeros,
        full.factor_nonzeros
    );
    // The same optimum both ways, at the noise's chi2: about the degrees of freedom.
    let relative = (auto.final_chi2 - full.final_chi2).abs() / full.final_chi2;
    assert!(
        relative < 1e-9,
        "{} vs {}",
        auto.final_chi2,
        full.final_chi2
    );
    let residuals = 3 * 3 * points + 6 * 99;
    let dof = (residuals - auto.unknowns) as f64;
    assert!(
        (full.final_chi2 / dof - 1.0).abs() < 0.05,
        "chi2 {} dof {dof}",
        full.final_chi2
    );
    // 2D range-bearing run: every landmark is seen from many consecutive poses.
    let run = tether::sim::simulate(&tether::sim::SimConfig {
        landmarks: 60,
        steps: 800,
        seed: 3,
        ..tether::sim::SimConfig::default()
    });
    let g = tether::sim::factor_graph_from_run(&run);
    let (auto, forced) = (
        solve(&g.graph, &g.values, &g.fixed, Elimination::Auto),
        solve(&g.graph, &g.values, &g.fixed, Elimination::On),
    );
    assert!(auto.schur.is_none(), "{auto}");
    assert!(forced.factor_nonzeros > 5 * auto.factor_nonzeros);
    assert!((auto.final_chi2 - forced.final_chi2).abs() < 1e-9 * auto.final_chi2);
}

/// On two threads the factors are evaluated in two contiguous halves: the solve takes the same
/// iterations to the same optimum (the factorisation, parallel as well, may round
/// differently), and a factor that fails in the second half is named as on one thread.
#[test]
fn factor_evaluation_on_two_threads_matches_one() {
    let threads = tether::linear::available_cores().min(2);
    let p = generated(PoseGraphWorld::Manhattan, 10_000, ResidualConvention::G2o);
    assert!(p.graph.len() > 2 * 4096, "{} factors", p.graph.len());
    let solve = |graph: &FactorGraph, threads| {
        let mut values = p.values.clone();
        let options = Options {
            threads,
            ..Options::default()
        };
        optimize(graph, &mut values, &p.fixed, &options).map(|s| (s, values))
    };
    let ((one, v1), (two, v2)) = (
        solve(&p.graph, 1).unwrap(),
        solve(&p.graph, threads).unwrap(),
    );
    assert_eq!(one.iterations, two.iterations);
    let relative = (one.final_chi2 - two.final_chi2).abs() / one.final_chi2;
    assert!(relative < 1e-12, "{} vs {}", one.final_chi2, two.final_chi2);
    let moved = v1
        .variables()
        .iter()
        .zip(v2.variables())
        .map(|(a, b)| {
            let (a, b) = (a.as_pose2().unwrap(), b.as_pose2().unwrap());
            (a.t - b.t).norm() + (a.theta - b.theta).abs()
        })
        .fold(0.0, f64::max);
    assert!(moved < 1e-9, "estimates differ by {moved}");
    // A 3D point factor on two 2D poses fails when evaluated: the last factor, in the second half.
    let mut graph = generated(PoseGraphWorld::Manhattan, 10_000, ResidualConvention::G2o).graph;
    let keys = p.values.keys();
    graph
        .add(tether::factors::PointInPoseSE3::new(
            keys[10],
            keys[20],
            nalgebra::Vector3::zeros(),
            tether::geometry::SE3::identity(),
            Matrix3::identity(),
        ))
        .unwrap();
    let last = graph.len() - 1;
    for threads in [1, threads] {
        let err = solve(&graph, threads).unwrap_err();
        assert!(
            matches!(err, SolveError::Factor { factor, .. } if factor == last),
            "{threads} threads: {err}"
        );
    }
}

/// The Schur reduction split over two threads (each half of the landmarks into its own copy of
/// `S`, summed) reaches the one-thread solve's optimum: 3000 points, above the split's minimum.
#[test]
fn landmark_reduction_on_two_threads_matches_one() {
    use tether::linear::Elimination;
    let threads = tether::linear::available_cores().min(2);
    let tracks = pipeline::build_problem(
        &tether::sim::generate_point_tracks(100, 3000, 3, 1),
        ResidualConvention::G2o,
    )
    .unwrap();
    let solve = |threads| {
        let mut values = tracks.values.clone();
        let options = Options {
            threads,
            elimination: Elimination::On,
            ..Options::default()
        };
        let summary = optimize(&tracks.graph, &mut values, &tracks.fixed, &options).unwrap();
        (summary, values)
    };
    let ((one, v1), (two, v2)) = (solve(1), solve(threads));
    assert!(one.schur.is_some() && two.schur.is_some());
    assert_eq!(one.iterations, two.iterations);
    let relative = (one.final_chi2 - two.final_chi2).abs() / one.final_chi2;
    assert!(relative < 1e-12, "{} vs {}", one.final_chi2, two.final_chi2);
    let moved = v1
        .variables()
        .iter()
        .zip(v2.variables())
        .map(|(a, b)| match (a, b) {
            (Variable::Point3(a), Variable::Point3(b)) => (a - b).amax(),
            (Variable::Pose3(a), Variable::Pose3(b)) => (a.log() - b.log()).amax(),
            _ => unreachable!("point tracks hold 3D poses and points"),
        })
        .fold(0.0, f64::max);
    assert!(moved < 1e-9, "estimates differ by {moved}");
}

/// A factor whose kernel is `Weighted(0)` is outside the pattern of `H`: the solve equals the
/// solve without it, with the same nonzeros; switching it on changes the structure. And a
/// `Solver` takes the kernels the graph has at each solve, not those it was built with.
#[test]
fn a_switched_off_factor_leaves_the_pattern_and_kernels_are_read_at_each_solve() {
    use tether::graph::RobustKernel;
    use tether::solve::Solver;
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/manhattan1000.g2o");
    let (dataset, _) = io::load(&path, &LoadOptions::default()).unwrap();
    let clean = pipeline::build_problem(&dataset, ResidualConvention::G2o).unwrap();
    let mut corrupted = dataset.clone();
    let planted = tether::sim::add_false_loop_closures(&mut corrupted, 0.05, 4);
    let mut p = pipeline::build_problem(&corrupted, ResidualConvention::G2o).unwrap();
    let false_ones = p.edge_factors[corrupted.edges.len() - planted..].to_vec();
    for &id in &false_ones {
        p.graph
            .set_factor_kernel(id, Some(RobustKernel::Weighted(0.0)))
            .unwrap();
    }
    let options = Options::default();
    let mut expected = clean.values.clone();
    let plain = optimize(&clean.graph, &mut expected, &clean.fixed, &options).unwrap();
    let mut values = p.values.clone();
    let mut solver = Solver::new(&p.graph, &values, &p.fixed, &options).unwrap();
    let off = solver
        .solve(&p.graph, &mut values, &options, &mut |_| {
            ControlFlow::Continue(())
        })
        .unwrap();
    assert_eq!(off.hessian_nonzeros, plain.hessian_nonzeros);
    assert!((off.final_cost - plain.final_chi2).abs() < 1e-9 * plain.final_chi2);
    for (key, v) in expected.iter() {
        let w = values.get(key).unwrap().as_pose2().unwrap();
        let v = v.as_pose2().unwrap();
        assert!((w.t - v.t).norm() < 1e-7 && (w.theta - v.theta).abs() < 1e-7);
    }
    // Switched on again: a new structure for this solver.
    p.graph
        .set_factor_kernel(false_ones[0], Some(RobustKernel::Weighted(1.0)))
        .unwrap();
    assert!(matches!(
        solver.solve(&p.graph, &mut values, &options, &mut |_| {
            ControlFlow::Continue(())
        }),
        Err(SolveError::StructureChanged)
    ));
    // Same structure, another kernel: the solve minimises the new objective, as a fresh
    // solver does.
    p.graph
        .set_factor_kernel(false_ones[0], Some(RobustKernel::Weighted(0.0)))
        .unwrap();
    p.graph
        .set_robust_kernel_all(Some(RobustKernel::Cauchy(1.0)));
    for &id in &false_ones {
        p.graph
            .set_factor_kernel(id, Some(RobustKernel::Weighted(0.0)))
            .unwrap();
    }
    let mut fresh = p.values.clone();
    let reference = optimize(&p.graph, &mut fresh, &p.fixed, &options).unwrap();
    let mut reused = p.values.clone();
    let again = solver
        .solve(&p.graph, &mut reused, &options, &mut |_| {
            ControlFlow::Continue(())
        })
        .unwrap();
    assert_eq!(again.final_cost, reference.final_cost);
    assert_eq!(again.iterations, reference.iterations);
}

/// Two chains joined by one factor that is switched off are two components to the gauge:
/// each is held at a vertex and the solve succeeds, where the single gauge of the connected
/// graph would leave the second chain free.
#[test]
fn a_switched_off_bridge_leaves_two_anchored_components() {
    use tether::graph::RobustKernel;
    let mut graph = FactorGraph::new();
    let mut values = Values::new();
    let info = Matrix3::identity();
    for k in 0..6u64 {
        values.insert(Key(k), Variable::Pose2(SE2::new(k as f64, 0.1, 0.0)));
        if k != 0 && k != 3 {
            graph
                .add(BetweenSE2::new(
                    Key(k - 1),
                    Key(k),
                    SE2::new(1.0, 0.0, 0.0),
                    info,
                    ResidualConvention::G2o,
                ))
                .unwrap();
        }
    }
    let bridge = graph
        .add(BetweenSE2::new(
            Key(2),
            Key(3),
            SE2::new(1.0, 0.0, 0.0),
            info,
            ResidualConvention::G2o,
        ))
        .unwrap();
    graph
        .set_factor_kernel(bridge, Some(RobustKernel::Weighted(0.0)))
        .unwrap();
    let summary = optimize(&graph, &mut values, &[], &Options::default()).unwrap();
    assert_eq!(summary.fixed.len(), 2, "{:?}", summary.fixed);
    assert!(summary.converged && summary.final_cost < 1e-12);
}
