//! Odometry initialisation: `Xⱼ = Xᵢ · Zᵢⱼ` along a breadth-first spanning tree.

use std::collections::{HashMap, VecDeque};

use super::RelativePose;
use crate::graph::{Key, Values, Variable};

/// Keys in order of first appearance: those of `existing` first, then those of the edges.
pub(super) fn ordered_keys(
    edges: &[RelativePose],
    existing: &Values,
) -> (Vec<Key>, HashMap<Key, usize>) {
    // Poses only: landmarks are not the initialisers' business (their values stay).
    let mut order: Vec<Key> = existing
        .iter()
        .filter(|(_, v)| matches!(v, Variable::Pose2(_) | Variable::Pose3(_)))
        .map(|(k, _)| k)
        .collect();
    let mut index: HashMap<Key, usize> = order.iter().enumerate().map(|(i, k)| (*k, i)).collect();
    for e in edges {
        for k in [e.from, e.to] {
            index.entry(k).or_insert_with(|| {
                order.push(k);
                order.len() - 1
            });
        }
    }
    (order, index)
}

fn adjacency(
    edges: &[RelativePose],
    index: &HashMap<Key, usize>,
    n: usize,
) -> Vec<Vec<(usize, usize, bool)>> {
    let mut adj = vec![Vec::new(); n];
    for (k, e) in edges.iter().enumerate() {
        let (a, b) = (index[&e.from], index[&e.to]);
        adj[a].push((b, k, true));
        adj[b].push((a, k, false));
    }
    adj
}

/// One root per connected component: a key of `fixed` if the component has one, else its
/// first key (in the order of `existing`, then of first appearance in `edges`).
pub fn component_roots(edges: &[RelativePose], existing: &Values, fixed: &[Key]) -> Vec<Key> {
    let (order, index) = ordered_keys(edges, existing);
    let adj = adjacency(edges, &index, order.len());
    let mut component = vec![usize::MAX; order.len()];
    let mut roots: Vec<Option<Key>> = Vec::new();
    for start in 0..order.len() {
        if component[start] != usize::MAX {
            continue;
        }
        let c = roots.len();
        roots.push(None);
        let mut queue = VecDeque::from([start]);
        component[start] = c;
        while let Some(u) = queue.pop_front() {
            for &(v, _, _) in &adj[u] {
                if component[v] == usize::MAX {
                    component[v] = c;
                    queue.push_back(v);
                }
            }
        }
        roots[c] = Some(
            fixed
                .iter()
                .copied()
                .find(|k| index.get(k).map(|&i| component[i] == c).unwrap_or(false))
                .unwrap_or(order[start]),
        );
    }
    roots.into_iter().flatten().collect()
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
    let (order, index) = ordered_keys(edges, existing);
    let adj = adjacency(edges, &index, order.len());
    let mut value: Vec<Option<Variable>> = vec![None; order.len()];
    for root in component_roots(edges, existing, fixed) {
        let r = index[&root];
        let fallback = edges
            .first()
            .map(|e| identity_like(&e.measurement))
            .unwrap_or(Variable::Pose2(crate::geometry::SE2::identity()));
        value[r] = Some(existing.get(root).copied().unwrap_or(fallback));
        let mut queue = VecDeque::from([r]);
        while let Some(u) = queue.pop_front() {
            let xu = value[u].expect("visited");
            for &(v, k, forward) in &adj[u] {
                if value[v].is_none() {
                    value[v] = Some(compose(&xu, &edges[k].measurement, forward));
                    queue.push_back(v);
                }
            }
        }
    }
    let mut values = Values::new();
    for (k, v) in order.iter().zip(value) {
        values.insert(*k, v.expect("every key is in a component"));
    }
    values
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
