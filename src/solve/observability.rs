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

/// The largest tangent dimension of a variable (a pose in 3D, a vector variable).
const MAX_DIM: usize = 6;

/// The free directions of a symmetric `n × n` block (`n ≤ MAX_DIM`): how many eigenvalues are
/// zero relative to the largest ([`RANK_TOLERANCE`]), and the eigenvector of the first one;
/// `None` at full rank. nalgebra's symmetric eigensolver runs on the stack for the usual
/// sizes, and nothing is allocated unless a direction is free.
fn null_directions(block: &[f64], n: usize) -> Option<(usize, Vec<f64>)> {
    if certainly_full_rank(block, n) {
        return None;
    }
    fn of(values: &[f64], vector: impl Fn(usize) -> Vec<f64>) -> Option<(usize, Vec<f64>)> {
        let largest = values.iter().copied().fold(0.0, f64::max);
        let is_zero = |v: &f64| *v <= RANK_TOLERANCE * largest.max(f64::MIN_POSITIVE);
        let first = values.iter().position(is_zero)?;
        Some((values.iter().filter(|v| is_zero(v)).count(), vector(first)))
    }
    macro_rules! fixed {
        ($m:ty) => {{
            let eig = <$m>::from_column_slice(block).symmetric_eigen();
            of(eig.eigenvalues.as_slice(), |k| {
                eig.eigenvectors.column(k).iter().copied().collect()
            })
        }};
    }
    match n {
        2 => fixed!(nalgebra::Matrix2<f64>),
        3 => fixed!(nalgebra::Matrix3<f64>),
        6 => fixed!(nalgebra::Matrix6<f64>),
        _ => {
            let eig = SymmetricEigen::new(DMatrix::from_column_slice(n, n, block));
            of(eig.eigenvalues.as_slice(), |k| {
                eig.eigenvectors.column(k).iter().copied().collect()
            })
        }
    }
}

/// Whether the symmetric `n × n` block `A` (`n ≤ MAX_DIM`, column-major) is of full rank
/// under [`RANK_TOLERANCE`], proven without its eigenvalues; `false` means not proven, and
/// the eigensolver decides. With `A = L Lᵀ`, `trace(A⁻¹) = ‖L⁻¹‖²_F ≥ 1/λ_min` and
/// `trace(A) ≥ λ_max`, so `1 / (trace(A⁻¹) trace(A)) ≤ λ_min/λ_max`: when it exceeds
/// `2 · RANK_TOLERANCE` (twice, for the bound's own rounding), no eigenvalue is zero relative
/// to the largest. Both traces are within a factor `n` of the eigenvalues they bound, so only
/// blocks with `λ_min/λ_max` below about `2 n² · RANK_TOLERANCE` go to the eigensolver; the
/// rest cost a Cholesky factorisation and its inverse (nalgebra's, on the stack for 2, 3 and 6).
fn certainly_full_rank(block: &[f64], n: usize) -> bool {
    let proven = |trace: f64, inverse_trace: f64| {
        let ratio_bound = 1.0 / (inverse_trace * trace);
        ratio_bound.is_finite() && ratio_bound > 2.0 * RANK_TOLERANCE
    };
    macro_rules! fixed {
        ($m:ty) => {{
            let a = <$m>::from_column_slice(block);
            let trace = a.trace();
            a.cholesky()
                .is_some_and(|c| proven(trace, c.inverse().trace()))
        }};
    }
    match n {
        2 => fixed!(nalgebra::Matrix2<f64>),
        3 => fixed!(nalgebra::Matrix3<f64>),
        6 => fixed!(nalgebra::Matrix6<f64>),
        _ => {
            let a = DMatrix::from_column_slice(n, n, block);
            let trace = a.trace();
            a.cholesky()
                .is_some_and(|c| proven(trace, c.inverse().trace()))
        }
    }
}

