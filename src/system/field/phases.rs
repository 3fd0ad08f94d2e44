//! The phases of a field SLOD step (DESIGN "one step, as data flows"): births in batches,
//! dynamics (clusters and loose particles), collisions, deaths, and relocation with the linear
//! model's error control. [`crate::system::Simulation::step`] runs them in order.

use super::*;
use crate::cluster::MemberColumns;
use crate::dynamics::descent::{Approach, Descent};
use crate::dynamics::{range_of, set_bytes};

/// Where the run of births that starts at `i` ends: the first particle after `i` that would
/// take the run past the ROI's size, past its reach on an axis, or out of θ and λ of the
/// run's first velocity (or the batch's end). The run is first tested whole at the most it
/// may hold, in lanes: in a fountain nearly every run is full, and the test a particle at a
/// time cost 8–16 ns a birth (two square roots and a branch each). Where the whole run fails,
/// the particle-at-a-time test finds where it ends; both give the same answer, since a
/// run's box and its first velocity's test only get stricter as it grows.
fn run_end(batch: &ParticleBatch, i: usize, limits: &rules::Limits) -> usize {
    let n = batch.len();
    let p0 = batch.get(i);
    let v0 = p0.vel.as_dvec3().to_array();
    let most = (n - i).min(limits.max_cluster().max(1));
    let whole = i..i + most;
    let fits_whole = vectorised(
        #[inline(always)]
        || {
            // Loops, not iterator adaptors or `map`: their closures are left out of line, and
            // would run without AVX (see `vectorised`).
            let mut extent = f32::NEG_INFINITY;
            for a in 0..3 {
                let (lo, hi) = range_of(&batch.pos[a][whole.clone()]);
                extent = extent.max(hi - lo);
            }
            let v = [0, 1, 2].map(|a| &batch.vel[a][whole.clone()]);
            let mut incompatible = 0u32;
            for ((&x, &y), &z) in v[0].iter().zip(v[1]).zip(v[2]) {
                let vk = [f64::from(x), f64::from(y), f64::from(z)];
                incompatible |= u32::from(!limits.velocities_compatible(v0, vk));
            }
            limits.spans_within(f64::from(extent)) && incompatible == 0
        },
    );
    if fits_whole {
        i + most
    } else {
        run_end_one_by_one(batch, i, limits)
    }
}

/// [`run_end`] a particle at a time: the run grows while the next particle keeps it within
/// the ROI's size, reach, θ and λ. The velocity tests come first, a window of
/// [`RUN_WINDOW`] in lanes (two square roots each, which one at a time in the loop's
/// dependency chain cost ~20 ns a birth on the large storm, whose volume emitter's runs are
/// mostly cut short by the reach), then the box grows member by member to the first that
/// breaks either.
fn run_end_one_by_one(batch: &ParticleBatch, i: usize, limits: &rules::Limits) -> usize {
    let n = batch.len();
    let p0 = batch.get(i);
    let v0 = p0.vel.as_dvec3().to_array();
    let end = i + (n - i).min(limits.max_cluster().max(1));
    let (mut lo, mut hi) = (p0.pos, p0.pos);
    let mut j = i + 1;
    while j < end {
        let to = (j + RUN_WINDOW).min(end);
        let mut compatible = [false; RUN_WINDOW];
        let v = [0, 1, 2].map(|a| &batch.vel[a][j..to]);
        vectorised(
            #[inline(always)]
            || {
                let tests = v[0].iter().zip(v[1]).zip(v[2]);
                for (ok, ((&x, &y), &z)) in compatible.iter_mut().zip(tests) {
                    let vk = [f64::from(x), f64::from(y), f64::from(z)];
                    *ok = limits.velocities_compatible(v0, vk);
                }
            },
        );
        for (k, &ok) in (j..to).zip(&compatible) {
            let p = Vec3::new(batch.pos[0][k], batch.pos[1][k], batch.pos[2][k]);
            let (l, h) = (lo.min(p), hi.max(p));
            if !ok || !limits.spans_within(f64::from((h - l).max_element())) {
                return k;
            }
            (lo, hi) = (l, h);
        }
        j = to;
    }
    end
}

/// Births whose velocity tests [`run_end_one_by_one`] runs at once.
const RUN_WINDOW: usize = 64;

