//! The SLOD-tree (§4.2, Figs. 2–3): a master node holding one subtree per ROI in precedence
//! order, the background last. Each subtree is a flat uniform grid ([`grid`]) whose cells root
//! k-D trees ([`kd`]) in one shared node arena. Leaves hold clusters.
//!
//! This file holds the tree itself: its construction, the master node search and the ROI
//! changes (§4: ROIs move, resize and change parameters). The stages that maintain it are each
//! in a file of their own, as `impl SlodTree` blocks: insertion, placement and merging
//! (`insertion.rs`, §4.3, Fig. 3), leaf and cluster splitting and pruning (`splitting.rs`,
//! §4.1–4.2), relocation of clusters that crossed a cell boundary ([`relocate`], §4.3). Every
//! merge and split decision asks the ROI's [`rules::Limits`].

pub mod grid;
mod insertion;
pub mod kd;
pub mod relocate;
pub mod rules;
mod splitting;

use crate::cluster::{Clusters, MemberState};
use crate::error::{Result, SlodError};
use crate::roi::{Region, Roi, RoiParams};
use crate::store::ParticleStore;
use glam::Vec3;
use grid::UniformGrid;
use kd::KdArena;
use rules::Limits;
use serde::Serialize;

/// Deepest a k-D tree under one cell may grow.
pub const MAX_DEPTH: u8 = 40;

/// Merge partners a placement tries at most (the leaf's most recent arrivals): the merge
/// search is bounded, whatever the leaf holds.
pub const MERGE_CANDIDATES: usize = 8;

/// A crowded leaf this deep no longer splits: crowding gives a cell's k-D tree at most
/// `2^SPLIT_DEPTH` leaves (the halving of an oversized cluster may split deeper, down to
/// [`MAX_DEPTH`]). With the bounded merge search ([`MERGE_CANDIDATES`]) and O(1) removal a
/// long leaf costs nothing per operation, while every level costs a descent step (a cache
/// miss) on each relocation. Measured during development on the large fountain (rigid, max
/// cluster 32, cell edge 8 breadths, median step over the last 3 s, with a switch since
/// removed): depth 0 2.9 ms, 4 2.7 ms, 10 with rebalancing 6–19 ms.
pub const SPLIT_DEPTH: u8 = 4;

/// A leaf holding more clusters than this splits at the median of their centres (the k-D
/// tree's adaptivity to density, §4.2). It keeps merge searches and relocation short where
/// many clusters that may not merge (θ, λ) crowd one grid cell.
pub const LEAF_CLUSTERS: usize = 16;

/// One ROI subtree: the ROI, its grid and its merge and split limits.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RoiTree {
    /// The region and its parameters.
    pub roi: Roi,
    /// The uniform grid over it.
    pub grid: UniformGrid,
    limits: Limits,
}

impl RoiTree {
    fn new(roi: Roi) -> Result<Self> {
        let grid = UniformGrid::new(&roi)?;
        let limits = Limits::new(&roi.params);
        Ok(Self { roi, grid, limits })
    }

    /// The limits every merge and split decision in this ROI reads (from `roi.params`).
    #[inline]
    pub fn limits(&self) -> &Limits {
        &self.limits
    }
}

/// Counters of tree maintenance, cumulative since the tree was built.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct TreeStats {
    /// Clusters placed again because they left their grid cell or, in a top-down pass, were
    /// inside an ROI of higher precedence (§4.3).
    pub relocations: u64,
    /// Steps up taken by bottom-up searches: one each, from the leaf straight to its ROI's
    /// grid (every k-D node has its cell's box, so the k-D parents cannot hold a cluster that
    /// left the cell; see [`relocate`]).
    pub bottom_up_hops: u64,
    /// Searches from the master node through the ROIs in precedence order.
    pub top_down_searches: u64,
    /// Particles inserted through the master node.
    pub inserts: u64,
    /// Cluster merges.
    pub merges: u64,
    /// Clusters split because they exceeded their ROI's maximum size or a split rule halved
    /// them (the linear model's error, extent and concentration rules).
    pub splits: u64,
    /// k-D sibling pairs pruned back into their parent.
    pub prunes: u64,
    /// Cell crossings of clusters that take part in no merge (full, or wider than the merge
    /// reach) within their ROI, answered by the new cell's box alone, and placements of such
    /// clusters: the cluster stays out of the k-D tree ([`relocate`]).
    #[serde(default)]
    pub full_crossings: u64,
}

