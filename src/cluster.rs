//! Clusters (§4.4): each simulated as one particle at its members' mass-weighted centre.
//!
//! Structure of arrays, one slot per cluster, freed slots reused through a free list. The centre
//! (`centre`, `velocity`) is kept in `f64`. Members keep their offsets (position and velocity)
//! in the store, relative to the cluster's *frame* `centre + bias`: a member's absolute state is
//! `centre + bias + offset`. A step moves only the centre, so it costs O(clusters) and equals
//! the paper's "apply Δp and Δv to every member" exactly (lazy deltas).
//!
//! **Contiguous members.** A cluster's members are one range of the store: the head of a block
//! of `2^class` slots that the cluster owns. Blocks come from per-class free lists, or from the
//! end of the store. Joining appends to the block (moving the members to a block of the next
//! class when it is full); absorbing rewrites the smaller cluster's members into the larger
//! one's block; a death moves the block's last member into the hole. No member has a
//! back-reference to patch, so each of these is O(1) per member moved, and every pass over a
//! cluster's members streams. When spare slots outnumber live particles the store is compacted
//! (`Clusters::compact`).
//!
//! Every change of membership keeps the frame fixed and moves the centre: joining, removing and
//! absorbing set the new mass-weighted centre and put the difference into `bias`, so the members
//! already there are never rewritten. Absorbing rewrites only the absorbed cluster's members
//! (the smaller one), so a particle is rewritten O(log max_cluster) times over its life.
//!
//! Weights are masses; a cluster whose members all have zero mass (tracers) uses equal weights.

use crate::motion::{Phi, PhiShape, PhiStore};
use crate::store::{ParticleStore, NONE};
use std::ops::Range;

/// One merge, as seen by the cluster that was merged into and the one absorbed, for checking
/// the error bounds of §6.2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MergeRecord {
    /// Mass of the first cluster (α).
    pub mass_a: f64,
    /// Mass of the second cluster (β).
    pub mass_b: f64,
    /// α's centre velocity before the merge.
    pub vel_a: [f64; 3],
    /// β's centre velocity before the merge.
    pub vel_b: [f64; 3],
    /// The merged cluster's centre velocity.
    pub vel_merged: [f64; 3],
}

/// A member's absolute state in `f64` with its data, used while inserting and re-forming
/// clusters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MemberState {
    /// Stable id.
    pub id: u64,
    /// Position.
    pub pos: [f64; 3],
    /// Velocity.
    pub vel: [f64; 3],
    /// Mass.
    pub mass: f32,
    /// Death time.
    pub death: f32,
}

/// Smallest class whose block holds `n` members.
#[inline]
fn class_for(n: usize) -> u8 {
    n.max(1).next_power_of_two().trailing_zeros() as u8
}

/// All clusters, structure of arrays.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct Clusters {
    /// Centre of mass, per axis.
    pub(crate) centre: [Vec<f64>; 3],
    /// Velocity of the centre of mass, per axis.
    pub(crate) velocity: [Vec<f64>; 3],
    /// Frame bias: member absolute state = centre + bias + offset (position xyz, velocity xyz).
    pub(crate) bias: Vec<[f64; 6]>,
    /// Total mass.
    pub(crate) mass: Vec<f64>,
    /// First store slot of the cluster's block (its members are `start..start + count`).
    pub(crate) start: Vec<u32>,
    /// Member count (a compact array: merge searches read it for every candidate).
    pub(crate) count: Vec<u32>,
    /// Block class: the block holds `2^class` slots.
    pub(crate) class: Vec<u8>,
    /// Live flag per slot.
    pub(crate) alive: Vec<bool>,
    /// The k-D leaf holding the cluster.
    pub(crate) node: Vec<u32>,
    /// The cluster's index in its leaf's list (so leaving a leaf is O(1)).
    pub(crate) leaf_slot: Vec<u32>,
    /// The ROI (index in precedence order) holding the cluster.
    pub(crate) roi: Vec<u32>,
    /// Lower corner of the members' offsets (frame coordinates: position xyz, velocity xyz);
    /// may be loose.
    pub(crate) off_lo: Vec<[f32; 6]>,
    /// Upper corner of the members' offsets; may be loose.
    pub(crate) off_hi: Vec<[f32; 6]>,
    /// Which parts of Φ the motion model stores and advances ([`crate::motion`]).
    pub(crate) shape: PhiShape,
    /// Φ per slot (only the parts `shape` stores).
    pub(crate) phi: PhiStore,
    /// Time since each cluster's last rebase (Φ = identity then).
    pub(crate) age: Vec<f64>,
    /// A lower bound on the members' death times.
    pub(crate) min_death: Vec<f32>,
    /// Lower corner of the grid cell the cluster was placed in, per axis (`-inf` for free
    /// slots): the relocation test is `cell_lo <= centre < cell_hi`, one vectorised pass.
    pub(crate) cell_lo: [Vec<f32>; 3],
    /// Upper corner of the cluster's grid cell, per axis (`+inf` for free slots).
    pub(crate) cell_hi: [Vec<f32>; 3],
    free: Vec<u32>,
    free_blocks: Vec<Vec<u32>>,
    live: usize,
    /// When `Some`, every merge is recorded here (tests of §6.2's bounds).
    #[serde(skip)]
    pub(crate) merge_log: Option<Vec<MergeRecord>>,
}

#[inline]
fn weights(wa: f64, wb: f64, na: usize, nb: usize) -> (f64, f64) {
    if wa + wb > 0.0 {
        (wa, wb)
    } else {
        (na as f64, nb as f64)
    }
}

