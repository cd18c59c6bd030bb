//! The smoother as a loop-closure back end: M3500 streamed pose by pose with 20 false loop
//! closures mixed in. Each step's odometry goes in first; then every closure the step proposes
//! is gated by its Mahalanobis distance under the joint marginal of its two poses (99.99 %
//! chi-square gate, 3 dof), and only the accepted ones are added. The final estimate must be
//! the optimum of the clean graph.
//!
//! The false closures are drawn by `tether::sim::add_false_loop_closures` (seed 2; `SEED=k` tries
//! another). With seeds 2–6 the gate separates all of them; with seeds 1, 7 and 8 one or two
//! false closures fall inside the gate (between poses far apart, whose relative uncertainty
//! is large) and, once accepted, make later true closures fail it: a marginal gate alone cannot
//! catch those, whatever the solver.

use nalgebra::{DMatrix, DVector};
use tether::dataset::Dataset;
use tether::eval::chi_square_quantile;
use tether::factors::ResidualConvention;
use tether::graph::{FactorGraph, FactorId, Values};
use tether::incremental::{Smoother, SmootherOptions};
use tether::pipeline;
use tether::pipeline::Replay;
use tether::solve;

/// `d² = rᵀ (J Σ Jᵀ + Ω⁻¹)⁻¹ r` of a between factor at the smoother's estimate, with `Σ` the
/// joint marginal of its two poses.
fn mahalanobis(smoother: &Smoother, factors: &FactorGraph, id: FactorId) -> f64 {
    let factor = factors.get(id).unwrap();
    let keys = factor.keys();
    let vars: Vec<_> = keys.iter().map(|&k| smoother.value(k).unwrap()).collect();
    let d = factor.residual_dim();
    let n: usize = vars.iter().map(|v| v.dim()).sum();
    let (mut r, mut j) = (vec![0.0; d], vec![0.0; d * n]);
    factor.linearize(&vars, &mut r, &mut j).unwrap();
    let j = DMatrix::from_column_slice(d, n, &j);
    let sigma = smoother.joint_marginal(keys).unwrap();
    let omega = DMatrix::from_column_slice(d, d, factor.information());
    let s = &j * sigma * j.transpose() + omega.try_inverse().unwrap();
    let r = DVector::from_vec(r);
    (r.transpose() * s.try_inverse().unwrap() * &r)[(0, 0)]
}

/// The batch optimum of `dataset` with the replay's prior, from `start`.
fn batch_optimum(dataset: &Dataset, start: &Values) -> Values {
    let replay = Replay::new(dataset, ResidualConvention::G2o).unwrap();
    // Only the factors of each step are used; an empty smoother makes the replay take the
    // file's values.
    let empty = Smoother::new(SmootherOptions::default());
    let mut graph = FactorGraph::new();
    for n in 0..replay.len() {
        graph.append(replay.step(n, &empty).unwrap().0);
    }
    let mut values = start.clone();
    solve::optimize(
        &graph,
        &mut values,
        &[],
        &crate::common::tight_gauss_newton(),
    )
    .unwrap();
    values
}

