//! SE-Sync's dual certificate: global optima certified at their published F, a planted local
//! minimum refuted with a negative eigenvalue, the data matrix's quadratic form equal to the
//! factor graph's F, and graphs the certificate does not cover refused with a reason.

mod common;

use common::{load, problem, shared_dataset};
use tether::certify::{CertifyError, CertifyOptions, certify};
use tether::factors::ResidualConvention;
use tether::init::chordal_initialisation;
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

/// F optimised from the chordal initialisation (SE-Sync's own start), then certified.
fn certify_optimum(rel: &str) -> Option<tether::certify::Certificate> {
    let path = shared_dataset(rel)?;
    let mut p = problem(&load(&path), ResidualConvention::Chordal);
    p.values = chordal_initialisation(&p.relative_poses, &p.values, &p.fixed).unwrap();
    p.optimize(&tight()).unwrap();
    Some(certify(&p.relative_poses, &p.values, &CertifyOptions::default()).unwrap())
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
    // tr(X M Xᵀ) at the file's values equals F summed over the chordal factors.
    for file in [
        "se-sync/CSAIL.g2o",
        "se-sync/smallGrid3D.g2o",
        "se-sync/MIT.g2o",
    ] {
        let Some(path) = shared_dataset(file) else {
            return;
        };
        let dataset = load(&path);
        let p = problem(&dataset, ResidualConvention::Chordal);
        let c = certify(&p.relative_poses, &p.values, &CertifyOptions::default()).unwrap();
        let f = tether::io::objectives(&dataset, &p.values)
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
    let Some(path) = shared_dataset("se-sync/MIT.g2o") else {
        return;
    };
    let mut p = problem(&load(&path), ResidualConvention::Chordal);
    let summary = p
        .optimize(&Options {
            max_iterations: 2000,
            ..Options::default()
        })
        .unwrap();
    assert!(
        summary.converged && summary.final_chi2 > 1000.0,
        "{summary:?}"
    );
    let c = certify(&p.relative_poses, &p.values, &CertifyOptions::default()).unwrap();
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
        certify(&p.relative_poses, &values, &CertifyOptions::default()).unwrap_err(),
        CertifyError::NotAPose(key.0)
    );
    assert_eq!(
        certify(&[], &p.values, &CertifyOptions::default()).unwrap_err(),
        CertifyError::NoMeasurements
    );
}

#[test]
fn the_cli_refuses_a_landmark_graph_naming_the_line() {
    let dir = std::env::temp_dir().join(format!("tether-certify-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let graph = dir.join("landmarks.g2o");
    std::fs::write(
        &graph,
        "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nVERTEX_XY 2 1 1\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEDGE_SE2_XY 1 2 0 1 1 0 1\n",
    )
    .unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_tether"))
        .args(["certify", graph.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("landmarks.g2o:5: the certificate covers pose graphs")
            && stderr.contains("a landmark position (EDGE_SE2_XY)"),
        "{stderr}"
    );
}

#[test]
fn the_staircase_takes_a_local_minimum_to_the_certified_optimum() {
    // MIT from the file's guess: LM on F stops at F ≈ 1298; the staircase climbs out of it
    // and ends at SE-Sync's published optimum, certified.
    let Some(path) = shared_dataset("se-sync/MIT.g2o") else {
        return;
    };
    let mut p = problem(&load(&path), ResidualConvention::Chordal);
    let summary = p
        .optimize(&Options {
            max_iterations: 2000,
            ..Options::default()
        })
        .unwrap();
    assert!(summary.final_chi2 > 1000.0, "{summary:?}");
    let result = tether::certify::staircase(
        &p.relative_poses,
        &p.values,
        &tether::certify::StaircaseOptions::default(),
    )
    .unwrap();
    for level in &result.levels {
        eprintln!("{level:?}");
    }
    eprintln!("{:?} {:?}", result.certificate, result.stopped);
    assert!(result.certificate.certified, "{:?}", result.certificate);
    assert!(
        (result.certificate.sesync_f - 61.15).abs() < 5e-4 * 61.15,
        "F = {}",
        result.certificate.sesync_f
    );
    assert!(result.levels.len() >= 3 && result.levels[1].rank == 3);
}
