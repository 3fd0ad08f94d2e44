//! Floor groups: the survivors of a linear cluster that reached the floor under a turbulent
//! wind, stepped one by one through the wind's first-order expansion about their centroid, as
//! their cluster moved them (issue 19).
//!
//! Under a plain field a cluster that reaches the floor is dissolved and its survivors finish
//! their fall as loose particles, a few ns a particle-step (`src/system/field/floor.rs`). Under
//! the storm's curl-noise wind a loose particle-step costs 20–50 ns (three octaves of noise with
//! gradients), more than the cluster's visits it would save, so there a linear cluster stayed
//! whole and straddled the floor for tens of steps, each step's cull reading its block, its Φ
//! and its centre (~400 ns a visit, one death a visit: the storm's largest phase after the
//! dynamics, `docs/results.md`).
//!
//! But a linear cluster already moves its members through the wind's first-order expansion
//! about its centre (Φ's Jacobian `W`, [`crate::motion::WindJacobianBlock`]): the wind its
//! members feel is `w₀ + W·(x − x₀) + ∂w/∂t·(t − t₀)`. Its survivors keep that model of the
//! wind, about their own centroid: a group's members are stepped one by one, each with its own
//! drag toward the expanded wind, so the group is no less accurate than the cluster it came from
//! (the drag, which the cluster linearised too, is now exact), and the noise is evaluated once
//! a group, not once a member.
//!
//! * **Layout.** A group's members are contiguous slots of one store, so a group is a stream
//!   over six `f32` columns with its twenty coefficients in registers (the earlier attempt kept
//!   the survivors in the flat loose array, where swap removals mix groups within a vector:
//!   16–30 ns a particle with the coefficients gathered lane by lane). A death is filled by the
//!   group's last live member; the slots a group no longer uses are reclaimed when the store
//!   holds twice its live members (`FloorGroups::compact`).
//! * **Refresh.** Each group re-evaluates the wind and its Jacobian at its members' centroid
//!   when it is made (at the step after its cluster's dissolve) and every
//!   [`crate::dynamics::field::FieldForces::jacobian_every`] steps after, as a cluster does at
//!   its centre, eight groups to a noise call. A member farther than half
//!   the finest octave from the centroid, where the expansion is no longer one piece of the
//!   flow (the split rule's bound for a cluster, [`crate::tree::rules::wider_than_gusts`]),
//!   leaves the group for the flat loose array and the full noise.
//! * **Output.** Floor groups belong to [`crate::system::loose::LooseParticles`]: every output
//!   path that reads the loose particles (extraction, snapshots, by-id calls, the composition
//!   for the GPU, the eager oracle, events) reads these through its iterators.

use crate::collider::Collider;
use crate::dynamics::field::Kernel;
use crate::dynamics::noise::{Lane, LANES};
use crate::dynamics::turbulence::TurbulenceKernel;
use crate::dynamics::{prefetch, vectorised};
use crate::roi::Aabb;
use crate::store::ParticleStore;
use crate::system::loose::{dead_into, resolve_colliders};

/// The turbulent wind about a point as last evaluated there: `w(x, t) ≈ wind + jac·(x − at) +
/// rate·(t − time)`.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WindExpansion {
    /// Where it was evaluated.
    pub at: [f32; 3],
    /// When, s.
    pub time: f64,
    /// The wind there then.
    pub wind: [f32; 3],
    /// `∂w/∂x`, row-major (row `i` is `∇w_i`).
    pub jac: [f32; 9],
    /// `∂w/∂t`.
    pub rate: [f32; 3],
}

impl WindExpansion {
    /// The affine map `w = c + jac·x` the expansion gives at time `t`: `c`.
    #[inline(always)]
    fn offset_at(&self, t: f64) -> [f32; 3] {
        let since = (t - self.time) as f32;
        let mut c = [0.0f32; 3];
        for (r, c) in c.iter_mut().enumerate() {
            let j = &self.jac[3 * r..3 * r + 3];
            *c = self.wind[r] + since * self.rate[r]
                - (j[0] * self.at[0] + j[1] * self.at[1] + j[2] * self.at[2]);
        }
        c
    }
}

