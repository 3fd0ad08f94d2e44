//! The SLOD-tree (§4.2, Figs. 2–3): a master node holding one subtree per ROI in precedence
//! order, the background last. Each subtree is a flat uniform grid ([`grid`]) whose cells root
//! k-D trees ([`kd`]) in one shared node arena. Leaves hold clusters; merge rules are in
//! [`rules`], relocation (§4.3) in [`relocate`].

pub mod grid;
pub mod kd;
pub mod relocate;
pub mod rules;

use crate::cluster::{Clusters, MemberState};
use crate::error::{Result, SlodError};
use crate::roi::{Region, Roi, RoiParams};
use crate::store::{ParticleStore, NONE};
use glam::Vec3;
use grid::UniformGrid;
use kd::{KdArena, KdNode};
use serde::Serialize;

/// Deepest a k-D tree under one cell may grow.
pub const MAX_DEPTH: u8 = 40;

/// Merge partners a placement tries at most (the leaf's most recent arrivals): the merge
/// search is bounded, whatever the leaf holds.
pub const MERGE_CANDIDATES: usize = 8;

/// A crowded leaf this deep no longer splits: a cell's k-D tree has at most `2^SPLIT_DEPTH`
/// leaves. With the bounded merge search ([`MERGE_CANDIDATES`]) and O(1) removal a long leaf
/// costs nothing per operation, while every level costs a descent step (a cache miss) on each
/// relocation. Measured during development on the large fountain (rigid, max cluster 32, cell
/// edge 8 breadths, median step over the last 3 s, with a switch since removed): depth 0
/// 2.9 ms, 4 2.7 ms, 10 with rebalancing 6–19 ms.
pub const SPLIT_DEPTH: u8 = 4;

/// A leaf holding more clusters than this splits at the median of their centres (the k-D
/// tree's adaptivity to density, §4.2). It keeps merge searches and relocation short where
/// many clusters that may not merge (θ, λ) crowd one grid cell.
pub const LEAF_CLUSTERS: usize = 16;

/// One ROI subtree: the ROI and its grid.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RoiTree {
    /// The region and its parameters.
    pub roi: Roi,
    /// The uniform grid over it.
    pub grid: UniformGrid,
    cos_theta: f64,
}

impl RoiTree {
    fn new(roi: Roi) -> Result<Self> {
        let grid = UniformGrid::new(&roi)?;
        let cos_theta = f64::from(roi.params.theta).cos();
        Ok(Self {
            roi,
            grid,
            cos_theta,
        })
    }
}

/// Counters of tree maintenance, cumulative since the tree was built.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct TreeStats {
    /// Clusters that left their leaf and were placed again (§4.3).
    pub relocations: u64,
    /// Parent steps taken by bottom-up searches (leaf → parent → … → grid).
    pub bottom_up_hops: u64,
    /// Searches from the master node through the ROIs in precedence order.
    pub top_down_searches: u64,
    /// Particles inserted through the master node.
    pub inserts: u64,
    /// Cluster merges.
    pub merges: u64,
    /// Clusters split because they exceeded their ROI's maximum size.
    pub splits: u64,
    /// k-D sibling pairs pruned back into their parent.
    pub prunes: u64,
}

/// The master node and everything under it.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct SlodTree {
    rois: Vec<RoiTree>,
    /// Node arena shared by all subtrees.
    pub arena: KdArena,
    /// Maintenance counters.
    pub stats: TreeStats,
    #[serde(skip)]
    scratch: Vec<MemberState>,
    #[serde(skip)]
    formed: Vec<u32>,
    #[serde(skip)]
    movers: Vec<u32>,
    #[serde(skip)]
    mask: Vec<u8>,
    /// Some ROI has a physical axis or a mass band (so placement needs speed and mean mass),
    /// or a view cone (whose grid is laid over its box, so a cluster can leave the region
    /// without leaving a cell): relocation tests every cluster one by one.
    physical: bool,
}

