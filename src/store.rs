//! The particle store: one `Vec` per field (structure of arrays) and stable ids.
//!
//! Two users, one layout. The no-SLOD baseline keeps it compact: absolute states, births
//! pushed at the end, deaths swap-removed. Under SLOD (§4.4) the columns are a *block arena*:
//! each cluster owns one contiguous block of slots (see [`crate::cluster`]), its members'
//! offsets from the cluster frame sit at the head of the block, and slots past a block's
//! member count are spare. A cluster step never touches the store (lazy deltas); merges move
//! the smaller cluster's range, deaths move one member inside a block, extraction streams.
//! [`ParticleStore::len`] is the number of live particles in both uses, and
//! [`ParticleStore::slots`] the length of the columns.

use crate::error::{finite, finite3, Result, SlodError};
use glam::Vec3;

pub(crate) mod prefault;

/// `u32::MAX`: "no cluster" / "no node".
pub const NONE: u32 = u32::MAX;

/// A particle's handle: unique over a simulation's life, handed out in birth order, never
/// reused, and stable while the engine moves the particle between clusters and store slots (as
/// rapier's handles are, unlike an index). Kill, get and set take it; an id that is not alive
/// (never born, or dead) is [`SlodError::NoSuchParticle`].
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[repr(transparent)]
#[serde(transparent)]
pub struct ParticleId(u64);

impl ParticleId {
    /// The id with number `raw` (ids count births from 0).
    pub const fn from_raw(raw: u64) -> Self {
        Self(raw)
    }

    /// Its number: the count of particles born before it.
    pub const fn raw(self) -> u64 {
        self.0
    }
}

impl std::fmt::Display for ParticleId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "#{}", self.0)
    }
}

/// A particle as the user hands it in (absolute state).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParticleInit {
    /// Position, metres.
    pub pos: Vec3,
    /// Velocity, metres per second.
    pub vel: Vec3,
    /// Mass, kilograms (>= 0).
    pub mass: f32,
    /// Simulated time at which the particle dies (`f32::INFINITY` for never).
    pub death_time: f32,
}

impl ParticleInit {
    /// Checks the state: finite position and velocity, mass >= 0, death time not NaN.
    ///
    /// ```
    /// use slod::store::ParticleInit;
    /// use glam::Vec3;
    /// let p = ParticleInit { pos: Vec3::ZERO, vel: Vec3::X, mass: 1.0, death_time: 2.0 };
    /// assert!(p.validate().is_ok());
    /// let bad = ParticleInit { mass: -1.0, ..p };
    /// assert!(bad.validate().is_err());
    /// ```
    pub fn validate(&self) -> Result<()> {
        finite3("particle position", self.pos)?;
        finite3("particle velocity", self.vel)?;
        finite("particle mass", "m", self.mass)?;
        if self.mass < 0.0 {
            return Err(SlodError::NegativeMass(self.mass));
        }
        if self.death_time.is_nan() {
            return Err(SlodError::NonFinite {
                what: "particle death time",
                component: "t",
                value: self.death_time,
            });
        }
        Ok(())
    }
}

/// An N-body body as the user hands it in: absolute `f64` state (the N-body engines integrate
/// in `f64`; under SLOD a member's offset from its cluster's frame and its mass are kept in
/// `f32`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Body {
    /// Position.
    pub pos: glam::DVec3,
    /// Velocity.
    pub vel: glam::DVec3,
    /// Mass (>= 0, at most `f32::MAX`; 0 for a test particle).
    pub mass: f64,
}

impl Body {
    /// Checks the state: finite position and velocity, a mass >= 0 that `f32` holds.
    pub fn validate(&self) -> Result<()> {
        for (what, v) in [("body position", self.pos), ("body velocity", self.vel)] {
            for (component, x) in ["x", "y", "z"].into_iter().zip(v.to_array()) {
                if !x.is_finite() {
                    return Err(SlodError::NonFinite {
                        what,
                        component,
                        value: x as f32,
                    });
                }
            }
        }
        if !(self.mass >= 0.0 && self.mass <= f64::from(f32::MAX)) {
            return Err(SlodError::BadParameter {
                name: "body mass",
                value: self.mass,
                why: "must be >= 0 and at most f32::MAX",
            });
        }
        Ok(())
    }
}

