//! Loose particles: particles simulated one by one in a flat SoA array, by the no-SLOD
//! baseline's own kernel (DESIGN "singletons are not clusters").
//!
//! The baseline ([`crate::system::BaselineSim`]) keeps all its particles here. Under SLOD
//! ([`crate::system::SlodSim`]) a particle is loose while the ROI that the master node gives it
//! (§4.1) does not cluster: its maximum cluster size is 1, or `auto` mode found that clustering
//! does not pay there; or, in still air, while it finishes its fall after its cluster reached the
//! floor (`src/system/field/floor.rs`). A one-member cluster would cost a centre, a Φ, a block, a
//! leaf entry and a relocation test; a loose particle costs what it costs without SLOD, so k = 1
//! is the baseline.
//!
//! One pass a step: the field kernel over SoA `f32` lanes (packed SIMD after inlining), over
//! chunks, on the pool or the calling thread as measured ([`HandOff`]), colliders and deaths
//! tested in the same chunk while it is in cache;
//! deaths are then removed by swap from the top, so a step moves only the dead.
//!
//! Beside the flat array, the survivors of linear clusters that reached the floor under a
//! turbulent wind live in floor groups, stepped through their cluster's wind expansion
//! ([`crate::system::floor_groups`]); every accessor here sees both.

use crate::cluster::MemberState;
use crate::collider::Collider;
use crate::dynamics::hand_off::HandOff;
use crate::dynamics::{
    field::FieldForces, par_chunks6_above, CHUNK, PAR_MIN, TURBULENT_CHUNK, TURBULENT_PAR_MIN,
};
use crate::roi::Aabb;
use crate::store::{ParticleBatch, ParticleStore};
use crate::system::floor_groups::FloorGroups;
use glam::Vec3;

/// Where a loose particle is: its index in the flat array, or its slot among the floor groups.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum LooseAt {
    /// Index in the flat array.
    Flat(usize),
    /// Slot in the floor groups' store.
    Grouped(usize),
}

/// A flat array of particles with absolute states.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct LooseParticles {
    /// Absolute states, compact (live particles only, in no particular order).
    pub(crate) store: ParticleStore,
    /// Indices of the particles the last [`LooseParticles::advance`] found dead, ascending.
    #[serde(skip)]
    dead: Vec<u32>,
    /// Whether [`LooseParticles::advance`] runs on the pool, measured.
    #[serde(skip)]
    hand_off: HandOff,
    /// Survivors of linear clusters that reached the floor under a turbulent wind.
    #[serde(default)]
    groups: FloorGroups,
    /// The flat array's next pages, faulted in on an idle core ([`crate::store::prefault`]).
    #[serde(skip)]
    prefault: crate::store::prefault::Prefault,
}

impl LooseParticles {
    /// Particles held (the flat array's and the floor groups').
    pub fn len(&self) -> usize {
        self.store.len() + self.groups.len()
    }

    /// True when none is held.
    pub fn is_empty(&self) -> bool {
        self.store.is_empty() && self.groups.is_empty()
    }

    /// Keeps the flat array's next pages faulted in ([`crate::store::prefault`]): for an
    /// owner to call before its serial phases.
    pub(crate) fn prefault_ahead(&mut self) {
        self.prefault.ahead(&mut self.store);
    }

    /// Particles in the flat array (indices `0..flat_len()`).
    pub(crate) fn flat_len(&self) -> usize {
        self.store.len()
    }

    /// The floor groups.
    pub fn floor_groups(&self) -> &FloorGroups {
        &self.groups
    }

    /// Makes the particles `keep` (indices into the slices, ascending) of a dissolved
    /// cluster's block a floor group, its wind expansion evaluated at the next step: absolute
    /// states from `states` (position xyz, then velocity xyz), masses, death times and ids
    /// from the block's columns.
    pub(crate) fn add_floor_group(
        &mut self,
        states: &[Vec<f32>; 6],
        columns: (&[f32], &[f32], &[u64]),
        keep: &[u32],
    ) {
        self.groups.add(states, columns, keep, None);
    }

