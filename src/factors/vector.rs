//! Factors on vector variables (a velocity, a bias, a calibration): a prior `r = x − z` and
//! the change between two, `r = xⱼ − xᵢ − z` (a bias random walk with `z = 0`). The Jacobians
//! are `I` and `[−I, I]`.

use crate::graph::{Factor, FactorError, Key, Variable, VariableKind, diagonal_information};

/// The coordinates of the `dim`-vector variable in `slot`.
pub(crate) fn coordinates(
    vars: &[Variable],
    slot: usize,
    dim: usize,
) -> Result<&[f64], FactorError> {
    match vars[slot].as_vector() {
        Some(v) if v.len() == dim => Ok(v),
        _ => Err(FactorError::WrongVariable {
            slot,
            expected: VariableKind::Vector(dim),
            found: vars[slot].kind(),
        }),
    }
}

/// A prior `z` on a vector variable: `r = x − z` (GTSAM's `PriorFactor<Vector>`, a velocity or
/// bias prior).
#[derive(Clone, Debug)]
pub struct VectorPrior {
    keys: [Key; 1],
    measurement: Vec<f64>,
    information: Vec<f64>,
}

impl VectorPrior {
    /// The prior `measurement` on `key` with information `Ω` (column-major, `D × D` for the
    /// `D` coordinates of `measurement`).
    ///
    /// # Panics
    /// If `information` does not hold `D²` entries (a programming error).
    pub fn new(key: Key, measurement: &[f64], information: &[f64]) -> Self {
        assert_eq!(information.len(), measurement.len().pow(2), "Ω must be D×D");
        Self {
            keys: [key],
            measurement: measurement.to_vec(),
            information: information.to_vec(),
        }
    }

    /// The prior `measurement` on `key` with independent errors of standard deviations
    /// `sigmas` (one per coordinate): `Ω = diag(1/σ²)`.
    ///
    /// # Panics
    /// If `sigmas` and `measurement` differ in length (a programming error).
    pub fn with_sigmas(key: Key, measurement: &[f64], sigmas: &[f64]) -> Self {
        assert_eq!(sigmas.len(), measurement.len(), "one σ per coordinate");
        Self::new(key, measurement, &diagonal_information(sigmas))
    }
}

impl Factor for VectorPrior {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        self.measurement.len()
    }
    fn information(&self) -> &[f64] {
        &self.information
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        let x = coordinates(vars, 0, self.measurement.len())?;
        for ((r, x), z) in r.iter_mut().zip(x).zip(&self.measurement) {
            *r = x - z;
        }
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        self.residual(vars, r)?;
        let d = self.measurement.len();
        jacobian.fill(0.0);
        (0..d).for_each(|k| jacobian[k * d + k] = 1.0);
        Ok(())
    }
}

/// The measured change `z` between two vector variables of the same size: `r = xⱼ − xᵢ − z`
/// (with `z = 0` and `Ω = I/(σ² Δt)`, a random walk of density σ over `Δt`).
#[derive(Clone, Debug)]
pub struct VectorBetween {
    keys: [Key; 2],
    measurement: Vec<f64>,
    information: Vec<f64>,
}

impl VectorBetween {
    /// The change `measurement` from `i` to `j` with information `Ω` (column-major `D × D`).
    ///
    /// # Panics
    /// If `information` does not hold `D²` entries (a programming error).
    pub fn new(i: Key, j: Key, measurement: &[f64], information: &[f64]) -> Self {
        assert_eq!(information.len(), measurement.len().pow(2), "Ω must be D×D");
        Self {
            keys: [i, j],
            measurement: measurement.to_vec(),
            information: information.to_vec(),
        }
    }

    /// The change `measurement` from `i` to `j` with independent errors of standard deviations
    /// `sigmas`: `Ω = diag(1/σ²)`.
    ///
    /// # Panics
    /// If `sigmas` and `measurement` differ in length (a programming error).
    pub fn with_sigmas(i: Key, j: Key, measurement: &[f64], sigmas: &[f64]) -> Self {
        assert_eq!(sigmas.len(), measurement.len(), "one σ per coordinate");
        Self::new(i, j, measurement, &diagonal_information(sigmas))
    }
}

impl Factor for VectorBetween {
    fn keys(&self) -> &[Key] {
        &self.keys
    }
    fn residual_dim(&self) -> usize {
        self.measurement.len()
    }
    fn information(&self) -> &[f64] {
        &self.information
    }
    fn residual(&self, vars: &[Variable], r: &mut [f64]) -> Result<(), FactorError> {
        let d = self.measurement.len();
        let (xi, xj) = (coordinates(vars, 0, d)?, coordinates(vars, 1, d)?);
        for k in 0..d {
            r[k] = xj[k] - xi[k] - self.measurement[k];
        }
        Ok(())
    }
    fn linearize(
        &self,
        vars: &[Variable],
        r: &mut [f64],
        jacobian: &mut [f64],
    ) -> Result<(), FactorError> {
        self.residual(vars, r)?;
        let d = self.measurement.len();
        jacobian.fill(0.0);
        for k in 0..d {
            jacobian[k * d + k] = -1.0;
            jacobian[(d + k) * d + k] = 1.0;
        }
        Ok(())
    }
}
