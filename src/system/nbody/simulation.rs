//! [`SlodNbody`] as a [`Simulation`] (§3, §6: the galaxy): the kick-drift-kick step with
//! relocation and the force evaluation between the drift and the second kick, the outputs in
//! id order, and by-id edits and ROI moves.

use super::SlodNbody;
use crate::dynamics::hand_off::run_step;
use crate::dynamics::leapfrog::{drift, kick};
use crate::dynamics::NBODY_STEP_PAR_MIN;
use crate::error::Result;
use crate::roi::Region;
use crate::store::ParticleId;
use crate::system::timings::ms;
use crate::system::{
    by_id, check_nbody_dt, NbodyTimings, ParticleStates, Particles, Simulation, StepCounts,
};
use glam::Vec3;
use std::time::Instant;

impl Simulation for SlodNbody {
    type Timings = NbodyTimings;

    /// On a pool worker or the calling thread, as measured
    /// ([`crate::dynamics::hand_off::run_step`]).
    fn step(&mut self, dt: f64) -> Result<()> {
        let mut choice = self.step_hand_off;
        let n = self.store.len();
        let (out, wall) = run_step(&mut choice, (n, NBODY_STEP_PAR_MIN), || {
            self.step_phases(dt)
        });
        self.step_hand_off = choice;
        self.last.set_wall(wall);
        out
    }

    fn dt(&self) -> f64 {
        self.dt
    }

    fn time(&self) -> f64 {
        self.time
    }

    fn particles(&self) -> usize {
        self.store.len()
    }

    fn clusters(&self) -> usize {
        self.clusters.live()
    }

    fn next_id(&self) -> ParticleId {
        self.store.next_id()
    }

    fn timings(&self) -> NbodyTimings {
        self.last
    }

    fn counts(&self) -> StepCounts {
        StepCounts {
            relocations: self.relocations,
            bodies: self.clusters.live() as u64,
            interactions: self.interactions,
            ..StepCounts::default()
        }
    }

    fn positions_axes(&self, out: &mut [Vec<f32>; 3]) {
        self.axes_f32(0, &self.slots_by_id(), out);
    }

    fn velocities_axes(&self, out: &mut [Vec<f32>; 3]) {
        self.axes_f32(1, &self.slots_by_id(), out);
    }

    fn snapshot(&self, out: &mut Particles) {
        let by_id = self.slots_by_id();
        self.axes_f32(0, &by_id, &mut out.pos);
        let store = &self.store;
        out.mass.clear();
        out.mass
            .extend(by_id.iter().map(|&(_, s)| store.mass[s as usize]));
        out.id.clear();
        out.id.extend(
            by_id
                .iter()
                .map(|&(_, s)| ParticleId::from_raw(store.id[s as usize])),
        );
        out.owner.clear();
        out.owner.extend(by_id.iter().map(|&(c, _)| c));
    }

    fn states(&self, out: &mut ParticleStates) {
        let by_id = self.slots_by_id();
        let st = self.member_states(&by_id);
        out.clear();
        for (&(_, s), &state) in by_id.iter().zip(&st) {
            out.push(state, f64::from(self.store.mass[s as usize]));
        }
    }

    fn get(&self, id: ParticleId) -> Result<(Vec3, Vec3)> {
        let (c, s) = by_id::locate(&self.store, &self.clusters, id)?;
        Ok(by_id::state_f32(&self.store, &self.clusters, c, s))
    }

    /// The body leaves its cluster and is inserted again through the master node; the next
    /// step evaluates the forces before its first kick.
    fn set(&mut self, id: ParticleId, pos: Vec3, vel: Vec3) -> Result<()> {
        crate::error::check_state(pos, vel)?;
        let at = by_id::locate(&self.store, &self.clusters, id)?;
        let (store, cl, tree) = (&mut self.store, &mut self.clusters, &mut self.tree);
        let m = by_id::take_out(store, cl, tree, at, Some((pos, vel)));
        tree.insert_particle(cl, store, &m);
        self.stale = true;
        Ok(())
    }

