//! `linear::limit_threads` caps the threads of tether's one-off work (its own test binary: the
//! limit is process-wide). Under a limit of 1 the chordal start of graphs large enough to
//! overlap its two factorisations (2D poses, 2D poses with landmarks, 3D poses) gives bit for
//! bit what it gives on two threads.

use nalgebra::{UnitQuaternion, Vector2, Vector3};
use tether::geometry::{SE2, SE3};
use tether::graph::{Key, Values, Variable};
use tether::init::{PointSighting, RelativePose, chordal_initialisation_with_points};

/// A ring of `n` poses with slightly perturbed odometry and a closure every 100 poses, in 2D
/// or 3D: above the size (20 000) at which the chordal start factors on two threads.
fn ring(n: u64, three_d: bool) -> Vec<RelativePose> {
    let step = |k: u64, length: f64| {
        let wobble = ((k % 7) as f64 - 3.0) * 1e-2;
        let turn = std::f64::consts::TAU / n as f64 + 1e-4 * ((k % 5) as f64 - 2.0);
        if three_d {
            Variable::Pose3(SE3::new(
                UnitQuaternion::from_euler_angles(1e-3 * wobble, -2e-3 * wobble, turn),
                Vector3::new(length, wobble, 0.1 * wobble),
            ))
        } else {
            Variable::Pose2(SE2::new(length, wobble, turn))
        }
    };
    let odometry = (0..n).map(|k| RelativePose {
        from: Key(k),
        to: Key((k + 1) % n),
        measurement: step(k, 1.0),
        kappa: 100.0,
        tau: 10.0,
    });
    let closures = (0..n).step_by(100).map(|k| RelativePose {
        from: Key(k),
        to: Key((k + 2) % n),
        measurement: step(k, 2.0),
        kappa: 10.0,
        tau: 1.0,
    });
    odometry.chain(closures).collect()
}

#[test]
fn a_limit_of_one_caps_the_cores_and_keeps_the_results() {
    let hardware = tether::linear::available_cores();
    let n = 25_000u64;
    // Landmarks 1e6.. seen as relative positions from every 50th pose and the one after it.
    let sightings: Vec<PointSighting> = (0..n)
        .step_by(50)
        .flat_map(|k| {
            [k, (k + 1) % n].map(|pose| PointSighting {
                pose: Key(pose),
                point: Key(1_000_000 + k),
                position: Variable::Point2(Vector2::new(0.5, 1.0 + 0.01 * (pose - k) as f64)),
                weight: 4.0,
            })
        })
        .collect();
    let cases = [
        ("2D poses", ring(n, false), Vec::new()),
        ("2D poses and landmarks", ring(n, false), sightings),
        ("3D poses", ring(n, true), Vec::new()),
    ];
    let start = Values::new();
    let solve = |edges: &[RelativePose], points: &[PointSighting]| {
        chordal_initialisation_with_points(edges, points, &start, &[]).unwrap()
    };
    let concurrent: Vec<Values> = cases.iter().map(|(_, e, p)| solve(e, p)).collect();

    tether::linear::limit_threads(1);
    assert_eq!(tether::linear::available_cores(), 1);
    for ((name, edges, points), expected) in cases.iter().zip(&concurrent) {
        let single = solve(edges, points);
        assert_eq!(single.len(), expected.len(), "{name}");
        for (key, value) in expected.iter() {
            assert_eq!(single.get(key), Some(value), "{name}: {key:?}");
        }
    }
    // A limit above the machine's cores changes nothing.
    tether::linear::limit_threads(usize::MAX);
    assert_eq!(tether::linear::available_cores(), hardware);
}
