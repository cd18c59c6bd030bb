//! Robust kernels against false loop closures: with 10 % random closures added by the same code
//! as `tether corrupt`, plain least squares ends far from the uncorrupted optimum and a robust
//! kernel with its default width recovers it.

use std::path::Path;

use nalgebra::Vector2;
use tether::eval::align_se2;
use tether::factors::{ResidualConvention, RobustKernel};
use tether::graph::{Key, Values};
use tether::io::{self, LoadOptions};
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
    let mut reference = io::build_problem(&clean, ResidualConvention::G2o).unwrap();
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
    let added = io::add_false_loop_closures(&mut corrupted, 0.1, 3);
    assert_eq!(added, 136);
    let solve = |kernel: Option<RobustKernel>| {
        let mut p = io::build_problem(&corrupted, ResidualConvention::G2o).unwrap();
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