#[test]
fn m3500_with_false_closures_gated_by_joint_marginals() {
    let Some(path) = crate::common::shared_dataset("carlone/input_M3500_g2o.g2o") else {
        return;
    };
    let clean = crate::common::load(&path);
    let mut corrupted = clean.clone();
    let fraction = 20.0 / corrupted.edges.len() as f64;
    let seed = std::env::var("SEED").map_or(2, |s| s.parse().unwrap());
    let added = tether::sim::add_false_loop_closures(&mut corrupted, fraction, seed);
    assert_eq!(added, 20);
    let is_false = |i: usize| i >= clean.edges.len();

    let replay = Replay::new(&corrupted, ResidualConvention::G2o).unwrap();
    let mut smoother = Smoother::new(SmootherOptions::default());
    let gate = chi_square_quantile(0.9999, 3.0);
    let (mut rejected_false, mut rejected_true) = (0, 0);
    let identity = |_: u64| tether::geometry::SE3::identity();
    for n in 0..replay.len() {
        // The odometry (and prior) first: the new pose then has an estimate and a marginal.
        let (mut factors, values) = replay.step(n, &smoother).unwrap();
        let mut closures = FactorGraph::new();
        let mut candidates = Vec::new();
        for (k, &edge) in replay.steps()[n].edges.iter().enumerate() {
            let e = &corrupted.edges[edge];
            if e.from.abs_diff(e.to) > 1 {
                // Local ids follow insertion: the prior (step 0), then the step's edges.
                factors
                    .remove(FactorId((k + usize::from(n == 0)) as u64))
                    .unwrap();
                let (id, _) =
                    pipeline::add_edge_factor(&mut closures, e, ResidualConvention::G2o, &identity)
                        .unwrap();
                candidates.push((id, is_false(edge), edge));
            }
        }
        smoother.update(factors, values, &[]).unwrap();
        if candidates.is_empty() {
            continue;
        }
        // Gate each candidate by the joint marginal of its poses; add the accepted ones.
        let mut accepted = FactorGraph::new();
        for &(id, false_edge, edge) in &candidates {
            let d2 = mahalanobis(&smoother, &closures, id);
            if d2 > gate {
                if false_edge {
                    rejected_false += 1;
                } else {
                    rejected_true += 1;
                }
            } else {
                let e = &corrupted.edges[edge];
                pipeline::add_edge_factor(&mut accepted, e, ResidualConvention::G2o, &identity)
                    .unwrap();
            }
        }
        smoother.update(accepted, Values::new(), &[]).unwrap();
    }
    eprintln!("rejected {rejected_false} of 20 false closures and {rejected_true} true ones");
    assert_eq!(rejected_false, 20, "every false closure is rejected");
    assert_eq!(rejected_true, 0, "no true closure is rejected");
    // Converge, then compare with the clean optimum.
    *smoother.options_mut() = SmootherOptions::exact(30, 1e-12);
    smoother
        .update(FactorGraph::new(), Values::new(), &[])
        .unwrap();
    let estimate = smoother.estimate();
    let optimum = batch_optimum(&clean, &estimate);
    let worst = estimate
        .iter()
        .map(|(k, x)| {
            x.local(optimum.get(k).unwrap())
                .unwrap()
                .iter()
                .fold(0.0f64, |m, v| m.max(v.abs()))
        })
        .fold(0.0, f64::max);
    assert!(
        worst < 1e-6,
        "the estimate is {worst:e} from the clean optimum"
    );
}

/// Streams `clean` with `false_closures` random false loop closures (`seed`) through the
/// documented recipe — each step's odometry first, then its closures through a
/// [`ClosureGate`](tether::pipeline::ClosureGate) (99.99 % gate, DCS on the admitted ones,
/// held-back closures retested every 50 steps and at the end) — and returns the RMS position
/// difference from the clean replay's estimate, with the gate's report and the number of
/// planted closures admitted.
fn gated_replay(clean: &Dataset, false_closures: usize, seed: u64) -> (f64, usize, usize, usize) {
    use tether::pipeline::{ClosureGate, GateOptions};
    let converge = |smoother: &mut Smoother| {
        *smoother.options_mut() = SmootherOptions::exact(30, 1e-12);
        smoother
            .update(FactorGraph::new(), Values::new(), &[])
            .unwrap();
    };
    let reference = {
        let replay = Replay::new(clean, ResidualConvention::G2o).unwrap();
        let mut smoother = Smoother::new(SmootherOptions::default());
        replay.stream(&mut smoother).unwrap();
        converge(&mut smoother);
        smoother.estimate()
    };
    let mut corrupted = clean.clone();
    let fraction = false_closures as f64 / corrupted.edges.len() as f64;
    let added = tether::sim::add_false_loop_closures(&mut corrupted, fraction, seed);
    assert_eq!(added, false_closures);
    let replay = Replay::new(&corrupted, ResidualConvention::G2o).unwrap();
    let mut smoother = Smoother::new(SmootherOptions::default());
    let mut gate = ClosureGate::new(GateOptions::default()).unwrap();
    for n in 0..replay.len() {
        let step = replay.step_parts(n, &smoother).unwrap();
        smoother.update(step.factors, step.values, &[]).unwrap();
        for (edge, closure) in step.closures {
            gate.offer(edge, closure);
        }
        gate.update(&mut smoother).unwrap();
    }
    let report = gate.finish(&mut smoother).unwrap();
    converge(&mut smoother);
    let estimate = smoother.estimate();
    let position = |v: &tether::graph::Variable| match v {
        tether::graph::Variable::Pose2(p) => nalgebra::Vector3::new(p.t.x, p.t.y, 0.0),
        tether::graph::Variable::Pose3(p) => p.translation,
        _ => unreachable!("pose graphs"),
    };
    let squares: f64 = reference
        .iter()
        .map(|(k, v)| (position(v) - position(estimate.get(k).unwrap())).norm_squared())
        .sum();
    let rms = (squares / reference.len() as f64).sqrt();
    let false_admitted = report
        .admitted
        .iter()
        .filter(|&&e| e >= clean.edges.len())
        .count();
    let true_held = report
        .held_back
        .iter()
        .filter(|&&e| e < clean.edges.len())
        .count();
    eprintln!(
        "seed {seed}: {rms:.2e} m RMS from the clean replay; {false_admitted} of {added} false closures admitted (with DCS), {true_held} true ones held back, {} readmitted, {} tests",
        report.readmitted, report.tests
    );
    (rms, false_admitted, true_held, report.readmitted)
}

