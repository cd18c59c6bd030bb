//! A persistent map from landmark ids to values, shared copy-on-write between FastSLAM's
//! particles (Montemerlo et al. 2002, §4: "a balanced binary tree of landmark filters").
//!
//! The tree is a binary trie over the key's bits: a key `k < 2ᵈ` sits at depth `d`, reached by
//! its bits from the highest down. Nodes are reference-counted; cloning a tree copies one
//! pointer, and a change copies only the nodes on the changed key's path that other trees still
//! share (`Arc::make_mut`), so after resampling M particles hold M maps in
//! `O(N + M·K·log N)` nodes (K landmarks changed per step) instead of `M·N` landmarks.
//! With dense ids (`0..N`, as the filters assign them) `d = ⌈log₂ N⌉`.
//!
//! ```
//! # use tether::filter::LandmarkTree;
//! let mut a = LandmarkTree::new();
//! a.insert(3, "three");
//! let mut b = a.clone(); // shares every node
//! b.insert(5, "five");
//! assert_eq!(a.get(5), None);
//! assert_eq!(b.get(3), Some(&"three"));
//! assert_eq!(b.iter().map(|(k, _)| k).collect::<Vec<_>>(), vec![3, 5]);
//! ```

use std::collections::HashSet;
use std::sync::Arc;

#[derive(Clone, Debug)]
enum Node<T> {
    Leaf(T),
    Branch([Option<Arc<Node<T>>>; 2]),
}

/// A persistent map `usize → T` (module docs).
#[derive(Clone, Debug)]
pub struct LandmarkTree<T> {
    root: Option<Arc<Node<T>>>,
    /// Keys below `2^depth` fit; the root is a leaf when `depth` is 0.
    depth: u32,
    len: usize,
}

impl<T> Default for LandmarkTree<T> {
    fn default() -> Self {
        Self {
            root: None,
            depth: 0,
            len: 0,
        }
    }
}

impl<T: Clone> LandmarkTree<T> {
    /// An empty tree.
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of keys.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the tree holds no key.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    fn fits(&self, key: usize) -> bool {
        self.depth >= usize::BITS || key >> self.depth == 0
    }

    fn bit(key: usize, level: u32) -> usize {
        (key >> level) & 1
    }

    /// The value at `key`: `O(depth)`.
    pub fn get(&self, key: usize) -> Option<&T> {
        if !self.fits(key) {
            return None;
        }
        let mut node = self.root.as_deref()?;
        for level in (0..self.depth).rev() {
            match node {
                Node::Branch(children) => node = children[Self::bit(key, level)].as_deref()?,
                Node::Leaf(_) => unreachable!("leaves sit at level 0"),
            }
        }
        match node {
            Node::Leaf(v) => Some(v),
            Node::Branch(_) => unreachable!("level 0 holds leaves"),
        }
    }

    /// Whether `key` is present.
    pub fn contains(&self, key: usize) -> bool {
        self.get(key).is_some()
    }

    /// The value at `key`, mutable: the nodes on its path that other trees share are copied
    /// first, so no other tree sees the change.
    pub fn get_mut(&mut self, key: usize) -> Option<&mut T> {
        if !self.fits(key) {
            return None;
        }
        let mut slot = self.root.as_mut()?;
        for level in (0..self.depth).rev() {
            match Arc::make_mut(slot) {
                Node::Branch(children) => slot = children[Self::bit(key, level)].as_mut()?,
                Node::Leaf(_) => unreachable!("leaves sit at level 0"),
            }
        }
        match Arc::make_mut(slot) {
            Node::Leaf(v) => Some(v),
            Node::Branch(_) => unreachable!("level 0 holds leaves"),
        }
    }

    /// Sets `key` to `value`, returning the value it replaces.
    pub fn insert(&mut self, key: usize, value: T) -> Option<T> {
        while !self.fits(key) {
            if let Some(old) = self.root.take() {
                self.root = Some(Arc::new(Node::Branch([Some(old), None])));
            }
            self.depth += 1;
        }
        let mut slot = &mut self.root;
        for level in (0..self.depth).rev() {
            let node = slot.get_or_insert_with(|| Arc::new(Node::Branch([None, None])));
            match Arc::make_mut(node) {
                Node::Branch(children) => slot = &mut children[Self::bit(key, level)],
                Node::Leaf(_) => unreachable!("leaves sit at level 0"),
            }
        }
        let old = slot.replace(Arc::new(Node::Leaf(value)));
        let old = old.map(|leaf| match Arc::unwrap_or_clone(leaf) {
            Node::Leaf(v) => v,
            Node::Branch(_) => unreachable!("level 0 holds leaves"),
        });
        if old.is_none() {
            self.len += 1;
        }
        old
    }

    /// Takes `key` out, pruning the branches left empty; returns its value.
    pub fn remove(&mut self, key: usize) -> Option<T> {
        if !self.fits(key) || !self.contains(key) {
            return None;
        }
        let removed = Self::remove_below(&mut self.root, self.depth, key);
        self.len -= 1;
        Some(removed)
    }

    /// Removes `key` (known present) under `slot` at `level`; empties `slot` if nothing is left.
    fn remove_below(slot: &mut Option<Arc<Node<T>>>, level: u32, key: usize) -> T {
        if level == 0 {
            let leaf = slot.take().expect("the key is present");
            return match Arc::unwrap_or_clone(leaf) {
                Node::Leaf(v) => v,
                Node::Branch(_) => unreachable!("level 0 holds leaves"),
            };
        }
        let node = slot.as_mut().expect("the key is present");
        let (removed, empty) = match Arc::make_mut(node) {
            Node::Branch(children) => {
                let removed =
                    Self::remove_below(&mut children[Self::bit(key, level - 1)], level - 1, key);
                (removed, children.iter().all(Option::is_none))
            }
            Node::Leaf(_) => unreachable!("leaves sit at level 0"),
        };
        if empty {
            *slot = None;
        }
        removed
    }