    /// Appends a batch with ids handed out by this array's store (the baseline's use).
    pub(crate) fn append_new(&mut self, b: &ParticleBatch) {
        self.store.append(b);
    }

    /// Appends batch `b` with ids `first..` (handed out by the caller: SLOD's clustered store
    /// counts them for both): one copy a column.
    pub(crate) fn append_with_ids(&mut self, b: &ParticleBatch, first: u64) {
        self.store.append_with_ids(b, first);
    }

    /// Appends a dissolved cluster's members after this step's [`LooseParticles::advance`]:
    /// `states` writes their absolute states into the six new tails (position xyz, then
    /// velocity xyz), and their masses, death times and ids are copied. Those dead already
    /// (below `floor`, or due to die at `t` or before) are recorded as
    /// [`LooseParticles::push_after_advance`] records one (their indices are the highest, so
    /// the dead stay ascending), and this step's [`LooseParticles::remove_dead`] takes them.
    pub(crate) fn append_dissolved(
        &mut self,
        (mass, death, id): (&[f32], &[f32], &[u64]),
        floor: f32,
        t: f32,
        states: impl FnOnce([&mut [f32]; 6]),
    ) {
        let s = &mut self.store;
        let (at, n) = (s.len(), mass.len());
        let [px, py, pz] = &mut s.pos;
        let [vx, vy, vz] = &mut s.vel;
        let mut tails = [px, py, pz, vx, vy, vz].map(|col| {
            col.resize(at + n, 0.0);
            &mut col[at..]
        });
        states(tails.each_mut().map(|col| &mut **col));
        s.mass.extend_from_slice(mass);
        s.death.extend_from_slice(death);
        s.id.extend_from_slice(id);
        s.add_live(n);
        let (y, dead) = (&s.pos[1][at..], &mut self.dead);
        crate::dynamics::vectorised(
            #[inline(always)]
            || dead_into(y, death, floor, t, at as u32, dead),
        );
    }

    /// Appends a member state (rounded to `f32`, the precision the kernel steps in).
    pub(crate) fn push(&mut self, m: &MemberState) {
        let (pos, vel) = (m.pos.map(|x| x as f32), m.vel.map(|x| x as f32));
        self.push_parts(pos, vel, m.mass, m.death, m.id);
    }

    /// Makes room for `additional` more particles at once, so that a run of pushes (a switch
    /// to loose, [`crate::system::field::DISSOLVE_S`]) does not grow the columns, and copy
    /// them, part-way.
    pub(crate) fn reserve(&mut self, additional: usize) {
        self.store.reserve(additional);
    }

    /// Appends a particle from its parts (`f32` states, as the kernel steps them).
    #[inline]
    pub(crate) fn push_parts(
        &mut self,
        pos: [f32; 3],
        vel: [f32; 3],
        mass: f32,
        death: f32,
        id: u64,
    ) {
        let s = &mut self.store;
        for a in 0..3 {
            s.pos[a].push(pos[a]);
            s.vel[a].push(vel[a]);
        }
        s.mass.push(mass);
        s.death.push(death);
        s.id.push(id);
        s.add_live(1);
    }

    /// Appends a member state after this step's [`LooseParticles::advance`] (a collision
    /// dissolved its cluster): recorded as dead at once if its death time is `t` or earlier or
    /// it is below `floor`, as `advance` would have found it. Its index is the highest, so the
    /// dead stay in ascending order.
    pub(crate) fn push_after_advance(&mut self, m: &MemberState, t: f32, floor: f32) {
        self.push(m);
        let i = self.store.len() - 1;
        if is_dead(self.store.pos[1][i], self.store.death[i], floor, t) {
            self.dead.push(i as u32);
        }
    }

    /// The store and index of the particle at `at`.
    fn slot(&self, at: LooseAt) -> (&ParticleStore, usize) {
        match at {
            LooseAt::Flat(i) => (&self.store, i),
            LooseAt::Grouped(s) => (self.groups.store(), s),
        }
    }

