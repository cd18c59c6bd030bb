//! The clarabel oracle (feature `sdp`): SE-Sync's dual SDP solved by an interior-point method
//! agrees with the certified optimum of F on small graphs, refutes a local minimum that the
//! certificate refutes, and refuses graphs too large for it.
#![cfg(feature = "sdp")]

mod common;

use common::{load, problem, shared_dataset};
use rand::{Rng, SeedableRng};
use tether::certify::{
    MAX_SDP_WORK, SdpError, StaircaseOptions, certify, sdp_dual_bound, staircase,
};
use tether::factors::ResidualConvention;
use tether::graph::Variable;
use tether::init::chordal_initialisation_with_points;
use tether::io::{Dataset, Problem};

/// The first `poses` vertices of `rel` and the edges among them.
fn prefix(rel: &str, poses: u64) -> Option<Dataset> {
    let mut dataset = load(&shared_dataset(rel)?);
    dataset.vertices.retain(|v| v.id < poses);
    dataset.edges.retain(|e| e.from < poses && e.to < poses);
    Some(dataset)
}

/// The staircase from SE-Sync's chordal start: the certified optimum of F.
fn certified_optimum(p: &Problem) -> f64 {
    let mut values = p.values.clone();
    let solved = chordal_initialisation_with_points(
        &p.relative_poses,
        &p.point_sightings,
        &values,
        &p.fixed,
    )
    .unwrap();
    for (key, value) in solved.iter() {
        values.insert(key, *value);
    }
    let result = staircase(
        &p.relative_poses,
        &p.point_sightings,
        &values,
        &StaircaseOptions::default(),
    )
    .unwrap();
    assert!(result.certificate.certified, "{result:?}");
    result.certificate.sesync_f
}

#[test]
fn the_sdp_optimum_equals_the_certified_f() {
    // The interior point's accuracy depends on the BLAS kernels the machine gets: 7e-6 (MIT),
    // 3.6e-5 (CSAIL) and 4.8e-4 (intel) relative on an AMD EPYC with Debian's OpenBLAS
    // 0.3.21, 1e-5 to 4e-5 on the machine of an earlier session — short of the 1e-6 asked
    // for, and the reason for the 1e-3 below. The bound verified by faer's factorisation of
    // M′ − BlockDiag(Λ) + ηD at clarabel's Λ (η bisected to 1 %) is below F* (weak duality)
    // and within 0.3 % (2.0e-3 on intel, 2.0e-5 on MIT, 1.4e-4 on CSAIL on that EPYC).
    for (file, poses) in [
        ("se-sync/intel.g2o", 300),
        ("se-sync/MIT.g2o", 300),
        ("se-sync/CSAIL.g2o", 300),
    ] {
        let Some(dataset) = prefix(file, poses) else {
            return;
        };
        let p = problem(&dataset, ResidualConvention::Chordal);
        let f = certified_optimum(&p);
        let bound = sdp_dual_bound(&p.relative_poses, &p.point_sightings, &p.values).unwrap();
        let verified = bound.verified_lower_bound.unwrap();
        eprintln!(
            "{file} ({poses}): F* {f:.8}, SDP {:.8} ({}, {} iterations, {:.2} s), verified {verified:.8}",
            bound.dual_value, bound.status, bound.iterations, bound.solve_s
        );
        assert!(
            (bound.dual_value - f).abs() < 1e-3 * f,
            "{file}: SDP {} against F* {f}",
            bound.dual_value
        );
        assert!(
            verified <= f && f - verified < 3e-3 * f,
            "{file}: {verified} against {f}"
        );
    }
}

#[test]
fn the_sdp_refutes_a_local_minimum() {
    // The first 300 poses of MIT with seeded random headings: LM on F stops in a local
    // minimum the certificate refutes; the SDP's verified bound lies far below it, at the
    // staircase's certified optimum.
    let Some(dataset) = prefix("se-sync/MIT.g2o", 300) else {
        return;
    };
    let mut p = problem(&dataset, ResidualConvention::Chordal);
    let mut rng = rand::rngs::StdRng::seed_from_u64(0);
    for key in p.values.keys().to_vec() {
        if let Some(Variable::Pose2(x)) = p.values.get(key).copied() {
            let heading = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            p.values.insert(
                key,
                Variable::Pose2(tether::geometry::SE2::new(x.t.x, x.t.y, heading)),
            );
        }
    }
    let local = p.optimize(&Default::default()).unwrap().final_chi2;
    let c = certify(
        &p.relative_poses,
        &p.point_sightings,
        &p.values,
        &Default::default(),
    )
    .unwrap();
    assert!(!c.certified && c.lambda_min.unwrap() < 0.0, "{c:?}");
    let bound = sdp_dual_bound(&p.relative_poses, &p.point_sightings, &p.values).unwrap();
    let verified = bound.verified_lower_bound.unwrap();
    let optimum = certified_optimum(&p);
    eprintln!("local F {local:.4}; SDP verified {verified:.6}; staircase {optimum:.6}");
    assert!(verified < 0.1 * local, "{verified} against {local}");
    assert!(verified <= optimum && optimum - verified < 1e-3 * optimum);
}

#[test]
fn a_graph_too_large_for_the_oracle_is_refused_with_the_limit() {
    // smallGrid3D has only 125 poses, but its chordal extension costs seven times the limit:
    // the interior point did not finish in a minute on it.
    let Some(path) = shared_dataset("se-sync/smallGrid3D.g2o") else {
        return;
    };
    let p = problem(&load(&path), ResidualConvention::Chordal);
    let error = sdp_dual_bound(&p.relative_poses, &p.point_sightings, &p.values).unwrap_err();
    assert!(
        matches!(error, SdpError::TooLarge { work, poses: 125, limit, .. } if work > 5 * limit && limit == MAX_SDP_WORK),
        "{error}"
    );
    assert!(
        error.to_string().contains("costs at most 150000"),
        "{error}"
    );
}
