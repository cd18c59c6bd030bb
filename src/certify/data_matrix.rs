//! SE-Sync's data matrix in the homogeneous layout: with every pose as `Tᵢ = [Rᵢ tᵢ]`
//! (d × (d+1)) and `X = [T₁ … Tₙ]`, the chordal objective is the quadratic form
//! `F(X) = tr(X M Xᵀ)`, `M = Σ κ A Aᵀ + τ b bᵀ` over the edges `i → j`, where
//! `A = Eⱼ − Eᵢ R̃` picks `Rⱼ − Rᵢ R̃` and `b = eⱼ − eᵢ − Eᵢ t̃` picks `tⱼ − tᵢ − Rᵢ t̃`
//! (`Eₖ` the rotation columns of pose k, `eₖ` its translation column).
//!
//! Landmarks seen as relative positions (`EDGE_SE2_XY`, `EDGE_SE3_TRACKXYZ`, iSAM's
//! `LANDMARK` and `POINT3`) are columns of
//! their own after the poses', like translations: a sighting `p̃` of landmark ℓ from pose i
//! adds `τ b bᵀ` with `b = e_ℓ − eᵢ − Eᵢ p̃`, the term `τ ‖ℓ − tᵢ − Rᵢ p̃‖²`. F stays a
//! quadratic form with the same constraints (only rotations are constrained), so the
//! certificate and the staircase apply unchanged.

use nalgebra::DMatrix;

/// A symmetric sparse matrix with both triangles stored, column by column.
#[derive(Clone, Debug)]
pub struct SymmetricSparse {
    n: usize,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    val: Vec<f64>,
}

impl SymmetricSparse {
    /// From `(row, col, value)` entries of *both* triangles; duplicates are summed.
    pub fn from_triplets(n: usize, mut entries: Vec<(usize, usize, f64)>) -> Self {
        entries.sort_unstable_by_key(|&(r, c, _)| (c, r));
        let mut col_ptr = vec![0usize; n + 1];
        let (mut row_idx, mut val): (Vec<usize>, Vec<f64>) = (Vec::new(), Vec::new());
        let mut last: Option<(usize, usize)> = None;
        for (r, c, v) in entries {
            if last == Some((r, c)) {
                *val.last_mut().expect("a previous entry") += v;
                continue;
            }
            last = Some((r, c));
            row_idx.push(r);
            val.push(v);
            col_ptr[c + 1] = row_idx.len();
        }
        for c in 0..n {
            col_ptr[c + 1] = col_ptr[c + 1].max(col_ptr[c]);
        }
        Self {
            n,
            col_ptr,
            row_idx,
            val,
        }
    }

    /// The dimension.
    pub fn dim(&self) -> usize {
        self.n
    }

    /// `(row, col, value)` of every stored entry.
    pub fn entries(&self) -> impl Iterator<Item = (usize, usize, f64)> + '_ {
        (0..self.n).flat_map(move |c| {
            (self.col_ptr[c]..self.col_ptr[c + 1]).map(move |k| (self.row_idx[k], c, self.val[k]))
        })
    }

    /// `y = A x`.
    pub fn mul_vec(&self, x: &[f64], y: &mut [f64]) {
        y.iter_mut().for_each(|v| *v = 0.0);
        for (c, &xc) in x.iter().enumerate() {
            if xc == 0.0 {
                continue;
            }
            for k in self.col_ptr[c]..self.col_ptr[c + 1] {
                y[self.row_idx[k]] += self.val[k] * xc;
            }
        }
    }

    /// `Y = X A` for a dense `X` with `n` columns (A is symmetric: `(A Xᵀ)ᵀ`).
    pub fn left_mul(&self, x: &DMatrix<f64>) -> DMatrix<f64> {
        let mut y = DMatrix::zeros(x.nrows(), self.n);
        let (xs, ys) = (x.as_slice(), y.as_mut_slice());
        // The staircase's ranks, with the row count known so that each column of Y is
        // accumulated in registers.
        match x.nrows() {
            1 => self.left_mul_rows::<1>(xs, ys),
            2 => self.left_mul_rows::<2>(xs, ys),
            3 => self.left_mul_rows::<3>(xs, ys),
            4 => self.left_mul_rows::<4>(xs, ys),
            5 => self.left_mul_rows::<5>(xs, ys),
            6 => self.left_mul_rows::<6>(xs, ys),
            rows => {
                for (c, yc) in ys.chunks_exact_mut(rows.max(1)).enumerate() {
                    for k in self.col_ptr[c]..self.col_ptr[c + 1] {
                        let (r, v) = (self.row_idx[k], self.val[k]);
                        for (o, xi) in yc.iter_mut().zip(&xs[r * rows..(r + 1) * rows]) {
                            *o += xi * v;
                        }
                    }
                }
            }
        }
        y
    }

    /// [`SymmetricSparse::left_mul`] for `R`-row column-major `xs` into `ys`.
    fn left_mul_rows<const R: usize>(&self, xs: &[f64], ys: &mut [f64]) {
        let (columns, _) = xs.as_chunks::<R>();
        let (out, _) = ys.as_chunks_mut::<R>();
        for (c, yc) in out.iter_mut().enumerate() {
            let mut acc = [0.0; R];
            for k in self.col_ptr[c]..self.col_ptr[c + 1] {
                let (xr, v) = (&columns[self.row_idx[k]], self.val[k]);
                for i in 0..R {
                    acc[i] += xr[i] * v;
                }
            }
            *yc = acc;
        }
    }

    /// The largest absolute row sum, an upper bound on the spectral radius (Gershgorin).
    pub fn gershgorin_bound(&self) -> f64 {
        let mut sums = vec![0.0; self.n];
        for (r, _, v) in self.entries() {
            sums[r] += v.abs();
        }
        sums.into_iter().fold(0.0, f64::max)
    }
}

