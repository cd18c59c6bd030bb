//! The incremental smoother against the batch optimum, factor removal, and refused updates.

use nalgebra::{Matrix3, Vector2, Vector3};
use tether::dataset::{Dataset, Edge, Measurement};
use tether::factors::{BetweenSE2, PointInPoseSE2, PriorSE2, ResidualConvention};
use tether::geometry::SE2;
use tether::graph::{FactorError, FactorGraph, FactorId, Key, Values, Variable};
use tether::incremental::{Smoother, SmootherError, SmootherOptions};
use tether::pipeline;
use tether::pipeline::Replay;
use tether::solve::{self, Options};

fn datasets_dir() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("datasets")
}

/// The first `poses` poses of a shipped file and their edges, plus landmark sightings
/// (every third pose sees the landmark of its stretch of ten) when `landmarks`.
fn truncated(file: &str, poses: u64, landmarks: bool) -> Dataset {
    let mut d = crate::common::load(&datasets_dir().join(file));
    d.vertices.retain(|v| v.id < poses);
    d.edges.retain(|e| e.from < poses && e.to < poses);
    if landmarks {
        let values = pipeline::initial_values_from_vertices(&d);
        let base = 1_000_000;
        for i in (0..poses).step_by(3) {
            let l = base + i / 10;
            let x = values.get(Key(i)).unwrap();
            let measurement = match x {
                Variable::Pose2(x) => {
                    let world = Vector2::new(2.0 + (l % 7) as f64, -1.0 + (l % 5) as f64);
                    let z = x.inverse().act(&world) + Vector2::new(0.01, -0.02);
                    Measurement::SE2XY {
                        point: [z.x, z.y],
                        information: [100.0, 0.0, 100.0],
                    }
                }
                Variable::Pose3(x) => {
                    let world = Vector3::new(1.0, (l % 3) as f64, 0.5);
                    let z = x.inverse().act(&world) + Vector3::new(0.01, 0.0, -0.01);
                    Measurement::PointInPose3 {
                        point: [z.x, z.y, z.z],
                        information: [100.0, 0.0, 0.0, 100.0, 0.0, 100.0],
                    }
                }
                _ => unreachable!(),
            };
            d.edges.push(Edge {
                from: i,
                to: l,
                measurement,
                line: 0,
            });
        }
    }
    d
}

/// Largest tangent difference between two sets of values over the keys of `a`.
fn max_difference(a: &Values, b: &Values) -> f64 {
    a.iter()
        .map(|(k, x)| {
            let d = x.local(b.get(k).expect("same keys")).expect("same kinds");
            d.iter().fold(0.0f64, |m, v| m.max(v.abs()))
        })
        .fold(0.0, f64::max)
}

/// Streams `dataset` with thresholds 0 and checks, after every update, that the estimate is the
/// batch Gauss-Newton optimum of the graph so far (protocol prior included).
fn exact_equals_batch(dataset: &Dataset, convention: ResidualConvention) {
    let replay = Replay::new(dataset, convention).unwrap();
    let mut smoother = Smoother::new(SmootherOptions::exact(30, 1e-12));
    let mut batch_graph = FactorGraph::new();
    let mut worst: f64 = 0.0;
    for n in 0..replay.len() {
        let (factors, values) = replay.step(n, &smoother).unwrap();
        // The same step for the batch graph.
        let (batch_factors, _) = replay.step(n, &smoother).unwrap();
        batch_graph.append(batch_factors);
        smoother.update(factors, values, &[]).unwrap();
        let estimate = smoother.estimate();
        let mut batch = estimate.clone();
        solve::optimize(
            &batch_graph,
            &mut batch,
            &[],
            &crate::common::tight_gauss_newton(),
        )
        .unwrap();
        let diff = max_difference(&estimate, &batch);
        assert!(
            diff < 1e-8,
            "step {n}: smoother and batch differ by {diff:e}"
        );
        worst = worst.max(diff);
    }
    eprintln!(
        "{} steps, largest difference from batch {worst:e}",
        replay.len()
    );
}

#[test]
fn thresholds_zero_give_the_batch_optimum_after_every_update_2d_with_landmarks() {
    exact_equals_batch(
        &truncated("manhattan1000.g2o", 120, true),
        ResidualConvention::G2o,
    );
}

