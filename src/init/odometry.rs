//! Odometry initialisation: `Xⱼ = Xᵢ · Zᵢⱼ` along a breadth-first spanning tree.

use std::collections::VecDeque;

use rustc_hash::FxHashMap as HashMap;

use super::RelativePose;
use crate::graph::{Key, Values, Variable};

/// The poses of a set of relative-pose edges, densely indexed, with their adjacency.
pub(super) struct PoseGraph {
    /// Keys in order of first appearance: those of `existing` first, then those of the edges.
    pub order: Vec<Key>,
    pub index: HashMap<Key, usize>,
    /// Per pose: `(neighbour, edge, whether the edge leaves this pose)`.
    adjacency: Vec<Vec<(usize, usize, bool)>>,
}

impl PoseGraph {
    pub fn new(edges: &[RelativePose], existing: &Values) -> Self {
        // Poses only: landmarks are not the initialisers' business (their values stay).
        let mut order: Vec<Key> = existing
            .iter()
            .filter(|(_, v)| matches!(v, Variable::Pose2(_) | Variable::Pose3(_)))
            .map(|(k, _)| k)
            .collect();
        let mut index: HashMap<Key, usize> =
            order.iter().enumerate().map(|(i, k)| (*k, i)).collect();
        let mut adjacency: Vec<Vec<(usize, usize, bool)>> = vec![Vec::new(); order.len()];
        for (k, e) in edges.iter().enumerate() {
            let [a, b] = [e.from, e.to].map(|key| {
                *index.entry(key).or_insert_with(|| {
                    order.push(key);
                    adjacency.push(Vec::new());
                    order.len() - 1
                })
            });
            adjacency[a].push((b, k, true));
            adjacency[b].push((a, k, false));
        }
        Self {
            order,
            index,
            adjacency,
        }
    }

    /// One root per connected component (dense indices): a key of `fixed` if the component
    /// has one, else its first key.
    pub fn roots(&self, fixed: &[Key]) -> Vec<usize> {
        let n = self.order.len();
        let mut component = vec![usize::MAX; n];
        let mut roots = Vec::new();
        for start in 0..n {
            if component[start] != usize::MAX {
                continue;
            }
            let c = roots.len();
            let mut queue = VecDeque::from([start]);
            component[start] = c;
            while let Some(u) = queue.pop_front() {
                for &(v, _, _) in &self.adjacency[u] {
                    if component[v] == usize::MAX {
                        component[v] = c;
                        queue.push_back(v);
                    }
                }
            }
            roots.push(start);
        }
        // A fixed key replaces its component's first key (the first fixed key of each).
        let mut replaced = vec![false; roots.len()];
        for key in fixed {
            if let Some(&i) = self.index.get(key)
                && !std::mem::replace(&mut replaced[component[i]], true)
            {
                roots[component[i]] = i;
            }
        }
        roots
    }
}

/// One root per connected component: a key of `fixed` if the component has one, else its
/// first key (in the order of `existing`, then of first appearance in `edges`).
pub fn component_roots(edges: &[RelativePose], existing: &Values, fixed: &[Key]) -> Vec<Key> {
    let graph = PoseGraph::new(edges, existing);
    graph
        .roots(fixed)
        .into_iter()
        .map(|r| graph.order[r])
        .collect()
}

fn compose(a: &Variable, z: &Variable, forward: bool) -> Variable {
    match (a, z) {
        (Variable::Pose2(a), Variable::Pose2(z)) => Variable::Pose2(if forward {
            a.compose(z)
        } else {
            a.compose(&z.inverse())
        }),
        (Variable::Pose3(a), Variable::Pose3(z)) => Variable::Pose3(if forward {
            a.compose(z)
        } else {
            a.compose(&z.inverse())
        }),
        _ => *a,
    }
}

fn identity_like(z: &Variable) -> Variable {
    match z {
        Variable::Pose3(_) => Variable::Pose3(crate::geometry::SE3::identity()),
        _ => Variable::Pose2(crate::geometry::SE2::identity()),
    }
}

/// Values for every key of `edges` (and of `existing`): each component's root keeps its value
/// in `existing` (or the identity), every other pose is composed from it along a
/// breadth-first spanning tree.
pub fn odometry_initialisation(edges: &[RelativePose], existing: &Values, fixed: &[Key]) -> Values {
    let graph = PoseGraph::new(edges, existing);
    let mut value: Vec<Option<Variable>> = vec![None; graph.order.len()];
    for r in graph.roots(fixed) {
        let root = graph.order[r];
        let fallback = edges
            .first()
            .map(|e| identity_like(&e.measurement))
            .unwrap_or(Variable::Pose2(crate::geometry::SE2::identity()));
        value[r] = Some(existing.get(root).copied().unwrap_or(fallback));
        let mut queue = VecDeque::from([r]);
        while let Some(u) = queue.pop_front() {
            let xu = value[u].expect("visited");
            for &(v, k, forward) in &graph.adjacency[u] {
                if value[v].is_none() {
                    value[v] = Some(compose(&xu, &edges[k].measurement, forward));
                    queue.push_back(v);
                }
            }
        }
    }
    let mut values = Values::new();
    for (k, v) in graph.order.iter().zip(value) {
        values.insert(*k, v.expect("every key is in a component"));
    }
    values
}

/// The sequential odometry chain: [`odometry_initialisation`] over the edges between
/// consecutive ids only (`|i − j| = 1`), so that no loop closure, true or false, enters the
/// start. The first pose of each chain (and every pose no sequential edge reaches) keeps its
/// value in `existing`.
pub fn chain_initialisation(edges: &[RelativePose], existing: &Values, fixed: &[Key]) -> Values {
    let sequential: Vec<RelativePose> = edges
        .iter()
        .filter(|e| e.is_sequential())
        .copied()
        .collect();
    odometry_initialisation(&sequential, existing, fixed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::SE2;

    #[test]
    fn composes_chain_backwards_edges_and_separate_components() {
        let z = SE2::new(1.0, 0.0, std::f64::consts::FRAC_PI_2);
        let rel = |a, b| RelativePose {
            from: Key(a),
            to: Key(b),
            measurement: Variable::Pose2(z),
            kappa: 1.0,
            tau: 1.0,
        };
        // 0 -> 1 -> 2, and 3 -> 2 given backwards; 10 -> 11 is its own component.
        let edges = [rel(0, 1), rel(1, 2), rel(3, 2), rel(10, 11)];
        let v = odometry_initialisation(&edges, &Values::new(), &[]);
        let p = |k| *v.get(Key(k)).unwrap().as_pose2().unwrap();
        assert!((p(2).t - nalgebra::Vector2::new(1.0, 1.0)).norm() < 1e-12);
        assert!((p(3).compose(&z).to_vector() - p(2).to_vector()).norm() < 1e-12);
        assert_eq!(p(10), SE2::identity());
        assert_eq!(
            component_roots(&edges, &Values::new(), &[Key(1)]),
            vec![Key(1), Key(10)]
        );
    }
}
