//! Splitting and pruning (§4.1, §4.2): a crowded leaf splits at the median of its clusters'
//! centres (the k-D tree's adaptivity to density), an oversized cluster is halved by the k-D
//! rule until every piece fits its ROI's maximum size, and sibling leaves that empty or thin
//! out are pruned back into their parent ("expanded and pruned to contain only as many cells
//! as needed", §4.2).

use super::{SlodTree, LEAF_CLUSTERS, MAX_DEPTH, SPLIT_DEPTH};
use crate::cluster::{Clusters, MemberState};
use crate::store::{ParticleStore, NONE};
use glam::Vec3;

impl SlodTree {
    /// Keeps leaves short where clusters crowd (the k-D tree's adaptivity to density, §4.2):
    /// when a leaf passes [`LEAF_CLUSTERS`] (and again at each further multiple, so a leaf that
    /// cannot split costs one attempt per `LEAF_CLUSTERS` arrivals) it splits at the median of
    /// its clusters' current centres. Clusters drift within their cell without relocating (see
    /// [`super::relocate`]), so the plane is taken from where they are now: routing is by split
    /// planes, and every node keeps its cell's box. (Rebuilding the
    /// cell's whole k-D tree when the median fell outside a stale box cost 40 % of the large
    /// fountain's step once cells grew to several breadths.) Leaves at [`SPLIT_DEPTH`] stay
    /// whole.
    pub(super) fn split_crowded(&mut self, clusters: &mut Clusters, leaf: u32) {
        let list = &self.arena.clusters[leaf as usize];
        let len = list.len();
        if len % LEAF_CLUSTERS != 1 || len < LEAF_CLUSTERS {
            return;
        }
        if self.arena.nodes[leaf as usize].depth < SPLIT_DEPTH {
            self.split_at_median(clusters, leaf);
        }
    }