/// One relative-pose measurement in the certificate's terms: poses `i → j` by index,
/// `R̃` (d × d, column-major), `t̃`, and SE-Sync's weights.
#[derive(Clone, Debug)]
pub struct Measurement {
    /// The index of the first pose.
    pub i: usize,
    /// The index of the second pose.
    pub j: usize,
    /// `R̃`, d × d.
    pub rotation: DMatrix<f64>,
    /// `t̃`, in pose i's frame.
    pub translation: Vec<f64>,
    /// The rotation weight κ.
    pub kappa: f64,
    /// The translation weight τ.
    pub tau: f64,
}

/// A landmark sighting in the certificate's terms: landmark `point` (by index) seen from pose
/// `pose` at `position` in the pose's frame, with isotropic weight τ.
#[derive(Clone, Debug)]
pub struct PointMeasurement {
    /// The observing pose's index.
    pub pose: usize,
    /// The landmark's index.
    pub point: usize,
    /// The landmark in the pose's frame.
    pub position: Vec<f64>,
    /// The weight τ.
    pub tau: f64,
}

/// `M` for `n` poses in dimension `d` and `points` landmarks (pose `k` owns columns
/// `k(d+1) .. k(d+1)+d` for `Rₖ` and `k(d+1)+d` for `tₖ`; landmark `j` owns column
/// `n(d+1) + j`).
pub fn data_matrix(
    n: usize,
    d: usize,
    measurements: &[Measurement],
    points: usize,
    sightings: &[PointMeasurement],
) -> SymmetricSparse {
    let w = d + 1;
    let mut entries = Vec::with_capacity(
        measurements.len() * (4 * d + (d + 2) * (d + 2)) + sightings.len() * (d + 2) * (d + 2),
    );
    for m in measurements {
        let (ri, rj) = (m.i * w, m.j * w);
        // κ A Aᵀ: κ I on both rotation blocks, −κ R̃ at (i, j) and −κ R̃ᵀ at (j, i).
        for a in 0..d {
            entries.push((ri + a, ri + a, m.kappa));
            entries.push((rj + a, rj + a, m.kappa));
            for b in 0..d {
                let v = -m.kappa * m.rotation[(a, b)];
                entries.push((ri + a, rj + b, v));
                entries.push((rj + b, ri + a, v));
            }
        }
        // τ b bᵀ with b = eⱼ − eᵢ − Eᵢ t̃.
        let mut b: Vec<(usize, f64)> = vec![(rj + d, 1.0), (ri + d, -1.0)];
        b.extend((0..d).map(|a| (ri + a, -m.translation[a])));
        push_outer(&mut entries, &b, m.tau);
    }
    for s in sightings {
        // τ b bᵀ with b = e_ℓ − eᵢ − Eᵢ p̃.
        let mut b: Vec<(usize, f64)> = vec![(n * w + s.point, 1.0), (s.pose * w + d, -1.0)];
        b.extend((0..d).map(|a| (s.pose * w + a, -s.position[a])));
        push_outer(&mut entries, &b, s.tau);
    }
    SymmetricSparse::from_triplets(n * w + points, entries)
}

/// The entries of `τ b bᵀ` for a sparse `b`.
fn push_outer(entries: &mut Vec<(usize, usize, f64)>, b: &[(usize, f64)], tau: f64) {
    for &(p, u) in b {
        for &(q, v) in b {
            entries.push((p, q, tau * u * v));
        }
    }
}
