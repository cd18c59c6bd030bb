//! `linear::limit_threads` caps the threads of tether's one-off work (its own test binary: the
//! limit is process-wide). Under a limit of 1 the chordal start of a graph large enough to
//! overlap its two factorisations gives bit for bit what it gives on two threads.

use tether::graph::{Key, Values, Variable};
use tether::init::{RelativePose, chordal_initialisation};

#[test]
fn a_limit_of_one_caps_the_cores_and_keeps_the_results() {
    let hardware = tether::linear::available_cores();
    // A ring of 25 000 SE(2) poses with noisy odometry and a closure every 100 poses: above
    // the size at which the chordal start factors its two systems on two threads.
    let n = 25_000u64;
    let mut edges: Vec<RelativePose> = (0..n)
        .map(|k| RelativePose {
            from: Key(k),
            to: Key((k + 1) % n),
            measurement: Variable::Pose2(tether::geometry::SE2::new(
                1.0,
                0.01 * ((k % 7) as f64 - 3.0),
                std::f64::consts::TAU / n as f64 + 1e-4 * ((k % 5) as f64 - 2.0),
            )),
            kappa: 100.0,
            tau: 10.0,
        })
        .collect();
    edges.extend((0..n).step_by(100).map(|k| RelativePose {
        from: Key(k),
        to: Key((k + 2) % n),
        measurement: Variable::Pose2(tether::geometry::SE2::new(2.0, 0.0, 0.0)),
        kappa: 10.0,
        tau: 1.0,
    }));
    let start = Values::new();
    let free = chordal_initialisation(&edges, &start, &[]).unwrap();

    tether::linear::limit_threads(1);
    assert_eq!(tether::linear::available_cores(), 1);
    let limited = chordal_initialisation(&edges, &start, &[]).unwrap();
    for k in 0..n {
        let (a, b) = (free.get(Key(k)).unwrap(), limited.get(Key(k)).unwrap());
        assert_eq!(a.as_pose2().unwrap(), b.as_pose2().unwrap(), "pose {k}");
    }
    // A limit above the machine's cores changes nothing.
    tether::linear::limit_threads(usize::MAX);
    assert_eq!(tether::linear::available_cores(), hardware);
}
