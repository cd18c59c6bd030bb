//! Robust kernels `ρ(s)` on the squared Mahalanobis error `s = rᵀ Ω r` (g2o's convention: a
//! kernel replaces a factor's cost `s` by `ρ(s)`, with `ρ(s) ≈ s` for small `s`).
//! The solver minimises `Σ ρ(sᵢ)` by iteratively reweighted least squares: factor `i` enters
//! the normal equations with `Ω` scaled by `ρ′(sᵢ)`.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// A robust kernel `ρ(s)` on the squared Mahalanobis error `s` (module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "kind", content = "width")]
pub enum RobustKernel {
    /// `ρ = s` for `s ≤ δ²`, else `2δ√s − δ²`.
    Huber(f64),
    /// `ρ = c² ln(1 + s/c²)`.
    Cauchy(f64),
    /// `ρ = c²/3 (1 − (1 − s/c²)³)` for `s ≤ c²`, else `c²/3`.
    Tukey(f64),
    /// `ρ = c² s / (c² + s)`.
    GemanMcClure(f64),
    /// Dynamic covariance scaling (Agarwal et al. 2013): `ρ = s` for `s ≤ φ`,
    /// else `φ(3s − φ)/(φ + s)`, i.e. the information scaled by `(2φ/(φ + s))²`.
    Dcs(f64),
    /// A fixed weight `w ≥ 0`: `ρ = w s`, the information scaled by w (graduated
    /// non-convexity sets these between its solves).
    Weighted(f64),
}

impl RobustKernel {
    /// Whether the kernel switches its factor off: `Weighted(0)`, which contributes nothing
    /// to the cost or the normal equations. The solver leaves such a factor out of the
    /// pattern of `H` (its fill too), so switching a factor off or on changes the structure
    /// a [`Solver`](crate::solve::Solver) was built for.
    pub fn switches_off(&self) -> bool {
        matches!(self, RobustKernel::Weighted(w) if *w == 0.0)
    }

    /// `(ρ(s), ρ′(s))`.
    pub fn evaluate(&self, s: f64) -> (f64, f64) {
        match *self {
            RobustKernel::Huber(d) => {
                if s <= d * d {
                    (s, 1.0)
                } else {
                    let r = s.sqrt();
                    (2.0 * d * r - d * d, d / r)
                }
            }
            RobustKernel::Cauchy(c) => {
                let c2 = c * c;
                (c2 * (s / c2).ln_1p(), 1.0 / (1.0 + s / c2))
            }
            RobustKernel::Tukey(c) => {
                let c2 = c * c;
                if s <= c2 {
                    let a = 1.0 - s / c2;
                    (c2 / 3.0 * (1.0 - a * a * a), a * a)
                } else {
                    (c2 / 3.0, 0.0)
                }
            }
            RobustKernel::GemanMcClure(c) => {
                let c2 = c * c;
                (c2 * s / (c2 + s), c2 * c2 / ((c2 + s) * (c2 + s)))
            }
            RobustKernel::Dcs(phi) => {
                if s <= phi {
                    (s, 1.0)
                } else {
                    let scale = 2.0 * phi / (phi + s);
                    (phi * (3.0 * s - phi) / (phi + s), scale * scale)
                }
            }
            RobustKernel::Weighted(w) => (w * s, w),
        }
    }

    /// The kernel's width parameter.
    pub fn width(&self) -> f64 {
        match *self {
            RobustKernel::Huber(w)
            | RobustKernel::Cauchy(w)
            | RobustKernel::Tukey(w)
            | RobustKernel::GemanMcClure(w)
            | RobustKernel::Dcs(w)
            | RobustKernel::Weighted(w) => w,
        }
    }
}

impl fmt::Display for RobustKernel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let name = match self {
            RobustKernel::Huber(_) => "huber",
            RobustKernel::Cauchy(_) => "cauchy",
            RobustKernel::Tukey(_) => "tukey",
            RobustKernel::GemanMcClure(_) => "geman-mcclure",
            RobustKernel::Dcs(_) => "dcs",
            RobustKernel::Weighted(_) => "weighted",
        };
        write!(f, "{name}:{}", self.width())
    }
}

/// Why a kernel's text (`NAME[:WIDTH]`) was not understood.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParseKernelError {
    /// The width after `NAME:` is not a number.
    #[error("expected a number after `{name}:`, found `{found}`")]
    NotANumber {
        /// The kernel's name.
        name: String,
        /// The text after the colon.
        found: String,
    },
    /// The width is zero, negative or not finite.
    #[error("the kernel width must be positive, found {0}")]
    NonPositiveWidth(f64),
    /// Not a kernel tether knows.
    #[error("expected one of huber, cauchy, tukey, geman-mcclure, dcs, weighted, found `{0}`")]
    UnknownKernel(String),
}

impl FromStr for RobustKernel {
    type Err = ParseKernelError;

    /// `NAME[:WIDTH]`, e.g. `huber:1.345`, `cauchy`, `dcs:1`. Default widths: Huber 1.345,
    /// Cauchy 2.3849, Tukey 4.6851, Geman-McClure 1, DCS 1, weighted 1.
    fn from_str(text: &str) -> Result<Self, ParseKernelError> {
        let (name, width) = match text.split_once(':') {
            Some((n, w)) => (
                n,
                Some(w.parse::<f64>().map_err(|_| ParseKernelError::NotANumber {
                    name: n.to_owned(),
                    found: w.to_owned(),
                })?),
            ),
            None => (text, None),
        };
        if let Some(w) = width
            && !(w.is_finite() && w > 0.0)
        {
            return Err(ParseKernelError::NonPositiveWidth(w));
        }
        Ok(match name {
            "huber" => RobustKernel::Huber(width.unwrap_or(1.345)),
            "cauchy" => RobustKernel::Cauchy(width.unwrap_or(2.3849)),
            "tukey" => RobustKernel::Tukey(width.unwrap_or(4.6851)),
            "geman-mcclure" => RobustKernel::GemanMcClure(width.unwrap_or(1.0)),
            "dcs" => RobustKernel::Dcs(width.unwrap_or(1.0)),
            "weighted" => RobustKernel::Weighted(width.unwrap_or(1.0)),
            _ => return Err(ParseKernelError::UnknownKernel(name.to_owned())),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derivatives_match_finite_differences_and_small_errors_are_untouched() {
        for k in ["huber", "cauchy", "tukey", "geman-mcclure", "dcs"] {
            let kernel: RobustKernel = k.parse().unwrap();
            for s in [0.01, 0.5, 2.0, 7.0, 30.0, 500.0] {
                let h = 1e-6 * s;
                let numeric = (kernel.evaluate(s + h).0 - kernel.evaluate(s - h).0) / (2.0 * h);
                assert!((numeric - kernel.evaluate(s).1).abs() < 1e-5, "{k} at {s}");
            }
            let (rho, w) = kernel.evaluate(1e-8);
            assert!((rho - 1e-8).abs() < 1e-12 && (w - 1.0).abs() < 1e-6, "{k}");
        }
        assert!(
            "huber:x".parse::<RobustKernel>().is_err() && "nope".parse::<RobustKernel>().is_err()
        );
        assert_eq!(
            "dcs:2".parse::<RobustKernel>().unwrap().to_string(),
            "dcs:2"
        );
        let weighted: RobustKernel = "weighted:0.25".parse().unwrap();
        assert_eq!(weighted.evaluate(8.0), (2.0, 0.25));
        assert_eq!(weighted.to_string(), "weighted:0.25");
    }
}