impl SlodSim {
    /// Phase 2½ (with colliders): every cluster whose members' box meets a collider's box is
    /// tested member by member, and one with a member inside is dissolved, its members put
    /// back outside with the bounce applied ([`Collider::resolve`]), and reinserted one by one
    /// (in a collider's fine ROI they stay single). No member is left inside, whatever the
    /// cluster's size or speed. Returns the clusters dissolved.
    ///
    /// Only clusters near a collider cost more than a compare: a cluster whose members' box
    /// (positions and velocities, through Φ) is clear of every collider's box is not tested
    /// again until its members could have closed the gap
    /// ([`crate::dynamics::descent::Approach`], as the cull's floor test), so a step reads two
    /// numbers of a far cluster, in one vectorised pass over the due times.
    pub fn collision_phase(&mut self) -> usize {
        if self.colliders.is_empty() {
            return 0;
        }
        let boxes: Vec<Aabb> = self.colliders.iter().map(Collider::bounds).collect();
        let approach = Approach::of(&self.forces);
        let t = self.time as f32;
        let cl = &mut self.clusters;
        let n = cl.slots();
        let mask = &mut self.cull_mask;
        mask.resize(n, 0);
        let due = &cl.collide_due[..n];
        vectorised(
            #[inline(always)]
            || {
                for (m, &d) in mask.iter_mut().zip(due) {
                    *m = u8::from(d <= t);
                }
            },
        );
        let mut hit = Vec::new();
        let due_list = &mut self.due_list;
        due_list.clear();
        set_bytes(mask, due_list);
        for &c in due_list.iter() {
            if !cl.alive[c as usize] {
                continue;
            }
            let (position, velocity) = cl.state_bounds(c);
            let wait = boxes
                .iter()
                .map(|b| approach.safe_time(position, velocity, b))
                .fold(f64::INFINITY, f64::min);
            if wait > 0.0 {
                cl.collide_due[c as usize] = t + wait as f32;
                continue;
            }
            let phi = cl.phi_once(c);
            let inside = cl.members(c).any(|s| {
                let x = cl.member_position_by(phi.as_ref(), &self.store, c, s);
                let p = Vec3::from(x.map(|x| x as f32));
                // The box first (closed: it holds the shape): compares, against the distance.
                let near = |b: &Aabb| p.cmpge(b.min).all() && p.cmple(b.max).all();
                (self.colliders.iter().zip(&boxes)).any(|(k, b)| near(b) && k.distance(p) < 0.0)
            });
            if inside {
                hit.push(c);
            }
        }
        let mut states = Vec::new();
        let colliders = std::mem::take(&mut self.colliders);
        let (t, floor) = (self.time as f32, self.floor.unwrap_or(f32::NEG_INFINITY));
        for &c in &hit {
            states.clear();
            self.tree.detach(&mut self.clusters, c);
            self.clusters.dissolve(&mut self.store, c, &mut states);
            for m in &mut states {
                let (mut p, mut v) = (
                    Vec3::from(m.pos.map(|x| x as f32)),
                    Vec3::from(m.vel.map(|x| x as f32)),
                );
                for k in &colliders {
                    (p, v) = k.resolve(p, v);
                }
                m.pos = p.as_dvec3().to_array();
                m.vel = v.as_dvec3().to_array();
                if let Some(e) = self.eager.as_mut() {
                    e.insert(m.id, [m.pos, m.vel].concat().try_into().expect("six"));
                }
                let r = self.tree.master_find(p, m.mass) as usize;
                if self.is_loose(r) {
                    // After this step's loose pass: its death test is taken here.
                    self.loose.push_after_advance(m, t, floor);
                } else {
                    self.tree
                        .insert_particle(&mut self.clusters, &mut self.store, m);
                }
            }
        }
        self.colliders = colliders;
        self.collisions = hit.len();
        hit.len()
    }

