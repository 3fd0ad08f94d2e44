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
//! **Full clusters leave the tree.** A leaf is where merge partners are sought (§4.2), and a
//! full cluster (at its ROI's maximum size) takes part in no merge: it has no room, and no
//! other cluster has room for it. So a full cluster that crosses into another cell of the
//! same ROI is not placed again: it leaves its leaf (if it was in one) and keeps only the new
//! cell's box, against which the next relocation test compares its centre. It is placed again
//! (merge search, splits, its new ROI) once it crosses a cell no longer full (it lost members,
//! or the governor raised the maximum size: "clusters adapt as they are next placed", §5.2)
//! or leaves its ROI, or when the top-down pass finds it inside an ROI of higher precedence.
//! So does a cluster wider than the merge reach (no union box with it fits, whoever is
//! placed): a placement leaves it out of the tree, and its crossings lift it while it stays
//! that wide. On the large storm at linear k = 64 (the last 180 of 600 steps) 83 of the 134
//! merge searches a step were of such clusters, which Φ's shear spreads past the finest gust's
//! reach.
//! On the large fountain 98-99 % of the clusters that cross a cell are full (56-74 % on the
//! large storm), and placing one cost ~0.2-1 µs: a leaf search, a merge search over its
//! neighbours' bounds, and the leaf lists' upkeep. Measured (2-core Xeon, builds alternated,
//! mean of the last 180 steps): relocations a step 1,913 -> 528 and the relocation phase
//! 0.59-0.60 -> 0.52-0.53 ms on the large fountain at linear k = 16 (the mover test itself,
//! a pass over every cluster's centre and cell box, ~0.2 ms of what is left); 237 -> 99 and
//! 0.29-0.30 -> 0.26-0.28 ms on the large storm at k = 64. The physical path (speed bins,
//! mass bands, cones) does not lift: a bin is not a cell box.
//!
//! Bottom-up search cannot see a higher-precedence ROI that overlaps, so a top-down pass
//! (§4.3: "we occasionally have to perform a top down search") sends every cluster now inside
//! an ROI of higher precedence than its own through the master node. The caller asks for it:
//! the field simulation every `topdown_every` steps; the N-body engine never (its ROIs are
//! mass bands over all space, and a cluster's band does not change as it moves).
//!
//! **Two paths.** Where every ROI is a box or the background and none has physical axes or a
//! mass band, the tests are one vectorised pass: each cluster carries its cell's box
//! (`Clusters::cell_lo`/`cell_hi`, set when it is placed), so the cell test is six compares
//! over SoA lanes, branch-free, and the top-down pass adds a box test per bounded ROI to the
//! same pass; only the clusters that fail are visited (measured against the test fused into
//! the dynamics loop: a branch and a push per cluster stopped that loop vectorising).
//! Otherwise (`SlodTree::physical`) every cluster is tested one by one: physical axes need
//! its speed bin, mass bands its mean mass, and a view cone's grid is laid over the cone's
//! box, so a cluster can leave the cone without leaving its cell.

use super::SlodTree;
use crate::cluster::Clusters;
use crate::dynamics::hand_off::HandOff;
use crate::dynamics::vectorised;
use crate::roi::{Aabb, Region};
use crate::store::{ParticleStore, NONE};
use glam::Vec3;
use rayon::prelude::*;