/// A batch of new particles in structure-of-arrays form, as emitters write it: the baseline
/// appends the columns as they are, SLOD cuts them into ready-made clusters.
#[derive(Debug, Clone, Default)]
pub struct ParticleBatch {
    /// Positions per axis.
    pub pos: [Vec<f32>; 3],
    /// Velocities per axis.
    pub vel: [Vec<f32>; 3],
    /// Masses.
    pub mass: Vec<f32>,
    /// Death times.
    pub death: Vec<f32>,
}

impl ParticleBatch {
    /// Particles in the batch.
    pub fn len(&self) -> usize {
        self.mass.len()
    }

    /// True when the batch holds none.
    pub fn is_empty(&self) -> bool {
        self.mass.is_empty()
    }

    /// Empties the batch, keeping its capacity.
    pub fn clear(&mut self) {
        for a in 0..3 {
            self.pos[a].clear();
            self.vel[a].clear();
        }
        self.mass.clear();
        self.death.clear();
    }

    /// Grows every column by `n` zeroed slots and returns the first new index.
    pub fn grow(&mut self, n: usize) -> usize {
        let at = self.len();
        for a in 0..3 {
            self.pos[a].resize(at + n, 0.0);
            self.vel[a].resize(at + n, 0.0);
        }
        self.mass.resize(at + n, 0.0);
        self.death.resize(at + n, 0.0);
        at
    }

    /// Particle `i` as a [`ParticleInit`].
    pub fn get(&self, i: usize) -> ParticleInit {
        ParticleInit {
            pos: Vec3::new(self.pos[0][i], self.pos[1][i], self.pos[2][i]),
            vel: Vec3::new(self.vel[0][i], self.vel[1][i], self.vel[2][i]),
            mass: self.mass[i],
            death_time: self.death[i],
        }
    }
}

/// Structure-of-arrays particle storage.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct ParticleStore {
    /// Position (absolute, or offset from the owning cluster's frame), per axis.
    pub(crate) pos: [Vec<f32>; 3],
    /// Velocity (absolute, or offset from the owning cluster's frame), per axis.
    pub(crate) vel: [Vec<f32>; 3],
    /// Mass.
    pub(crate) mass: Vec<f32>,
    /// Simulated time of death.
    pub(crate) death: Vec<f32>,
    /// Stable id, unique over the store's life, assigned in spawn order.
    pub(crate) id: Vec<u64>,
    live: usize,
    next_id: u64,
}

impl ParticleStore {
    /// An empty store.
    ///
    /// ```
    /// let s = slod::store::ParticleStore::new();
    /// assert!(s.is_empty());
    /// ```
    pub fn new() -> Self {
        Self::default()
    }

    /// Live particles.
    pub fn len(&self) -> usize {
        self.live
    }

    /// True when no particle is alive.
    pub fn is_empty(&self) -> bool {
        self.live == 0
    }

    /// Length of the columns: live particles plus, under SLOD, spare block slots.
    pub fn slots(&self) -> usize {
        self.mass.len()
    }

    /// The id the next spawned particle will get (its number = particles ever spawned).
    pub fn next_id(&self) -> ParticleId {
        ParticleId(self.next_id)
    }

    /// [`ParticleStore::next_id`]'s number.
    pub(crate) fn next_raw(&self) -> u64 {
        self.next_id
    }

    /// Hands out `n` consecutive ids and returns the first.
    pub(crate) fn take_ids(&mut self, n: usize) -> u64 {
        let first = self.next_id;
        self.next_id += n as u64;
        first
    }

    /// Appends a checked particle (compact use) and returns its index.
    pub(crate) fn spawn(&mut self, p: &ParticleInit) -> Result<usize> {
        p.validate()?;
        let i = self.slots();
        for a in 0..3 {
            self.pos[a].push(p.pos[a]);
            self.vel[a].push(p.vel[a]);
        }
        self.mass.push(p.mass);
        self.death.push(p.death_time);
        let id = self.take_ids(1);
        self.id.push(id);
        self.live += 1;
        Ok(i)
    }

    /// Appends a batch as it is (compact use): the columns are copied, ids handed out in order.
    pub(crate) fn append(&mut self, b: &ParticleBatch) {
        let first = self.take_ids(b.len());
        self.append_with_ids(b, first);
    }