    /// Phase 1 of [`Simulation::step`], births in batches: each emitter's particles of this
    /// step, in birth order, are cut into runs that obey the limits of the ROI the run's first
    /// particle is born in; each run becomes one cluster, inserted once. Returns the particles
    /// born. The four phases are public so that benchmarks can time each
    /// (`benches/field_step.rs`); `step` runs them in order, and so must anyone who calls them.
    pub fn spawn_phase(&mut self) -> usize {
        // Drawn on an idle core beside the last step's cull and relocation where it could be
        // (`births.rs`).
        self.births.draw(&mut self.emitters, self.time, self.dt);
        let batches = self.births.take_batches();
        let mut born = 0;
        for batch in &batches {
            let n = batch.len();
            born += n;
            let first_id = self.store.take_ids(n);
            if let (Some(ev), true) = (self.events.as_mut(), n > 0) {
                ev.push(Event::Born {
                    first: ParticleId::from_raw(first_id),
                    count: n as u64,
                });
            }
            if self.loose_rois.iter().all(|&l| l) && self.eager.is_none() {
                // Every ROI is loose: the batch goes to the flat array as it is.
                self.loose.append_with_ids(batch, first_id);
                continue;
            }
            let mut i = 0;
            while i < n {
                let p0 = batch.get(i);
                let r = self.tree.master_find(p0.pos, p0.mass);
                if self.is_loose(r as usize) {
                    let m = self.member_of(&p0, first_id + i as u64);
                    self.loose.push(&m);
                    i += 1;
                    continue;
                }
                // The next cluster's slot rows are asked for before the run is cut, which
                // hides their misses (in-process A/B, large fountain, linear k = 16: spawn
                // 0.670 -> 0.623 and 0.884 -> 0.814 ms).
                self.clusters.prefetch_next_slot();
                let t = &self.tree.rois()[r as usize];
                let (limits, params) = (*t.limits(), t.roi.params);
                let j = run_end(batch, i, &limits);
                // The block is asked for now and written after the centre's pass over the
                // run (which hides the miss): spawn 0.39 -> 0.29-0.31 ms a step on the large
                // fountain (in-process A/B, linear k = 32 and 64).
                self.clusters.prefetch_block_for(&self.store, j - i);
                // The run is read in place from the batch.
                let members = MemberColumns {
                    pos: batch.pos.each_ref().map(|x| &x[i..j]),
                    vel: batch.vel.each_ref().map(|x| &x[i..j]),
                    mass: &batch.mass[i..j],
                    death: &batch.death[i..j],
                    first_id: first_id + i as u64,
                };
                if self.eager.is_some() {
                    // `member_of` records each in the eager scheme (its state is not needed).
                    for k in i..j {
                        self.member_of(&batch.get(k), first_id + k as u64);
                    }
                }
                let adopt = params.first_particle_velocity;
                let c = (self.clusters).form_from(&mut self.store, members, adopt);
                self.tree
                    .insert_cluster(&mut self.clusters, &mut self.store, c);
                i = j;
            }
        }
        self.births.restore(batches);
        born
    }

