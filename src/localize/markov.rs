//! Histogram ("Markov") localisation on an `(x, y, θ)` grid (Probabilistic Robotics Table 8.1,
//! §8.2): the belief is a probability per cell over the map's box and all headings.
//!
//! - **Motion**, `b̄(x′) = Σₓ p(x′ | u, x) b(x)`: the motion since the last shift is composed
//!   in the robot frame, `Δ = g(u, Δ)` with its covariance; once it reaches a cell (or a
//!   heading bin), every cell's mass moves by `Δ` rotated to the cell's heading and is split
//!   trilinearly between the cells around its target, then the grid is blurred by a
//!   separable Gaussian of the accumulated motion noise. Between shifts cells are scored at
//!   `cell ⊕ Δ`, so that slow motion does not diffuse the belief by rounding.
//! - **Sensor**, `b(x) = η p(z | x, m) b̄(x)`: every cell with mass is multiplied by the scan's
//!   likelihood at its centre ([`SensorModel`]: landmark sightings or a laser's likelihood
//!   field), with the sensor noise widened to cover a cell (a cell stands for every pose in
//!   it).
//! - Cells below `1e-100` of the largest are set to zero, which makes an update cost the
//!   cells where the robot may be, not the whole grid. (A laser's 72 beams make likelihood
//!   ratios of `e⁻³⁰` between neighbouring cells: a `1e-12` floor pruned the true pose's cells
//!   in a floor of rooms.) (So a grid that has lost the robot
//!   does not find it again; Monte Carlo localisation with injection does.) A belief with no
//!   mass left at all starts over from uniform, and [`GridLocalizer::resets`] counts it.
//! - **Map-consistent motion** (Table 5.5), `p(x′ | u, x, m) ∝ p(x′ | u, x) p(x′ | m)`: after
//!   a shift, cells in occupied space lose their mass.

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

use super::mcl::{LandmarkSensor, SensorModel};
use super::{LandmarkMap, LocalizeError, Localizer, SightingModel};
use crate::filter::Motion;
use crate::geometry::{SE2, wrap_angle};

/// The grid's resolution and extent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridOptions {
    /// Cell side (m).
    pub resolution: f64,
    /// Heading bins over (−π, π].
    pub heading_bins: usize,
    /// Margin (m) around the landmarks' bounding box.
    pub margin: f64,
    /// The map-consistent motion model (Table 5.5): after each motion update, every cell is
    /// multiplied by the sensor's [`SensorModel::map_prior`] (0 in occupied space).
    pub map_consistent_motion: bool,
}

impl Default for GridOptions {
    /// 0.5 m cells, 10° bins, 2 m margin, the map-consistent motion model.
    fn default() -> Self {
        Self {
            resolution: 0.5,
            heading_bins: 36,
            margin: 2.0,
            map_consistent_motion: true,
        }
    }
}

/// The grid localiser over sensor `S`.
#[derive(Clone, Debug)]
pub struct GridLocalizer<S: SensorModel = LandmarkSensor> {
    lo: Vector2<f64>,
    nx: usize,
    ny: usize,
    options: GridOptions,
    belief: Vec<f64>,
    sensor: S,
    /// The motion since the last shift, in the robot frame, and its covariance.
    pending: Vector3<f64>,
    pending_covariance: Matrix3<f64>,
    /// Updates after which no cell had mass left, and the belief was reset to uniform.
    resets: usize,
}

/// Mass below this fraction of the largest cell is dropped.
const NEGLIGIBLE: f64 = 1e-100;