/// The master node and everything under it.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct SlodTree {
    rois: Vec<RoiTree>,
    /// Node arena shared by all subtrees.
    pub(crate) arena: KdArena,
    /// Maintenance counters.
    pub(crate) stats: TreeStats,
    #[serde(skip)]
    scratch: Vec<MemberState>,
    #[serde(skip)]
    formed: Vec<u32>,
    /// A split's sort keys and sorted states ([`splitting`]).
    #[serde(skip)]
    order: Vec<(i64, u64, u32)>,
    #[serde(skip)]
    sorted: Vec<MemberState>,
    #[serde(skip)]
    movers: Vec<u32>,
    /// Whether the movers' test runs on the pool, measured.
    #[serde(skip)]
    movers_hand_off: crate::dynamics::hand_off::HandOff,
    #[serde(skip)]
    mask: Vec<u8>,
    /// Some ROI has a physical axis or a mass band (so placement needs speed and mean mass),
    /// or a view cone (whose grid is laid over its box, so a cluster can leave the region
    /// without leaving a cell): relocation tests every cluster one by one.
    physical: bool,
    /// The most any merge may span, from the forces ([`rules::gust_reach`] in a turbulent
    /// wind), over every ROI's own reach; `None` for none.
    reach_cap: Option<f64>,
}

impl SlodTree {
    /// Holds every merge to span at most `cap` (see `reach_cap`), in every ROI now and in
    /// those set later; `None` lifts it. The field engine sets it from its forces.
    pub(crate) fn set_reach_cap(&mut self, cap: Option<f64>) {
        self.reach_cap = cap;
        for t in &mut self.rois {
            t.limits = Limits::new(&t.roi.params).capped(cap);
        }
    }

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
            reach_cap: None,
            rois,
            arena: KdArena::default(),
            stats: TreeStats::default(),
            scratch: Vec::new(),
            formed: Vec::new(),
            order: Vec::new(),
            sorted: Vec::new(),
            movers: Vec::new(),
            movers_hand_off: Default::default(),
            mask: Vec::new(),
        })
    }

    /// The counters since the tree was made.
    pub fn stats(&self) -> TreeStats {
        self.stats
    }

    /// The k-D nodes in use, over every ROI's cells.
    pub fn nodes_in_use(&self) -> usize {
        self.arena.in_use()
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

    /// Changes ROI `r`'s parameters. Clusters adapt as they are next placed (§5.2); a new
    /// cell size relays the grid and reinserts the ROI's clusters.
    pub(crate) fn set_params(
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
            self.rois[r].limits = Limits::new(&params).capped(self.reach_cap);
            self.rois[r].roi.params = params;
            Ok(())
        }
    }

    /// Moves or resizes ROI `r` (§4: ROIs move and resize as the simulation runs). Its clusters
    /// are reinserted from the master node.
    pub(crate) fn set_region(
        &mut self,
        clusters: &mut Clusters,
        store: &mut ParticleStore,
        r: usize,
        region: Region,
    ) -> Result<()> {
        let roi = self.moved_roi(r, region)?;
        self.replace_roi(clusters, store, r, roi)
    }

    /// ROI `r` with `region`, checked (the index exists, the background stays everywhere, the
    /// region is valid), not yet applied.
    pub(crate) fn moved_roi(&self, r: usize, region: Region) -> Result<Roi> {
        let t = self.rois.get(r).ok_or(SlodError::NoSuchRoi(r))?;
        if r + 1 == self.rois.len() && !region.is_everywhere() {
            return Err(SlodError::NoBackground);
        }
        let mut roi = t.roi.clone();
        roi.region = region;
        roi.validate()?;
        Ok(roi)
    }

    /// Swaps in a fresh subtree for `roi` at `r` and reinserts the clusters it held from the
    /// master node.
    fn replace_roi(
        &mut self,
        clusters: &mut Clusters,
        store: &mut ParticleStore,
        r: usize,
        roi: Roi,
    ) -> Result<()> {
        let mut fresh = RoiTree::new(roi)?;
        fresh.limits = fresh.limits.capped(self.reach_cap);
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
}

/// Does relocation need the per-cluster path (see `SlodTree::physical`)?
fn needs_general_path(rois: &[RoiTree]) -> bool {
    rois.iter().any(|t| {
        !t.roi.axes.is_empty()
            || t.roi.mass_band.is_some()
            || matches!(t.roi.region, crate::roi::Region::Cone { .. })
    })
}
