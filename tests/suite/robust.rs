//! Robust kernels against false loop closures: with 10 % random closures added by the same code
//! as `tether corrupt`, plain least squares ends far from the uncorrupted optimum and a robust
//! kernel with its default width recovers it.

use std::path::Path;

use nalgebra::Vector2;
use tether::eval::align_se2;
use tether::factors::{ResidualConvention, RobustKernel};
use tether::graph::{Key, Values};
use tether::io::{self, LoadOptions};
use tether::pipeline;
use tether::solve::{Options, optimize};

fn positions(values: &Values, n: usize) -> Vec<Vector2<f64>> {
    (0..n)
        .map(|k| values.get(Key(k as u64)).unwrap().as_pose2().unwrap().t)
        .collect()
}

fn ate(a: &[Vector2<f64>], b: &[Vector2<f64>]) -> f64 {
    let t = align_se2(a, b);
    (a.iter()
        .zip(b)
        .map(|(p, q)| (t.act(p) - q).norm_squared())
        .sum::<f64>()
        / a.len() as f64)
        .sqrt()
}

#[test]
fn a_robust_kernel_recovers_the_trajectory_from_ten_percent_false_closures() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/manhattan1000.g2o");
    let (clean, _) = io::load(&path, &LoadOptions::default()).unwrap();
    let n = clean.vertices.len();
    let mut reference = pipeline::build_problem(&clean, ResidualConvention::G2o).unwrap();
    optimize(
        &reference.graph,
        &mut reference.values,
        &reference.fixed,
        &Options::default(),
    )
    .unwrap();
    let truth = positions(&reference.values, n);
    let (lo, hi) = truth.iter().fold(
        (
            Vector2::repeat(f64::INFINITY),
            Vector2::repeat(f64::NEG_INFINITY),
        ),
        |(lo, hi), p| (lo.inf(p), hi.sup(p)),
    );
    let extent = (hi - lo).norm();

    let mut corrupted = clean.clone();
    let added = tether::sim::add_false_loop_closures(&mut corrupted, 0.1, 3);
    assert_eq!(added, 136);
    let solve = |kernel: Option<RobustKernel>| {
        let mut p = pipeline::build_problem(&corrupted, ResidualConvention::G2o).unwrap();
        p.graph.set_robust_kernel_all(kernel);
        optimize(&p.graph, &mut p.values, &p.fixed, &Options::default()).unwrap();
        ate(&positions(&p.values, n), &truth)
    };
    let plain = solve(None);
    eprintln!("extent {extent:.1} m; plain LM ATE {plain:.3} m");
    assert!(
        plain > 0.05 * extent,
        "plain least squares should be pulled far off: ATE {plain}"
    );
    let mut best = f64::INFINITY;
    for name in ["huber", "cauchy", "tukey", "geman-mcclure", "dcs"] {
        let e = solve(Some(name.parse().unwrap()));
        eprintln!(
            "{name}: ATE {e:.4} m ({:.3} % of the extent)",
            100.0 * e / extent
        );
        best = best.min(e);
    }
    assert!(
        best < 0.01 * extent,
        "no kernel recovered the trajectory: best ATE {best} m of {extent} m"
    );
}

