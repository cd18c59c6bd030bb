//! Chordal initialisation (Carlone et al. 2015; Martinec & Pajdla 2007).
//!
//! 1. Rotations: minimise `Σ κ ‖Rⱼ − Rᵢ R̃ᵢⱼ‖²_F` over unconstrained matrices, which is linear
//!    least squares (in 2D over `(cos θ, sin θ)`, in 3D over `vec(R)`), with each
//!    component's root held at its value; project every result back to SO(d).
//! 2. Translations: with the rotations fixed, minimise `Σ τ ‖tⱼ − tᵢ − Rᵢ t̃ᵢⱼ‖²`. Its normal
//!    matrix is `L ⊗ I_d` (`L` the τ-weighted graph Laplacian), so the d coordinates are d
//!    right-hand sides of one scalar system: about d³ times fewer flops than the block system.
//!
//! Both are solved with the crate's sparse normal equations and Cholesky. The translations'
//! matrix does not depend on the rotations, only its right-hand sides do, so on large graphs
//! it is analysed and factored on a second thread while the rotations are solved.

use nalgebra::{DMatrix, Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};
use rustc_hash::FxHashMap as HashMap;
use thiserror::Error;

use super::odometry::PoseGraph;
use super::{PointSighting, RelativePose};
use crate::geometry::{SE2, SE3};
use crate::graph::{Key, Values, Variable};
use crate::linear::{
    Factorisation, LinearError, ND_MIN_BLOCKS, NormalEquations, Ordering, OrderingMemory,
    SparseCholesky,
};

/// Why an initialisation failed.
#[derive(Debug, Error)]
pub enum InitError {
    /// A linear solve of the relaxation failed.
    #[error("chordal initialisation: {0}")]
    Linear(#[from] LinearError),
    /// The measurements mix SE(2) and SE(3).
    #[error("chordal initialisation needs SE(2) or SE(3) relative poses of one kind")]
    MixedKinds,
}

/// One linear residual `r(x) = Σ Aₖ x_{vₖ} + b` with weight `w` (Ω = w I). Its Jacobian and
/// weight fix the normal matrix; the residuals at the starting point (one or more right-hand
/// sides) are kept apart, so that a system can be factored before they are known.
struct LinearTerm {
    vars: [usize; 2],
    /// Column-major D × (2·dim): `[A_i | A_j]`.
    jacobian: Vec<f64>,
    weight: f64,
}

/// `min Σ w‖r‖²` over the free variables of `n_vars` of dimension `dim`.
struct LinearProblem<'a> {
    n_vars: usize,
    dim: usize,
    free: &'a [bool],
    terms: &'a [LinearTerm],
}

/// The normal equations of a [`LinearProblem`], analysed and (after
/// [`Self::factorize`]) factored.
struct LinearSystem {
    ne: NormalEquations,
    chol: SparseCholesky,
    n_vars: usize,
    dim: usize,
    /// The residuals' length D.
    rows: usize,
}

impl LinearSystem {
    /// Assembles `H = Σ w AᵀA` of `terms` and analyses its pattern (the ordering is chosen
    /// once per block graph and remembered, so two systems on one graph share it).
    fn analyse(problem: &LinearProblem, memory: &OrderingMemory) -> Result<Self, LinearError> {
        let LinearProblem {
            n_vars,
            dim,
            free,
            terms,
        } = *problem;
        let dims = vec![dim; n_vars];
        let (mut ne, plan) =
            NormalEquations::new(&dims, free, terms.iter().map(|t| t.vars.as_slice()));
        let rows = terms.first().map_or(dim, |t| t.jacobian.len() / (2 * dim));
        let mut information = DMatrix::<f64>::zeros(rows, rows);
        let mut scratch = vec![0.0; NormalEquations::scratch_len(rows, 2 * dim)];
        let zero = vec![0.0; rows];
        for (k, t) in terms.iter().enumerate() {
            information.fill_diagonal(t.weight);
            ne.accumulate(
                &plan,
                k,
                &zero,
                &t.jacobian,
                information.as_slice(),
                &mut scratch,
            );
        }
        let chol = SparseCholesky::analyse_ordered(
            &ne,
            Ordering::Auto,
            Factorisation::Auto,
            Some(memory),
        )?;
        Ok(Self {
            ne,
            chol,
            n_vars,
            dim,
            rows,
        })
    }

    /// The numeric factorisation of `H`.
    fn factorize(&mut self) -> Result<(), LinearError> {
        self.chol.factorize(&self.ne)
    }

