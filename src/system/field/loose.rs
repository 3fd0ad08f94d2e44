//! Where the field SLOD engine keeps a particle: in the SLOD-tree, or loose in a flat array
//! stepped by the baseline's kernel where its ROI does not cluster ([`crate::system::loose`],
//! DESIGN "singletons are not clusters") or after its cluster reached the floor (`floor.rs`),
//! and `auto` mode's switch between the two ([`crate::system::auto`]).

use super::floor::FLOOR_HORIZON_S;
use super::*;
use crate::dynamics::descent::Descent;
use crate::system::loose::LooseAt;

impl SlodSim {
    /// Turns `auto` mode ([`crate::system::auto`]) on (from its warm-up) or off. Off, the ROIs
    /// cluster as configured whatever it costs (what `slod compare`'s fixed-size rows and the
    /// governor run, and what runs that must repeat bit for bit need: `auto` decides on
    /// measured frame times). It is on by default.
    pub fn set_auto(&mut self, on: bool) {
        self.auto = on.then(AutoMode::default);
        self.refresh_loose();
    }

    /// `auto` mode's state, if it is on.
    pub fn auto(&self) -> Option<&AutoMode> {
        self.auto.as_ref()
    }

    /// Does ROI `r` keep its particles loose, one by one in a flat array stepped by the
    /// baseline's kernel (DESIGN "singletons are not clusters")? Yes where its maximum cluster
    /// size is 1 (a one-member cluster costs a centre, a Φ, a block and a leaf, and buys
    /// nothing), and everywhere while `auto` mode runs its probe or has found that clustering
    /// does not pay ([`crate::system::auto`]).
    pub fn is_loose(&self, r: usize) -> bool {
        self.loose_rois.get(r).copied().unwrap_or(false)
    }

    /// Particles held loose now.
    pub fn loose_particles(&self) -> usize {
        self.loose.len()
    }

    /// Of the loose particles, those in floor groups: survivors of linear clusters that
    /// reached the floor in a turbulent wind ([`crate::system::floor_groups`]).
    pub fn floor_grouped(&self) -> usize {
        self.loose.floor_groups().len()
    }

    /// Puts particle `m` where the master node sends it: loose if its ROI is loose, else into
    /// the SLOD-tree.
    pub(super) fn place(&mut self, m: &MemberState) {
        let pos = Vec3::from(m.pos.map(|x| x as f32));
        if self.is_loose(self.tree.master_find(pos, m.mass) as usize) {
            self.loose.push(m);
        } else {
            self.tree
                .insert_particle(&mut self.clusters, &mut self.store, m);
        }
    }

    /// Recomputes which ROIs are loose after their parameters or `auto` mode changed, then
    /// dissolves the clusters of loose ROIs and sends loose particles whose ROI now clusters
    /// into the tree ([`REHOME_MAX`] now, the rest over the next steps).
    pub(super) fn refresh_loose(&mut self) {
        let all = self.auto.as_ref().is_some_and(AutoMode::loose);
        let now: Vec<bool> = self
            .tree
            .rois()
            .iter()
            .map(|t| all || t.roi.params.max_cluster <= 1)
            .collect();
        if now == self.loose_rois {
            return;
        }
        self.loose_rois = now;
        self.rehome_quiet = false;
        // The clusters the switch makes loose go over the next steps ([`DISSOLVE_S`]).
        let members: usize = (self.clusters_in_loose_rois())
            .map(|c| self.clusters.size(c))
            .sum();
        let steps = (DISSOLVE_S / f64::from(self.dt)).floor() as usize;
        let steps = steps.clamp(1, DISSOLVE_STEPS_MAX);
        self.dissolve_budget = (members > 0).then(|| (members.div_ceil(steps), steps));
        self.loose.reserve(members);
        self.dissolve_loose_clusters();
        self.rehome(0, 1);
    }