/// The test pass of [`Clusters::cull_members`] over the block `r`: `flags[k]` is set where
/// member `r.start + k` is dead (its death time ≤ `t`, or its height offset through the
/// height row `rf` below `lowest`). Returns the deaths and the survivors' offset box and
/// death bound. Slices of one length and selects instead of branches; LLVM still keeps the
/// loop scalar (the byte flags and the count; seen in `perf annotate`), which at the ~10
/// members of a typical candidate costs little beside the candidate's cache misses.
#[inline(always)]
fn test_members(
    store: &ParticleStore,
    r: Range<usize>,
    rf: [f32; 6],
    lowest: f32,
    t: f32,
    flags: &mut [u8],
) -> (usize, [f32; 6], [f32; 6], f32) {
    let n = flags.len();
    let [c0, c1, c2, c3, c4, c5] = store.offsets(r.clone()).map(|c| &c[..n]);
    let death = &store.death[r][..n];
    let (mut lo, mut hi) = ([f32::INFINITY; 6], [f32::NEG_INFINITY; 6]);
    let mut min_death = f32::INFINITY;
    let mut deaths = 0usize;
    for k in 0..n {
        let o = [c0[k], c1[k], c2[k], c3[k], c4[k], c5[k]];
        let dy =
            rf[0] * o[0] + rf[1] * o[1] + rf[2] * o[2] + rf[3] * o[3] + rf[4] * o[4] + rf[5] * o[5];
        let gone = (death[k] <= t) | (dy < lowest);
        flags[k] = u8::from(gone);
        deaths += usize::from(gone);
        for j in 0..6 {
            let (l, h) = if gone {
                (f32::INFINITY, f32::NEG_INFINITY)
            } else {
                (o[j], o[j])
            };
            lo[j] = if l < lo[j] { l } else { lo[j] };
            hi[j] = if h > hi[j] { h } else { hi[j] };
        }
        let d = if gone { f32::INFINITY } else { death[k] };
        min_death = if d < min_death { d } else { min_death };
    }
    (deaths, lo, hi, min_death)
}

impl Clusters {
    /// No clusters, rigid (the paper's motion model).
    pub fn new() -> Self {
        Self::default()
    }

    /// No clusters, moving by Φ of `shape` ([`crate::motion`]).
    pub fn with_shape(shape: PhiShape) -> Self {
        Self {
            shape,
            ..Self::default()
        }
    }

    /// Φ of `c` now.
    #[inline]
    pub fn phi_of(&self, c: u32) -> Phi {
        self.phi.get(self.shape, c as usize, self.age[c as usize])
    }

    /// Time since slot `c`'s last rebase (its birth, a merge, a split or a death), s: the `τ`
    /// of the linear model's error estimate ([`crate::tree::rules`]).
    #[inline]
    pub fn time_since_rebase(&self, c: u32) -> f64 {
        self.age[c as usize]
    }

    /// Is slot `c` a live cluster?
    #[inline]
    pub fn is_alive(&self, c: u32) -> bool {
        self.alive.get(c as usize).copied().unwrap_or(false)
    }

