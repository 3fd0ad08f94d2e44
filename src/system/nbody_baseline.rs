//! The N-body baseline (§6.2 "without SLOD"): every particle is a body of the solver, stepped
//! by kick-drift-kick leapfrog in `f64`.

use crate::dynamics::gravity::{Bodies, Gravity};
use crate::dynamics::hand_off::{run_step, HandOff};
use crate::dynamics::leapfrog::{drift, kick};
use crate::dynamics::NBODY_STEP_PAR_MIN;
use crate::error::{Result, SlodError};
use crate::roi::Region;
use crate::scene::NbodyScene;
use crate::store::ParticleId;
use crate::system::nbody::record;
use crate::system::timings::ms;
use crate::system::{
    check_nbody_dt, check_region, NbodyTimings, ParticleStates, Particles, Simulation, StepCounts,
};
use glam::Vec3;
use rayon::prelude::*;
use std::time::Instant;

/// No SLOD: every particle is a body of the solver.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct NbodyBaseline {
    /// The [`crate::snapshot::digest`] of the scene this engine was made from: written in
    /// its snapshots' header, so that a snapshot named with another scene is refused.
    scene_digest: u64,
    pos: [Vec<f64>; 3],
    vel: [Vec<f64>; 3],
    mass: Vec<f64>,
    /// Particle numbers, ascending (a kill removes a body in place, so the columns stay in id
    /// order).
    id: Vec<u64>,
    next_id: u64,
    acc: [Vec<f64>; 3],
    gravity: Gravity,
    dt: f64,
    time: f64,
    /// The accelerations are not those of the positions (a body was set or killed): the next
    /// step evaluates them first.
    stale: bool,
    /// Whether the whole step runs on a pool worker, measured.
    #[serde(skip)]
    step_hand_off: HandOff,
    last: NbodyTimings,
    interactions: u64,
}

impl NbodyBaseline {
    /// The baseline for a scene (every body checked); evaluates the initial forces.
    pub fn new(scene: &NbodyScene, gravity: Gravity) -> Result<Self> {
        scene.validate()?;
        let n = scene.bodies.len();
        let mut s = Self {
            scene_digest: crate::snapshot::digest(scene),
            pos: Default::default(),
            vel: Default::default(),
            mass: Vec::with_capacity(n),
            id: (0..n as u64).collect(),
            next_id: n as u64,
            acc: Default::default(),
            gravity,
            dt: scene.dt,
            time: 0.0,
            stale: false,
            step_hand_off: HandOff::default(),
            last: NbodyTimings::default(),
            interactions: 0,
        };
        for b in &scene.bodies {
            b.validate()?;
            for a in 0..3 {
                s.pos[a].push(b.pos[a]);
                s.vel[a].push(b.vel[a]);
            }
            s.mass.push(b.mass);
        }
        s.forces()?;
        Ok(s)
    }

    /// Accelerations of the last force evaluation, per particle.
    pub fn accelerations(&self) -> &[Vec<f64>; 3] {
        &self.acc
    }

    /// Reads a simulation written by [`Simulation::save`].
    #[cfg(feature = "snapshot")]
    pub fn load(r: impl std::io::Read) -> Result<Self> {
        let sim: Self = crate::snapshot::read(r, crate::snapshot::EngineKind::NbodyBaseline)?;
        let n = sim.mass.len();
        let columns = sim.pos.iter().chain(&sim.vel).chain(&sim.acc);
        if sim.id.len() != n || columns.into_iter().any(|c| c.len() != n) {
            return Err(SlodError::BrokenInvariant(
                "the body columns differ in length".into(),
            ));
        }
        Ok(sim)
    }

    fn forces(&mut self) -> Result<()> {
        let b = Bodies::new([&self.pos[0], &self.pos[1], &self.pos[2]], &self.mass);
        let f = self.gravity.accelerations(b, &mut self.acc)?;
        (self.last, self.interactions) = record(self.last, f);
        self.stale = false;
        Ok(())
    }

    fn index_of(&self, id: ParticleId) -> Result<usize> {
        self.id
            .binary_search(&id.raw())
            .map_err(|_| SlodError::NoSuchParticle(id))
    }

    fn to_f32(src: &[Vec<f64>; 3], out: &mut [Vec<f32>; 3]) {
        for (o, p) in out.iter_mut().zip(src) {
            o.resize(p.len(), 0.0);
            o.par_chunks_mut(crate::dynamics::CHUNK)
                .zip(p.par_chunks(crate::dynamics::CHUNK))
                .for_each(|(o, p)| o.iter_mut().zip(p).for_each(|(o, &p)| *o = p as f32));
        }
    }
}

