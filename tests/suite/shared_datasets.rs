//! tether against independent figures on the public datasets in ../shared/datasets:
//! the initial chi2 under each convention equals ../shared/peers/objectives.py's evaluation
//! (printed to 10 significant digits), and optimisation reaches the peers' optima.
//! Each test skips with a message when the shared folder is absent.

use crate::common::{load, problem, relative_difference, shared_dataset};
use tether::factors::ResidualConvention;
use tether::init::chordal_initialisation;
use tether::io;
use tether::pipeline;
use tether::solve::{Algorithm, Options, optimize};

/// (file, chi2 g2o, chi2 log-map, SE-Sync F) at the file's vertices, from objectives.py.
const INITIAL_OBJECTIVES: &[(&str, f64, f64, f64)] = &[
    ("se-sync/MIT.g2o", 4414181663.0, 7097320711.0, 649214.8419),
    (
        "se-sync/city10000.g2o",
        654162688.5,
        718462431.2,
        654605675.8,
    ),
    ("se-sync/intel.g2o", 551.7357308, 553.9957956, 588.6219929),
    (
        "se-sync/smallGrid3D.g2o",
        115957.9979,
        167788.6669,
        120559.7984,
    ),
    (
        "se-sync/sphere2500.g2o",
        2547810.899,
        2611315.424,
        2577260.054,
    ),
    (
        "se-sync/tinyGrid3D.g2o",
        213.0643706,
        286.6357471,
        256.3289732,
    ),
    ("se-sync/torus3D.g2o", 2946826.539, 4801230.349, 3772248.036),
    ("carlone/M3500a.g2o", 58265012.56, 75313350.13, 58293186.62),
    ("carlone/M3500b.g2o", 41329876.89, 52460606.63, 41349680.65),
    (
        "carlone/input_INTEL_g2o.g2o",
        5149721.045,
        6700336.822,
        1282533.138,
    ),
    (
        "carlone/input_M3500_g2o.g2o",
        2566667.659,
        2634712.545,
        2571450.406,
    ),
    (
        "carlone/input_M3500b_g2o.g2o",
        41329876.89,
        52460606.63,
        41349680.65,
    ),
    (
        "carlone/CSAIL_P_toro.graph",
        1310652.54,
        1339919.662,
        181208.595,
    ),
    ("g2o/intel.g2o", 1331.498898, 1331.512461, 1845.02528),
    (
        "g2o/manhattanOlson3500.g2o",
        69142.94241,
        70762.08832,
        69951.11114,
    ),
    (
        "vertigo/manhattanOlson3500_Olson.g2o",
        2566434.291,
        2634475.772,
        2570979.05,
    ),
    ("vertigo/ring.g2o", 2041063.925, 2042707.625, 2041096.932),
    (
        "gtsam/pose2example.txt",
        6.8523916,
        6.860192969,
        8.925687621,
    ),
    (
        "gtsam/noisyToyGraph.txt",
        0.7832750199,
        0.7833220407,
        0.7850186466,
    ),
    (
        "gtsam/pose3example.txt",
        95358.59347,
        129882.6458,
        114276.3944,
    ),
    (
        "gtsam/pose3example-grid.txt",
        225.0315761,
        255.8820862,
        255.823272,
    ),
    (
        "gtsam/toyExample.g2o",
        1700.022498,
        4180.649296,
        2600.089991,
    ),
    ("gtsam/Klaus3.g2o", 0.2146304673, 0.2219331013, 0.2219321419),
    ("gtsam/w100.graph", 76.95273122, 77.08915002, 79.64252933),
    (
        "slam-course/intel.g2o",
        1795139.006,
        1806721.047,
        1881883.641,
    ),
    (
        "slam-course/simulation-pose-pose.g2o",
        138862238.4,
        146272796.2,
        20950056.92,
    ),
];