impl SlodTree {
    /// A tree over `rois` in precedence order; the last must cover all space.
    ///
    /// ```
    /// use slod::roi::{Aabb, Region, Roi, RoiParams};
    /// use slod::tree::SlodTree;
    /// use glam::Vec3;
    /// let params = RoiParams::new(16, 1.0, 0.3, 1.2).unwrap();
    /// let grid = Aabb::new(Vec3::splat(-5.0), Vec3::splat(5.0));
    /// let bg = Roi::new("background", Region::Everywhere { grid }, params).unwrap();
    /// let tree = SlodTree::new(vec![bg]).unwrap();
    /// assert_eq!(tree.rois().len(), 1);
    /// ```
    pub fn new(rois: Vec<Roi>) -> Result<Self> {
        match rois.last() {
            Some(r) if r.region.is_everywhere() => {}
            _ => return Err(SlodError::NoBackground),
        }
        let rois = rois
            .into_iter()
            .map(RoiTree::new)
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            physical: needs_general_path(&rois),
            rois,
            arena: KdArena::default(),
            stats: TreeStats::default(),
            scratch: Vec::new(),
            formed: Vec::new(),
            movers: Vec::new(),
            mask: Vec::new(),
        })
    }

    /// The ROI subtrees in precedence order.
    pub fn rois(&self) -> &[RoiTree] {
        &self.rois
    }

    /// Master node search (Fig. 3): the first ROI that takes a particle at `p` with mass `m`;
    /// the background catches whatever no band admits.
    #[inline]
    pub fn master_find(&self, p: Vec3, mass: f32) -> u32 {
        self.rois
            .iter()
            .position(|t| t.roi.accepts(p, mass))
            .unwrap_or(self.rois.len() - 1) as u32
    }

    #[inline]
    fn bin(&self, r: u32, speed: f32, mean_mass: f32) -> u32 {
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
    fn leaf_in(&mut self, r: u32, p: Vec3, speed: f32, mean_mass: f32) -> u32 {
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
        let params = t.roi.params;
        let reach = 2.0 * params.max_breadth;
        for &c in &self.arena.clusters[leaf as usize] {
            if clusters.size(c) >= params.max_cluster as usize {
                continue;
            }
            if !rules::velocities_compatible(
                clusters.velocity_of(c),
                m.vel,
                t.cos_theta,
                f64::from(params.lambda),
            ) {
                continue;
            }
            let (lo, hi) = clusters.position_bounds(c);
            let fits =
                (0..3).all(|a| m.pos[a].max(hi[a]) - m.pos[a].min(lo[a]) <= f64::from(reach));
            if fits {
                clusters.join(store, c, m, params.first_particle_velocity);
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
    fn leaf_push(&mut self, clusters: &mut Clusters, leaf: u32, c: u32) {
        let list = &mut self.arena.clusters[leaf as usize];
        clusters.node[c as usize] = leaf;
        clusters.leaf_slot[c as usize] = list.len() as u32;
        list.push(c);
    }

    /// Points every cluster of `leaf`'s list (rewritten wholesale) back at it.
    fn adopt_list(&self, clusters: &mut Clusters, leaf: u32) {
        for (k, &c) in self.arena.clusters[leaf as usize].iter().enumerate() {
            clusters.node[c as usize] = leaf;
            clusters.leaf_slot[c as usize] = k as u32;
        }
    }

    /// Records that `c` sits in `leaf` of ROI `r`: its node, its ROI and the box of the grid
    /// cell that its relocation test compares the centre with.
    #[inline]
    fn settle(&self, clusters: &mut Clusters, c: u32, r: u32, leaf: u32) {
        clusters.node[c as usize] = leaf;
        clusters.roi[c as usize] = r;
        let node = &self.arena.nodes[leaf as usize];
        clusters.set_cell(c, node.lo.to_array(), node.hi.to_array());
    }

    /// Keeps leaves short where clusters crowd (the k-D tree's adaptivity to density, §4.2):
    /// when a leaf passes [`LEAF_CLUSTERS`] (and again at each further multiple, so a leaf that
    /// cannot split costs one attempt per `LEAF_CLUSTERS` arrivals) it splits at the median of
    /// its clusters' current centres. Clusters drift within their cell without relocating (see
    /// [`relocate`]), so the plane is taken from where they are now: routing is by split
    /// planes, and every node keeps its cell's box. (Rebuilding the
    /// cell's whole k-D tree when the median fell outside a stale box cost 40 % of the large
    /// fountain's step once cells grew to several breadths.) Leaves at [`SPLIT_DEPTH`] stay
    /// whole.
    fn split_crowded(&mut self, clusters: &mut Clusters, leaf: u32) {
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
        let t = &self.rois[r as usize];
        let params = &t.roi.params;
        if clusters.size(a) + clusters.size(b) > params.max_cluster as usize {
            return false;
        }
        if !rules::velocities_compatible(
            clusters.velocity_of(a),
            clusters.velocity_of(b),
            t.cos_theta,
            f64::from(params.lambda),
        ) {
            return false;
        }
        let ((la, ha), (lb, hb)) = (clusters.position_bounds(a), bounds_b);
        let reach = 2.0 * f64::from(params.max_breadth);
        (0..3).all(|ax| ha[ax].max(hb[ax]) - la[ax].min(lb[ax]) <= reach)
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
        if clusters.size(c) > self.rois[r as usize].roi.params.max_cluster as usize {
            let max = self.rois[r as usize].roi.params.max_cluster as usize;
            self.split_cluster(clusters, store, c, r, leaf, max);
            return;
        }
        let n = self.arena.clusters[leaf as usize].len();
        let room = self.rois[r as usize].roi.params.max_cluster as usize - clusters.size(c);
        // A full cluster cannot merge: skip the search. Otherwise the search is bounded: the
        // last MERGE_CANDIDATES of the leaf, the most recent arrivals, which in a stream are
        // the nearest.
        let first = if room == 0 {
            n
        } else {
            n.saturating_sub(MERGE_CANDIDATES)
        };
        let bounds_c = if first < n {
            clusters.position_bounds(c)
        } else {
            ([0.0; 3], [0.0; 3])
        };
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

    /// Splits an oversized cluster by the k-D rule (§4.1): members are halved at the median of
    /// their widest axis, the leaf splitting with them where it can, until every piece fits.
    /// Pieces are formed from members' absolute states, so their differential motion returns.
    /// The parent's mass, centre and momentum are conserved exactly (f64) by the last piece.
    fn split_cluster(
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
            part.sort_unstable_by(|x, y| x.pos[axis].total_cmp(&y.pos[axis]).then(x.id.cmp(&y.id)));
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

    /// Takes `c` out of its leaf and prunes what that leaves empty or small. Returns the node
    /// that now covers the old leaf's space, or `NONE` if the cell root itself was freed.
    pub(crate) fn detach(&mut self, clusters: &mut Clusters, c: u32) -> u32 {
        let leaf = clusters.node[c as usize];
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

    fn prune(&mut self, clusters: &mut Clusters, mut n: u32) -> u32 {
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

    /// Changes ROI `r`'s parameters. Clusters adapt as they are next placed (§5.2); a new
    /// cell size relays the grid and reinserts the ROI's clusters.
    pub fn set_params(
        &mut self,
        clusters: &mut Clusters,
        store: &mut ParticleStore,
        r: usize,
        params: RoiParams,
    ) -> Result<()> {
        params.validate()?;
        let t = self.rois.get(r).ok_or(SlodError::NoSuchRoi(r))?;
        let mut roi = t.roi.clone();
        let relay = roi.params.cell_size != params.cell_size;
        roi.params = params;
        if relay {
            self.replace_roi(clusters, store, r, roi)
        } else {
            self.rois[r].cos_theta = f64::from(params.theta).cos();
            self.rois[r].roi.params = params;
            Ok(())
        }
    }

    /// Moves or resizes ROI `r` (§4: ROIs move and resize as the simulation runs). Its clusters
    /// are reinserted from the master node.
    pub fn set_region(
        &mut self,
        clusters: &mut Clusters,
        store: &mut ParticleStore,
        r: usize,
        region: Region,
    ) -> Result<()> {
        let t = self.rois.get(r).ok_or(SlodError::NoSuchRoi(r))?;
        if r + 1 == self.rois.len() && !region.is_everywhere() {
            return Err(SlodError::NoBackground);
        }
        let mut roi = t.roi.clone();
        roi.region = region;
        self.replace_roi(clusters, store, r, roi)
    }

    fn replace_roi(
        &mut self,
        clusters: &mut Clusters,
        store: &mut ParticleStore,
        r: usize,
        roi: Roi,
    ) -> Result<()> {
        let fresh = RoiTree::new(roi)?;
        let mine: Vec<u32> = (0..clusters.slots() as u32)
            .filter(|&c| clusters.alive[c as usize] && clusters.roi[c as usize] == r as u32)
            .collect();
        for &c in &mine {
            self.detach(clusters, c);
        }
        self.rois[r] = fresh;
        self.physical = needs_general_path(&self.rois);
        for &c in &mine {
            if clusters.alive[c as usize] {
                self.reinsert(clusters, store, c);
            }
        }
        Ok(())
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

    /// Removes an empty cluster (all members died) from the tree and frees its slot.
    pub(crate) fn remove_empty(&mut self, clusters: &mut Clusters, c: u32) {
        self.detach(clusters, c);
        clusters.release(c);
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

/// Does relocation need the per-cluster path (see `SlodTree::physical`)?
fn needs_general_path(rois: &[RoiTree]) -> bool {
    rois.iter().any(|t| {
        !t.roi.axes.is_empty()
            || t.roi.mass_band.is_some()
            || matches!(t.roi.region, crate::roi::Region::Cone { .. })
    })
}
