//! Gauge choice: relative measurements are unchanged when the whole graph moves rigidly, so
//! each connected component keeps the directions of that motion its unary factors (priors, GPS
//! fixes, …) leave free, and the solver must hold exactly those directions.
//!
//! The test, per component of planar (`Pose2`, `Point2`) or spatial (`Pose3`, `Point3`)
//! variables: move the component by `T(ξ) = C Exp(ξ) C⁻¹` (a rigid motion about the position
//! `c` of the component's first pose) and collect the unary factors' response
//! `M = Σ_f A_fᵀ Ω_f A_f`, `A_f = J_f G_v`, where `J_f` is the factor's Jacobian and
//! `G_v = ∂(x_v ⊟ T(ξ) x_v)/∂ξ` maps the motion into its variable's tangent. The eigenvectors of
//! `M` with eigenvalue at most `1e-9 λ_max(M)` span the free directions `N`:
//! - none free: the priors anchor the component, nothing is fixed;
//! - all free (no unary factor): the component's first variable of the largest dimension is
//!   held fixed, as g2o and GTSAM users expect;
//! - some free (e.g. position-only priors on a single pose leave the rotation about it): as
//!   many tangent coordinates of the first variable with a prior (of the largest dimension) as
//!   there are free directions are *pinned* (held at a zero step), chosen where `G_v N` has a
//!   well-conditioned row subset.
//!
//! Factors on two or more variables are taken to be relative measurements (invariant under
//! the motion); a factor that is not should be used with [`Gauge::None`] or [`Gauge::Fixed`].

use serde::{Deserialize, Serialize};

use nalgebra::{DMatrix, Vector3, Vector6};

use crate::geometry::{SE2, SE3};
use crate::graph::{FactorGraph, Key, Values, Variable};

/// How the solver removes the gauge freedom of the graph.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Gauge {
    /// Per component, hold exactly the directions its unary factors leave free (module docs).
    #[default]
    Auto,
    /// Hold nothing beyond the fixed variables: a free direction makes `H` singular.
    None,
    /// Hold these variables fixed (in addition to the fixed variables), nothing else.
    Fixed(Vec<Key>),
}

/// Tangent coordinates of one variable held at a zero step, for a component whose unary
/// factors anchor only some directions of its rigid motion.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PinnedDirections {
    /// The variable whose coordinates are pinned.
    pub key: Key,
    /// Indices into its tangent vector (e.g. `2` = θ of a `Pose2`).
    pub directions: Vec<usize>,
    /// How many directions the component's motion has (3 planar, 6 spatial).
    pub motion_dim: usize,
    /// How many unary factors the component has.
    pub unary_factors: usize,
}

/// What the gauge holds fixed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GaugeChoice {
    /// Every variable held fixed: the given ones and those the gauge added.
    pub fixed: Vec<Key>,
    /// The variables the gauge added (one per unanchored component, or [`Gauge::Fixed`]'s).
    pub added: Vec<Key>,
    /// Components whose unary factors leave some directions free: what was pinned.
    pub pinned: Vec<PinnedDirections>,
    /// Number of connected components.
    pub components: usize,
}

impl GaugeChoice {
    /// One line per component that has priors that do not anchor it, for the user to read.
    pub fn warnings(&self) -> Vec<String> {
        self.pinned
            .iter()
            .map(|p| {
                format!(
                    "the {} unary factor(s) of the component of variable {} leave {} of its {} \
                     rigid-motion directions free: pinned tangent coordinate(s) {:?} of variable {}",
                    p.unary_factors,
                    p.key,
                    p.directions.len(),
                    p.motion_dim,
                    p.directions,
                    p.key
                )
            })
            .collect()
    }
}

fn find(parent: &mut [usize], mut x: usize) -> usize {
    while parent[x] != x {
        parent[x] = parent[parent[x]];
        x = parent[x];
    }
    x
}

/// A rigid motion of the whole graph.
#[derive(Clone, Copy)]
enum Motion {
    Planar(SE2),
    Spatial(SE3),
}

