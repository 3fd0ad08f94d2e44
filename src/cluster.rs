//! Clusters (§4.4): each simulated as one particle at its members' mass-weighted centre.
//!
//! Structure of arrays, one slot per cluster, freed slots reused through a free list. The centre
//! (`centre`, `velocity`) is kept in `f64`. Members keep their offsets (position and velocity)
//! in the store, relative to the cluster's *frame* `centre + bias`: a member's absolute state is
//! `centre + bias + offset`. A step moves only the centre, so it costs O(clusters) and equals
//! the paper's "apply Δp and Δv to every member" exactly (lazy deltas).
//!
//! Every change of membership keeps the frame fixed and moves the centre: joining, removing and
//! absorbing set the new mass-weighted centre and put the difference into `bias`, so the members
//! already there are never rewritten. Absorbing rewrites only the absorbed cluster's members
//! (the smaller one), so a particle is rewritten O(log max_cluster) times over its life.
//!
//! Weights are masses; a cluster whose members all have zero mass (tracers) uses equal weights.

use crate::store::{ParticleStore, NONE};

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

/// A member's absolute state in `f64`, used while re-forming clusters.
#[derive(Debug, Clone, Copy)]
pub(crate) struct MemberState {
    pub particle: u32,
    pub pos: [f64; 3],
    pub vel: [f64; 3],
    pub weight: f64,
}

/// All clusters, structure of arrays.
#[derive(Debug, Clone, Default)]
pub struct Clusters {
    /// Centre of mass, per axis.
    pub centre: [Vec<f64>; 3],
    /// Velocity of the centre of mass, per axis.
    pub velocity: [Vec<f64>; 3],
    /// Frame bias: member absolute state = centre + bias + offset (position xyz, velocity xyz).
    pub bias: Vec<[f64; 6]>,
    /// Total mass.
    pub mass: Vec<f64>,
    /// Member particle indices.
    pub members: Vec<Vec<u32>>,
    /// Member count (`members[c].len()`, kept in a compact array: merge searches read it for
    /// every candidate, and 4 bytes a cluster stay in cache where 24-byte `Vec` headers do not).
    pub count: Vec<u32>,
    /// Live flag per slot.
    pub alive: Vec<bool>,
    /// The k-D leaf holding the cluster.
    pub node: Vec<u32>,
    /// The ROI (index in precedence order) holding the cluster.
    pub roi: Vec<u32>,
    /// Lower corner of the members' position offsets (frame coordinates); may be loose.
    pub off_lo: Vec<[f32; 3]>,
    /// Upper corner of the members' position offsets (frame coordinates); may be loose.
    pub off_hi: Vec<[f32; 3]>,
    /// A lower bound on the members' death times.
    pub min_death: Vec<f32>,
    free: Vec<u32>,
    live: usize,
    /// When `Some`, every merge is recorded here (tests of §6.2's bounds).
    pub merge_log: Option<Vec<MergeRecord>>,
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
    /// No clusters.
    pub fn new() -> Self {
        Self::default()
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

    /// Absolute state of member particle `p` of cluster `c`.
    #[inline]
    pub fn member_state(&self, store: &ParticleStore, c: u32, p: u32) -> ([f64; 3], [f64; 3]) {
        let f = self.frame(c);
        let p = p as usize;
        let pos = std::array::from_fn(|a| f[a] + f64::from(store.pos[a][p]));
        let vel = std::array::from_fn(|a| f[3 + a] + f64::from(store.vel[a][p]));
        (pos, vel)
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
        }
        self.bias.push([0.0; 6]);
        self.mass.push(0.0);
        self.members.push(Vec::new());
        self.count.push(0);
        self.alive.push(true);
        self.node.push(NONE);
        self.roi.push(0);
        self.off_lo.push([0.0; 3]);
        self.off_hi.push([0.0; 3]);
        self.min_death.push(f32::INFINITY);
        c
    }