    /// The particle at `at` as a member state (its absolute state in `f64`).
    pub(crate) fn member(&self, at: LooseAt) -> MemberState {
        let (s, i) = self.slot(at);
        MemberState {
            id: s.id[i],
            pos: [s.pos[0][i], s.pos[1][i], s.pos[2][i]].map(f64::from),
            vel: [s.vel[0][i], s.vel[1][i], s.vel[2][i]].map(f64::from),
            mass: s.mass[i],
            death: s.death[i],
        }
    }

    /// Every particle as a member state: the flat array's, then the floor groups'.
    pub(crate) fn members(&self) -> impl Iterator<Item = MemberState> + '_ {
        self.places().map(|at| self.member(at))
    }

    /// Every particle's place: the flat array's, then the floor groups' (the order of
    /// [`LooseParticles::append_axes`]).
    pub(crate) fn places(&self) -> impl Iterator<Item = LooseAt> + '_ {
        (0..self.store.len())
            .map(LooseAt::Flat)
            .chain(self.groups.live_slots().map(LooseAt::Grouped))
    }

    /// Every particle's id, mass and six state numbers (position xyz, velocity xyz), in the
    /// order of [`LooseParticles::places`].
    pub(crate) fn rows(&self) -> impl Iterator<Item = (u64, f32, [f32; 6])> + '_ {
        self.places().map(|at| {
            let (s, i) = self.slot(at);
            (s.id[i], s.mass[i], s.six(i))
        })
    }

    /// Removes the particle at `at` (in the flat array the last one takes its index, in a
    /// floor group its group's last) and returns it. Not between an `advance` and its
    /// `remove_dead` (the dead's indices would move).
    pub(crate) fn take(&mut self, at: LooseAt) -> MemberState {
        debug_assert!(
            self.dead.is_empty(),
            "a removal between advance and remove_dead"
        );
        let m = self.member(at);
        match at {
            LooseAt::Flat(i) => self.store.swap_remove_all(&[i as u32]),
            LooseAt::Grouped(s) => self.groups.remove(s),
        }
        m
    }

    /// Where the particle with id `raw` is, if it is here (a linear scan: by-id calls are
    /// rare, and an index would have to follow every swap).
    pub(crate) fn index_of(&self, raw: u64) -> Option<LooseAt> {
        self.store
            .id
            .iter()
            .position(|&i| i == raw)
            .map(LooseAt::Flat)
            .or_else(|| self.groups.slot_of(raw).map(LooseAt::Grouped))
    }

    /// The position and velocity of the particle at `at`.
    pub(crate) fn state(&self, at: LooseAt) -> (Vec3, Vec3) {
        let (s, i) = self.slot(at);
        (
            Vec3::new(s.pos[0][i], s.pos[1][i], s.pos[2][i]),
            Vec3::new(s.vel[0][i], s.vel[1][i], s.vel[2][i]),
        )
    }

    /// Sets the position and velocity of the particle at `at`.
    pub(crate) fn set_state(&mut self, at: LooseAt, pos: Vec3, vel: Vec3) {
        match at {
            LooseAt::Flat(i) => {
                let s = &mut self.store;
                for a in 0..3 {
                    s.pos[a][i] = pos[a];
                    s.vel[a][i] = vel[a];
                }
            }
            LooseAt::Grouped(s) => self.groups.set_state(s, pos.into(), vel.into()),
        }
    }

    /// Positions (`vel` false) or velocities, appended to `out` per axis (the flat array's,
    /// then the floor groups').
    pub(crate) fn append_axes(&self, vel: bool, out: &mut [Vec<f32>; 3]) {
        let src = if vel {
            &self.store.vel
        } else {
            &self.store.pos
        };
        for (o, p) in out.iter_mut().zip(src) {
            o.extend_from_slice(p);
        }
        self.groups.append_axes(vel, out);
    }

    /// One step of `dt` under `forces`, then `colliders`; records as dead every particle whose
    /// death time is `t` (the time after the step) or earlier, or that is below `floor`.
    /// Returns the dead; [`LooseParticles::remove_dead`] removes them.
    pub(crate) fn advance(
        &mut self,
        forces: &FieldForces,
        colliders: &[Collider],
        floor: f32,
        t: f32,
        dt: f32,
    ) -> usize {
        // The step starts at `t − dt` (a turbulent wind moves with time).
        let start = f64::from(t) - f64::from(dt);
        let kernel = forces.kernel_at::<f32>(start);
        let shape = forces.shape();
        // Each collider's box first, as the clusters' test does (closed: it holds the shape):
        // a compare instead of the shape's distance for the particles clear of it. A
        // half-space's box reaches 10 km along the plane (`Collider::bounds`): beyond it a
        // loose particle is not tested, as a cluster is not.
        let boxes: Vec<Aabb> = colliders.iter().map(Collider::bounds).collect();
        // The floor groups' winds first: a member that leaves its group joins the flat array
        // before its pass.
        if let (Some(tk), false) = (kernel.turbulence.as_ref(), self.groups.is_empty()) {
            let finest = forces
                .turbulence
                .map_or(f32::INFINITY, |t| t.finest_length());
            let every = forces.jacobian_every(dt);
            self.groups
                .refresh(&kernel, tk, (every, finest), start, &mut self.store);
        }
        self.groups
            .step(&kernel, colliders, &boxes, floor, (start, t), dt);
        let s = &mut self.store;
        let [px, py, pz] = &mut s.pos;
        let [vx, vy, vz] = &mut s.vel;
        let death = &s.death;
        // A turbulent wind's step costs 20–50 times a plain one: smaller chunks, and the pool
        // from fewer particles on.
        let (chunk, par_min) = if kernel.is_turbulent() {
            (TURBULENT_CHUNK, TURBULENT_PAR_MIN)
        } else {
            (CHUNK, PAR_MIN)
        };
        let n = py.len();
        let dead = self.hand_off.run(n, par_min, |parallel| {
            par_chunks6_above(
                [px, py, pz, vx, vy, vz],
                chunk,
                if parallel { 0 } else { usize::MAX },
                |start, [px, py, pz, vx, vy, vz]| {
                    kernel.advance_all(shape, [px, &mut *py, pz, vx, vy, vz], dt);
                    resolve_colliders(colliders, &boxes, [px, &mut *py, pz, vx, vy, vz]);
                    // The chunk is still in L1: find its dead now.
                    let d = &death[start..start + py.len()];
                    crate::dynamics::vectorised(
                        #[inline(always)]
                        || dead_in(py, d, floor, t, start as u32),
                    )
                },
            )
        });
        self.dead.clear();
        for d in dead {
            self.dead.extend(d);
        }
        self.dead.len() + self.groups.dead_count()
    }

    /// Removes the particles the last [`LooseParticles::advance`] found dead, pushing their ids
    /// to `ids` when given. Returns how many.
    pub(crate) fn remove_dead(&mut self, mut ids: Option<&mut Vec<u64>>) -> usize {
        // Highest index first: each swap brings in a live particle from the top (whose index is
        // above every dead one left, so the ids read first are the dead's).
        if let Some(ids) = ids.as_mut() {
            ids.extend(self.dead.iter().rev().map(|&i| self.store.id[i as usize]));
        }
        self.store.swap_remove_all(&self.dead);
        let n = self.dead.len() + self.groups.dead_count();
        self.dead.clear();
        let grouped = self.groups.take_dead();
        match ids {
            Some(ids) => ids.extend(grouped),
            None => drop(grouped),
        }
        n
    }
}