impl GridLocalizer<LandmarkSensor> {
    /// A uniform belief over the landmark map's box (global localisation), the sensor's noise
    /// widened by the cell size (a cell stands for poses spread uniformly over it: variance
    /// side²/12 per axis). Fails on a resolution or bin count that cannot make a grid.
    pub fn global(
        map: LandmarkMap,
        model: SightingModel,
        options: GridOptions,
    ) -> Result<Self, LocalizeError> {
        check(&options)?;
        let bin = std::f64::consts::TAU / options.heading_bins as f64;
        let r = options.resolution;
        let sensor = LandmarkSensor::new(map, model, 1.0, options.margin)?;
        let extra = Matrix2::new(
            r * r / 6.0,
            0.0,
            0.0,
            bin * bin / 12.0 + r * r / 6.0 / (sensor.max_range() / 2.0).powi(2),
        );
        Self::global_with(sensor.widened(extra), options)
    }
}

/// The grid's settings checked.
fn check(options: &GridOptions) -> Result<(), LocalizeError> {
    if !(options.resolution > 0.0 && options.resolution.is_finite()) {
        return Err(LocalizeError::Resolution(options.resolution));
    }
    if options.heading_bins == 0 {
        return Err(LocalizeError::HeadingBins);
    }
    Ok(())
}

impl<S: SensorModel> GridLocalizer<S> {
    /// A uniform belief over the sensor's extent (global localisation). The sensor's noise
    /// should cover a cell (the landmark constructor widens it).
    pub fn global_with(sensor: S, options: GridOptions) -> Result<Self, LocalizeError> {
        check(&options)?;
        let (lo, hi) = sensor.extent();
        let nx = (((hi.x - lo.x) / options.resolution).ceil() as usize).max(1);
        let ny = (((hi.y - lo.y) / options.resolution).ceil() as usize).max(1);
        let cells = nx * ny * options.heading_bins;
        Ok(Self {
            lo,
            nx,
            ny,
            options,
            belief: vec![1.0 / cells as f64; cells],
            sensor,
            pending: Vector3::zeros(),
            pending_covariance: Matrix3::zeros(),
            resets: 0,
        })
    }

    fn bin(&self) -> f64 {
        std::f64::consts::TAU / self.options.heading_bins as f64
    }

    fn index(&self, i: usize, j: usize, k: usize) -> usize {
        (k * self.ny + j) * self.nx + i
    }

    /// The centre of cell `(i, j, k)`.
    fn centre(&self, i: usize, j: usize, k: usize) -> Vector3<f64> {
        let r = self.options.resolution;
        Vector3::new(
            self.lo.x + (i as f64 + 0.5) * r,
            self.lo.y + (j as f64 + 0.5) * r,
            -std::f64::consts::PI + (k as f64 + 0.5) * self.bin(),
        )
    }

    /// `x ⊕ Δ` for the pending motion.
    fn moved(&self, x: &Vector3<f64>) -> Vector3<f64> {
        let (s, c) = x.z.sin_cos();
        let d = self.pending;
        Vector3::new(
            x.x + c * d.x - s * d.y,
            x.y + s * d.x + c * d.y,
            wrap_angle(x.z + d.z),
        )
    }