/// The variables (not in `fixed`) whose own information block is rank deficient at `values`.
pub fn free_directions(
    graph: &FactorGraph,
    values: &Values,
    fixed: &[Key],
) -> Result<Vec<FreeDirection>, FactorError> {
    let n = values.len();
    let dims: Vec<usize> = values.variables().iter().map(|v| v.dim()).collect();
    // H_vv of every variable, column-major in MAX_DIM² entries each.
    let mut blocks = vec![[0.0; MAX_DIM * MAX_DIM]; n];
    let (mut vars, mut slots, mut r, mut jac, mut weighted) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for f in graph.factors() {
        vars.clear();
        slots.clear();
        for k in f.keys() {
            let slot = values
                .index_of(*k)
                .ok_or(FactorError::MissingVariable { key: *k })?;
            slots.push(slot);
            vars.push(values.variables()[slot]);
        }
        let d = f.residual_dim();
        let cols: usize = slots.iter().map(|&s| dims[s]).sum();
        r.resize(d, 0.0);
        jac.resize(d * cols, 0.0);
        f.linearize(&vars, &mut r, &mut jac)?;
        // Ω J (d × cols), then H_vv += J_vᵀ (Ω J)_v for each variable's columns.
        let omega = f.information();
        weighted.resize(d * cols, 0.0);
        for c in 0..cols {
            for i in 0..d {
                weighted[i + d * c] = (0..d).map(|k| omega[i + d * k] * jac[k + d * c]).sum();
            }
        }
        let mut col = 0;
        for &slot in &slots {
            let dv = dims[slot];
            let block = &mut blocks[slot];
            for b in 0..dv {
                for a in 0..dv {
                    block[a + dv * b] += (0..d)
                        .map(|i| jac[i + d * (col + a)] * weighted[i + d * (col + b)])
                        .sum::<f64>();
                }
            }
            col += dv;
        }
    }
    let fixed: rustc_hash::FxHashSet<Key> = fixed.iter().copied().collect();
    let mut out: Vec<(usize, FreeDirection)> = Vec::new();
    for (slot, block) in blocks.iter().enumerate() {
        let key = values.keys()[slot];
        if fixed.contains(&key) {
            continue;
        }
        let dv = dims[slot];
        if let Some((free, direction)) = null_directions(&block[..dv * dv], dv) {
            let factors = Vec::new();
            out.push((
                slot,
                FreeDirection {
                    key,
                    direction,
                    free,
                    factors,
                },
            ));
        }
    }
    // The factors of the free variables, by type (rare: only then are the names looked up).
    if !out.is_empty() {
        let mut position = vec![usize::MAX; n];
        for (i, (slot, _)) in out.iter().enumerate() {
            position[*slot] = i;
        }
        for f in graph.factors() {
            for k in f.keys() {
                let Some(&i) = values
                    .index_of(*k)
                    .map(|slot| &position[slot])
                    .filter(|&&i| i != usize::MAX)
                else {
                    continue;
                };
                let free = &mut out[i].1;
                let name = f.type_name();
                match free.factors.iter_mut().find(|(kind, _)| *kind == name) {
                    Some((_, count)) => *count += 1,
                    None => free.factors.push((name, 1)),
                }
            }
        }
    }
    Ok(out.into_iter().map(|(_, free)| free).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    /// `Q diag(eigenvalues) Qᵀ` for a rotation `Q` from a fixed random matrix's QR.
    fn block_with(eigenvalues: &[f64], seed: u64) -> Vec<f64> {
        let n = eigenvalues.len();
        let mut x = seed;
        let random = DMatrix::from_fn(n, n, |_, _| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        });
        let q = random.qr().q();
        let m =
            &q * DMatrix::from_diagonal(&DVector::from_column_slice(eigenvalues)) * q.transpose();
        m.as_slice().to_vec()
    }

    #[test]
    fn the_full_rank_proof_never_contradicts_the_eigenvalues() {
        let spectra: [&[f64]; 8] = [
            &[1.0, 2.0, 3.0],
            &[1e4, 1e4, 1e-2],
            &[1.0, 1.0, 1e-9],
            &[1.0, 1.0, 1e-11],
            &[1.0, 1.0, 0.0],
            &[2.0, 5.0],
            &[1.0, 1e-10],
            &[1e6, 1e6, 1e6, 1.0, 1.0, 1e-3],
        ];
        let mut proven = 0;
        for (s, spectrum) in spectra.iter().enumerate() {
            for seed in 0..20 {
                let block = block_with(spectrum, seed * 31 + s as u64);
                let n = spectrum.len();
                let eig = SymmetricEigen::new(DMatrix::from_column_slice(n, n, &block));
                let largest = eig.eigenvalues.max();
                let deficient = eig
                    .eigenvalues
                    .iter()
                    .any(|&v| v <= RANK_TOLERANCE * largest);
                if certainly_full_rank(&block, n) {
                    proven += 1;
                    assert!(
                        !deficient,
                        "spectrum {spectrum:?}: proven full rank, but it is not"
                    );
                }
            }
        }
        // Every spectrum with λ_min/λ_max above 2 n² · RANK_TOLERANCE is proven: all but
        // [1, 1, 1e-11], [1, 1, 0] and [1, 1e-10].
        assert_eq!(proven, 5 * 20);
        // And the rank-deficient ones are left to the eigensolver, which finds them.
        let singular = block_with(&[1.0, 1.0, 0.0], 3);
        assert_eq!(null_directions(&singular, 3).map(|(free, _)| free), Some(1));
    }
}
