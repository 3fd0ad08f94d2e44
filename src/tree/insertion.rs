//! Insertion and placement (§4.2, §4.3, Fig. 3): how a particle or a cluster finds its leaf
//! (master node, ROI grid cell and physical bin, then down the cell's k-D tree), joins or
//! merges with a compatible cluster there (§4.1's limits, [`super::rules`]), or is added to the
//! leaf's list; and how a cluster is taken out again. Splitting is in `splitting.rs`.

use super::grid::UniformGrid;
use super::kd::KdNode;
use super::{SlodTree, MERGE_CANDIDATES};
use crate::cluster::{Clusters, MemberState};
use crate::store::{ParticleStore, NONE};
use glam::Vec3;

impl SlodTree {
    /// The physical bin of ROI `r` for a cluster of `speed` and `mean_mass` (0 where the ROI
    /// has no physical axes).
    #[inline]
    pub(super) fn bin(&self, r: u32, speed: f32, mean_mass: f32) -> u32 {
        let t = &self.rois[r as usize];
        if t.roi.axes.is_empty() {
            0
        } else {
            UniformGrid::bin(&t.roi, speed, mean_mass)
        }
    }

    /// The root of `cell` in ROI `r`, made on first use.
    fn root_for(&mut self, r: u32, cell: u32) -> u32 {
        let t = &mut self.rois[r as usize];
        let root = t.grid.roots[cell as usize];
        if root != NONE {
            return root;
        }
        let (lo, hi) = t.grid.cell_bounds(cell);
        let n = self.arena.alloc(KdNode {
            lo,
            hi,
            parent: NONE,
            children: [NONE, NONE],
            axis: 0,
            depth: 0,
            split: 0.0,
            roi: r,
            cell,
        });
        self.rois[r as usize].grid.roots[cell as usize] = n;
        n
    }

    /// The leaf of ROI `r` for a cluster or particle at `p`.
    pub(super) fn leaf_in(&mut self, r: u32, p: Vec3, speed: f32, mean_mass: f32) -> u32 {
        let bin = self.bin(r, speed, mean_mass);
        let cell = self.rois[r as usize].grid.cell_of(p, bin);
        let root = self.root_for(r, cell);
        self.arena.leaf_for(root, p)
    }

    /// Inserts particle `m` through the master node: it joins a compatible cluster of its
    /// leaf or starts a new one.
    pub(crate) fn insert_particle(
        &mut self,
        clusters: &mut Clusters,
        store: &mut ParticleStore,
        m: &MemberState,
    ) {
        self.stats.inserts += 1;
        let pos = Vec3::from(m.pos.map(|x| x as f32));
        let speed = Vec3::from(m.vel.map(|x| x as f32)).length();
        let r = self.master_find(pos, m.mass);
        let leaf = self.leaf_in(r, pos, speed, m.mass);
        let t = &self.rois[r as usize];
        let limits = t.limits;
        for &c in &self.arena.clusters[leaf as usize] {
            if limits.is_full(clusters.size(c)) {
                continue;
            }
            if !limits.velocities_compatible(clusters.velocity_of(c), m.vel) {
                continue;
            }
            if limits.within_reach((m.pos, m.pos), clusters.position_bounds(c)) {
                clusters.join(store, c, m, t.roi.params.first_particle_velocity);
                return;
            }
        }
        let c = clusters.create(store, m);
        self.settle(clusters, c, r, leaf);
        self.leaf_push(clusters, leaf, c);
        self.split_crowded(clusters, leaf);
    }

    /// Appends `c` to `leaf`'s list.
    #[inline]
    pub(super) fn leaf_push(&mut self, clusters: &mut Clusters, leaf: u32, c: u32) {
        let list = &mut self.arena.clusters[leaf as usize];
        clusters.node[c as usize] = leaf;
        clusters.leaf_slot[c as usize] = list.len() as u32;
        list.push(c);
    }

    /// Points every cluster of `leaf`'s list (rewritten wholesale) back at it.
    pub(super) fn adopt_list(&self, clusters: &mut Clusters, leaf: u32) {
        for (k, &c) in self.arena.clusters[leaf as usize].iter().enumerate() {
            clusters.node[c as usize] = leaf;
            clusters.leaf_slot[c as usize] = k as u32;
        }
    }

    /// Records that `c` sits in `leaf` of ROI `r`: its node, its ROI and the box of the grid
    /// cell that its relocation test compares the centre with.
    #[inline]
    pub(super) fn settle(&self, clusters: &mut Clusters, c: u32, r: u32, leaf: u32) {
        clusters.node[c as usize] = leaf;
        clusters.roi[c as usize] = r;
        let node = &self.arena.nodes[leaf as usize];
        clusters.set_cell(c, node.lo.to_array(), node.hi.to_array());
    }

    /// Can `a` and `b` merge under ROI `r`'s limits?
    /// `bounds_b` is `b`'s position bounds, computed once by the caller for all candidates
    /// (through Φ under the linear model, they are the costly part of the test).
    fn can_merge(
        &self,
        clusters: &Clusters,
        r: u32,
        a: u32,
        b: u32,
        bounds_b: &([f64; 3], [f64; 3]),
    ) -> bool {
        let limits = &self.rois[r as usize].limits;
        limits.can_hold(clusters.size(a) + clusters.size(b))
            && limits.velocities_compatible(clusters.velocity_of(a), clusters.velocity_of(b))
            && limits.within_reach(clusters.position_bounds(a), *bounds_b)
    }

