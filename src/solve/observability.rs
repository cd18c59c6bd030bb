//! Directions the measurements leave free. For each free variable `v`, its diagonal block of
//! the information matrix `H_vv = Σ_f J_{f,v}ᵀ Ω_f J_{f,v}` (over the factors on `v`) is tested
//! for rank: a null vector `u` of `H_vv` makes `H` singular (`[u; 0]ᵀ H [u; 0] = uᵀ H_vv u = 0`),
//! so the estimate can move along `u` without changing the cost — a landmark seen once by
//! bearing alone (free along the ray), a point seen from one pose by a relative position with
//! a singular information, a variable with no factor at all. The solver's damping would hide
//! such a direction and return an arbitrary value along it. (Rank losses that involve several
//! variables together, such as a whole component without an anchor, are the gauge's job.)

use nalgebra::{DMatrix, SymmetricEigen};
use serde::Serialize;

use crate::graph::{FactorError, FactorGraph, Key, Values};

/// A direction of one variable that no factor constrains.
#[derive(Clone, Debug, Serialize)]
pub struct FreeDirection {
    /// The variable.
    pub key: Key,
    /// A unit null vector of `H_vv`, in the variable's tangent coordinates.
    pub direction: Vec<f64>,
    /// How many directions of the variable are free.
    pub free: usize,
    /// The factors on the variable, by type name and count.
    pub factors: Vec<(&'static str, usize)>,
}

impl FreeDirection {
    /// One sentence naming the variable, the direction and the factors it has.
    pub fn describe(&self) -> String {
        let seen = if self.factors.is_empty() {
            "no factor".to_string()
        } else {
            self.factors
                .iter()
                .map(|(kind, n)| format!("{n} {kind}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let direction: Vec<String> = self.direction.iter().map(|x| format!("{x:.3}")).collect();
        format!(
            "variable {} has {} free direction(s) (e.g. [{}] in its tangent coordinates): its only factors are {seen}",
            self.key.0,
            self.free,
            direction.join(", ")
        )
    }
}

/// Relative to the largest eigenvalue of `H_vv`, an eigenvalue below this is zero.
const RANK_TOLERANCE: f64 = 1e-10;

/// The variables (not in `fixed`) whose own information block is rank deficient at `values`.
pub fn free_directions(
    graph: &FactorGraph,
    values: &Values,
    fixed: &[Key],
) -> Result<Vec<FreeDirection>, FactorError> {
    let n = values.len();
    let mut blocks: Vec<DMatrix<f64>> = values
        .variables()
        .iter()
        .map(|v| DMatrix::zeros(v.dim(), v.dim()))
        .collect();
    let mut kinds: Vec<Vec<(&'static str, usize)>> = vec![Vec::new(); n];
    let (mut vars, mut r, mut jac) = (Vec::new(), Vec::new(), Vec::new());
    for f in graph.factors() {
        vars.clear();
        let mut slots = Vec::with_capacity(f.keys().len());
        for k in f.keys() {
            let slot = values
                .index_of(*k)
                .ok_or(FactorError::MissingVariable { key: *k })?;
            slots.push(slot);
            vars.push(values.variables()[slot]);
        }
        let d = f.residual_dim();
        let cols: usize = vars.iter().map(|v| v.dim()).sum();
        r.resize(d, 0.0);
        jac.resize(d * cols, 0.0);
        f.linearize(&vars, &mut r, &mut jac)?;
        let j = DMatrix::from_column_slice(d, cols, &jac);
        let omega = DMatrix::from_column_slice(d, d, f.information());
        let mut col = 0;
        for (&slot, v) in slots.iter().zip(&vars) {
            let jv = j.columns(col, v.dim());
            blocks[slot] += jv.transpose() * &omega * jv;
            col += v.dim();
            match kinds[slot].iter_mut().find(|(k, _)| *k == f.type_name()) {
                Some((_, count)) => *count += 1,
                None => kinds[slot].push((f.type_name(), 1)),
            }
        }
    }
    let mut out = Vec::new();
    for (slot, (block, kinds)) in blocks.into_iter().zip(kinds).enumerate() {
        let key = values.keys()[slot];
        if fixed.contains(&key) {
            continue;
        }
        let eig = SymmetricEigen::new(block);
        let largest = eig.eigenvalues.iter().copied().fold(0.0, f64::max);
        let zero: Vec<usize> = (0..eig.eigenvalues.len())
            .filter(|&i| eig.eigenvalues[i] <= RANK_TOLERANCE * largest.max(f64::MIN_POSITIVE))
            .collect();
        if let Some(&first) = zero.first() {
            out.push(FreeDirection {
                key,
                direction: eig.eigenvectors.column(first).iter().copied().collect(),
                free: zero.len(),
                factors: kinds,
            });
        }
    }
    Ok(out)
}
