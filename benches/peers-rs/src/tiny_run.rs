//! tiny-solver: its own `read_g2o` drops the information matrices and puts a Huber loss on
//! every edge, so the problem is built here from apex-io's parse instead: tiny-solver's
//! `BetweenFactorSE2` / `BetweenFactorSE3` and `SE3Manifold`, each residual whitened by the
//! edge's square-root information (reordered to tiny-solver's rotation-first SE(3) log), a
//! stiff prior on the first vertex, and its Gauss-Newton or Levenberg-Marquardt with default
//! options. Its Jacobians are automatic (dual numbers).

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use apex_solver::apex_io::{G2oLoader, GraphLoader};
use nalgebra as na;
use tiny_solver::factors::{BetweenFactorSE2, BetweenFactorSE3, Factor, PriorFactor};
use tiny_solver::manifold::se3::SE3Manifold;
use tiny_solver::optimizer::Optimizer;
use tiny_solver::problem::Problem;
use tiny_solver::{GaussNewtonOptimizer, LevenbergMarquardtOptimizer};

use crate::estimate::Pose;
use crate::{Algorithm, Run};

/// `S r` for an inner factor's residual `r`, with `Sᵀ S = Ω`.
struct Whitened<F> {
    inner: F,
    sqrt_information: na::DMatrix<f64>,
}

impl<T: na::RealField, F: Factor<T>> Factor<T> for Whitened<F> {
    fn residual_func(&self, params: &[na::DVector<T>]) -> na::DVector<T> {
        self.sqrt_information.clone().cast::<T>() * self.inner.residual_func(params)
    }
}

/// The upper-triangular `S = Lᵀ` of `Ω = L Lᵀ` (`Ω` column-major, `dim × dim`).
fn sqrt_information(information: &[f64], dim: usize) -> Result<na::DMatrix<f64>, String> {
    let omega = na::DMatrix::from_column_slice(dim, dim, information);
    let cholesky = omega
        .cholesky()
        .ok_or("an information matrix is not positive definite")?;
    Ok(cholesky.l().transpose())
}

/// `Ω` with translation and rotation blocks swapped: g2o's `(t, r)` order to `(r, t)`.
fn rotation_first(information: &[f64]) -> Vec<f64> {
    let order = [3, 4, 5, 0, 1, 2];
    let mut out = vec![0.0; 36];
    for c in 0..6 {
        for r in 0..6 {
            out[r + 6 * c] = information[order[r] + 6 * order[c]];
        }
    }
    out
}

/// Counts tiny-solver's `iter:` trace lines, one per iteration (it returns no count).
struct IterationCounter(AtomicUsize);

impl log::Log for IterationCounter {
    fn enabled(&self, metadata: &log::Metadata) -> bool {
        metadata.target().starts_with("tiny_solver")
    }
    fn log(&self, record: &log::Record) {
        if self.enabled(record.metadata()) && record.args().to_string().starts_with("iter:") {
            self.0.fetch_add(1, Ordering::Relaxed);
        }
    }
    fn flush(&self) {}
}

static ITERATIONS: IterationCounter = IterationCounter(AtomicUsize::new(0));

pub fn run(path: &str, algorithm: Algorithm) -> Result<Run, String> {
    let graph = G2oLoader::load(path).map_err(|e| e.to_string())?;
    let mut problem = Problem::new();
    let mut init = HashMap::new();
    let name = |id: usize| format!("x{id}");
    for (&id, v) in &graph.vertices_se2 {
        init.insert(
            name(id),
            na::dvector![v.pose.angle(), v.pose.x(), v.pose.y()],
        );
    }
    for (&id, v) in &graph.vertices_se3 {
        let (t, q) = (v.pose.translation(), v.pose.rotation_quaternion());
        problem.set_variable_manifold(&name(id), Arc::new(SE3Manifold));
        init.insert(name(id), na::dvector![q.i, q.j, q.k, q.w, t.x, t.y, t.z]);
    }
    for e in &graph.edges_se2 {
        let m = &e.measurement;
        let factor = Whitened {
            inner: BetweenFactorSE2 {
                dx: m.x(),
                dy: m.y(),
                dtheta: m.angle(),
            },
            sqrt_information: sqrt_information(e.information.as_slice(), 3)?,
        };
        problem.add_residual_block(3, &[&name(e.from), &name(e.to)], Box::new(factor), None);
    }
    for e in &graph.edges_se3 {
        let (t, q) = (
            e.measurement.translation(),
            e.measurement.rotation_quaternion(),
        );
        let inner = BetweenFactorSE3 {
            dtx: t.x,
            dty: t.y,
            dtz: t.z,
            dqx: q.i,
            dqy: q.j,
            dqz: q.k,
            dqw: q.w,
        };
        let information = rotation_first(e.information.as_slice());
        let factor = Whitened {
            inner,
            sqrt_information: sqrt_information(&information, 6)?,
        };
        problem.add_residual_block(6, &[&name(e.from), &name(e.to)], Box::new(factor), None);
    }
    let first = graph
        .vertices_se2
        .keys()
        .chain(graph.vertices_se3.keys())
        .min()
        .copied();
    let first = name(first.ok_or("no vertices")?);
    let x0 = init[&first].clone();
    let prior = Whitened {
        inner: PriorFactor { v: x0.clone() },
        sqrt_information: na::DMatrix::identity(x0.len(), x0.len()) * 1e3,
    };
    problem.add_residual_block(x0.len(), &[&first], Box::new(prior), None);

    // Set once per process; a repeat finds it set already.
    let _ = log::set_logger(&ITERATIONS);
    log::set_max_level(log::LevelFilter::Trace);
    let start = std::time::Instant::now();
    let result = match algorithm {
        Algorithm::GaussNewton => GaussNewtonOptimizer::new().optimize(&problem, &init, None),
        Algorithm::LevenbergMarquardt => {
            LevenbergMarquardtOptimizer::default().optimize(&problem, &init, None)
        }
    };
    let time_opt_s = start.elapsed().as_secs_f64();
    let values = result.ok_or("the optimiser returned no solution (a failed linear solve)")?;
    let poses = values
        .iter()
        .filter_map(|(key, p)| {
            let id: usize = key.strip_prefix('x')?.parse().ok()?;
            Some((
                id,
                match p.len() {
                    3 => Pose::Se2 {
                        x: p[1],
                        y: p[2],
                        theta: p[0],
                    },
                    _ => Pose::Se3 {
                        t: [p[4], p[5], p[6]],
                        q: [p[0], p[1], p[2], p[3]],
                    },
                },
            ))
        })
        .collect();
    Ok(Run {
        time_opt_s,
        iterations: Some(ITERATIONS.0.swap(0, Ordering::Relaxed)),
        poses,
        note: String::new(),
    })
}
