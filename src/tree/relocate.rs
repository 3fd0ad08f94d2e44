//! Incremental relocation (§4.3): each step, a cluster whose centre has left its leaf searches
//! bottom-up (parent bounds first, then the ROI's grid) and then top-down from the enclosing
//! node. Bottom-up search cannot see a higher-precedence ROI that overlaps, so every
//! `topdown_every` steps a pass sends clusters that moved into such an ROI through the master
//! node.

use super::SlodTree;
use crate::cluster::Clusters;
use crate::store::{ParticleStore, NONE};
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
            let speed = Vec3::from(clusters.velocity_of(c).map(|x| x as f32)).length();
            let mm = clusters.mean_mass(c);
            let r = clusters.roi[c as usize];
            let outranked = top_down && r > 0 && self.master_find(p, mm) < r;
            if outranked {
                self.stats.relocations += 1;
                self.detach(clusters, c);
                self.reinsert(clusters, store, c);
            } else if !self.node_holds(clusters.node[c as usize], p, speed, mm) {
                self.relocate(clusters, store, c, p, speed, mm);
            }
        }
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
        let mut n = self.detach(clusters, c);
        while n != NONE && !self.node_holds(n, p, speed, mm) {
            n = self.arena.nodes[n as usize].parent;
            self.stats.bottom_up_hops += 1;
        }
        if n == NONE {
            // Above the cell roots is the ROI's grid: O(1) if the ROI still takes the cluster,
            // else the master node's search in precedence order.
            self.stats.bottom_up_hops += 1;
            if self.rois[r as usize].roi.accepts(p, mm) {
                let leaf = self.leaf_in(r, p, speed, mm);
                self.place(clusters, store, c, r, leaf);
            } else {
                self.reinsert(clusters, store, c);
            }
            return;
        }
        let leaf = self.arena.leaf_for(n, p);
        self.place(clusters, store, c, r, leaf);
    }
}
