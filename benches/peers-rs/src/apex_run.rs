//! apex-solver: its own g2o reader (apex-io), `BetweenFactor`s whitened by each edge's
//! information through a `NoiseModel` (the factor alone is unweighted), the first vertex held
//! fixed, and its Gauss-Newton or Levenberg-Marquardt with default configuration.

use std::collections::HashMap;

use apex_solver::JacobianMode;
use apex_solver::apex_io::{G2oLoader, Graph, GraphLoader};
use apex_solver::apex_manifolds::ManifoldType;
use apex_solver::core::noise::NoiseModel;
use apex_solver::core::problem::Problem;
use apex_solver::factors::pose::BetweenFactor;
use apex_solver::optimizer::{GaussNewton, LevenbergMarquardt};
use nalgebra_apex::{DMatrix, DVector};

use crate::estimate::Pose;
use crate::{Algorithm, Run};

fn noise(information: &[f64], dim: usize) -> Result<NoiseModel, String> {
    NoiseModel::from_information(DMatrix::from_column_slice(dim, dim, information))
        .map_err(|e| e.to_string())
}

/// The problem, and each vertex's key with its manifold's dimension.
fn build(graph: &Graph) -> Result<(Problem, Vec<(usize, apex_solver::core::VarKey)>), String> {
    let mut problem = Problem::new(JacobianMode::Sparse);
    let mut keys = HashMap::new();
    let mut ids: Vec<usize> = graph
        .vertices_se2
        .keys()
        .chain(graph.vertices_se3.keys())
        .copied()
        .collect();
    ids.sort_unstable();
    for &id in &ids {
        let key = if let Some(v) = graph.vertices_se2.get(&id) {
            let p = &v.pose;
            problem.add_variable(
                ManifoldType::SE2,
                DVector::from_vec(vec![p.x(), p.y(), p.angle()]),
            )
        } else {
            let p = &graph.vertices_se3[&id].pose;
            let (t, q) = (p.translation(), p.rotation_quaternion());
            let params = vec![t.x, t.y, t.z, q.w, q.i, q.j, q.k];
            problem.add_variable(ManifoldType::SE3, DVector::from_vec(params))
        };
        keys.insert(id, key);
    }
    let first = *ids.first().ok_or("no vertices")?;
    let dof = if graph.vertices_se2.contains_key(&first) {
        3
    } else {
        6
    };
    for i in 0..dof {
        problem.fix_variable(keys[&first], i);
    }
    let key = |id: &usize| {
        keys.get(id)
            .copied()
            .ok_or(format!("edge to unknown vertex {id}"))
    };
    for e in &graph.edges_se2 {
        let factor = Box::new(BetweenFactor::new(e.measurement.clone()));
        let model = noise(e.information.as_slice(), 3)?;
        problem.add_residual_block_with_noise(&[key(&e.from)?, key(&e.to)?], factor, None, model);
    }
    for e in &graph.edges_se3 {
        let factor = Box::new(BetweenFactor::new(e.measurement.clone()));
        let model = noise(e.information.as_slice(), 6)?;
        problem.add_residual_block_with_noise(&[key(&e.from)?, key(&e.to)?], factor, None, model);
    }
    Ok((problem, ids.into_iter().map(|id| (id, keys[&id])).collect()))
}

pub fn run(path: &str, algorithm: Algorithm) -> Result<Run, String> {
    let graph = G2oLoader::load(path).map_err(|e| e.to_string())?;
    let (mut problem, keys) = build(&graph)?;
    let start = std::time::Instant::now();
    let result = match algorithm {
        Algorithm::GaussNewton => GaussNewton::new().optimize(&mut problem),
        Algorithm::LevenbergMarquardt => LevenbergMarquardt::new().optimize(&mut problem),
    }
    .map_err(|e| e.to_string())?;
    let time_opt_s = start.elapsed().as_secs_f64();
    let poses = keys
        .into_iter()
        .filter_map(|(id, key)| {
            let p = result.parameters.get(key)?.as_param_slice();
            Some((
                id,
                match p.len() {
                    3 => Pose::Se2 {
                        x: p[0],
                        y: p[1],
                        theta: p[2],
                    },
                    _ => Pose::Se3 {
                        t: [p[0], p[1], p[2]],
                        q: [p[4], p[5], p[6], p[3]],
                    },
                },
            ))
        })
        .collect();
    Ok(Run {
        time_opt_s,
        iterations: Some(result.iterations),
        poses,
        note: format!("{:?}", result.status),
    })
}