/// The figures for the public graphs (`cargo test --release --test suite robust:: -- --ignored --nocapture`):
/// M3500 and sphere2500 with 10 % false closures. Both solves hold vertex 0 at the same value,
/// so positions compare without alignment.
#[test]
#[ignore]
fn corrupted_public_graph_figures() {
    for rel in ["carlone/input_M3500_g2o.g2o", "se-sync/sphere2500.g2o"] {
        let Some(path) = crate::common::shared_dataset(rel) else {
            return;
        };
        let (clean, _) = io::load(&path, &LoadOptions::default()).unwrap();
        let position = |v: &tether::graph::Variable| match v {
            tether::graph::Variable::Pose2(p) => nalgebra::Vector3::new(p.t.x, p.t.y, 0.0),
            tether::graph::Variable::Pose3(p) => p.translation,
            _ => nalgebra::Vector3::zeros(),
        };
        let solve = |d: &io::Dataset, kernel: Option<RobustKernel>| {
            let mut p = pipeline::build_problem(d, ResidualConvention::G2o).unwrap();
            p.graph.set_robust_kernel_all(kernel);
            let s = optimize(&p.graph, &mut p.values, &p.fixed, &Options::default()).unwrap();
            (
                p.values
                    .variables()
                    .iter()
                    .map(position)
                    .collect::<Vec<_>>(),
                s.iterations,
                s.total_s,
            )
        };
        let (truth, _, _) = solve(&clean, None);
        let (lo, hi) = truth.iter().fold(
            (
                nalgebra::Vector3::repeat(f64::INFINITY),
                nalgebra::Vector3::repeat(f64::NEG_INFINITY),
            ),
            |(lo, hi), p| (lo.inf(p), hi.sup(p)),
        );
        let extent = (hi - lo).norm();
        let mut corrupted = clean.clone();
        let added = tether::sim::add_false_loop_closures(&mut corrupted, 0.1, 1);
        let rmse = |a: &[nalgebra::Vector3<f64>]| {
            (a.iter()
                .zip(&truth)
                .map(|(p, q)| (p - q).norm_squared())
                .sum::<f64>()
                / a.len() as f64)
                .sqrt()
        };
        let mut line = format!("{rel}: {added} false closures, extent {extent:.1} m;");
        for kernel in [
            None,
            Some("huber"),
            Some("cauchy"),
            Some("dcs"),
            Some("geman-mcclure"),
        ] {
            let (est, its, secs) = solve(&corrupted, kernel.map(|k| k.parse().unwrap()));
            let e = rmse(&est);
            line += &format!(
                " {}: ATE {e:.3} m ({:.2} %, {its} its, {secs:.2} s);",
                kernel.unwrap_or("plain"),
                100.0 * e / extent
            );
        }
        println!("{line}");
    }
}

/// The default pipeline with a kernel on the loop closures (`tether optimize --robust
/// loop-closures=dcs:1`) on M3500 with 10 % false closures: `auto` starts from the sequential
/// odometry chain — not the chordal relaxation, which the false closures corrupt (33.5 m off
/// before this policy) — and DCS ends at the clean optimum, with no "likely a local minimum"
/// warning.
#[test]
fn the_default_pipeline_with_a_kernel_survives_false_closures_on_m3500() {
    use tether::init::Initialisation;
    use tether::pipeline::{self, PipelineOptions};
    let Some(path) = crate::common::shared_dataset("carlone/input_M3500_g2o.g2o") else {
        return;
    };
    let (clean, report) = io::load(&path, &LoadOptions::default()).unwrap();
    let n = clean.vertices.len();
    let mut reference = pipeline::build_problem(&clean, ResidualConvention::G2o).unwrap();
    let options = PipelineOptions::default();
    pipeline::optimize(&clean, &report, &mut reference, &options).unwrap();
    let mut corrupted = clean.clone();
    assert_eq!(
        tether::sim::add_false_loop_closures(&mut corrupted, 0.1, 3),
        545
    );
    let mut problem = pipeline::build_problem(&corrupted, ResidualConvention::G2o).unwrap();
    for &id in &problem.loop_closures.clone() {
        problem
            .graph
            .set_factor_kernel(id, Some(RobustKernel::Dcs(1.0)))
            .unwrap();
    }
    let outcome = pipeline::optimize(&corrupted, &report, &mut problem, &options).unwrap();
    assert_eq!(outcome.initialised.chosen, Initialisation::Chain);
    assert!(outcome.summary.converged, "{}", outcome.summary);
    // the warning reads the robust cost, not the false closures' unweighted chi2
    assert!(outcome.final_cost() < 0.01 * outcome.final_chi2);
    assert_eq!(
        outcome.likely_local_minimum(),
        None,
        "cost {}",
        outcome.final_cost()
    );
    let (a, b) = (
        positions(&problem.values, n),
        positions(&reference.values, n),
    );
    let rms = (a
        .iter()
        .zip(&b)
        .map(|(p, q)| (p - q).norm_squared())
        .sum::<f64>()
        / n as f64)
        .sqrt();
    eprintln!(
        "M3500 + 545 false closures, DCS from the chain: {rms:.4} m RMS from the clean optimum"
    );
    assert!(rms < 0.05, "{rms} m from the clean optimum");
}