/// One group: slots `start..start + len` hold its live members; the slots after them, up to
/// the next group's start, are its dead members' and padding (at least up to `len` rounded to
/// whole lane vectors, which the step runs over and nothing reads back).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
struct Group {
    start: u32,
    len: u32,
    /// `None` until the next step evaluates it (its cluster's was stale).
    wind: Option<WindExpansion>,
    /// The step ([`FloorGroups::refresh`]'s count) from which its next refresh is due.
    due: u64,
}

impl Group {
    /// Removes the member in slot `i` of `s`: the group's last live member takes the slot.
    #[inline]
    fn remove(&mut self, s: &mut ParticleStore, i: usize) {
        s.copy_slot(self.start as usize + self.len as usize - 1, i);
        self.len -= 1;
        s.remove_live(1);
    }
}

/// The floor groups of one engine (see the module docs).
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct FloorGroups {
    /// Members' absolute states, masses, death times and ids, by slot (block use: the slots
    /// between groups' live members are holes).
    store: ParticleStore,
    groups: Vec<Group>,
    /// Steps taken (the refreshes' clock).
    steps: u64,
    /// Ids of the members the last [`FloorGroups::step`] found dead and removed.
    #[serde(skip)]
    dead: Vec<u64>,
}

impl FloorGroups {
    /// Live members.
    pub fn len(&self) -> usize {
        self.store.len()
    }

    /// True when no member is held.
    pub fn is_empty(&self) -> bool {
        self.store.is_empty()
    }

    /// Groups held.
    pub fn groups(&self) -> usize {
        self.groups.len()
    }

    /// Adds a group of the particles `keep` (indices into the slices, ascending) of a
    /// dissolved cluster: absolute states from `states` (position xyz, then velocity xyz),
    /// masses, death times and ids from the block's columns, and the wind expansion to step
    /// them by until the next refresh (`None`, as the engine adds them: evaluated at the next
    /// step's refresh).
    pub(crate) fn add(
        &mut self,
        states: &[Vec<f32>; 6],
        (mass, death, id): (&[f32], &[f32], &[u64]),
        keep: &[u32],
        wind: Option<WindExpansion>,
    ) {
        let n = keep.len();
        if n == 0 {
            return;
        }
        let s = &mut self.store;
        // Whole lane vectors: the step runs over them with no remainder.
        let cap = n.next_multiple_of(LANES);
        let start = s.grow(cap);
        for (j, &k) in keep.iter().enumerate() {
            let (k, at) = (k as usize, start + j);
            for a in 0..3 {
                s.pos[a][at] = states[a][k];
                s.vel[a][at] = states[3 + a][k];
            }
            s.mass[at] = mass[k];
            s.death[at] = death[k];
            s.id[at] = id[k];
        }
        s.add_live(n);
        self.groups.push(Group {
            start: start as u32,
            len: n as u32,
            wind,
            // Without a wind, at the next step (each step's new groups refresh then, and every
            // `every` steps after: groups made on different steps are out of phase).
            due: self.steps + u64::from(wind.is_some()),
        });
    }

    /// Re-evaluates the wind of the groups due this step at their members' centroids, at time
    /// `time` (the step's start), after sending the members farther than half the `finest`
    /// octave from the centroid to `flat` (appended). `every` is the refresh period in steps.
    pub(crate) fn refresh(
        &mut self,
        kernel: &Kernel<f32>,
        tk: &TurbulenceKernel<f32>,
        (every, finest): (u32, f32),
        time: f64,
        flat: &mut ParticleStore,
    ) {
        let every = u64::from(every.max(1));
        let step = self.steps;
        self.steps += 1;
        let limit2 = 0.25 * finest * finest;
        let s = &mut self.store;
        let mut due: Vec<(usize, [f32; 3])> = Vec::new();
        for (g, gr) in self.groups.iter_mut().enumerate() {
            // A compare a group, not a division: ~2,000 groups a step.
            if gr.due > step {
                continue;
            }
            gr.due = step + every;
            let (mut c, far) = vectorised(
                #[inline(always)]
                || spread(s, gr),
            );
            // The members out of the expansion's reach leave for the full noise.
            let n = gr.len;
            let mut k = if far > limit2 { gr.len as usize } else { 0 };
            while k > 0 {
                k -= 1;
                let i = gr.start as usize + k;
                let d2: f32 = (0..3).map(|a| (s.pos[a][i] - c[a]).powi(2)).sum();
                if d2 > limit2 {
                    flat.push_slot(s, i);
                    gr.remove(s, i);
                }
            }
            if gr.len < n {
                c = vectorised(
                    #[inline(always)]
                    || spread(s, gr).0,
                );
            }
            if gr.len > 0 {
                due.push((g, c));
            }
        }
        for batch in due.chunks(LANES) {
            let mut p = [Lane([0.0f32; LANES]); 3];
            for (l, &(_, c)) in batch.iter().enumerate() {
                for a in 0..3 {
                    p[a].0[l] = c[a];
                }
            }
            let air = vectorised(
                #[inline(always)]
                || kernel.turbulent_air::<true>(tk, &p),
            );
            for (l, &(g, c)) in batch.iter().enumerate() {
                let mut jac = [0.0f32; 9];
                for (e, j) in jac.iter_mut().enumerate() {
                    *j = air.jac[e / 3][e % 3].0[l];
                }
                self.groups[g].wind = Some(WindExpansion {
                    at: c,
                    time,
                    wind: [0, 1, 2].map(|a| air.w[a].0[l]),
                    jac,
                    rate: [0, 1, 2].map(|a| air.rate[a].0[l]),
                });
            }
        }
    }