#[test]
fn thresholds_zero_give_the_batch_optimum_after_every_update_3d_with_landmarks() {
    exact_equals_batch(
        &truncated("sphere400.g2o", 60, true),
        ResidualConvention::Lie,
    );
}

#[test]
fn default_thresholds_stay_close_to_the_batch_optimum() {
    let dataset = truncated("manhattan1000.g2o", 1000, false);
    let replay = Replay::new(&dataset, ResidualConvention::G2o).unwrap();
    let mut smoother = Smoother::new(SmootherOptions::default());
    let mut refactored = 0;
    for n in 0..replay.len() {
        let (f, v) = replay.step(n, &smoother).unwrap();
        refactored += smoother.update(f, v, &[]).unwrap().variables_reeliminated;
    }
    let problem = pipeline::build_problem(&dataset, ResidualConvention::G2o).unwrap();
    let chi2 = problem.graph.chi2(&smoother.estimate()).unwrap();
    let mut batch = problem.values.clone();
    solve::optimize(&problem.graph, &mut batch, &[Key(0)], &Options::default()).unwrap();
    let optimum = problem.graph.chi2(&batch).unwrap();
    let excess = chi2 / optimum - 1.0;
    eprintln!(
        "chi2 {chi2} vs batch {optimum} (+{:.4} %), {refactored} variables re-eliminated",
        100.0 * excess
    );
    assert!(
        excess < 1e-3,
        "chi2 {chi2} is more than 0.1 % above the batch optimum {optimum}"
    );
    // Incremental: far fewer re-eliminations than refactoring everything at every step.
    let full: usize = (1..=replay.len()).sum();
    assert!(
        refactored * 10 < full,
        "{refactored} re-eliminations of {full}"
    );
}

fn info() -> Matrix3<f64> {
    Matrix3::identity() * 100.0
}

/// A square loop of four poses with a prior, odometry and one closure.
fn square() -> (FactorGraph, Values) {
    let mut graph = FactorGraph::new();
    let mut values = Values::new();
    let conv = ResidualConvention::Lie;
    graph
        .add(PriorSE2::new(Key(0), SE2::identity(), info(), conv))
        .unwrap();
    let step = SE2::new(1.0, 0.0, std::f64::consts::FRAC_PI_2);
    let mut x = SE2::identity();
    values.insert(Key(0), Variable::Pose2(x));
    for i in 1..4u64 {
        graph
            .add(BetweenSE2::new(Key(i - 1), Key(i), step, info(), conv))
            .unwrap();
        x = x.compose(&SE2::new(1.05, 0.02, 1.5));
        values.insert(Key(i), Variable::Pose2(x));
    }
    graph
        .add(BetweenSE2::new(Key(3), Key(0), step, info(), conv))
        .unwrap();
    (graph, values)
}

#[test]
fn removing_a_factor_gives_the_optimum_without_it() {
    let (graph, values) = square();
    let mut smoother = Smoother::new(SmootherOptions::exact(30, 1e-12));
    let report = smoother.update(graph, values.clone(), &[]).unwrap();
    // A wrong closure, then its removal.
    let mut wrong = FactorGraph::new();
    wrong
        .add(BetweenSE2::new(
            Key(0),
            Key(2),
            SE2::new(5.0, 5.0, 1.0),
            info(),
            ResidualConvention::Lie,
        ))
        .unwrap();
    let wrong_id = smoother
        .update(wrong, Values::new(), &[])
        .unwrap()
        .factor_ids[0];
    let with_wrong = smoother.estimate();
    smoother
        .update(FactorGraph::new(), Values::new(), &[wrong_id])
        .unwrap();
    let (clean, _) = square();
    let mut batch = values;
    solve::optimize(
        &clean,
        &mut batch,
        &[],
        &crate::common::tight_gauss_newton(),
    )
    .unwrap();
    let diff = max_difference(&smoother.estimate(), &batch);
    assert!(
        diff < 1e-8,
        "after removal the estimate is {diff:e} from the clean optimum"
    );
    assert!(
        max_difference(&with_wrong, &batch) > 1e-2,
        "the wrong closure had moved the estimate"
    );
    assert_eq!(smoother.graph().len(), 5);
    assert_eq!(report.factor_ids.len(), 5);
}