#[test]
fn initial_chi2_matches_the_independent_evaluator_on_every_pose_graph() {
    let mut checked = 0;
    for &(file, g2o, lie, f) in INITIAL_OBJECTIVES {
        let Some(path) = shared_dataset(file) else {
            return;
        };
        let dataset = load(&path);
        let values = pipeline::initial_values_from_vertices(&dataset);
        let o = pipeline::objectives(&dataset, &values).unwrap();
        for (name, ours, reference) in [
            ("g2o", o.chi2_g2o, g2o),
            ("lie", o.chi2_lie, lie),
            ("F", o.sesync_f, f),
        ] {
            assert!(
                relative_difference(ours, reference) < 1e-9,
                "{file} {name}: {ours} vs {reference}"
            );
        }
        checked += 1;
    }
    assert_eq!(checked, INITIAL_OBJECTIVES.len());
}

fn optimised_chi2(
    file: &str,
    convention: ResidualConvention,
    chordal_init: bool,
    algorithm: Algorithm,
) -> Option<(f64, usize)> {
    let path = shared_dataset(file)?;
    let dataset = load(&path);
    let mut p = problem(&dataset, convention);
    if chordal_init {
        p.values = chordal_initialisation(&p.relative_poses, &p.values, &p.fixed).unwrap();
    }
    let options = Options {
        algorithm,
        ..Options::default()
    };
    let summary = optimize(&p.graph, &mut p.values, &p.fixed, &options).unwrap();
    assert!(summary.converged, "{file}: {:?}", summary.stop_reason);
    Some((summary.final_chi2, summary.iterations))
}

/// g2o's optima as ../shared/peers/README.md lists them (6 significant digits).
#[test]
fn reaches_the_g2o_optimum_on_2d_files() {
    for (file, g2o_optimum, g2o_gn_iterations) in [
        ("se-sync/intel.g2o", 45.0047, 3),
        ("vertigo/ring.g2o", 11.1631, 6),
        ("carlone/input_M3500_g2o.g2o", 137.913, 6),
        ("g2o/intel.g2o", 546.461, 3),
        ("carlone/CSAIL_P_toro.graph", 38.9563, 5),
    ] {
        let Some((gn, gn_iterations)) =
            optimised_chi2(file, ResidualConvention::G2o, false, Algorithm::GaussNewton)
        else {
            return;
        };
        let (lm, lm_iterations) = optimised_chi2(
            file,
            ResidualConvention::G2o,
            false,
            Algorithm::LevenbergMarquardt,
        )
        .unwrap();
        assert!(
            relative_difference(gn, g2o_optimum) < 5e-6,
            "{file} GN {gn} vs g2o {g2o_optimum}"
        );
        assert!(
            relative_difference(lm, gn) < 1e-6,
            "{file} LM {lm} vs GN {gn}"
        );
        assert!(
            lm_iterations <= gn_iterations + 2,
            "{file}: LM took {lm_iterations}, GN {gn_iterations}"
        );
        assert!(
            gn_iterations <= g2o_gn_iterations + 1,
            "{file}: GN took {gn_iterations}, g2o {g2o_gn_iterations}"
        );
    }
}

/// With the log-map residual the optimum is GTSAM's; with g2o's it is g2o's (they differ in 3D).
#[test]
fn sphere2500_reaches_gtsam_and_g2o_optima() {
    let Some((lie, _)) = optimised_chi2(
        "se-sync/sphere2500.g2o",
        ResidualConvention::Lie,
        false,
        Algorithm::LevenbergMarquardt,
    ) else {
        return;
    };
    assert!(relative_difference(lie, 1351.40) < 5e-6, "lie {lie}");
    let (g2o, _) = optimised_chi2(
        "se-sync/sphere2500.g2o",
        ResidualConvention::G2o,
        false,
        Algorithm::LevenbergMarquardt,
    )
    .unwrap();
    assert!(relative_difference(g2o, 727.149) < 5e-6, "g2o {g2o}");
}