    /// One step of `dt` from time `time` for every member, toward its group's expanded wind,
    /// then `colliders` (with their `boxes`); removes the members dead at `t` (the time after
    /// the step: death time `t` or earlier, or below `floor`) and keeps their ids for
    /// [`FloorGroups::take_dead`]. Every group's wind must have been evaluated
    /// ([`FloorGroups::refresh`] this step).
    pub(crate) fn step(
        &mut self,
        kernel: &Kernel<f32>,
        colliders: &[Collider],
        boxes: &[Aabb],
        floor: f32,
        (time, t): (f64, f32),
        dt: f32,
    ) {
        let s = &mut self.store;
        let run = Run {
            kernel,
            colliders,
            boxes,
            floor,
            time,
            t,
            dt,
        };
        let hits = run.pass(&self.groups, s);
        // Top down within a group, so the member that fills a hole has been tested already.
        for &(g, k) in hits.iter().rev() {
            let gr = &mut self.groups[g as usize];
            let i = (gr.start + k) as usize;
            self.dead.push(s.id[i]);
            gr.remove(s, i);
        }
        self.groups.retain(|g| g.len > 0);
        self.compact();
    }

    /// The ids of the members the last [`FloorGroups::step`] removed (drained).
    pub(crate) fn take_dead(&mut self) -> std::vec::Drain<'_, u64> {
        self.dead.drain(..)
    }

    /// Members the last [`FloorGroups::step`] removed.
    pub(crate) fn dead_count(&self) -> usize {
        self.dead.len()
    }

    /// Moves the groups down over the slots no group uses once they are half the store (and
    /// more than a few thousand): a pass over the live members every few dozen steps, not a
    /// removal's shift every step.
    fn compact(&mut self) {
        let (slots, live) = (self.store.slots(), self.store.len());
        if self.groups.is_empty() {
            self.store = ParticleStore::default();
            return;
        }
        if slots <= 2 * live + 4096 {
            return;
        }
        let mut at = 0usize;
        for gr in &mut self.groups {
            let n = (gr.len as usize).next_multiple_of(LANES);
            self.store.copy_range(gr.start as usize, at, n);
            gr.start = at as u32;
            at += n;
        }
        self.store.truncate_slots(at);
    }

    /// The slot of the member with id `raw`, if it is here.
    pub(crate) fn slot_of(&self, raw: u64) -> Option<usize> {
        self.live_slots().find(|&s| self.store.id[s] == raw)
    }

    /// The store the members live in (read: states by slot).
    pub(crate) fn store(&self) -> &ParticleStore {
        &self.store
    }

    /// Sets slot `s`'s position and velocity.
    pub(crate) fn set_state(&mut self, s: usize, pos: [f32; 3], vel: [f32; 3]) {
        for a in 0..3 {
            self.store.pos[a][s] = pos[a];
            self.store.vel[a][s] = vel[a];
        }
    }

    /// Removes the member in slot `s` (its group's last live member takes the slot).
    pub(crate) fn remove(&mut self, s: usize) {
        let g = self
            .groups
            .iter()
            .position(|g| (g.start as usize..(g.start + g.len) as usize).contains(&s))
            .expect("a live member's slot");
        let gr = &mut self.groups[g];
        gr.remove(&mut self.store, s);
        if gr.len == 0 {
            self.groups.remove(g);
        }
    }

    /// Every live member's slot, group by group (the output paths' order).
    pub(crate) fn live_slots(&self) -> impl Iterator<Item = usize> + '_ {
        self.groups
            .iter()
            .flat_map(|g| g.start as usize..(g.start + g.len) as usize)
    }

    /// Positions (`vel` false) or velocities, appended to `out` per axis, group by group.
    pub(crate) fn append_axes(&self, vel: bool, out: &mut [Vec<f32>; 3]) {
        let src = if vel {
            &self.store.vel
        } else {
            &self.store.pos
        };
        for g in &self.groups {
            let r = g.start as usize..(g.start + g.len) as usize;
            for (o, p) in out.iter_mut().zip(src) {
                o.extend_from_slice(&p[r.clone()]);
            }
        }
    }
}

