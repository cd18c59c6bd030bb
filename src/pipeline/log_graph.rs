//! A log as a pose + landmark graph: the odometry between poses preintegrated, each sighting an
//! edge, each landmark placed at its first sighting.

use nalgebra::{Matrix3, Vector3};

use crate::dataset::{
    Dataset, Edge, Format, Measurement, Vertex, VertexValue, upper_from_symmetric,
};
use crate::geometry::SE2;
use crate::io::{Log, log_steps};
use crate::models::{
    RangeBearing, RangeBearingNoise, VelocityNoiseDensity, inverse_range_bearing, velocity_motion,
};

/// How [`log_to_graph`] builds the graph.
#[derive(Clone, Copy, Debug)]
pub struct LogGraphOptions {
    /// A pose at every sighting time and at least every this many seconds.
    pub max_pose_spacing: f64,
    /// Velocity-noise densities of the odometry edges.
    pub motion_noise: VelocityNoiseDensity,
    /// Range-bearing noise of the sightings.
    pub measurement_noise: RangeBearingNoise,
}

/// A log as a pose + landmark graph.
#[derive(Clone, Debug)]
pub struct LogGraph {
    /// Poses are `VERTEX_SE2` numbered from `first_pose_id` in time order; landmarks are
    /// `VERTEX_XY` with the log's ids; odometry `EDGE_SE2`, sightings `EDGE_SE2_XY`.
    pub dataset: Dataset,
    /// The first pose's id.
    pub first_pose_id: u64,
    /// `(pose id, time)` of every pose.
    pub pose_times: Vec<(u64, f64)>,
    /// Sightings (and bearings) without a landmark id (a graph needs the association): left
    /// out.
    pub unlabelled_sightings: usize,
}

/// The first pose id: the smallest power of ten (at least 1000) above every landmark id, so
/// that the landmarks keep the log's ids and the poses are numbered apart from them.
fn first_pose_id(log: &Log) -> u64 {
    let largest = log
        .sightings
        .iter()
        .filter_map(|s| s.landmark)
        .chain(log.bearings.iter().filter_map(|b| b.landmark))
        .chain(log.landmarks.iter().map(|(id, _)| *id))
        .max()
        .unwrap_or(0);
    let mut base = 1000u64;
    while base <= largest {
        base = base.saturating_mul(10);
    }
    base
}