    /// Moves every cell's mass by the pending motion and blurs by its noise (module docs).
    fn shift(&mut self) {
        let (nx, ny, nt) = (self.nx, self.ny, self.options.heading_bins);
        let r = self.options.resolution;
        let bin = self.bin();
        let mut next = vec![0.0; self.belief.len()];
        for k in 0..nt {
            for j in 0..ny {
                for i in 0..nx {
                    let p = self.belief[self.index(i, j, k)];
                    if p == 0.0 {
                        continue;
                    }
                    let target = self.moved(&self.centre(i, j, k));
                    let fi = (target.x - self.lo.x) / r - 0.5;
                    let fj = (target.y - self.lo.y) / r - 0.5;
                    let fk = (target.z + std::f64::consts::PI) / bin - 0.5;
                    let (i0, j0, k0) = (fi.floor(), fj.floor(), fk.floor());
                    let (ti, tj, tk) = (fi - i0, fj - j0, fk - k0);
                    for (di, wi) in [(0, 1.0 - ti), (1, ti)] {
                        for (dj, wj) in [(0, 1.0 - tj), (1, tj)] {
                            let (ii, jj) = (i0 as i64 + di, j0 as i64 + dj);
                            if ii < 0 || jj < 0 || ii >= nx as i64 || jj >= ny as i64 {
                                continue; // mass leaving the grid
                            }
                            for (dk, wk) in [(0, 1.0 - tk), (1, tk)] {
                                let kk = (k0 as i64 + dk).rem_euclid(nt as i64) as usize;
                                let idx = self.index(ii as usize, jj as usize, kk);
                                next[idx] += p * wi * wj * wk;
                            }
                        }
                    }
                }
            }
        }
        let c = self.pending_covariance;
        let sigma_xy = c[(0, 0)].max(c[(1, 1)]).max(0.0).sqrt() / r;
        let sigma_theta = c[(2, 2)].max(0.0).sqrt() / bin;
        blur(&mut next, [nx, ny, nt], 0, sigma_xy, false);
        blur(&mut next, [nx, ny, nt], 1, sigma_xy, false);
        blur(&mut next, [nx, ny, nt], 2, sigma_theta, true);
        if self.options.map_consistent_motion {
            for (idx, p) in next.iter_mut().enumerate() {
                if *p > 0.0 {
                    let (i, j, k) = (idx % nx, (idx / nx) % ny, idx / (nx * ny));
                    *p *= self.sensor.map_prior(&self.centre(i, j, k));
                }
            }
        }
        self.belief = next;
        self.normalise();
        self.pending = Vector3::zeros();
        self.pending_covariance = Matrix3::zeros();
    }

    fn normalise(&mut self) {
        let max = self.belief.iter().copied().fold(0.0, f64::max);
        for p in &mut self.belief {
            if *p < NEGLIGIBLE * max {
                *p = 0.0;
            }
        }
        let sum: f64 = self.belief.iter().sum();
        if sum > 0.0 && sum.is_finite() {
            self.belief.iter_mut().for_each(|p| *p /= sum);
        } else {
            // Every cell lost its mass: start over from a uniform belief.
            self.resets += 1;
            let n = self.belief.len() as f64;
            self.belief.iter_mut().for_each(|p| *p = 1.0 / n);
        }
    }

    /// Every cell with mass: (pose it stands for now, probability).
    fn cells(&self) -> impl Iterator<Item = (Vector3<f64>, f64)> + '_ {
        let (nx, ny) = (self.nx, self.ny);
        self.belief
            .iter()
            .enumerate()
            .filter(|(_, p)| **p > 0.0)
            .map(move |(idx, p)| {
                let (i, j, k) = (idx % nx, (idx / nx) % ny, idx / (nx * ny));
                (self.moved(&self.centre(i, j, k)), *p)
            })
    }
}

/// A separable Gaussian blur of `grid` along `axis` with standard deviation `sigma` cells
/// (nothing below 0.1 cell); `wrap` for the circular heading axis.
fn blur(grid: &mut [f64], dims: [usize; 3], axis: usize, sigma: f64, wrap: bool) {
    if sigma < 0.1 {
        return;
    }
    let radius = (3.0 * sigma).ceil() as i64;
    let kernel: Vec<f64> = (-radius..=radius)
        .map(|d| (-0.5 * (d as f64 / sigma).powi(2)).exp())
        .collect();
    let total: f64 = kernel.iter().sum();
    let stride = [1, dims[0], dims[0] * dims[1]][axis];
    let n = dims[axis] as i64;
    let source = grid.to_vec();
    for (idx, out) in grid.iter_mut().enumerate() {
        let pos = ((idx / stride) % dims[axis]) as i64;
        let base = idx - pos as usize * stride;
        let mut acc = 0.0;
        for (t, w) in kernel.iter().enumerate() {
            let mut q = pos + t as i64 - radius;
            if wrap {
                q = q.rem_euclid(n);
            } else if q < 0 || q >= n {
                continue;
            }
            acc += w * source[base + q as usize * stride];
        }
        *out = acc / total;
    }
}

