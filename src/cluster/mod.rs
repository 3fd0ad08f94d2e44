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

//!
//! The module by job (private submodules, each a file): `storage` (slots and blocks),
//! `membership` (form, join, absorb, remove, dissolve), `frames` (offsets through Φ, bounds,
//! rebasing and recentring) and `cull` (deaths inside a cluster).

mod cull;
mod forming;
mod frames;
pub(crate) use frames::deviation_box_of;
mod membership;
mod storage;

use crate::motion::{row_range, Phi, PhiShape, PhiStore};
use crate::store::{ParticleStore, NONE};
pub(crate) use forming::MemberColumns;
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

/// Bounds of a cluster's members' absolute states: `((position lo, hi), (velocity lo, hi))`
/// ([`Clusters::state_bounds`]).
pub type StateBounds = (([f64; 3], [f64; 3]), ([f64; 3], [f64; 3]));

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
    /// The time from which the cull must test the cluster against the floor again
    /// ([`crate::dynamics::descent`]): `-inf` (now) once members join, `+inf` for free slots;
    /// losing members leaves it valid.
    pub(crate) cull_due: Vec<f32>,
    /// The time from which the collision phase must test the cluster against the colliders
    /// again ([`crate::dynamics::descent::Approach`]), set as `cull_due` is.
    pub(crate) collide_due: Vec<f32>,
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
        self.member_state_by(self.phi_once(c).as_ref(), store, c, s)
    }

    /// `c`'s Φ for [`Clusters::member_state_by`], `None` under the rigid model: a loop over a
    /// block reads it once (gathering Φ from its lanes costs about what applying it to ten
    /// members does).
    #[inline]
    pub(crate) fn phi_once(&self, c: u32) -> Option<Phi> {
        (self.shape != PhiShape::Identity).then(|| self.phi_of(c))
    }

    /// [`Clusters::member_state`] with `c`'s Φ given (`None` for the identity), for loops over
    /// a block that read Φ once.
    #[inline]
    pub(crate) fn member_state_by(
        &self,
        phi: Option<&Phi>,
        store: &ParticleStore,
        c: u32,
        s: usize,
    ) -> ([f64; 3], [f64; 3]) {
        let i = c as usize;
        let d0 = self.reference_deviation(store, c, s);
        let d = phi.map_or(d0, |p| p.apply(d0));
        let pos = std::array::from_fn(|a| self.centre[a][i] + d[a]);
        let vel = std::array::from_fn(|a| self.velocity[a][i] + d[3 + a]);
        (pos, vel)
    }

    /// The position alone of [`Clusters::member_state_by`] (the same bits).
    #[inline]
    pub(crate) fn member_position_by(
        &self,
        phi: Option<&Phi>,
        store: &ParticleStore,
        c: u32,
        s: usize,
    ) -> [f64; 3] {
        let i = c as usize;
        let d0 = self.reference_deviation(store, c, s);
        let d = phi.map_or([d0[0], d0[1], d0[2]], |p| p.apply_position(d0));
        std::array::from_fn(|a| self.centre[a][i] + d[a])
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

    /// Sets the grid-cell box that `c`'s relocation test compares its centre with.
    #[inline]
    pub(crate) fn set_cell(&mut self, c: u32, lo: [f32; 3], hi: [f32; 3]) {
        for a in 0..3 {
            self.cell_lo[a][c as usize] = lo[a];
            self.cell_hi[a][c as usize] = hi[a];
        }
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
