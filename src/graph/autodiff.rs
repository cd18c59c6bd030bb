//! Forward-mode automatic differentiation for user factors.
//!
//! Implement [`AutoDiffResidual`] — the residual written once, generic over a [`Real`] scalar —
//! and add `Measured::new(residual, keys, information)` to the graph: its Jacobians come from
//! [`Dual`] numbers, exact to round-off, for every variable kind.

use std::ops::{Add, Div, Mul, Neg, Sub};

use super::factor::{Factor, FactorError};
use super::robust::RobustKernel;
use super::values::{Key, Variable};

/// Partial derivatives a [`Dual`] carries. A factor whose variables have more tangent
/// coordinates in total is evaluated once per block of this many (Ceres' stride): an inertial
/// factor over two `Pose3`, two velocities and two biases (30) takes two evaluations.
pub const MAX_DERIVATIVES: usize = 16;

/// A dual number `a + Σ bₖ εₖ` with `εₖ εⱼ = 0`: arithmetic on it carries exact first derivatives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dual {
    /// The value `a`.
    pub value: f64,
    /// The partial derivatives `bₖ`.
    pub derivatives: [f64; MAX_DERIVATIVES],
}

impl Dual {
    /// A constant: value `value`, no derivatives.
    pub fn constant(value: f64) -> Self {
        Self {
            value,
            derivatives: [0.0; MAX_DERIVATIVES],
        }
    }

    /// The `k`-th independent variable, with value `value`.
    pub fn variable(value: f64, k: usize) -> Self {
        let mut d = Self::constant(value);
        d.derivatives[k] = 1.0;
        d
    }

    /// `f(self)` given `f(a)` and `f′(a)`.
    fn chain(self, value: f64, slope: f64) -> Self {
        let mut derivatives = self.derivatives;
        derivatives.iter_mut().for_each(|d| *d *= slope);
        Self { value, derivatives }
    }
}

/// The scalar operations a residual may use; implemented by `f64` and [`Dual`].
pub trait Real:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Add<f64, Output = Self>
    + Sub<f64, Output = Self>
    + Mul<f64, Output = Self>
    + Div<f64, Output = Self>
    + Send
    + Sync
    + 'static
{
    /// A constant of this scalar type.
    fn constant(value: f64) -> Self;
    /// The value (without derivatives).
    fn value(self) -> f64;
    /// `sin`.
    fn sin(self) -> Self;
    /// `cos`.
    fn cos(self) -> Self;
    /// `√`.
    fn sqrt(self) -> Self;
    /// `atan2(self, x)`, the angle of `(x, self)`.
    fn atan2(self, x: Self) -> Self;
}

