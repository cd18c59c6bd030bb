//! Typed residuals: a user factor's residual written over its variables as their types — a
//! `Pose3` as a rotation and a translation, a point as its coordinates — generic over the
//! scalar, and differentiated exactly by [`Measured`](super::Measured) like any
//! [`AutoDiffResidual`].
//!
//! A [`TypedResidual`] names its variables as a tuple of [`Kind`]s (`(SE3,)`,
//! `(SE2, Point2)`, `(SE3, SE3, Velocity, Velocity, Bias, Bias)`, …); [`Measured::typed`]
//! checks each variable's kind when the factor is evaluated (a wrong one is
//! [`FactorError::WrongVariable`]).
//!
//! A GPS-like position prior on a `Pose3`, with typed arguments:
//!
//! ```
//! use tether::geometry::SE3;
//! use tether::graph::{Pose3Of, Real, TypedResidual};
//!
//! struct PositionPrior([f64; 3]);
//! impl TypedResidual for PositionPrior {
//!     type Variables = (SE3,);
//!     const DIM: usize = 3;
//!     fn evaluate<T: Real>(&self, (x,): (Pose3Of<T>,), r: &mut [T]) {
//!         (0..3).for_each(|k| r[k] = x.translation[k] - self.0[k]);
//!     }
//! }
//! # use nalgebra::{Matrix3, Vector6};
//! # use tether::graph::{Key, Measured, Variable, check_jacobians};
//! let prior = Measured::typed(PositionPrior([1.0, 2.0, 3.0]), [Key(7)], Matrix3::identity().as_slice());
//! let x = Variable::Pose3(SE3::exp(&Vector6::new(0.5, 1.5, 2.0, 0.3, -0.2, 0.9)));
//! assert!(check_jacobians(&prior, &[x]).unwrap().passes(1e-8));
//! ```

use nalgebra::{Vector2, Vector3};

use super::autodiff::{AutoDiffResidual, Measured, Real, rotate};
use super::factor::FactorError;
use super::values::{Key, Variable, VariableKind};
use crate::geometry::{SE2, SE3};

/// A variable type as a typed residual sees it over the scalar `T`.
pub trait Kind: 'static {
    /// Its view: the variable's coordinates (those of `x ⊞ δ` inside a derivative) as a type.
    type Of<T: Real>;
    /// Whether a variable of `kind` is one.
    fn accepts(kind: VariableKind) -> bool;
    /// The kind expected, for errors.
    fn expected() -> VariableKind;
    /// The view of its coordinates (as [`AutoDiffResidual`] hands them over).
    fn view<T: Real>(coordinates: &[T]) -> Self::Of<T>;
}

/// A `Pose2` over the scalar `T`: `(x, y, θ)`.
#[derive(Clone, Copy, Debug)]
pub struct Pose2Of<T> {
    /// Position x.
    pub x: T,
    /// Position y.
    pub y: T,
    /// Heading θ.
    pub theta: T,
}

impl<T: Real> Pose2Of<T> {
    /// `R(θ) p + t`: a point of the pose's frame in the world.
    pub fn transform_from(&self, p: [T; 2]) -> [T; 2] {
        let (c, s) = (self.theta.cos(), self.theta.sin());
        [c * p[0] - s * p[1] + self.x, s * p[0] + c * p[1] + self.y]
    }
}

/// A `Pose3` over the scalar `T`: its translation and its rotation as a quaternion
/// `[qx, qy, qz, qw]` (unit to first order; [`Pose3Of::rotate`] normalises).
#[derive(Clone, Copy, Debug)]
pub struct Pose3Of<T> {
    /// `t`.
    pub translation: [T; 3],
    /// `q = [qx, qy, qz, qw]`.
    pub rotation: [T; 4],
}

impl<T: Real> Pose3Of<T> {
    /// `R p`.
    pub fn rotate(&self, p: [T; 3]) -> [T; 3] {
        rotate(&self.rotation, p)
    }

    /// `R p + t`: a point of the pose's frame in the world.
    pub fn transform_from(&self, p: [T; 3]) -> [T; 3] {
        let q = self.rotate(p);
        [
            q[0] + self.translation[0],
            q[1] + self.translation[1],
            q[2] + self.translation[2],
        ]
    }
}

fn array<T: Real, const N: usize>(c: &[T]) -> [T; N] {
    std::array::from_fn(|k| c[k])
}

impl Kind for SE2 {
    type Of<T: Real> = Pose2Of<T>;
    fn accepts(kind: VariableKind) -> bool {
        kind == VariableKind::Pose2
    }
    fn expected() -> VariableKind {
        VariableKind::Pose2
    }
    fn view<T: Real>(c: &[T]) -> Pose2Of<T> {
        Pose2Of {
            x: c[0],
            y: c[1],
            theta: c[2],
        }
    }
}

impl Kind for SE3 {
    type Of<T: Real> = Pose3Of<T>;
    fn accepts(kind: VariableKind) -> bool {
        kind == VariableKind::Pose3
    }
    fn expected() -> VariableKind {
        VariableKind::Pose3
    }
    fn view<T: Real>(c: &[T]) -> Pose3Of<T> {
        Pose3Of {
            translation: array(&c[..3]),
            rotation: array(&c[3..7]),
        }
    }
}

