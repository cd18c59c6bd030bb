//! The automatic gauge holds exactly the directions the unary factors leave free: position
//! priors on two or more poses anchor a planar pose graph (no variable fixed), a single one
//! leaves the rotation about it (its pose's heading pinned), none leaves everything (the first
//! pose fixed). Each case ends at the pose-graph optimum moved into the priors' frame.

use std::path::{Path, PathBuf};

use crate::common::{load, problem, relative_difference, shared_dataset};
use nalgebra::Matrix2;
use tether::factors::{PositionPriorSE2, ResidualConvention};
use tether::geometry::SE2;
use tether::graph::{Key, Values, Variable};
use tether::solve::{Gauge, Options, PinnedDirections, Summary, optimize};

fn shipped(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// The optimum of the file's pose graph (gauge: its first pose) and its chi2.
fn pose_graph_optimum(path: &Path) -> (Values, f64) {
    let mut p = problem(&load(path), ResidualConvention::G2o);
    let options = Options {
        function_tolerance: 1e-12,
        ..Options::default()
    };
    let s = optimize(&p.graph, &mut p.values, &p.fixed, &options).unwrap();
    assert!(s.converged, "{s}");
    (p.values, s.final_chi2)
}

fn pose(values: &Values, key: Key) -> SE2 {
    *values.get(key).unwrap().as_pose2().unwrap()
}

/// The file's graph from its own initial guess with position priors at `motion · t_k` of the
/// optimum for every pose `k` in `prior_keys`.
fn solve_with_position_priors(
    path: &Path,
    optimum: &Values,
    motion: SE2,
    prior_keys: &[Key],
) -> (Values, Summary) {
    let mut p = problem(&load(path), ResidualConvention::G2o);
    for &k in prior_keys {
        let at = motion.act(&pose(optimum, k).t);
        p.graph
            .add(PositionPriorSE2::new(k, at, Matrix2::identity()))
            .unwrap();
    }
    // Converged tightly, so that positions can be compared and not only the cost.
    let options = Options {
        function_tolerance: 1e-12,
        ..Options::default()
    };
    let s = optimize(&p.graph, &mut p.values, &p.fixed, &options).unwrap();
    (p.values, s)
}

/// Largest position and heading difference between `values` and `motion · optimum`.
fn distance_to_moved_optimum(values: &Values, optimum: &Values, motion: SE2) -> (f64, f64) {
    let (mut dt, mut dtheta) = (0.0f64, 0.0f64);
    for (key, var) in values.iter() {
        let Variable::Pose2(x) = var else { continue };
        let expected = motion.compose(&pose(optimum, key));
        let e = expected.between(x);
        dt = dt.max(e.t.norm());
        dtheta = dtheta.max(e.theta.abs());
    }
    (dt, dtheta)
}

fn gps_case(path: &Path, priors: usize) {
    let (optimum, chi2) = pose_graph_optimum(path);
    let motion = SE2::new(35.0, -20.0, 0.7);
    let n = optimum.len() as u64;
    let keys: Vec<Key> = (0..priors as u64)
        .map(|i| Key(i * (n / priors as u64)))
        .collect();
    let (values, s) = solve_with_position_priors(path, &optimum, motion, &keys);
    assert!(s.converged, "{s}");
    assert!(s.gauge_fixed.is_empty() && s.pinned.is_empty(), "{s}");
    assert!(
        relative_difference(s.final_chi2, chi2) < 1e-6,
        "chi2 {} against the pose graph's {chi2}",
        s.final_chi2
    );
    let (dt, dtheta) = distance_to_moved_optimum(&values, &optimum, motion);
    assert!(dt < 1e-6 && dtheta < 1e-8, "{dt} m, {dtheta} rad off");
}

#[test]
fn position_priors_on_many_poses_anchor_the_graph_in_their_frame() {
    gps_case(&shipped("datasets/manhattan1000.g2o"), 20);
}

/// The case a user embedding tether met: 70 GPS-like priors on M3500 (truth shifted and
/// rotated) used to end 108 m off with pose 0 still held fixed.
#[test]
fn seventy_gps_priors_on_m3500_reach_the_optimum_in_their_frame() {
    let Some(path) = shared_dataset("carlone/input_M3500_g2o.g2o") else {
        return;
    };
    gps_case(&path, 70);
}

#[test]
fn a_single_position_prior_pins_the_heading_of_its_pose() {
    let path = shipped("datasets/manhattan1000.g2o");
    let (optimum, chi2) = pose_graph_optimum(&path);
    let key = Key(400);
    let initial_heading = pose(&problem(&load(&path), ResidualConvention::G2o).values, key).theta;
    let motion = SE2::new(5.0, 5.0, 0.0);
    let (values, s) = solve_with_position_priors(&path, &optimum, motion, &[key]);
    assert!(s.converged, "{s}");
    assert!(s.gauge_fixed.is_empty(), "{s}");
    assert_eq!(
        s.pinned,
        vec![PinnedDirections {
            key,
            directions: vec![2],
            motion_dim: 3,
            unary_factors: 1,
        }]
    );
    assert!(
        s.to_string()
            .contains("pinned coordinate(s) [2] of variable 400")
    );
    // The heading of the prior's pose is held; the rest is the optimum rotated about it.
    let x = pose(&values, key);
    assert_eq!(x.theta, initial_heading);
    assert!((x.t - motion.act(&pose(&optimum, key).t)).norm() < 1e-6);
    assert!(
        relative_difference(s.final_chi2, chi2) < 1e-9,
        "{}",
        s.final_chi2
    );
    let rotation = SE2::new(0.0, 0.0, initial_heading - pose(&optimum, key).theta);
    let about = SE2 { t: x.t, theta: 0.0 };
    let moved = about
        .compose(&rotation)
        .compose(&about.inverse())
        .compose(&motion);
    let (dt, dtheta) = distance_to_moved_optimum(&values, &optimum, moved);
    assert!(dt < 1e-6 && dtheta < 1e-8, "{dt} m, {dtheta} rad off");
}

#[test]
fn without_priors_the_first_pose_is_held_and_fixed_keys_replace_it() {
    let path = shipped("datasets/manhattan1000.g2o");
    let (optimum, chi2) = pose_graph_optimum(&path);
    let mut p = problem(&load(&path), ResidualConvention::G2o);
    let initial = pose(&p.values, Key(500));
    let options = Options {
        gauge: Gauge::Fixed(vec![Key(500)]),
        ..Options::default()
    };
    let s = optimize(&p.graph, &mut p.values, &p.fixed, &options).unwrap();
    assert_eq!(s.gauge_fixed, vec![Key(500)]);
    assert_eq!(pose(&p.values, Key(500)), initial);
    assert!(relative_difference(s.final_chi2, chi2) < 1e-9);
    // The default holds the first pose: the optimum above, reached with pose 0 unchanged.
    let p0 = problem(&load(&path), ResidualConvention::G2o);
    assert_eq!(pose(&optimum, Key(0)), pose(&p0.values, Key(0)));
}
