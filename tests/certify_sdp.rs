//! The clarabel oracle (feature `sdp`): SE-Sync's dual SDP solved by an interior-point method
//! agrees with the certified optimum of F on small graphs, refutes a local minimum that the
//! certificate refutes, and refuses graphs too large for it.
#![cfg(feature = "sdp")]

#[path = "suite/common/mod.rs"]
mod common;

use common::{load, problem, shared_dataset};
use rand::{Rng, SeedableRng};
use tether::certify::{
    MAX_REFINE_SIDE, MAX_SDP_WORK, SdpError, StaircaseOptions, certify, sdp_dual_bound, staircase,
};
use tether::factors::ResidualConvention;
use tether::graph::Variable;
use tether::init::chordal_initialisation_with_points;
use tether::io::Dataset;
use tether::pipeline::Problem;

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
    // Clarabel's interior point alone stops 7e-6 (MIT), 3.6e-5 (CSAIL) and 4.8e-4 (intel)
    // relative from F* on an AMD EPYC with Debian's OpenBLAS 0.3.21 (1e-5 to 4e-5 on an
    // earlier machine): its last digits follow the BLAS kernels, hence the 1e-3 below. The
    // dense barrier path from its multipliers ends at a strictly feasible Λ whose Σ tr Λ is
    // within 1e-6 of F* (about 1e-9 here), and F* ≥ that bound is weak duality. smallGrid3D is
    // beyond clarabel's limit and takes the dense path from Λ = 0.
    for (file, poses) in [
        ("se-sync/intel.g2o", 300),
        ("se-sync/MIT.g2o", 300),
        ("se-sync/CSAIL.g2o", 300),
        ("se-sync/smallGrid3D.g2o", 125),
    ] {
        let Some(dataset) = prefix(file, poses) else {
            return;
        };
        let p = problem(&dataset, ResidualConvention::Chordal);
        let f = certified_optimum(&p);
        let bound = sdp_dual_bound(&p.relative_poses, &p.point_sightings, &p.values).unwrap();
        eprintln!("{file} ({poses}): F* {f:.10}, {bound:?}");
        if let Some(c) = &bound.clarabel {
            assert!(
                (c.dual_value - f).abs() < 1e-3 * f,
                "{file}: clarabel {} against F* {f}",
                c.dual_value
            );
            let verified = c.verified_lower_bound.unwrap();
            assert!(
                verified <= f && f - verified < 3e-3 * f,
                "{file}: {verified} against {f}"
            );
        }
        assert_eq!(bound.clarabel.is_none(), file.contains("smallGrid3D"));
        let lower = bound.refined.as_ref().and_then(|r| r.lower).unwrap();
        assert!(
            lower <= f && f - lower < 1e-6 * f,
            "{file}: dense path {lower} against F* {f}"
        );
        assert_eq!(bound.lower_bound(), Some(lower));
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
    let verified = bound.lower_bound().unwrap();
    let optimum = certified_optimum(&p);
    eprintln!("local F {local:.4}; SDP bound {verified:.8}; staircase {optimum:.8}");
    assert!(verified < 0.1 * local, "{verified} against {local}");
    assert!(verified <= optimum && optimum - verified < 1e-6 * optimum);
}

#[test]
fn a_graph_too_large_for_the_oracle_is_refused_with_the_limit() {
    // sphere2500: a 9999 × 9999 PSD matrix, beyond the dense path, and a chordal extension far
    // beyond clarabel's limit; refused after the symbolic analysis, before any solve.
    let Some(path) = shared_dataset("se-sync/sphere2500.g2o") else {
        return;
    };
    let p = problem(&load(&path), ResidualConvention::Chordal);
    let error = sdp_dual_bound(&p.relative_poses, &p.point_sightings, &p.values).unwrap_err();
    assert!(
        matches!(error, SdpError::TooLarge { work, poses: 2500, side: 9999, limit, max_side, .. }
            if work > limit && limit == MAX_SDP_WORK && max_side == MAX_REFINE_SIDE),
        "{error}"
    );
    assert!(
        error.to_string().contains("costs at most 150000")
            && error.to_string().contains("side of at most 2000"),
        "{error}"
    );
}