    /// Frees an empty cluster's slot.
    pub(crate) fn release(&mut self, c: u32) {
        let i = c as usize;
        debug_assert!(self.members[i].is_empty());
        debug_assert!(self.alive[i]);
        self.alive[i] = false;
        for a in 0..3 {
            self.centre[a][i] = 0.0;
            self.velocity[a][i] = 0.0;
        }
        self.bias[i] = [0.0; 6];
        self.mass[i] = 0.0;
        self.node[i] = NONE;
        self.live -= 1;
        self.free.push(c);
    }

    /// A new cluster of one unowned particle `p` (its stored state is absolute).
    pub(crate) fn create(&mut self, store: &mut ParticleStore, p: u32) -> u32 {
        let c = self.alloc();
        let (i, pi) = (c as usize, p as usize);
        for a in 0..3 {
            self.centre[a][i] = f64::from(store.pos[a][pi]);
            self.velocity[a][i] = f64::from(store.vel[a][pi]);
            store.pos[a][pi] = 0.0;
            store.vel[a][pi] = 0.0;
        }
        self.bias[i] = [0.0; 6];
        self.mass[i] = f64::from(store.mass[pi]);
        self.off_lo[i] = [0.0; 3];
        self.off_hi[i] = [0.0; 3];
        self.min_death[i] = store.death[pi];
        self.members[i].push(p);
        self.count[i] = 1;
        store.owner[pi] = c;
        store.slot[pi] = 0;
        c
    }

    /// Adds unowned particle `p` (absolute stored state) to `c`. With `adopt_velocity` (the
    /// emitter rule of §5.1) the particle takes the cluster's velocity instead of averaging its
    /// own in.
    pub(crate) fn join(&mut self, store: &mut ParticleStore, c: u32, p: u32, adopt_velocity: bool) {
        let (i, pi) = (c as usize, p as usize);
        let n = self.members[i].len();
        let (wc, wp) = weights(self.mass[i], f64::from(store.mass[pi]), n, 1);
        let f = self.frame(c);
        for a in 0..3 {
            let x = f64::from(store.pos[a][pi]);
            let old = self.centre[a][i];
            let new = (wc * old + wp * x) / (wc + wp);
            self.centre[a][i] = new;
            self.bias[i][a] += old - new;
            let off = (x - f[a]) as f32;
            store.pos[a][pi] = off;
            self.off_lo[i][a] = self.off_lo[i][a].min(off);
            self.off_hi[i][a] = self.off_hi[i][a].max(off);
            let v = f64::from(store.vel[a][pi]);
            if adopt_velocity {
                // The particle moves with the centre: offset cancels the bias.
                store.vel[a][pi] = -self.bias[i][3 + a] as f32;
            } else {
                let old = self.velocity[a][i];
                let new = (wc * old + wp * v) / (wc + wp);
                self.velocity[a][i] = new;
                self.bias[i][3 + a] += old - new;
                store.vel[a][pi] = (v - f[3 + a]) as f32;
            }
        }
        self.mass[i] += f64::from(store.mass[pi]);
        self.min_death[i] = self.min_death[i].min(store.death[pi]);
        store.owner[pi] = c;
        store.slot[pi] = n as u32;
        self.members[i].push(p);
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
        let (wk, wg) = weights(self.mass[k], self.mass[g], self.size(keep), self.size(gone));
        let fk = self.frame(keep);
        let fg = self.frame(gone);
        let vel_a = self.velocity_of(a);
        let vel_b = self.velocity_of(b);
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
        // The kept frame did not move; rewrite the absorbed members into it.
        let d: [f64; 6] = std::array::from_fn(|j| fg[j] - fk[j]);
        let moved = std::mem::take(&mut self.members[g]);
        let base = self.members[k].len() as u32;
        for (n, &p) in moved.iter().enumerate() {
            let pi = p as usize;
            for ax in 0..3 {
                store.pos[ax][pi] = (f64::from(store.pos[ax][pi]) + d[ax]) as f32;
                store.vel[ax][pi] = (f64::from(store.vel[ax][pi]) + d[3 + ax]) as f32;
            }
            store.owner[pi] = keep;
            store.slot[pi] = base + n as u32;
        }
        let (glo, ghi) = (self.off_lo[g], self.off_hi[g]);
        for (ax, shift) in d.iter().take(3).enumerate() {
            self.off_lo[k][ax] = self.off_lo[k][ax].min((f64::from(glo[ax]) + shift) as f32);
            self.off_hi[k][ax] = self.off_hi[k][ax].max((f64::from(ghi[ax]) + shift) as f32);
        }
        self.members[k].extend_from_slice(&moved);
        self.count[k] = self.members[k].len() as u32;
        self.count[g] = 0;
        let mut recycled = moved;
        recycled.clear();
        self.members[g] = recycled;
        let record = MergeRecord {
            mass_a: if keep == a {
                self.mass[k]
            } else {
                self.mass[g]
            },
            mass_b: if keep == a {
                self.mass[g]
            } else {
                self.mass[k]
            },
            vel_a,
            vel_b,
            vel_merged: self.velocity_of(keep),
        };
        if let Some(log) = self.merge_log.as_mut() {
            log.push(record);
        }
        self.mass[k] += self.mass[g];
        self.min_death[k] = self.min_death[k].min(self.min_death[g]);
        self.release(gone);
        keep
    }

