//! Synthetic pose graphs in the style of the standard benchmarks: a Manhattan-world grid walk
//! (2D, like M3500), a stack of rings on a sphere (3D, like sphere2500), a city drive over hills
//! (3D, the grid walk on a terrain, like a KITTI-length drive) and point tracks (poses seeing
//! points, like bundle adjustment).
//!
//! Measurements are the true relative poses perturbed on the right, `Z = (Xᵢ⁻¹Xⱼ) · Exp(n)`,
//! `n ~ N(0, Σ)`, with information `Σ⁻¹` (rotation information scaled by 4 in 3D, because g2o's
//! rotation error is the quaternion's vector part ≈ θ/2). Initial values compose the noisy
//! odometry, as the published files do.

use std::collections::HashMap;

use nalgebra::{Vector3, Vector6};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

use crate::dataset::{Dataset, Edge, Format, Measurement, Vertex, VertexValue};
use crate::geometry::{SE2, SE3, so3};

/// The pose-graph worlds `tether generate` builds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum PoseGraphWorld {
    /// 2D grid walk with loop closures where the path revisits a grid cell.
    Manhattan,
    /// 3D rings of poses on a sphere, closures between neighbouring rings.
    Sphere,
    /// 3D drive through a grid of streets over rolling hills (heights up to 10 m, slopes up to
    /// about 10 %), closures where the drive revisits a street corner, as in the Manhattan walk.
    City3d,
    /// SE(3) poses along a path, each seeing 200 3D points, each point seen by three
    /// consecutive poses ([`super::generate_point_tracks`]): the structure where landmark
    /// elimination pays.
    PointTracks,
}

const SIGMA_T: f64 = 0.05;
const SIGMA_R: f64 = 0.01;

fn se2_edge(
    i: usize,
    j: usize,
    truth: &[SE2],
    rng: &mut StdRng,
    noise: &Normal<f64>,
    noise_r: &Normal<f64>,
) -> Edge {
    let z = truth[i].between(&truth[j]).compose(&SE2::exp(&Vector3::new(
        noise.sample(rng),
        noise.sample(rng),
        noise_r.sample(rng),
    )));
    let (it, ir) = (1.0 / (SIGMA_T * SIGMA_T), 1.0 / (SIGMA_R * SIGMA_R));
    Edge {
        from: i as u64,
        to: j as u64,
        measurement: Measurement::SE2 {
            pose: [z.t.x, z.t.y, z.theta],
            information: [it, 0.0, 0.0, it, 0.0, ir],
        },
        line: 0,
    }
}

/// A walk on the integer grid: one metre per step, turning left or right with probability
/// 1/10 each, kept inside a square of side about √poses / 2.
fn grid_walk(poses: usize, rng: &mut StdRng) -> Vec<SE2> {
    let half = ((poses as f64).sqrt() / 4.0).ceil().max(3.0);
    let mut truth = vec![SE2::identity()];
    while truth.len() < poses {
        let last = *truth.last().expect("non-empty");
        let mut turn = match rng.random_range(0..10) {
            0 => std::f64::consts::FRAC_PI_2,
            1 => -std::f64::consts::FRAC_PI_2,
            _ => 0.0,
        };
        let ahead = last.compose(&SE2::new(1.0, 0.0, turn));
        if ahead.t.x.abs() > half || ahead.t.y.abs() > half {
            turn = std::f64::consts::FRAC_PI_2;
        }
        let mut next = last
            .compose(&SE2::new(0.0, 0.0, turn))
            .compose(&SE2::new(1.0, 0.0, 0.0));
        next.t = next.t.map(f64::round);
        truth.push(next);
    }
    truth
}

/// The edges of a grid walk: the odometry `j − 1 → j`, then a loop closure where the walk
/// revisits a grid cell: at most one per pose, with probability ½, to the cell's first visit
/// when that is more than five poses back. The positions are integers, so "within 0.5 m" is
/// "the same cell": a map from cell to first visit finds it in O(1). `edge(i, j, rng)` builds
/// the measurement.
fn walk_edges(
    walk: &[SE2],
    rng: &mut StdRng,
    mut edge: impl FnMut(usize, usize, &mut StdRng) -> Edge,
) -> Vec<Edge> {
    let mut edges: Vec<Edge> = (1..walk.len()).map(|j| edge(j - 1, j, rng)).collect();
    let mut first_visit: HashMap<(i64, i64), usize> = HashMap::with_capacity(walk.len());
    for (j, pose) in walk.iter().enumerate() {
        let cell = (pose.t.x as i64, pose.t.y as i64);
        let i = *first_visit.entry(cell).or_insert(j);
        if i < j.saturating_sub(5) && rng.random_bool(0.5) {
            edges.push(edge(i, j, rng));
        }
    }
    edges
}