#[test]
fn the_gate_then_dcs_recipe_streams_manhattan1000_with_false_closures() {
    let clean = crate::common::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/manhattan1000.g2o"),
    );
    for seed in [1, 2, 3] {
        let (rms, _, true_held, _) = gated_replay(&clean, 50, seed);
        assert!(rms > 0.0, "DCS is on the admitted closures");
        assert!(rms < 0.05, "seed {seed}: {rms} m from the clean replay");
        assert!(
            true_held <= 2,
            "seed {seed}: {true_held} true closures held back"
        );
    }
}

/// Seeds 1 and 7 admit the most false closures (3 and 2) of seeds 1–10.
#[test]
fn the_gate_then_dcs_recipe_streams_m3500_with_false_closures() {
    let Some(path) = crate::common::shared_dataset("carlone/input_M3500_g2o.g2o") else {
        return;
    };
    let clean = crate::common::load(&path);
    for seed in [1, 7] {
        let (rms, ..) = gated_replay(&clean, 50, seed);
        assert!(rms < 0.05, "seed {seed}: {rms} m from the clean replay");
    }
}

#[test]
#[ignore = "M3500 streamed over ten seeds (the table in guide::robust): cargo test --release --test suite -- --ignored the_gate_then_dcs_recipe_on_m3500 --nocapture"]
fn the_gate_then_dcs_recipe_on_m3500_over_ten_seeds() {
    let Some(path) = crate::common::shared_dataset("carlone/input_M3500_g2o.g2o") else {
        return;
    };
    let clean = crate::common::load(&path);
    for seed in 1..=10 {
        let (rms, ..) = gated_replay(&clean, 50, seed);
        assert!(rms < 0.05, "seed {seed}: {rms} m from the clean replay");
    }
}