    /// Phase 3, deaths by lifetime or floor. The candidates come from one vectorised pass over
    /// two numbers a cluster: its death bound, and the time its floor test falls due
    /// ([`crate::dynamics::descent`]). A cluster whose test is due is tested (its lowest member
    /// through Φ's height row over the offset box): below the floor it is a candidate, and
    /// otherwise its next test is set for when its lowest member could first reach the floor.
    /// A floor candidate is dissolved where its members are cheap to step one by one (unless
    /// the wind is turbulent and the clusters rigid: `floor.rs`), else culled; candidates by
    /// lifetime are culled.
    /// Culled candidates are scanned from the end of the block, so the member that fills a
    /// hole has been tested already. Returns the deaths.
    ///
    /// Testing every cluster's box every step cost 9 ns a cluster on the large fountain and
    /// 25 ns under the storm's full Φ (most of them hundreds of steps from the floor).
    pub fn cull_phase(&mut self) -> usize {
        // The stores' next pages are faulted in beside the serial phases from here to the
        // next dynamics phase (`store::prefault`). In-process A/B (two engines stepped
        // alternately, the order alternated), mean step: large storm, linear k = 64, 600
        // steps, 1.566 / 1.517 / 1.561 / 1.602 / 1.924 / 1.644 -> 1.501 / 1.426 / 1.458 /
        // 1.584 / 1.750 / 1.569 ms; large fountain, linear k = 64, 900 steps, 0.800 / 0.811 /
        // 0.775 / 0.615 -> 0.747 / 0.778 / 0.756 / 0.593 ms (the ramp-up's growth; the last
        // fifth's steps unchanged).
        self.prefault.ahead(&mut self.store);
        self.loose.prefault_ahead();
        // Cluster slots are below 2^31 (the store's slots are u32 too): the top bit marks a
        // candidate found by the floor test.
        const FLOOR_CANDIDATE: u32 = 1 << 31;
        if self.clusters.live() == 0 {
            return self.cull_loose(Vec::new());
        }
        let t = self.time as f32;
        let floor = f64::from(self.floor.unwrap_or(f32::NEG_INFINITY));
        let descent = Descent::of(&self.forces);
        let cl = &mut self.clusters;
        let mut cand = std::mem::take(&mut self.candidates);
        cand.clear();
        let n = cl.slots();
        debug_assert!(
            n < FLOOR_CANDIDATE as usize,
            "cluster slots past the tag bit"
        );
        // Branch-free over two f32 columns (`|`, not `||`), into a byte mask.
        let mask = &mut self.cull_mask;
        mask.resize(n, 0);
        let (md, due) = (&cl.min_death[..n], &cl.cull_due[..n]);
        vectorised(
            #[inline(always)]
            || {
                for (c, m) in mask.iter_mut().enumerate() {
                    *m = u8::from((md[c] <= t) | (due[c] <= t));
                }
            },
        );
        // The due clusters first, then their floor tests with each one's data asked for a
        // few ahead (sparse slots the hardware's prefetcher does not follow): the cull's
        // time 6–9 % less in an in-process A/B (storm k = 64 1.44 -> 1.36 and 1.96 -> 1.77
        // ms, fountain linear k = 32 0.70 -> 0.64 ms).
        let due_list = &mut self.due_list;
        due_list.clear();
        set_bytes(mask, due_list);
        for (j, &c) in due_list.iter().enumerate() {
            if let Some(&ahead) = due_list.get(j + DUE_AHEAD) {
                cl.prefetch_floor_test(ahead);
            }
            let c = c as usize;
            if !cl.alive[c] {
                continue;
            }
            if cl.min_death[c] <= t {
                cand.push(c as u32);
                continue;
            }
            let (low, vlow) = cl.height_bounds(c as u32);
            if low < floor {
                cand.push(c as u32 | FLOOR_CANDIDATE);
            } else {
                cl.cull_due[c] = t + descent.safe_time(low - floor, vlow) as f32;
            }
        }
        let mut deaths = 0;
        let mut dead = Vec::new();
        let dissolve = self.dissolves_at_floor();
        for (j, &tagged) in cand.iter().enumerate() {
            if let Some(&ahead) = cand.get(j + CULL_AHEAD) {
                self.clusters
                    .prefetch_cull(&self.store, ahead & !FLOOR_CANDIDATE);
            }
            let c = tagged & !FLOOR_CANDIDATE;
            if !self.clusters.alive[c as usize] {
                continue;
            }
            let ids = (self.eager.is_some() || self.events.is_some()).then_some(&mut dead);
            if dissolve && tagged & FLOOR_CANDIDATE != 0 {
                deaths += self.dissolve_at_floor(c, t, floor as f32, ids);
                continue;
            }
            deaths +=
                self.clusters
                    .cull_members(&mut self.store, c, t, floor, &mut self.cull_flags, ids);
            // Its box and centre may have moved: the error control measures it again.
            self.split_probe.forget(c);
            if self.clusters.size(c) == 0 {
                self.tree.remove_empty(&mut self.clusters, c);
            }
        }
        self.candidates = cand;
        deaths + self.cull_loose(dead)
    }