/// The translation and rotation noise of every generated measurement.
fn measurement_noise() -> (Normal<f64>, Normal<f64>) {
    (
        Normal::new(0.0, SIGMA_T).expect("valid sigma"),
        Normal::new(0.0, SIGMA_R).expect("valid sigma"),
    )
}

fn manhattan(poses: usize, rng: &mut StdRng) -> Dataset {
    let (noise, noise_r) = measurement_noise();
    let truth = grid_walk(poses, rng);
    let edges = walk_edges(&truth, rng, |i, j, rng| {
        se2_edge(i, j, &truth, rng, &noise, &noise_r)
    });
    let mut values = vec![SE2::identity()];
    for e in edges.iter().take(poses - 1) {
        let Measurement::SE2 { pose, .. } = e.measurement else {
            unreachable!("2D edges")
        };
        let last = *values.last().expect("non-empty");
        values.push(last.compose(&SE2::new(pose[0], pose[1], pose[2])));
    }
    let vertices = values
        .iter()
        .enumerate()
        .map(|(id, p)| Vertex {
            id: id as u64,
            value: VertexValue::SE2([p.t.x, p.t.y, p.theta]),
            line: 0,
        })
        .collect();
    Dataset {
        offsets: Vec::new(),
        format: Format::G2o,
        vertices,
        edges,
        fixed: Vec::new(),
    }
}

fn se3_edge(
    i: usize,
    j: usize,
    truth: &[SE3],
    rng: &mut StdRng,
    noise: &Normal<f64>,
    noise_r: &Normal<f64>,
) -> Edge {
    let n = Vector6::new(
        noise.sample(rng),
        noise.sample(rng),
        noise.sample(rng),
        noise_r.sample(rng),
        noise_r.sample(rng),
        noise_r.sample(rng),
    );
    let z = truth[i].between(&truth[j]).compose(&SE3::exp(&n));
    let q = so3::canonical(&z.rotation);
    let (it, ir) = (1.0 / (SIGMA_T * SIGMA_T), 4.0 / (SIGMA_R * SIGMA_R));
    let mut information = [0.0; 21];
    // Diagonal entries of the row-major upper triangle of a 6×6 matrix.
    for (k, idx) in [0, 6, 11, 15, 18, 20].into_iter().enumerate() {
        information[idx] = if k < 3 { it } else { ir };
    }
    let pose = [
        z.translation.x,
        z.translation.y,
        z.translation.z,
        q.i,
        q.j,
        q.k,
        q.w,
    ];
    Edge {
        from: i as u64,
        to: j as u64,
        measurement: Measurement::SE3 { pose, information },
        line: 0,
    }
}

fn sphere(poses: usize, rng: &mut StdRng) -> Dataset {
    let (noise, noise_r) = measurement_noise();
    let per_ring = ((poses as f64).sqrt().round() as usize).max(4);
    let rings = poses.div_ceil(per_ring);
    let radius = per_ring as f64 / std::f64::consts::TAU * 1.5;
    let truth: Vec<SE3> = (0..poses)
        .map(|k| {
            let (ring, slot) = (k / per_ring, k % per_ring);
            let lat = -std::f64::consts::FRAC_PI_2 * 0.9
                + std::f64::consts::PI * 0.9 * (ring as f64 + 0.5) / rings as f64;
            let lon = std::f64::consts::TAU * slot as f64 / per_ring as f64;
            let p = Vector3::new(
                radius * lat.cos() * lon.cos(),
                radius * lat.cos() * lon.sin(),
                radius * lat.sin(),
            );
            // Heading along the ring (east), body z pointing away from the centre.
            SE3::new(
                so3::exp(&Vector3::new(0.0, 0.0, lon + std::f64::consts::FRAC_PI_2))
                    * so3::exp(&Vector3::new(-lat, 0.0, 0.0)),
                p,
            )
        })
        .collect();
    let mut edges: Vec<Edge> = (1..poses)
        .map(|j| se3_edge(j - 1, j, &truth, rng, &noise, &noise_r))
        .collect();
    for j in per_ring..poses {
        edges.push(se3_edge(j - per_ring, j, &truth, rng, &noise, &noise_r));
    }
    odometry_dataset_se3(&truth, edges)
}

/// Height of the city drive's rolling hills, `h(x, y) = A sin(x / L) cos(y / L)`: slopes up to
/// `A / L` = 10 %.
const HILL_HEIGHT: f64 = 10.0;
const HILL_LENGTH: f64 = 100.0;

