//! `--init auto`: the policy's choices on files where the defaults used to fail, and that it
//! keeps a good guess.

use crate::common::shared_dataset;
use tether::factors::ResidualConvention;
use tether::init::Initialisation;
use tether::io::{self, LoadOptions};
use tether::pipeline;
use tether::pipeline::{auto_initialisation, worst_rotation_residual};

fn choice(
    rel: &str,
    residual: ResidualConvention,
) -> Option<(tether::pipeline::AutoChoice, pipeline::Problem)> {
    let path = shared_dataset(rel)?;
    let (dataset, report) = io::load(&path, &LoadOptions::default()).unwrap();
    let problem = pipeline::build_problem(&dataset, residual).unwrap();
    Some((
        auto_initialisation(&dataset, &report, &problem, &Default::default()),
        problem,
    ))
}

#[test]
fn a_poor_guess_is_replaced_by_the_chordal_start_and_reaches_the_optimum() {
    // MIT from the file's guess stops at chi2 770.66; the optimum is 41.16. This runs the
    // CLI's recipe: `pipeline::initialise` with `Auto`, then the solve.
    let Some(path) = shared_dataset("se-sync/MIT.g2o") else {
        return;
    };
    let (dataset, report) = io::load(&path, &LoadOptions::default()).unwrap();
    let mut p = pipeline::build_problem(&dataset, ResidualConvention::G2o).unwrap();
    let done = tether::pipeline::initialise(
        &dataset,
        &report,
        &mut p,
        Initialisation::Auto,
        &Default::default(),
    )
    .unwrap();
    assert_eq!(
        done.chosen,
        Initialisation::Chordal,
        "{:?}",
        done.auto_reason
    );
    let summary = p.optimize(&tether::solve::Options::default()).unwrap();
    assert!(summary.final_chi2 <= 41.17, "{}", summary.final_chi2);
}

#[test]
fn a_good_guess_is_kept_and_a_landmark_graph_from_odometry_grows_incrementally() {
    if let Some((c, _)) = choice("g2o/intel.g2o", ResidualConvention::G2o) {
        assert_eq!(c.chosen, Initialisation::None, "{}", c.reason);
        assert!(c.reason.contains("good guess"), "{}", c.reason);
    }
    if let Some((c, _)) = choice("isam/victoriaPark.txt", ResidualConvention::G2o) {
        assert_eq!(c.chosen, Initialisation::Incremental, "{}", c.reason);
    }
}

#[test]
fn an_odometry_guess_with_consistent_rotations_is_kept_without_the_chordal_solve() {
    // SE-Sync's CSAIL and manhattan start from odometry at 32× and 2e5× their degrees of
    // freedom, but no rotation disagrees with its measurement by more than 0.11 and 0.41 rad:
    // LM reaches the optimum from there (40.555, 3549.04), and the chordal start, computed
    // and compared before, cost 35 % and 16 % more instructions than `--init none`.
    for (file, worst, optimum) in [
        ("se-sync/CSAIL.g2o", 0.11, 40.5552),
        ("se-sync/manhattan.g2o", 0.41, 3549.037),
    ] {
        let Some((c, mut p)) = choice(file, ResidualConvention::G2o) else {
            return;
        };
        assert_eq!(c.chosen, Initialisation::None, "{file}: {}", c.reason);
        assert!(c.reason.contains("rotations agree"), "{}", c.reason);
        let measured = worst_rotation_residual(&p).unwrap();
        assert!((measured - worst).abs() < 0.01, "{file}: {measured}");
        let summary = p.optimize(&tether::solve::Options::default()).unwrap();
        assert!(
            summary.final_chi2 < optimum,
            "{file}: {}",
            summary.final_chi2
        );
    }
    // Where the file's guess ends in a poor minimum, a heading is about π off a closure
    // (MIT 3.02 rad, M3500b and torus3D 3.14): the chordal start is taken.
    for file in [
        "se-sync/MIT.g2o",
        "carlone/M3500b.g2o",
        "se-sync/torus3D.g2o",
    ] {
        if let Some((c, p)) = choice(file, ResidualConvention::G2o) {
            let worst = worst_rotation_residual(&p).unwrap();
            assert!(worst > 3.0, "{file}: {worst}");
            assert_eq!(c.chosen, Initialisation::Chordal, "{file}: {}", c.reason);
        }
    }
}