    pub(super) fn dynamics(&mut self) {
        let kernel = self.forces.kernel_at::<f64>(self.time);
        let shape = self.forces.shape();
        let dt = f64::from(self.dt);
        let old = self.eager.as_ref().map(|_| self.clusters.clone());
        // Φ first: its Jacobian is taken at the state before the step. Under turbulence Φ's
        // update evaluates the wind at each centre and steps the centres with it (the noise is
        // most of the cost: once, not twice), and runs beside the loose pass, whose floor
        // groups step on one thread (`floor_groups.rs`): the two touch disjoint state, so the
        // pool's threads take Φ's blocks while one steps the groups. One after the other, the
        // groups' ~0.3-0.4 ms left a thread idle (storm large linear, `slod run ... --no-auto`,
        // mean of the last 180 steps, alternated, k = 64: 2.03 / 2.15 / 2.04 -> 1.81 / 1.86 /
        // 1.90 ms; positions byte-identical). Not in still air: the large fountain's Φ update
        // beside its loose pass (which takes the pool) made the dynamics 0.32-0.33 -> 0.40-0.41
        // ms at linear k = 64. Nor below `PAR_MIN` loose particles: there the hand-off costs
        // more than the pass (the paper-scale storm's linear step 0.41 -> 0.52 ms joined).
        let turbulent = self.clusters.shape == PhiShape::DragTurbulent && self.clusters.live() > 0;
        let plan = self.probe_plan();
        let (loose, clusters) = (&mut self.loose, &mut self.clusters);
        let fields = (&self.forces, &self.colliders[..]);
        let (floor, time, dt32, steps) = (self.floor, self.time, self.dt, self.steps);
        let probe = &mut self.split_probe;
        let phi = |cl: &mut Clusters| {
            let engine = (time, dt32, steps);
            Self::advance_turbulent_probed(cl, probe, (fields.0, &kernel), plan, engine);
        };
        if turbulent && loose.len() >= PAR_MIN {
            rayon::join(
                || Self::advance_loose(loose, fields, floor, time, dt32),
                || phi(clusters),
            );
        } else {
            Self::advance_loose(loose, fields, floor, time, dt32);
            if turbulent {
                phi(clusters);
            }
        }
        self.eager_loose();
        if self.clusters.live() == 0 {
            // Every particle loose: no cluster lane to step (free slots included).
            return;
        }
        let cl = &mut self.clusters;
        cl.phi.advance(
            cl.shape,
            &self.forces.kernel_at::<f32>(self.time),
            &cl.centre,
            &cl.velocity,
            dt,
        );
        for age in &mut cl.age {
            *age += dt;
        }
        let [cx, cy, cz] = &mut self.clusters.centre;
        let [vx, vy, vz] = &mut self.clusters.velocity;
        // Free slots are advanced too: no branch in the loop, and a free slot is reset when
        // it is reused.
        if !turbulent {
            let n = cx.len();
            self.centre_hand_off.run(n, PAR_MIN, |parallel| {
                let par_min = if parallel { 0 } else { usize::MAX };
                par_chunks6_above([cx, cy, cz, vx, vy, vz], CHUNK, par_min, |_, s| {
                    kernel.advance_all(shape, s, dt)
                })
            });
        }
        if let (Some(old), Some(eager)) = (old, self.eager.as_mut()) {
            for c in 0..old.slots() {
                if !old.alive[c] {
                    continue;
                }
                let d: [f64; 6] = std::array::from_fn(|a| {
                    if a < 3 {
                        self.clusters.centre[a][c] - old.centre[a][c]
                    } else {
                        self.clusters.velocity[a - 3][c] - old.velocity[a - 3][c]
                    }
                });
                for p in old.members(c as u32) {
                    let s = eager
                        .get_mut(&self.store.id[p])
                        .expect("every member has an eager state");
                    for a in 0..6 {
                        s[a] += d[a];
                    }
                }
            }
        }
    }

    /// Phase 2: Φ and the centres advance one step; the clock moves on.
    pub fn dynamics_phase(&mut self) {
        self.dynamics();
        self.time += f64::from(self.dt);
        self.steps += 1;
    }

    /// Phase 4: relocation (§4.3), with the top-down pass every `topdown_every` steps, the
    /// linear model's error control over a `topdown_every`-th of the slots each step, and
    /// compaction when the store has decayed.
    /// Returns the relocations.
    pub fn relocation_phase(&mut self) -> usize {
        let parts = u64::from(self.topdown_every);
        let part = (self.steps % parts) as usize;
        if self.clusters.live() == 0 {
            self.rehome(part, parts as usize);
            return 0;
        }
        let top_down = self.steps.is_multiple_of(u64::from(self.topdown_every));
        let relocations = self
            .tree
            .relocate_all(&mut self.clusters, &mut self.store, top_down);
        self.split_linear();
        self.dissolve_loose_clusters();
        self.rehome(part, parts as usize);
        // Not while a switch to loose empties the store (`DISSOLVE_S`): each halving of the
        // live members would compact it again, a copy of all that is left (6-12 ms at a time
        // on the large fountain); once it is done, what is left is small.
        if self.dissolve_budget.is_none() {
            self.clusters.compact(&mut self.store);
        }
        relocations
    }
}

