//! Marginal covariances of the estimate: `Σ = H⁻¹` blocks at the given values (normally the
//! optimum), with `H = Σ JᵀΩJ` and the gauge the solver uses.
//!
//! **Convention, once for the whole library**: a covariance is over the variable's tangent
//! perturbation on the right, `x ⊞ δ = x · Exp(δ)`; for a `Pose2` `δ = [x, y, θ]` is in the
//! pose's own (body) frame, for a `Pose3` `δ = [ρ, φ]` (translation then rotation, body
//! frame), for points `δ` is the world-frame displacement. [`Marginals::pose2_world`] turns a
//! `Pose2` covariance into world `(x, y, θ)`: `J Σ Jᵀ` with `J = blockdiag(R(θ), 1)`. Fixed
//! variables have none; directions pinned by a partial gauge have zero variance.
//!
//! ```
//! use nalgebra::Matrix3;
//! use tether::factors::{BetweenSE2, PriorSE2, ResidualConvention};
//! use tether::geometry::SE2;
//! use tether::graph::{FactorGraph, Key, Values, Variable};
//! use tether::solve::Marginals;
//!
//! let mut graph = FactorGraph::new();
//! let info = Matrix3::identity() * 100.0; // σ = 0.1 on each coordinate
//! graph.add(PriorSE2::new(Key(0), SE2::identity(), info, ResidualConvention::G2o)).unwrap();
//! graph.add(BetweenSE2::new(Key(0), Key(1), SE2::new(1.0, 0.0, 0.0), info, ResidualConvention::G2o)).unwrap();
//! let mut values = Values::new();
//! values.insert(Key(0), Variable::Pose2(SE2::identity()));
//! values.insert(Key(1), Variable::Pose2(SE2::new(1.0, 0.0, 0.0)));
//! let marginals = Marginals::new(&graph, &values, &[]).unwrap();
//! let p0 = marginals.pose2(Key(0)).unwrap();
//! assert!((p0[(0, 0)] - 0.01).abs() < 1e-12);
//! // Two poses jointly: 6 × 6, their cross-covariance off the diagonal.
//! let joint = marginals.joint(&[Key(0), Key(1)]).unwrap();
//! assert_eq!(joint.shape(), (6, 6));
//! assert!((joint[(0, 3)] - p0[(0, 0)]).abs() < 1e-12);
//! ```

use nalgebra::{DMatrix, Matrix2, Matrix3, Matrix6};

use super::Gauge;
use super::error::SolveError;
use super::gauge::{GaugeChoice, choose_gauge};
use super::workspace::Workspace;
use crate::graph::{FactorGraph, Key, Values, Variable, VariableKind};
use crate::linear::SelectedInverse;

/// `H` factored once at some values, answering any variable's or set of variables' marginal.
pub struct Marginals {
    inverse: SelectedInverse,
    gauge: GaugeChoice,
    keys: Vec<Key>,
    kinds: Vec<VariableKind>,
    poses2: Vec<Option<crate::geometry::SE2>>,
    index: std::collections::HashMap<Key, usize>,
}

impl Marginals {
    /// Linearises `graph` at `values`, factors `H` (fixed variables and the automatic gauge
    /// removed) and computes its selected inverse.
    pub fn new(graph: &FactorGraph, values: &Values, fixed: &[Key]) -> Result<Self, SolveError> {
        let gauge = choose_gauge(graph, values, fixed, &Gauge::Auto);
        let mut ws = Workspace::new(graph, values, &gauge, &[])?;
        ws.linearize(graph, values.variables())?;
        ws.assemble(graph, false)?;
        let inverse = SelectedInverse::new(&ws.normal)?;
        Ok(Self {
            inverse,
            gauge,
            keys: values.keys().to_vec(),
            kinds: values.variables().iter().map(Variable::kind).collect(),
            poses2: values
                .variables()
                .iter()
                .map(|v| v.as_pose2().copied())
                .collect(),
            index: values
                .keys()
                .iter()
                .enumerate()
                .map(|(i, k)| (*k, i))
                .collect(),
        })
    }

