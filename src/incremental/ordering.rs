//! The elimination order of the part an update re-eliminates: approximate minimum degree on
//! the variable graph, with the constrained variables (those the new factors touch) moved last,
//! so that the next update, which usually touches them again, finds them at the root.

use crate::linear::amd_order;
use rustc_hash::{FxHashMap as HashMap, FxHashSet as HashSet};

/// Orders `vars`: AMD on the graph where every list in `cliques` (a factor's variables, an
/// orphan's separator) is a clique, then a stable partition that puts `constrained` last.
pub(super) fn constrained_order<'a>(
    vars: &[usize],
    cliques: impl Iterator<Item = &'a [usize]>,
    constrained: &HashSet<usize>,
) -> Vec<usize> {
    let m = vars.len();
    let by_degree: Vec<usize> = if m <= 2 {
        vars.to_vec()
    } else {
        let index: HashMap<usize, usize> = vars.iter().enumerate().map(|(i, &v)| (v, i)).collect();
        let mut neighbours: Vec<Vec<usize>> = vec![Vec::new(); m];
        for list in cliques {
            for &a in list {
                for &b in list {
                    if a != b {
                        neighbours[index[&a]].push(index[&b]);
                    }
                }
            }
        }
        for list in &mut neighbours {
            list.sort_unstable();
            list.dedup();
        }
        match amd_order(m, neighbours.iter().map(Vec::as_slice), |i| i) {
            Ok(perm) => perm.iter().map(|&i| vars[i]).collect(),
            // AMD only fails on an invalid pattern or integer overflow: keep the given order.
            Err(_) => vars.to_vec(),
        }
    };
    let (mut free, last): (Vec<usize>, Vec<usize>) = by_degree
        .into_iter()
        .partition(|v| !constrained.contains(v));
    free.extend(last);
    free
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constrained_variables_come_last_and_every_variable_once() {
        // A chain 0-1-2-3-4 with a loop 0-4.
        let edges: Vec<Vec<usize>> =
            vec![vec![0, 1], vec![1, 2], vec![2, 3], vec![3, 4], vec![4, 0]];
        let constrained: HashSet<usize> = [0, 4].into_iter().collect();
        let order = constrained_order(
            &[0, 1, 2, 3, 4],
            edges.iter().map(|e| e.as_slice()),
            &constrained,
        );
        let mut sorted = order.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, vec![0, 1, 2, 3, 4]);
        let tail: HashSet<usize> = order[3..].iter().copied().collect();
        assert_eq!(tail, constrained);
    }
}
