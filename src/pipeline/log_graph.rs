//! A log as a pose + landmark graph: the odometry between poses preintegrated, each sighting an
//! edge, each landmark placed at its first sighting.

use std::collections::BTreeSet;

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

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
    let mut graph = GraphBuilder::new(base, t0, log.start_pose(), options);
    let (mut rel, mut sigma) = (Vector3::zeros(), Matrix3::zeros());
    let mut since = 0.0;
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
            graph.odometry(SE2::new(rel.x, rel.y, rel.z), &sigma, step.t);
            (rel, sigma, since) = (Vector3::zeros(), Matrix3::zeros(), 0.0);
        }
        for (id, z) in &step.sightings {
            graph.sighting(*id, z);
        }
        for (id, bearing) in &step.bearings {
            graph.bearing(*id, *bearing);
        }
    }
    graph.finish()
}

/// The graph [`log_to_graph`] grows, pose after pose.
struct GraphBuilder {
    base: u64,
    /// The dead-reckoned pose of the newest vertex.
    pose: SE2,
    vertices: Vec<Vertex>,
    edges: Vec<Edge>,
    pose_times: Vec<(u64, f64)>,
    placed: BTreeSet<u64>,
    unlabelled: usize,
    /// The sightings' covariance `Q` and the bearings' information `1/σ_φ²`.
    q: Matrix2<f64>,
    bearing_information: f64,
}

impl GraphBuilder {
    /// The graph with its first pose `base` at `pose`, time `t0`.
    fn new(base: u64, t0: f64, pose: SE2, options: &LogGraphOptions) -> Self {
        Self {
            base,
            pose,
            vertices: vec![Vertex {
                id: base,
                value: VertexValue::SE2([pose.t.x, pose.t.y, pose.theta]),
                line: 0,
            }],
            edges: Vec::new(),
            pose_times: vec![(base, t0)],
            placed: BTreeSet::new(),
            unlabelled: 0,
            q: options.measurement_noise.covariance(),
            bearing_information: 1.0 / (options.measurement_noise.sigma_bearing.powi(2)),
        }
    }

    /// The newest pose's id.
    fn at(&self) -> u64 {
        self.pose_times.last().expect("the first pose").0
    }

    /// A new pose at `z` from the newest one, reached at `t`, with the preintegrated
    /// covariance `sigma` as its edge's information (in the frame of `z`).
    fn odometry(&mut self, z: SE2, sigma: &Matrix3<f64>, t: f64) {
        let j = z.coordinates_jacobian().transpose();
        let from = self.at();
        let id = from + 1;
        self.pose = self.pose.compose(&z);
        self.vertices.push(Vertex {
            id,
            value: VertexValue::SE2([self.pose.t.x, self.pose.t.y, self.pose.theta]),
            line: 0,
        });
        self.pose_times.push((id, t));
        let info = (j * sigma * j.transpose())
            .try_inverse()
            .expect("preintegrated motion noise has a positive floor");
        let mut information = [0.0; 6];
        upper_from_symmetric::<3>(&info, &mut information);
        self.edges.push(Edge {
            from,
            to: id,
            measurement: Measurement::SE2 {
                pose: [z.t.x, z.t.y, z.theta],
                information,
            },
            line: 0,
        });
    }

    /// A landmark's vertex at `world`, at its first sighting.
    fn place(&mut self, id: u64, world: Vector2<f64>) {
        if self.placed.insert(id) {
            self.vertices.push(Vertex {
                id,
                value: VertexValue::XY([world.x, world.y]),
                line: 0,
            });
        }
    }

    /// A range-bearing sighting from the newest pose (counted and left out without an id).
    fn sighting(&mut self, id: Option<u64>, z: &RangeBearing) {
        let Some(id) = id else {
            self.unlabelled += 1;
            return;
        };
        let (local, _, jz) = inverse_range_bearing(&Vector3::zeros(), z);
        let Some(info) = (jz * self.q * jz.transpose()).try_inverse() else {
            return; // a zero range has no direction
        };
        self.place(id, self.pose.act(&local));
        let mut information = [0.0; 3];
        upper_from_symmetric::<2>(&info, &mut information);
        self.edges.push(Edge {
            from: self.at(),
            to: id,
            measurement: Measurement::SE2XY {
                point: [local.x, local.y],
                information,
            },
            line: 0,
        });
    }

    /// A bearing-only sighting from the newest pose, its landmark placed two metres along the
    /// ray (as g2o does).
    fn bearing(&mut self, id: Option<u64>, bearing: f64) {
        let Some(id) = id else {
            self.unlabelled += 1;
            return;
        };
        let ray = RangeBearing {
            range: 2.0,
            bearing,
        };
        let world = self
            .pose
            .act(&inverse_range_bearing(&Vector3::zeros(), &ray).0);
        self.place(id, world);
        self.edges.push(Edge {
            from: self.at(),
            to: id,
            measurement: Measurement::BearingSE2XY {
                bearing,
                information: self.bearing_information,
            },
            line: 0,
        });
    }

    fn finish(self) -> LogGraph {
        LogGraph {
            dataset: Dataset {
                offsets: Vec::new(),
                format: Format::G2o,
                vertices: self.vertices,
                edges: self.edges,
                fixed: vec![self.base],
            },
            first_pose_id: self.base,
            pose_times: self.pose_times,
            unlabelled_sightings: self.unlabelled,
        }
    }
}