/// The loop invariants of one [`FloorGroups::step`].
struct Run<'a> {
    kernel: &'a Kernel<f32>,
    colliders: &'a [Collider],
    boxes: &'a [Aabb],
    floor: f32,
    /// The step's start, s.
    time: f64,
    /// The time after the step (the death test's).
    t: f32,
    dt: f32,
}

impl Run<'_> {
    /// Steps `groups` in `s`, and returns (group, member) of each death, ascending within a
    /// group. On the calling thread: split in two halves on the pool (at a group's first
    /// slot), the pass took 270–320 µs against 180–210 (storm large, linear k = 32, ~2,000
    /// groups of ~17 members).
    fn pass(&self, groups: &[Group], s: &mut ParticleStore) -> Vec<(u32, u32)> {
        let mut hits = Vec::new();
        let mut hit = Vec::new();
        for (g, gr) in groups.iter().enumerate() {
            let Some(e) = gr.wind else {
                debug_assert!(gr.len == 0, "a group stepped before its wind was evaluated");
                continue;
            };
            let (start, len) = (gr.start as usize, gr.len as usize);
            // The live members and the unused slots up to a whole lane vector.
            let r = start..start + len.next_multiple_of(LANES);
            let c = e.offset_at(self.time);
            let [px, py, pz] = s.pos.each_mut().map(|col| &mut col[r.clone()]);
            let [vx, vy, vz] = s.vel.each_mut().map(|col| &mut col[r.clone()]);
            vectorised(
                #[inline(always)]
                || step_members(self.kernel, &c, &e.jac, [px, py, pz, vx, vy, vz], self.dt),
            );
            let live = start..start + len;
            if !self.colliders.is_empty() {
                let [px, py, pz] = s.pos.each_mut().map(|col| &mut col[live.clone()]);
                let [vx, vy, vz] = s.vel.each_mut().map(|col| &mut col[live.clone()]);
                resolve_colliders(self.colliders, self.boxes, [px, py, pz, vx, vy, vz]);
            }
            hit.clear();
            let (y, d) = (&s.pos[1][live.clone()], &s.death[live]);
            let (floor, t) = (self.floor, self.t);
            vectorised(
                #[inline(always)]
                || dead_into(y, d, floor, t, 0, &mut hit),
            );
            // The removals wait for the end of the pass: the ids and masses are read only by
            // them, so their lines are asked for now (the removals in the loop, each a miss on
            // those columns, were ~40 % of the groups' step outside the kernel). The groups'
            // own columns are not asked for ahead: that made the pass slower (in-process timers,
            // storm large linear k = 32: pass and removals 230-237 us with it, 206-222 without).
            if let (Some(&k), Some(&j)) = (hit.first(), hit.last()) {
                prefetch(&s.id[start + k as usize], 1 + (j - k) as usize / 8);
                prefetch(&s.mass[start + len - 1], 1);
                prefetch(&s.id[start + len - 1], 1);
                hits.extend(hit.iter().map(|&k| (g as u32, k)));
            }
        }
        hits
    }
}

