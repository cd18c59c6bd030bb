//! `ate`: an estimated trajectory against the truth (tether's `eval::trajectory_errors`).

use crate::arrays::f64_array;
use crate::values::pose3_of_row;
use numpy::PyUntypedArrayMethods;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use std::collections::HashMap;
use tether::eval::{Alignment, StampedPose, planar_pose, trajectory_errors};

/// Rows `(x, y, θ)` (N, 3) or `(x, y, z, qx, qy, qz, qw)` (N, 7) as poses stamped by row.
fn stamped(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<StampedPose>> {
    let array = f64_array(obj, name)?;
    let width = match array.shape() {
        [_, w @ (3 | 7)] => *w,
        shape => {
            return Err(PyValueError::new_err(format!(
                "`{name}`: expected shape (N, 3) of (x, y, θ) or (N, 7) of (x, y, z, qx, qy, qz, qw), got {shape:?}"
            )));
        }
    };
    crate::arrays::check_finite(&array, name)?;
    let view = array.as_array();
    Ok((0..array.shape()[0])
        .map(|i| {
            let v = |c: usize| view[&[i, c][..]];
            let pose = if width == 3 {
                planar_pose(v(0), v(1), v(2))
            } else {
                pose3_of_row(&nalgebra::SVector::<f64, 7>::from_fn(|r, _| v(r)))
            };
            StampedPose { t: i as f64, pose }
        })
        .collect())
}

/// The absolute trajectory error (RMSE of positions) and the relative pose errors of
/// `estimate` against `truth`, row by row, after aligning them by `align` (`"se2"`, `"se3"`,
/// `"sim3"` or `"none"`): a dict with `ate_rmse`, `rpe_rmse`, `rpe_rotation_rmse`, `scale`,
/// `pairs`.
#[pyfunction]
#[pyo3(signature = (estimate, truth, align = "se2"))]
pub fn ate(
    estimate: &Bound<'_, PyAny>,
    truth: &Bound<'_, PyAny>,
    align: &str,
) -> PyResult<HashMap<String, f64>> {
    let alignment = match align {
        "se2" => Alignment::Se2,
        "se3" => Alignment::Se3,
        "sim3" => Alignment::Sim3,
        "none" => Alignment::None,
        other => {
            return Err(PyValueError::new_err(format!(
                "`align`: expected \"se2\", \"se3\", \"sim3\" or \"none\", got {other:?}"
            )));
        }
    };
    let (e, t) = (stamped(estimate, "estimate")?, stamped(truth, "truth")?);
    if e.len() != t.len() {
        return Err(PyValueError::new_err(format!(
            "`estimate` has {} rows and `truth` {}",
            e.len(),
            t.len()
        )));
    }
    let (errors, _) = trajectory_errors(&e, &t, alignment, 0.5)
        .ok_or_else(|| PyValueError::new_err("fewer than 2 poses to compare"))?;
    Ok(HashMap::from([
        ("ate_rmse".to_string(), errors.ate_rmse),
        ("rpe_rmse".to_string(), errors.rpe_rmse),
        ("rpe_rotation_rmse".to_string(), errors.rpe_rotation_rmse),
        ("scale".to_string(), errors.scale),
        ("pairs".to_string(), errors.pairs as f64),
    ]))
}
