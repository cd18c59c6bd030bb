//! Simulated runs on disk: JSON (serde) read with validation, and export as a g2o pose +
//! landmark graph (`VERTEX_SE2`, `VERTEX_XY`, `EDGE_SE2`, `EDGE_SE2_XY`) so the graph optimiser
//! can solve the very same data.

use std::path::Path;

use nalgebra::Vector3;

use super::SimRun;
use crate::dataset::{
    Dataset, Edge, Format, Measurement, Vertex, VertexValue, upper_from_symmetric,
};
use crate::io::{
    ControlRecords, LoadError, Log, TimedControl, TimedPose, TimedSighting, write_atomically,
};
use crate::models::inverse_range_bearing;

/// Reads a run written by `tether simulate` and checks it: every sighting names an existing
/// landmark, controls and measurements are finite, ranges non-negative, time steps positive.
pub fn load_run(path: &Path) -> Result<SimRun, LoadError> {
    let text = std::fs::read_to_string(path).map_err(|source| LoadError::Io {
        path: path.to_owned(),
        source,
    })?;
    let run: SimRun = serde_json::from_str(&text).map_err(|e| LoadError::Parse {
        path: path.to_owned(),
        line: e.line(),
        column: e.column(),
        message: format!("expected a tether run file (JSON): {e}"),
    })?;
    validate_run(&run).map_err(|InvalidRun(message)| LoadError::Invalid {
        path: path.to_owned(),
        message,
    })?;
    Ok(run)
}

/// A run that fails [`validate_run`]: the message names the offending element.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct InvalidRun(pub String);

/// The checks of [`load_run`], with a message naming the offending element.
pub fn validate_run(run: &SimRun) -> Result<(), InvalidRun> {
    check_run(run).map_err(InvalidRun)
}

fn check_run(run: &SimRun) -> Result<(), String> {
    let c = &run.config;
    let finite_non_negative = |v: f64| v.is_finite() && v >= 0.0;
    if !(c.motion_noise.alpha.iter().all(|&a| finite_non_negative(a))
        && finite_non_negative(c.motion_floor)
        && c.motion_floor > 0.0)
    {
        return Err(
            "config: motion noise must be finite and non-negative, with a positive motion_floor"
                .into(),
        );
    }
    if !(c.measurement_noise.sigma_range > 0.0
        && c.measurement_noise.sigma_bearing > 0.0
        && c.measurement_noise.sigma_range.is_finite()
        && c.measurement_noise.sigma_bearing.is_finite())
    {
        return Err(
            "config: measurement noise standard deviations must be positive and finite".into(),
        );
    }
    if run.true_poses.len() != run.steps.len() + 1 {
        return Err(format!(
            "expected {} true poses (one more than the {} steps), found {}",
            run.steps.len() + 1,
            run.steps.len(),
            run.true_poses.len()
        ));
    }
    for (i, m) in run.landmarks.iter().enumerate() {
        if !m.iter().all(|v| v.is_finite()) {
            return Err(format!("landmarks[{i}]: expected finite coordinates"));
        }
    }
    for (k, step) in run.steps.iter().enumerate() {
        let u = &step.control;
        if !(u.v.is_finite() && u.omega.is_finite()) {
            return Err(format!(
                "steps[{k}].control: expected finite v and omega, found v = {}, omega = {}",
                u.v, u.omega
            ));
        }
        if !(u.dt.is_finite() && u.dt > 0.0) {
            return Err(format!(
                "steps[{k}].control.dt: expected a positive time step, found {}",
                u.dt
            ));
        }
        for (j, s) in step.sightings.iter().enumerate() {
            if !(s.z.range.is_finite() && s.z.range >= 0.0) {
                return Err(format!(
                    "steps[{k}].sightings[{j}].z.range: expected a finite non-negative range, found {}",
                    s.z.range
                ));
            }
            if !s.z.bearing.is_finite() {
                return Err(format!(
                    "steps[{k}].sightings[{j}].z.bearing: expected a finite bearing, found {}",
                    s.z.bearing
                ));
            }
            if let Some(id) = s.landmark.filter(|&id| id >= run.landmarks.len()) {
                return Err(format!(
                    "steps[{k}].sightings[{j}]: landmark {id} does not exist (the run has {} landmarks)",
                    run.landmarks.len()
                ));
            }
        }
    }
    Ok(())
}

/// Writes a run as JSON, atomically.
pub fn save_run(path: &Path, run: &SimRun) -> std::io::Result<()> {
    let json = serde_json::to_string(run).map_err(std::io::Error::other)?;
    write_atomically(path, |w| w.write_all(json.as_bytes()))
}