/// The centroid of a group's live members and the largest squared distance of one from it:
/// whole lane vectors over its slots, the unused ones masked out (a group's refresh is its
/// noise call's share, ~100 ns, and this; member by member, with the far members' test, this
/// was about as much again).
#[inline(always)]
fn spread(s: &ParticleStore, g: &Group) -> ([f32; 3], f32) {
    let (start, n) = (g.start as usize, g.len as usize);
    let r = start..start + n.next_multiple_of(LANES);
    let cols = [0, 1, 2].map(|a| &s.pos[a][r.clone()]);
    let live = |k: usize| -> [bool; LANES] { std::array::from_fn(|l| k + l < n) };
    let mut sum = [[0.0f32; LANES]; 3];
    for k in (0..r.len()).step_by(LANES) {
        let m = live(k);
        for (a, col) in cols.iter().enumerate() {
            for l in 0..LANES {
                sum[a][l] += if m[l] { col[k + l] } else { 0.0 };
            }
        }
    }
    let inv = 1.0 / n.max(1) as f32;
    let c = sum.map(|lanes| lanes.iter().sum::<f32>() * inv);
    let mut far = [0.0f32; LANES];
    for k in (0..r.len()).step_by(LANES) {
        let m = live(k);
        for l in 0..LANES {
            let d2 = (cols[0][k + l] - c[0]).powi(2)
                + (cols[1][k + l] - c[1]).powi(2)
                + (cols[2][k + l] - c[2]).powi(2);
            far[l] = far[l].max(if m[l] { d2 } else { 0.0 });
        }
    }
    (c, far.iter().fold(0.0f32, |a, &b| a.max(b)))
}

