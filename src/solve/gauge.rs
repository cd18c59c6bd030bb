//! Gauge choice: a pose graph of relative measurements fixes nothing absolutely, so each
//! connected component needs one variable held fixed (unless it has a prior factor).

use crate::graph::{FactorGraph, Key, Values};

fn find(parent: &mut [usize], mut x: usize) -> usize {
    while parent[x] != x {
        parent[x] = parent[parent[x]];
        x = parent[x];
    }
    x
}

/// The gauge: returns `(variables held fixed, those added automatically, components)`.
/// `fixed` are kept; every component with neither a fixed variable nor a full-rank unary factor gets
/// its first variable of the largest dimension (in `values` order: a pose rather than a
/// landmark) fixed.
pub fn choose_gauge(
    graph: &FactorGraph,
    values: &Values,
    fixed: &[Key],
) -> (Vec<Key>, Vec<Key>, usize) {
    let n = values.len();
    let mut parent: Vec<usize> = (0..n).collect();
    let mut anchored = vec![false; n];
    for f in graph.factors() {
        let idx: Vec<usize> = f
            .keys()
            .iter()
            .filter_map(|k| values.index_of(*k))
            .collect();
        // A unary factor that constrains every direction of its variable anchors it (a
        // position-only prior leaves the heading free).
        if idx.len() == 1 && f.residual_dim() >= values.variables()[idx[0]].dim() {
            anchored[idx[0]] = true;
        }
        for w in idx.windows(2) {
            let (a, b) = (find(&mut parent, w[0]), find(&mut parent, w[1]));
            if a != b {
                parent[a] = b;
            }
        }
    }
    for k in fixed {
        if let Some(i) = values.index_of(*k) {
            anchored[i] = true;
        }
    }
    let mut root_anchored = vec![false; n];
    for (i, _) in anchored.iter().enumerate().filter(|(_, a)| **a) {
        let r = find(&mut parent, i);
        root_anchored[r] = true;
    }
    let mut all: Vec<Key> = fixed
        .iter()
        .copied()
        .filter(|k| values.contains(*k))
        .collect();
    let mut added = Vec::new();
    // Per component, the first variable of the largest dimension (a pose, not a landmark).
    let mut choice: Vec<Option<usize>> = vec![None; n];
    let mut order = Vec::new();
    for i in 0..n {
        let r = find(&mut parent, i);
        match choice[r] {
            None => {
                choice[r] = Some(i);
                order.push(r);
            }
            Some(c) if values.variables()[i].dim() > values.variables()[c].dim() => {
                choice[r] = Some(i)
            }
            _ => {}
        }
    }
    let components = order.len();
    for r in order {
        if !root_anchored[r] {
            let k = values.keys()[choice[r].expect("every root has a choice")];
            all.push(k);
            added.push(k);
        }
    }
    (all, added, components)
}
