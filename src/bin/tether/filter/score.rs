//! Scoring an estimate against the input's ground truth or its world.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{Vector2, Vector3};

use tether::eval::{
    Alignment, StampedPose, accuracy, average_chi_square_band, map_rmse, pose_nees,
    trajectory_errors, umeyama,
};
use tether::filter::FilterTrace;
use tether::io::{self, TimedPose};

use super::export::stamped;
use super::input::{FilterInput, Truth};
use super::{FilterArgs, FilterReport};

/// Scores the estimate against the input's ground truth (a simulated run's poses and
/// landmarks, or a log's timed poses and landmark map): ATE/RPE, the map's RMSE after the
/// trajectory's alignment, the robot's NEES. Returns the true poses (for the plot).
pub(super) fn score_against_truth(
    args: &FilterArgs,
    input: &FilterInput,
    trace: &FilterTrace,
    estimate: &[StampedPose],
    mapped: &[(usize, Vector2<f64>)],
    report: &mut FilterReport,
) -> Result<Vec<TimedPose>, String> {
    // Truth as stamped poses and an id → position map, whichever input gave it.
    let (truth_poses, truth_map): (Vec<TimedPose>, BTreeMap<u64, Vector3<f64>>) = match &input.truth
    {
        Truth::None => (Vec::new(), BTreeMap::new()),
        Truth::Run(run) => {
            let a = accuracy(&trace.poses, &run.true_poses, mapped, &run.landmarks);
            say!(
                "map      landmark RMSE {:.4} m over {} estimates of {} of the {} true landmarks",
                a.landmark_rmse,
                a.landmarks_mapped,
                a.distinct_landmarks_mapped,
                run.landmarks.len()
            );
            report.accuracy = Some(a);
            (
                input
                    .times
                    .iter()
                    .zip(&run.true_poses)
                    .map(|(t, p)| TimedPose { t: *t, pose: *p })
                    .collect(),
                BTreeMap::new(),
            )
        }
        Truth::Log { poses, landmarks } => (
            poses.clone(),
            landmarks
                .iter()
                .map(|(id, p)| (*id, Vector3::new(p[0], p[1], 0.0)))
                .collect(),
        ),
    };
    if !truth_poses.is_empty() {
        let truth = stamped(
            &truth_poses.iter().map(|p| p.t).collect::<Vec<_>>(),
            &truth_poses.iter().map(|p| p.pose).collect::<Vec<_>>(),
        );
        let (errors, align) = trajectory_errors(estimate, &truth, Alignment::Se2, args.max_diff)
            .ok_or_else(|| {
                format!(
                    "{}: the ground truth does not overlap the estimate in time (no two poses within --max-diff {} s)",
                    args.input.display(),
                    args.max_diff
                )
            })?;
        say!(
            "pose     ATE {:.4} m, RPE {:.4} m / {:.5} rad over {} poses matched by time",
            errors.ate_rmse,
            errors.rpe_rmse,
            errors.rpe_rotation_rmse,
            errors.pairs
        );
        report.trajectory = Some(errors);
        report.ate_rmse = Some(errors.ate_rmse);
        report.rpe_rmse = Some(errors.rpe_rmse);
        if !truth_map.is_empty() && !mapped.is_empty() {
            let est: BTreeMap<u64, Vector3<f64>> = mapped
                .iter()
                .map(|(id, m)| (*id as u64, Vector3::new(m.x, m.y, 0.0)))
                .collect();
            let rmse = map_rmse(&est, &truth_map, &align)
                .map_err(|e| format!("{}: {e}", args.input.display()))?;
            say!(
                "map      landmark RMSE {rmse:.4} m over {} of the {} true landmarks",
                est.len(),
                truth_map.len()
            );
            report.map_rmse = Some(rmse);
        }
        // NEES at the estimates matched to a true pose (the first pose is known exactly).
        let by_time: BTreeMap<u64, &TimedPose> =
            truth_poses.iter().map(|p| (p.t.to_bits(), p)).collect();
        let values: Vec<f64> = input
            .times
            .iter()
            .zip(trace.poses.iter().zip(&trace.pose_covariances))
            .skip(1)
            .filter_map(|(t, (p, c))| {
                by_time
                    .get(&t.to_bits())
                    .and_then(|g| pose_nees(p, c, &g.pose))
            })
            .collect();
        if !values.is_empty() {
            let avg = values.iter().sum::<f64>() / values.len() as f64;
            let b = average_chi_square_band(3.0, values.len());
            say!(
                "NEES     robot pose, time average {avg:.3} (95 % band for {} independent steps [{:.3}, {:.3}])",
                values.len(),
                b.0,
                b.1
            );
            report.average_nees = Some(avg);
            report.nees_band = Some(b);
        }
    }
    Ok(truth_poses)
}

/// `--world MAP.json`: the map's RMSE against a landmark map, after aligning the map alone.
pub(super) fn score_against_world(
    world: &Path,
    mapped: &[(usize, Vector2<f64>)],
    report: &mut FilterReport,
) -> Result<(), String> {
    let truth = io::load_map(world).map_err(|e| e.to_string())?;
    let est: BTreeMap<u64, Vector3<f64>> = mapped
        .iter()
        .map(|(id, m)| (*id as u64, Vector3::new(m.x, m.y, 0.0)))
        .collect();
    let (p, q): (Vec<Vector3<f64>>, Vec<Vector3<f64>>) = est
        .iter()
        .filter_map(|(id, m)| truth.get(id).map(|g| (*m, *g)))
        .unzip();
    let rmse = map_rmse(&est, &truth, &umeyama(&p, &q, false))
        .map_err(|e| format!("{}: {e}", world.display()))?;
    say!(
        "map      landmark RMSE against {} after alignment (of the map alone): {rmse:.4} m over {} of {} landmarks",
        world.display(),
        est.len(),
        truth.len()
    );
    report.world_landmark_rmse = Some(rmse);
    Ok(())
}
