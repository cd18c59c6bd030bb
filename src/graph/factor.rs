//! The [`Factor`] trait: a soft constraint `½ r(x)ᵀ Ω r(x)` over a few variables.

use thiserror::Error;

use super::values::{Key, Variable, VariableKind};

/// Why a factor could not be evaluated.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FactorError {
    /// A variable of the wrong kind for its slot.
    #[error("variable {slot} of the factor must be a {expected:?}, found a {found:?}")]
    WrongVariable {
        /// Position of the variable among the factor's keys.
        slot: usize,
        /// The kind the factor needs there.
        expected: VariableKind,
        /// The kind it was given.
        found: VariableKind,
    },
    /// The residual or Jacobian is not finite.
    #[error("the residual or Jacobian is not finite")]
    NonFinite,
    /// A key without a value.
    #[error("variable {key} has no value")]
    MissingVariable {
        /// The variable.
        key: Key,
    },
    /// The factor cannot handle this variable.
    #[error("variable {slot} of the factor: {what} is not supported")]
    Unsupported {
        /// Position of the variable among the factor's keys.
        slot: usize,
        /// What is not supported.
        what: &'static str,
    },
    /// The factor's own code failed (a user factor's callback raised an exception, or
    /// returned a residual of the wrong size).
    #[error("{0}")]
    Failed(String),
}

/// A soft constraint: residual `r(x) ∈ ℝᴰ` with information `Ω` (D×D), cost `rᵀ Ω r`.
///
/// Implement `residual` (and, for speed, `linearize` with analytic Jacobians) for your own
/// measurement; the default `linearize` differentiates `residual` numerically.
/// [`check_jacobians`] compares an analytic `linearize` with finite differences.
///
/// Layouts: `vars` are the variables named by `keys()`, in that order. The Jacobian is
/// column-major, D rows by `Σ vars[k].dim()` columns: `[∂r/∂δ₁ | ∂r/∂δ₂ | …]`, each block
/// taken with respect to the right perturbation `x ⊞ δ` of [`Variable::retract`].
///
/// A height measurement of a 3D point, `r = p_z − z`, with the numeric default Jacobian:
///
/// ```
/// use tether::graph::{Factor, FactorError, Key, Variable, check_jacobians};
///
/// struct Height { key: [Key; 1], z: f64, information: [f64; 1] }
///
/// impl Factor for Height {
///     fn keys(&self) -> &[Key] { &self.key }
///     fn residual_dim(&self) -> usize { 1 }
///     fn information(&self) -> &[f64] { &self.information }
///     fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
///         let p = vars[0].as_point3().ok_or(FactorError::Unsupported { slot: 0, what: "not a Point3" })?;
///         r[0] = p.z - self.z;
///         Ok(())
///     }
/// }
///
/// let f = Height { key: [Key(7)], z: 1.5, information: [100.0] };
/// let vars = [Variable::Point3(nalgebra::Vector3::new(0.0, 0.0, 2.0))];
/// let mut r = [0.0];
/// f.residual(&vars, &mut r).unwrap();
/// assert_eq!(r, [0.5]);
/// assert!(check_jacobians(&f, &vars).unwrap().passes(1e-8));
/// ```
pub trait Factor: std::any::Any + Send + Sync {
    /// The variables this factor connects.
    fn keys(&self) -> &[Key];

    /// Number of residual rows D.
    fn residual_dim(&self) -> usize;

    /// `Ω`, column-major D×D, symmetric positive definite.
    fn information(&self) -> &[f64];

    /// The factor type's short name, for reports and `--robust TYPE=…` (default: the type's
    /// name without its module path).
    fn type_name(&self) -> &'static str {
        let full = std::any::type_name::<Self>();
        full.rsplit("::").next().unwrap_or(full)
    }

    /// A robust kernel the factor carries from its construction (e.g.
    /// [`Measured::with_kernel`](super::Measured::with_kernel)); it counts as the factor's own
    /// setting in [`FactorGraph`](super::FactorGraph).
    fn robust_kernel(&self) -> Option<super::RobustKernel> {
        None
    }

    /// Writes `r(x)` (length D).
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError>;

    /// Writes `r(x)` and its Jacobian. The default uses central differences.
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        numeric_jacobian(self, vars, r, jacobian)
    }

    /// Linearises consecutive factors of this type at once, as
    /// [`FactorBlock::linearize_all`](super::FactorBlock::linearize_all) lays them out:
    /// `var_indices` holds each factor's dense variable indices back to back, `residuals` and
    /// `jacobians` receive the outputs back to back; on failure, the index in `factors`.
    /// The default calls [`linearize`](Self::linearize) on each; a type whose factors are
    /// cheaper evaluated together (a Python callback over arrays) overrides it.
    fn linearize_many(
        factors: &[Self],
        variables: &[Variable],
        var_indices: &[usize],
        residuals: &mut [f64],
        jacobians: &mut [f64],
        scratch: &mut Vec<Variable>,
    ) -> Result<(), (usize, FactorError)>
    where
        Self: Sized,
    {
        let (mut vi, mut ri, mut ji) = (0, 0, 0);
        for (i, f) in factors.iter().enumerate() {
            let arity = f.keys().len();
            let vars = gather(variables, &var_indices[vi..vi + arity], scratch);
            let d = f.residual_dim();
            let cols: usize = vars.iter().map(Variable::dim).sum();
            f.linearize(
                vars,
                &mut residuals[ri..ri + d],
                &mut jacobians[ji..ji + d * cols],
            )
            .map_err(|e| (i, e))?;
            vi += arity;
            ri += d;
            ji += d * cols;
        }
        Ok(())
    }

    /// The residuals alone of consecutive factors, laid out as in
    /// [`linearize_many`](Self::linearize_many); the default calls
    /// [`residual`](Self::residual) on each.
    fn residual_many(
        factors: &[Self],
        variables: &[Variable],
        var_indices: &[usize],
        residuals: &mut [f64],
        scratch: &mut Vec<Variable>,
    ) -> Result<(), (usize, FactorError)>
    where
        Self: Sized,
    {
        let (mut vi, mut ri) = (0, 0);
        for (i, f) in factors.iter().enumerate() {
            let arity = f.keys().len();
            let vars = gather(variables, &var_indices[vi..vi + arity], scratch);
            let d = f.residual_dim();
            f.residual(vars, &mut residuals[ri..ri + d])
                .map_err(|e| (i, e))?;
            vi += arity;
            ri += d;
        }
        Ok(())
    }
}

