//! Incremental relocation (§4.3): each step, a cluster whose centre has crossed a grid cell
//! boundary is placed again. Every k-D node lies inside its cell, so once the cell test fails
//! the bottom-up climb through the k-D parents is already answered: the search goes one hop up
//! to the ROI's grid, which finds the new cell in O(1) while the ROI still takes the cluster,
//! and to the master node (top-down, in precedence order) when it does not. Then it descends
//! the new cell's k-D tree.
//!
//! The trigger is the *grid cell*, as in §4.3 ("when clusters cross grid cell boundaries"), not
//! the k-D leaf: in a dense stream leaves are a few centimetres wide and a leaf trigger moved
//! 90% of the clusters every step (measured on the large fountain: 20k relocations a step for
//! 22k clusters, 8.7 ms). Within its cell a cluster keeps its leaf; leaves are the buckets in
//! which merge partners are sought, and clusters of one cell move coherently, so a leaf's
//! clusters stay neighbours. Field forces never read the tree, so this changes no dynamics.
//!
//! Bottom-up search cannot see a higher-precedence ROI that overlaps, so every
//! `topdown_every` steps a pass sends clusters that moved into such an ROI through the master
//! node.

use super::SlodTree;
use crate::cluster::Clusters;
use crate::store::ParticleStore;
use glam::Vec3;

impl SlodTree {
    /// Relocates every cluster that has left its leaf (and, with `top_down`, every cluster now
    /// inside a higher-precedence ROI than its own). Sequential in cluster-slot order, so the
    /// result does not depend on the thread count.
    pub fn relocate_all(
        &mut self,
        clusters: &mut Clusters,
        store: &mut ParticleStore,
        top_down: bool,
    ) {
        // Slots freed by merges during the pass are skipped; slots made by splits are already
        // in the right leaf and pass the check.
        for c in 0..clusters.slots() as u32 {
            if !clusters.alive[c as usize] {
                continue;
            }
            let p = Vec3::from(clusters.centre_of(c).map(|x| x as f32));
            let r = clusters.roi[c as usize];
            // Speed and mean mass are needed only by ROIs with physical axes or mass bands.
            let (speed, mm) = if self.physical {
                (
                    Vec3::from(clusters.velocity_of(c).map(|x| x as f32)).length(),
                    clusters.mean_mass(c),
                )
            } else {
                (0.0, 0.0)
            };
            let outranked = top_down && r > 0 && self.master_find(p, mm) < r;
            if outranked {
                self.stats.relocations += 1;
                self.detach(clusters, c);
                self.reinsert(clusters, store, c);
            } else if !self.cell_holds(clusters.node[c as usize], p, speed, mm) {
                self.relocate(clusters, store, c, p, speed, mm);
            }
        }
    }

    /// Is a cluster at `p` still in the grid cell (and physical bin, and region) of `leaf`?
    #[inline]
    fn cell_holds(&self, leaf: u32, p: Vec3, speed: f32, mm: f32) -> bool {
        let node = &self.arena.nodes[leaf as usize];
        let t = &self.rois[node.roi as usize];
        t.roi.region.contains(p) && t.grid.cell_of(p, self.bin(node.roi, speed, mm)) == node.cell
    }

    /// Bottom-up, then top-down placement of one cluster that left its leaf.
    fn relocate(
        &mut self,
        clusters: &mut Clusters,
        store: &mut ParticleStore,
        c: u32,
        p: Vec3,
        speed: f32,
        mm: f32,
    ) {
        self.stats.relocations += 1;
        let r = clusters.roi[c as usize];
        self.detach(clusters, c);
        // Every k-D node lies inside its cell, and the cell no longer holds the cluster, so the
        // climb through the k-D parents is answered already: one hop to the ROI's grid, which
        // finds the new cell in O(1) if the ROI still takes the cluster; else the master node.
        self.stats.bottom_up_hops += 1;
        if self.rois[r as usize].roi.accepts(p, mm) {
            let leaf = self.leaf_in(r, p, speed, mm);
            self.place(clusters, store, c, r, leaf);
        } else {
            self.reinsert(clusters, store, c);
        }
    }
}