    /// Places cluster `c` into `leaf` of ROI `r`: splits it if it exceeds the ROI's maximum
    /// size, else merges it with the first compatible cluster there, else adds it.
    pub(crate) fn place(
        &mut self,
        clusters: &mut Clusters,
        store: &mut ParticleStore,
        c: u32,
        r: u32,
        leaf: u32,
    ) {
        clusters.roi[c as usize] = r;
        let limits = self.rois[r as usize].limits;
        if limits.too_big(clusters.size(c)) {
            self.split_cluster(clusters, store, c, r, leaf, limits.max_cluster());
            return;
        }
        let n = self.arena.clusters[leaf as usize].len();
        let room = limits.room(clusters.size(c));
        // A full cluster cannot merge: skip the search. Otherwise the search is bounded: the
        // last MERGE_CANDIDATES of the leaf, the most recent arrivals, which in a stream are
        // the nearest.
        let mut first = if room == 0 {
            n
        } else {
            n.saturating_sub(MERGE_CANDIDATES)
        };
        let bounds_c = if first < n {
            clusters.position_bounds(c)
        } else {
            ([0.0; 3], [0.0; 3])
        };
        // Nor can a cluster already wider than the merge reach: a union's box spans at least
        // either box. On the large storm (linear k = 64, the last 180 of 600 steps) 83 of
        // the 134 searches a step were of such clusters, whose Φ shear had spread them past
        // the finest gust's reach: ~580 candidates' scattered rows read for no merge.
        if first < n && limits.overstretched(bounds_c.0, bounds_c.1) {
            if !self.physical {
                let cell = self.arena.nodes[leaf as usize].cell;
                self.out_of_tree(clusters, c, r, cell);
                return;
            }
            first = n;
        }
        for k in (first..n).rev() {
            let o = self.arena.clusters[leaf as usize][k];
            // The size test first: it reads one compact array.
            if clusters.size(o) <= room && self.can_merge(clusters, r, o, c, &bounds_c) {
                let s = clusters.absorb(store, o, c);
                self.stats.merges += 1;
                self.arena.clusters[leaf as usize][k] = s;
                clusters.leaf_slot[s as usize] = k as u32;
                self.settle(clusters, s, r, leaf);
                return;
            }
        }
        self.settle(clusters, c, r, leaf);
        self.leaf_push(clusters, leaf, c);
        self.split_crowded(clusters, leaf);
    }

    /// Keeps `c`, which takes part in no merge (full, or wider than the merge reach) and is in
    /// no leaf, out of the k-D tree ([`super::relocate`]): in ROI `r`, with the box of grid
    /// cell `cell` for its next relocation test.
    pub(super) fn out_of_tree(&mut self, clusters: &mut Clusters, c: u32, r: u32, cell: u32) {
        self.stats.full_crossings += 1;
        clusters.roi[c as usize] = r;
        clusters.node[c as usize] = NONE;
        let (lo, hi) = self.rois[r as usize].grid.cell_bounds(cell);
        clusters.set_cell(c, lo.to_array(), hi.to_array());
    }

    /// Places a detached cluster from the master node down.
    pub(crate) fn reinsert(&mut self, clusters: &mut Clusters, store: &mut ParticleStore, c: u32) {
        self.stats.top_down_searches += 1;
        self.insert_cluster(clusters, store, c);
    }

    /// Places a cluster that is in no leaf (new, or detached) from the master node down: the
    /// one insertion a batch of births costs (§4.3, Fig. 3).
    pub(crate) fn insert_cluster(
        &mut self,
        clusters: &mut Clusters,
        store: &mut ParticleStore,
        c: u32,
    ) {
        let p = Vec3::from(clusters.centre_of(c).map(|x| x as f32));
        let speed = Vec3::from(clusters.velocity_of(c).map(|x| x as f32)).length();
        let mm = clusters.mean_mass(c);
        let r = self.master_find(p, mm);
        let leaf = self.leaf_in(r, p, speed, mm);
        self.place(clusters, store, c, r, leaf);
    }

    /// Takes `c` out of its leaf and prunes what that leaves empty or small. Returns the node
    /// that now covers the old leaf's space, or `NONE` if the cell root itself was freed or
    /// `c` was in no leaf (lifted out of the tree, [`super::relocate`]).
    pub(crate) fn detach(&mut self, clusters: &mut Clusters, c: u32) -> u32 {
        let leaf = clusters.node[c as usize];
        if leaf == NONE {
            // A full cluster lifted out of the tree ([`super::relocate`]).
            return NONE;
        }
        let k = clusters.leaf_slot[c as usize] as usize;
        let list = &mut self.arena.clusters[leaf as usize];
        debug_assert_eq!(list[k], c);
        list.swap_remove(k);
        if let Some(&moved) = list.get(k) {
            clusters.leaf_slot[moved as usize] = k as u32;
        }
        clusters.node[c as usize] = NONE;
        clusters.leaf_slot[c as usize] = NONE;
        self.prune(clusters, leaf)
    }

    /// Removes an empty cluster (all members died) from the tree and frees its slot.
    pub(crate) fn remove_empty(&mut self, clusters: &mut Clusters, c: u32) {
        self.detach(clusters, c);
        clusters.release(c);
    }
}
