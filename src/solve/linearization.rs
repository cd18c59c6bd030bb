//! One factor linearised for the normal equations — the same step for the batch solve and the
//! incremental smoother: the residual and Jacobian checked finite, the information weighted
//! by the factor's robust kernel (iteratively reweighted least squares,
//! `Ω̃ = ρ′(rᵀ Ω r) Ω`), ready for `h = Jᵀ Ω̃ J`, `g = Jᵀ Ω̃ r`
//! ([`crate::linear::factor_normal`]).

use crate::graph::{FactorError, RobustKernel, squared_error};
use crate::linear::factor_normal;

/// A factor's residual `r`, Jacobian `J` (D×C column-major) and robust-weighted information
/// `Ω̃` (D×D column-major) at one point.
#[derive(Clone, Copy, Debug)]
pub struct WeightedLinearization<'a> {
    /// `r` (D).
    pub residual: &'a [f64],
    /// `J` (D×C column-major).
    pub jacobian: &'a [f64],
    /// `Ω̃ = ρ′(rᵀ Ω r) Ω`, or `Ω` itself without a kernel.
    pub information: &'a [f64],
}

impl<'a> WeightedLinearization<'a> {
    /// `(r, J)` with information `Ω` and `kernel`: `Err(NonFinite)` if an entry of `r` or `J`
    /// is not finite; the weighted `Ω̃` is written to `scratch` (at least D² long) when there
    /// is a kernel.
    pub fn new(
        residual: &'a [f64],
        jacobian: &'a [f64],
        information: &'a [f64],
        kernel: Option<RobustKernel>,
        scratch: &'a mut [f64],
    ) -> Result<Self, FactorError> {
        if !residual.iter().chain(jacobian).all(|x| x.is_finite()) {
            return Err(FactorError::NonFinite);
        }
        let information = match kernel {
            None => information,
            Some(kernel) => {
                let weight = kernel.evaluate(squared_error(residual, information)).1;
                let scaled = &mut scratch[..information.len()];
                for (o, i) in scaled.iter_mut().zip(information) {
                    *o = weight * i;
                }
                scaled
            }
        };
        Ok(Self {
            residual,
            jacobian,
            information,
        })
    }

    /// Calls `with(h, g)` on `h = Jᵀ Ω̃ J` (C×C column-major) and `g = Jᵀ Ω̃ r`; `scratch` as
    /// [`factor_normal`]'s.
    pub fn normal_equations<R>(
        &self,
        scratch: &mut [f64],
        with: impl FnOnce(&[f64], &[f64]) -> R,
    ) -> R {
        factor_normal(
            self.residual,
            self.jacobian,
            self.information,
            scratch,
            with,
        )
    }
}
