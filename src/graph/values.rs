//! Typed storage of the variables of a problem, addressed by [`Key`].

use rustc_hash::FxHashMap as HashMap;

use nalgebra::{Vector2, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::geometry::{SE2, SE3};

pub use super::key::Key;

/// What a variable is; decides its tangent dimension.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum VariableKind {
    /// An SE(2) pose (tangent `[x, y, θ]`).
    Pose2,
    /// An SE(3) pose (tangent `[ρ, φ]`).
    Pose3,
    /// A 2D point.
    Point2,
    /// A 3D point.
    Point3,
    /// A vector of this many coordinates (1 to [`MAX_VECTOR_DIM`]): a user's bias, scale,
    /// time offset or calibration.
    Vector(usize),
}

impl VariableKind {
    /// Dimension of the tangent space (the variable's block size in the linear system).
    pub fn dim(self) -> usize {
        match self {
            VariableKind::Pose2 => 3,
            VariableKind::Pose3 => 6,
            VariableKind::Point2 => 2,
            VariableKind::Point3 => 3,
            VariableKind::Vector(n) => n,
        }
    }
}

/// The most coordinates a [`Variable::Vector`] holds: enough for an IMU's accelerometer and gyro
/// biases, a sensor's 6-dof extrinsic offset or a camera's intrinsics, and no larger than a
/// `Pose3`, so that every [`Variable`] stays `Copy` at the size it had.
pub const MAX_VECTOR_DIM: usize = 6;

/// The value of a [`Variable::Vector`]: 1 to [`MAX_VECTOR_DIM`] coordinates, retracted by
/// addition.
///
/// ```
/// use tether::graph::{Variable, VectorValue};
///
/// let bias = Variable::Vector(VectorValue::new(&[0.01, -0.02]).unwrap());
/// assert_eq!(bias.dim(), 2);
/// let moved = bias.retract(&[0.5, 0.5]);
/// assert_eq!(moved.as_vector().unwrap(), &[0.51, 0.48][..]);
/// assert!(VectorValue::new(&[0.0; 7]).is_none());
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "Vec<f64>", into = "Vec<f64>")]
pub struct VectorValue {
    dim: usize,
    data: [f64; MAX_VECTOR_DIM],
}

impl VectorValue {
    /// The vector of `coordinates`; `None` unless it has 1 to [`MAX_VECTOR_DIM`] of them.
    pub fn new(coordinates: &[f64]) -> Option<Self> {
        if coordinates.is_empty() || coordinates.len() > MAX_VECTOR_DIM {
            return None;
        }
        let mut data = [0.0; MAX_VECTOR_DIM];
        data[..coordinates.len()].copy_from_slice(coordinates);
        Some(Self {
            dim: coordinates.len(),
            data,
        })
    }

    /// The coordinates.
    pub fn as_slice(&self) -> &[f64] {
        &self.data[..self.dim]
    }
}

impl TryFrom<Vec<f64>> for VectorValue {
    type Error = String;
    fn try_from(coordinates: Vec<f64>) -> Result<Self, String> {
        VectorValue::new(&coordinates).ok_or_else(|| {
            format!(
                "expected 1 to {MAX_VECTOR_DIM} coordinates, found {}",
                coordinates.len()
            )
        })
    }
}

impl From<VectorValue> for Vec<f64> {
    fn from(v: VectorValue) -> Self {
        v.as_slice().to_vec()
    }
}

/// One variable's value.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Variable {
    /// An SE(2) pose.
    Pose2(SE2),
    /// An SE(3) pose.
    Pose3(SE3),
    /// A 2D point.
    Point2(Vector2<f64>),
    /// A 3D point.
    Point3(Vector3<f64>),
    /// A vector of 1 to [`MAX_VECTOR_DIM`] coordinates (a user's bias or calibration).
    Vector(VectorValue),
}

impl Variable {
    /// What the variable is.
    pub fn kind(&self) -> VariableKind {
        match self {
            Variable::Pose2(_) => VariableKind::Pose2,
            Variable::Pose3(_) => VariableKind::Pose3,
            Variable::Point2(_) => VariableKind::Point2,
            Variable::Point3(_) => VariableKind::Point3,
            Variable::Vector(v) => VariableKind::Vector(v.dim),
        }
    }