    /// Appends batch `b` (compact use) with ids `first..`, handed out by someone else's
    /// store: one copy a column.
    pub(crate) fn append_with_ids(&mut self, b: &ParticleBatch, first: u64) {
        for a in 0..3 {
            self.pos[a].extend_from_slice(&b.pos[a]);
            self.vel[a].extend_from_slice(&b.vel[a]);
        }
        self.mass.extend_from_slice(&b.mass);
        self.death.extend_from_slice(&b.death);
        self.id.extend(first..first + b.len() as u64);
        self.live += b.len();
    }

    /// Removes the particles at `dead` (ascending, distinct) by moving the last particle into
    /// each place, highest first (compact use), column by column: one pass over a column per
    /// call, not nine scattered swaps a particle.
    pub(crate) fn swap_remove_all(&mut self, dead: &[u32]) {
        fn column<T: Copy>(col: &mut Vec<T>, dead: &[u32]) {
            let mut len = col.len();
            for &d in dead.iter().rev() {
                len -= 1;
                col[d as usize] = col[len];
            }
            col.truncate(len);
        }
        for a in 0..3 {
            column(&mut self.pos[a], dead);
            column(&mut self.vel[a], dead);
        }
        column(&mut self.mass, dead);
        column(&mut self.death, dead);
        column(&mut self.id, dead);
        self.live -= dead.len();
    }

    /// Grows the columns by `n` spare slots (block use) and returns the first.
    pub(crate) fn grow(&mut self, n: usize) -> usize {
        let at = self.slots();
        for a in 0..3 {
            self.pos[a].resize(at + n, 0.0);
            self.vel[a].resize(at + n, 0.0);
        }
        self.mass.resize(at + n, 0.0);
        self.death.resize(at + n, 0.0);
        self.id.resize(at + n, u64::MAX);
        at
    }

    /// Copies slot `src` to slot `dst` in every column (one member moving inside its block:
    /// plain assignments, not seven `memmove` calls).
    #[inline]
    pub(crate) fn copy_slot(&mut self, src: usize, dst: usize) {
        for a in 0..3 {
            self.pos[a][dst] = self.pos[a][src];
            self.vel[a][dst] = self.vel[a][src];
        }
        self.mass[dst] = self.mass[src];
        self.death[dst] = self.death[src];
        self.id[dst] = self.id[src];
    }

    /// The six offset columns (position xyz, velocity xyz) of the slots `r`, as slices of one
    /// length: what the passes over a cluster's block stream through.
    #[inline]
    pub(crate) fn offsets(&self, r: std::ops::Range<usize>) -> [&[f32]; 6] {
        [
            &self.pos[0][r.clone()],
            &self.pos[1][r.clone()],
            &self.pos[2][r.clone()],
            &self.vel[0][r.clone()],
            &self.vel[1][r.clone()],
            &self.vel[2][r],
        ]
    }

    /// Slot `s`'s six offsets (position xyz, velocity xyz): a member's row of the GPU
    /// composition data.
    #[inline]
    pub(crate) fn six(&self, s: usize) -> [f32; 6] {
        [
            self.pos[0][s],
            self.pos[1][s],
            self.pos[2][s],
            self.vel[0][s],
            self.vel[1][s],
            self.vel[2][s],
        ]
    }

    /// Copies `len` slots from `src` to `dst` in every column (ranges may overlap).
    #[inline]
    pub(crate) fn copy_range(&mut self, src: usize, dst: usize, len: usize) {
        for a in 0..3 {
            self.pos[a].copy_within(src..src + len, dst);
            self.vel[a].copy_within(src..src + len, dst);
        }
        self.mass.copy_within(src..src + len, dst);
        self.death.copy_within(src..src + len, dst);
        self.id.copy_within(src..src + len, dst);
    }

    /// Appends slot `s` of `from` (every column) as a live particle.
    pub(crate) fn push_slot(&mut self, from: &ParticleStore, s: usize) {
        for a in 0..3 {
            self.pos[a].push(from.pos[a][s]);
            self.vel[a].push(from.vel[a][s]);
        }
        self.mass.push(from.mass[s]);
        self.death.push(from.death[s]);
        self.id.push(from.id[s]);
        self.live += 1;
    }

    /// Makes room in every column for `additional` more slots at once.
    pub(crate) fn reserve(&mut self, additional: usize) {
        for a in 0..3 {
            self.pos[a].reserve(additional);
            self.vel[a].reserve(additional);
        }
        self.mass.reserve(additional);
        self.death.reserve(additional);
        self.id.reserve(additional);
    }