/// The grid walk driven over the hills: each 2D pose lifted to the terrain, pitched along the
/// slope ahead and rolled along the slope across (`R = Rz(θ) Ry(−pitch) Rx(roll)`).
fn city3d(poses: usize, rng: &mut StdRng) -> Dataset {
    let (noise, noise_r) = measurement_noise();
    let walk = grid_walk(poses, rng);
    let truth: Vec<SE3> = walk
        .iter()
        .map(|p| {
            let (u, v) = (p.t.x / HILL_LENGTH, p.t.y / HILL_LENGTH);
            let height = HILL_HEIGHT * u.sin() * v.cos();
            let slope = Vector3::new(
                HILL_HEIGHT / HILL_LENGTH * u.cos() * v.cos(),
                -HILL_HEIGHT / HILL_LENGTH * u.sin() * v.sin(),
                0.0,
            );
            let (sin, cos) = p.theta.sin_cos();
            let pitch = slope.dot(&Vector3::new(cos, sin, 0.0)).atan();
            let roll = slope.dot(&Vector3::new(-sin, cos, 0.0)).atan();
            let rotation = so3::exp(&Vector3::new(0.0, 0.0, p.theta))
                * so3::exp(&Vector3::new(0.0, -pitch, 0.0))
                * so3::exp(&Vector3::new(roll, 0.0, 0.0));
            SE3::new(rotation, Vector3::new(p.t.x, p.t.y, height))
        })
        .collect();
    let edges = walk_edges(&walk, rng, |i, j, rng| {
        se3_edge(i, j, &truth, rng, &noise, &noise_r)
    });
    odometry_dataset_se3(&truth, edges)
}

/// Points per pose of [`PoseGraphWorld::PointTracks`] (each seen by `POINT_TRACK` poses).
const POINTS_PER_POSE: usize = 200;
const POINT_TRACK: usize = 3;

/// The dataset of 3D `edges` whose first `truth.len() − 1` are the odometry, with the initial
/// values composed along it from the true first pose, as the published files do.
fn odometry_dataset_se3(truth: &[SE3], edges: Vec<Edge>) -> Dataset {
    let mut values = vec![truth[0]];
    for e in edges.iter().take(truth.len() - 1) {
        let Measurement::SE3 { pose, .. } = e.measurement else {
            unreachable!("3D edges")
        };
        let z = SE3::new(
            so3::quaternion_from_xyzw(pose[3], pose[4], pose[5], pose[6]).expect("unit quaternion"),
            Vector3::new(pose[0], pose[1], pose[2]),
        );
        let last = *values.last().expect("non-empty");
        values.push(last.compose(&z));
    }
    let vertices = values
        .iter()
        .enumerate()
        .map(|(id, p)| {
            let q = p.rotation;
            Vertex {
                id: id as u64,
                value: VertexValue::SE3([
                    p.translation.x,
                    p.translation.y,
                    p.translation.z,
                    q.i,
                    q.j,
                    q.k,
                    q.w,
                ]),
                line: 0,
            }
        })
        .collect();
    Dataset {
        offsets: Vec::new(),
        format: Format::G2o,
        vertices,
        edges,
        fixed: Vec::new(),
    }
}

/// A synthetic pose graph of `poses` vertices (at least 2), reproducible from `seed`.
pub fn generate_pose_graph(world: PoseGraphWorld, poses: usize, seed: u64) -> Dataset {
    let mut rng = StdRng::seed_from_u64(seed);
    let poses = poses.max(2);
    match world {
        PoseGraphWorld::Manhattan => manhattan(poses, &mut rng),
        PoseGraphWorld::Sphere => sphere(poses, &mut rng),
        PoseGraphWorld::City3d => city3d(poses, &mut rng),
        PoseGraphWorld::PointTracks => super::generate_point_tracks(
            poses,
            poses * POINTS_PER_POSE / POINT_TRACK,
            POINT_TRACK,
            seed,
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_city_drive_leaves_the_plane_and_closes_loops() {
        let dataset = generate_pose_graph(PoseGraphWorld::City3d, 4000, 2);
        assert_eq!(dataset.vertices.len(), 4000);
        assert!(
            dataset.edges.len() > 4000,
            "closures: {}",
            dataset.edges.len()
        );
        let heights: Vec<f64> = dataset
            .vertices
            .iter()
            .map(|v| match v.value {
                VertexValue::SE3(p) => p[2],
                _ => unreachable!("3D vertices"),
            })
            .collect();
        let (low, high) = heights
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), &z| (l.min(z), h.max(z)));
        assert!(high - low > 1.0, "heights {low}..{high}");
    }

    #[test]
    fn point_tracks_see_two_hundred_points_per_pose() {
        let dataset = generate_pose_graph(PoseGraphWorld::PointTracks, 30, 1);
        let points = 30 * POINTS_PER_POSE / POINT_TRACK;
        assert_eq!(dataset.vertices.len(), 30 + points);
        assert_eq!(dataset.edges.len(), 29 + POINT_TRACK * points);
    }
}