impl Simulation for NbodyBaseline {
    type Timings = NbodyTimings;

    /// On a pool worker or the calling thread, as measured
    /// ([`crate::dynamics::hand_off::run_step`]).
    fn step(&mut self, dt: f64) -> Result<()> {
        let mut choice = self.step_hand_off;
        let n = self.mass.len();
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
        self.mass.len()
    }

    fn clusters(&self) -> usize {
        self.mass.len()
    }

    fn next_id(&self) -> ParticleId {
        ParticleId::from_raw(self.next_id)
    }

    fn timings(&self) -> NbodyTimings {
        self.last
    }

    fn counts(&self) -> StepCounts {
        StepCounts {
            bodies: self.mass.len() as u64,
            interactions: self.interactions,
            ..StepCounts::default()
        }
    }

    fn positions_axes(&self, out: &mut [Vec<f32>; 3]) {
        Self::to_f32(&self.pos, out);
    }

    fn velocities_axes(&self, out: &mut [Vec<f32>; 3]) {
        Self::to_f32(&self.vel, out);
    }

    fn snapshot(&self, out: &mut Particles) {
        self.positions_axes(&mut out.pos);
        out.mass.clear();
        out.mass.extend(self.mass.iter().map(|&m| m as f32));
        out.id.clear();
        out.id
            .extend(self.id.iter().map(|&i| ParticleId::from_raw(i)));
        out.owner.clear();
    }

    fn states(&self, out: &mut ParticleStates) {
        out.pos.clone_from(&self.pos);
        out.vel.clone_from(&self.vel);
        out.mass.clone_from(&self.mass);
    }

    fn get(&self, id: ParticleId) -> Result<(Vec3, Vec3)> {
        let i = self.index_of(id)?;
        let p = Vec3::new(
            self.pos[0][i] as f32,
            self.pos[1][i] as f32,
            self.pos[2][i] as f32,
        );
        let v = Vec3::new(
            self.vel[0][i] as f32,
            self.vel[1][i] as f32,
            self.vel[2][i] as f32,
        );
        Ok((p, v))
    }

    fn set(&mut self, id: ParticleId, pos: Vec3, vel: Vec3) -> Result<()> {
        crate::error::check_state(pos, vel)?;
        let i = self.index_of(id)?;
        for a in 0..3 {
            self.pos[a][i] = f64::from(pos[a]);
            self.vel[a][i] = f64::from(vel[a]);
        }
        self.stale = true;
        Ok(())
    }

    fn kill(&mut self, id: ParticleId) -> Result<()> {
        let i = self.index_of(id)?;
        for c in self
            .pos
            .iter_mut()
            .chain(&mut self.vel)
            .chain(&mut self.acc)
        {
            c.remove(i);
        }
        self.mass.remove(i);
        self.id.remove(i);
        self.stale = true;
        Ok(())
    }

    fn set_roi_region(&mut self, _r: usize, region: Region) -> Result<()> {
        check_region(&region)
    }

    #[cfg(feature = "snapshot")]
    fn save(&self, w: &mut dyn std::io::Write) -> Result<()> {
        crate::snapshot::write(
            w,
            crate::snapshot::EngineKind::NbodyBaseline,
            None,
            self.scene_digest,
            self,
        )
    }
}

impl NbodyBaseline {
    /// One kick-drift-kick step, each part timed.
    fn step_phases(&mut self, dt: f64) -> Result<()> {
        self.last.other_ms = 0.0;
        check_nbody_dt(dt)?;
        // After a set or kill the accelerations are re-evaluated first; that evaluation counts
        // in this step's force time.
        let t = Instant::now();
        if self.stale {
            self.forces()?;
        }
        let refresh_ms = ms(t);
        self.dt = dt;
        let t0 = Instant::now();
        kick(&mut self.vel, &self.acc, 0.5 * dt);
        drift(&mut self.pos, &self.vel, dt);
        let mut integrate = ms(t0);
        self.forces()?;
        self.last.force_ms += refresh_ms;
        let t1 = Instant::now();
        kick(&mut self.vel, &self.acc, 0.5 * dt);
        integrate += ms(t1);
        self.last.integrate_ms = integrate;
        self.time += dt;
        Ok(())
    }
}