/// The run as a g2o pose + landmark graph. Poses are vertices `0..=T` initialised by dead
/// reckoning; landmark `id` is vertex `T + 1 + id`, initialised from its first sighting.
/// Odometry edges carry the commanded motion with the motion covariance expressed in the
/// frame of the first pose; landmark edges carry `(r cos φ, r sin φ)` with `J Q Jᵀ`.
pub fn run_to_dataset(run: &SimRun) -> Dataset {
    let config = &run.config;
    let poses = run.steps.len() + 1;
    let (guess, first_sightings) = run.dead_reckoning();
    let mut vertices: Vec<Vertex> = guess
        .iter()
        .enumerate()
        .map(|(k, p)| Vertex {
            id: k as u64,
            value: VertexValue::SE2([p.t.x, p.t.y, p.theta]),
            line: 0,
        })
        .collect();
    vertices.extend(first_sightings.iter().enumerate().filter_map(|(id, m)| {
        m.map(|m| Vertex {
            id: (poses + id) as u64,
            value: VertexValue::XY([m.x, m.y]),
            line: 0,
        })
    }));
    let mut edges = Vec::new();
    let q = config.measurement_noise.covariance();
    for (k, step) in run.steps.iter().enumerate() {
        let (a, b) = (guess[k], guess[k + 1]);
        let z = a.between(&b);
        // Σ in the frame of pose k: J R Jᵀ with J = blockdiag(R(θ)ᵀ, 1).
        let j = a.coordinates_jacobian().transpose();
        let info = (j * config.motion_covariance(&a.to_vector(), &step.control) * j.transpose())
            .try_inverse()
            .expect("motion covariance is positive definite");
        let mut information = [0.0; 6];
        upper_from_symmetric::<3>(&info, &mut information);
        edges.push(Edge {
            from: k as u64,
            to: k as u64 + 1,
            measurement: Measurement::SE2 {
                pose: [z.t.x, z.t.y, z.theta],
                information,
            },
            line: 0,
        });
        for s in &step.sightings {
            let Some(id) = s.landmark else { continue };
            // The point in the robot frame is the inverse model at the origin, with J_z Q J_zᵀ.
            let (point, _, jz) = inverse_range_bearing(&Vector3::zeros(), &s.z);
            let Some(info) = (jz * q * jz.transpose()).try_inverse() else {
                continue;
            }; // a zero range has no direction
            let mut information = [0.0; 3];
            upper_from_symmetric::<2>(&info, &mut information);
            edges.push(Edge {
                from: k as u64 + 1,
                to: (poses + id) as u64,
                measurement: Measurement::SE2XY {
                    point: [point.x, point.y],
                    information,
                },
                line: 0,
            });
        }
    }
    Dataset {
        offsets: Vec::new(),
        format: Format::G2o,
        vertices,
        edges,
        fixed: vec![0],
    }
}

/// The run as a timestamped log ([`Log`]): step `k`'s command at `k·dt`, its sightings
/// at `(k+1)·dt` (with the landmark ids; clutter as `?`), the true poses at `k·dt`, the true
/// landmarks, the per-step noise as densities, and a stop at the end. With `rate`, the
/// commands are written as a logger sampling at `rate` Hz would (record `j` at `j/rate`
/// carries the command in force then), so that the same run can be sliced differently.
pub fn run_to_log(run: &SimRun, rate: Option<f64>) -> Log {
    let c = &run.config;
    let dt = c.dt;
    let end = run.steps.len() as f64 * dt;
    let mut controls: Vec<TimedControl> = match rate {
        None => run
            .steps
            .iter()
            .enumerate()
            .map(|(k, s)| TimedControl {
                t: k as f64 * dt,
                v: s.control.v,
                omega: s.control.omega,
            })
            .collect(),
        Some(rate) => (0..)
            .map(|j| j as f64 / rate)
            .take_while(|&t| t < end)
            .map(|t| {
                let k = ((t / dt + 1e-9).floor() as usize).min(run.steps.len() - 1);
                let u = run.steps[k].control;
                TimedControl {
                    t,
                    v: u.v,
                    omega: u.omega,
                }
            })
            .collect(),
    };
    controls.push(TimedControl {
        t: end,
        v: 0.0,
        omega: 0.0,
    });
    let sightings = run
        .steps
        .iter()
        .enumerate()
        .flat_map(|(k, s)| {
            let t = (k + 1) as f64 * dt;
            s.sightings.iter().map(move |x| TimedSighting {
                t,
                landmark: x.landmark.map(|id| id as u64),
                z: x.z,
            })
        })
        .collect();
    Log {
        motion_noise: Some(crate::models::VelocityNoiseDensity::from_per_step(
            &c.motion_noise,
            c.motion_floor,
            dt,
        )),
        measurement_noise: Some(c.measurement_noise),
        start: Some(run.true_poses[0]),
        controls: ControlRecords::Velocity(controls),
        sightings,
        bearings: Vec::new(),
        truth: run
            .true_poses
            .iter()
            .enumerate()
            .map(|(k, p)| TimedPose {
                t: k as f64 * dt,
                pose: *p,
            })
            .collect(),
        landmarks: run
            .landmarks
            .iter()
            .enumerate()
            .map(|(id, p)| (id as u64, *p))
            .collect(),
        ..Log::default()
    }
}