impl Real for f64 {
    fn constant(value: f64) -> Self {
        value
    }
    fn value(self) -> f64 {
        self
    }
    fn sin(self) -> Self {
        f64::sin(self)
    }
    fn cos(self) -> Self {
        f64::cos(self)
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    fn atan2(self, x: Self) -> Self {
        f64::atan2(self, x)
    }
}

impl Add for Dual {
    type Output = Dual;
    fn add(mut self, o: Dual) -> Dual {
        self.value += o.value;
        self.derivatives
            .iter_mut()
            .zip(o.derivatives)
            .for_each(|(a, b)| *a += b);
        self
    }
}

impl Sub for Dual {
    type Output = Dual;
    fn sub(mut self, o: Dual) -> Dual {
        self.value -= o.value;
        self.derivatives
            .iter_mut()
            .zip(o.derivatives)
            .for_each(|(a, b)| *a -= b);
        self
    }
}

impl Mul for Dual {
    type Output = Dual;
    fn mul(self, o: Dual) -> Dual {
        let mut derivatives = [0.0; MAX_DERIVATIVES];
        for (d, (a, b)) in derivatives
            .iter_mut()
            .zip(self.derivatives.iter().zip(o.derivatives))
        {
            *d = a * o.value + self.value * b;
        }
        Dual {
            value: self.value * o.value,
            derivatives,
        }
    }
}

impl Div for Dual {
    type Output = Dual;
    fn div(self, o: Dual) -> Dual {
        let inv = 1.0 / o.value;
        let mut derivatives = [0.0; MAX_DERIVATIVES];
        for (d, (a, b)) in derivatives
            .iter_mut()
            .zip(self.derivatives.iter().zip(o.derivatives))
        {
            *d = (a - self.value * inv * b) * inv;
        }
        Dual {
            value: self.value * inv,
            derivatives,
        }
    }
}

// `Dual ∘ f64`: the constant has no derivatives, so a sum moves only the value and a product
// or quotient scales the derivatives too.
impl Add<f64> for Dual {
    type Output = Dual;
    fn add(mut self, o: f64) -> Dual {
        self.value += o;
        self
    }
}

impl Sub<f64> for Dual {
    type Output = Dual;
    fn sub(mut self, o: f64) -> Dual {
        self.value -= o;
        self
    }
}

impl Mul<f64> for Dual {
    type Output = Dual;
    fn mul(self, o: f64) -> Dual {
        self.chain(self.value * o, o)
    }
}

impl Div<f64> for Dual {
    type Output = Dual;
    fn div(self, o: f64) -> Dual {
        self.chain(self.value / o, 1.0 / o)
    }
}

impl Neg for Dual {
    type Output = Dual;
    fn neg(self) -> Dual {
        self.chain(-self.value, -1.0)
    }
}

impl Real for Dual {
    fn constant(value: f64) -> Self {
        Dual::constant(value)
    }
    fn value(self) -> f64 {
        self.value
    }
    fn sin(self) -> Self {
        self.chain(self.value.sin(), self.value.cos())
    }
    fn cos(self) -> Self {
        self.chain(self.value.cos(), -self.value.sin())
    }
    fn sqrt(self) -> Self {
        let s = self.value.sqrt();
        self.chain(s, 0.5 / s)
    }
    /// `∂ atan2(y, x) = (x ∂y − y ∂x) / (x² + y²)`.
    fn atan2(self, x: Self) -> Self {
        let q = x.value * x.value + self.value * self.value;
        let mut derivatives = [0.0; MAX_DERIVATIVES];
        for (d, (dy, dx)) in derivatives
            .iter_mut()
            .zip(self.derivatives.iter().zip(x.derivatives))
        {
            *d = (x.value * dy - self.value * dx) / q;
        }
        Dual {
            value: self.value.atan2(x.value),
            derivatives,
        }
    }
}

/// A residual written once over a generic [`Real`] scalar; [`Measured`] adds the noise model
/// (keys, information, kernel) and differentiates it exactly.
///
/// The residual sees each variable through its coordinates: a `Pose2` as `[x, y, θ]`, a
/// `Pose3` as `[x, y, z, qx, qy, qz, qw]` (not normalised inside a derivative: use
/// [`rotate`] or divide by the norm), points as their coordinates. Derivatives are taken with
/// respect to the right perturbation `x ⊞ δ` directly: the coordinates handed over are those of
/// `x ⊞ δ` to first order, with `δ` the dual parts.
///
/// A GPS-like position prior on a `Pose2` or a `Pose3` (their first 2 or 3 coordinates),
/// in nine lines:
///
/// ```
/// use tether::graph::{AutoDiffResidual, Real};
///
/// struct Gps<const N: usize>([f64; N]);
/// impl<const N: usize> AutoDiffResidual for Gps<N> {
///     const DIM: usize = N;
///     fn evaluate<T: Real>(&self, x: &[&[T]], r: &mut [T]) {
///         for k in 0..N {
///             r[k] = x[0][k] - self.0[k];
///         }
///     }
/// }
/// # use nalgebra::{Matrix2, Matrix3, Vector6};
/// # use tether::geometry::{SE2, SE3};
/// # use tether::graph::{FactorGraph, Key, Measured, RobustKernel, Variable, check_jacobians};
/// let on_pose2 = Measured::new(Gps([1.0, 2.0]), [Key(3)], Matrix2::identity().as_slice());
/// let on_pose3 = Measured::new(Gps([1.0, 2.0, 3.0]), [Key(7)], Matrix3::identity().as_slice())
///     .with_kernel(RobustKernel::Huber(1.0));
/// let pose3 = SE3::exp(&Vector6::new(0.5, 1.5, 2.0, 0.3, -0.2, 0.9));
/// assert!(check_jacobians(&on_pose3, &[Variable::Pose3(pose3)]).unwrap().passes(1e-8));
/// assert!(check_jacobians(&on_pose2, &[Variable::Pose2(SE2::new(0.5, 1.0, 2.0))]).unwrap().passes(1e-8));
/// let mut graph = FactorGraph::new();
/// let id = graph.add(on_pose3).unwrap();
/// assert_eq!(graph.robust_kernel_of(id), Ok(Some(RobustKernel::Huber(1.0))));
/// ```
pub trait AutoDiffResidual: Send + Sync + 'static {
    /// Number of residual rows.
    const DIM: usize;
    /// `r` from the variables' coordinates (`x[k]` belongs to the factor's `k`-th key).
    fn evaluate<T: Real>(&self, x: &[&[T]], r: &mut [T]);
    /// Refuses variables the residual cannot take (default: any are taken).
    fn check_variables(&self, _vars: &[Variable]) -> Result<(), FactorError> {
        Ok(())
    }
    /// The factor type's short name, for reports (default: the type's name without its
    /// module path).
    fn type_name(&self) -> &'static str {
        let full = std::any::type_name::<Self>();
        full.rsplit("::").next().unwrap_or(full)
    }
}