    /// The steps δ minimising `Σ w‖r + A δ‖²` for each of `rhs` right-hand sides, where
    /// `residuals` holds, term after term, its `rhs` residual vectors back to back. Returns
    /// δ for every variable (zero for fixed ones) in blocks of `dim`, right-hand side after
    /// right-hand side.
    fn solve(&mut self, terms: &[LinearTerm], residuals: &[f64], rhs: usize) -> Vec<f64> {
        let (d, dim, n_vars) = (self.rows, self.dim, self.n_vars);
        let mut out = vec![0.0; n_vars * dim * rhs];
        let mut step = vec![0.0; self.ne.dim()];
        for r in 0..rhs {
            // −g = −Σ Jᵀ w r, per variable block.
            step.fill(0.0);
            for (k, t) in terms.iter().enumerate() {
                let res = &residuals[(k * rhs + r) * d..(k * rhs + r + 1) * d];
                for (slot, &v) in t.vars.iter().enumerate() {
                    let Some(o) = self.ne.offset(v) else { continue };
                    for c in 0..dim {
                        let col = &t.jacobian[(slot * dim + c) * d..(slot * dim + c + 1) * d];
                        step[o + c] -=
                            t.weight * col.iter().zip(res).map(|(a, b)| a * b).sum::<f64>();
                    }
                }
            }
            self.chol.solve_in_place(&mut step);
            for v in 0..n_vars {
                if let Some(o) = self.ne.offset(v) {
                    let base = r * n_vars * dim + v * dim;
                    out[base..base + dim].copy_from_slice(&step[o..o + dim]);
                }
            }
        }
        out
    }
}

/// Factors the rotation and translation systems, the translations' on a second thread on
/// large graphs: its matrix (the weighted Laplacian) does not depend on the rotations, only its
/// right-hand sides do. The rotations' analysis runs first so that the translations reuse its
/// ordering when the two share a block graph. Returns the rotations' steps for their
/// `residuals` (`rhs` right-hand sides) and the factored translation system.
fn factor_both(
    rotations: &LinearProblem,
    residuals: &[f64],
    rhs: usize,
    translations: &LinearProblem,
    memory: &OrderingMemory,
) -> Result<(Vec<f64>, LinearSystem), LinearError> {
    let mut rotation = LinearSystem::analyse(rotations, memory)?;
    let (translation, rotation_step) = crate::linear::join(
        rotations.n_vars >= ND_MIN_BLOCKS,
        || {
            let mut translation = LinearSystem::analyse(translations, memory)?;
            translation.factorize()?;
            Ok::<_, LinearError>(translation)
        },
        || {
            rotation.factorize()?;
            Ok::<_, LinearError>(rotation.solve(rotations.terms, residuals, rhs))
        },
    );
    Ok((rotation_step?, translation?))
}

/// Nearest rotation to `m` in the Frobenius norm: `U diag(1, 1, det(U Vᵀ)) Vᵀ`.
fn project_to_so3(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u.expect("requested"), svd.v_t.expect("requested"));
    let mut s = Matrix3::identity();
    s[(2, 2)] = (u * v_t).determinant().signum();
    u * s * v_t
}

/// Chordal initial values for every pose of `edges`; each component's root keeps its value
/// in `existing` (or the identity).
pub fn chordal_initialisation(
    edges: &[RelativePose],
    existing: &Values,
    fixed: &[Key],
) -> Result<Values, InitError> {
    chordal_initialisation_with_points(edges, &[], existing, fixed)
}

/// [`chordal_initialisation`] of a landmark graph: the rotations from the relative poses,
/// then the translations and the landmarks of `points` in one linear least-squares solve
/// (`lₖ − tᵢ − Rᵢ p̃ = 0` beside `tⱼ − tᵢ − Rᵢ t̃ = 0`), so that the landmarks pull on the
/// poses instead of being placed after them. 2D graphs; the result holds the points too.
pub fn chordal_initialisation_with_points(
    edges: &[RelativePose],
    points: &[PointSighting],
    existing: &Values,
    fixed: &[Key],
) -> Result<Values, InitError> {
    chordal_initialisation_remembering(edges, points, existing, fixed, &OrderingMemory::new())
}

