//! Directions the measurements leave free are named: a landmark seen once by bearing alone is
//! free along the ray, and a second bearing from elsewhere fixes it.

use std::path::Path;

use tether::factors::ResidualConvention;
use tether::io::{self, LoadOptions};
use tether::pipeline;
use tether::solve::free_directions;

fn free(text: &str) -> Vec<tether::solve::FreeDirection> {
    let (dataset, _) = io::parse(text, Path::new("t.g2o"), &LoadOptions::default()).unwrap();
    let p = pipeline::build_problem(&dataset, ResidualConvention::G2o).unwrap();
    free_directions(
        &p.graph,
        &p.values,
        &[tether::graph::Key(0), tether::graph::Key(1)],
    )
    .unwrap()
}

const POSES: &str =
    "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 2 0 0\nVERTEX_XY 5 1 1\nEDGE_SE2 0 1 2 0 0 1 0 0 1 0 1\n";

#[test]
fn a_landmark_seen_once_by_bearing_is_free_along_the_ray() {
    let found = free(&format!(
        "{POSES}EDGE_BEARING_SE2_XY 0 5 0.7853981633974483 100\n"
    ));
    assert_eq!(found.len(), 1, "{found:?}");
    let f = &found[0];
    assert_eq!((f.key.0, f.free), (5, 1));
    // The ray from pose 0 at 45°: the free direction is ±(1, 1)/√2.
    let d = nalgebra::Vector2::new(f.direction[0], f.direction[1]);
    assert!(
        (d.dot(&nalgebra::Vector2::new(1.0, 1.0)).abs() / 2f64.sqrt() - 1.0).abs() < 1e-9,
        "{d}"
    );
    assert!(f.describe().contains("1 BearingFactor"), "{}", f.describe());
}

#[test]
fn a_second_bearing_from_elsewhere_constrains_it() {
    let found = free(&format!(
        "{POSES}EDGE_BEARING_SE2_XY 0 5 0.7853981633974483 100\nEDGE_BEARING_SE2_XY 1 5 2.356194490192345 100\n"
    ));
    assert!(found.is_empty(), "{found:?}");
}