/// One drag step of each member toward the affine wind `c + jac·x` (the kernel's own step,
/// [`Kernel::drag_toward_lanes`]), [`LANES`] members at a time in lane vectors. The columns
/// are whole lane vectors (a group's slots past its live members are stepped too, and never
/// read): a group holds tens of members, too few for an auto-vectorised loop, whose unrolled
/// body would leave most of them to its scalar remainder, and a remainder loaded element by
/// element cost as much as the vectors (measured: 7–8 ns a member with it, under the
/// death test's).
#[inline(always)]
fn step_members(kernel: &Kernel<f32>, c: &[f32; 3], jac: &[f32; 9], s: [&mut [f32]; 6], dt: f32) {
    let n = s[0].len();
    debug_assert!(n.is_multiple_of(LANES) && s.iter().all(|c| c.len() == n));
    let zero = Lane::splat(0.0f32);
    for start in (0..n).step_by(LANES) {
        let r = start..start + LANES;
        let (mut p, mut v) = ([zero; 3], [zero; 3]);
        for a in 0..3 {
            p[a].0.copy_from_slice(&s[a][r.clone()]);
            v[a].0.copy_from_slice(&s[3 + a][r.clone()]);
        }
        let mut w = [zero; 3];
        for (r, w) in w.iter_mut().enumerate() {
            let j = &jac[3 * r..3 * r + 3];
            *w = Lane::splat(c[r])
                + Lane::splat(j[0]) * p[0]
                + Lane::splat(j[1]) * p[1]
                + Lane::splat(j[2]) * p[2];
        }
        kernel.drag_toward_lanes(&w, &mut p, &mut v, dt);
        for a in 0..3 {
            s[a][r.clone()].copy_from_slice(&p[a].0);
            s[3 + a][r.clone()].copy_from_slice(&v[a].0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::field::FieldForces;
    use crate::dynamics::turbulence::Turbulence;
    use glam::Vec3;

    fn storm_air() -> FieldForces {
        let gusts = Turbulence::new(Vec3::new(3.0, 0.0, 0.5), 1.5, 128.0, 0.2, 7).unwrap();
        FieldForces::new(Vec3::new(0.0, -9.81, 0.0), Some(4.0), None)
            .unwrap()
            .with_turbulence(gusts)
            .unwrap()
    }

    /// A dissolved block of `n` members around `centre`: member `k` at height `centre.y +
    /// heights(k)`, id `first + k`, death time 100 + k.
    fn block(n: usize, centre: Vec3, heights: impl Fn(usize) -> f32) -> [Vec<f32>; 6] {
        std::array::from_fn(|j| {
            (0..n)
                .map(|k| match j {
                    0 => centre.x + 0.1 * k as f32,
                    1 => centre.y + heights(k),
                    2 => centre.z - 0.05 * k as f32,
                    3 => 0.5,
                    4 => -1.0 - 0.01 * k as f32,
                    _ => 0.2,
                })
                .collect()
        })
    }

    fn add(groups: &mut FloorGroups, states: &[Vec<f32>; 6], first: u64, wind: WindExpansion) {
        let n = states[0].len();
        let mass = vec![1.0; n];
        let death: Vec<f32> = (0..n).map(|k| 100.0 + k as f32).collect();
        let id: Vec<u64> = (0..n as u64).map(|k| first + k).collect();
        let keep: Vec<u32> = (0..n as u32).collect();
        groups.add(states, (&mass, &death, &id), &keep, Some(wind));
    }

    fn ids(g: &FloorGroups) -> Vec<u64> {
        let mut v: Vec<u64> = g.live_slots().map(|s| g.store.id[s]).collect();
        v.sort_unstable();
        v
    }

    /// Every member steps toward its group's expanded wind exactly as the kernel's own drag
    /// step does one body; the members below the floor after the step die, each reported once,
    /// and every other member stays, whatever the group's size around the lane width.
    #[test]
    fn a_step_moves_each_member_by_the_kernel_and_removes_exactly_the_dead() {
        let air = storm_air();
        let kernel = air.kernel_at::<f32>(0.0);
        let wind = WindExpansion {
            at: [1.0, 2.0, 3.0],
            time: -0.1,
            wind: [3.0, 0.2, -0.4],
            jac: [0.1, -0.2, 0.05, 0.0, 0.3, -0.1, 0.2, 0.0, -0.15],
            rate: [0.5, -0.5, 0.25],
        };
        let mut g = FloorGroups::default();
        let (mut first, mut want_dead, mut want_live) = (0u64, Vec::new(), Vec::new());
        let mut expected = std::collections::BTreeMap::new();
        let dt = 1.0f32 / 60.0;
        for (n, every) in [
            (1usize, 1usize),
            (7, 3),
            (8, 2),
            (9, 4),
            (17, 5),
            (33, 1000),
        ] {
            // Every `every`-th member starts 1 mm above the floor at 0 and falls through it.
            let states = block(n, Vec3::new(1.0, 0.0, 3.0), |k| {
                if k % every == 0 {
                    0.001
                } else {
                    1.0 + k as f32
                }
            });
            add(&mut g, &states, first, wind);
            #[allow(clippy::needless_range_loop)] // `k` indexes six columns
            for k in 0..n {
                let mut p = [0, 1, 2].map(|a| states[a][k]);
                let mut v = [3, 4, 5].map(|a| states[a][k]);
                let c = wind.offset_at(0.0);
                let j = wind.jac;
                let w = [0, 1, 2]
                    .map(|r| c[r] + j[3 * r] * p[0] + j[3 * r + 1] * p[1] + j[3 * r + 2] * p[2]);
                kernel.drag_step_toward(w, &mut p, &mut v, dt);
                let id = first + k as u64;
                if p[1] < 0.0 {
                    want_dead.push(id);
                } else {
                    want_live.push(id);
                    expected.insert(id, (p, v));
                }
            }
            first += n as u64;
        }
        assert!(!want_dead.is_empty() && !want_live.is_empty());
        g.step(&kernel, &[], &[], 0.0, (0.0, dt), dt);
        let mut dead: Vec<u64> = g.take_dead().collect();
        dead.sort_unstable();
        assert_eq!(dead, want_dead);
        assert_eq!(ids(&g), want_live);
        assert_eq!(g.len(), want_live.len());
        for s in g.live_slots() {
            let (p, v) = expected[&g.store.id[s]];
            let got = g.store.six(s);
            // The lanes compute what the scalar step computes, to rounding (FMA contraction).
            for a in 0..3 {
                assert!(
                    (got[a] - p[a]).abs() <= 1e-5 * (1.0 + p[a].abs()),
                    "{got:?} vs {p:?}"
                );
                assert!((got[3 + a] - v[a]).abs() <= 1e-5 * (1.0 + v[a].abs()));
            }
        }
    }

    /// Members that die over many steps leave every survivor in place once, through the
    /// compactions that reclaim the dead's slots; a by-id removal and a state set reach
    /// the right member.
    #[test]
    fn deaths_and_compaction_lose_and_duplicate_no_member() {
        let air = storm_air();
        let kernel = air.kernel_at::<f32>(0.0);
        let wind = WindExpansion {
            wind: [0.0, 0.0, 0.0],
            ..WindExpansion::default()
        };
        let mut g = FloorGroups::default();
        let mut first = 0u64;
        let (mut born, mut grown) = (0, 0);
        let mut died = Vec::new();
        let dt = 1.0f32 / 60.0;
        for step in 0..600 {
            // Blocks of various sizes, their members spread over 0–3 m above the floor.
            let n = 5 + (step * 7) % 40;
            let states = block(n, Vec3::new(0.0, 0.0, 0.0), |k| {
                3.0 * ((k * 13) % 29) as f32 / 29.0
            });
            add(&mut g, &states, first, wind);
            first += n as u64;
            born += n;
            grown += n.next_multiple_of(LANES);
            let t = (step + 1) as f32 * dt;
            g.step(&kernel, &[], &[], 0.0, (f64::from(t - dt), t), dt);
            died.extend(g.take_dead());
            assert_eq!(g.len() + died.len(), born);
            assert!(g.store.slots() <= 2 * g.len() + 4096 + LANES * g.groups());
        }
        assert!(g.store.slots() < grown, "no compaction ran");
        let mut all: Vec<u64> = died.clone();
        all.extend(ids(&g));
        all.sort_unstable();
        assert_eq!(
            all,
            (0..first).collect::<Vec<_>>(),
            "a member lost or counted twice"
        );
        // By id: a state set, then a removal.
        let s = g.live_slots().nth(3).expect("members left");
        let id = g.store.id[s];
        assert_eq!(g.slot_of(id), Some(s));
        g.set_state(s, [1.0, 2.0, 3.0], [4.0, 5.0, 6.0]);
        assert_eq!(g.store.six(s), [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let n = g.len();
        g.remove(s);
        assert_eq!(g.len(), n - 1);
        assert_eq!(g.slot_of(id), None);
        assert!(!ids(&g).contains(&id));
    }

    /// A refresh evaluates the wind and its Jacobian at the group's centroid (the kernel's
    /// own values there) and sends a member farther than half the finest octave from it to
    /// the flat array.
    #[test]
    fn a_refresh_takes_the_wind_at_the_centroid_and_sends_far_members_out() {
        let air = storm_air();
        let kernel = air.kernel_at::<f32>(0.5);
        let tk = kernel.turbulence.expect("turbulent");
        let finest = air.turbulence.unwrap().finest_length();
        let mut g = FloorGroups::default();
        // Nine members near (10, 5, 0) and one 0.6 finest octaves away.
        let mut states = block(10, Vec3::new(10.0, 5.0, 0.0), |k| 0.1 * k as f32);
        states[0][9] += 0.6 * finest;
        let mass = vec![1.0; 10];
        let death = vec![100.0; 10];
        let id: Vec<u64> = (0..10).collect();
        let keep: Vec<u32> = (0..10).collect();
        g.add(&states, (&mass, &death, &id), &keep, None);
        let mut flat = ParticleStore::default();
        g.refresh(&kernel, &tk, (6, finest), 0.5, &mut flat);
        assert_eq!(flat.len(), 1);
        assert_eq!(flat.id, [9]);
        assert_eq!(flat.pos[0][0], states[0][9]);
        assert_eq!(g.len(), 9);
        let e = g.groups[0].wind.expect("evaluated");
        let c: [f32; 3] = [0, 1, 2].map(|a| states[a][..9].iter().sum::<f32>() / 9.0);
        for (at, c) in e.at.iter().zip(c) {
            assert!((at - c).abs() < 1e-4);
        }
        let air_at = vectorised(|| kernel.turbulent_air::<true>(&tk, &e.at.map(Lane::splat)));
        assert_eq!(e.time, 0.5);
        for r in 0..3 {
            assert_eq!(e.wind[r], air_at.w[r].0[0]);
            assert_eq!(e.rate[r], air_at.rate[r].0[0]);
            for k in 0..3 {
                assert_eq!(e.jac[3 * r + k], air_at.jac[r][k].0[0]);
            }
        }
    }
}