/// `q ⊗ p ⊗ q⁻¹` for a quaternion `q = [qx, qy, qz, qw]` (normalised here) and a vector `p`:
/// the rotation a `Pose3`'s coordinates describe, for auto-differentiated residuals.
pub fn rotate<T: Real>(q: &[T], p: [T; 3]) -> [T; 3] {
    let norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let (x, y, z, w) = (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm);
    // p + 2 w (v × p) + 2 v × (v × p), v = (x, y, z).
    let c = [
        y * p[2] - z * p[1],
        z * p[0] - x * p[2],
        x * p[1] - y * p[0],
    ];
    let cc = [
        y * c[2] - z * c[1],
        z * c[0] - x * c[2],
        x * c[1] - y * c[0],
    ];
    [
        p[0] + (w * c[0] + cc[0]) * 2.0,
        p[1] + (w * c[1] + cc[1]) * 2.0,
        p[2] + (w * c[2] + cc[2]) * 2.0,
    ]
}

/// A factor from an [`AutoDiffResidual`] and its noise model: the keys, the information `Ω`
/// (column-major D×D) and an optional robust kernel, held here once.
pub struct Measured<R> {
    residual: R,
    keys: Vec<Key>,
    information: Vec<f64>,
    kernel: Option<RobustKernel>,
}

impl<R: AutoDiffResidual> Measured<R> {
    /// # Panics
    /// If `information` does not have `R::DIM²` entries (a programming error).
    pub fn new(residual: R, keys: impl Into<Vec<Key>>, information: &[f64]) -> Self {
        assert_eq!(
            information.len(),
            R::DIM * R::DIM,
            "the information of a {}-row residual has {} entries",
            R::DIM,
            R::DIM * R::DIM
        );
        Self {
            residual,
            keys: keys.into(),
            information: information.to_vec(),
            kernel: None,
        }
    }

    /// The same factor with a robust kernel of its own.
    pub fn with_kernel(mut self, kernel: RobustKernel) -> Self {
        self.kernel = Some(kernel);
        self
    }

    /// The residual.
    pub fn residual_function(&self) -> &R {
        &self.residual
    }
}