    /// The live clusters' slots, ascending.
    pub fn live_slots(&self) -> impl Iterator<Item = u32> + '_ {
        (0..self.slots() as u32).filter(|&c| self.alive[c as usize])
    }

    /// The ROI (precedence index) cluster `c` belongs to.
    pub fn roi_of(&self, c: u32) -> usize {
        self.roi[c as usize] as usize
    }

    /// Cluster `c`'s total mass.
    pub fn mass_of(&self, c: u32) -> f64 {
        self.mass[c as usize]
    }

    /// Live clusters.
    pub fn live(&self) -> usize {
        self.live
    }

    /// Slots (live and free): the range to iterate.
    pub fn slots(&self) -> usize {
        self.alive.len()
    }

    /// Number of members of `c`.
    #[inline]
    pub fn size(&self, c: u32) -> usize {
        self.count[c as usize] as usize
    }

    /// The store slots of `c`'s members.
    #[inline]
    pub fn members(&self, c: u32) -> Range<usize> {
        let s = self.start[c as usize] as usize;
        s..s + self.count[c as usize] as usize
    }

    /// Centre of `c` as `f64` triple.
    #[inline]
    pub fn centre_of(&self, c: u32) -> [f64; 3] {
        let c = c as usize;
        [self.centre[0][c], self.centre[1][c], self.centre[2][c]]
    }

    /// Velocity of `c`.
    #[inline]
    pub fn velocity_of(&self, c: u32) -> [f64; 3] {
        let c = c as usize;
        [
            self.velocity[0][c],
            self.velocity[1][c],
            self.velocity[2][c],
        ]
    }

    /// Mean particle mass of `c` (used by mass bands and mass axes).
    #[inline]
    pub fn mean_mass(&self, c: u32) -> f32 {
        (self.mass[c as usize] / self.size(c).max(1) as f64) as f32
    }

    /// The frame (`centre + bias`) of `c`: position xyz, velocity xyz.
    #[inline]
    pub fn frame(&self, c: u32) -> [f64; 6] {
        let i = c as usize;
        let b = self.bias[i];
        [
            self.centre[0][i] + b[0],
            self.centre[1][i] + b[1],
            self.centre[2][i] + b[2],
            self.velocity[0][i] + b[3],
            self.velocity[1][i] + b[4],
            self.velocity[2][i] + b[5],
        ]
    }

    /// Absolute state of the member of cluster `c` at store slot `s`: the centre's state plus
    /// Φ applied to the member's deviation at the rebase (bias plus offset).
    #[inline]
    pub fn member_state(&self, store: &ParticleStore, c: u32, s: usize) -> ([f64; 3], [f64; 3]) {
        let i = c as usize;
        let d0 = self.reference_deviation(store, c, s);
        let d = if self.shape == PhiShape::Identity {
            d0
        } else {
            self.phi_of(c).apply(d0)
        };
        let pos = std::array::from_fn(|a| self.centre[a][i] + d[a]);
        let vel = std::array::from_fn(|a| self.velocity[a][i] + d[3 + a]);
        (pos, vel)
    }

    /// The deviation from the centre, at the last rebase, of the member of `c` at store slot
    /// `s`: bias plus offset (position xyz, velocity xyz). Φ maps it to the deviation now.
    #[inline]
    fn reference_deviation(&self, store: &ParticleStore, c: u32, s: usize) -> [f64; 6] {
        let b = self.bias[c as usize];
        std::array::from_fn(|j| {
            let o = if j < 3 {
                store.pos[j][s]
            } else {
                store.vel[j - 3][s]
            };
            b[j] + f64::from(o)
        })
    }

    /// The motion model these clusters move by (rigid exactly when Φ is the identity).
    pub fn model(&self) -> crate::motion::MotionModel {
        if self.shape == PhiShape::Identity {
            crate::motion::MotionModel::Rigid
        } else {
            crate::motion::MotionModel::Linear
        }
    }

    /// Kicks the members of `c`: the member at store slot `s` changes velocity by `dv(s)`,
    /// which enters its stored offsets through `Φ⁻¹`. Φ is symplectic (a product of the
    /// variational leapfrog's kicks and drifts), so `Φ⁻¹ = −J Φᵀ J` and, with `Φ = [[I + X, P],
    /// [Y, V]]`, `Φ⁻¹·(0, Δv) = (−Pᵀ Δv, (I + X)ᵀ Δv)`: nothing is inverted. The offset box
    /// widens to hold the new offsets. (The N-body near field, [`crate::system::near_field`].)
    pub(crate) fn kick_members(
        &mut self,
        store: &mut ParticleStore,
        c: u32,
        dv: impl Fn(usize) -> [f64; 3],
    ) {
        let phi = self.phi_of(c);
        let i = c as usize;
        for s in self.members(c) {
            let v = dv(s);
            for a in 0..3 {
                let dx = -(phi.p[0][a] * v[0] + phi.p[1][a] * v[1] + phi.p[2][a] * v[2]);
                let dw = v[a] + phi.x[0][a] * v[0] + phi.x[1][a] * v[1] + phi.x[2][a] * v[2];
                store.pos[a][s] += dx as f32;
                store.vel[a][s] += dw as f32;
                let (x, w) = (store.pos[a][s], store.vel[a][s]);
                self.off_lo[i][a] = self.off_lo[i][a].min(x);
                self.off_hi[i][a] = self.off_hi[i][a].max(x);
                self.off_lo[i][3 + a] = self.off_lo[i][3 + a].min(w);
                self.off_hi[i][3 + a] = self.off_hi[i][3 + a].max(w);
            }
        }
    }

    /// Absolute bounds of `c`'s members' positions now (from the offset box, through Φ).
    pub fn position_bounds(&self, c: u32) -> ([f64; 3], [f64; 3]) {
        let i = c as usize;
        let b = self.bias[i];
        let lo: [f64; 6] = std::array::from_fn(|j| b[j] + f64::from(self.off_lo[i][j]));
        let hi: [f64; 6] = std::array::from_fn(|j| b[j] + f64::from(self.off_hi[i][j]));
        let (lo, hi) = if self.shape == PhiShape::Identity {
            ([lo[0], lo[1], lo[2]], [hi[0], hi[1], hi[2]])
        } else {
            self.phi_of(c).bound(lo, hi)
        };
        let c3 = self.centre_of(c);
        (
            std::array::from_fn(|a| c3[a] + lo[a]),
            std::array::from_fn(|a| c3[a] + hi[a]),
        )
    }

    /// Rebases `c` (linear model): writes each member's current deviation from the centre
    /// into its offset, with no bias, and restarts Φ at the identity. O(members); a no-op for
    /// rigid clusters and for clusters rebased this step. Every membership change rebases
    /// first, so joins, merges and deaths work on plain offsets.
    pub(crate) fn rebase(&mut self, store: &mut ParticleStore, c: u32) {
        let i = c as usize;
        if self.shape == PhiShape::Identity || self.age[i] == 0.0 {
            return;
        }
        let phi = self.phi_of(c);
        let (mut lo, mut hi) = ([f32::INFINITY; 6], [f32::NEG_INFINITY; 6]);
        for s in self.members(c) {
            let d = phi
                .apply(self.reference_deviation(store, c, s))
                .map(|x| x as f32);
            for a in 0..3 {
                store.pos[a][s] = d[a];
                store.vel[a][s] = d[3 + a];
            }
            for j in 0..6 {
                lo[j] = lo[j].min(d[j]);
                hi[j] = hi[j].max(d[j]);
            }
        }
        self.bias[i] = [0.0; 6];
        self.off_lo[i] = lo;
        self.off_hi[i] = hi;
        self.phi.reset(self.shape, i);
        self.age[i] = 0.0;
    }

    /// Switches every cluster to Φ of `shape`: each live cluster is rebased first (its
    /// members' deviations written into their offsets, Φ the identity), so no member moves.
    pub(crate) fn set_shape(&mut self, store: &mut ParticleStore, shape: PhiShape) {
        for c in 0..self.slots() as u32 {
            if self.alive[c as usize] {
                self.rebase(store, c);
            }
        }
        self.shape = shape;
        self.phi = PhiStore::default();
        for slot in 0..self.slots() {
            self.phi.push(shape, slot);
        }
        self.age.iter_mut().for_each(|a| *a = 0.0);
    }

    /// The member at store slot `s` of `c`, whole.
    fn member(&self, store: &ParticleStore, c: u32, s: usize) -> MemberState {
        let (pos, vel) = self.member_state(store, c, s);
        MemberState {
            id: store.id[s],
            pos,
            vel,
            mass: store.mass[s],
            death: store.death[s],
        }
    }

    /// Sets the grid-cell box that `c`'s relocation test compares its centre with.
    #[inline]
    pub(crate) fn set_cell(&mut self, c: u32, lo: [f32; 3], hi: [f32; 3]) {
        for a in 0..3 {
            self.cell_lo[a][c as usize] = lo[a];
            self.cell_hi[a][c as usize] = hi[a];
        }
    }

    fn alloc(&mut self) -> u32 {
        self.live += 1;
        if let Some(c) = self.free.pop() {
            self.alive[c as usize] = true;
            return c;
        }
        let c = self.alive.len() as u32;
        for a in 0..3 {
            self.centre[a].push(0.0);
            self.velocity[a].push(0.0);
            self.cell_lo[a].push(f32::NEG_INFINITY);
            self.cell_hi[a].push(f32::INFINITY);
        }
        self.bias.push([0.0; 6]);
        self.mass.push(0.0);
        self.start.push(NONE);
        self.count.push(0);
        self.class.push(0);
        self.alive.push(true);
        self.node.push(NONE);
        self.leaf_slot.push(NONE);
        self.roi.push(0);
        self.off_lo.push([0.0; 6]);
        self.off_hi.push([0.0; 6]);
        self.phi.push(self.shape, c as usize);
        self.age.push(0.0);
        self.min_death.push(f32::INFINITY);
        c
    }

    /// A block of `2^class` store slots: a freed one of that class, or new slots at the end.
    fn block_alloc(&mut self, store: &mut ParticleStore, class: u8) -> u32 {
        let k = class as usize;
        if k >= self.free_blocks.len() {
            self.free_blocks.resize(k + 1, Vec::new());
        }
        match self.free_blocks[k].pop() {
            Some(s) => s,
            None => store.grow(1 << class) as u32,
        }
    }

    /// Gives `c` a block, or a larger one, that holds `n` members (members move, in order).
    fn reserve(&mut self, store: &mut ParticleStore, c: u32, n: usize) {
        let i = c as usize;
        if self.start[i] != NONE && n <= 1 << self.class[i] {
            return;
        }
        let class = class_for(n);
        let start = self.block_alloc(store, class);
        if self.start[i] != NONE {
            store.copy_range(
                self.start[i] as usize,
                start as usize,
                self.count[i] as usize,
            );
            self.free_blocks[self.class[i] as usize].push(self.start[i]);
        }
        self.start[i] = start;
        self.class[i] = class;
    }

    /// Frees an empty cluster's slot and its block.
    pub(crate) fn release(&mut self, c: u32) {
        let i = c as usize;
        debug_assert_eq!(self.count[i], 0);
        debug_assert!(self.alive[i]);
        if self.start[i] != NONE {
            self.free_blocks[self.class[i] as usize].push(self.start[i]);
            self.start[i] = NONE;
        }
        self.alive[i] = false;
        for a in 0..3 {
            self.centre[a][i] = 0.0;
            self.velocity[a][i] = 0.0;
            self.cell_lo[a][i] = f32::NEG_INFINITY;
            self.cell_hi[a][i] = f32::INFINITY;
        }
        self.bias[i] = [0.0; 6];
        self.mass[i] = 0.0;
        self.node[i] = NONE;
        self.live -= 1;
        self.free.push(c);
    }

    /// A new cluster of one particle.
    pub(crate) fn create(&mut self, store: &mut ParticleStore, m: &MemberState) -> u32 {
        self.form(store, std::slice::from_ref(m), false)
    }

    /// Adds particle `m` to `c`. With `adopt_velocity` (the emitter rule of §5.1) the particle
    /// takes the cluster's velocity instead of averaging its own in.
    pub(crate) fn join(
        &mut self,
        store: &mut ParticleStore,
        c: u32,
        m: &MemberState,
        adopt_velocity: bool,
    ) {
        let i = c as usize;
        self.rebase(store, c);
        let n = self.count[i] as usize;
        self.reserve(store, c, n + 1);
        let s = self.start[i] as usize + n;
        let (wc, wp) = weights(self.mass[i], f64::from(m.mass), n, 1);
        let f = self.frame(c);
        for a in 0..3 {
            let x = m.pos[a];
            let old = self.centre[a][i];
            let new = (wc * old + wp * x) / (wc + wp);
            self.centre[a][i] = new;
            self.bias[i][a] += old - new;
            let off = (x - f[a]) as f32;
            store.pos[a][s] = off;
            self.off_lo[i][a] = self.off_lo[i][a].min(off);
            self.off_hi[i][a] = self.off_hi[i][a].max(off);
            let v = m.vel[a];
            let voff = if adopt_velocity {
                // The particle moves with the centre: offset cancels the bias.
                -self.bias[i][3 + a] as f32
            } else {
                let old = self.velocity[a][i];
                let new = (wc * old + wp * v) / (wc + wp);
                self.velocity[a][i] = new;
                self.bias[i][3 + a] += old - new;
                (v - f[3 + a]) as f32
            };
            store.vel[a][s] = voff;
            self.off_lo[i][3 + a] = self.off_lo[i][3 + a].min(voff);
            self.off_hi[i][3 + a] = self.off_hi[i][3 + a].max(voff);
        }
        store.mass[s] = m.mass;
        store.death[s] = m.death;
        store.id[s] = m.id;
        store.add_live(1);
        self.mass[i] += f64::from(m.mass);
        self.min_death[i] = self.min_death[i].min(m.death);
        self.count[i] += 1;
    }

    /// Merges `b` into `a` (or `a` into `b`, whichever is smaller is rewritten) and returns the
    /// surviving cluster. The other slot is released. Momentum and mass are conserved exactly in
    /// the centre state (f64); member offsets are rewritten in f32.
    pub(crate) fn absorb(&mut self, store: &mut ParticleStore, a: u32, b: u32) -> u32 {
        let (keep, gone) = if self.size(a) >= self.size(b) {
            (a, b)
        } else {
            (b, a)
        };
        let (k, g) = (keep as usize, gone as usize);
        // Linear clusters are rebased first, then merged as rigid ones. (Keeping the larger
        // one's Φ and mapping the absorbed members through Φ_k⁻¹·Φ_g was measured slower on
        // the large fountain: un-rebased clusters keep old Φs whose bounds through the offset
        // box grow loose, and the cull and merge tests then visit many more clusters.)
        self.rebase(store, keep);
        self.rebase(store, gone);
        let (wk, wg) = weights(self.mass[k], self.mass[g], self.size(keep), self.size(gone));
        let fk = self.frame(keep);
        let fg = self.frame(gone);
        let (vel_keep, vel_gone) = (self.velocity_of(keep), self.velocity_of(gone));
        for ax in 0..3 {
            let old = self.centre[ax][k];
            let new = (wk * old + wg * self.centre[ax][g]) / (wk + wg);
            self.centre[ax][k] = new;
            self.bias[k][ax] += old - new;
            let old = self.velocity[ax][k];
            let new = (wk * old + wg * self.velocity[ax][g]) / (wk + wg);
            self.velocity[ax][k] = new;
            self.bias[k][3 + ax] += old - new;
        }
        // The kept frame did not move; rewrite the absorbed members into it, at the end of
        // the kept block: two streams, one per column.
        let (nk, ng) = (self.size(keep), self.size(gone));
        self.reserve(store, keep, nk + ng);
        let d: [f64; 6] = std::array::from_fn(|j| fg[j] - fk[j]);
        let (src, dst) = (self.start[g] as usize, self.start[k] as usize + nk);
        for ax in 0..3 {
            let (dp, dv) = (d[ax], d[3 + ax]);
            for j in 0..ng {
                store.pos[ax][dst + j] = (f64::from(store.pos[ax][src + j]) + dp) as f32;
                store.vel[ax][dst + j] = (f64::from(store.vel[ax][src + j]) + dv) as f32;
            }
        }
        let (glo, ghi) = (self.off_lo[g], self.off_hi[g]);
        for (ax, shift) in d.iter().enumerate() {
            self.off_lo[k][ax] = self.off_lo[k][ax].min((f64::from(glo[ax]) + shift) as f32);
            self.off_hi[k][ax] = self.off_hi[k][ax].max((f64::from(ghi[ax]) + shift) as f32);
        }
        self.finish_absorb(store, keep, gone, vel_keep, vel_gone);
        keep
    }

    /// What every merge ends with: the absorbed members' ids, masses and deaths follow their
    /// offsets into the kept block, the counts, mass and death bound add up, the merge is
    /// logged (α the kept cluster, β the absorbed one, with their centre velocities before
    /// the merge), and the absorbed slot is released.
    fn finish_absorb(
        &mut self,
        store: &mut ParticleStore,
        keep: u32,
        gone: u32,
        vel_a: [f64; 3],
        vel_b: [f64; 3],
    ) {
        let (k, g) = (keep as usize, gone as usize);
        let (nk, ng) = (self.size(keep), self.size(gone));
        let (src, dst) = (self.start[g] as usize, self.start[k] as usize + nk);
        store.mass.copy_within(src..src + ng, dst);
        store.death.copy_within(src..src + ng, dst);
        store.id.copy_within(src..src + ng, dst);
        self.count[k] += ng as u32;
        self.count[g] = 0;
        let (mk, mg) = (self.mass[k], self.mass[g]);
        if let Some(log) = self.merge_log.as_mut() {
            log.push(MergeRecord {
                mass_a: mk,
                mass_b: mg,
                vel_a,
                vel_b,
                vel_merged: [
                    self.velocity[0][k],
                    self.velocity[1][k],
                    self.velocity[2][k],
                ],
            });
        }
        self.mass[k] += mg;
        self.min_death[k] = self.min_death[k].min(self.min_death[g]);
        self.release(gone);
    }

    /// Removes the member at store slot `s` of `c` (it dies): the block's last member moves
    /// into its slot, and the centre moves to the remaining members' centre while the frame
    /// stays. Returns true when `c` is left empty (the caller releases it).
    pub(crate) fn remove_member(&mut self, store: &mut ParticleStore, c: u32, s: usize) -> bool {
        let i = c as usize;
        // The member's deviation at the rebase (bias + offset): the centre moves by Φ of the
        // reference-space shift, the bias by the shift, so no other member is rewritten.
        let d0 = self.reference_deviation(store, c, s);
        let mp = f64::from(store.mass[s]);
        let n = self.count[i] as usize;
        let rest = self.mass[i] - mp;
        let last = self.start[i] as usize + n - 1;
        if s != last {
            store.copy_slot(last, s);
        }
        self.count[i] -= 1;
        store.remove_live(1);
        if n == 1 {
            self.mass[i] = 0.0;
        } else if rest > 1e-9 * self.mass[i] || self.mass[i] == 0.0 {
            // Subtract the member from the weighted mean: O(1), no member rewritten. The
            // remaining members' mean deviation is μ = −w·d0/(W − w).
            let (wc, wp) = if self.mass[i] > 0.0 {
                (self.mass[i], mp)
            } else {
                (n as f64, 1.0)
            };
            let mu = d0.map(|x| -wp * x / (wc - wp));
            let phi = self.phi_of(c);
            self.shift_mean(c, &phi, mu);
            self.mass[i] = rest.max(0.0);
        } else {
            // Only zero-mass members remain: their equal-weight centre, from scratch.
            self.recentre(store, c);
        }
        n == 1
    }

    /// Removes every member of `c` that is dead at time `t` (death time passed, or below the
    /// `floor` plane). Returns the deaths (their ids go to `dead` when given); an emptied
    /// cluster is left for the caller to release. `flags` is scratch.
    ///
    /// Two passes; only the first reads the survivors:
    /// * **Test** (`f32`, branch-free, over the contiguous block): each member's height through
    ///   Φ's height row and its death time give a dead flag; the survivors' offset box and
    ///   death bound are gathered on the way with branch-free selects, so the cluster's
    ///   candidate test tightens at no extra pass.
    /// * **Remove** (scalar, only where something died): from the end, a dead member's slot
    ///   takes the block's last member (already tested), and the dead members' weighted
    ///   deviations are summed. The centre then moves by Φ of the survivors' mean deviation,
    ///   which is minus the dead ones' sum over the survivors' weight (the members' weighted
    ///   deviations sum to zero about the centre), so no survivor's data is re-read (the pass
    ///   still walks the flags). That sum is zero only to the rounding of the `f32` offsets,
    ///   and the difference divides it by the survivors' weight: where that weight is too
    ///   small for the difference to be exact (only tracers left, or nearly all the mass
    ///   gone), the centre is recomputed from the survivors.
    ///
    /// A linear cluster is not rebased: removing members leaves the others' reference offsets
    /// and Φ valid.
    pub(crate) fn cull_members(
        &mut self,
        store: &mut ParticleStore,
        c: u32,
        t: f32,
        floor: f64,
        flags: &mut Vec<u8>,
        mut dead: Option<&mut Vec<u64>>,
    ) -> usize {
        let i = c as usize;
        let phi = self.phi_of(c);
        let row = phi.row(1);
        let b = self.bias[i];
        let base = self.centre[1][i] + (0..6).map(|j| row[j] * b[j]).sum::<f64>();
        let rf = row.map(|x| x as f32);
        let lowest = (floor - base) as f32;
        let r = self.members(c);
        flags.clear();
        flags.resize(r.len(), 0);
        let (deaths, lo, hi, min_death) = crate::dynamics::vectorised(
            #[inline(always)]
            || test_members(store, r.clone(), rf, lowest, t, flags),
        );
        if deaths == 0 {
            self.off_lo[i] = lo;
            self.off_hi[i] = hi;
            self.min_death[i] = min_death;
            return 0;
        }
        let mut end = r.end;
        // The dead members' weighted and unweighted deviations at the rebase, and mass.
        let (mut wd, mut sd, mut ud) = (0.0f64, [0.0f64; 6], [0.0f64; 6]);
        for s in r.clone().rev() {
            if flags[s - r.start] == 0 {
                continue;
            }
            if let Some(d) = dead.as_deref_mut() {
                d.push(store.id[s]);
            }
            let m = f64::from(store.mass[s]);
            let d0 = self.reference_deviation(store, c, s);
            wd += m;
            for j in 0..6 {
                sd[j] += m * d0[j];
                ud[j] += d0[j];
            }
            end -= 1;
            if s != end {
                store.copy_slot(end, s);
            }
        }
        let left = end - r.start;
        store.remove_live(deaths);
        self.count[i] = left as u32;
        if left == 0 {
            self.mass[i] = 0.0;
            return deaths;
        }
        let rest = self.mass[i] - wd;
        self.off_lo[i] = lo;
        self.off_hi[i] = hi;
        self.min_death[i] = min_death;
        if self.mass[i] == 0.0 {
            // Tracers: equal weights, the survivors' mean is −(Σ dead)/left.
            let mu = ud.map(|x| -x / left as f64);
            self.shift_mean(c, &phi, mu);
        } else if rest > 1e-9 * self.mass[i] {
            let mu = sd.map(|x| -x / rest);
            self.shift_mean(c, &phi, mu);
            self.mass[i] = rest;
        } else {
            // Only (nearly) massless members remain: their centre, from scratch.
            self.recentre(store, c);
        }
        deaths
    }

    /// Asks for what [`Clusters::cull_members`] reads of `c`: its block's offset columns and
    /// death times, and its centre, bias, Φ, offset box, mass and counts. Candidates are
    /// scattered through the store and the cluster arrays, so a loop over them waits on one
    /// cache miss after another unless it asks a few candidates ahead.
    #[inline(always)]
    pub(crate) fn prefetch_cull(&self, store: &ParticleStore, c: u32) {
        use crate::dynamics::prefetch;
        let i = c as usize;
        let s = self.start[i] as usize;
        if s < store.slots() {
            for col in store.pos.iter().chain(&store.vel) {
                prefetch(&col[s], 1);
            }
            prefetch(&store.death[s], 1);
            prefetch(&store.mass[s], 1);
        }
        for a in 0..3 {
            prefetch(&self.centre[a][i], 1);
            prefetch(&self.velocity[a][i], 1);
        }
        prefetch(&self.bias[i], 1);
        prefetch(&self.off_lo[i], 1);
        prefetch(&self.off_hi[i], 1);
        prefetch(&self.mass[i], 1);
        prefetch(&self.count[i], 1);
        prefetch(&self.age[i], 1);
        prefetch(&self.min_death[i], 1);
        if let Some(b) = self.phi.blocks.get(i / crate::motion::LANES) {
            prefetch(b, std::mem::size_of_val(b).div_ceil(64));
        }
    }

    /// Recomputes `c`'s centre from its members, keeping the frame (so no offset is rewritten),
    /// and tightens its offset box and death bound. One streaming pass over the block; under
    /// the linear model the centre moves by Φ of the mean shift ([`Clusters::shift_mean`]).
    pub(crate) fn recentre(&mut self, store: &mut ParticleStore, c: u32) {
        let i = c as usize;
        let r = self.members(c);
        let total_mass: f64 = store.mass[r.clone()].iter().map(|&m| f64::from(m)).sum();
        let use_mass = total_mass > 0.0;
        let (mut w, mut sp, mut sv) = (0.0f64, [0.0f64; 3], [0.0f64; 3]);
        let (mut lo, mut hi) = ([f32::INFINITY; 6], [f32::NEG_INFINITY; 6]);
        for s in r.clone() {
            let wi = if use_mass {
                f64::from(store.mass[s])
            } else {
                1.0
            };
            w += wi;
            for a in 0..3 {
                let (x, v) = (store.pos[a][s], store.vel[a][s]);
                sp[a] += wi * f64::from(x);
                sv[a] += wi * f64::from(v);
                lo[a] = lo[a].min(x);
                hi[a] = hi[a].max(x);
                lo[3 + a] = lo[3 + a].min(v);
                hi[3 + a] = hi[3 + a].max(v);
            }
        }
        let min_death = store.death[r].iter().copied().fold(f32::INFINITY, f32::min);
        if w > 0.0 {
            // The members' mean deviation at the rebase is μ = bias + mean offset; the
            // centre moves by Φ·μ and the bias becomes −(mean offset).
            let b = self.bias[i];
            let mu: [f64; 6] =
                std::array::from_fn(|j| b[j] + if j < 3 { sp[j] / w } else { sv[j - 3] / w });
            let phi = self.phi_of(c);
            self.shift_mean(c, &phi, mu);
            self.off_lo[i] = lo;
            self.off_hi[i] = hi;
        }
        self.mass[i] = total_mass;
        self.min_death[i] = min_death;
    }

    /// Moves `c`'s centre to where its members' mean now is, when that mean deviates by `mu`
    /// at the rebase (reference coordinates): the centre moves by Φ·μ and the bias by −μ,
    /// so every member's state is unchanged. (Rigid: Φ = I, the frame stays put.) `phi` is
    /// `c`'s Φ, which the caller has at hand.
    fn shift_mean(&mut self, c: u32, phi: &Phi, mu: [f64; 6]) {
        let i = c as usize;
        let d = if self.shape == PhiShape::Identity {
            mu
        } else {
            phi.apply(mu)
        };
        for a in 0..3 {
            self.centre[a][i] += d[a];
            self.velocity[a][i] += d[3 + a];
        }
        for (b, m) in self.bias[i].iter_mut().zip(mu) {
            *b -= m;
        }
    }

    /// Dissolves `c`: appends its members' absolute states (f64) to `out` and releases the
    /// slot and its block.
    pub(crate) fn dissolve(
        &mut self,
        store: &mut ParticleStore,
        c: u32,
        out: &mut Vec<MemberState>,
    ) {
        for s in self.members(c) {
            out.push(self.member(store, c, s));
        }
        store.remove_live(self.size(c));
        self.count[c as usize] = 0;
        self.release(c);
    }

    /// A new cluster from member states (absolute, f64): the centre is their weighted mean,
    /// offsets are written relative to it into a fresh block. With `adopt_first` (the emitter
    /// rule of §5.1) every member takes the first one's velocity.
    pub(crate) fn form(
        &mut self,
        store: &mut ParticleStore,
        states: &[MemberState],
        adopt_first: bool,
    ) -> u32 {
        debug_assert!(!states.is_empty());
        let c = self.alloc();
        let i = c as usize;
        let n = states.len();
        self.start[i] = NONE;
        self.count[i] = 0;
        self.reserve(store, c, n);
        let mass: f64 = states.iter().map(|s| f64::from(s.mass)).sum();
        let equal = mass <= 0.0;
        let w = if equal { n as f64 } else { mass };
        let mut cp = [0.0f64; 3];
        let mut cv = [0.0f64; 3];
        for s in states {
            let wi = if equal { 1.0 } else { f64::from(s.mass) };
            for a in 0..3 {
                cp[a] += wi * s.pos[a];
                cv[a] += wi * s.vel[a];
            }
        }
        for a in 0..3 {
            cp[a] /= w;
            cv[a] = if adopt_first {
                states[0].vel[a]
            } else {
                cv[a] / w
            };
            if n == 1 {
                // The mean of one state is that state: m·x/m can be an ulp off in f64.
                (cp[a], cv[a]) = (states[0].pos[a], states[0].vel[a]);
            }
            self.centre[a][i] = cp[a];
            self.velocity[a][i] = cv[a];
        }
        self.bias[i] = [0.0; 6];
        self.phi.reset(self.shape, i);
        self.age[i] = 0.0;
        let (mut lo, mut hi) = ([f32::INFINITY; 6], [f32::NEG_INFINITY; 6]);
        let mut min_death = f32::INFINITY;
        let base = self.start[i] as usize;
        for (k, s) in states.iter().enumerate() {
            let j = base + k;
            for a in 0..3 {
                let off = (s.pos[a] - cp[a]) as f32;
                let voff = if adopt_first {
                    0.0
                } else {
                    (s.vel[a] - cv[a]) as f32
                };
                store.pos[a][j] = off;
                store.vel[a][j] = voff;
                lo[a] = lo[a].min(off);
                hi[a] = hi[a].max(off);
                lo[3 + a] = lo[3 + a].min(voff);
                hi[3 + a] = hi[3 + a].max(voff);
            }
            store.mass[j] = s.mass;
            store.death[j] = s.death;
            store.id[j] = s.id;
            min_death = min_death.min(s.death);
        }
        store.add_live(n);
        self.count[i] = n as u32;
        self.mass[i] = mass;
        self.off_lo[i] = lo;
        self.off_hi[i] = hi;
        self.min_death[i] = min_death;
        c
    }

    /// Moves `c`'s centre (position and velocity) to `centre`/`velocity` without moving any
    /// member: the bias absorbs the difference. Used to make a split conserve the parent's mass
    /// moments exactly in f64.
    pub(crate) fn shift_centre(&mut self, c: u32, centre: [f64; 3], velocity: [f64; 3]) {
        let i = c as usize;
        for a in 0..3 {
            self.bias[i][a] += self.centre[a][i] - centre[a];
            self.bias[i][3 + a] += self.velocity[a][i] - velocity[a];
            self.centre[a][i] = centre[a];
            self.velocity[a][i] = velocity[a];
        }
    }

    /// Compacts the store when the layout has decayed: once the store holds more than twice
    /// as many slots as live particles (and at least 4096), every live cluster's members are
    /// copied, in cluster order, into a fresh store with blocks just large enough. Amortised
    /// O(1) a particle: it runs only after the store has doubled past the live count.
    pub(crate) fn compact(&mut self, store: &mut ParticleStore) -> bool {
        if store.slots() <= 4096 || store.slots() <= 2 * store.len() {
            return false;
        }
        let mut fresh = ParticleStore::new();
        let next_id = store.next_raw();
        for c in 0..self.slots() {
            if !self.alive[c] {
                continue;
            }
            let n = self.count[c] as usize;
            let class = class_for(n);
            let start = fresh.grow(1 << class);
            let src = self.start[c] as usize;
            for a in 0..3 {
                fresh.pos[a][start..start + n].copy_from_slice(&store.pos[a][src..src + n]);
                fresh.vel[a][start..start + n].copy_from_slice(&store.vel[a][src..src + n]);
            }
            fresh.mass[start..start + n].copy_from_slice(&store.mass[src..src + n]);
            fresh.death[start..start + n].copy_from_slice(&store.death[src..src + n]);
            fresh.id[start..start + n].copy_from_slice(&store.id[src..src + n]);
            self.start[c] = start as u32;
            self.class[c] = class;
        }
        fresh.add_live(store.len());
        fresh.take_ids(next_id as usize);
        *store = fresh;
        for list in &mut self.free_blocks {
            list.clear();
        }
        true
    }

    /// Total momentum (Σ M·V) and mass of the live clusters, in f64.
    pub fn momentum(&self) -> ([f64; 3], f64) {
        let mut p = [0.0; 3];
        let mut m = 0.0;
        for c in 0..self.slots() {
            if self.alive[c] {
                for (a, pa) in p.iter_mut().enumerate() {
                    *pa += self.mass[c] * self.velocity[a][c];
                }
                m += self.mass[c];
            }
        }
        (p, m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::field::{FieldForces, Wind};
    use crate::motion::MotionModel;
    use glam::Vec3;

    fn member(id: u64, x: f64, v: f64) -> MemberState {
        MemberState {
            id,
            pos: [x, 1.0 + 0.3 * x, -0.2 * x],
            vel: [v, 5.0 - v, 0.5 * v],
            mass: 1.0 + (id % 3) as f32,
            death: f32::INFINITY,
        }
    }

    fn states(cl: &Clusters, store: &ParticleStore) -> Vec<(u64, [f64; 3], [f64; 3])> {
        let mut out = Vec::new();
        for c in (0..cl.slots() as u32).filter(|&c| cl.alive[c as usize]) {
            for s in cl.members(c) {
                let (p, v) = cl.member_state(store, c, s);
                out.push((store.id[s], p, v));
            }
        }
        out.sort_by_key(|e| e.0);
        out
    }

    /// Two clusters advanced apart for a while (so their Φ differ from the identity and from
    /// each other), then merged: every member's state must be what it was.
    fn merge_keeps_member_states(model: MotionModel) -> f64 {
        let forces = FieldForces::new(
            Vec3::new(0.0, -9.81, 0.0),
            Some(0.05),
            Some(Wind {
                base: Vec3::new(0.4, 0.0, 0.1),
                shear: Vec3::new(0.2, 0.0, 0.0),
            }),
        )
        .unwrap();
        let shape = PhiShape::of(model, &forces);
        let mut cl = Clusters::with_shape(shape);
        let mut store = ParticleStore::new();
        let a: Vec<MemberState> = (0..7)
            .map(|i| member(i, 0.1 * i as f64, 0.3 * i as f64))
            .collect();
        let b: Vec<MemberState> = (7..10)
            .map(|i| member(i, 0.5 + 0.1 * i as f64, -0.2 * i as f64))
            .collect();
        let ca = cl.form(&mut store, &a, false);
        let cb = cl.form(&mut store, &b, false);
        let (k32, k64) = (forces.kernel::<f32>(), forces.kernel::<f64>());
        let dt = 1.0 / 60.0;
        for step in 0..90 {
            cl.phi.advance(cl.shape, &k32, &cl.centre, &cl.velocity, dt);
            for age in &mut cl.age {
                *age += dt;
            }
            for c in 0..cl.slots() {
                let mut p = [cl.centre[0][c], cl.centre[1][c], cl.centre[2][c]];
                let mut v = [cl.velocity[0][c], cl.velocity[1][c], cl.velocity[2][c]];
                k64.advance::<true, true>(&mut p, &mut v, dt);
                for x in 0..3 {
                    cl.centre[x][c] = p[x];
                    cl.velocity[x][c] = v[x];
                }
            }
            if step == 40 {
                // One member dies half way: a's Φ and offsets stay, its bias moves.
                let s = cl.members(ca).start + 2;
                cl.remove_member(&mut store, ca, s);
            }
        }
        let before = states(&cl, &store);
        cl.absorb(&mut store, ca, cb);
        let after = states(&cl, &store);
        assert_eq!(cl.live(), 1);
        assert_eq!(before.len(), after.len());
        let mut worst = 0.0f64;
        for (x, y) in before.iter().zip(&after) {
            assert_eq!(x.0, y.0);
            for a in 0..3 {
                worst = worst
                    .max((x.1[a] - y.1[a]).abs())
                    .max((x.2[a] - y.2[a]).abs());
            }
        }
        worst
    }

    #[test]
    fn merging_keeps_every_members_state_under_both_models() {
        for model in [MotionModel::Rigid, MotionModel::Linear] {
            let worst = merge_keeps_member_states(model);
            // Offsets are f32 of deviations of a few metres.
            assert!(worst < 2e-6, "{model}: {worst:e}");
        }
    }
}