    /// Where the next `slots` slots past the columns' length lie, `(address, bytes)` a
    /// column: spare capacity, for [`prefault::Prefault`] (the capacity must hold them).
    pub(crate) fn spare_spans(&self, slots: usize) -> [(usize, usize); 9] {
        fn span<T>(v: &Vec<T>, slots: usize) -> (usize, usize) {
            debug_assert!(v.len() + slots <= v.capacity());
            (
                v.as_ptr().addr() + std::mem::size_of_val(&v[..]),
                slots * std::mem::size_of::<T>(),
            )
        }
        let ([p0, p1, p2], [v0, v1, v2]) = (&self.pos, &self.vel);
        [
            span(p0, slots),
            span(p1, slots),
            span(p2, slots),
            span(v0, slots),
            span(v1, slots),
            span(v2, slots),
            span(&self.mass, slots),
            span(&self.death, slots),
            span(&self.id, slots),
        ]
    }

    /// Drops every slot from `n` on (block use: none of them live).
    pub(crate) fn truncate_slots(&mut self, n: usize) {
        for a in 0..3 {
            self.pos[a].truncate(n);
            self.vel[a].truncate(n);
        }
        self.mass.truncate(n);
        self.death.truncate(n);
        self.id.truncate(n);
    }

    /// Counts `n` particles as born (block use: their slots were written by the caller).
    #[inline]
    pub(crate) fn add_live(&mut self, n: usize) {
        self.live += n;
    }

    /// Asks the cache for slots `s..s + n` of every column (offsets, death times, masses and
    /// ids): a block about to be read or written all through (a cull, a dissolve, a new
    /// cluster's members), which a prefetch of its first line each would leave waiting on the
    /// rest.
    #[inline(always)]
    pub(crate) fn prefetch_block(&self, s: usize, n: usize) {
        use crate::dynamics::prefetch;
        if s >= self.slots() {
            return;
        }
        let n = n.min(self.slots() - s);
        let lines = (n * 4).div_ceil(64) + 1;
        for col in self.pos.iter().chain(&self.vel) {
            prefetch(&col[s], lines);
        }
        prefetch(&self.death[s], lines);
        prefetch(&self.mass[s], lines);
        prefetch(&self.id[s], 2 * lines);
    }

    /// Counts `n` particles as dead (block use).
    #[inline]
    pub(crate) fn remove_live(&mut self, n: usize) {
        self.live -= n;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A store of `n` particles whose every column holds its particle's number.
    fn numbered(n: usize) -> ParticleStore {
        let mut s = ParticleStore::new();
        for i in 0..n {
            let x = i as f32;
            s.spawn(&ParticleInit {
                pos: Vec3::new(x, x, x),
                vel: Vec3::new(x, x, x),
                mass: x,
                death_time: x + 1.0,
            })
            .unwrap();
        }
        s
    }

    #[test]
    fn removing_many_at_once_is_removing_each_highest_first() {
        for dead in [
            vec![],
            vec![0],
            vec![9],
            vec![0, 9],
            vec![2, 3, 7, 8, 9],
            vec![1, 4, 5],
        ] {
            let mut s = numbered(10);
            let ids = s.id.clone();
            // The reference: which particle ends where, by `Vec::swap_remove` highest first.
            let mut at: Vec<usize> = (0..10).collect();
            for &d in dead.iter().rev() {
                at.swap_remove(d as usize);
            }
            s.swap_remove_all(&dead);
            assert_eq!(s.len(), at.len(), "{dead:?}");
            for (j, &k) in at.iter().enumerate() {
                let x = k as f32;
                assert_eq!(s.id[j], ids[k], "{dead:?}");
                for a in 0..3 {
                    assert_eq!((s.pos[a][j], s.vel[a][j]), (x, x), "{dead:?}");
                }
                assert_eq!((s.mass[j], s.death[j]), (x, x + 1.0), "{dead:?}");
            }
            assert!(s.pos.iter().chain(&s.vel).all(|c| c.len() == at.len()));
            assert_eq!(
                (s.mass.len(), s.death.len(), s.id.len()),
                (at.len(), at.len(), at.len())
            );
        }
    }
}