/// [`chordal_initialisation_with_points`] whose linear systems take their ordering from
/// `memory`, or leave it there: a solve of the same graph analysed with the same memory
/// ([`crate::solve::Solver::remembering`]) then orders it once for all three.
pub fn chordal_initialisation_remembering(
    edges: &[RelativePose],
    points: &[PointSighting],
    existing: &Values,
    fixed: &[Key],
    memory: &OrderingMemory,
) -> Result<Values, InitError> {
    let graph = PoseGraph::new(edges, existing);
    let mut free = vec![true; graph.order.len()];
    for r in graph.roots(fixed) {
        free[r] = false;
    }
    let PoseGraph { order, index, .. } = graph;
    let three_d = matches!(
        edges.first().map(|e| e.measurement),
        Some(Variable::Pose3(_))
    );
    if edges
        .iter()
        .any(|e| matches!(e.measurement, Variable::Pose3(_)) != three_d)
    {
        return Err(InitError::MixedKinds);
    }
    if three_d {
        chordal_3d(edges, existing, &order, &index, &free, memory)
    } else {
        chordal_2d(edges, points, existing, &order, &index, &free, memory)
    }
}

fn chordal_2d(
    edges: &[RelativePose],
    points: &[PointSighting],
    existing: &Values,
    order: &[Key],
    index: &HashMap<Key, usize>,
    free: &[bool],
    memory: &OrderingMemory,
) -> Result<Values, InitError> {
    let n = order.len();
    let root_pose = |v: usize| {
        existing
            .get(order[v])
            .and_then(|x| x.as_pose2().copied())
            .unwrap_or_else(SE2::identity)
    };
    // Rotations as (c, s): x_j − A(θ̃) x_i = 0 with A = [[c̃, −s̃], [s̃, c̃]].
    let mut x0 = vec![0.0; 2 * n];
    for v in (0..n).filter(|&v| !free[v]) {
        let th = root_pose(v).theta;
        x0[2 * v] = th.cos();
        x0[2 * v + 1] = th.sin();
    }
    let (rotation_terms, rotation_residuals) = rotation_terms_2d(edges, index, &x0);
    // Translations and points: t_j − t_i − R_i t̃ = 0 and l_k − t_i − R_i p̃ = 0; point k is
    // variable n + k (points seen from poses outside `index` are left out).
    let (point_index, point_order) = point_variables(points, index, n);
    let total = n + point_order.len();
    let mut all_free = free.to_vec();
    all_free.resize(total, true);
    let mut t0 = vec![0.0; 2 * total];
    for v in (0..n).filter(|&v| !free[v]) {
        let p = root_pose(v);
        t0[2 * v] = p.t.x;
        t0[2 * v + 1] = p.t.y;
    }
    let relative = edges.iter().map(|e| {
        let z = e.measurement.as_pose2().expect("checked kind");
        (index[&e.from], index[&e.to], z.t, e.tau)
    });
    let sightings = points.iter().filter_map(|p| {
        let position = *p.position.as_point2()?;
        let pose = *index.get(&p.pose)?;
        Some((pose, point_index[&p.point], position, p.weight))
    });
    let links: Vec<_> = relative.chain(sightings).collect();
    // The Jacobian [−I | I] and the isotropic weights make the normal matrix L ⊗ I₂ (L the
    // weighted graph Laplacian): x and y are two right-hand sides of one scalar system.
    let translation_terms: Vec<LinearTerm> = links
        .iter()
        .map(|&(i, j, _, weight)| LinearTerm {
            vars: [i, j],
            jacobian: vec![-1.0, 1.0],
            weight,
        })
        .collect();
    let (step, mut translation) = factor_both(
        &LinearProblem {
            n_vars: n,
            dim: 2,
            free,
            terms: &rotation_terms,
        },
        &rotation_residuals,
        1,
        &LinearProblem {
            n_vars: total,
            dim: 1,
            free: &all_free,
            terms: &translation_terms,
        },
        memory,
    )?;
    let theta: Vec<f64> = (0..n)
        .map(|v| (x0[2 * v + 1] + step[2 * v + 1]).atan2(x0[2 * v] + step[2 * v]))
        .collect();
    let mut residuals = Vec::with_capacity(2 * links.len());
    for &(i, j, measured, _) in &links {
        let rt = SE2::new(0.0, 0.0, theta[i]).rotation() * measured;
        residuals.extend([
            t0[2 * j] - t0[2 * i] - rt.x,
            t0[2 * j + 1] - t0[2 * i + 1] - rt.y,
        ]);
    }
    let step = translation.solve(&translation_terms, &residuals, 2);
    let mut values = Values::new();
    for v in 0..n {
        let pose = if free[v] {
            SE2::new(
                t0[2 * v] + step[v],
                t0[2 * v + 1] + step[total + v],
                theta[v],
            )
        } else {
            root_pose(v)
        };
        values.insert(order[v], Variable::Pose2(pose));
    }
    for (k, key) in point_order.iter().enumerate() {
        let v = n + k;
        values.insert(
            *key,
            Variable::Point2(Vector2::new(step[v], step[total + v])),
        );
    }
    Ok(values)
}

