//! The estimate exported for other tools: TUM trajectories, the map, the SVG plot.

use std::path::Path;

use tether::eval::{StampedPose, planar_pose};
use tether::filter::FilterTrace;
use tether::geometry::SE2;
use tether::io::{self, TimedPose};

use super::FilterArgs;
use super::input::{FilterInput, Truth};

/// Writes `estimate` as a TUM trajectory and says so; shared with `tether localize`.
pub(crate) fn write_trajectory(path: &Path, estimate: &[StampedPose]) -> Result<(), String> {
    io::write_tum(path, estimate).map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
    say!(
        "wrote {} ({} poses, TUM format)",
        path.display(),
        estimate.len()
    );
    Ok(())
}

/// Poses stamped with `times`, as the TUM writer takes them.
pub(crate) fn stamped(times: &[f64], poses: &[SE2]) -> Vec<StampedPose> {
    times
        .iter()
        .zip(poses)
        .map(|(t, p)| StampedPose {
            t: *t,
            pose: planar_pose(p.t.x, p.t.y, p.theta),
        })
        .collect()
}

/// `--export-map`: the mapped landmarks with their covariances; under unknown correspondences
/// numbered in map order and labelled with the true landmark most of their sightings had.
pub(super) fn export_map(path: &Path, trace: &FilterTrace, unknown: bool) -> Result<(), String> {
    let map = io::MapFile {
        landmarks: trace
            .landmarks
            .iter()
            .enumerate()
            .map(|(k, (label, m, c))| io::MapRecord {
                id: match (unknown, label) {
                    (false, Some(id)) => *id as u64,
                    _ => k as u64,
                },
                position: vec![m.x, m.y],
                covariance: Some(vec![vec![c[(0, 0)], c[(0, 1)]], vec![c[(1, 0)], c[(1, 1)]]]),
                label: label.filter(|_| unknown).map(|id| id as u64),
            })
            .collect(),
    };
    io::write_map(path, &map).map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
    say!(
        "wrote {} ({} landmarks)",
        path.display(),
        map.landmarks.len()
    );
    Ok(())
}

pub(super) fn plot(
    args: &FilterArgs,
    name: &str,
    label: &str,
    input: &FilterInput,
    truth: &[TimedPose],
    trace: &FilterTrace,
    path: &Path,
) -> Result<(), String> {
    let mut plot = io::SvgPlot {
        title: format!("{name} ({label} correspondences): {}", args.input.display()),
        ..Default::default()
    };
    if !truth.is_empty() {
        plot.paths.push((
            "true path".into(),
            "#999999".into(),
            truth.iter().map(|p| [p.pose.t.x, p.pose.t.y]).collect(),
        ));
    }
    let true_landmarks: Vec<[f64; 2]> = match &input.truth {
        Truth::Run(run) => run.landmarks.clone(),
        Truth::Log { landmarks, .. } => landmarks.iter().map(|(_, p)| *p).collect(),
        Truth::None => Vec::new(),
    };
    if !true_landmarks.is_empty() {
        plot.points
            .push(("true landmarks".into(), "#000000".into(), true_landmarks));
    }
    if !trace.particle_clouds.is_empty() {
        let steps: Vec<String> = trace
            .particle_clouds
            .iter()
            .map(|(k, _)| k.to_string())
            .collect();
        plot.points.push((
            format!("particles at steps {}", steps.join(", ")),
            "#2ca02c".into(),
            trace
                .particle_clouds
                .iter()
                .flat_map(|(_, cloud)| cloud.iter().map(|p| [p.t.x, p.t.y]))
                .collect(),
        ));
    }
    plot.paths.push((
        format!("{name} path"),
        "#1f77b4".into(),
        trace.poses.iter().map(|p| [p.t.x, p.t.y]).collect(),
    ));
    plot.points.push((
        format!("{name} landmarks"),
        "#d62728".into(),
        trace.landmarks.iter().map(|(_, m, _)| [m.x, m.y]).collect(),
    ));
    plot.ellipses = trace
        .landmarks
        .iter()
        .map(|(_, m, c)| ([m.x, m.y], *c, "#d62728".to_string()))
        .collect();
    io::write_svg(path, &plot).map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
    say!("wrote {}", path.display());
    Ok(())
}