impl Motion {
    fn dim(self) -> usize {
        match self {
            Motion::Planar(_) => 3,
            Motion::Spatial(_) => 6,
        }
    }

    /// `C Exp(ξ) C⁻¹` with `C` the translation to `centre` (the identity motion's kind).
    fn about(self, xi: &[f64]) -> Motion {
        match self {
            Motion::Planar(c) => Motion::Planar(
                c.compose(&SE2::exp(&Vector3::from_column_slice(xi)))
                    .compose(&c.inverse()),
            ),
            Motion::Spatial(c) => Motion::Spatial(
                c.compose(&SE3::exp(&Vector6::from_column_slice(xi)))
                    .compose(&c.inverse()),
            ),
        }
    }

    /// `T · x`; `None` for a variable of the other dimension or a user type.
    fn apply(self, x: &Variable) -> Option<Variable> {
        Some(match (self, x) {
            (Motion::Planar(t), Variable::Pose2(p)) => Variable::Pose2(t.compose(p)),
            (Motion::Planar(t), Variable::Point2(p)) => Variable::Point2(t.act(p)),
            (Motion::Spatial(t), Variable::Pose3(p)) => Variable::Pose3(t.compose(p)),
            (Motion::Spatial(t), Variable::Point3(p)) => Variable::Point3(t.act(p)),
            _ => return None,
        })
    }
}

/// The identity motion centred on `x`'s position, if `x` is a planar or spatial variable.
fn motion_centred_on(x: &Variable) -> Option<Motion> {
    Some(match x {
        Variable::Pose2(p) => Motion::Planar(SE2 { t: p.t, theta: 0.0 }),
        Variable::Point2(p) => Motion::Planar(SE2 { t: *p, theta: 0.0 }),
        Variable::Pose3(p) => Motion::Spatial(SE3::new(Default::default(), p.translation)),
        Variable::Point3(p) => Motion::Spatial(SE3::new(Default::default(), *p)),
        // A vector (a bias, a calibration) does not move with the world frame.
        Variable::Vector(_) => return None,
    })
}

/// `G = ∂(x ⊟ T(ξ) x)/∂ξ` at `ξ = 0` (dim(x) × dim(motion)), by central differences on
/// group elements near the identity.
fn motion_in_tangent(x: &Variable, centre: Motion) -> Option<DMatrix<f64>> {
    const H: f64 = 1e-6;
    let (n, m) = (x.dim(), centre.dim());
    let mut g = DMatrix::zeros(n, m);
    let mut xi = vec![0.0; m];
    for k in 0..m {
        xi[k] = H;
        let plus = x.local(&centre.about(&xi).apply(x)?)?;
        xi[k] = -H;
        let minus = x.local(&centre.about(&xi).apply(x)?)?;
        xi[k] = 0.0;
        for row in 0..n {
            g[(row, k)] = (plus[row] - minus[row]) / (2.0 * H);
        }
    }
    Some(g)
}

/// `k` rows of `b` (n × k, full column rank) whose square submatrix is well conditioned:
/// greedy pivoting on the rows' norms after projecting out the rows already chosen.
fn well_conditioned_rows(b: &DMatrix<f64>) -> Vec<usize> {
    let k = b.ncols();
    let mut rows: Vec<nalgebra::DVector<f64>> =
        (0..b.nrows()).map(|i| b.row(i).transpose()).collect();
    let mut chosen = Vec::with_capacity(k);
    for _ in 0..k {
        let Some(best) = (0..rows.len())
            .filter(|i| !chosen.contains(i))
            .max_by(|&a, &c| rows[a].norm().total_cmp(&rows[c].norm()))
        else {
            break;
        };
        let pivot = rows[best].normalize();
        for row in rows.iter_mut() {
            let along = row.dot(&pivot);
            *row -= along * &pivot;
        }
        chosen.push(best);
    }
    chosen.sort_unstable();
    chosen
}