/// Resolves every particle of the six columns (position xyz, velocity xyz) inside one of
/// `colliders` (none in most scenes), each collider's box `boxes` tested first.
#[inline]
pub(crate) fn resolve_colliders(colliders: &[Collider], boxes: &[Aabb], s: [&mut [f32]; 6]) {
    let [px, py, pz, vx, vy, vz] = s;
    for (k, b) in colliders.iter().zip(boxes) {
        for i in 0..py.len() {
            let p = Vec3::new(px[i], py[i], pz[i]);
            let near = p.cmpge(b.min).all() && p.cmple(b.max).all();
            if near && k.distance(p) < 0.0 {
                let (q, w) = k.resolve(p, Vec3::new(vx[i], vy[i], vz[i]));
                (px[i], py[i], pz[i]) = (q.x, q.y, q.z);
                (vx[i], vy[i], vz[i]) = (w.x, w.y, w.z);
            }
        }
    }
}

/// The indices (from `first`) of the particles at heights `y` with death times `death` that
/// are dead: below `floor`, or due to die at `t` or before, ascending.
///
/// Eight at a time: the eight tests as one vector compare, and a group with no death (most of
/// them: a step kills about 1 % of the fountain's particles) costs that and one well-predicted
/// branch. Inside a group with deaths the indices are written branch-free (each written, the
/// count moved by the test), since the floor survivors of a dissolved cluster die at a rate
/// no branch predicts. Against the branch-free loop over every particle it replaced (one
/// dependent store a particle into a zeroed chunk-sized buffer, not vectorised), a
/// microbenchmark of 4,096-particle chunks (2-core Xeon; this loop with its tests indexed):
/// 0.74 -> 0.34 ns a particle with 1.5 % dead, 0.64 -> 0.85 ns with every eighth dead; the
/// no-SLOD pass over the large fountain's 905k particles is of the first kind. The tests are a
/// zip over the group: written with `std::array::from_fn` they were left unvectorised (their
/// line 11.7 % of a no-SLOD large-fountain run's samples, ~1.5 % as a zip).
#[inline(always)]
fn dead_in(y: &[f32], death: &[f32], floor: f32, t: f32, first: u32) -> Vec<u32> {
    let mut out = Vec::new();
    dead_into(y, death, floor, t, first, &mut out);
    out
}

