//! [`SlodSim`] as a [`Simulation`] (DESIGN "one step, as data flows"; §4.3, §4.4): one step
//! runs the phases in order (spawn, dynamics and collisions, cull, relocate) and times each;
//! then the outputs (positions, velocities, snapshots, states: the clusters' members through
//! their frames, then the loose particles), by-id reads and edits, ROI moves and saving.

use super::SlodSim;
use crate::cluster::MemberState;
use crate::dynamics::hand_off::run_step;
use crate::dynamics::PAR_MIN;
use crate::error::Result;
use crate::roi::Region;
use crate::store::ParticleId;
use crate::system::by_id;
use crate::system::extract::{snapshot_data, with_order};
use crate::system::timings::ms;
use crate::system::{
    check_dt32, Event, ParticleStates, Particles, Simulation, StepCounts, StepTimings,
};
use glam::Vec3;
use std::time::Instant;

impl Simulation for SlodSim {
    type Timings = StepTimings;

    /// On a pool worker or the calling thread, as measured
    /// ([`crate::dynamics::hand_off::run_step`]).
    fn step(&mut self, dt: f64) -> Result<()> {
        let mut choice = self.step_hand_off;
        let n = self.particles();
        let (out, wall) = run_step(&mut choice, (n, PAR_MIN), || self.step_phases(dt));
        self.step_hand_off = choice;
        self.last.set_wall(wall);
        out
    }

    fn dt(&self) -> f64 {
        f64::from(self.dt)
    }

    fn time(&self) -> f64 {
        self.time
    }

    fn particles(&self) -> usize {
        self.store.len() + self.loose.len()
    }

    /// Clusters and loose particles: the bodies a step simulates.
    fn clusters(&self) -> usize {
        self.clusters.live() + self.loose.len()
    }

    fn next_id(&self) -> ParticleId {
        self.store.next_id()
    }

    fn timings(&self) -> StepTimings {
        self.last
    }

    fn counts(&self) -> StepCounts {
        self.last_counts
    }

    fn positions_axes(&self, out: &mut [Vec<f32>; 3]) {
        self.extract(false, out);
    }

    fn velocities_axes(&self, out: &mut [Vec<f32>; 3]) {
        self.extract(true, out);
    }

    /// Clustered members first (owner: their cluster's slot), then the loose particles
    /// (owner [`crate::store::NONE`]).
    fn snapshot(&self, out: &mut Particles) {
        self.extract(false, &mut out.pos);
        snapshot_data(&self.store, &self.clusters, &self.buffers, out);
        for (id, mass, _) in self.loose.rows() {
            out.mass.push(mass);
            out.id.push(ParticleId::from_raw(id));
        }
        out.owner
            .extend(std::iter::repeat_n(crate::store::NONE, self.loose.len()));
    }

    fn states(&self, out: &mut ParticleStates) {
        let (cl, store) = (&self.clusters, &self.store);
        out.clear();
        with_order(cl, &self.buffers, |order| {
            for c in order {
                let phi = cl.phi_once(c);
                for s in cl.members(c) {
                    let state = cl.member_state_by(phi.as_ref(), store, c, s);
                    out.push(state, f64::from(store.mass[s]));
                }
            }
        });
        for m in self.loose.members() {
            out.push((m.pos, m.vel), f64::from(m.mass));
        }
    }

    fn get(&self, id: ParticleId) -> Result<(Vec3, Vec3)> {
        if let Some(i) = self.loose.index_of(id.raw()) {
            return Ok(self.loose.state(i));
        }
        let (c, s) = by_id::locate(&self.store, &self.clusters, id)?;
        Ok(by_id::state_f32(&self.store, &self.clusters, c, s))
    }