impl SlodTree {
    /// Relocates every cluster that has left its grid cell (and, with `top_down`, every cluster
    /// now inside a higher-precedence ROI than its own). Sequential in cluster-slot order, so the
    /// result does not depend on the thread count. Returns the relocations made.
    pub(crate) fn relocate_all(
        &mut self,
        clusters: &mut Clusters,
        store: &mut ParticleStore,
        top_down: bool,
    ) -> usize {
        let before = self.stats.relocations;
        // Mass bands alone do not need the per-cluster test without the top-down pass: a
        // cluster's mean mass changes only when its members do, and every membership change
        // places it again, so between those only its cell can change (the N-body engine's
        // bands over all space: 10k singletons cost 0.23-0.27 ms a step that way).
        let bands_only = !top_down
            && self
                .rois
                .iter()
                .all(|t| t.roi.axes.is_empty() && !matches!(t.roi.region, Region::Cone { .. }));
        if self.physical && !bands_only {
            self.relocate_general(clusters, store, top_down);
        } else {
            // The top-down pass (§4.3) asks of each cluster whether a bounded ROI of higher
            // precedence now contains it: box tests in the same vectorised pass.
            let boxes: Vec<(u32, Aabb)> = if top_down {
                self.rois
                    .iter()
                    .enumerate()
                    .filter_map(|(k, t)| match t.roi.region {
                        Region::Box(b) => Some((k as u32, b)),
                        // Cones send the tree down the per-cluster path (`needs_general_path`).
                        Region::Everywhere { .. } | Region::Cone { .. } => None,
                    })
                    .collect()
            } else {
                Vec::new()
            };
            let mut movers = std::mem::take(&mut self.movers);
            find_movers(
                clusters,
                &boxes,
                &mut self.mask,
                &mut movers,
                &mut self.movers_hand_off,
            );
            // Slots freed by merges during the pass are skipped; slots made by splits (or
            // reused by them) are already in the right cell and pass the tests again.
            // Movers are scattered slots, each one's relocation a chain of dependent loads
            // (slot, leaf, leaf list): asked for ahead, in two steps. In-process A/B, the
            // relocation phase 2-8 % less (storm k = 32 / 64, fountain linear k = 16).
            for (j, &c) in movers.iter().enumerate() {
                if let Some(&far) = movers.get(j + 2 * MOVER_AHEAD) {
                    prefetch_mover(clusters, far);
                }
                if let Some(&near) = movers.get(j + MOVER_AHEAD) {
                    self.prefetch_leaf_of(clusters, near);
                }
                if !clusters.alive[c as usize] {
                    continue;
                }
                let p = Vec3::from(clusters.centre_of(c).map(|x| x as f32));
                let r = clusters.roi[c as usize];
                if top_down && r > 0 && self.master_find(p, 0.0) < r {
                    self.stats.relocations += 1;
                    self.detach(clusters, c);
                    self.reinsert(clusters, store, c);
                } else if !in_cell(clusters, c) {
                    if !self.physical && self.lifts(clusters, c, p) {
                        self.lift(clusters, c, p);
                        continue;
                    }
                    // A mass band takes the cluster by its mean mass (no speed bins here).
                    let mm = if self.physical {
                        clusters.mean_mass(c)
                    } else {
                        0.0
                    };
                    self.relocate(clusters, store, c, p, 0.0, mm);
                }
            }
            self.movers = movers;
        }
        (self.stats.relocations - before) as usize
    }