/// The graph of `log`: a pose at the first control, at every sighting time and at most
/// `max_pose_spacing` apart; between two poses the controls are preintegrated in the frame of
/// the first, `x ← g(u, x)`, `Σ ← G Σ Gᵀ + R` from `Σ = 0`, and the edge's information is the
/// inverse of `Σ` expressed at the measured relative pose `z` (g2o's error lives in the frame
/// of `z`: `J Σ Jᵀ`, `J = blockdiag(R(θ_z)ᵀ, 1)`). Each landmark starts at its first sighting
/// from the dead-reckoned pose (two metres along the ray for a bearing alone, as g2o does);
/// sightings are `(r cos φ, r sin φ)` with `J_z Q J_zᵀ`, bearings `EDGE_BEARING_SE2_XY` with
/// `1/σ_φ²`.
pub fn log_to_graph(log: &Log, options: &LogGraphOptions) -> LogGraph {
    let base = first_pose_id(log);
    let steps = log_steps(log, Some(options.max_pose_spacing));
    let t0 = log.start_time().unwrap_or(0.0);
    let mut pose = log.start_pose();
    let mut vertices = vec![Vertex {
        id: base,
        value: VertexValue::SE2([pose.t.x, pose.t.y, pose.theta]),
        line: 0,
    }];
    let mut pose_times = vec![(base, t0)];
    let mut edges = Vec::new();
    let mut landmark_placed = std::collections::BTreeSet::new();
    let mut unlabelled = 0;
    let q = options.measurement_noise.covariance();
    let (mut rel, mut sigma) = (Vector3::zeros(), Matrix3::zeros());
    let mut since = 0.0;
    // A landmark's vertex, at its first sighting.
    let place = |placed: &mut std::collections::BTreeSet<u64>,
                 vertices: &mut Vec<Vertex>,
                 id: u64,
                 world: nalgebra::Vector2<f64>| {
        if placed.insert(id) {
            vertices.push(Vertex {
                id,
                value: VertexValue::XY([world.x, world.y]),
                line: 0,
            });
        }
    };
    let sight = |from: u64,
                 id: u64,
                 z: &RangeBearing,
                 pose: &SE2,
                 edges: &mut Vec<Edge>,
                 vertices: &mut Vec<Vertex>,
                 placed: &mut std::collections::BTreeSet<u64>| {
        let (local, _, jz) = inverse_range_bearing(&Vector3::zeros(), z);
        let Some(info) = (jz * q * jz.transpose()).try_inverse() else {
            return; // a zero range has no direction
        };
        place(placed, vertices, id, pose.act(&local));
        let mut information = [0.0; 3];
        upper_from_symmetric::<2>(&info, &mut information);
        edges.push(Edge {
            from,
            to: id,
            measurement: Measurement::SE2XY {
                point: [local.x, local.y],
                information,
            },
            line: 0,
        });
    };
    for (k, step) in steps.iter().enumerate() {
        let (next, g, v) = velocity_motion(&rel, &step.control);
        sigma = g * sigma * g.transpose() + options.motion_noise.state_noise(&v, &step.control);
        rel = next;
        since += step.control.dt;
        let last = k + 1 == steps.len();
        let seen = !step.sightings.is_empty() || !step.bearings.is_empty();
        let due = seen || since >= options.max_pose_spacing * (1.0 - 1e-9);
        if !(due || last) || (since == 0.0 && !seen) {
            continue;
        }
        if since > 0.0 {
            let z = SE2::new(rel.x, rel.y, rel.z);
            let j = z.coordinates_jacobian().transpose();
            let from = pose_times.last().expect("the first pose").0;
            let id = from + 1;
            pose = pose.compose(&z);
            vertices.push(Vertex {
                id,
                value: VertexValue::SE2([pose.t.x, pose.t.y, pose.theta]),
                line: 0,
            });
            pose_times.push((id, step.t));
            let info = (j * sigma * j.transpose())
                .try_inverse()
                .expect("preintegrated motion noise has a positive floor");
            let mut information = [0.0; 6];
            upper_from_symmetric::<3>(&info, &mut information);
            edges.push(Edge {
                from,
                to: id,
                measurement: Measurement::SE2 {
                    pose: [z.t.x, z.t.y, z.theta],
                    information,
                },
                line: 0,
            });
            (rel, sigma, since) = (Vector3::zeros(), Matrix3::zeros(), 0.0);
        }
        let at = pose_times.last().expect("the first pose").0;
        for (id, z) in &step.sightings {
            match id {
                Some(id) => sight(
                    at,
                    *id,
                    z,
                    &pose,
                    &mut edges,
                    &mut vertices,
                    &mut landmark_placed,
                ),
                None => unlabelled += 1,
            }
        }
        for (id, bearing) in &step.bearings {
            let Some(id) = id else {
                unlabelled += 1;
                continue;
            };
            let ray = RangeBearing {
                range: 2.0,
                bearing: *bearing,
            };
            let world = pose.act(&inverse_range_bearing(&Vector3::zeros(), &ray).0);
            place(&mut landmark_placed, &mut vertices, *id, world);
            edges.push(Edge {
                from: at,
                to: *id,
                measurement: Measurement::BearingSE2XY {
                    bearing: *bearing,
                    information: 1.0 / (options.measurement_noise.sigma_bearing.powi(2)),
                },
                line: 0,
            });
        }
    }
    LogGraph {
        dataset: Dataset {
            offsets: Vec::new(),
            format: Format::G2o,
            vertices,
            edges,
            fixed: vec![base],
        },
        first_pose_id: base,
        pose_times,
        unlabelled_sightings: unlabelled,
    }
}