#[test]
fn joint_marginal_matches_the_batch_marginals() {
    let (graph, values) = square();
    let mut smoother = Smoother::new(SmootherOptions::exact(30, 1e-12));
    smoother.update(graph, values, &[]).unwrap();
    let (graph, _) = square();
    let lin = smoother.linearization_point().clone();
    let marginals = solve::Marginals::new(&graph, &lin, &[]).unwrap();
    let joint = smoother.joint_marginal(&[Key(1), Key(3)]).unwrap();
    let expected = marginals.joint(&[Key(1), Key(3)]).unwrap();
    let err = (&joint - &expected).abs().max();
    assert!(
        err < 1e-9 * expected.abs().max(),
        "joint marginal off by {err:e}"
    );
    let single = smoother.marginal_covariance(Key(2)).unwrap();
    let expected = marginals.covariance(Key(2)).unwrap();
    assert!((&single - &expected).abs().max() < 1e-9 * expected.abs().max());
}

fn state(smoother: &Smoother) -> (usize, Values, f64) {
    (
        smoother.graph().len(),
        smoother.estimate(),
        smoother.chi2().unwrap(),
    )
}

#[test]
fn refused_updates_leave_the_smoother_unchanged() {
    let (graph, values) = square();
    let mut smoother = Smoother::new(SmootherOptions::default());
    smoother.update(graph, values, &[]).unwrap();
    let before = state(&smoother);
    let conv = ResidualConvention::Lie;

    // A factor on a key with no value.
    let mut f = FactorGraph::new();
    f.add(BetweenSE2::new(
        Key(3),
        Key(9),
        SE2::identity(),
        info(),
        conv,
    ))
    .unwrap();
    assert_eq!(
        smoother.update(f, Values::new(), &[]).unwrap_err(),
        SmootherError::MissingValue { key: Key(9) }
    );
    // A value for a key that has one.
    let mut v = Values::new();
    v.insert(Key(2), Variable::Pose2(SE2::identity()));
    assert_eq!(
        smoother.update(FactorGraph::new(), v, &[]).unwrap_err(),
        SmootherError::DuplicateValue { key: Key(2) }
    );
    // Removing an unknown factor.
    assert_eq!(
        smoother
            .update(FactorGraph::new(), Values::new(), &[FactorId(77)])
            .unwrap_err(),
        SmootherError::UnknownFactor(FactorId(77))
    );
    // A non-finite measurement: refused (the batch solver's default policy is an error too).
    let mut f = FactorGraph::new();
    f.add(BetweenSE2::new(
        Key(3),
        Key(4),
        SE2::new(f64::NAN, 0.0, 0.0),
        info(),
        conv,
    ))
    .unwrap();
    let mut v = Values::new();
    v.insert(Key(4), Variable::Pose2(SE2::identity()));
    assert!(matches!(
        smoother.update(f, v, &[]).unwrap_err(),
        SmootherError::Factor {
            source: FactorError::NonFinite,
            ..
        }
    ));
    // A wrong variable kind.
    let mut f = FactorGraph::new();
    f.add(PointInPoseSE2::new(
        Key(1),
        Key(2),
        Vector2::new(1.0, 0.0),
        nalgebra::Matrix2::identity(),
    ))
    .unwrap();
    assert!(matches!(
        smoother.update(f, Values::new(), &[]).unwrap_err(),
        SmootherError::Factor {
            source: FactorError::WrongVariable { .. },
            ..
        }
    ));
    // A new variable nothing constrains in all directions (a point seen by one bearing-less
    // factor would do; here: a pose with no factor at all).
    let mut v = Values::new();
    v.insert(Key(5), Variable::Pose2(SE2::identity()));
    assert_eq!(
        smoother.update(FactorGraph::new(), v, &[]).unwrap_err(),
        SmootherError::NotPositiveDefinite { key: Key(5) }
    );
    let after = state(&smoother);
    assert_eq!(before.0, after.0);
    assert_eq!(before.2, after.2);
    assert_eq!(max_difference(&before.1, &after.1), 0.0);
    assert!(smoother.value(Key(4)).is_none() && smoother.value(Key(5)).is_none());
    // And it still works.
    let mut f = FactorGraph::new();
    f.add(BetweenSE2::new(
        Key(3),
        Key(4),
        SE2::new(1.0, 0.0, 0.0),
        info(),
        conv,
    ))
    .unwrap();
    let mut v = Values::new();
    v.insert(Key(4), Variable::Pose2(SE2::identity()));
    smoother.update(f, v, &[]).unwrap();
    assert_eq!(smoother.graph().len(), 6);
}