/// The gauge for `graph` at `values`, with the variables `fixed` held (see the module docs).
pub fn choose_gauge(
    graph: &FactorGraph,
    values: &Values,
    fixed: &[Key],
    gauge: &Gauge,
) -> GaugeChoice {
    let components = Components::of(graph, values);
    let mut choice = GaugeChoice {
        fixed: fixed
            .iter()
            .copied()
            .filter(|k| values.contains(*k))
            .collect(),
        components: components.members.len(),
        ..GaugeChoice::default()
    };
    match gauge {
        Gauge::None => return choice,
        Gauge::Fixed(keys) => {
            for k in keys.iter().filter(|k| values.contains(**k)) {
                if !choice.fixed.contains(k) {
                    choice.fixed.push(*k);
                    choice.added.push(*k);
                }
            }
            return choice;
        }
        Gauge::Auto => {}
    }
    let is_fixed: Vec<bool> = values.keys().iter().map(|k| fixed.contains(k)).collect();
    let factors: Vec<_> = graph.factors().collect();
    for vars in &components.members {
        if !vars.iter().any(|&v| is_fixed[v]) {
            anchor_component(vars, &components.unary, &factors, values, &mut choice);
        }
    }
    choice
}

/// The connected components of the graph's variables, through the factors that are not
/// switched off ([`crate::graph::RobustKernel::switches_off`]: they are not in the system).
struct Components {
    /// Each component's variables, components in order of their first variable.
    members: Vec<Vec<usize>>,
    /// Per variable, its unary factors (indices in graph order).
    unary: Vec<Vec<usize>>,
}

impl Components {
    fn of(graph: &FactorGraph, values: &Values) -> Self {
        let n = values.len();
        let mut parent: Vec<usize> = (0..n).collect();
        let mut unary: Vec<Vec<usize>> = vec![Vec::new(); n];
        let kernels = graph.robust_kernels();
        for ((f_index, f), kernel) in graph.factors().enumerate().zip(kernels) {
            if kernel.is_some_and(|k| k.switches_off()) {
                continue;
            }
            // Each variable of the factor joined with the one before it (no list per factor).
            let mut previous = None;
            for i in f.keys().iter().filter_map(|k| values.index_of(*k)) {
                if let Some(p) = previous {
                    let (a, b) = (find(&mut parent, p), find(&mut parent, i));
                    if a != b {
                        parent[a] = b;
                    }
                } else if f.keys().len() == 1 {
                    unary[i].push(f_index);
                }
                previous = Some(i);
            }
        }
        let mut members: Vec<Vec<usize>> = vec![Vec::new(); n];
        let mut roots = Vec::new();
        for i in 0..n {
            let r = find(&mut parent, i);
            if members[r].is_empty() {
                roots.push(r);
            }
            members[r].push(i);
        }
        let members = roots
            .into_iter()
            .map(|r| std::mem::take(&mut members[r]))
            .collect();
        Self { members, unary }
    }
}

