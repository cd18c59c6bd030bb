//! The smoother with default thresholds on the public datasets: the replay's final chi2 within
//! 0.1 % of the batch optimum. intel and M3500 run by default; the heavy files are ignored
//! (`cargo test --release --test suite incremental_shared:: -- --ignored --nocapture`). Rows skip when
//! `../shared/datasets` is absent.

use tether::factors::ResidualConvention;
use tether::incremental::{Smoother, SmootherOptions};
use tether::pipeline;
use tether::pipeline::Replay;
use tether::solve::{Options, optimize};

fn replay_is_near_the_optimum(rel: &str, convention: ResidualConvention) {
    let Some(path) = crate::common::shared_dataset(rel) else {
        return;
    };
    let dataset = crate::common::load(&path);
    let replay = Replay::new(&dataset, convention).unwrap();
    let mut smoother = Smoother::new(SmootherOptions::default());
    replay.stream(&mut smoother).unwrap();
    let problem = pipeline::build_problem(&dataset, convention).unwrap();
    let estimate = smoother.estimate();
    let chi2 = problem.graph.chi2(&estimate).unwrap();
    // The optimum of the basin the replay ended in (from the file's values LM stops in a worse
    // minimum on torus3D).
    let mut optimum = estimate.clone();
    optimize(
        &problem.graph,
        &mut optimum,
        &problem.fixed,
        &Options::default(),
    )
    .unwrap();
    let best = problem.graph.chi2(&optimum).unwrap();
    let excess = chi2 / best - 1.0;
    eprintln!(
        "{rel}: replay chi2 {chi2:.6} vs optimum {best:.6} ({:+.4} %)",
        100.0 * excess
    );
    assert!(
        excess < 1e-3,
        "{rel}: {:.4} % above the optimum",
        100.0 * excess
    );
}

#[test]
fn intel() {
    replay_is_near_the_optimum("se-sync/intel.g2o", ResidualConvention::Lie);
}

#[test]
fn m3500() {
    replay_is_near_the_optimum("carlone/input_M3500_g2o.g2o", ResidualConvention::Lie);
}

#[test]
#[ignore = "heavy: 10000 poses"]
fn city10000() {
    replay_is_near_the_optimum("se-sync/city10000.g2o", ResidualConvention::Lie);
}

#[test]
#[ignore = "heavy: 2500 poses in 3D"]
fn sphere2500() {
    replay_is_near_the_optimum("se-sync/sphere2500.g2o", ResidualConvention::Lie);
}

#[test]
#[ignore = "heavy: 5000 poses in 3D"]
fn torus3d() {
    replay_is_near_the_optimum("se-sync/torus3D.g2o", ResidualConvention::Lie);
}

#[test]
#[ignore = "heavy: 6969 poses, 151 landmarks"]
fn victoria_park() {
    replay_is_near_the_optimum("isam/victoriaPark.txt", ResidualConvention::G2o);
}