    /// Takes member at `slot` out of `c`, leaving the particle with its *absolute* state stored
    /// and no owner. The centre moves to the remaining members' centre; the frame stays.
    /// Returns true when `c` is left empty (the caller releases it).
    pub(crate) fn take_member(&mut self, store: &mut ParticleStore, c: u32, slot: usize) -> bool {
        let i = c as usize;
        let p = self.members[i][slot];
        let pi = p as usize;
        let (pos, vel) = self.member_state(store, c, p);
        let mp = f64::from(store.mass[pi]);
        let n = self.members[i].len();
        let rest = self.mass[i] - mp;
        self.members[i].swap_remove(slot);
        self.count[i] -= 1;
        if let Some(&moved) = self.members[i].get(slot) {
            store.slot[moved as usize] = slot as u32;
        }
        if n == 1 {
            self.mass[i] = 0.0;
        } else if rest > 1e-9 * self.mass[i] || self.mass[i] == 0.0 {
            // Subtract the member from the weighted centre: O(1), no member rewritten.
            let (wc, wp) = if self.mass[i] > 0.0 {
                (self.mass[i], mp)
            } else {
                (n as f64, 1.0)
            };
            for a in 0..3 {
                let old = self.centre[a][i];
                let new = (wc * old - wp * pos[a]) / (wc - wp);
                self.centre[a][i] = new;
                self.bias[i][a] += old - new;
                let old = self.velocity[a][i];
                let new = (wc * old - wp * vel[a]) / (wc - wp);
                self.velocity[a][i] = new;
                self.bias[i][3 + a] += old - new;
            }
            self.mass[i] = rest.max(0.0);
        } else {
            // Only zero-mass members remain: their equal-weight centre, from scratch.
            self.recentre(store, c);
        }
        for a in 0..3 {
            store.pos[a][pi] = pos[a] as f32;
            store.vel[a][pi] = vel[a] as f32;
        }
        store.owner[pi] = NONE;
        self.members[i].is_empty()
    }

