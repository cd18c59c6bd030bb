//! SE-Sync's dual certificate: global optima certified at their published F, a planted local
//! minimum refuted with a negative eigenvalue, the data matrix's quadratic form equal to the
//! factor graph's F, and graphs the certificate does not cover refused with a reason.

use crate::common::{load, problem, shared_dataset};
use tether::certify::{CertifyError, CertifyOptions, certify};
use tether::factors::ResidualConvention;
use tether::init::chordal_initialisation_with_points;
use tether::solve::{Algorithm, Options};

fn tight() -> Options {
    Options {
        algorithm: Algorithm::LevenbergMarquardt,
        max_iterations: 200,
        function_tolerance: 1e-14,
        gradient_tolerance: 1e-12,
        step_tolerance: 1e-14,
        ..Options::default()
    }
}

/// Poses and landmarks from SE-Sync's chordal initialisation (landmarks in the same solve).
fn chordal_start(p: &mut tether::pipeline::Problem) {
    let solved = chordal_initialisation_with_points(
        &p.relative_poses,
        &p.point_sightings,
        &p.values,
        &p.fixed,
    )
    .unwrap();
    for (key, value) in solved.iter() {
        p.values.insert(key, *value);
    }
}

/// F optimised from the chordal initialisation (SE-Sync's own start), then certified.
fn certify_optimum(rel: &str) -> Option<tether::certify::Certificate> {
    let path = shared_dataset(rel)?;
    let mut p = problem(&load(&path), ResidualConvention::Chordal);
    chordal_start(&mut p);
    p.optimize(&tight()).unwrap();
    Some(
        certify(
            &p.relative_poses,
            &p.point_sightings,
            &p.values,
            &CertifyOptions::default(),
        )
        .unwrap(),
    )
}

/// The staircase with default options from the problem's values.
fn staircase_from(p: &tether::pipeline::Problem) -> tether::certify::Staircase {
    tether::certify::staircase(
        &p.relative_poses,
        &p.point_sightings,
        &p.values,
        &tether::certify::StaircaseOptions::default(),
    )
    .unwrap()
}

/// MIT with LM on F from the file's guess, where it stops in a local minimum (F ≈ 1298).
fn mit_local_minimum() -> Option<(tether::pipeline::Problem, tether::solve::Summary)> {
    let path = shared_dataset("se-sync/MIT.g2o")?;
    let mut p = problem(&load(&path), ResidualConvention::Chordal);
    let summary = p
        .optimize(&Options {
            max_iterations: 2000,
            ..Options::default()
        })
        .unwrap();
    Some((p, summary))
}

#[test]
fn standard_optima_are_certified_at_their_published_f() {
    // SE-Sync's published optimal values of F (Rosen et al. 2019, Table 1).
    for (file, published) in [
        ("se-sync/intel.g2o", 52.35),
        ("se-sync/CSAIL.g2o", 31.70),
        ("se-sync/MIT.g2o", 61.15),
        ("se-sync/smallGrid3D.g2o", 1025.4),
    ] {
        let Some(c) = certify_optimum(file) else {
            return;
        };
        assert!(c.certified, "{file}: {c:?}");
        assert!(
            (c.sesync_f - published).abs() < 5e-4 * published,
            "{file}: F = {} against {published}",
            c.sesync_f
        );
        let bound = c.suboptimality_bound.unwrap();
        assert!(bound < 1e-6 * c.sesync_f, "{file}: bound {bound}");
        assert!(c.stationarity < 1e-5, "{file}: {}", c.stationarity);
    }
}

#[test]
fn the_data_matrix_form_is_the_factor_graphs_f() {
    // tr(X M Xᵀ) at the file's values equals F summed over the chordal factors (landmark
    // sightings included, with their isotropic weights).
    for file in [
        "se-sync/CSAIL.g2o",
        "se-sync/smallGrid3D.g2o",
        "se-sync/MIT.g2o",
        "slam-course/simulation-pose-landmark.g2o",
        "isam/torus2000Points.txt",
    ] {
        let Some(path) = shared_dataset(file) else {
            return;
        };
        let dataset = load(&path);
        let p = problem(&dataset, ResidualConvention::Chordal);
        let c = certify(
            &p.relative_poses,
            &p.point_sightings,
            &p.values,
            &CertifyOptions::default(),
        )
        .unwrap();
        let f = tether::pipeline::objectives(&dataset, &p.values)
            .unwrap()
            .sesync_f;
        assert!(
            (c.sesync_f - f).abs() < 1e-9 * f,
            "{file}: {} against {f}",
            c.sesync_f
        );
    }
}

