//! An occupancy grid map and the range finder's models on it: the expected range `z*` of the
//! beam model, the distance along a ray from the sensor to the first occupied cell (ray
//! casting, capped at the sensor's range); and the likelihood field (Probabilistic Robotics
//! §6.4, Table 6.3), which scores a beam by the distance from its end point to the nearest
//! occupied cell, read from the grid's Euclidean distance transform.

use nalgebra::{Vector2, Vector3};
use thiserror::Error;

/// A grid that cannot be made.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum OccupancyGridError {
    /// The cell side must be a positive length.
    #[error("the grid resolution must be a positive length in metres, found {0}")]
    Resolution(f64),
    /// The grid must have cells.
    #[error("the grid must have at least one cell, found {0} × {1}")]
    Empty(usize, usize),
}

/// A binary occupancy grid: cell `(i, j)` covers `origin + [i, i + 1) × [j, j + 1)` cells of
/// side `resolution`; everything outside the grid counts as occupied (a ray stops at the edge).
#[derive(Clone, Debug, PartialEq)]
pub struct OccupancyGrid {
    resolution: f64,
    origin: Vector2<f64>,
    width: usize,
    height: usize,
    occupied: Vec<bool>,
}

impl OccupancyGrid {
    /// A free grid of `width × height` cells.
    pub fn new(
        width: usize,
        height: usize,
        resolution: f64,
        origin: Vector2<f64>,
    ) -> Result<Self, OccupancyGridError> {
        if !(resolution > 0.0 && resolution.is_finite()) {
            return Err(OccupancyGridError::Resolution(resolution));
        }
        if width == 0 || height == 0 {
            return Err(OccupancyGridError::Empty(width, height));
        }
        Ok(Self {
            resolution,
            origin,
            width,
            height,
            occupied: vec![false; width * height],
        })
    }

    /// The cell side (m).
    pub fn resolution(&self) -> f64 {
        self.resolution
    }

    /// Cells along x and y.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// The corner of cell `(0, 0)` (m).
    pub fn origin(&self) -> Vector2<f64> {
        self.origin
    }

    /// Whether cell `(i, j)` is occupied; cells outside the grid are.
    pub fn is_occupied_cell(&self, i: usize, j: usize) -> bool {
        i >= self.width || j >= self.height || self.occupied[j * self.width + i]
    }

    /// Marks cell `(i, j)` occupied (or free); cells outside the grid are ignored.
    pub fn set(&mut self, i: usize, j: usize, occupied: bool) {
        if i < self.width && j < self.height {
            self.occupied[j * self.width + i] = occupied;
        }
    }

    /// The cell holding point `p`, if inside the grid.
    pub fn cell(&self, p: &Vector2<f64>) -> Option<(usize, usize)> {
        let f = (p - self.origin) / self.resolution;
        (f.x >= 0.0 && f.y >= 0.0 && f.x < self.width as f64 && f.y < self.height as f64)
            .then(|| (f.x as usize, f.y as usize))
    }

    /// Whether `p` is in an occupied cell or outside the grid.
    pub fn is_occupied(&self, p: &Vector2<f64>) -> bool {
        self.cell(p)
            .is_none_or(|(i, j)| self.occupied[j * self.width + i])
    }

    /// The centres of the free cells.
    pub fn free_cells(&self) -> Vec<Vector2<f64>> {
        (0..self.height)
            .flat_map(|j| (0..self.width).map(move |i| (i, j)))
            .filter(|&(i, j)| !self.occupied[j * self.width + i])
            .map(|(i, j)| {
                self.origin + Vector2::new(i as f64 + 0.5, j as f64 + 0.5) * self.resolution
            })
            .collect()
    }

    /// The expected range `z*` from `pose` along `bearing` (robot frame): the distance to the
    /// first occupied cell, exact to the cell crossing (Amanatides–Woo traversal), or
    /// `max_range` if none is nearer.
    pub fn cast(&self, pose: &Vector3<f64>, bearing: f64, max_range: f64) -> f64 {
        let start = pose.xy();
        if self.is_occupied(&start) {
            return 0.0;
        }
        let angle = pose.z + bearing;
        let d = Vector2::new(angle.cos(), angle.sin());
        let f = (start - self.origin) / self.resolution;
        let (mut i, mut j) = (f.x.floor() as i64, f.y.floor() as i64);
        let step = |v: f64| if v > 0.0 { 1 } else { -1 };
        let (si, sj) = (step(d.x), step(d.y));
        // Distance (in cells) along the ray to the next vertical / horizontal cell boundary.
        let next = |pos: f64, cell: i64, dir: f64| -> f64 {
            if dir.abs() < 1e-300 {
                f64::INFINITY
            } else if dir > 0.0 {
                (cell as f64 + 1.0 - pos) / dir
            } else {
                (pos - cell as f64) / -dir
            }
        };
        let (mut tx, mut ty) = (next(f.x, i, d.x), next(f.y, j, d.y));
        let (dx, dy) = (1.0 / d.x.abs(), 1.0 / d.y.abs());
        let limit = max_range / self.resolution;
        loop {
            let t = if tx < ty {
                i += si;
                let t = tx;
                tx += dx;
                t
            } else {
                j += sj;
                let t = ty;
                ty += dy;
                t
            };
            if t >= limit {
                return max_range;
            }
            let outside = i < 0 || j < 0 || i >= self.width as i64 || j >= self.height as i64;
            if outside || self.occupied[j as usize * self.width + i as usize] {
                return t * self.resolution;
            }
        }
    }
}

