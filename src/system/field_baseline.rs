//! The no-SLOD baseline: the same scene, every particle simulated, in a dedicated loop.
//!
//! It is as strong as we can make plain per-particle code: SoA `f32` lanes, the branch-free
//! field kernel (packed SIMD after inlining), parallel over chunks with rayon, deaths found in
//! the same chunk while it is still in cache, removal by swap from the top so a step moves
//! only the dead. Bytes moved per particle per step: read position, velocity and death time
//! (28 B), write position and velocity (24 B): [`BYTES_PER_PARTICLE`].

use crate::collider::Collider;
use crate::dynamics::field::FieldForces;
use crate::dynamics::hand_off::{run_step, HandOff};
use crate::dynamics::PAR_MIN;
use crate::emitter::Emitter;
use crate::error::{Result, SlodError};
use crate::roi::Region;
use crate::scene::Scene;
use crate::store::{ParticleId, ParticleInit};
use crate::system::loose::{LooseAt, LooseParticles};
use crate::system::timings::ms;
use crate::system::{
    check_dt32, check_region, ParticleStates, Particles, Simulation, StepCounts, StepTimings,
};
use glam::Vec3;
use std::time::Instant;

/// Memory traffic of one particle's step.
pub const BYTES_PER_PARTICLE: usize = 52;

/// Every particle simulated.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct BaselineSim {
    /// The [`crate::snapshot::digest`] of the scene this engine was made from: written in
    /// its snapshots' header, so that a snapshot named with another scene is refused.
    scene_digest: u64,
    /// Every particle, loose: absolute states stepped by the particle kernel.
    particles: LooseParticles,
    /// Field forces.
    forces: FieldForces,
    /// Emitters (same seeds as the SLOD run, so the same particles are born).
    emitters: Vec<Emitter>,
    /// Kill plane.
    floor: Option<f32>,
    /// Simulated time.
    time: f64,
    /// Fixed step.
    dt: f32,
    /// The last step's timings.
    last: StepTimings,
    /// The last step's counts.
    last_counts: StepCounts,
    /// Solids the particles bounce off, tested per particle after each move.
    colliders: Vec<Collider>,
    #[serde(skip)]
    births: crate::system::births::Births,
    /// Whether the whole step runs on a pool worker, measured.
    #[serde(skip)]
    step_hand_off: HandOff,
}

impl BaselineSim {
    /// The baseline for a scene.
    pub fn new(scene: &Scene) -> Result<Self> {
        scene.validate()?;
        Ok(Self {
            scene_digest: crate::snapshot::digest(scene),
            particles: LooseParticles::default(),
            forces: scene.forces,
            emitters: scene.emitters.clone(),
            floor: scene.floor,
            time: 0.0,
            dt: scene.dt,
            last: StepTimings::default(),
            last_counts: StepCounts::default(),
            colliders: scene.colliders.clone(),
            births: Default::default(),
            step_hand_off: HandOff::default(),
        })
    }

    /// Changes the field forces (checked).
    pub fn set_forces(&mut self, forces: FieldForces) -> Result<()> {
        forces.validate()?;
        self.forces = forces;
        Ok(())
    }

    fn index_of(&self, id: ParticleId) -> Result<LooseAt> {
        self.particles
            .index_of(id.raw())
            .ok_or(SlodError::NoSuchParticle(id))
    }

    /// Reads a simulation written by [`Simulation::save`].
    #[cfg(feature = "snapshot")]
    pub fn load(r: impl std::io::Read) -> Result<Self> {
        let sim: Self = crate::snapshot::read(r, crate::snapshot::EngineKind::FieldBaseline)?;
        let s = &sim.particles.store;
        let n = s.slots();
        if s.len() != n || s.pos.iter().chain(&s.vel).any(|c| c.len() != n) {
            return Err(SlodError::BrokenInvariant(
                "the store's columns differ in length".into(),
            ));
        }
        Ok(sim)
    }

    /// Spawns one checked particle; returns its id.
    pub fn spawn(&mut self, p: &ParticleInit) -> Result<ParticleId> {
        let s = &mut self.particles.store;
        let i = s.spawn(p)?;
        Ok(ParticleId::from_raw(s.id[i]))
    }
}

impl Simulation for BaselineSim {
    type Timings = StepTimings;