/// A true closure refused while the estimate is off is admitted on a retest once a later
/// measurement corrects it; the gate's bad options are refused.
#[test]
fn a_held_back_closure_is_readmitted_when_the_evidence_agrees() {
    use nalgebra::Matrix3;
    use tether::factors::{BetweenSE2, PriorSE2};
    use tether::geometry::SE2;
    use tether::graph::{Key, Variable};
    use tether::pipeline::{ClosureGate, GateError, GateOptions};
    let conv = ResidualConvention::G2o;
    let info = Matrix3::from_diagonal_element(100.0);
    let mut smoother = Smoother::new(SmootherOptions::default());
    let mut first = FactorGraph::new();
    first
        .add(PriorSE2::new(
            Key(0),
            SE2::identity(),
            Matrix3::from_diagonal_element(1e6),
            conv,
        ))
        .unwrap();
    // Odometry that says 1 m where the robot drove 2 m.
    first
        .add(BetweenSE2::new(
            Key(0),
            Key(1),
            SE2::new(1.0, 0.0, 0.0),
            info,
            conv,
        ))
        .unwrap();
    let mut values = Values::new();
    values.insert(Key(0), Variable::Pose2(SE2::identity()));
    values.insert(Key(1), Variable::Pose2(SE2::new(1.0, 0.0, 0.0)));
    smoother.update(first, values, &[]).unwrap();
    let mut gate = ClosureGate::new(GateOptions {
        retest_every: 2,
        ..Default::default()
    })
    .unwrap();
    let mut closure = FactorGraph::new();
    closure
        .add(BetweenSE2::new(
            Key(0),
            Key(1),
            SE2::new(2.0, 0.0, 0.0),
            info,
            conv,
        ))
        .unwrap();
    let d2 = tether::pipeline::innovation_distance(&smoother, &closure).unwrap();
    // r = 1 m against a variance of 0.01 (odometry) + 0.01 (closure): d² = 50.
    assert!((d2 - 50.0).abs() < 1e-6, "{d2}");
    gate.offer(7, closure);
    gate.update(&mut smoother).unwrap();
    assert!(gate.report().admitted.is_empty());
    // A position fix at 2 m: the estimate now agrees with the held-back closure.
    let mut fix = FactorGraph::new();
    fix.add(PriorSE2::new(
        Key(1),
        SE2::new(2.0, 0.0, 0.0),
        Matrix3::from_diagonal_element(1e4),
        conv,
    ))
    .unwrap();
    smoother.update(fix, Values::new(), &[]).unwrap();
    gate.update(&mut smoother).unwrap();
    let report = gate.finish(&mut smoother).unwrap();
    assert_eq!(
        (report.admitted, report.readmitted, report.held_back),
        (vec![7], 1, vec![])
    );
    assert_eq!(report.tests, 2);
    for p in [0.0, 1.0, f64::NAN] {
        assert!(matches!(
            ClosureGate::new(GateOptions {
                probability: p,
                ..Default::default()
            }),
            Err(GateError::Probability(_))
        ));
    }
    let mut two = FactorGraph::new();
    two.add(BetweenSE2::new(Key(0), Key(1), SE2::identity(), info, conv))
        .unwrap();
    two.add(BetweenSE2::new(Key(0), Key(1), SE2::identity(), info, conv))
        .unwrap();
    assert!(matches!(
        tether::pipeline::innovation_distance(&smoother, &two),
        Err(GateError::NotOneFactor(2))
    ));
}

/// `tether replay --gate`: the held-back closures are the planted ones, by file line.
#[test]
fn replay_gate_holds_back_the_planted_closures() {
    let dir = crate::common::scratch_dir("replay-gate");
    let (graph, _, real, added) = crate::common::corrupted_manhattan1000(&dir, 0.03, 2);
    let report = dir.join("report.json");
    let out = crate::common::tether_ok([
        "replay",
        graph.to_str().unwrap(),
        "--gate",
        "0.9999",
        "--report",
        report.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains(&format!("{added} held back")), "{stdout}");
    assert!(stdout.contains("robust cost"), "{stdout}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let mut held: Vec<u64> = json["gate"]["held_back_lines"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l.as_u64().unwrap())
        .collect();
    held.sort_unstable();
    let (chi2, cost) = (
        json["final_chi2"].as_f64().unwrap(),
        json["final_robust_cost"].as_f64().unwrap(),
    );
    assert!(cost > 0.0 && cost <= chi2, "{cost} {chi2}");
    let reread = crate::common::load(&graph);
    let planted: Vec<u64> = reread.edges[real..].iter().map(|e| e.line as u64).collect();
    assert_eq!(held, planted);
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_tether"))
        .args(["replay", graph.to_str().unwrap(), "--gate", "1.5"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("expected a value in (0, 1)"));
    std::fs::remove_dir_all(&dir).unwrap();
}