    /// Recomputes `c`'s centre from its members, keeping the frame (so no offset is rewritten),
    /// and tightens its offset box and death bound.
    pub(crate) fn recentre(&mut self, store: &ParticleStore, c: u32) {
        let i = c as usize;
        let f = self.frame(c);
        let (mut w, mut sp, mut sv) = (0.0f64, [0.0f64; 3], [0.0f64; 3]);
        let mut total_mass = 0.0;
        for &p in &self.members[i] {
            total_mass += f64::from(store.mass[p as usize]);
        }
        let use_mass = total_mass > 0.0;
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        let mut min_death = f32::INFINITY;
        for &p in &self.members[i] {
            let pi = p as usize;
            let wi = if use_mass {
                f64::from(store.mass[pi])
            } else {
                1.0
            };
            w += wi;
            for a in 0..3 {
                sp[a] += wi * f64::from(store.pos[a][pi]);
                sv[a] += wi * f64::from(store.vel[a][pi]);
                lo[a] = lo[a].min(store.pos[a][pi]);
                hi[a] = hi[a].max(store.pos[a][pi]);
            }
            min_death = min_death.min(store.death[pi]);
        }
        if w > 0.0 {
            for a in 0..3 {
                self.centre[a][i] = f[a] + sp[a] / w;
                self.velocity[a][i] = f[3 + a] + sv[a] / w;
                self.bias[i][a] = f[a] - self.centre[a][i];
                self.bias[i][3 + a] = f[3 + a] - self.velocity[a][i];
            }
            self.off_lo[i] = lo;
            self.off_hi[i] = hi;
        }
        self.mass[i] = total_mass;
        self.min_death[i] = min_death;
    }

    /// Dissolves `c`: returns its members' absolute states (f64) and releases the slot. The
    /// particles are left unowned; their stored offsets are stale until re-formed.
    pub(crate) fn dissolve(&mut self, store: &ParticleStore, c: u32, out: &mut Vec<MemberState>) {
        let i = c as usize;
        let use_mass = self.mass[i] > 0.0;
        let members = std::mem::take(&mut self.members[i]);
        for &p in &members {
            let (pos, vel) = self.member_state(store, c, p);
            let m = f64::from(store.mass[p as usize]);
            out.push(MemberState {
                particle: p,
                pos,
                vel,
                weight: if use_mass { m } else { 1.0 },
            });
        }
        let mut recycled = members;
        recycled.clear();
        self.members[i] = recycled;
        self.count[i] = 0;
        self.release(c);
    }

    /// A new cluster from member states (absolute, f64): centre is their weighted mean, offsets
    /// are rewritten relative to it.
    pub(crate) fn form(&mut self, store: &mut ParticleStore, states: &[MemberState]) -> u32 {
        debug_assert!(!states.is_empty());
        let c = self.alloc();
        let i = c as usize;
        let mut w: f64 = states.iter().map(|s| s.weight).sum();
        let equal = w <= 0.0;
        if equal {
            w = states.len() as f64;
        }
        let mut cp = [0.0f64; 3];
        let mut cv = [0.0f64; 3];
        for s in states {
            let wi = if equal { 1.0 } else { s.weight };
            for a in 0..3 {
                cp[a] += wi * s.pos[a];
                cv[a] += wi * s.vel[a];
            }
        }
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        let mut mass = 0.0;
        let mut min_death = f32::INFINITY;
        for a in 0..3 {
            cp[a] /= w;
            cv[a] /= w;
            self.centre[a][i] = cp[a];
            self.velocity[a][i] = cv[a];
        }
        self.bias[i] = [0.0; 6];
        for (n, s) in states.iter().enumerate() {
            let pi = s.particle as usize;
            for a in 0..3 {
                let off = (s.pos[a] - cp[a]) as f32;
                store.pos[a][pi] = off;
                store.vel[a][pi] = (s.vel[a] - cv[a]) as f32;
                lo[a] = lo[a].min(off);
                hi[a] = hi[a].max(off);
            }
            mass += f64::from(store.mass[pi]);
            min_death = min_death.min(store.death[pi]);
            store.owner[pi] = c;
            store.slot[pi] = n as u32;
            self.members[i].push(s.particle);
        }
        self.count[i] = states.len() as u32;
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