/// The coordinates of `x ⊞ δ` to first order in `δ`, with `δ` the dual parts from index
/// `first` (module docs of [`AutoDiffResidual`]).
fn perturbed<T: Real>(x: &Variable, delta: impl Fn(usize) -> T) -> Vec<T> {
    let c = T::constant;
    match x {
        Variable::Pose2(p) => {
            let (s, co) = p.theta.sin_cos();
            let (dx, dy) = (delta(0), delta(1));
            vec![
                c(p.t.x) + dx * co - dy * s,
                c(p.t.y) + dx * s + dy * co,
                c(p.theta) + delta(2),
            ]
        }
        Variable::Pose3(p) => {
            let r = p.rotation_matrix();
            let t = p.translation;
            let q = p.rotation;
            let (rho, phi) = (
                [delta(0), delta(1), delta(2)],
                [delta(3), delta(4), delta(5)],
            );
            let moved =
                |k: usize| c(t[k]) + rho[0] * r[(k, 0)] + rho[1] * r[(k, 1)] + rho[2] * r[(k, 2)];
            // q ⊗ (1, φ/2): v' = v + ½(w φ + v × φ), w' = w − ½ v·φ.
            let (qx, qy, qz, qw) = (q.i, q.j, q.k, q.w);
            let half = |v: T| v * 0.5;
            vec![
                moved(0),
                moved(1),
                moved(2),
                c(qx) + half(phi[0] * qw + phi[2] * qy - phi[1] * qz),
                c(qy) + half(phi[1] * qw + phi[0] * qz - phi[2] * qx),
                c(qz) + half(phi[2] * qw + phi[1] * qx - phi[0] * qy),
                c(qw) - half(phi[0] * qx + phi[1] * qy + phi[2] * qz),
            ]
        }
        Variable::Point2(p) => vec![c(p.x) + delta(0), c(p.y) + delta(1)],
        Variable::Point3(p) => vec![c(p.x) + delta(0), c(p.y) + delta(1), c(p.z) + delta(2)],
        Variable::Vector(v) => v
            .as_slice()
            .iter()
            .enumerate()
            .map(|(k, &x)| c(x) + delta(k))
            .collect(),
    }
}

impl<R: AutoDiffResidual> Factor for Measured<R> {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        R::DIM
    }
    fn information(&self) -> &[f64] {
        &self.information
    }
    fn type_name(&self) -> &'static str {
        self.residual.type_name()
    }
    fn robust_kernel(&self) -> Option<RobustKernel> {
        self.kernel
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        self.residual.check_variables(vars)?;
        let coords: Vec<Vec<f64>> = vars.iter().map(|v| perturbed(v, |_| 0.0)).collect();
        let views: Vec<&[f64]> = coords.iter().map(Vec::as_slice).collect();
        self.residual.evaluate(&views, r);
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        self.residual.check_variables(vars)?;
        let total: usize = vars.iter().map(Variable::dim).sum();
        let mut out = vec![Dual::constant(0.0); R::DIM];
        // Tangent columns seeded `MAX_DERIVATIVES` at a time; the others are constants.
        for block in (0..total.max(1)).step_by(MAX_DERIVATIVES) {
            let seeded = block..(block + MAX_DERIVATIVES).min(total);
            let mut first = 0;
            let duals: Vec<Vec<Dual>> = vars
                .iter()
                .map(|v| {
                    let base = first;
                    first += v.dim();
                    perturbed(v, |k| match base + k {
                        col if seeded.contains(&col) => Dual::variable(0.0, col - block),
                        _ => Dual::constant(0.0),
                    })
                })
                .collect();
            let views: Vec<&[Dual]> = duals.iter().map(Vec::as_slice).collect();
            self.residual.evaluate(&views, &mut out);
            // Column-major D × total: ∂r/∂δ directly.
            for col in seeded {
                for (row, o) in out.iter().enumerate() {
                    jacobian[col * R::DIM + row] = o.derivatives[col - block];
                }
            }
        }
        for (ri, o) in r.iter_mut().zip(&out) {
            *ri = o.value;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dual_arithmetic_gives_exact_derivatives() {
        let (x, y) = (Dual::variable(0.7, 0), Dual::variable(-1.3, 1));
        let f = (x * y + x.sin() / y.cos()).sqrt() - y.atan2(x) + Dual::constant(2.0);
        let value = |x: f64, y: f64| (x * y + x.sin() / y.cos()).sqrt() - y.atan2(x) + 2.0;
        let h = 1e-6;
        let dx = (value(0.7 + h, -1.3) - value(0.7 - h, -1.3)) / (2.0 * h);
        let dy = (value(0.7, -1.3 + h) - value(0.7, -1.3 - h)) / (2.0 * h);
        assert!((f.value - value(0.7, -1.3)).abs() < 1e-15);
        assert!((f.derivatives[0] - dx).abs() < 1e-8 && (f.derivatives[1] - dy).abs() < 1e-8);
    }
}