impl Kind for Vector2<f64> {
    type Of<T: Real> = [T; 2];
    fn accepts(kind: VariableKind) -> bool {
        kind == VariableKind::Point2
    }
    fn expected() -> VariableKind {
        VariableKind::Point2
    }
    fn view<T: Real>(c: &[T]) -> [T; 2] {
        array(c)
    }
}

impl Kind for Vector3<f64> {
    type Of<T: Real> = [T; 3];
    fn accepts(kind: VariableKind) -> bool {
        kind == VariableKind::Point3
    }
    fn expected() -> VariableKind {
        VariableKind::Point3
    }
    fn view<T: Real>(c: &[T]) -> [T; 3] {
        array(c)
    }
}

/// A [`Variable::Vector`] of `N` coordinates (a velocity, a bias, a calibration), seen as
/// `[T; N]`. (`Vector2`/`Vector3` are the points; a 2- or 3-vector variable is
/// `VectorOf<2>`/`VectorOf<3>`.)
pub struct VectorOf<const N: usize>;

impl<const N: usize> Kind for VectorOf<N> {
    type Of<T: Real> = [T; N];
    fn accepts(kind: VariableKind) -> bool {
        kind == VariableKind::Vector(N)
    }
    fn expected() -> VariableKind {
        VariableKind::Vector(N)
    }
    fn view<T: Real>(c: &[T]) -> [T; N] {
        array(c)
    }
}

/// The variables of a typed residual: a tuple of [`Kind`]s.
pub trait Kinds: 'static {
    /// Their views over `T`, as a tuple.
    type Of<T: Real>;
    /// How many.
    const ARITY: usize;
    /// `Err(WrongVariable)` at the first variable of the wrong kind.
    fn check(vars: &[Variable]) -> Result<(), FactorError>;
    /// The views of the variables' coordinates.
    fn view<T: Real>(x: &[&[T]]) -> Self::Of<T>;
}

macro_rules! kinds {
    ($n:literal; $($k:ident $i:tt),+) => {
        impl<$($k: Kind),+> Kinds for ($($k,)+) {
            type Of<T: Real> = ($($k::Of<T>,)+);
            const ARITY: usize = $n;
            fn check(vars: &[Variable]) -> Result<(), FactorError> {
                $(
                    if !$k::accepts(vars[$i].kind()) {
                        return Err(FactorError::WrongVariable {
                            slot: $i,
                            expected: $k::expected(),
                            found: vars[$i].kind(),
                        });
                    }
                )+
                Ok(())
            }
            fn view<T: Real>(x: &[&[T]]) -> Self::Of<T> {
                ($($k::view(x[$i]),)+)
            }
        }
    };
}

kinds!(1; A 0);
kinds!(2; A 0, B 1);
kinds!(3; A 0, B 1, C 2);
kinds!(4; A 0, B 1, C 2, D 3);
kinds!(5; A 0, B 1, C 2, D 3, E 4);
kinds!(6; A 0, B 1, C 2, D 3, E 4, F 5);

/// A residual over typed variables, generic over the scalar (module docs).
pub trait TypedResidual: Send + Sync + 'static {
    /// The variables, as a tuple of [`Kind`]s in the order of the factor's keys.
    type Variables: Kinds;
    /// Number of residual rows.
    const DIM: usize;
    /// `r` from the variables' views.
    fn evaluate<T: Real>(&self, x: <Self::Variables as Kinds>::Of<T>, r: &mut [T]);
}

/// A [`TypedResidual`] as an [`AutoDiffResidual`] (what [`Measured::typed`] wraps).
pub struct Typed<R>(pub R);

impl<R: TypedResidual> AutoDiffResidual for Typed<R> {
    const DIM: usize = R::DIM;
    fn evaluate<T: Real>(&self, x: &[&[T]], r: &mut [T]) {
        self.0.evaluate(R::Variables::view(x), r);
    }
    fn check_variables(&self, vars: &[Variable]) -> Result<(), FactorError> {
        if vars.len() != R::Variables::ARITY {
            return Err(FactorError::Failed(format!(
                "the residual takes {} variables, the factor has {}",
                R::Variables::ARITY,
                vars.len()
            )));
        }
        R::Variables::check(vars)
    }
    fn type_name(&self) -> &'static str {
        let full = std::any::type_name::<R>();
        full.rsplit("::").next().unwrap_or(full)
    }
}

impl<R: TypedResidual> Measured<Typed<R>> {
    /// The factor of a typed residual over `keys` (one per variable of `R::Variables`) with
    /// information `Ω` (column-major D×D).
    ///
    /// # Panics
    /// If `information` does not have `R::DIM²` entries (a programming error).
    pub fn typed(residual: R, keys: impl Into<Vec<Key>>, information: &[f64]) -> Self {
        Measured::new(Typed(residual), keys, information)
    }
}