    /// Its tangent dimension.
    pub fn dim(&self) -> usize {
        self.kind().dim()
    }

    /// `x ⊞ δ`: `x · Exp(δ)` for poses, `x + δ` for points and vectors. `delta.len()` must be
    /// `self.dim()`.
    pub fn retract(&self, delta: &[f64]) -> Variable {
        match self {
            Variable::Pose2(p) => Variable::Pose2(p.retract(&Vector3::from_column_slice(delta))),
            Variable::Pose3(p) => Variable::Pose3(p.retract(&Vector6::from_column_slice(delta))),
            Variable::Point2(p) => Variable::Point2(p + Vector2::from_column_slice(delta)),
            Variable::Point3(p) => Variable::Point3(p + Vector3::from_column_slice(delta)),
            Variable::Vector(v) => {
                let mut moved = *v;
                for (x, d) in moved.data[..v.dim].iter_mut().zip(delta) {
                    *x += d;
                }
                Variable::Vector(moved)
            }
        }
    }

    /// `other ⊟ self`: the tangent vector `δ` with `self ⊞ δ = other` (`Log(x⁻¹ y)` for poses,
    /// `y − x` for points); `None` when the two are of different kinds.
    pub fn local(&self, other: &Variable) -> Option<Vec<f64>> {
        Some(match (self, other) {
            (Variable::Pose2(x), Variable::Pose2(y)) => x.between(y).log().as_slice().to_vec(),
            (Variable::Pose3(x), Variable::Pose3(y)) => x.between(y).log().as_slice().to_vec(),
            (Variable::Point2(x), Variable::Point2(y)) => (y - x).as_slice().to_vec(),
            (Variable::Point3(x), Variable::Point3(y)) => (y - x).as_slice().to_vec(),
            (Variable::Vector(x), Variable::Vector(y)) if x.dim == y.dim => x
                .as_slice()
                .iter()
                .zip(y.as_slice())
                .map(|(a, b)| b - a)
                .collect(),
            _ => return None,
        })
    }

    /// The pose, if this is a `Pose2`.
    pub fn as_pose2(&self) -> Option<&SE2> {
        if let Variable::Pose2(p) = self {
            Some(p)
        } else {
            None
        }
    }

    /// The pose, if this is a `Pose3`.
    pub fn as_pose3(&self) -> Option<&SE3> {
        if let Variable::Pose3(p) = self {
            Some(p)
        } else {
            None
        }
    }

    /// The point, if this is a `Point2`.
    pub fn as_point2(&self) -> Option<&Vector2<f64>> {
        if let Variable::Point2(p) = self {
            Some(p)
        } else {
            None
        }
    }

    /// The point, if this is a `Point3`.
    pub fn as_point3(&self) -> Option<&Vector3<f64>> {
        if let Variable::Point3(p) = self {
            Some(p)
        } else {
            None
        }
    }

    /// The coordinates, if this is a `Vector`.
    pub fn as_vector(&self) -> Option<&[f64]> {
        if let Variable::Vector(v) = self {
            Some(v.as_slice())
        } else {
            None
        }
    }
}

/// The values of all variables, in insertion order, with O(1) lookup by key.
#[derive(Clone, Debug, Default)]
pub struct Values {
    keys: Vec<Key>,
    variables: Vec<Variable>,
    index: HashMap<Key, usize>,
}

impl Values {
    /// No values.
    pub fn new() -> Self {
        Self::default()
    }

    /// Inserts or replaces the value of `key`; returns its dense index.
    pub fn insert(&mut self, key: Key, value: Variable) -> usize {
        if let Some(&i) = self.index.get(&key) {
            self.variables[i] = value;
            return i;
        }
        let i = self.keys.len();
        self.keys.push(key);
        self.variables.push(value);
        self.index.insert(key, i);
        i
    }

