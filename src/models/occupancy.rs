//! An occupancy grid map and the range finder's expected range on it: `z*` of the beam model
//! is the distance along a ray from the sensor to the first occupied cell (ray casting), capped
//! at the sensor's range.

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