#[cfg(test)]
mod tests {
    use super::{run_end, run_end_one_by_one};
    use crate::roi::RoiParams;
    use crate::scene::fountain::{fountain, FountainConfig, Scale};
    use crate::store::ParticleBatch;
    use crate::store::NONE;
    use crate::system::field::SlodSim;
    use crate::system::Simulation;
    use crate::tree::rules;

    /// Checks the bookkeeping, and that every live cluster out of the k-D tree lies in the
    /// cell box its next relocation test reads, inside its ROI; returns those clusters.
    fn lifted_in_their_cells(sim: &SlodSim) -> Vec<u32> {
        sim.check_invariants().expect("bookkeeping");
        let (cl, tree) = (&sim.clusters, &sim.tree);
        let lifted: Vec<u32> = (0..cl.slots() as u32)
            .filter(|&c| cl.alive[c as usize] && cl.node[c as usize] == NONE)
            .collect();
        for &c in &lifted {
            let i = c as usize;
            let x = cl.centre_of(c).map(|x| x as f32);
            let inside = (0..3).all(|a| cl.cell_lo[a][i] <= x[a] && x[a] < cl.cell_hi[a][i]);
            assert!(inside, "lifted cluster {c} at {x:?} outside its cell box");
            let roi = &tree.rois()[cl.roi[i] as usize].roi;
            assert!(
                roi.accepts(glam::Vec3::from(x), 0.0),
                "lifted cluster {c} left its ROI"
            );
        }
        lifted
    }

    /// Full clusters that cross a cell leave the k-D tree, and every one out of it after a
    /// step still lies in the cell box its next relocation test reads, inside its ROI: so it
    /// is placed again once it leaves either (or the top-down pass finds it in an ROI of
    /// higher precedence). The bookkeeping (every particle once, leaves and lifted clusters
    /// together the live ones) holds every step.
    #[test]
    fn full_clusters_leave_the_tree_and_keep_their_cell() {
        let (scale, model) = (Scale::Paper, crate::motion::MotionModel::Linear);
        let config = FountainConfig {
            scale,
            max_cluster: 16,
            model,
            ..Default::default()
        };
        let mut sim = super::super::fixed(&fountain(&config).expect("valid fountain"));
        let mut most = 0;
        for _ in 0..600 {
            sim.advance().expect("a step");
            most = most.max(lifted_in_their_cells(&sim).len());
        }
        assert!(
            tree_crossings(&sim) > 0 && most > 10,
            "{most} lifted at most"
        );
    }

    /// Under a turbulent wind Φ's shear spreads clusters past the merge reach, and such a
    /// cluster leaves the k-D tree though it is not full: it too keeps a cell box that holds
    /// its centre, inside its ROI, and the bookkeeping holds every step.
    #[test]
    fn wide_clusters_leave_the_tree_and_keep_their_cell() {
        use crate::scene::storm::{storm, StormConfig};
        let config = StormConfig {
            max_cluster: 64,
            model: crate::motion::MotionModel::Linear,
            ..Default::default()
        };
        let mut sim = super::super::fixed(&storm(&config).expect("valid storm"));
        let mut wide = 0;
        for _ in 0..600 {
            sim.advance().expect("a step");
            let (cl, rois) = (&sim.clusters, sim.tree.rois());
            for c in lifted_in_their_cells(&sim) {
                let limits = rois[cl.roi[c as usize] as usize].limits();
                let (lo, hi) = cl.position_bounds(c);
                if cl.size(c) < limits.max_cluster() && limits.overstretched(lo, hi) {
                    wide += 1;
                }
            }
        }
        assert!(wide > 0, "no wide cluster out of the tree");
    }