#[test]
fn replay_refuses_a_pose_it_cannot_initialise() {
    let mut d = truncated("manhattan1000.g2o", 10, false);
    // Drop pose 5's value and its odometry edge: only a closure reaches it.
    d.vertices.retain(|v| v.id != 5);
    d.edges.retain(|e| !(e.from == 4 && e.to == 5));
    d.edges.push(Edge {
        from: 2,
        to: 5,
        measurement: Measurement::SE2 {
            pose: [1.0, 0.0, 0.0],
            information: [1.0, 0.0, 0.0, 1.0, 0.0, 1.0],
        },
        line: 99,
    });
    let replay = Replay::new(&d, ResidualConvention::G2o).unwrap();
    let mut smoother = Smoother::new(SmootherOptions::default());
    let error = replay.stream(&mut smoother).err().map(|e| e.to_string());
    assert_eq!(
        error.as_deref(),
        Some(
            "pose 5 has no VERTEX line and no odometry edge from pose 4, so the replay cannot initialise it"
        )
    );
}

#[test]
fn joint_marginals_across_branches_match_the_batch_marginals_at_the_linearization_point() {
    let dataset = truncated("manhattan1000.g2o", 300, true);
    let replay = Replay::new(&dataset, ResidualConvention::G2o).unwrap();
    let mut smoother = Smoother::new(SmootherOptions::default());
    let mut graph = FactorGraph::new();
    for n in 0..replay.len() {
        let (f, v) = replay.step(n, &smoother).unwrap();
        graph.append(replay.step(n, &smoother).unwrap().0);
        smoother.update(f, v, &[]).unwrap();
    }
    let lin = smoother.linearization_point().clone();
    let marginals = solve::Marginals::new(&graph, &lin, &[]).unwrap();
    for pair in [
        [Key(3), Key(297)],
        [Key(10), Key(150)],
        [Key(1_000_000), Key(200)],
        [Key(299), Key(298)],
    ] {
        let joint = smoother.joint_marginal(&pair).unwrap();
        let expected = marginals.joint(&pair).unwrap();
        let err = (&joint - &expected).abs().max();
        assert!(
            err < 1e-8 * expected.abs().max(),
            "{pair:?}: off by {err:e} (scale {:e})",
            expected.abs().max()
        );
    }
}

#[test]
fn replay_order_comes_from_the_pose_ids_not_the_file_order() {
    let dataset = truncated("manhattan1000.g2o", 80, false);
    let mut shuffled = dataset.clone();
    shuffled.edges.reverse();
    shuffled.vertices.reverse();
    let run = |d: &Dataset| {
        let replay = Replay::new(d, ResidualConvention::G2o).unwrap();
        let poses: Vec<u64> = replay.steps().iter().map(|s| s.pose).collect();
        let mut smoother = Smoother::new(SmootherOptions::exact(30, 1e-12));
        replay.stream(&mut smoother).unwrap();
        (poses, smoother.estimate())
    };
    let (order, a) = run(&dataset);
    let (shuffled_order, b) = run(&shuffled);
    assert_eq!(order, (0..80).collect::<Vec<u64>>());
    assert_eq!(order, shuffled_order);
    assert!(max_difference(&a, &b) < 1e-8);
}

/// Relinearisation off and full back-substitution: the smoother's `δ` is then exactly the
/// solution of the linear system at its linearisation point, whatever it re-eliminated.
fn linear_only() -> SmootherOptions {
    SmootherOptions {
        relinearize_threshold: f64::INFINITY,
        wildfire_threshold: 0.0,
        ..SmootherOptions::default()
    }
}