/// [`dead_in`] appending to `out` (a floor group's test, [`crate::system::floor_groups`],
/// reuses one buffer).
#[inline(always)]
pub(crate) fn dead_into(
    y: &[f32],
    death: &[f32],
    floor: f32,
    t: f32,
    first: u32,
    out: &mut Vec<u32>,
) {
    const GROUP: usize = 8;
    let n = y.len().min(death.len());
    let (y, death) = (&y[..n], &death[..n]);
    let mut k = 0;
    while k + GROUP <= n {
        let mut dead = [0u32; GROUP];
        let (yk, dk) = (&y[k..k + GROUP], &death[k..k + GROUP]);
        for ((d, &yy), &dd) in dead.iter_mut().zip(yk).zip(dk) {
            *d = u32::from(is_dead(yy, dd, floor, t));
        }
        if dead.iter().fold(0, |a, &b| a | b) != 0 {
            let mut idx = [0u32; GROUP];
            let mut m = 0;
            for (i, &d) in dead.iter().enumerate() {
                idx[m] = first + (k + i) as u32;
                m += d as usize;
            }
            // The whole group, then the survivors' tail cut: a fixed-length copy is two
            // vector stores, where `&idx[..m]` called `memcpy` for a few bytes (3.7 % of the
            // large fountain's linear dynamics samples, whose floor survivors die a fifth a
            // step).
            let len = out.len();
            out.extend_from_slice(&idx);
            out.truncate(len + m);
        }
        k += GROUP;
    }
    out.extend(
        (k..n)
            .filter(|&i| is_dead(y[i], death[i], floor, t))
            .map(|i| first + i as u32),
    );
}