impl OccupancyGrid {
    /// The distance (m) from every cell's centre to the nearest occupied cell's centre, exact
    /// (Felzenszwalb & Huttenlocher's squared-distance transform, rows then columns);
    /// infinite in a grid without an occupied cell.
    pub fn distance_field(&self) -> Vec<f64> {
        let (w, h) = (self.width, self.height);
        let big = ((w * w + h * h) as f64) * 4.0;
        let mut sq: Vec<f64> = self
            .occupied
            .iter()
            .map(|&o| if o { 0.0 } else { big })
            .collect();
        let mut column = vec![0.0; h];
        for i in 0..w {
            for j in 0..h {
                column[j] = sq[j * w + i];
            }
            let d = squared_distance_1d(&column);
            for j in 0..h {
                sq[j * w + i] = d[j];
            }
        }
        for j in 0..h {
            let d = squared_distance_1d(&sq[j * w..(j + 1) * w]);
            sq[j * w..(j + 1) * w].copy_from_slice(&d);
        }
        sq.into_iter()
            .map(|v| {
                if v >= big {
                    f64::INFINITY
                } else {
                    v.sqrt() * self.resolution
                }
            })
            .collect()
    }
}

/// The 1D squared distance transform `d(p) = min_q (p − q)² + f(q)` by the lower envelope of
/// parabolas (Felzenszwalb & Huttenlocher, 2012).
fn squared_distance_1d(f: &[f64]) -> Vec<f64> {
    let n = f.len();
    let mut d = vec![0.0; n];
    let mut v = vec![0usize; n];
    let mut z = vec![0.0; n + 1];
    let mut k = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    let intersection = |q: usize, p: usize| {
        ((f[q] + (q * q) as f64) - (f[p] + (p * p) as f64)) / (2.0 * (q - p) as f64)
    };
    for q in 1..n {
        // z[0] = −∞ stops the loop at k = 0.
        let mut s = intersection(q, v[k]);
        while s <= z[k] {
            k -= 1;
            s = intersection(q, v[k]);
        }
        k += 1;
        v[k] = q;
        z[k] = s;
        z[k + 1] = f64::INFINITY;
    }
    k = 0;
    for (q, out) in d.iter_mut().enumerate() {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        *out = (q as f64 - p as f64).powi(2) + f[p];
    }
    d
}

/// The likelihood-field model of a range finder (Table 6.3): a beam of range `z < z_max` from
/// `pose` ends at `e = t + z (cos(θ + φ), sin(θ + φ))`; with `d` the distance from `e` to the
/// nearest obstacle, `p(z) = z_hit N(d; 0, σ²_hit) + z_rand / z_max`. Beams at `z_max` carry
/// no information and are skipped; end points outside the map score `z_rand / z_max`.
#[derive(Clone, Debug)]
pub struct LikelihoodField {
    grid: OccupancyGrid,
    distances: Vec<f64>,
    /// The weight of the Gaussian around obstacles.
    pub z_hit: f64,
    /// The weight of random readings.
    pub z_rand: f64,
    /// The spread of a hit around the obstacle (m).
    pub sigma_hit: f64,
    /// The sensor's largest range (m).
    pub max_range: f64,
}

impl LikelihoodField {
    /// The field of `grid` (its distance transform computed once).
    pub fn new(
        grid: OccupancyGrid,
        z_hit: f64,
        z_rand: f64,
        sigma_hit: f64,
        max_range: f64,
    ) -> Self {
        let distances = grid.distance_field();
        Self {
            grid,
            distances,
            z_hit,
            z_rand,
            sigma_hit,
            max_range,
        }
    }

    /// The map the field was computed from.
    pub fn grid(&self) -> &OccupancyGrid {
        &self.grid
    }

    /// The corners of the map.
    pub fn extent(&self) -> (Vector2<f64>, Vector2<f64>) {
        let g = &self.grid;
        (
            g.origin,
            g.origin + Vector2::new(g.width as f64, g.height as f64) * g.resolution,
        )
    }

    /// The distance from `p` to the nearest obstacle, `None` outside the map.
    pub fn distance(&self, p: &Vector2<f64>) -> Option<f64> {
        self.grid
            .cell(p)
            .map(|(i, j)| self.distances[j * self.grid.width + i])
    }