/// The 2D rotation system's terms `x_j − A(θ̃) x_i = 0`, `A = [[c̃, −s̃], [s̃, c̃]]`, with
/// their residuals at the rotations `x0 = (cos θ, sin θ)` per pose.
fn rotation_terms_2d(
    edges: &[RelativePose],
    index: &HashMap<Key, usize>,
    x0: &[f64],
) -> (Vec<LinearTerm>, Vec<f64>) {
    let mut terms = Vec::with_capacity(edges.len());
    let mut residuals = Vec::with_capacity(2 * edges.len());
    for e in edges {
        let z = e.measurement.as_pose2().expect("checked kind");
        let (i, j) = (index[&e.from], index[&e.to]);
        let (s, c) = z.theta.sin_cos();
        let (ci, si, cj, sj) = (x0[2 * i], x0[2 * i + 1], x0[2 * j], x0[2 * j + 1]);
        residuals.extend([cj - (c * ci - s * si), sj - (s * ci + c * si)]);
        // Column-major 2×4: [−A | I].
        let jacobian = vec![-c, -s, s, -c, 1.0, 0.0, 0.0, 1.0];
        terms.push(LinearTerm {
            vars: [i, j],
            jacobian,
            weight: e.kappa,
        });
    }
    (terms, residuals)
}

/// The points seen from poses of `index`, numbered `n, n + 1, …` in order of first sighting:
/// their variable indices and their keys in that order.
fn point_variables(
    points: &[PointSighting],
    index: &HashMap<Key, usize>,
    n: usize,
) -> (HashMap<Key, usize>, Vec<Key>) {
    let mut point_index: HashMap<Key, usize> = HashMap::default();
    let mut point_order: Vec<Key> = Vec::new();
    for p in points.iter().filter(|p| index.contains_key(&p.pose)) {
        point_index.entry(p.point).or_insert_with(|| {
            point_order.push(p.point);
            n + point_order.len() - 1
        });
    }
    (point_index, point_order)
}

