//! `tether eval`: an estimated trajectory (TUM) against ground truth (TUM), and optionally a
//! landmark map against a true map, with evo's conventions.

use std::path::PathBuf;

use serde::Serialize;

use tether::eval::{Alignment, TrajectoryErrors, default_alignment, map_rmse, trajectory_errors};
use tether::io;

#[derive(clap::Args)]
pub struct EvalArgs {
    /// The estimate, TUM format (`t x y z qx qy qz qw`).
    estimate: PathBuf,
    /// The ground truth: TUM format, or a tether log (its `truth` records).
    truth: PathBuf,
    /// Alignment before the errors: se2 for planar trajectories, se3 otherwise (default), sim3
    /// to correct the scale too, none.
    #[arg(long, value_enum)]
    align: Option<Alignment>,
    /// Largest time difference (s) for associating poses (evo's `--t_max_diff`).
    #[arg(long, default_value_t = 0.01)]
    max_diff: f64,
    /// An estimated map (JSON from `--export-map`).
    #[arg(long, requires = "map_gt")]
    map_est: Option<PathBuf>,
    /// The true map: `id x y` text (world.dat, MRCLAM's Landmark_Groundtruth.dat), a map JSON
    /// or a tether log.
    #[arg(long, requires = "map_est")]
    map_gt: Option<PathBuf>,
    #[arg(long)]
    report: Option<PathBuf>,
}

#[derive(Serialize)]
struct EvalReport {
    estimate: String,
    truth: String,
    alignment: Alignment,
    #[serde(flatten)]
    errors: TrajectoryErrors,
    map_rmse: Option<f64>,
    landmarks: Option<usize>,
}

pub fn run(args: &EvalArgs) -> Result<(), String> {
    if !(args.max_diff.is_finite() && args.max_diff >= 0.0) {
        return Err(format!(
            "--max-diff: expected a non-negative number of seconds, found {}",
            args.max_diff
        ));
    }
    let estimate = io::load_tum(&args.estimate).map_err(|e| e.to_string())?;
    let truth = io::load_trajectory(&args.truth).map_err(|e| e.to_string())?;
    let alignment = args
        .align
        .unwrap_or_else(|| default_alignment(&[&estimate, &truth]));
    let (errors, align) = trajectory_errors(&estimate, &truth, alignment, args.max_diff)
        .ok_or_else(|| {
            format!(
                "{} and {} do not overlap in time: fewer than two poses lie within --max-diff {} s of each other ({} .. {} against {} .. {})",
                args.estimate.display(),
                args.truth.display(),
                args.max_diff,
                estimate.first().map_or(f64::NAN, |p| p.t),
                estimate.last().map_or(f64::NAN, |p| p.t),
                truth.first().map_or(f64::NAN, |p| p.t),
                truth.last().map_or(f64::NAN, |p| p.t),
            )
        })?;
    say!(
        "trajectory  {} poses associated of {} estimated and {} true, alignment {alignment:?}{}",
        errors.pairs,
        estimate.len(),
        truth.len(),
        if alignment == Alignment::Sim3 {
            format!(" (scale {:.6})", errors.scale)
        } else {
            String::new()
        }
    );
    say!("ATE         RMSE {:.6} m", errors.ate_rmse);
    say!(
        "RPE         RMSE {:.6} m, {:.6} rad (consecutive associated poses)",
        errors.rpe_rmse,
        errors.rpe_rotation_rmse
    );
    let mut report = EvalReport {
        estimate: args.estimate.display().to_string(),
        truth: args.truth.display().to_string(),
        alignment,
        errors,
        map_rmse: None,
        landmarks: None,
    };
    if let (Some(est_path), Some(gt_path)) = (&args.map_est, &args.map_gt) {
        let est = io::load_map(est_path).map_err(|e| e.to_string())?;
        let gt = io::load_map(gt_path).map_err(|e| e.to_string())?;
        let rmse = map_rmse(&est, &gt, &align)
            .map_err(|e| format!("{} against {}: {e}", est_path.display(), gt_path.display()))?;
        say!(
            "map         RMSE {rmse:.6} m over {} landmarks (under the trajectory's alignment)",
            est.len()
        );
        report.map_rmse = Some(rmse);
        report.landmarks = Some(est.len());
    }
    if let Some(path) = &args.report {
        io::write_json(path, &report)
            .map_err(|e| format!("{}: cannot write: {e}", path.display()))?;
    }
    Ok(())
}