impl<S: SensorModel> GridLocalizer<S> {
    /// The motion update (module docs).
    pub fn predict_motion(&mut self, motion: &Motion) {
        let (next, g, r) = motion.apply(&self.pending);
        self.pending = next;
        self.pending_covariance = g * self.pending_covariance * g.transpose() + r;
        if self.pending.xy().norm() >= self.options.resolution || self.pending.z.abs() >= self.bin()
        {
            self.shift();
        }
    }

    /// The sensor update with one scan (module docs).
    pub fn correct_scan(&mut self, scan: &S::Scan) {
        if self.sensor.readings(scan) == 0 {
            return;
        }
        let (nx, ny) = (self.nx, self.ny);
        let mut log_likelihood = vec![f64::NEG_INFINITY; self.belief.len()];
        for (idx, p) in self.belief.iter().enumerate() {
            if *p > 0.0 {
                let (i, j, k) = (idx % nx, (idx / nx) % ny, idx / (nx * ny));
                let x = self.moved(&self.centre(i, j, k));
                log_likelihood[idx] = self.sensor.log_likelihood(&x, scan);
            }
        }
        let max = log_likelihood
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        for (p, l) in self.belief.iter_mut().zip(&log_likelihood) {
            *p *= (l - max).exp();
        }
        self.normalise();
    }

    /// Updates after which every cell had lost its mass (a scan no cell explains, or motion
    /// into occupied space only) and the belief started over from uniform.
    pub fn resets(&self) -> usize {
        self.resets
    }

    /// The grid's mean (circular in θ) and covariance, each cell's own spread included.
    pub fn estimate_pose(&self) -> (SE2, Matrix3<f64>) {
        let (mut mean, mut s, mut c) = (Vector3::zeros(), 0.0, 0.0);
        for (x, p) in self.cells() {
            mean += x * p;
            s += p * x.z.sin();
            c += p * x.z.cos();
        }
        mean.z = s.atan2(c);
        // Each cell is a uniform spread of poses: side²/12 per axis around its centre.
        let (r, bin) = (self.options.resolution, self.bin());
        let mut cov = Matrix3::from_diagonal(&Vector3::new(r * r, r * r, bin * bin)) / 12.0;
        for (x, p) in self.cells() {
            let mut d = x - mean;
            d.z = wrap_angle(d.z);
            cov += d * d.transpose() * p;
        }
        (SE2::new(mean.x, mean.y, mean.z), cov)
    }

    /// Cells with mass.
    pub fn cells_with_mass(&self) -> usize {
        self.belief.iter().filter(|p| **p > 0.0).count()
    }

    /// The 500 most probable cells.
    pub fn most_probable_cells(&self) -> Vec<(SE2, f64)> {
        let mut cells: Vec<(Vector3<f64>, f64)> = self.cells().collect();
        cells.sort_by(|a, b| b.1.total_cmp(&a.1));
        cells.truncate(500);
        cells
            .into_iter()
            .map(|(x, p)| (SE2::new(x.x, x.y, x.z), p))
            .collect()
    }
}

impl<S: SensorModel> Localizer<S::Scan> for GridLocalizer<S> {
    fn predict(&mut self, motion: &Motion) {
        self.predict_motion(motion)
    }

    fn correct(&mut self, scan: &S::Scan) {
        self.correct_scan(scan)
    }

    fn estimate(&self) -> (SE2, Matrix3<f64>) {
        self.estimate_pose()
    }

    fn belief_size(&self) -> usize {
        self.cells_with_mass()
    }

    fn hypotheses(&self) -> Vec<(SE2, f64)> {
        self.most_probable_cells()
    }

    fn recoveries(&self) -> usize {
        self.resets()
    }
}