    /// A switch to loose (here the ROIs' maximum sizes set to 1) dissolves the ROIs' clusters
    /// over `DISSOLVE_S` of steps, at most an equal share of their members a step, and loses
    /// or duplicates no particle on the way; once it is over, every particle is loose.
    #[test]
    fn a_switch_to_loose_is_spread_over_steps() {
        let config = FountainConfig {
            scale: Scale::Paper,
            max_cluster: 16,
            model: crate::motion::MotionModel::Linear,
            ..Default::default()
        };
        let mut sim = super::super::fixed(&fountain(&config).expect("valid fountain"));
        for _ in 0..240 {
            sim.advance().expect("a step");
        }
        let members = |sim: &SlodSim| sim.particles() - sim.loose_particles();
        let before = members(&sim);
        assert!(
            before > 1000,
            "{before} clustered members before the switch"
        );
        let steps = ((super::super::DISSOLVE_S / sim.dt()).floor() as usize)
            .clamp(1, super::super::DISSOLVE_STEPS_MAX);
        // The members the floor takes in the switch's first step, which its share does not
        // count: a twin stepped without the switch (the same cull; its births clustered).
        let mut twin = sim.clone();
        twin.advance().expect("a step");
        let floor = (before + twin.counts().births as usize).saturating_sub(members(&twin));
        // Every ROI loose: the last one's switch dissolves what all of them hold.
        let rois = sim.tree().rois().len();
        for r in 0..rois {
            let params = RoiParams {
                max_cluster: 1,
                ..sim.roi_params(r).expect("a ROI")
            };
            sim.set_roi_params(r, params).expect("valid");
        }
        let share = before.div_ceil(steps);
        let mut left = vec![members(&sim)];
        for _ in 0..steps + 2 {
            sim.advance().expect("a step");
            sim.check_invariants().expect("bookkeeping");
            left.push(members(&sim));
        }
        // Each step dissolves whole clusters up to its share (the last one may overshoot it
        // by less than a cluster) beside what the floor takes, so more than a step passes
        // with clusters left.
        assert!(
            left[0] < before && left[0] + share + 16 + floor >= before,
            "{before} -> {left:?}, share {share}, {floor} at the floor"
        );
        assert!(left[1] > 0, "all dissolved in two steps: {left:?}");
        assert_eq!(*left.last().expect("steps"), 0, "{left:?}");
        assert_eq!(sim.loose_particles(), sim.particles());
    }

    #[test]
    fn a_run_tested_whole_ends_where_it_ends_one_by_one() {
        // Batches whose runs end at every kind of limit: size, reach, θ and λ.
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        for (max_cluster, breadth, theta, lambda) in [
            // Runs longer than the velocity tests' window.
            (200, 5.0, 0.3, 1.2),
            (200, 0.5, 0.3, 1.2),
            (64, 0.5, 0.3, 1.2),
            (8, 0.05, 0.3, 1.2),
            (32, 0.5, 0.02, 1.2),
            (16, 0.5, 0.3, 1.01),
        ] {
            let params = RoiParams::new(max_cluster, breadth, theta, lambda).unwrap();
            let limits = rules::Limits::new(&params);
            let mut batch = ParticleBatch::default();
            for _ in 0..500 {
                for a in 0..3 {
                    batch.pos[a].push(next() * 0.2);
                    batch.vel[a].push(if a == 1 { 5.0 } else { 0.0 } + next() * 0.3);
                }
                batch.mass.push(1.0);
                batch.death.push(2.0);
            }
            let (mut i, mut runs, mut whole) = (0, 0, 0);
            while i < batch.len() {
                let j = run_end(&batch, i, &limits);
                let reference = run_end_scalar(&batch, i, &limits);
                assert_eq!(j, reference, "run from {i}");
                assert_eq!(
                    run_end_one_by_one(&batch, i, &limits),
                    reference,
                    "run from {i}"
                );
                assert!(j > i);
                whole += usize::from(j - i == max_cluster as usize);
                (i, runs) = (j, runs + 1);
            }
            assert!(runs > 1, "{runs} runs");
            if max_cluster == 8 {
                assert!(whole < runs, "no run cut short by the reach");
            }
        }
    }

    /// Where a run ends, a member at a time in the plainest form: the box and the velocity
    /// test of each next member, in the arithmetic `run_end` must reproduce.
    fn run_end_scalar(batch: &ParticleBatch, i: usize, limits: &rules::Limits) -> usize {
        let p0 = batch.get(i);
        let v0 = p0.vel.as_dvec3().to_array();
        let (mut lo, mut hi) = (p0.pos, p0.pos);
        let mut j = i + 1;
        while j < batch.len() && !limits.is_full(j - i) {
            let p = batch.get(j);
            let (l, h) = (lo.min(p.pos), hi.max(p.pos));
            let fits = limits.spans_within(f64::from((h - l).max_element()));
            if !fits || !limits.velocities_compatible(v0, p.vel.as_dvec3().to_array()) {
                break;
            }
            (lo, hi) = (l, h);
            j += 1;
        }
        j
    }

    fn tree_crossings(sim: &SlodSim) -> u64 {
        sim.tree().stats().full_crossings
    }
}
