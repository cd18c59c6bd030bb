//! A bundle-adjustment-like graph: a chain of SE(3) poses, each 3D point seen by `track`
//! consecutive poses (`EDGE_SE3_TRACKXYZ` through an identity `PARAMS_SE3OFFSET`), the
//! structure where eliminating the points pays. Measurements carry Gaussian noise of the
//! standard deviations their information states (odometry 1 cm and 0.1°, sightings 1 cm), so
//! the optimum's chi2 is near its degrees of freedom; the initial values are the truth
//! perturbed (poses by about 5 cm and 0.6°, points by about 5 cm).

use nalgebra::{Vector3, Vector6};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

use crate::dataset::{Dataset, Edge, Format, Measurement, SensorOffset, Vertex, VertexValue};
use crate::geometry::SE3;

/// Measurement noise (standard deviations): odometry translation and rotation, sightings.
const SIGMA_POSE_T: f64 = 0.01;
const SIGMA_POSE_R: f64 = 0.002;
const SIGMA_POINT: f64 = 0.01;

fn pose_value(p: &SE3) -> [f64; 7] {
    let (t, q) = (p.translation, p.rotation);
    [t.x, t.y, t.z, q.i, q.j, q.k, q.w]
}

/// The upper triangle (row by row) of the diagonal information `diag(σᵢ⁻²)`.
fn diagonal_upper<const U: usize>(sigmas: &[f64]) -> [f64; U] {
    let mut out = [0.0; U];
    let mut k = 0;
    for (r, sigma) in sigmas.iter().enumerate() {
        out[k] = sigma.powi(-2);
        k += sigmas.len() - r;
    }
    out
}

/// `poses` poses 0.5 m apart along a gently turning path (vertices `0..poses`) and `points`
/// points (vertices `poses..`), point `p` seen by poses `first..first + track`, spread evenly.
pub fn generate_point_tracks(poses: usize, points: usize, track: usize, seed: u64) -> Dataset {
    let poses = poses.max(track.max(2));
    let mut rng = StdRng::seed_from_u64(seed);
    let mut jitter = |scale: f64| scale * (rng.random::<f64>() - 0.5);
    let mut noise_rng = StdRng::seed_from_u64(seed.wrapping_add(1));
    let standard = Normal::new(0.0, 1.0).expect("unit normal");
    let mut noise = |sigma: f64| sigma * standard.sample(&mut noise_rng);
    let pose_sigmas = [
        SIGMA_POSE_T,
        SIGMA_POSE_T,
        SIGMA_POSE_T,
        SIGMA_POSE_R,
        SIGMA_POSE_R,
        SIGMA_POSE_R,
    ];
    let truth: Vec<SE3> = (0..poses)
        .map(|k| {
            SE3::exp(&Vector6::new(
                0.5 * k as f64,
                0.0,
                0.0,
                0.0,
                0.0,
                0.01 * k as f64,
            ))
        })
        .collect();
    let mut vertices = Vec::with_capacity(poses + points);
    let mut edges = Vec::with_capacity(poses + points * track);
    for (k, x) in truth.iter().enumerate() {
        let nudge = Vector6::new(
            jitter(0.1),
            jitter(0.1),
            jitter(0.1),
            jitter(0.02),
            jitter(0.02),
            jitter(0.02),
        );
        vertices.push(Vertex {
            id: k as u64,
            value: VertexValue::SE3(pose_value(&x.compose(&SE3::exp(&nudge)))),
            line: 0,
        });
        if k > 0 {
            let error = Vector6::from_fn(|i, _| noise(pose_sigmas[i]));
            edges.push(Edge {
                from: k as u64 - 1,
                to: k as u64,
                measurement: Measurement::SE3 {
                    pose: pose_value(&truth[k - 1].between(x).compose(&SE3::exp(&error))),
                    information: diagonal_upper::<21>(&pose_sigmas),
                },
                line: 0,
            });
        }
    }
    for p in 0..points {
        let first = p * (poses - track) / points.max(1);
        let local = Vector3::new(jitter(4.0), jitter(8.0), 3.0 + jitter(2.0));
        let point = truth[first].act(&local);
        let id = (poses + p) as u64;
        let guess = point + Vector3::new(jitter(0.1), jitter(0.1), jitter(0.1));
        vertices.push(Vertex {
            id,
            value: VertexValue::XYZ([guess.x, guess.y, guess.z]),
            line: 0,
        });
        for (k, x) in truth.iter().enumerate().skip(first).take(track) {
            let z = x.inverse().act(&point) + Vector3::from_fn(|_, _| noise(SIGMA_POINT));
            edges.push(Edge {
                from: k as u64,
                to: id,
                measurement: Measurement::SE3XYZ {
                    offset: 0,
                    point: [z.x, z.y, z.z],
                    information: diagonal_upper::<6>(&[SIGMA_POINT; 3]),
                },
                line: 0,
            });
        }
    }
    Dataset {
        format: Format::G2o,
        offsets: vec![SensorOffset {
            id: 0,
            pose: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            line: 0,
        }],
        vertices,
        edges,
        fixed: vec![0],
    }
}