    /// The live clusters that sit in a loose ROI, in slot order.
    fn clusters_in_loose_rois(&self) -> impl Iterator<Item = u32> + '_ {
        let cl = &self.clusters;
        (0..cl.slots() as u32)
            .filter(|&c| cl.alive[c as usize] && self.loose_rois[cl.roi[c as usize] as usize])
    }

    /// Dissolves the clusters that sit in a loose ROI, their members made loose: every one,
    /// or while a switch to loose is under way ([`DISSOLVE_S`]) clusters in slot order until
    /// its share of members for this step is met. Returns the clusters dissolved. A scan of
    /// the slots' ROI numbers, run only while some ROIs are loose and some are not (clusters
    /// reach a loose ROI by relocation) or clusters are left in loose ROIs.
    pub(super) fn dissolve_loose_clusters(&mut self) -> usize {
        let any = self.loose_rois.iter().any(|&l| l);
        let all = self.loose_rois.iter().all(|&l| l);
        if !any || (all && self.clusters.live() == 0) {
            self.dissolve_budget = None;
            return 0;
        }
        let hit: Vec<u32> = self.clusters_in_loose_rois().collect();
        let budget = match self.dissolve_budget {
            Some((members, left)) if left > 0 => {
                self.dissolve_budget = Some((members, left - 1));
                members
            }
            _ => usize::MAX,
        };
        let (mut dissolved, mut members) = (0, 0);
        let mut states = std::mem::take(&mut self.group);
        for &c in &hit {
            if members >= budget {
                break;
            }
            members += self.clusters.size(c);
            dissolved += 1;
            states.clear();
            self.tree.detach(&mut self.clusters, c);
            self.clusters.dissolve(&mut self.store, c, &mut states);
            for m in &states {
                self.loose.push(m);
            }
        }
        self.group = states;
        if dissolved == hit.len() {
            self.dissolve_budget = None;
        }
        dissolved
    }

    /// Sends the loose particles among the `part`-th of `parts` equal index ranges whose ROI
    /// now clusters into the SLOD-tree, [`REHOME_MAX`] at most. Returns how many moved. Spread over steps like the
    /// error control: a loose particle simulated a few steps longer is exact, so a delay
    /// costs time, never accuracy.
    ///
    /// A particle whose floor test would fall due within [`FLOOR_HORIZON_S`]
    /// ([`Descent::safe_time`]) stays loose (it was dissolved there,
    /// [`SlodSim::dissolve_at_floor`], or will be). Once no ROI is loose and a whole cycle,
    /// begun at its first part, moved nothing, the scan stops until the ROIs or the forces
    /// change: then the loose particles are floor survivors, which stay loose until they die,
    /// and scanning them each step cost 0.05–0.08 ms of the large fountain's step.
    pub(super) fn rehome(&mut self, part: usize, parts: usize) -> usize {
        if self.loose.is_empty() || self.loose_rois.iter().all(|&l| l) {
            self.rehome_cycle = None;
            return 0;
        }
        let none_loose = !self.loose_rois.iter().any(|&l| l);
        if none_loose && self.rehome_quiet {
            return 0;
        }
        if part == 0 {
            self.rehome_cycle = Some(0);
        }
        let descent = Descent::of(&self.forces);
        // The flat array only: the floor groups' members are floor survivors.
        let n = self.loose.flat_len();
        let (from, to) = (n * part / parts, n * (part + 1) / parts);
        let mut moved = 0;
        // Highest index first: the particle a removal swaps in comes from above the range's
        // unvisited part.
        for i in (from..to).rev() {
            if moved == REHOME_MAX {
                break;
            }
            let (p, v) = self.loose.state(LooseAt::Flat(i));
            if let Some(floor) = self.floor {
                if descent.safe_time(f64::from(p.y - floor), f64::from(v.y)) < FLOOR_HORIZON_S {
                    continue;
                }
            }
            let r = self.tree.master_find(p, self.loose.store.mass[i]) as usize;
            if !self.loose_rois[r] {
                let m = self.loose.take(LooseAt::Flat(i));
                self.tree
                    .insert_particle(&mut self.clusters, &mut self.store, &m);
                moved += 1;
            }
        }
        if let Some(cycle) = self.rehome_cycle.as_mut() {
            *cycle += moved;
        }
        if part + 1 == parts && none_loose && self.rehome_cycle == Some(0) {
            self.rehome_quiet = true;
        }
        moved
    }

    /// A lower bound on the loose frame per particle-step, ns, for `auto` mode's decision
    /// without a probe ([`crate::system::auto`]): the particles' kernel timed on
    /// as many states as there are cluster slots, from 1,024 (repeated) to
    /// [`LOOSE_FLOOR_SAMPLE`], copied from the cluster centres (states of this scene; the
    /// kernel's cost does not depend on them), in cache and on one thread, divided by the
    /// pool's threads. At least 1,024 keeps the clock's own cost (tens of ns) a few hundredths
    /// of a ns a state; at most 4,096 keeps the sample's cost at the paper scale's a few
    /// hundredths of its frames. `None` without clusters.
    pub(super) fn loose_floor_ns(&mut self) -> Option<f64> {
        let cl = &self.clusters;
        let slots = cl.slots();
        if slots == 0 {
            return None;
        }
        let n = slots.clamp(1024, LOOSE_FLOOR_SAMPLE);
        let s = &mut self.floor_sample;
        for a in 0..3 {
            s[a].clear();
            s[a].extend((0..n).map(|i| cl.centre[a][i % slots] as f32));
            s[3 + a].clear();
            s[3 + a].extend((0..n).map(|i| cl.velocity[a][i % slots] as f32));
        }
        let kernel = self.forces.kernel_at::<f32>(self.time);
        let [px, py, pz, vx, vy, vz] = s;
        let t0 = Instant::now();
        kernel.advance_all(self.forces.shape(), [px, py, pz, vx, vy, vz], self.dt);
        let ns = t0.elapsed().as_secs_f64() * 1e9 / n as f64;
        Some(ns / rayon::current_num_threads() as f64)
    }

    /// Removes the loose particles the dynamics found dead, and reports `dead` (the ids of
    /// clustered members that died, when they are recorded) with them. Returns the loose
    /// deaths.
    pub(super) fn cull_loose(&mut self, mut dead: Vec<u64>) -> usize {
        let ids = (self.eager.is_some() || self.events.is_some()).then_some(&mut dead);
        let deaths = self.loose.remove_dead(ids);
        if let Some(e) = self.eager.as_mut() {
            for id in &dead {
                e.remove(id);
            }
        }
        if let Some(ev) = self.events.as_mut() {
            ev.extend(dead.iter().map(|&id| Event::Died {
                id: ParticleId::from_raw(id),
            }));
        }
        deaths
    }

    /// Loose particles: the baseline's pass (and the floor groups'), colliders and deaths found
    /// in it, over the step of `dt` from `time`. The fields it reads, not `self`: it runs beside
    /// the clusters' turbulent update ([`SlodSim::dynamics`]).
    pub(super) fn advance_loose(
        loose: &mut LooseParticles,
        (forces, colliders): (&FieldForces, &[Collider]),
        floor: Option<f32>,
        time: f64,
        dt: f32,
    ) {
        if loose.is_empty() {
            return;
        }
        let t = (time + f64::from(dt)) as f32;
        loose.advance(forces, colliders, floor.unwrap_or(f32::NEG_INFINITY), t, dt);
    }

    /// The eager scheme follows the loose particles from the states the step gave them.
    pub(super) fn eager_loose(&mut self) {
        if let Some(e) = self.eager.as_mut() {
            for m in self.loose.members() {
                e.insert(m.id, [m.pos, m.vel].concat().try_into().expect("six"));
            }
        }
    }
}