    /// Splits `leaf` at the median of its clusters' centres on their widest axis (not when
    /// they all lie on one plane).
    fn split_at_median(&mut self, clusters: &mut Clusters, leaf: u32) {
        let list = &self.arena.clusters[leaf as usize];
        let centres: Vec<Vec3> = list
            .iter()
            .map(|&c| Vec3::from(clusters.centre_of(c).map(|x| x as f32)))
            .collect();
        let (lo, hi) = centres
            .iter()
            .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), &p| {
                (lo.min(p), hi.max(p))
            });
        let axis = (hi - lo).max_position();
        let mut keys: Vec<f32> = centres.iter().map(|p| p[axis]).collect();
        let mid = keys.len() / 2;
        let split = *keys.select_nth_unstable_by(mid, f32::total_cmp).1;
        if keys.iter().all(|&k| k >= split) {
            return; // all on one plane: nothing a split could separate
        }
        self.split_node(clusters, leaf, axis, split);
    }

    /// Splits leaf `leaf` at `split` on `axis` and hands its clusters to the child on their
    /// centre's side. Returns the children.
    fn split_node(
        &mut self,
        clusters: &mut Clusters,
        leaf: u32,
        axis: usize,
        split: f32,
    ) -> [u32; 2] {
        let kids = self.arena.split(leaf, axis, split);
        let mut held = std::mem::take(&mut self.arena.clusters[leaf as usize]);
        for &c in &held {
            let p = clusters.centre_of(c)[axis] as f32;
            let child = kids[usize::from(p >= split)];
            self.arena.clusters[child as usize].push(c);
        }
        held.clear();
        self.arena.clusters[leaf as usize] = held;
        for k in kids {
            self.adopt_list(clusters, k);
        }
        kids
    }

    /// Splits an oversized cluster by the k-D rule (§4.1): members are halved at the median of
    /// their widest axis, the leaf splitting with them where it can, until every piece fits.
    /// Pieces are formed from members' absolute states, so their differential motion returns.
    /// The parent's mass, centre and momentum are conserved exactly (f64) by the last piece.
    pub(super) fn split_cluster(
        &mut self,
        clusters: &mut Clusters,
        store: &mut ParticleStore,
        c: u32,
        r: u32,
        leaf: u32,
        max: usize,
    ) {
        self.stats.splits += 1;
        let (m_total, c_total, v_total) = (
            clusters.mass[c as usize],
            clusters.centre_of(c),
            clusters.velocity_of(c),
        );
        let mut states = std::mem::take(&mut self.scratch);
        states.clear();
        clusters.dissolve(store, c, &mut states);
        self.formed.clear();
        let mut stack = vec![(0usize, states.len(), leaf)];
        while let Some((s, e, leaf)) = stack.pop() {
            let part = &mut states[s..e];
            // An earlier piece may have split this leaf: go down to where this piece's centre is.
            let leaf = self.arena.leaf_for(leaf, weighted_centre(part));
            if part.len() <= max {
                let k = clusters.form(store, part, false);
                self.settle(clusters, k, r, leaf);
                self.leaf_push(clusters, leaf, k);
                self.formed.push(k);
                continue;
            }
            let mut spread = [0.0f64; 3];
            for (a, sp) in spread.iter_mut().enumerate() {
                let (lo, hi) = part
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), m| {
                        (lo.min(m.pos[a]), hi.max(m.pos[a]))
                    });
                *sp = hi - lo;
            }
            let axis = (0..3)
                .max_by(|&a, &b| spread[a].total_cmp(&spread[b]))
                .unwrap_or(0);
            sort_along(part, axis, &mut self.order, &mut self.sorted);
            let mid = part.len() / 2;
            let split = part[mid].pos[axis] as f32;
            let cut = part.partition_point(|m| (m.pos[axis] as f32) < split);
            let node = self.arena.nodes[leaf as usize];
            let spatial = cut > 0
                && cut < part.len()
                && node.depth < MAX_DEPTH
                && split > node.lo[axis]
                && split < node.hi[axis];
            if spatial {
                let kids = self.split_node(clusters, leaf, axis, split);
                stack.push((s, s + cut, kids[0]));
                stack.push((s + cut, e, kids[1]));
            } else {
                stack.push((s, s + mid, leaf));
                stack.push((s + mid, e, leaf));
            }
        }
        // Exact conservation: the last piece takes whatever the others leave of the parent's
        // mass moments.
        if let Some((&last, rest)) = self.formed.split_last() {
            let ml = clusters.mass[last as usize];
            if m_total > 0.0 && ml > 0.0 && rest.iter().all(|&k| clusters.mass[k as usize] > 0.0) {
                let mut cp = c_total.map(|x| x * m_total);
                let mut cv = v_total.map(|x| x * m_total);
                for &k in rest {
                    let (m, ck, vk) = (
                        clusters.mass[k as usize],
                        clusters.centre_of(k),
                        clusters.velocity_of(k),
                    );
                    for a in 0..3 {
                        cp[a] -= m * ck[a];
                        cv[a] -= m * vk[a];
                    }
                }
                clusters.shift_centre(last, cp.map(|x| x / ml), cv.map(|x| x / ml));
            }
        }
        self.scratch = states;
    }

    /// Splits `c` in two by the k-D rule (§4.1), where it is: the motion model's error
    /// control ([`crate::tree::rules::linear_error`]) asks for it. The halves are formed from
    /// their members' current states, so each restarts its Φ.
    pub(crate) fn halve(&mut self, clusters: &mut Clusters, store: &mut ParticleStore, c: u32) {
        let n = clusters.size(c);
        if n < 2 {
            return;
        }
        self.detach(clusters, c);
        let p = Vec3::from(clusters.centre_of(c).map(|x| x as f32));
        let speed = Vec3::from(clusters.velocity_of(c).map(|x| x as f32)).length();
        let mm = clusters.mean_mass(c);
        let r = self.master_find(p, mm);
        let leaf = self.leaf_in(r, p, speed, mm);
        clusters.roi[c as usize] = r;
        self.split_cluster(clusters, store, c, r, leaf, n.div_ceil(2));
    }

    /// Climbs from `n`, collapsing each leaf and its leaf sibling into their parent while one
    /// of them is empty or both together hold at most half of [`LEAF_CLUSTERS`], and frees a
    /// cell root left empty. Returns the node that now covers `n`'s space, or `NONE` if the
    /// cell root itself was freed.
    pub(super) fn prune(&mut self, clusters: &mut Clusters, mut n: u32) -> u32 {
        loop {
            let node = self.arena.nodes[n as usize];
            if node.parent == NONE {
                if self.arena.clusters[n as usize].is_empty() && node.is_leaf() {
                    self.rois[node.roi as usize].grid.roots[node.cell as usize] = NONE;
                    self.arena.release(n);
                    return NONE;
                }
                return n;
            }
            let parent = node.parent;
            let kids = self.arena.nodes[parent as usize].children;
            let sib = if kids[0] == n { kids[1] } else { kids[0] };
            if !self.arena.nodes[sib as usize].is_leaf() {
                return n;
            }
            let (cn, cs) = (
                self.arena.clusters[n as usize].len(),
                self.arena.clusters[sib as usize].len(),
            );
            // Hysteresis: collapse at half the crowding that splits a leaf.
            if cn != 0 && cs != 0 && cn + cs > LEAF_CLUSTERS / 2 {
                return n;
            }
            let mut merged = std::mem::take(&mut self.arena.clusters[n as usize]);
            merged.append(&mut self.arena.clusters[sib as usize]);
            self.arena.clusters[parent as usize] = merged;
            self.adopt_list(clusters, parent);
            self.arena.release(n);
            self.arena.release(sib);
            self.arena.nodes[parent as usize].children = [NONE, NONE];
            self.stats.prunes += 1;
            n = parent;
        }
    }
}

/// Mass-weighted centre of member states (equal weights if all are massless), as `f32`.
fn weighted_centre(part: &[MemberState]) -> Vec3 {
    let w: f64 = part.iter().map(|m| f64::from(m.mass)).sum();
    let equal = w <= 0.0;
    let total = if equal { part.len() as f64 } else { w };
    let mut c = [0.0f64; 3];
    for m in part {
        let wi = if equal { 1.0 } else { f64::from(m.mass) };
        for (a, ca) in c.iter_mut().enumerate() {
            *ca += wi * m.pos[a];
        }
    }
    Vec3::from(c.map(|x| (x / total) as f32))
}

/// Sorts `part` by position along `axis`, ties by id (`f64::total_cmp`, then the id: a total
/// order, so the result is the one any sort gives), through a key a member: 24-byte keys
/// sorted and the 64-byte states moved once, where sorting the states moved them at every
/// exchange (~2 µs a halve of ~54 members on the large storm). `keys` and `moved` are scratch.
fn sort_along(
    part: &mut [MemberState],
    axis: usize,
    keys: &mut Vec<(i64, u64, u32)>,
    moved: &mut Vec<MemberState>,
) {
    // `total_cmp`'s order as a signed integer's.
    let key = |x: f64| {
        let b = x.to_bits() as i64;
        b ^ (((b >> 63) as u64) >> 1) as i64
    };
    keys.clear();
    keys.extend(
        part.iter()
            .enumerate()
            .map(|(k, m)| (key(m.pos[axis]), m.id, k as u32)),
    );
    keys.sort_unstable();
    moved.clear();
    moved.extend(keys.iter().map(|&(_, _, k)| part[k as usize]));
    part.copy_from_slice(moved);
}