/// The variables at `indices`, copied into `scratch`.
fn gather<'a>(
    variables: &[Variable],
    indices: &[usize],
    scratch: &'a mut Vec<Variable>,
) -> &'a [Variable] {
    scratch.clear();
    scratch.extend(indices.iter().map(|&i| variables[i]));
    scratch
}

/// The squared Mahalanobis error `rᵀ Ω r` (`Ω` column-major, `r.len()` rows).
pub fn squared_error(r: &[f64], information: &[f64]) -> f64 {
    match r.len() {
        1 => squared_error_rows::<1>(r, information),
        2 => squared_error_rows::<2>(r, information),
        3 => squared_error_rows::<3>(r, information),
        6 => squared_error_rows::<6>(r, information),
        _ => squared_error_rows::<0>(r, information),
    }
}

/// [`squared_error`] with `D` rows known at compile time, so that the loops unroll (`D == 0`:
/// any number of rows).
fn squared_error_rows<const D: usize>(r: &[f64], information: &[f64]) -> f64 {
    let d = if D == 0 { r.len() } else { D };
    let (r, information) = (&r[..d], &information[..d * d]);
    r.iter()
        .zip(information.chunks_exact(d))
        .map(|(rc, oc)| rc * oc.iter().zip(r).map(|(o, x)| o * x).sum::<f64>())
        .sum()
}

/// Step of the central differences (in tangent coordinates).
const STEP: f64 = 1e-6;

/// Residual and central-difference Jacobian `(r(x ⊞ h eₖ) − r(x ⊞ −h eₖ)) / 2h` of any factor.
pub fn numeric_jacobian<F: Factor + ?Sized>(
    factor: &F,
    vars: &[Variable],
    r: &mut [f64],
    jacobian: &mut [f64],
) -> Result<(), FactorError> {
    factor.residual(vars, r)?;
    let d = factor.residual_dim();
    let mut local: Vec<Variable> = vars.to_vec();
    let mut plus = vec![0.0; d];
    let mut minus = vec![0.0; d];
    let mut col = 0;
    for (slot, var) in vars.iter().enumerate() {
        let mut delta = vec![0.0; var.dim()];
        for k in 0..var.dim() {
            delta[k] = STEP;
            local[slot] = var.retract(&delta);
            factor.residual(&local, &mut plus)?;
            delta[k] = -STEP;
            local[slot] = var.retract(&delta);
            factor.residual(&local, &mut minus)?;
            delta[k] = 0.0;
            for row in 0..d {
                jacobian[col * d + row] = (plus[row] - minus[row]) / (2.0 * STEP);
            }
            col += 1;
        }
        local[slot] = *var;
    }
    Ok(())
}

/// Result of comparing a factor's `linearize` with finite differences.
#[derive(Debug, Clone)]
pub struct JacobianCheck {
    /// Largest `|J_analytic − J_numeric|` entry.
    pub max_abs_error: f64,
    /// `max_abs_error / max(1, max |J_numeric|)`.
    pub relative_error: f64,
    /// The analytic Jacobian, column-major.
    pub analytic: Vec<f64>,
    /// The central-difference Jacobian, column-major.
    pub numeric: Vec<f64>,
}

impl JacobianCheck {
    /// Whether the relative error is at most `tolerance`.
    pub fn passes(&self, tolerance: f64) -> bool {
        self.relative_error <= tolerance
    }
}

/// Checks `factor.linearize` at `vars` against central differences of `factor.residual`,
/// and that both report the same residual. Use it to test your own factors.
pub fn check_jacobians<F: Factor + ?Sized>(
    factor: &F,
    vars: &[Variable],
) -> Result<JacobianCheck, FactorError> {
    let d = factor.residual_dim();
    let cols: usize = vars.iter().map(Variable::dim).sum();
    let (mut r_a, mut r_n) = (vec![0.0; d], vec![0.0; d]);
    let (mut analytic, mut numeric) = (vec![0.0; d * cols], vec![0.0; d * cols]);
    factor.linearize(vars, &mut r_a, &mut analytic)?;
    numeric_jacobian(factor, vars, &mut r_n, &mut numeric)?;
    let mut max_abs_error = r_a
        .iter()
        .zip(&r_n)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    let scale = numeric.iter().map(|v| v.abs()).fold(1.0, f64::max);
    for (a, n) in analytic.iter().zip(&numeric) {
        max_abs_error = max_abs_error.max((a - n).abs());
    }
    Ok(JacobianCheck {
        max_abs_error,
        relative_error: max_abs_error / scale,
        analytic,
        numeric,
    })
}