/// With the loop closures suspect (GNC will run, or a kernel is on them) `auto` picks the
/// sequential odometry chain, which composes only edges between consecutive ids: every pose
/// of manhattan1000 is then its predecessor composed with the odometry between them.
#[test]
fn suspect_closures_start_from_the_odometry_chain() {
    use tether::init::Initialisation;
    use tether::pipeline::{InitialiseOptions, initialise};
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/manhattan1000.g2o");
    let (mut dataset, report) = tether::io::load(&path, &Default::default()).unwrap();
    tether::sim::add_false_loop_closures(&mut dataset, 0.2, 5);
    let mut problem = tether::pipeline::build_problem(&dataset, Default::default()).unwrap();
    let untouched = auto_initialisation(&dataset, &report, &problem, &Default::default());
    assert_ne!(untouched.chosen, Initialisation::Chain);
    let options = InitialiseOptions {
        suspect_closures: true,
        ..Default::default()
    };
    let done = initialise(
        &dataset,
        &report,
        &mut problem,
        Initialisation::Auto,
        &options,
    )
    .unwrap();
    assert_eq!(done.chosen, Initialisation::Chain, "{:?}", done.auto_reason);
    for e in problem
        .relative_poses
        .iter()
        .filter(|e| e.to.0 == e.from.0 + 1)
    {
        let (a, b) = (
            problem.values.pose2(e.from).unwrap(),
            problem.values.pose2(e.to).unwrap(),
        );
        let z = e.measurement.as_pose2().unwrap();
        let d = a.compose(z).between(b);
        assert!(
            d.t.norm() < 1e-9 && d.theta.abs() < 1e-9,
            "{:?} → {:?}",
            e.from,
            e.to
        );
    }
}

/// A landmark graph without vertex values whose odometry guess is good (a simulated run,
/// written without its vertex lines): `auto` solves from the odometry guess instead of growing
/// the graph incrementally, and reaches the incremental start's optimum.
#[test]
fn a_landmark_graph_from_a_good_odometry_guess_is_solved_from_it() {
    let dir = crate::common::scratch_dir("auto-odometry");
    let (with, without) = (dir.join("run.g2o"), dir.join("run-no-vertices.g2o"));
    crate::common::tether_ok([
        "simulate",
        "--steps",
        "2000",
        "--seed",
        "2",
        "-o",
        with.to_str().unwrap(),
    ]);
    let text: String = std::fs::read_to_string(&with)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with("VERTEX"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(&without, text).unwrap();
    let (dataset, report) = io::load(&without, &LoadOptions::default()).unwrap();
    assert!(report.vertices_from_odometry);
    let run = |init| {
        let mut p = pipeline::build_problem(&dataset, ResidualConvention::G2o).unwrap();
        let options = pipeline::PipelineOptions {
            init,
            ..Default::default()
        };
        pipeline::optimize(&dataset, &report, &mut p, &options).unwrap()
    };
    let auto = run(Initialisation::Auto);
    assert_eq!(auto.initialised.chosen, Initialisation::None);
    assert!(
        auto.initialised
            .auto_reason
            .as_deref()
            .is_some_and(|r| r.contains("odometry guess converges")),
        "{:?}",
        auto.initialised.auto_reason
    );
    let grown = run(Initialisation::Incremental);
    let rel = (auto.final_chi2 - grown.final_chi2).abs() / grown.final_chi2;
    assert!(rel < 1e-8, "{} vs {}", auto.final_chi2, grown.final_chi2);
    assert!(auto.summary.iterations <= 2 && auto.likely_local_minimum().is_none());
    std::fs::remove_dir_all(&dir).unwrap();
}