/// Largest relative difference between the smoother's `δ` and the dense solve of `batch`'s
/// `H δ = −g` at the smoother's linearisation point.
fn delta_error_against_batch_solve(smoother: &Smoother, batch: &FactorGraph) -> f64 {
    let theta = smoother.linearization_point().clone();
    let system = solve::LinearSystem::at(batch, &theta, &[], &solve::Gauge::None).unwrap();
    let n = system.gradient.len();
    let mut h = nalgebra::DMatrix::<f64>::zeros(n, n);
    for (value, (i, j)) in system.hessian.iter() {
        h[(i, j)] = *value;
    }
    let g = nalgebra::DVector::from_column_slice(&system.gradient);
    let expected = h.cholesky().expect("anchored by a prior").solve(&(-g));
    let estimate = smoother.estimate();
    let mut worst: f64 = 0.0;
    for (col, &(key, k)) in system.columns.iter().enumerate() {
        let delta = theta
            .get(key)
            .unwrap()
            .local(estimate.get(key).unwrap())
            .unwrap();
        worst = worst.max((delta[k] - expected[col]).abs() / (1.0 + expected[col].abs()));
    }
    worst
}

/// One random operation on a growing 2D graph.
#[derive(Clone, Debug)]
enum Op {
    /// A new pose with its odometry (noise added to the truth, guess perturbed).
    Pose { dx: f64, dy: f64, dth: f64 },
    /// A closure from the newest pose back `back` poses (0: skipped).
    Closure { back: usize },
    /// A landmark sighting from the newest pose, of landmark `id` (new if unseen).
    Sighting { id: u64 },
    /// Remove the `k`-th factor added that is still there (modulo their number; never the prior).
    Remove { k: usize },
}

fn op() -> impl proptest::strategy::Strategy<Value = Op> {
    use proptest::prelude::*;
    prop_oneof![
        4 => (-0.2..0.2f64, -0.2..0.2f64, -0.3..0.3f64).prop_map(|(dx, dy, dth)| Op::Pose { dx, dy, dth }),
        2 => (2usize..12).prop_map(|back| Op::Closure { back }),
        2 => (0u64..4).prop_map(|id| Op::Sighting { id }),
        1 => (0usize..50).prop_map(|k| Op::Remove { k }),
    ]
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig { cases: 24, ..Default::default() })]

    /// Random streams of new poses, closures, landmark sightings and removals, with
    /// relinearisation off and full back-substitution: after every update the smoother's `δ`
    /// (partial re-eliminations, orphans, reorders) is the solution of the batch linear system
    /// `H δ = −g` at its linearisation point.
    #[test]
    fn random_streams_with_removals_solve_the_batch_linear_system(ops in proptest::collection::vec(op(), 5..40)) {
        let conv = ResidualConvention::Lie;
        let mut smoother = Smoother::new(linear_only());
        let mut batch = FactorGraph::new();
        let mut prior = FactorGraph::new();
        prior.add(PriorSE2::new(Key(0), SE2::identity(), info(), conv)).unwrap();
        batch.add(PriorSE2::new(Key(0), SE2::identity(), info(), conv)).unwrap();
        let mut v0 = Values::new();
        v0.insert(Key(0), Variable::Pose2(SE2::identity()));
        smoother.update(prior, v0, &[]).unwrap();
        let mut truth = vec![SE2::identity()];
        // (smoother id, batch id) of the removable factors still present.
        let mut live: Vec<(FactorId, FactorId)> = Vec::new();
        let landmark = |id: u64| Key(1000 + id);
        let world = |id: u64| Vector2::new(3.0 * id as f64 - 4.0, 2.0 + id as f64);
        for op in ops {
            let newest = truth.len() as u64 - 1;
            let mut f = FactorGraph::new();
            let mut b = FactorGraph::new();
            let mut v = Values::new();
            let mut removable = false;
            let mut remove = Vec::new();
            match op {
                Op::Pose { dx, dy, dth } => {
                    let step = SE2::new(1.0, 0.0, 0.3);
                    let x = truth[newest as usize].compose(&step);
                    truth.push(x);
                    let z = step.compose(&SE2::new(dx * 0.1, dy * 0.1, dth * 0.1));
                    f.add(BetweenSE2::new(Key(newest), Key(newest + 1), z, info(), conv)).unwrap();
                    b.add(BetweenSE2::new(Key(newest), Key(newest + 1), z, info(), conv)).unwrap();
                    let guess = smoother.value(Key(newest)).unwrap().as_pose2().unwrap().compose(&z)
                        .compose(&SE2::new(dx, dy, dth));
                    v.insert(Key(newest + 1), Variable::Pose2(guess));
                }
                Op::Closure { back } => {
                    if (back as u64) > newest {
                        continue;
                    }
                    let i = newest - back as u64;
                    let z = truth[i as usize].between(&truth[newest as usize]);
                    f.add(BetweenSE2::new(Key(i), Key(newest), z, info(), conv)).unwrap();
                    b.add(BetweenSE2::new(Key(i), Key(newest), z, info(), conv)).unwrap();
                    removable = true;
                }
                Op::Sighting { id } => {
                    let z = truth[newest as usize].inverse().act(&world(id));
                    let m = nalgebra::Matrix2::identity() * 50.0;
                    f.add(PointInPoseSE2::new(Key(newest), landmark(id), z, m)).unwrap();
                    b.add(PointInPoseSE2::new(Key(newest), landmark(id), z, m)).unwrap();
                    if !smoother.linearization_point().contains(landmark(id)) {
                        let x = smoother.value(Key(newest)).unwrap();
                        let guess = x.as_pose2().unwrap().act(&(z + Vector2::new(0.3, -0.2)));
                        v.insert(landmark(id), Variable::Point2(guess));
                    }
                    removable = true;
                }
                Op::Remove { k } => {
                    if live.is_empty() {
                        continue;
                    }
                    let (sid, bid) = live.remove(k % live.len());
                    batch.remove(bid).unwrap();
                    remove.push(sid);
                }
            }
            let batch_ids = batch.append(b);
            let report = match smoother.update(f, v, &remove) {
                Ok(r) => r,
                // A removal that leaves a landmark unconstrained is refused: undo it in the
                // batch graph too and go on.
                Err(SmootherError::NotPositiveDefinite { .. }) => {
                    proptest::prop_assume!(false);
                    unreachable!()
                }
                Err(e) => panic!("{e}"),
            };
            if removable {
                live.push((report.factor_ids[0], batch_ids[0]));
            }
            let worst = delta_error_against_batch_solve(&smoother, &batch);
            proptest::prop_assert!(worst < 1e-9, "δ differs from the batch solve by {worst:e}");
        }
    }
}