/// SE-Sync's certified optima (IJRR 2019, Table 1/2), to the printed digits, from chordal initialisation.
#[test]
fn chordal_objective_reaches_the_sesync_optima() {
    for (file, published, digits) in [
        ("se-sync/intel.g2o", 52.35, 4),
        ("se-sync/CSAIL.g2o", 31.70, 4),
        ("se-sync/sphere2500.g2o", 1687.0, 4),
    ] {
        let Some((f, _)) = optimised_chi2(
            file,
            ResidualConvention::Chordal,
            true,
            Algorithm::LevenbergMarquardt,
        ) else {
            return;
        };
        let rounded = format!("{:.*e}", digits - 1, f);
        assert_eq!(
            rounded,
            format!("{:.*e}", digits - 1, published),
            "{file}: F = {f}"
        );
    }
}

/// Where the file's guess leads GN into a poor basin, chordal initialisation finds a much lower optimum.
#[test]
fn chordal_initialisation_escapes_the_mit_local_minimum() {
    let Some((from_file, _)) = optimised_chi2(
        "se-sync/MIT.g2o",
        ResidualConvention::G2o,
        false,
        Algorithm::GaussNewton,
    ) else {
        return;
    };
    let (from_chordal, _) = optimised_chi2(
        "se-sync/MIT.g2o",
        ResidualConvention::G2o,
        true,
        Algorithm::LevenbergMarquardt,
    )
    .unwrap();
    assert!(
        relative_difference(from_file, 770.664) < 1e-5,
        "GN from the file: {from_file}"
    );
    assert!(from_chordal < 50.0, "from chordal: {from_chordal}");
}

/// The heavy files: run with `cargo test --release -- --ignored`.
#[test]
#[ignore]
fn heavy_files_reach_published_optima() {
    for (file, conv, init, expected, tol) in [
        (
            "se-sync/city10000.g2o",
            ResidualConvention::G2o,
            false,
            511.985,
            5e-6,
        ),
        (
            "se-sync/city10000.g2o",
            ResidualConvention::Chordal,
            true,
            638.6,
            1e-4,
        ),
        (
            "se-sync/manhattan.g2o",
            ResidualConvention::Chordal,
            true,
            6432.0,
            2e-4,
        ),
        (
            "se-sync/torus3D.g2o",
            ResidualConvention::Chordal,
            true,
            24230.0,
            2e-4,
        ),
    ] {
        let Some((chi2, _)) = optimised_chi2(file, conv, init, Algorithm::LevenbergMarquardt)
        else {
            return;
        };
        assert!(
            relative_difference(chi2, expected) < tol,
            "{file} {conv:?}: {chi2} vs {expected}"
        );
    }
}

/// Poses and landmarks (VERTEX_XY, EDGE_SE2_XY): the initial chi2 that RustRobotics' tests assert
/// (3030.31) and g2o's optimum (474.1, GTSAM 474.104).
#[test]
fn pose_landmark_graph_reaches_the_g2o_optimum() {
    let Some(path) = shared_dataset("slam-course/simulation-pose-landmark.g2o") else {
        return;
    };
    let dataset = load(&path);
    let mut p = problem(&dataset, ResidualConvention::G2o);
    let summary = optimize(&p.graph, &mut p.values, &p.fixed, &Options::default()).unwrap();
    assert!(
        relative_difference(summary.initial_chi2, 3030.31) < 2e-6,
        "{}",
        summary.initial_chi2
    );
    assert!(
        relative_difference(summary.final_chi2, 474.1) < 1e-4,
        "{}",
        summary.final_chi2
    );
    assert_eq!(summary.gauge_fixed.len(), 1);
    assert!(
        p.values
            .get(summary.gauge_fixed[0])
            .unwrap()
            .as_pose2()
            .is_some(),
        "the gauge is a pose, not a landmark"
    );
}

/// iSAM's M3500 holds g2o's numbers as square-root information, so its information is 44.72×
/// g2o's: the same optimum, with chi2 scaled by exactly 44.72135955.
#[test]
fn isam_manhattan_is_the_g2o_manhattan_with_squared_information() {
    let Some(isam) = shared_dataset("isam/manhattanOlson3500.txt") else {
        return;
    };
    let g2o = shared_dataset("g2o/manhattanOlson3500.g2o").unwrap();
    let (a, _) = optimised_chi2_from(&isam);
    let (b, _) = optimised_chi2_from(&g2o);
    assert!(
        relative_difference(a / 44.72135955, b) < 1e-6,
        "{a} / 44.72 vs {b}"
    );
}

