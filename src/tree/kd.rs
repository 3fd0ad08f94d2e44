//! The k-D trees under grid cells (§4.2): nodes in one index arena (`Vec` of nodes, `u32`
//! handles, `NONE` for "none", a free list), leaf payloads (cluster lists) in a parallel `Vec`.
//! Every node keeps its cell's box; children are told apart by the split plane alone.
//!
//! The arena only allocates, splits, descends and frees; when to split and prune is decided
//! in `splitting.rs`: a leaf splits at the median of its clusters' centres when it passes
//! [`LEAF_CLUSTERS`](super::LEAF_CLUSTERS) clusters (down to [`SPLIT_DEPTH`](super::SPLIT_DEPTH)),
//! and at each halving of an oversized cluster whose median plane falls strictly inside the
//! cell (down to [`MAX_DEPTH`](super::MAX_DEPTH)). A leaf and its leaf sibling are pruned back
//! into their parent when one is empty or both together hold at most half of `LEAF_CLUSTERS`,
//! and a cell root left empty is freed.

use crate::store::NONE;
use glam::Vec3;

/// One k-D node.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct KdNode {
    /// Lower corner of the node's grid cell (may be -inf on an unbounded grid's border).
    pub lo: Vec3,
    /// Upper corner of the node's grid cell (may be +inf).
    pub hi: Vec3,
    /// Parent node, `NONE` for a cell root.
    pub parent: u32,
    /// Children, `[NONE, NONE]` for a leaf.
    pub children: [u32; 2],
    /// Split axis of an inner node.
    pub axis: u8,
    /// Depth below the cell root.
    pub depth: u8,
    /// Split coordinate of an inner node: child 0 holds `p[axis] < split`.
    pub split: f32,
    /// The ROI (precedence index) this node belongs to.
    pub roi: u32,
    /// The grid cell (including physical bin) this node lies in.
    pub cell: u32,
}

impl KdNode {
    /// True for a leaf.
    #[inline]
    pub fn is_leaf(&self) -> bool {
        self.children[0] == NONE
    }

    /// The child on `p`'s side of the split.
    #[inline]
    pub fn child_for(&self, p: Vec3) -> u32 {
        self.children[usize::from(p[self.axis as usize] >= self.split)]
    }
}

/// The node arena shared by every ROI subtree.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct KdArena {
    /// Nodes, addressed by `u32`.
    pub(crate) nodes: Vec<KdNode>,
    /// Clusters held by each leaf (empty for inner and free nodes).
    pub(crate) clusters: Vec<Vec<u32>>,
    free: Vec<u32>,
}

impl KdArena {
    /// Nodes in use.
    pub fn in_use(&self) -> usize {
        self.nodes.len() - self.free.len()
    }

    /// A new leaf.
    pub(crate) fn alloc(&mut self, node: KdNode) -> u32 {
        if let Some(n) = self.free.pop() {
            self.nodes[n as usize] = node;
            debug_assert!(self.clusters[n as usize].is_empty());
            return n;
        }
        self.nodes.push(node);
        self.clusters.push(Vec::new());
        (self.nodes.len() - 1) as u32
    }

    /// Returns a node to the free list (its cluster list must be empty).
    pub(crate) fn release(&mut self, n: u32) {
        debug_assert!(self.clusters[n as usize].is_empty());
        self.nodes[n as usize].children = [NONE, NONE];
        self.free.push(n);
    }

    /// Descends from `n` to the leaf whose box holds `p`.
    #[inline]
    pub fn leaf_for(&self, mut n: u32, p: Vec3) -> u32 {
        while !self.nodes[n as usize].is_leaf() {
            n = self.nodes[n as usize].child_for(p);
        }
        n
    }

    /// Splits leaf `n` at `split` on `axis`, returning the two new leaves.
    pub(crate) fn split(&mut self, n: u32, axis: usize, split: f32) -> [u32; 2] {
        let parent = self.nodes[n as usize];
        // Children keep the cell's box: routing is by the plane, and the box is what a
        // cluster placed in the leaf compares its centre with to know it left the cell.
        let left = KdNode {
            parent: n,
            children: [NONE, NONE],
            depth: parent.depth.saturating_add(1),
            ..parent
        };
        let l = self.alloc(left);
        let r = self.alloc(left);
        let node = &mut self.nodes[n as usize];
        node.children = [l, r];
        node.axis = axis as u8;
        node.split = split;
        [l, r]
    }
}