/// The kill rule of a particle at height `y` with death time `death`, at time `t`: below the
/// `floor`, or due to die. Branch-free (`|`), so loops over it vectorise.
#[inline(always)]
pub(crate) fn is_dead(y: f32, death: f32, floor: f32, t: f32) -> bool {
    (y < floor) | (death <= t)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `dead_in` against a plain filter: every length around the group of eight, dead by the
    /// floor, by time, by both and by neither, sparse and dense, with an offset first index.
    #[test]
    fn the_dead_are_those_a_plain_filter_finds() {
        let (floor, t) = (0.0f32, 5.0f32);
        for n in [0usize, 1, 7, 8, 9, 15, 16, 17, 64, 100] {
            for every in [1usize, 2, 3, 8, 13, 1000] {
                let y: Vec<f32> = (0..n)
                    .map(|i| if i % every == 0 { -0.5 } else { 1.0 + i as f32 })
                    .collect();
                let death: Vec<f32> = (0..n)
                    .map(|i| if (i + 1) % (every + 2) == 0 { 4.0 } else { 9.0 })
                    .collect();
                let want: Vec<u32> = (0..n)
                    .filter(|&i| y[i] < floor || death[i] <= t)
                    .map(|i| 40 + i as u32)
                    .collect();
                let got = crate::dynamics::vectorised(|| dead_in(&y, &death, floor, t, 40));
                assert_eq!(got, want, "n = {n}, every = {every}");
            }
        }
    }

    /// `append_dissolved` appends every member after what the array held, each column from
    /// its own source; the dead among them (below the floor, or due) join the loose pass's
    /// dead in ascending order, and `remove_dead` then leaves exactly the survivors, each
    /// with its own state, mass, death time and id.
    #[test]
    fn append_dissolved_keeps_the_survivors_and_records_the_dead() {
        let (floor, t) = (0.0f32, 5.0f32);
        let mut l = LooseParticles::default();
        l.push_parts([9.0; 3], [9.0; 3], 9.0, 9.0, 99);
        l.push_parts([8.0; 3], [8.0; 3], 8.0, 8.0, 98);
        // The loose pass found the second one dead.
        l.dead.push(1);
        let n = 11;
        // Member k's state j is 10 j + k; members 2 and 7 are below the floor, 4 is due.
        let height = |k: usize| {
            if k == 2 || k == 7 {
                -1.0
            } else {
                10.0 + k as f32
            }
        };
        let mass: Vec<f32> = (0..n).map(|k| 100.0 + k as f32).collect();
        let death: Vec<f32> = (0..n).map(|k| if k == 4 { 5.0 } else { 200.0 }).collect();
        let id: Vec<u64> = (0..n as u64).map(|k| 1000 + k).collect();
        l.append_dissolved((&mass, &death, &id), floor, t, |cols| {
            for (j, col) in cols.into_iter().enumerate() {
                for (k, x) in col.iter_mut().enumerate() {
                    *x = if j == 1 {
                        height(k)
                    } else {
                        (10 * j + k) as f32
                    };
                }
            }
        });
        assert_eq!(l.len(), 2 + n);
        assert_eq!(l.dead, [1, 2 + 2, 2 + 4, 2 + 7]);
        let mut ids = Vec::new();
        assert_eq!(l.remove_dead(Some(&mut ids)), 4);
        ids.sort_unstable();
        assert_eq!(ids, [98, 1002, 1004, 1007]);
        assert_eq!(l.len(), 1 + n - 3);
        let mut kept: Vec<u64> = l.store.id.clone();
        kept.sort_unstable();
        let want: Vec<u64> = std::iter::once(99)
            .chain(
                (0..n as u64)
                    .filter(|k| ![2, 4, 7].contains(k))
                    .map(|k| 1000 + k),
            )
            .collect();
        assert_eq!(kept, want);
        for i in 0..l.len() {
            let k = l.store.id[i];
            if k == 99 {
                continue;
            }
            let k = (k - 1000) as usize;
            let (p, v) = l.state(LooseAt::Flat(i));
            assert_eq!(p.to_array(), [k as f32, height(k), (20 + k) as f32]);
            assert_eq!(v.to_array(), [3, 4, 5].map(|j| (10 * j + k) as f32));
            assert_eq!(l.store.mass[i], mass[k]);
            assert_eq!(l.store.death[i], death[k]);
        }
    }
}