fn optimised_chi2_from(path: &std::path::Path) -> (f64, usize) {
    let dataset = load(path);
    let mut p = problem(&dataset, ResidualConvention::G2o);
    let s = optimize(&p.graph, &mut p.values, &p.fixed, &Options::default()).unwrap();
    (s.final_chi2, s.iterations)
}

/// GTSAM's example.graph (TORO poses plus `BR` bearing-range lines to 24 landmarks without
/// vertex lines): tether starts where GTSAM 4.3's `load2D` starts (2·error 4478.145489542775)
/// and, under the log-map residual GTSAM uses, ends at GTSAM's LM optimum 559.0483261186 (the
/// figures from ../shared/peers' venv, GTSAM 4.3.0); with and without landmark elimination.
#[test]
fn gtsam_bearing_range_example_reaches_gtsam_optimum() {
    let Some(path) = shared_dataset("gtsam/example.graph") else {
        return;
    };
    let dataset = load(&path);
    assert_eq!(dataset.format, io::Format::Toro);
    for elimination in [
        tether::linear::Elimination::Off,
        tether::linear::Elimination::On,
    ] {
        let mut p = problem(&dataset, ResidualConvention::Lie);
        assert_eq!(
            p.values.len(),
            95 + 24,
            "landmarks start at their first sighting"
        );
        let options = Options {
            elimination,
            ..Options::default()
        };
        let s = optimize(&p.graph, &mut p.values, &p.fixed, &options).unwrap();
        assert!(
            relative_difference(s.initial_chi2, 4478.145489542775) < 1e-9,
            "{}",
            s.initial_chi2
        );
        assert!(
            relative_difference(s.final_chi2, 559.0483261186) < 1e-9,
            "{}",
            s.final_chi2
        );
        assert_eq!(
            s.schur.is_some(),
            elimination == tether::linear::Elimination::On
        );
    }
    // Written back as TORO (BR lines kept) and as g2o (landmarks as VERTEX_XY), then read again.
    for format in [io::Format::Toro, io::Format::G2o] {
        let mut text = Vec::new();
        io::write_dataset(&mut text, &dataset, None, format).unwrap();
        let (again, _) = io::parse(
            std::str::from_utf8(&text).unwrap(),
            std::path::Path::new("again"),
            &io::LoadOptions::default(),
        )
        .unwrap();
        assert_eq!(again.edges.len(), dataset.edges.len());
        for (a, b) in again.edges.iter().zip(&dataset.edges) {
            assert_eq!(a.measurement, b.measurement);
        }
    }
}

/// Victoria Park from iSAM's odometry is non-convex: plain LM ends in a poor minimum (g2o's LM
/// too: 503459 on the same file), while growing the graph in pose order and re-optimising every
/// 500 poses reaches the minimum g2o 2.3 then confirms, 6184.120626 (g2o started from tether's
/// result moves by 2e-12), at a fraction of plain LM's cost.
#[test]
fn victoria_park_from_the_incremental_initialisation() {
    let Some(path) = shared_dataset("isam/victoriaPark.txt") else {
        return;
    };
    let dataset = load(&path);
    let options = Options::default();
    let (values, report) = tether::pipeline::incremental_initialisation(
        &dataset,
        ResidualConvention::G2o,
        &options,
        500,
    )
    .unwrap();
    assert_eq!(report.stages, 13);
    let mut p = problem(&dataset, ResidualConvention::G2o);
    p.values = values;
    let s = optimize(&p.graph, &mut p.values, &p.fixed, &options).unwrap();
    assert!(s.converged && s.iterations <= 6, "{s}");
    assert!(
        relative_difference(s.final_chi2, 6184.120626) < 1e-8,
        "{}",
        s.final_chi2
    );
}