    /// On a pool worker or the calling thread, as measured
    /// ([`crate::dynamics::hand_off::run_step`]).
    fn step(&mut self, dt: f64) -> Result<()> {
        let mut choice = self.step_hand_off;
        let n = self.particles.len();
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
        self.particles.len()
    }

    fn clusters(&self) -> usize {
        self.particles.len()
    }

    fn next_id(&self) -> ParticleId {
        self.particles.store.next_id()
    }

    fn timings(&self) -> StepTimings {
        self.last
    }

    fn counts(&self) -> StepCounts {
        self.last_counts
    }

    fn positions_axes(&self, out: &mut [Vec<f32>; 3]) {
        out.iter_mut().for_each(Vec::clear);
        self.particles.append_axes(false, out);
    }

    fn velocities_axes(&self, out: &mut [Vec<f32>; 3]) {
        out.iter_mut().for_each(Vec::clear);
        self.particles.append_axes(true, out);
    }

    fn snapshot(&self, out: &mut Particles) {
        self.positions_axes(&mut out.pos);
        let s = &self.particles.store;
        out.mass.clone_from(&s.mass);
        out.id.clear();
        out.id.extend(s.id.iter().map(|&i| ParticleId::from_raw(i)));
        out.owner.clear();
    }

    fn states(&self, out: &mut ParticleStates) {
        let s = &self.particles.store;
        out.clear();
        for i in 0..s.len() {
            let p = [s.pos[0][i], s.pos[1][i], s.pos[2][i]].map(f64::from);
            let v = [s.vel[0][i], s.vel[1][i], s.vel[2][i]].map(f64::from);
            out.push((p, v), f64::from(s.mass[i]));
        }
    }

    fn get(&self, id: ParticleId) -> Result<(Vec3, Vec3)> {
        Ok(self.particles.state(self.index_of(id)?))
    }

    fn set(&mut self, id: ParticleId, pos: Vec3, vel: Vec3) -> Result<()> {
        crate::error::check_state(pos, vel)?;
        let i = self.index_of(id)?;
        self.particles.set_state(i, pos, vel);
        Ok(())
    }

    fn kill(&mut self, id: ParticleId) -> Result<()> {
        let i = self.index_of(id)?;
        self.particles.take(i);
        Ok(())
    }

    fn set_roi_region(&mut self, _r: usize, region: Region) -> Result<()> {
        check_region(&region)
    }

    #[cfg(feature = "snapshot")]
    fn save(&self, w: &mut dyn std::io::Write) -> Result<()> {
        crate::snapshot::write(
            w,
            crate::snapshot::EngineKind::FieldBaseline,
            None,
            self.scene_digest,
            self,
        )
    }
}

impl BaselineSim {
    /// One step: emission, the particle kernel, deaths; each timed.
    fn step_phases(&mut self, dt: f64) -> Result<()> {
        self.dt = check_dt32(dt)?;
        self.last.other_ms = 0.0;
        let t0 = Instant::now();
        // Drawn beside the last step's compaction where it could be (`births.rs`), as the
        // SLOD engine's are beside its cull and relocation.
        for batch in self.births.draw(&mut self.emitters, self.time, self.dt) {
            self.particles.append_new(batch);
        }
        self.last.spawn_ms = ms(t0);
        let t1 = Instant::now();
        let t = (self.time + f64::from(self.dt)) as f32;
        let floor = self.floor.unwrap_or(f32::NEG_INFINITY);
        self.particles
            .advance(&self.forces, &self.colliders, floor, t, self.dt);
        self.time += f64::from(self.dt);
        self.last.dynamics_ms = ms(t1);
        let t2 = Instant::now();
        // The store's next pages are faulted in beside the serial work to the next kernel
        // pass, as the SLOD engine's are (`store::prefault`).
        self.particles.prefault_ahead();
        self.births.draw_ahead(&self.emitters, self.time, self.dt);
        let deaths = self.particles.remove_dead(None);
        self.last.cull_ms = ms(t2);
        self.last.relocation_ms = 0.0;
        self.last_counts = StepCounts {
            births: self.births.len() as u64,
            deaths: deaths as u64,
            relocations: 0,
            bodies: self.particles.len() as u64,
            interactions: 0,
        };
        Ok(())
    }
}