    /// `ln p(scan | pose, m)`, the sum over beams `(bearing, range)` (type docs).
    pub fn scan_log_likelihood(&self, pose: &Vector3<f64>, beams: &[(f64, f64)]) -> f64 {
        let random = self.z_rand / self.max_range;
        let norm = 1.0 / (self.sigma_hit * std::f64::consts::TAU.sqrt());
        beams
            .iter()
            .filter(|(_, z)| z.is_finite() && *z < self.max_range)
            .map(|&(bearing, z)| {
                let a = pose.z + bearing;
                let end = pose.xy() + Vector2::new(a.cos(), a.sin()) * z;
                let hit = self.distance(&end).map_or(0.0, |d| {
                    self.z_hit * norm * (-0.5 * (d / self.sigma_hit).powi(2)).exp()
                });
                (hit + random).ln()
            })
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 10 m × 6 m room with walls one cell thick, 0.1 m cells, origin at (0, 0).
    fn room() -> OccupancyGrid {
        let mut g = OccupancyGrid::new(100, 60, 0.1, Vector2::zeros()).unwrap();
        for i in 0..100 {
            g.set(i, 0, true);
            g.set(i, 59, true);
        }
        for j in 0..60 {
            g.set(0, j, true);
            g.set(99, j, true);
        }
        g
    }

    #[test]
    fn rays_stop_at_the_first_wall_at_the_exact_crossing() {
        let g = room();
        let pose = Vector3::new(2.0, 3.0, 0.0);
        // The right wall's inner face is x = 9.9, the left's x = 0.1, the top's y = 5.9.
        assert!((g.cast(&pose, 0.0, 20.0) - 7.9).abs() < 1e-9);
        assert!((g.cast(&pose, std::f64::consts::PI, 20.0) - 1.9).abs() < 1e-9);
        assert!((g.cast(&pose, std::f64::consts::FRAC_PI_2, 20.0) - 2.9).abs() < 1e-9);
        let diagonal = g.cast(&pose, std::f64::consts::FRAC_PI_4, 20.0);
        assert!(
            (diagonal - 2.9 * std::f64::consts::SQRT_2).abs() < 1e-9,
            "{diagonal}"
        );
        assert_eq!(g.cast(&pose, 0.0, 5.0), 5.0, "capped at the sensor's range");
        assert_eq!(
            g.cast(&Vector3::new(0.05, 3.0, 0.0), 0.0, 5.0),
            0.0,
            "inside a wall"
        );
    }

    #[test]
    fn the_distance_field_is_the_brute_force_distance() {
        let mut g = OccupancyGrid::new(23, 17, 0.5, Vector2::zeros()).unwrap();
        for (i, j) in [(3, 4), (20, 1), (11, 16), (0, 0), (12, 8)] {
            g.set(i, j, true);
        }
        let field = g.distance_field();
        for j in 0..17 {
            for i in 0..23 {
                let brute = [(3, 4), (20, 1), (11, 16), (0, 0), (12, 8)]
                    .iter()
                    .map(|&(a, b): &(i64, i64)| {
                        (((i as i64 - a).pow(2) + (j as i64 - b).pow(2)) as f64).sqrt() * 0.5
                    })
                    .fold(f64::INFINITY, f64::min);
                assert!((field[j * 23 + i] - brute).abs() < 1e-12, "({i}, {j})");
            }
        }
    }

    #[test]
    fn the_likelihood_field_prefers_the_true_pose() {
        let g = room();
        let truth = Vector3::new(3.0, 2.0, 0.3);
        // A noiseless 90-beam scan by ray casting.
        let beams: Vec<(f64, f64)> = (0..90)
            .map(|k| {
                let b = -1.5 + 3.0 * k as f64 / 89.0;
                (b, g.cast(&truth, b, 8.0))
            })
            .collect();
        let field = LikelihoodField::new(g, 0.9, 0.1, 0.1, 8.0);
        let at_truth = field.scan_log_likelihood(&truth, &beams);
        for offset in [
            Vector3::new(0.3, 0.0, 0.0),
            Vector3::new(0.0, -0.3, 0.0),
            Vector3::new(0.0, 0.0, 0.1),
        ] {
            assert!(field.scan_log_likelihood(&(truth + offset), &beams) < at_truth - 5.0);
        }
    }

    #[test]
    fn grids_that_cannot_exist_are_refused() {
        assert_eq!(
            OccupancyGrid::new(10, 10, 0.0, Vector2::zeros()),
            Err(OccupancyGridError::Resolution(0.0))
        );
        assert_eq!(
            OccupancyGrid::new(0, 10, 0.1, Vector2::zeros()),
            Err(OccupancyGridError::Empty(0, 10))
        );
        assert_eq!(room().free_cells().len(), 98 * 58);
    }
}
