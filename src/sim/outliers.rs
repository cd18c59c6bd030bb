//! False loop closures for testing robust back ends: edges between random pose pairs with
//! random relative poses and the information of a real loop closure.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

use crate::dataset::{Dataset, Edge, Measurement, VertexValue};

/// Adds `round(fraction · edges)` false loop closures to `dataset` (reproducible from `seed`)
/// and returns how many. Endpoints are pose vertices at least two ids apart; measurements are
/// uniform in a ±5 m box with a uniform rotation; the information is copied from a randomly
/// chosen real loop closure (an edge between non-consecutive ids), or any edge if none.
pub fn add_false_loop_closures(dataset: &mut Dataset, fraction: f64, seed: u64) -> usize {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut poses: Vec<u64> = dataset
        .vertices
        .iter()
        .filter(|v| !matches!(v.value, VertexValue::XY(_)))
        .map(|v| v.id)
        .collect();
    if poses.is_empty() {
        let mut ids: Vec<u64> = dataset
            .edges
            .iter()
            .filter(|e| !e.measurement.is_landmark() && !e.measurement.is_prior())
            .flat_map(|e| [e.from, e.to])
            .collect();
        ids.sort_unstable();
        ids.dedup();
        poses = ids;
    }
    let templates: Vec<Measurement> = {
        let closures: Vec<Measurement> = dataset
            .edges
            .iter()
            .filter(|e| {
                e.from.abs_diff(e.to) > 1
                    && !e.measurement.is_landmark()
                    && !e.measurement.is_prior()
            })
            .map(|e| e.measurement)
            .collect();
        if closures.is_empty() {
            dataset
                .edges
                .iter()
                .filter(|e| !e.measurement.is_landmark() && !e.measurement.is_prior())
                .map(|e| e.measurement)
                .collect()
        } else {
            closures
        }
    };
    let count = (fraction * dataset.edges.len() as f64).round() as usize;
    if poses.len() < 3 || templates.is_empty() {
        return 0;
    }
    for _ in 0..count {
        let (a, b) = loop {
            let (a, b) = (
                poses[rng.random_range(0..poses.len())],
                poses[rng.random_range(0..poses.len())],
            );
            if a.abs_diff(b) > 1 {
                break (a, b);
            }
        };
        let template = templates[rng.random_range(0..templates.len())];
        let measurement = match template {
            Measurement::SE2 { information, .. } => Measurement::SE2 {
                pose: [
                    rng.random_range(-5.0..5.0),
                    rng.random_range(-5.0..5.0),
                    rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
                ],
                information,
            },
            Measurement::SE3 { information, .. } => {
                let q: [f64; 4] = std::array::from_fn(|_| StandardNormal.sample(&mut rng));
                let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
                let pose = [
                    rng.random_range(-5.0..5.0),
                    rng.random_range(-5.0..5.0),
                    rng.random_range(-5.0..5.0),
                    q[0] / n,
                    q[1] / n,
                    q[2] / n,
                    q[3] / n,
                ];
                Measurement::SE3 { pose, information }
            }
            _ => unreachable!("templates are relative-pose edges"),
        };
        dataset.edges.push(Edge {
            from: a,
            to: b,
            measurement,
            line: 0,
        });
    }
    count
}
