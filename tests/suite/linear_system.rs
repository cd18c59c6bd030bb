//! The exported linear system: `H = JᵀΩJ` computed independently from the exported `J` and
//! `Ω`, symmetric, Matrix Market round trips, and the marginals against a dense inverse of `H`.

use std::path::PathBuf;

use crate::common::{load, problem};
use nalgebra::DMatrix;
use sprs::CsMat;
use tether::factors::ResidualConvention;
use tether::graph::{Key, RobustKernel};
use tether::io;
use tether::pipeline;
use tether::sim::{PoseGraphWorld, generate_pose_graph};
use tether::solve::{
    Gauge, LinearSystem, Marginals, Options, column_matrix, optimize, write_matrix_market,
};

fn dense(m: &CsMat<f64>) -> DMatrix<f64> {
    let mut d = DMatrix::zeros(m.rows(), m.cols());
    for (v, (r, c)) in m.iter() {
        d[(r, c)] += *v;
    }
    d
}

fn max_abs(m: &DMatrix<f64>) -> f64 {
    m.iter().fold(0.0f64, |a, v| a.max(v.abs()))
}

fn check_system(p: &pipeline::Problem) {
    let s = LinearSystem::at(&p.graph, &p.values, &p.fixed, &Gauge::Auto).unwrap();
    let rows: usize = p.graph.factors().map(|f| f.residual_dim()).sum();
    assert_eq!(s.residuals.len(), rows);
    assert_eq!(s.jacobian.rows(), rows);
    assert_eq!(s.columns.len(), s.hessian.cols());
    let jt = s.jacobian.transpose_view().to_csc();
    let product: CsMat<f64> = &(&jt * &s.information) * &s.jacobian;
    let (h, jtoj) = (dense(&s.hessian), dense(&product));
    let scale = max_abs(&h);
    assert!(
        max_abs(&(&h - &jtoj)) <= 1e-10 * scale,
        "H differs from JᵀΩJ"
    );
    assert!(max_abs(&(&h - h.transpose())) == 0.0, "H is not symmetric");
    let jt_omega: CsMat<f64> = &jt * &s.information;
    let mut g = DMatrix::zeros(s.gradient.len(), 1);
    for (v, (row, col)) in jt_omega.iter() {
        g[(row, 0)] += v * s.residuals[col];
    }
    let gradient = DMatrix::from_column_slice(s.gradient.len(), 1, &s.gradient);
    assert!(max_abs(&(&g - &gradient)) <= 1e-10 * max_abs(&g).max(1.0));
}

fn shipped(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(rel)
}

#[test]
fn the_exported_hessian_is_jt_omega_j_in_2d_3d_and_with_robust_kernels() {
    let mut p2 = problem(
        &load(&shipped("datasets/manhattan1000.g2o")),
        ResidualConvention::G2o,
    );
    check_system(&p2);
    check_system(&problem(
        &load(&shipped("datasets/sphere400.g2o")),
        ResidualConvention::Lie,
    ));
    // With DCS on the loop closures at a point where some are down-weighted.
    for &id in &p2.loop_closures.clone() {
        p2.graph
            .set_factor_kernel(id, Some(RobustKernel::Dcs(0.01)))
            .unwrap();
    }
    check_system(&p2);
}

#[test]
fn matrix_market_files_read_back_to_the_same_matrices() {
    let p = problem(
        &load(&shipped("datasets/sphere400.g2o")),
        ResidualConvention::G2o,
    );
    let s = LinearSystem::at(&p.graph, &p.values, &p.fixed, &Gauge::Auto).unwrap();
    let dir = std::env::temp_dir().join(format!("tether-mtx-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (name, m) in [
        ("H", s.hessian.clone()),
        ("J", s.jacobian.clone()),
        ("g", column_matrix(&s.gradient)),
    ] {
        let path = dir.join(format!("{name}.mtx"));
        io::write_atomically(&path, |out| write_matrix_market(out, &m)).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("%%MatrixMarket matrix coordinate real general"));
        let back: CsMat<f64> = sprs::io::read_matrix_market::<f64, usize, _>(&path)
            .unwrap()
            .to_csc();
        assert_eq!(back, m, "{name}");
    }
}

/// The selected inverse and the joint marginal of distant poses (not in `L`'s pattern, so
/// computed by solves) against a dense inverse of the exported `H`.
#[test]
fn marginals_equal_the_dense_inverse_of_the_exported_hessian() {
    let dataset = generate_pose_graph(PoseGraphWorld::Manhattan, 120, 3);
    let mut p = problem(&dataset, ResidualConvention::G2o);
    optimize(&p.graph, &mut p.values, &p.fixed, &Options::default()).unwrap();
    let s = LinearSystem::at(&p.graph, &p.values, &p.fixed, &Gauge::Auto).unwrap();
    let covariance = dense(&s.hessian).try_inverse().unwrap();
    let marginals = Marginals::new(&p.graph, &p.values, &p.fixed).unwrap();
    let column_of = |key: Key| {
        s.columns
            .iter()
            .position(|&(k, c)| k == key && c == 0)
            .unwrap()
    };
    let keys = [Key(5), Key(60), Key(119)];
    let joint = marginals.joint(&keys).unwrap();
    let scale = max_abs(&covariance);
    for (a, &ka) in keys.iter().enumerate() {
        for (b, &kb) in keys.iter().enumerate() {
            let expected = covariance.view((column_of(ka), column_of(kb)), (3, 3));
            let got = joint.view((3 * a, 3 * b), (3, 3));
            assert!(max_abs(&(got - expected)) <= 1e-9 * scale, "{ka} {kb}");
        }
        let single = marginals.pose2(ka).unwrap();
        let expected = covariance.view((column_of(ka), column_of(ka)), (3, 3));
        assert!(
            max_abs(&(DMatrix::from_column_slice(3, 3, single.as_slice()) - expected))
                <= 1e-9 * scale
        );
    }
    // The gauge pose has none; a landmark is not a Pose2.
    assert!(marginals.pose2(Key(0)).is_err());
}