fn chordal_3d(
    edges: &[RelativePose],
    existing: &Values,
    order: &[Key],
    index: &HashMap<Key, usize>,
    free: &[bool],
    memory: &OrderingMemory,
) -> Result<Values, InitError> {
    let n = order.len();
    let root_pose = |v: usize| {
        existing
            .get(order[v])
            .and_then(|x| x.as_pose3().copied())
            .unwrap_or_else(SE3::identity)
    };
    // Rotations row by row: row ρ of R_j = R_i R̃ gives ρ_j = R̃ᵀ ρ_i, the same 3×3 system for
    // each of the three rows (three right-hand sides of one factorisation).
    let mut x0 = vec![Matrix3::zeros(); n];
    for v in (0..n).filter(|&v| !free[v]) {
        x0[v] = root_pose(v).rotation_matrix();
    }
    let mut rotation_terms = Vec::with_capacity(edges.len());
    let mut rotation_residuals = Vec::with_capacity(9 * edges.len());
    for e in edges {
        let z = e
            .measurement
            .as_pose3()
            .expect("checked kind")
            .rotation_matrix();
        let (i, j) = (index[&e.from], index[&e.to]);
        let zt = z.transpose();
        // r_row = ρ_j − R̃ᵀ ρ_i at the starting point, for rows 0, 1, 2.
        for row in 0..3 {
            let (ri, rj) = (x0[i].row(row).transpose(), x0[j].row(row).transpose());
            rotation_residuals.extend((rj - zt * ri).iter());
        }
        // Column-major 3×6: [−R̃ᵀ | I].
        let mut jacobian = Vec::with_capacity(18);
        jacobian.extend((-zt).iter());
        jacobian.extend(Matrix3::<f64>::identity().iter());
        rotation_terms.push(LinearTerm {
            vars: [i, j],
            jacobian,
            weight: e.kappa,
        });
    }
    // [−I | I] with an isotropic weight: x, y and z are three right-hand sides of one scalar
    // Laplacian system (as in 2D).
    let translation_terms: Vec<LinearTerm> = edges
        .iter()
        .map(|e| LinearTerm {
            vars: [index[&e.from], index[&e.to]],
            jacobian: vec![-1.0, 1.0],
            weight: e.tau,
        })
        .collect();
    let problem = |dim, terms| LinearProblem {
        n_vars: n,
        dim,
        free,
        terms,
    };
    let (step, mut translation) = factor_both(
        &problem(3, &rotation_terms),
        &rotation_residuals,
        3,
        &problem(1, &translation_terms),
        memory,
    )?;
    let rotations: Vec<Matrix3<f64>> = (0..n)
        .map(|v| {
            if !free[v] {
                return root_pose(v).rotation_matrix();
            }
            let mut m = x0[v];
            for row in 0..3 {
                let base = row * n * 3 + v * 3;
                for c in 0..3 {
                    m[(row, c)] += step[base + c];
                }
            }
            project_to_so3(&m)
        })
        .collect();
    let mut t0 = vec![0.0; 3 * n];
    for v in (0..n).filter(|&v| !free[v]) {
        t0[3 * v..3 * v + 3].copy_from_slice(root_pose(v).translation.as_slice());
    }
    let mut residuals = Vec::with_capacity(3 * edges.len());
    for (e, t) in edges.iter().zip(&translation_terms) {
        let z = e.measurement.as_pose3().expect("checked kind");
        let [i, j] = t.vars;
        let rt = rotations[i] * z.translation;
        residuals.extend((0..3).map(|k| t0[3 * j + k] - t0[3 * i + k] - rt[k]));
    }
    let step = translation.solve(&translation_terms, &residuals, 3);
    let mut values = Values::new();
    for v in 0..n {
        let pose = if free[v] {
            let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
                rotations[v],
            ));
            SE3::new(q, Vector3::from_fn(|k, _| t0[3 * v + k] + step[k * n + v]))
        } else {
            root_pose(v)
        };
        values.insert(order[v], Variable::Pose3(pose));
    }
    Ok(values)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::so3;

    #[test]
    fn recovers_noise_free_3d_loop() {
        // Poses on a ring; measurements exact, including a loop closure.
        let truth: Vec<SE3> = (0..8)
            .map(|k| {
                let a = k as f64 * std::f64::consts::TAU / 8.0;
                SE3::new(
                    so3::exp(&Vector3::new(0.1, 0.2, a)),
                    Vector3::new(3.0 * a.cos(), 3.0 * a.sin(), 0.1 * k as f64),
                )
            })
            .collect();
        let mut edges = Vec::new();
        for k in 0..8 {
            let (i, j) = (k, (k + 1) % 8);
            edges.push(RelativePose {
                from: Key(i as u64),
                to: Key(j as u64),
                measurement: Variable::Pose3(truth[i].between(&truth[j])),
                kappa: 1.0,
                tau: 1.0,
            });
        }
        let mut existing = Values::new();
        existing.insert(Key(0), Variable::Pose3(truth[0]));
        let v = chordal_initialisation(&edges, &existing, &[]).unwrap();
        for (k, t) in truth.iter().enumerate() {
            let p = v.get(Key(k as u64)).unwrap().as_pose3().unwrap();
            assert!(p.rotation.angle_to(&t.rotation) < 1e-9, "pose {k}");
            assert!((p.translation - t.translation).norm() < 1e-9, "pose {k}");
        }
    }

    #[test]
    fn recovers_noise_free_2d_loop() {
        let truth: Vec<SE2> = (0..6)
            .map(|k| SE2::new(k as f64, (k * k) as f64 * 0.1, 0.9 * k as f64))
            .collect();
        let edges: Vec<RelativePose> = (0..6)
            .map(|k| (k, (k + 1) % 6))
            .map(|(i, j)| RelativePose {
                from: Key(i as u64),
                to: Key(j as u64),
                measurement: Variable::Pose2(truth[i].between(&truth[j])),
                kappa: 2.0,
                tau: 3.0,
            })
            .collect();
        let mut existing = Values::new();
        existing.insert(Key(0), Variable::Pose2(truth[0]));
        let v = chordal_initialisation(&edges, &existing, &[]).unwrap();
        for (k, t) in truth.iter().enumerate() {
            let p = v.get(Key(k as u64)).unwrap().as_pose2().unwrap();
            assert!((p.to_vector() - t.to_vector()).norm() < 1e-9, "pose {k}");
        }
    }
}