    /// Removes `key`'s value; returns it. The dense indices of later variables drop by one.
    pub fn remove(&mut self, key: Key) -> Option<Variable> {
        let i = self.index.remove(&key)?;
        self.keys.remove(i);
        let value = self.variables.remove(i);
        for k in &self.keys[i..] {
            *self.index.get_mut(k).expect("every key is indexed") -= 1;
        }
        Some(value)
    }

    /// Number of variables.
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// Whether there is no variable.
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// Whether `key` has a value.
    pub fn contains(&self, key: Key) -> bool {
        self.index.contains_key(&key)
    }

    /// Dense index of `key` (stable while no variable is removed).
    pub fn index_of(&self, key: Key) -> Option<usize> {
        self.index.get(&key).copied()
    }

    /// The value of `key`.
    pub fn get(&self, key: Key) -> Option<&Variable> {
        self.index_of(key).map(|i| &self.variables[i])
    }

    /// The keys, in insertion order (the dense indices).
    pub fn keys(&self) -> &[Key] {
        &self.keys
    }

    /// All values, indexed by dense index.
    pub fn variables(&self) -> &[Variable] {
        &self.variables
    }

    /// All values, mutable, indexed by dense index.
    pub fn variables_mut(&mut self) -> &mut [Variable] {
        &mut self.variables
    }

    /// `(key, value)` pairs in insertion order.
    pub fn iter(&self) -> impl Iterator<Item = (Key, &Variable)> {
        self.keys.iter().copied().zip(self.variables.iter())
    }

    /// The SE(2) pose at `key`.
    ///
    /// ```
    /// use tether::geometry::SE2;
    /// use tether::graph::{Key, ValueError, Values, Variable, VariableKind};
    ///
    /// let x1 = Key::symbol('x', 1).unwrap();
    /// let mut values = Values::new();
    /// values.insert(x1, Variable::Pose2(SE2::new(1.0, 2.0, 0.5)));
    /// assert_eq!(values.pose2(x1).unwrap().theta, 0.5);
    /// assert!(matches!(values.pose3(x1), Err(ValueError::WrongKind { found: VariableKind::Pose2, .. })));
    /// assert_eq!(values.point2(Key(7)).unwrap_err().to_string(), "variable 7 has no value");
    /// ```
    pub fn pose2(&self, key: Key) -> Result<&SE2, ValueError> {
        self.typed(key, VariableKind::Pose2, Variable::as_pose2)
    }

    /// The SE(3) pose at `key` (see [`pose2`](Self::pose2)).
    pub fn pose3(&self, key: Key) -> Result<&SE3, ValueError> {
        self.typed(key, VariableKind::Pose3, Variable::as_pose3)
    }

    /// The 2D point at `key` (see [`pose2`](Self::pose2)).
    pub fn point2(&self, key: Key) -> Result<&Vector2<f64>, ValueError> {
        self.typed(key, VariableKind::Point2, Variable::as_point2)
    }

    /// The 3D point at `key` (see [`pose2`](Self::pose2)).
    pub fn point3(&self, key: Key) -> Result<&Vector3<f64>, ValueError> {
        self.typed(key, VariableKind::Point3, Variable::as_point3)
    }

    /// The variable at `key` as `expected`, by `extract`.
    fn typed<'a, T: ?Sized>(
        &'a self,
        key: Key,
        expected: VariableKind,
        extract: fn(&'a Variable) -> Option<&'a T>,
    ) -> Result<&'a T, ValueError> {
        let value = self.get(key).ok_or(ValueError::Missing(key))?;
        extract(value).ok_or(ValueError::WrongKind {
            key,
            expected,
            found: value.kind(),
        })
    }
}

/// Why a typed accessor of [`Values`] has no answer.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ValueError {
    /// No variable has this key.
    #[error("variable {0} has no value")]
    Missing(Key),
    /// The variable is of another kind.
    #[error("variable {key} is a {found:?}, not a {expected:?}")]
    WrongKind {
        /// The variable.
        key: Key,
        /// The kind asked for.
        expected: VariableKind,
        /// The kind it is.
        found: VariableKind,
    },
}