    /// The particle leaves its cluster and is inserted again through the master node.
    fn set(&mut self, id: ParticleId, pos: Vec3, vel: Vec3) -> Result<()> {
        crate::error::check_state(pos, vel)?;
        let m = if let Some(i) = self.loose.index_of(id.raw()) {
            MemberState {
                pos: pos.as_dvec3().to_array(),
                vel: vel.as_dvec3().to_array(),
                ..self.loose.take(i)
            }
        } else {
            let at = by_id::locate(&self.store, &self.clusters, id)?;
            let (store, cl, tree) = (&mut self.store, &mut self.clusters, &mut self.tree);
            by_id::take_out(store, cl, tree, at, Some((pos, vel)))
        };
        if let Some(e) = self.eager.as_mut() {
            e.insert(m.id, [m.pos, m.vel].concat().try_into().expect("six"));
        }
        self.place(&m);
        Ok(())
    }

    fn kill(&mut self, id: ParticleId) -> Result<()> {
        if let Some(i) = self.loose.index_of(id.raw()) {
            self.loose.take(i);
        } else {
            let at = by_id::locate(&self.store, &self.clusters, id)?;
            let (store, cl, tree) = (&mut self.store, &mut self.clusters, &mut self.tree);
            by_id::take_out(store, cl, tree, at, None);
        }
        if let Some(e) = self.eager.as_mut() {
            e.remove(&id.raw());
        }
        if let Some(ev) = self.events.as_mut() {
            ev.push(Event::Died { id });
        }
        Ok(())
    }

    /// Only ROI `r`'s own clusters are reinserted; clusters of lower ROIs that it now covers
    /// rise to it on the next top-down pass (§4.3). The last ROI must stay a background.
    fn set_roi_region(&mut self, r: usize, region: Region) -> Result<()> {
        self.tree
            .set_region(&mut self.clusters, &mut self.store, r, region)
    }

    #[cfg(feature = "snapshot")]
    fn save(&self, w: &mut dyn std::io::Write) -> Result<()> {
        crate::snapshot::write(
            w,
            crate::snapshot::EngineKind::FieldSlod,
            Some(self.clusters.model()),
            self.scene_digest,
            self,
        )
    }
}

impl SlodSim {
    /// One step's phases in order (spawn, dynamics and collisions, cull, relocate), each timed.
    fn step_phases(&mut self, dt: f64) -> Result<()> {
        self.dt = check_dt32(dt)?;
        self.last.other_ms = 0.0;
        let splits_before = self.tree.stats.splits;
        let t0 = Instant::now();
        let births = self.spawn_phase();
        self.last.spawn_ms = ms(t0);
        let t1 = Instant::now();
        self.dynamics_phase();
        self.collision_phase();
        self.last.dynamics_ms = ms(t1);
        let t2 = Instant::now();
        // The next step's births are drawn on an idle core beside the cull and the relocation
        // (`births.rs`).
        self.births.draw_ahead(&self.emitters, self.time, self.dt);
        let deaths = self.cull_phase();
        self.last.cull_ms = ms(t2);
        let t3 = Instant::now();
        let relocations = self.relocation_phase();
        self.last.relocation_ms = ms(t3);
        self.last_counts = StepCounts {
            births: births as u64,
            deaths: deaths as u64,
            relocations: relocations as u64,
            bodies: (self.clusters.live() + self.loose.len()) as u64,
            interactions: 0,
        };
        let dt = f64::from(self.dt);
        let (b, d) = (births as u64, deaths as u64);
        if let Some(wants) = self.auto.as_ref().map(|a| a.wants_loose_floor(dt, b, d)) {
            // The frame is taken before the sample is timed: the sample is not in it.
            let frame = self.last.total() + self.buffers.take_extract_ms();
            let n = self.store.len() + self.loose.len();
            let floor = if wants { self.loose_floor_ns() } else { None };
            if let Some(auto) = self.auto.as_mut() {
                if auto.observe(dt, frame, n, b, d, floor) {
                    self.refresh_loose();
                }
            }
        }
        let splits = self.tree.stats.splits - splits_before;
        if let (Some(ev), true) = (self.events.as_mut(), splits > 0) {
            ev.push(Event::Split { count: splits });
        }
        Ok(())
    }
}