#[test]
fn two_anchored_components_joined_by_a_later_factor() {
    let conv = ResidualConvention::Lie;
    let mut smoother = Smoother::new(linear_only());
    let mut batch = FactorGraph::new();
    let step = SE2::new(1.0, 0.0, 0.2);
    // Chain A: 0..5 anchored at the origin; chain B: 100..105 anchored at (0, 5).
    for (base, origin) in [(0u64, SE2::identity()), (100, SE2::new(0.0, 5.0, 0.0))] {
        let mut f = FactorGraph::new();
        let mut v = Values::new();
        f.add(PriorSE2::new(Key(base), origin, info(), conv))
            .unwrap();
        batch
            .add(PriorSE2::new(Key(base), origin, info(), conv))
            .unwrap();
        let mut x = origin;
        v.insert(Key(base), Variable::Pose2(x));
        for i in 1..6 {
            f.add(BetweenSE2::new(
                Key(base + i - 1),
                Key(base + i),
                step,
                info(),
                conv,
            ))
            .unwrap();
            batch
                .add(BetweenSE2::new(
                    Key(base + i - 1),
                    Key(base + i),
                    step,
                    info(),
                    conv,
                ))
                .unwrap();
            x = x.compose(&SE2::new(1.1, 0.05, 0.15));
            v.insert(Key(base + i), Variable::Pose2(x));
        }
        smoother.update(f, v, &[]).unwrap();
    }
    // Join them, then solve the linear system at the linearisation point in batch.
    let z = SE2::new(0.0, 5.0, 0.0);
    let mut f = FactorGraph::new();
    f.add(BetweenSE2::new(Key(3), Key(103), z, info(), conv))
        .unwrap();
    batch
        .add(BetweenSE2::new(Key(3), Key(103), z, info(), conv))
        .unwrap();
    let report = smoother.update(f, Values::new(), &[]).unwrap();
    assert!(
        report.variables_reeliminated < 12,
        "only the paths to the joined poses"
    );
    let worst = delta_error_against_batch_solve(&smoother, &batch);
    assert!(worst < 1e-9, "δ differs from the batch solve by {worst:e}");
}