    fn dense_index(&self, key: Key) -> Result<usize, SolveError> {
        let v = *self.index.get(&key).ok_or(SolveError::MissingVariable {
            factor: 0,
            kind: "marginal",
            key,
        })?;
        if self.gauge.fixed.contains(&key) {
            return Err(SolveError::FixedVariable { key });
        }
        Ok(v)
    }

    /// Zeroes the rows and columns of pinned directions, `first` being the offset of `key`.
    fn clear_pinned(&self, m: &mut DMatrix<f64>, key: Key, first: usize) {
        for p in self.gauge.pinned.iter().filter(|p| p.key == key) {
            for &d in &p.directions {
                m.row_mut(first + d).fill(0.0);
                m.column_mut(first + d).fill(0.0);
            }
        }
    }

    /// The covariance of `key` in its tangent coordinates (module docs).
    pub fn covariance(&self, key: Key) -> Result<DMatrix<f64>, SolveError> {
        let mut m = self.inverse.block(self.dense_index(key)?)?;
        self.clear_pinned(&mut m, key, 0);
        Ok(m)
    }

    /// The joint covariance of `keys`, stacked in their order (e.g. two poses of a loop-closure
    /// candidate, to gate it by its Mahalanobis distance).
    pub fn joint(&self, keys: &[Key]) -> Result<DMatrix<f64>, SolveError> {
        let vars = keys
            .iter()
            .map(|&k| self.dense_index(k))
            .collect::<Result<Vec<_>, _>>()?;
        let mut m = self.inverse.joint(&vars)?;
        let mut first = 0;
        for (&k, &v) in keys.iter().zip(&vars) {
            self.clear_pinned(&mut m, k, first);
            first += self.kinds[v].dim();
        }
        Ok(m)
    }

    fn typed<const D: usize>(
        &self,
        key: Key,
        kind: VariableKind,
    ) -> Result<nalgebra::SMatrix<f64, D, D>, SolveError> {
        let v = self.dense_index(key)?;
        if self.kinds[v] != kind {
            return Err(SolveError::WrongKind {
                key,
                expected: kind,
                found: self.kinds[v],
            });
        }
        Ok(self.covariance(key)?.fixed_view::<D, D>(0, 0).into_owned())
    }

    /// A `Pose2`'s covariance over `[x, y, θ]` in its body frame.
    pub fn pose2(&self, key: Key) -> Result<Matrix3<f64>, SolveError> {
        self.typed::<3>(key, VariableKind::Pose2)
    }

    /// A `Pose2`'s covariance over world `(x, y, θ)`: `J Σ Jᵀ`, `J = blockdiag(R(θ), 1)`.
    pub fn pose2_world(&self, key: Key) -> Result<Matrix3<f64>, SolveError> {
        let sigma = self.pose2(key)?;
        let pose = self.poses2[self.index[&key]].expect("a Pose2 has its value");
        let j = pose.coordinates_jacobian();
        Ok(j * sigma * j.transpose())
    }

    /// A `Pose3`'s covariance over `[ρ, φ]` in its body frame.
    pub fn pose3(&self, key: Key) -> Result<Matrix6<f64>, SolveError> {
        self.typed::<6>(key, VariableKind::Pose3)
    }

    /// A `Point2`'s covariance (world frame).
    pub fn point2(&self, key: Key) -> Result<Matrix2<f64>, SolveError> {
        self.typed::<2>(key, VariableKind::Point2)
    }

    /// A `Point3`'s covariance (world frame).
    pub fn point3(&self, key: Key) -> Result<Matrix3<f64>, SolveError> {
        self.typed::<3>(key, VariableKind::Point3)
    }

    /// The variables, in the order of the values the marginals were computed at.
    pub fn keys(&self) -> &[Key] {
        &self.keys
    }
}

/// The marginal covariances of `keys` at `values` (see [`Marginals`]; one factorisation).
pub fn marginal_covariances(
    graph: &FactorGraph,
    values: &Values,
    fixed: &[Key],
    keys: &[Key],
) -> Result<Vec<DMatrix<f64>>, SolveError> {
    let marginals = Marginals::new(graph, values, fixed)?;
    keys.iter().map(|&k| marginals.covariance(k)).collect()
}
