//! Forward-mode automatic differentiation for user factors.
//!
//! Implement [`AutoDiffFactor`] — the residual written once, generic over a [`Real`] scalar —
//! and add `AutoDiff(your_factor)` to the graph: its Jacobians come from [`Dual`] numbers,
//! exact to round-off. The residual sees each variable through its coordinates: a `Pose2` as
//! `(x, y, θ)`, a `Point2` as `(x, y)`, a `Point3` as `(x, y, z)`; the chain rule to the
//! right perturbation `x ⊞ δ` (`∂(x, y, θ)/∂δ = blockdiag(R(θ), 1)` for a pose) is applied here.

use std::ops::{Add, Div, Mul, Neg, Sub};

use super::factor::{Factor, FactorError};
use super::values::{Key, Variable};

/// Partial derivatives a [`Dual`] carries: the total coordinates of one factor's variables.
pub const MAX_DERIVATIVES: usize = 16;

/// A dual number `a + Σ bₖ εₖ` with `εₖ εⱼ = 0`: arithmetic on it carries exact first derivatives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dual {
    pub value: f64,
    pub derivatives: [f64; MAX_DERIVATIVES],
}

impl Dual {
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
    + Send
    + Sync
    + 'static
{
    fn constant(value: f64) -> Self;
    fn value(self) -> f64;
    fn sin(self) -> Self;
    fn cos(self) -> Self;
    fn sqrt(self) -> Self;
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

/// A factor whose residual is written once, generically; wrap it in [`AutoDiff`] to use it.
pub trait AutoDiffFactor: Send + Sync + 'static {
    fn keys(&self) -> &[Key];
    fn residual_dim(&self) -> usize;
    /// `Ω`, column-major D×D.
    fn information(&self) -> &[f64];
    /// `r` from the variables' coordinates (`coordinates[k]` belongs to `keys()[k]`).
    fn residual<T: Real>(&self, coordinates: &[&[T]], r: &mut [T]);
}

/// Adapts an [`AutoDiffFactor`] to [`Factor`] with Jacobians by forward-mode differentiation.
pub struct AutoDiff<F>(pub F);

/// The coordinates of a variable that an auto-differentiated residual sees.
fn coordinates(var: &Variable, slot: usize) -> Result<Vec<f64>, FactorError> {
    match var {
        Variable::Pose2(p) => Ok(vec![p.t.x, p.t.y, p.theta]),
        Variable::Point2(p) => Ok(vec![p.x, p.y]),
        Variable::Point3(p) => Ok(vec![p.x, p.y, p.z]),
        Variable::Pose3(_) => Err(FactorError::Unsupported {
            slot,
            what: "automatic differentiation of Pose3 variables",
        }),
    }
}

impl<F: AutoDiffFactor> Factor for AutoDiff<F> {
    fn keys(&self) -> &[Key] {
        self.0.keys()
    }
    fn residual_dim(&self) -> usize {
        self.0.residual_dim()
    }
    fn information(&self) -> &[f64] {
        self.0.information()
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        let coords = vars
            .iter()
            .enumerate()
            .map(|(k, v)| coordinates(v, k))
            .collect::<Result<Vec<_>, _>>()?;
        let views: Vec<&[f64]> = coords.iter().map(Vec::as_slice).collect();
        self.0.residual(&views, r);
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        let coords = vars
            .iter()
            .enumerate()
            .map(|(k, v)| coordinates(v, k))
            .collect::<Result<Vec<_>, _>>()?;
        let total: usize = coords.iter().map(Vec::len).sum();
        if total > MAX_DERIVATIVES {
            return Err(FactorError::Unsupported {
                slot: 0,
                what: "more than 16 coordinates in one auto-differentiated factor",
            });
        }
        let mut k = 0;
        let duals: Vec<Vec<Dual>> = coords
            .iter()
            .map(|c| {
                c.iter()
                    .map(|&v| {
                        k += 1;
                        Dual::variable(v, k - 1)
                    })
                    .collect()
            })
            .collect();
        let views: Vec<&[Dual]> = duals.iter().map(Vec::as_slice).collect();
        let d = self.0.residual_dim();
        let mut out = vec![Dual::constant(0.0); d];
        self.0.residual(&views, &mut out);
        // ∂r/∂coordinates, then the chain rule to the tangent perturbation (column-major D × C).
        let mut col = 0;
        for (var, c) in vars.iter().zip(&coords) {
            let base = col;
            for j in 0..c.len() {
                for (row, o) in out.iter().enumerate() {
                    jacobian[(col + j) * d + row] = o.derivatives[base + j];
                }
            }
            if let Variable::Pose2(p) = var {
                let mut block = nalgebra::DMatrixViewMut::from_slice(
                    &mut jacobian[col * d..(col + 3) * d],
                    d,
                    3,
                );
                let tangent = &block * p.coordinates_jacobian();
                block.copy_from(&tangent);
            }
            col += c.len();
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
