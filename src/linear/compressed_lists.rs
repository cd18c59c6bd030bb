//! A list of indices per node, all in one buffer (compressed sparse rows): built by counting
//! the `(node, item)` pairs, then placing them, so that no list is allocated on its own. The
//! block graph's adjacency is built this way; with a `Vec` per node it took one allocation
//! per variable and a reallocation at every doubling.

/// The lists of `0..nodes`: list `v` is `items[starts[v]..starts[v + 1]]`.
pub(super) struct CompressedLists {
    starts: Vec<usize>,
    items: Vec<usize>,
}

impl CompressedLists {
    /// List `node` holds the `item` of every pair `(node, item)` of `pairs`, in their order.
    pub(super) fn from_pairs(nodes: usize, pairs: &[(usize, usize)]) -> Self {
        let mut starts = vec![0usize; nodes + 1];
        for &(node, _) in pairs {
            starts[node + 1] += 1;
        }
        for v in 0..nodes {
            starts[v + 1] += starts[v];
        }
        let mut next = starts[..nodes].to_vec();
        let mut items = vec![0; pairs.len()];
        for &(node, item) in pairs {
            items[next[node]] = item;
            next[node] += 1;
        }
        Self { starts, items }
    }

    /// The `(node, item)` pairs of every list, list after list.
    pub(super) fn pairs(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        (0..self.len()).flat_map(move |v| self.list(v).iter().map(move |&i| (v, i)))
    }

    /// Sorts every list and removes its repeated items, compacting the buffer.
    pub(super) fn sort_and_dedup(&mut self) {
        let mut kept = 0;
        for v in 0..self.len() {
            // `starts[v + 1]` is still list v's old end: it is rewritten in the next round.
            let (start, end) = (self.starts[v], self.starts[v + 1]);
            self.starts[v] = kept;
            self.items[start..end].sort_unstable();
            // Each item moves down to `kept ≤ k`, unless it repeats the last one kept.
            for k in start..end {
                let item = self.items[k];
                if kept == self.starts[v] || self.items[kept - 1] != item {
                    self.items[kept] = item;
                    kept += 1;
                }
            }
        }
        *self
            .starts
            .last_mut()
            .expect("one start per node and an end") = kept;
        self.items.truncate(kept);
    }

    /// The number of nodes.
    pub(super) fn len(&self) -> usize {
        self.starts.len() - 1
    }

    /// List `node`.
    pub(super) fn list(&self, node: usize) -> &[usize] {
        &self.items[self.starts[node]..self.starts[node + 1]]
    }

    /// Where list `node` starts in the buffer: its `k`-th item is item `start(node) + k` of
    /// every array laid out like the buffer.
    pub(super) fn start(&self, node: usize) -> usize {
        self.starts[node]
    }

    /// The items of all lists, list after list.
    pub(super) fn items(&self) -> &[usize] {
        &self.items
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_keep_the_emitted_order_and_dedup_compacts_them() {
        let pairs = [(2, 7), (0, 5), (2, 1), (2, 7), (0, 5), (3, 4)];
        let mut lists = CompressedLists::from_pairs(4, &pairs);
        assert_eq!(lists.len(), 4);
        assert_eq!(lists.list(0), [5, 5]);
        assert_eq!(lists.list(1), [] as [usize; 0]);
        assert_eq!(lists.list(2), [7, 1, 7]);
        lists.sort_and_dedup();
        let all: Vec<&[usize]> = (0..4).map(|v| lists.list(v)).collect();
        assert_eq!(all, [&[5][..], &[], &[1, 7], &[4]]);
        assert_eq!(lists.items(), [5, 1, 7, 4]);
        assert_eq!((lists.start(2), lists.start(3)), (1, 3));
        let again: Vec<(usize, usize)> = lists.pairs().collect();
        assert_eq!(again, [(0, 5), (2, 1), (2, 7), (3, 4)]);
    }
}