    /// The next step evaluates the forces before its first kick.
    fn kill(&mut self, id: ParticleId) -> Result<()> {
        let at = by_id::locate(&self.store, &self.clusters, id)?;
        let (store, cl, tree) = (&mut self.store, &mut self.clusters, &mut self.tree);
        by_id::take_out(store, cl, tree, at, None);
        self.stale = true;
        Ok(())
    }

    /// Checked now, applied in the next step after the drift, where relocation happens: so
    /// the step's first kick still has every cluster's own acceleration, and the forces are
    /// evaluated once, on the clusters as the new ROIs place them. A later move of the same
    /// ROI before that step replaces this one.
    fn set_roi_region(&mut self, r: usize, region: Region) -> Result<()> {
        self.tree.moved_roi(r, region)?;
        self.pending_regions.retain(|p| p.0 != r);
        self.pending_regions.push((r, region));
        Ok(())
    }

    #[cfg(feature = "snapshot")]
    fn save(&self, w: &mut dyn std::io::Write) -> Result<()> {
        crate::snapshot::write(
            w,
            crate::snapshot::EngineKind::NbodySlod,
            Some(self.clusters.model()),
            self.scene_digest,
            self,
        )
    }
}

impl SlodNbody {
    /// One kick-drift-kick step with relocation, each part timed.
    fn step_phases(&mut self, dt: f64) -> Result<()> {
        self.last.other_ms = 0.0;
        check_nbody_dt(dt)?;
        // After a set or kill the accelerations are re-evaluated first; that evaluation counts
        // in this step's force time.
        let t = Instant::now();
        if self.stale {
            self.refresh()?;
        }
        let refresh_ms = ms(t);
        self.dt = dt;
        let linear = self.linear();
        // Φ moves only clusters with members to carry (the clusters are the last force
        // evaluation's until the relocation below).
        let carried = self.carries();
        let relocations = self.tree.stats.relocations;
        let t0 = Instant::now();
        kick(&mut self.clusters.velocity, &self.acc, 0.5 * dt);
        drift(&mut self.clusters.centre, &self.clusters.velocity, dt);
        if carried {
            let cl = &mut self.clusters;
            cl.phi.kick(&self.tidal, 0.5 * dt);
        }
        let tn = Instant::now();
        self.near
            .kick(&mut self.clusters, &mut self.store, 0.5 * dt);
        let mut near_ms = ms(tn);
        if carried {
            self.clusters.phi.drift(dt);
        }
        if linear {
            self.clusters.age.iter_mut().for_each(|a| *a += dt);
        }
        let mut integrate = ms(t0) - near_ms;
        let t1 = Instant::now();
        for (r, region) in std::mem::take(&mut self.pending_regions) {
            self.tree
                .set_region(&mut self.clusters, &mut self.store, r, region)?;
        }
        self.tree
            .relocate_all(&mut self.clusters, &mut self.store, false);
        self.splits = if linear {
            self.split_overstretched()
        } else {
            0
        };
        self.clusters.compact(&mut self.store);
        self.last.relocate_ms = ms(t1);
        // Counted before the forces, so that the near field's turn is this step's (the
        // construction's evaluation was step 0's).
        self.steps += 1;
        self.forces()?;
        self.last.force_ms += refresh_ms;
        near_ms += self.last.near_ms;
        let t2 = Instant::now();
        kick(&mut self.clusters.velocity, &self.acc, 0.5 * dt);
        if self.carries() {
            self.clusters.phi.kick(&self.tidal, 0.5 * dt);
        }
        let tn = Instant::now();
        self.near
            .kick(&mut self.clusters, &mut self.store, 0.5 * dt);
        near_ms += ms(tn);
        self.last.near_ms = near_ms;
        integrate += ms(t2) - ms(tn);
        self.last.integrate_ms = integrate;
        self.time += dt;
        self.relocations = self.tree.stats.relocations - relocations;
        Ok(())
    }
}