    /// The per-cluster path: speed bins, mass bands and precedence.
    fn relocate_general(
        &mut self,
        clusters: &mut Clusters,
        store: &mut ParticleStore,
        top_down: bool,
    ) {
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
            let leaf = clusters.node[c as usize];
            if outranked {
                self.stats.relocations += 1;
                self.detach(clusters, c);
                self.reinsert(clusters, store, c);
            } else if leaf == NONE || !self.cell_holds(leaf, p, speed, mm) {
                // (A cluster lifted out of the tree while the tree took the vectorised path
                // is placed again here.)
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

    /// Is `c`, whose centre `p` left its grid cell, still inside its ROI and out of every
    /// merge: full, or wider than the merge reach (a union's box spans at least either box, so
    /// no merge with it passes `within_reach`, as the placed cluster or as a candidate)? Then
    /// it need not be placed again (see [`SlodTree::lift`]).
    #[inline]
    fn lifts(&self, clusters: &Clusters, c: u32, p: Vec3) -> bool {
        let t = &self.rois[clusters.roi[c as usize] as usize];
        let (size, max) = (clusters.size(c), t.limits.max_cluster());
        if size > max || !t.roi.accepts(p, 0.0) {
            return false;
        }
        // (Only a cluster out of the tree already is measured: one in it was wide enough to
        // merge when it was placed, and its placement measures it again.)
        size == max
            || (clusters.node[c as usize] == NONE && {
                let (lo, hi) = clusters.position_bounds(c);
                t.limits.overstretched(lo, hi)
            })
    }

    /// A full cluster that crossed into another cell of its ROI: out of the k-D tree (if it
    /// was in it), with the new cell's box for its next relocation test (see the module docs).
    fn lift(&mut self, clusters: &mut Clusters, c: u32, p: Vec3) {
        self.detach(clusters, c);
        let r = clusters.roi[c as usize];
        let cell = self.rois[r as usize].grid.cell_of(p, 0);
        self.out_of_tree(clusters, c, r, cell);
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

/// How many movers ahead the relocation pass asks for a mover's leaf; its cluster data are
/// asked for twice as far ahead (the leaf's address is in them).
const MOVER_AHEAD: usize = 4;

/// Asks for what relocating `c` reads of its cluster: centre, ROI, leaf and place in it, cell.
#[inline(always)]
fn prefetch_mover(cl: &Clusters, c: u32) {
    use crate::dynamics::prefetch;
    let i = c as usize;
    prefetch(&cl.alive[i], 1);
    prefetch(&cl.roi[i], 1);
    prefetch(&cl.node[i], 1);
    prefetch(&cl.leaf_slot[i], 1);
    for a in 0..3 {
        prefetch(&cl.centre[a][i], 1);
        prefetch(&cl.cell_lo[a][i], 1);
        prefetch(&cl.cell_hi[a][i], 1);
    }
}

impl SlodTree {
    /// Asks for `c`'s leaf node and the leaf's cluster list (detaching `c` reads both).
    #[inline(always)]
    fn prefetch_leaf_of(&self, cl: &Clusters, c: u32) {
        use crate::dynamics::prefetch;
        let leaf = cl.node[c as usize] as usize;
        if let (Some(n), Some(list)) = (self.arena.nodes.get(leaf), self.arena.clusters.get(leaf)) {
            prefetch(n, 1);
            if let Some(first) = list.first() {
                prefetch(first, list.len().div_ceil(16));
            }
        }
    }
}

/// Is `c`'s centre (rounded to `f32`, as the grid reads it) inside its cell's box?
#[inline]
fn in_cell(cl: &Clusters, c: u32) -> bool {
    let i = c as usize;
    (0..3).all(|a| {
        let x = cl.centre[a][i] as f32;
        cl.cell_lo[a][i] <= x && x < cl.cell_hi[a][i]
    })
}

/// Slots per work item of [`find_movers`].
const LANES: usize = 1024;

/// The movers test over the `k`-th chunk of [`LANES`] slots, into `mask`. `&`, not `&&`:
/// both compares are evaluated, so the loop has no branch and packs into SIMD lanes.
#[inline(always)]
fn mover_lanes(cl: &Clusters, boxes: &[(u32, Aabb)], k: usize, mask: &mut [u8]) {
    let s = k * LANES;
    let e = s + mask.len();
    mask.fill(0);
    for a in 0..3 {
        let (x, lo, hi) = (
            &cl.centre[a][s..e],
            &cl.cell_lo[a][s..e],
            &cl.cell_hi[a][s..e],
        );
        for (m, ((&x, &lo), &hi)) in mask.iter_mut().zip(x.iter().zip(lo).zip(hi)) {
            let v = x as f32;
            *m |= u8::from(!((lo <= v) & (v < hi)));
        }
    }
    let roi = &cl.roi[s..e];
    for &(r, b) in boxes {
        let mut inside = [true; LANES];
        let inside = &mut inside[..mask.len()];
        for a in 0..3 {
            let (lo, hi) = (b.min[a], b.max[a]);
            for (i, &x) in inside.iter_mut().zip(&cl.centre[a][s..e]) {
                let v = x as f32;
                *i &= (lo <= v) & (v < hi);
            }
        }
        for ((m, &cr), &i) in mask.iter_mut().zip(roi).zip(inside.iter()) {
            *m |= u8::from((cr > r) & i);
        }
    }
}

/// Clusters below this count are tested on the calling thread (rayon's hand-off costs more);
/// above it, wherever it measures cheaper.
const PAR_MOVERS: usize = 32_768;

/// Appends to `out` every cluster slot whose centre is outside its cell box, or inside one of
/// `boxes` (ROI index, region) of higher precedence than its own ROI. Free slots have an
/// infinite cell box but may fall in a box: callers skip slots that are not alive.
/// The tests run over chunks of SoA lanes with no branch (they vectorise); the rare movers
/// are then collected from a byte mask.
fn find_movers(
    cl: &Clusters,
    boxes: &[(u32, Aabb)],
    mask: &mut Vec<u8>,
    out: &mut Vec<u32>,
    hand_off: &mut HandOff,
) {
    out.clear();
    let chunk = |k: usize, m: &mut [u8]| {
        vectorised(
            #[inline(always)]
            || mover_lanes(cl, boxes, k, m),
        )
    };
    let n = cl.slots();
    mask.resize(n, 0);
    // On the pool or the calling thread as measured (HandOff): on the shared 2-core VM the
    // calling thread took the large fountain's relocation phase from 0.70 to 0.49 ms at
    // linear k = 16 (58,000 slots; in-process A/B) and 1.31 to 1.15 ms at k = 8.
    hand_off.run(n, PAR_MOVERS, |parallel| {
        if parallel {
            mask.par_chunks_mut(LANES)
                .enumerate()
                .for_each(|(k, m)| chunk(k, m));
        } else {
            mask.chunks_mut(LANES)
                .enumerate()
                .for_each(|(k, m)| chunk(k, m));
        }
    });
    crate::dynamics::set_bytes(mask, out);
}
