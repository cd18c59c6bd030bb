//! GraphSLAM over simulated runs: the batch estimate beats the filters, the incremental mode
//! ends at the batch optimum, and the comparison reports every method on the same run.

use tether::experiments::compare::{CompareOptions, Method, compare};
use tether::experiments::graph_slam::{GraphSlamOptions, graph_slam};
use tether::sim::{SimConfig, simulate};

fn run(seed: u64) -> tether::sim::SimRun {
    simulate(&SimConfig {
        landmarks: 40,
        steps: 400,
        seed,
        ..SimConfig::default()
    })
}

#[test]
fn incremental_graph_slam_ends_at_the_batch_optimum() {
    let run = run(5);
    let tight = GraphSlamOptions {
        solver: tether::solve::Options {
            function_tolerance: 1e-12,
            ..Default::default()
        },
        ..GraphSlamOptions::default()
    };
    let batch = graph_slam(&run, &tight).unwrap();
    let incremental = graph_slam(
        &run,
        &GraphSlamOptions {
            reoptimise_every: Some(50),
            ..tight.clone()
        },
    )
    .unwrap();
    assert_eq!(batch.solves, 1);
    assert_eq!(incremental.solves, 8);
    let (b, i) = (
        batch.summary.as_ref().unwrap(),
        incremental.summary.as_ref().unwrap(),
    );
    assert!(b.converged && i.converged);
    let gap = (b.final_chi2 - i.final_chi2).abs() / b.final_chi2;
    assert!(
        gap < 1e-9,
        "chi2 {} vs {} ({gap:e})",
        b.final_chi2,
        i.final_chi2
    );
    let worst = batch
        .poses
        .iter()
        .zip(&incremental.poses)
        .map(|(a, b)| (a.t - b.t).norm())
        .fold(0.0, f64::max);
    assert!(worst < 1e-6, "poses differ by {worst} m");
    // Warm starts: the last re-optimisation starts near the optimum.
    assert!(
        i.iterations < b.iterations,
        "{} vs {}",
        i.iterations,
        b.iterations
    );
    // Between re-optimisations the online pose is the prediction; at a re-optimisation step
    // it is the optimised one.
    assert_eq!(incremental.online_poses.len(), run.steps.len() + 1);
    assert_eq!(incremental.pose_covariances.len(), run.steps.len() + 1);
}

/// GraphSLAM is the full-SLAM MAP estimate: over the same runs its trajectory error is below
/// EKF-SLAM's and SEIF's on average (a single run may go either way: the MAP minimises the
/// posterior cost, not the ATE), and its relative error, where smoothing pays most, on every run.
#[test]
fn graph_slam_is_the_most_accurate_of_the_three_on_the_same_runs() {
    let seeds = 1..=8;
    let mut mean_ate = [0.0; 3];
    for seed in seeds.clone() {
        let run = run(seed);
        let results = compare(
            &run,
            &[Method::Ekf, Method::Seif, Method::Graph],
            &CompareOptions::default(),
        )
        .unwrap();
        for (m, r) in mean_ate.iter_mut().zip(&results) {
            *m += r.accuracy.ate / seeds.clone().count() as f64;
        }
        let rpe: Vec<f64> = results.iter().map(|r| r.accuracy.rpe_translation).collect();
        assert!(
            rpe[2] < rpe[0] && rpe[2] < rpe[1],
            "seed {seed}: RPE {rpe:?}"
        );
        for r in &results {
            assert_eq!(r.poses.len(), run.steps.len() + 1);
            assert_eq!(
                r.landmarks.len(),
                results[0].landmarks.len(),
                "{:?}",
                r.method
            );
            assert!(r.landmarks.len() > run.landmarks.len() / 2);
            assert!(r.average_nees.is_some_and(f64::is_finite));
            assert!(r.peak_state_bytes > 0);
        }
    }
    let [ekf, seif, graph] = mean_ate;
    assert!(
        graph < ekf && graph < seif,
        "mean ATE: EKF {ekf}, SEIF {seif}, GraphSLAM {graph}"
    );
}