/// Anchors one component without a fixed variable: holds a variable (the first of the
/// largest dimension: a pose, not a landmark) when no prior anchors it, pins the directions
/// its priors leave free, or nothing when they constrain it fully.
fn anchor_component(
    vars: &[usize],
    unary: &[Vec<usize>],
    factors: &[&dyn crate::graph::Factor],
    values: &Values,
    choice: &mut GaugeChoice,
) {
    // Only poses and points move with the world frame: the gauge is held on one of them,
    // and only their priors can anchor it (a prior on a bias anchors nothing).
    let moves = |v: usize| motion_centred_on(&values.variables()[v]).is_some();
    let holder = vars
        .iter()
        .copied()
        .filter(|&v| moves(v))
        .fold(None, |best: Option<usize>, v| match best {
            Some(b) if values.variables()[v].dim() <= values.variables()[b].dim() => Some(b),
            _ => Some(v),
        });
    let Some(holder) = holder else {
        return;
    };
    let holder_key = values.keys()[holder];
    let unary_factors: Vec<usize> = vars
        .iter()
        .filter(|&&v| moves(v))
        .flat_map(|&v| unary[v].clone())
        .collect();
    if unary_factors.is_empty() {
        choice.fixed.push(holder_key);
        choice.added.push(holder_key);
        return;
    }
    // Where priors leave some directions free, they are pinned on a variable with a prior
    // (a single position prior leaves exactly its pose's heading free).
    let prior_holder = vars
        .iter()
        .copied()
        .filter(|&v| moves(v) && !unary[v].is_empty())
        .fold(None, |best: Option<usize>, v| match best {
            Some(b) if values.variables()[b].dim() >= values.variables()[v].dim() => Some(b),
            _ => Some(v),
        })
        .expect("the component has a unary factor");
    match free_directions(factors, &unary_factors, values, prior_holder) {
        Some(FreeDirections::None) => {}
        Some(FreeDirections::Some { holder_tangent }) => {
            let directions = well_conditioned_rows(&holder_tangent);
            choice.pinned.push(PinnedDirections {
                key: values.keys()[prior_holder],
                directions,
                motion_dim: motion_centred_on(&values.variables()[prior_holder])
                    .map_or(0, Motion::dim),
                unary_factors: unary_factors.len(),
            });
        }
        // Every direction free, or a component the rank test cannot describe (mixed
        // dimensions, a user type): hold the first variable unless a unary factor
        // constrains every direction of its own variable.
        Some(FreeDirections::All) | None => {
            let full_rank = unary_factors.iter().any(|&f| {
                let v = values
                    .index_of(factors[f].keys()[0])
                    .expect("unary key has a value");
                factors[f].residual_dim() >= values.variables()[v].dim()
            });
            if !full_rank {
                choice.fixed.push(holder_key);
                choice.added.push(holder_key);
            }
        }
    }
}

enum FreeDirections {
    None,
    All,
    /// `G_holder N`: the free directions in the holder's tangent coordinates.
    Some {
        holder_tangent: DMatrix<f64>,
    },
}

/// The rank test of the module docs; `None` when the component has variables the rigid
/// motion does not act on.
fn free_directions(
    factors: &[&dyn crate::graph::Factor],
    unary_factors: &[usize],
    values: &Values,
    holder: usize,
) -> Option<FreeDirections> {
    let centre = motion_centred_on(&values.variables()[holder])?;
    let m = centre.dim();
    let mut response = DMatrix::<f64>::zeros(m, m);
    for &f in unary_factors {
        let factor = factors[f];
        let v = values.index_of(factor.keys()[0])?;
        let x = values.variables()[v];
        let g = motion_in_tangent(&x, centre)?;
        let d = factor.residual_dim();
        let (mut r, mut j) = (vec![0.0; d], vec![0.0; d * x.dim()]);
        // A factor that cannot be evaluated is reported by the solver; here it anchors nothing.
        if factor.linearize(&[x], &mut r, &mut j).is_err() || j.iter().any(|v| !v.is_finite()) {
            continue;
        }
        let a = DMatrix::from_column_slice(d, x.dim(), &j) * g;
        let omega = DMatrix::from_column_slice(d, d, factor.information());
        response += a.transpose() * omega * &a;
    }
    let eigen = response.symmetric_eigen();
    let largest = eigen.eigenvalues.iter().fold(0.0f64, |a, &b| a.max(b));
    let free: Vec<usize> = (0..m)
        .filter(|&i| eigen.eigenvalues[i] <= 1e-9 * largest || largest <= 0.0)
        .collect();
    Some(match free.len() {
        0 => FreeDirections::None,
        k if k == m => FreeDirections::All,
        _ => {
            let basis =
                DMatrix::from_fn(m, free.len(), |row, c| eigen.eigenvectors[(row, free[c])]);
            let g = motion_in_tangent(&values.variables()[holder], centre)?;
            FreeDirections::Some {
                holder_tangent: g * basis,
            }
        }
    })
}