#[test]
fn a_local_minimum_is_refuted_with_a_descent_direction() {
    // MIT from the file's guess: LM on F converges to F ≈ 1298, twenty times the optimum.
    let Some((p, summary)) = mit_local_minimum() else {
        return;
    };
    assert!(
        summary.converged && summary.final_chi2 > 1000.0,
        "{summary:?}"
    );
    let c = certify(
        &p.relative_poses,
        &p.point_sightings,
        &p.values,
        &CertifyOptions::default(),
    )
    .unwrap();
    assert!(!c.certified, "{c:?}");
    let lambda = c.lambda_min.unwrap();
    assert!(lambda < -1.0, "λ_min {lambda}");
    assert!(c.lambda_min_converged && c.lambda_min_residual.unwrap() < 1e-3 * lambda.abs());
    assert!(c.suboptimality_bound.is_none());
    // The certified optimum from the chordal start, for contrast.
    let good = certify_optimum("se-sync/MIT.g2o").unwrap();
    assert!(good.certified && good.sesync_f < summary.final_chi2 / 20.0);
}

#[test]
fn inputs_the_certificate_does_not_cover_are_named() {
    let Some(path) = shared_dataset("se-sync/CSAIL.g2o") else {
        return;
    };
    let p = problem(&load(&path), ResidualConvention::Chordal);
    let key = p.relative_poses[0].from;
    let mut values = p.values.clone();
    values.insert(
        key,
        tether::graph::Variable::Point2(nalgebra::Vector2::zeros()),
    );
    assert_eq!(
        certify(
            &p.relative_poses,
            &p.point_sightings,
            &values,
            &CertifyOptions::default()
        )
        .unwrap_err(),
        CertifyError::NotAPose(key.0)
    );
    assert_eq!(
        certify(&[], &[], &p.values, &CertifyOptions::default()).unwrap_err(),
        CertifyError::NoMeasurements
    );
}