    /// `(key, value)` in increasing key order.
    pub fn iter(&self) -> impl Iterator<Item = (usize, &T)> {
        let mut stack: Vec<(&Node<T>, u32, usize)> = Vec::new();
        if let Some(root) = self.root.as_deref() {
            stack.push((root, self.depth, 0));
        }
        std::iter::from_fn(move || {
            while let Some((node, level, prefix)) = stack.pop() {
                match node {
                    Node::Leaf(v) => return Some((prefix, v)),
                    Node::Branch(children) => {
                        for bit in [1, 0] {
                            if let Some(child) = children[bit].as_deref() {
                                stack.push((child, level - 1, prefix | (bit << (level - 1))));
                            }
                        }
                    }
                }
            }
            None
        })
    }

    /// Distinct nodes over `trees` (a node shared by several counts once) and the bytes they
    /// take with their reference counts: the memory a set of particle maps really uses.
    pub fn shared_footprint<'a>(trees: impl IntoIterator<Item = &'a Self>) -> (usize, usize)
    where
        T: 'a,
    {
        let mut seen: HashSet<*const Node<T>> = HashSet::new();
        let mut stack: Vec<&Arc<Node<T>>> =
            trees.into_iter().filter_map(|t| t.root.as_ref()).collect();
        while let Some(node) = stack.pop() {
            if !seen.insert(Arc::as_ptr(node)) {
                continue;
            }
            if let Node::Branch(children) = node.as_ref() {
                stack.extend(children.iter().flatten());
            }
        }
        // An `Arc` allocation holds the strong and weak counts beside the node.
        let node_bytes = std::mem::size_of::<Node<T>>() + 2 * std::mem::size_of::<usize>();
        (seen.len(), seen.len() * node_bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::collections::BTreeMap;

    #[derive(Clone, Debug)]
    enum Op {
        Insert(usize, i64),
        Remove(usize),
        Update(usize, i64),
        Fork,
    }

    fn op() -> impl Strategy<Value = Op> {
        prop_oneof![
            (0usize..300, any::<i64>()).prop_map(|(k, v)| Op::Insert(k, v)),
            (0usize..300).prop_map(Op::Remove),
            (0usize..300, any::<i64>()).prop_map(|(k, v)| Op::Update(k, v)),
            Just(Op::Fork),
        ]
    }

    proptest! {
        /// Every tree ever forked keeps agreeing with its own `BTreeMap` while the others change.
        #[test]
        fn forks_behave_like_independent_maps(ops in proptest::collection::vec(op(), 1..200)) {
            let mut trees = vec![(LandmarkTree::new(), BTreeMap::new())];
            for (i, op) in ops.iter().enumerate() {
                let n = trees.len();
                let (tree, model) = &mut trees[i % n];
                match *op {
                    Op::Insert(k, v) => prop_assert_eq!(tree.insert(k, v), model.insert(k, v)),
                    Op::Remove(k) => prop_assert_eq!(tree.remove(k), model.remove(&k)),
                    Op::Update(k, v) => {
                        if let Some(x) = tree.get_mut(k) {
                            *x = v;
                        }
                        if let Some(x) = model.get_mut(&k) {
                            *x = v;
                        }
                    }
                    Op::Fork => {
                        let fork = (tree.clone(), model.clone());
                        trees.push(fork);
                    }
                }
                for (tree, model) in &trees {
                    prop_assert_eq!(tree.len(), model.len());
                    let listed: Vec<(usize, i64)> = tree.iter().map(|(k, v)| (k, *v)).collect();
                    let expected: Vec<(usize, i64)> = model.iter().map(|(k, v)| (*k, *v)).collect();
                    prop_assert_eq!(listed, expected);
                }
            }
        }
    }

    #[test]
    fn a_change_copies_only_its_path() {
        let mut base = LandmarkTree::new();
        for k in 0..1024 {
            base.insert(k, k as f64);
        }
        let (alone, _) = LandmarkTree::shared_footprint([&base]);
        // 1024 leaves and 1023 branches of a complete tree of depth 10.
        assert_eq!(alone, 2047);
        let mut forks: Vec<LandmarkTree<f64>> = (0..100).map(|_| base.clone()).collect();
        for (i, f) in forks.iter_mut().enumerate() {
            *f.get_mut(i).unwrap() = -1.0;
        }
        let (shared, _) = LandmarkTree::shared_footprint(forks.iter().chain([&base]));
        // Each fork copied its leaf and the 10 branches above it.
        assert_eq!(shared, 2047 + 100 * 11);
        assert_eq!(base.get(7), Some(&7.0));
        assert_eq!(forks[7].get(7), Some(&-1.0));
    }

    #[test]
    fn removing_prunes_and_large_keys_deepen_the_tree() {
        let mut t = LandmarkTree::new();
        t.insert(0, 'a');
        t.insert(1 << 40, 'b');
        assert_eq!(t.get(1 << 40), Some(&'b'));
        assert_eq!(t.remove(0), Some('a'));
        assert_eq!(t.remove(0), None);
        assert_eq!(t.remove(usize::MAX), None);
        let (nodes, _) = LandmarkTree::shared_footprint([&t]);
        // Depth 41 (keys below 2⁴¹): 41 branches and the leaf, the branch towards 0 gone.
        assert_eq!(nodes, 42, "the emptied branches are pruned");
        assert_eq!(t.remove(1 << 40), Some('b'));
        assert!(t.is_empty());
        assert_eq!(LandmarkTree::shared_footprint([&t]).0, 0);
    }
}
