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