#[test]
fn the_cli_refuses_a_bearing_naming_the_line() {
    let dir = std::env::temp_dir().join(format!("tether-certify-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let graph = dir.join("landmarks.g2o");
    std::fs::write(
        &graph,
        "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nVERTEX_XY 2 1 1\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEDGE_SE2_XY 1 2 0 1 1 0 1\nEDGE_BEARING_SE2_XY 0 2 0.785 400\n",
    )
    .unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_tether"))
        .args(["certify", graph.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("landmarks.g2o:6: the certificate covers pose graphs")
            && stderr.contains("a landmark bearing (EDGE_BEARING_SE2_XY)"),
        "{stderr}"
    );
}

#[test]
fn the_staircase_takes_a_local_minimum_to_the_certified_optimum() {
    // MIT from the file's guess: LM on F stops at F ≈ 1298; the staircase climbs out of it
    // and ends at SE-Sync's published optimum, certified.
    let Some((p, summary)) = mit_local_minimum() else {
        return;
    };
    assert!(summary.final_chi2 > 1000.0, "{summary:?}");
    let result = staircase_from(&p);
    let c = &result.certificate;
    assert!(c.certified && result.stopped.is_none(), "{result:?}");
    // The same optimum as from SE-Sync's chordal start, to the certificate's accuracy.
    let good = certify_optimum("se-sync/MIT.g2o").unwrap();
    assert!(
        (c.sesync_f - good.sesync_f).abs() < 1e-6 * good.sesync_f,
        "F = {} against {}",
        c.sesync_f,
        good.sesync_f
    );
    // It had to climb: rank 2 refuted, a certified relaxation above it, then rounded.
    let ranks: Vec<usize> = result.levels.iter().map(|l| l.rank).collect();
    assert!(
        ranks.len() >= 3 && ranks[0] == 2 && ranks[1] == 3,
        "{ranks:?}"
    );
    assert_eq!(ranks.last(), Some(&2));
    assert!(result.levels[0].lambda_min.unwrap() < -1.0);
    // The relaxation's bound holds: F* ≥ lower bound, and the rounded F is within it.
    let lower = result.lower_bound.unwrap();
    assert!(lower <= good.sesync_f + 1e-9 && good.sesync_f - lower < 1e-5 * good.sesync_f);
    assert!(result.suboptimality_bound.unwrap() < 1e-5 * c.sesync_f);
}

#[test]
fn the_certificate_bound_is_a_lower_bound_on_the_optimum() {
    // Certified lower bounds never exceed F* (the chordal-start optimum), whatever the
    // translations' scale: intel's translations are tens of metres, CSAIL's a few.
    for file in ["se-sync/intel.g2o", "se-sync/CSAIL.g2o"] {
        let Some(c) = certify_optimum(file) else {
            return;
        };
        let lower = c.lower_bound.unwrap();
        assert!(lower <= c.sesync_f, "{file}: {lower} > {}", c.sesync_f);
        assert!(c.certified_eta.unwrap() <= c.eta_abs);
        assert!(
            (c.sesync_f - lower) < 1e-6 * c.sesync_f,
            "{file}: bound {}",
            c.sesync_f - lower
        );
    }
}

#[test]
fn the_cli_escapes_a_refuted_estimate_unless_told_not_to() {
    let Some(path) = shared_dataset("se-sync/MIT.g2o") else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("tether-staircase-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let run = |extra: &[&str], report: &str| {
        let report = dir.join(report);
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_tether"))
            .args(["certify", path.to_str().unwrap(), "--start", "file"])
            .args(extra)
            .args(["--report", report.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = std::fs::read_to_string(report).unwrap();
        serde_json::from_str::<serde_json::Value>(&text).unwrap()
    };
    let escaped = run(&[], "escaped.json");
    assert_eq!(escaped["certified"], true);
    let f = escaped["sesync_f"].as_f64().unwrap();
    assert!((f - 61.1541).abs() < 1e-3, "F = {f}");
    let ranks: Vec<u64> = escaped["staircase"]["levels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["rank"].as_u64().unwrap())
        .collect();
    assert!(
        ranks.starts_with(&[2, 3]) && ranks.last() == Some(&2),
        "{ranks:?}"
    );
    let refuted = run(&["--no-staircase"], "refuted.json");
    assert_eq!(refuted["certified"], false);
    assert!(refuted["lambda_min"].as_f64().unwrap() < -1.0);
    assert!(refuted["staircase"].is_null());
    assert!(refuted["sesync_f"].as_f64().unwrap() > 1000.0);
}

#[test]
fn landmark_graphs_are_certified_at_the_optimum_of_f() {
    // SE-Sync's F with landmarks as translation-like columns, from the chordal start: the
    // slam-course simulation (41 poses, 36 planar landmarks) and iSAM's torus2000Points
    // (1073 SE(3) poses, 20 points seen by POINT3), each certified with its bound below F.
    for (file, f_star) in [
        ("slam-course/simulation-pose-landmark.g2o", 504.049777),
        ("isam/torus2000Points.txt", 9014.147226),
    ] {
        let Some(c) = certify_optimum(file) else {
            return;
        };
        assert!(c.certified, "{file}: {c:?}");
        assert!(c.stationarity < 1e-6, "{file}: {}", c.stationarity);
        assert!(
            (c.sesync_f - f_star).abs() < 1e-8 * f_star,
            "{file}: F = {}",
            c.sesync_f
        );
        let lower = c.lower_bound.unwrap();
        assert!(
            lower <= c.sesync_f && c.sesync_f - lower < 1e-6 * c.sesync_f,
            "{file}: {lower}"
        );
    }
}

#[test]
#[ignore = "about 35 s in release: the staircase on 6969 poses and 151 landmarks"]
fn victoria_park_from_the_chordal_start_escapes_to_the_certified_optimum() {
    // LM on F from the chordal start stops at F ≈ 3.7e5; the staircase climbs to rank 4 and
    // rounds to F* ≈ 10287.91, which LM on F from the incremental initialisation's
    // optimum also reaches (README).
    let Some(path) = shared_dataset("isam/victoriaPark.txt") else {
        return;
    };
    let mut p = problem(&load(&path), ResidualConvention::Chordal);
    chordal_start(&mut p);
    let summary = p.optimize(&tight()).unwrap();
    assert!(summary.final_chi2 > 1e5, "{summary:?}");
    let result = staircase_from(&p);
    let c = &result.certificate;
    assert!(c.certified, "{result:?}");
    assert!((c.sesync_f - 10287.91).abs() < 0.01, "F = {}", c.sesync_f);
    eprintln!(
        "ranks {:?}, F {:.4}, {:.1} s",
        result.levels.iter().map(|l| l.rank).collect::<Vec<_>>(),
        c.sesync_f,
        result.time_s
    );
}

#[test]
fn the_smallest_eigenvalue_at_a_certified_optimum_converges_in_few_steps() {
    // MIT at its certified optimum: λ_min of S with the translations eliminated is positive
    // off the null space (4.1e-2), and shift-and-invert Lanczos reaches it in 9 steps with
    // residual 7.5e-7 (Lanczos on S itself had not converged after 1000).
    let Some(path) = shared_dataset("se-sync/MIT.g2o") else {
        return;
    };
    let mut p = problem(&load(&path), ResidualConvention::Chordal);
    chordal_start(&mut p);
    p.optimize(&tight()).unwrap();
    let c = certify(
        &p.relative_poses,
        &p.point_sightings,
        &p.values,
        &CertifyOptions {
            lambda_min: true,
            ..CertifyOptions::default()
        },
    )
    .unwrap();
    let lambda = c.lambda_min.unwrap();
    assert!(c.certified && lambda > 0.0, "{c:?}");
    assert!(
        c.lambda_min_converged && c.lanczos_iterations < 100,
        "{} steps",
        c.lanczos_iterations
    );
    assert!(c.lambda_min_residual.unwrap() < 1e-2 * lambda, "{c:?}");
}
