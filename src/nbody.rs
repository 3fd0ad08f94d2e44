//! N-body systems (§3, §6: the galaxy): self-gravity from a [`Gravity`] solver and
//! kick-drift-kick leapfrog, either on every particle ([`NbodyBaseline`], no SLOD) or on the
//! clusters of a SLOD-tree ([`SlodNbody`]), built on the same store, clusters, tree and
//! relocation as the fountain.
//!
//! Under SLOD the bodies the solver sees are cluster centres of mass with the clusters' total
//! masses (§4.4: "each cluster is simulated as one particle"). With a mass partition (§6.1) the
//! heavy-band clusters form one tree and the light-band clusters another; heavy clusters feel
//! only the heavy tree, light clusters both.
//!
//! One step: kick (½ dt, the acceleration kept from the last step), drift, relocate (merges and
//! splits happen here, between the drift and the force evaluation, so every cluster the next
//! kick reads has an acceleration of its own), forces, kick (½ dt).
//!
//! Under the linear motion model ([`crate::motion`], `PhiShape::Tidal`) the walk also returns
//! each cluster centre's tidal tensor `T = ∂a/∂x`, and Φ takes the variational leapfrog beside
//! the centre: `Y += ½dt·T·(I + X)`, `V += ½dt·T·P` with each kick, `X += dt·Y`, `P += dt·V`
//! with the drift. That is the exact derivative of the discrete step the centre takes, so a
//! member follows its own leapfrog orbit to first order in its offset. Clusters whose members
//! spread past twice the breadth are halved after the relocation pass
//! ([`crate::tree::rules::overstretched`]).

use crate::cluster::{Clusters, MemberState};
use crate::dynamics::gravity::{BarnesHut, Bodies, DirectSum, ForceStats, Gravity};
use crate::dynamics::gravity::{TidalOut, TIDAL};
use crate::dynamics::leapfrog::{drift, kick};
use crate::error::{Result, SlodError};
use crate::motion::PhiShape;
use crate::scene::NbodyScene;
use crate::sim::ms;
use crate::store::{ParticleStore, NONE};
use crate::tree::rules;
use crate::tree::SlodTree;
use rayon::prelude::*;
use serde::Serialize;
use std::time::Instant;

/// Wall time of one N-body step's phases, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct NbodyTimings {
    /// Tree build (zero for direct summation).
    pub build_ms: f64,
    /// Force evaluation.
    pub force_ms: f64,
    /// The two kicks and the drift.
    pub integrate_ms: f64,
    /// SLOD-tree maintenance (zero without SLOD).
    pub relocate_ms: f64,
}

impl NbodyTimings {
    /// The whole step.
    pub fn total(&self) -> f64 {
        self.build_ms + self.force_ms + self.integrate_ms + self.relocate_ms
    }
}

/// Absolute `f64` states of every particle, in store order (spawn order: N-body particles
/// never die, so store index = id).
#[derive(Debug, Clone, Default)]
pub struct ParticleStates {
    /// Positions per axis.
    pub pos: [Vec<f64>; 3],
    /// Velocities per axis.
    pub vel: [Vec<f64>; 3],
    /// Masses.
    pub mass: Vec<f64>,
}

impl ParticleStates {
    /// The bodies view of these states.
    pub fn bodies(&self) -> Bodies<'_> {
        Bodies::new([&self.pos[0], &self.pos[1], &self.pos[2]], &self.mass)
    }

    /// Kinetic energy `½ Σ m v²`.
    pub fn kinetic_energy(&self) -> f64 {
        0.5 * (0..self.mass.len())
            .map(|i| {
                self.mass[i]
                    * (self.vel[0][i].powi(2) + self.vel[1][i].powi(2) + self.vel[2][i].powi(2))
            })
            .sum::<f64>()
    }

    /// Total momentum and `Σ m |v|` (the scale momentum errors are measured against).
    pub fn momentum(&self) -> ([f64; 3], f64) {
        let mut p = [0.0; 3];
        let mut scale = 0.0;
        for i in 0..self.mass.len() {
            let v = [self.vel[0][i], self.vel[1][i], self.vel[2][i]];
            for a in 0..3 {
                p[a] += self.mass[i] * v[a];
            }
            scale += self.mass[i] * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        }
        (p, scale)
    }

    /// Total energy, kinetic plus potential: the potential by direct `f64` summation up to
    /// [`DIRECT_ENERGY_MAX`] particles, by Barnes-Hut at θ = 0.25 above.
    pub fn total_energy(&self, softening: f64) -> Result<f64> {
        let pot = if self.mass.len() <= DIRECT_ENERGY_MAX {
            DirectSum::new(softening)?.potential_energy(self.bodies())?
        } else {
            BarnesHut::new(0.25, softening)?.potential_energy(self.bodies())?
        };
        Ok(self.kinetic_energy() + pot)
    }
}

/// Largest particle count whose energy is computed by direct summation.
pub const DIRECT_ENERGY_MAX: usize = 20_000;

/// What every N-body simulation offers the program, the benchmarks and the metrics.
pub trait NbodySim {
    /// Advances one fixed step.
    fn step(&mut self) -> Result<()>;
    /// Simulated time.
    fn time(&self) -> f64;
    /// Bodies the solver sees: clusters, or particles without SLOD.
    fn bodies(&self) -> usize;
    /// Particles.
    fn particles(&self) -> usize;
    /// The last step's phase timings.
    fn timings(&self) -> NbodyTimings;
    /// Interactions of the last force evaluation.
    fn interactions(&self) -> u64;
    /// Absolute states of every particle, in store order.
    fn states(&self, out: &mut ParticleStates);
    /// Absolute positions of every particle in `f32`, in store order (what a renderer reads).
    fn extract_positions(&self, out: &mut [Vec<f32>; 3]);
    /// The cluster of every particle, in id order (`None` without SLOD).
    fn owners(&self) -> Option<Vec<u32>> {
        None
    }
    /// Moves or resizes ROI `r` (SLOD only: without SLOD there are no ROIs, an error).
    fn set_roi_region(&mut self, r: usize, _region: crate::roi::Region) -> Result<()> {
        Err(SlodError::NoSuchRoi(r))
    }
    /// Writes a snapshot to `w` (SLOD only: [`SlodNbody::save`]; without SLOD an error).
    #[cfg(feature = "snapshot")]
    fn save_to(&self, _w: &mut dyn std::io::Write) -> Result<()> {
        Err(SlodError::Snapshot(
            "only SLOD simulations are saved".into(),
        ))
    }
}

/// The timings with one force evaluation's build and force times, and its interactions.
fn record(last: NbodyTimings, f: ForceStats) -> (NbodyTimings, u64) {
    let t = NbodyTimings {
        build_ms: f.build_ms,
        force_ms: f.force_ms,
        ..last
    };
    (t, f.interactions)
}

fn zeros3() -> [Vec<f64>; 3] {
    [Vec::new(), Vec::new(), Vec::new()]
}

/// No SLOD: every particle is a body of the solver.
#[derive(Debug, Clone)]
pub struct NbodyBaseline {
    /// Positions per axis.
    pub pos: [Vec<f64>; 3],
    /// Velocities per axis.
    pub vel: [Vec<f64>; 3],
    /// Masses.
    pub mass: Vec<f64>,
    acc: [Vec<f64>; 3],
    /// The solver.
    pub gravity: Gravity,
    /// Fixed step.
    pub dt: f64,
    /// Simulated time.
    pub time: f64,
    last: NbodyTimings,
    interactions: u64,
}

impl NbodyBaseline {
    /// The baseline for a scene; evaluates the initial forces.
    pub fn new(scene: &NbodyScene, gravity: Gravity) -> Result<Self> {
        crate::scene::check_dt(scene.dt)?;
        let n = scene.bodies.len();
        let mut s = Self {
            pos: zeros3(),
            vel: zeros3(),
            mass: Vec::with_capacity(n),
            acc: zeros3(),
            gravity,
            dt: scene.dt,
            time: 0.0,
            last: NbodyTimings::default(),
            interactions: 0,
        };
        for p in &scene.bodies {
            p.validate()?;
            for a in 0..3 {
                s.pos[a].push(f64::from(p.pos[a]));
                s.vel[a].push(f64::from(p.vel[a]));
            }
            s.mass.push(f64::from(p.mass));
        }
        s.forces()?;
        Ok(s)
    }

    /// Accelerations of the last force evaluation, per particle.
    pub fn accelerations(&self) -> &[Vec<f64>; 3] {
        &self.acc
    }

    fn forces(&mut self) -> Result<()> {
        let b = Bodies::new([&self.pos[0], &self.pos[1], &self.pos[2]], &self.mass);
        let f = self.gravity.accelerations(b, &mut self.acc)?;
        (self.last, self.interactions) = record(self.last, f);
        Ok(())
    }
}

impl NbodySim for NbodyBaseline {
    fn step(&mut self) -> Result<()> {
        let t0 = Instant::now();
        kick(&mut self.vel, &self.acc, 0.5 * self.dt);
        drift(&mut self.pos, &self.vel, self.dt);
        let mut integrate = ms(t0);
        self.forces()?;
        let t1 = Instant::now();
        kick(&mut self.vel, &self.acc, 0.5 * self.dt);
        integrate += ms(t1);
        self.last.integrate_ms = integrate;
        self.time += self.dt;
        Ok(())
    }

    fn time(&self) -> f64 {
        self.time
    }

    fn bodies(&self) -> usize {
        self.mass.len()
    }

    fn particles(&self) -> usize {
        self.mass.len()
    }

    fn timings(&self) -> NbodyTimings {
        self.last
    }

    fn interactions(&self) -> u64 {
        self.interactions
    }

    fn extract_positions(&self, out: &mut [Vec<f32>; 3]) {
        for (o, p) in out.iter_mut().zip(&self.pos) {
            o.resize(p.len(), 0.0);
            o.par_chunks_mut(crate::dynamics::CHUNK)
                .zip(p.par_chunks(crate::dynamics::CHUNK))
                .for_each(|(o, p)| o.iter_mut().zip(p).for_each(|(o, &p)| *o = p as f32));
        }
    }

    fn states(&self, out: &mut ParticleStates) {
        out.pos.clone_from(&self.pos);
        out.vel.clone_from(&self.vel);
        out.mass.clone_from(&self.mass);
    }
}

/// Half the diagonal of the box `lo..hi`, squared.
fn radius2(lo: [f64; 3], hi: [f64; 3]) -> f64 {
    (0..3).map(|a| (0.5 * (hi[a] - lo[a])).powi(2)).sum()
}

/// Gathered cluster bodies of one mass band.
#[derive(Debug, Clone, Default)]
struct Band {
    slots: Vec<u32>,
    pos: [Vec<f64>; 3],
    mass: Vec<f64>,
    acc: [Vec<f64>; 3],
    tidal: [Vec<f64>; TIDAL],
    /// Squared radius of each cluster's members' box (the tidal smoothing; linear model).
    radius2: Vec<f64>,
    concentration: Vec<f64>,
}

impl Band {
    /// The band's clusters (those `keep` takes), and with `radius2` (by slot) their tidal
    /// smoothing.
    fn gather(&mut self, cl: &Clusters, radius2: Option<&[f64]>, keep: impl Fn(u32) -> bool) {
        self.slots.clear();
        self.slots
            .extend((0..cl.slots() as u32).filter(|&c| cl.alive[c as usize] && keep(c)));
        for a in 0..3 {
            self.pos[a].clear();
            self.pos[a].extend(self.slots.iter().map(|&c| cl.centre[a][c as usize]));
        }
        self.mass.clear();
        self.mass
            .extend(self.slots.iter().map(|&c| cl.mass[c as usize]));
        self.radius2.clear();
        if let Some(r2) = radius2 {
            self.radius2
                .extend(self.slots.iter().map(|&c| r2[c as usize]));
        }
    }

    /// The solver's view of the band: its bodies and where accelerations go, and where tidal
    /// tensors go when they are wanted.
    fn split(&mut self, linear: bool) -> ((Bodies<'_>, &mut [Vec<f64>; 3]), Option<TidalOut<'_>>) {
        let Band {
            pos,
            mass,
            acc,
            tidal,
            radius2,
            concentration,
            ..
        } = self;
        let bodies = Bodies::new([&pos[0], &pos[1], &pos[2]], mass);
        let t = linear.then_some(TidalOut {
            out: tidal,
            concentration,
            smoothing2: radius2,
        });
        ((bodies, acc), t)
    }

    fn scatter(
        &self,
        acc: &mut [Vec<f64>; 3],
        tidal: Option<(&mut [Vec<f64>; TIDAL], &mut Vec<f64>)>,
    ) {
        let put = |dst: &mut Vec<f64>, src: &[f64]| {
            for (k, &c) in self.slots.iter().enumerate() {
                dst[c as usize] = src[k];
            }
        };
        for (dst, src) in acc.iter_mut().zip(&self.acc) {
            put(dst, src);
        }
        if let Some((tidal, conc)) = tidal {
            for (dst, src) in tidal.iter_mut().zip(&self.tidal) {
                put(dst, src);
            }
            put(conc, &self.concentration);
        }
    }
}

/// SLOD: the solver's bodies are cluster centres.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct SlodNbody {
    /// Particles (offsets from their clusters' frames).
    pub store: ParticleStore,
    /// Clusters.
    pub clusters: Clusters,
    /// The SLOD-tree.
    pub tree: SlodTree,
    /// The solver.
    pub gravity: Gravity,
    /// The first `heavy_rois` ROIs are the heavy band.
    pub heavy_rois: usize,
    /// Heavy clusters bypass the light tree.
    pub bypass: bool,
    /// Fixed step.
    pub dt: f64,
    /// Simulated time.
    pub time: f64,
    /// Acceleration per cluster slot (zero in free slots).
    acc: [Vec<f64>; 3],
    /// Tidal tensor per cluster slot (linear model only; zero in free slots).
    tidal: [Vec<f64>; TIDAL],
    /// Squared radius of each cluster slot's members' box, as of this step's extent check
    /// (the tidal smoothing; linear model only).
    #[serde(skip)]
    radius2: Vec<f64>,
    /// Tidal concentration per cluster slot (linear model only).
    concentration: Vec<f64>,
    /// Clusters halved by the extent rule in the last step.
    splits: usize,
    #[serde(skip)]
    heavy: Band,
    #[serde(skip)]
    light: Band,
    last: NbodyTimings,
    interactions: u64,
}

impl SlodNbody {
    /// The SLOD engine for a scene: every body is inserted through the master node, then the
    /// initial forces are evaluated.
    pub fn new(scene: &NbodyScene, gravity: Gravity) -> Result<Self> {
        crate::scene::check_dt(scene.dt)?;
        if scene.heavy_rois >= scene.rois.len().max(1) {
            return Err(SlodError::NoSuchRoi(scene.heavy_rois));
        }
        let mut s = Self {
            store: ParticleStore::new(),
            clusters: Clusters::with_shape(PhiShape::of_gravity(scene.model)),
            tree: SlodTree::new(scene.rois.clone())?,
            gravity,
            heavy_rois: scene.heavy_rois,
            bypass: scene.bypass,
            dt: scene.dt,
            time: 0.0,
            acc: zeros3(),
            tidal: Default::default(),
            concentration: Vec::new(),
            radius2: Vec::new(),
            splits: 0,
            heavy: Band::default(),
            light: Band::default(),
            last: NbodyTimings::default(),
            interactions: 0,
        };
        for p in &scene.bodies {
            p.validate()?;
            let m = MemberState {
                id: s.store.take_ids(1),
                pos: p.pos.as_dvec3().to_array(),
                vel: p.vel.as_dvec3().to_array(),
                mass: p.mass,
                death: f32::INFINITY,
            };
            s.tree.insert_particle(&mut s.clusters, &mut s.store, &m);
        }
        s.measure_radii(|_| true);
        s.forces()?;
        Ok(s)
    }

    fn linear(&self) -> bool {
        self.clusters.shape == PhiShape::Tidal
    }

    fn forces(&mut self) -> Result<()> {
        let linear = self.linear();
        let cl = &self.clusters;
        let h = self.heavy_rois as u32;
        let f = if h == 0 {
            let r2 = linear.then_some(&self.radius2[..]);
            self.light.gather(cl, r2, |_| true);
            let (lb, lt) = self.light.split(linear);
            self.gravity.accelerations_tidal(lb.0, lb.1, lt)?
        } else {
            let r2 = linear.then_some(&self.radius2[..]);
            self.heavy.gather(cl, r2, |c| cl.roi[c as usize] < h);
            self.light.gather(cl, r2, |c| cl.roi[c as usize] >= h);
            let (hb, ht) = self.heavy.split(linear);
            let (lb, lt) = self.light.split(linear);
            self.gravity.accelerations_partitioned_tidal(
                hb.0,
                lb.0,
                self.bypass,
                hb.1,
                lb.1,
                ht.zip(lt),
            )?
        };
        let slots = self.clusters.slots();
        let tidal_slots = if linear { slots } else { 0 };
        for a in &mut self.acc {
            a.clear();
            a.resize(slots, 0.0);
        }
        for t in &mut self.tidal {
            t.clear();
            t.resize(tidal_slots, 0.0);
        }
        self.concentration.clear();
        self.concentration.resize(tidal_slots, 1.0);
        let (tidal, conc) = (&mut self.tidal, &mut self.concentration);
        self.light
            .scatter(&mut self.acc, linear.then_some((&mut *tidal, &mut *conc)));
        if h > 0 {
            self.heavy
                .scatter(&mut self.acc, linear.then_some((tidal, conc)));
        }
        (self.last, self.interactions) = record(self.last, f);
        Ok(())
    }

    /// The linear model's split rules: halves every cluster whose members now span more than
    /// twice its ROI's breadth, or whose last tidal concentration passed
    /// [`rules::CONCENTRATION_MAX`] (a source inside it). Returns the splits.
    /// The radii are measured here once a step and kept for the forces' tidal smoothing.
    fn split_overstretched(&mut self) -> usize {
        let cl = &self.clusters;
        let rois = self.tree.rois();
        let conc = &self.concentration;
        self.radius2.resize(cl.slots(), 0.0);
        let mut split = Vec::new();
        for c in (0..cl.slots() as u32).filter(|&c| cl.alive[c as usize]) {
            let i = c as usize;
            self.radius2[i] = 0.0;
            if cl.size(c) < 2 {
                continue;
            }
            if conc.get(i).is_some_and(|&k| k > rules::CONCENTRATION_MAX) {
                split.push(c);
                continue;
            }
            let (lo, hi) = cl.position_bounds(c);
            self.radius2[i] = radius2(lo, hi);
            if rois[cl.roi[i] as usize].limits().overstretched(lo, hi) {
                split.push(c);
            }
        }
        for &c in &split {
            if self.clusters.alive[c as usize] {
                self.tree.halve(&mut self.clusters, &mut self.store, c);
            }
        }
        if !split.is_empty() {
            // The halves are new clusters (their Φ restarted, age 0): measure them.
            self.measure_radii(|age| age == 0.0);
        }
        split.len()
    }

    /// Measures the squared radius of every live cluster whose age `pick` takes.
    fn measure_radii(&mut self, pick: impl Fn(f64) -> bool) {
        let cl = &self.clusters;
        self.radius2.resize(cl.slots(), 0.0);
        for c in (0..cl.slots() as u32).filter(|&c| cl.alive[c as usize]) {
            let i = c as usize;
            if pick(cl.age[i]) {
                self.radius2[i] = if cl.size(c) < 2 {
                    0.0
                } else {
                    let (lo, hi) = cl.position_bounds(c);
                    radius2(lo, hi)
                };
            }
        }
    }

    /// Clusters halved by the extent rule in the last step (linear model).
    pub fn splits(&self) -> usize {
        self.splits
    }

    /// Tidal tensors of the live clusters, by slot (linear model; empty under the rigid one).
    pub fn cluster_tidal_tensors(&self) -> &[Vec<f64>; TIDAL] {
        &self.tidal
    }

    /// Writes the whole simulation to `w` (bincode), so that [`SlodNbody::load`] resumes it bit
    /// for bit (the solver's arenas and the gathered bands are made afresh).
    #[cfg(feature = "snapshot")]
    pub fn save(&self, w: impl std::io::Write) -> Result<()> {
        crate::error::write_snapshot(w, self)
    }

    /// Reads a simulation written by [`SlodNbody::save`] and checks its bookkeeping.
    #[cfg(feature = "snapshot")]
    pub fn load(r: impl std::io::Read) -> Result<Self> {
        let sim: Self = crate::error::read_snapshot(r)?;
        sim.check_invariants()?;
        Ok(sim)
    }

    /// Checks the bookkeeping (see [`crate::sim::check_bookkeeping`]).
    pub fn check_invariants(&self) -> Result<()> {
        crate::sim::check_bookkeeping(&self.store, &self.clusters, &self.tree)
    }

    /// (cluster, store slot) of every body, indexed by id: N-body bodies never die, so their
    /// ids are `0..n`, and results come out in the baseline's order.
    fn slots_by_id(&self) -> Vec<(u32, u32)> {
        let cl = &self.clusters;
        let mut by_id = vec![(NONE, NONE); self.store.len()];
        for c in (0..cl.slots() as u32).filter(|&c| cl.alive[c as usize]) {
            for s in cl.members(c) {
                by_id[self.store.id[s] as usize] = (c, s as u32);
            }
        }
        by_id
    }

    /// Accelerations of the live clusters, by slot (for tests of the mass partition).
    pub fn cluster_accelerations(&self) -> &[Vec<f64>; 3] {
        &self.acc
    }
}

impl NbodySim for SlodNbody {
    fn step(&mut self) -> Result<()> {
        let (dt, linear) = (self.dt, self.linear());
        let t0 = Instant::now();
        kick(&mut self.clusters.velocity, &self.acc, 0.5 * dt);
        drift(&mut self.clusters.centre, &self.clusters.velocity, dt);
        if linear {
            let cl = &mut self.clusters;
            cl.phi.kick(&self.tidal, 0.5 * dt);
            cl.phi.drift(dt);
            cl.age.iter_mut().for_each(|a| *a += dt);
        }
        let mut integrate = ms(t0);
        let t1 = Instant::now();
        self.tree
            .relocate_all(&mut self.clusters, &mut self.store, false);
        self.splits = if linear {
            self.split_overstretched()
        } else {
            0
        };
        self.clusters.compact(&mut self.store);
        self.last.relocate_ms = ms(t1);
        self.forces()?;
        let t2 = Instant::now();
        kick(&mut self.clusters.velocity, &self.acc, 0.5 * dt);
        if linear {
            self.clusters.phi.kick(&self.tidal, 0.5 * dt);
        }
        integrate += ms(t2);
        self.last.integrate_ms = integrate;
        self.time += self.dt;
        Ok(())
    }

    fn time(&self) -> f64 {
        self.time
    }

    fn bodies(&self) -> usize {
        self.clusters.live()
    }

    fn particles(&self) -> usize {
        self.store.len()
    }

    fn timings(&self) -> NbodyTimings {
        self.last
    }

    fn interactions(&self) -> u64 {
        self.interactions
    }

    fn extract_positions(&self, out: &mut [Vec<f32>; 3]) {
        let by_id = self.slots_by_id();
        for (a, o) in out.iter_mut().enumerate() {
            o.clear();
            o.extend(by_id.iter().map(|&(c, s)| {
                let f = self.clusters.frame(c)[a];
                (f + f64::from(self.store.pos[a][s as usize])) as f32
            }));
        }
    }

    fn owners(&self) -> Option<Vec<u32>> {
        Some(self.slots_by_id().iter().map(|&(c, _)| c).collect())
    }

    fn set_roi_region(&mut self, r: usize, region: crate::roi::Region) -> Result<()> {
        self.tree
            .set_region(&mut self.clusters, &mut self.store, r, region)
    }

    #[cfg(feature = "snapshot")]
    fn save_to(&self, w: &mut dyn std::io::Write) -> Result<()> {
        self.save(w)
    }

    fn states(&self, out: &mut ParticleStates) {
        let (cl, store) = (&self.clusters, &self.store);
        let by_id = self.slots_by_id();
        let st: Vec<([f64; 3], [f64; 3])> = by_id
            .par_iter()
            .map(|&(c, s)| cl.member_state(store, c, s as usize))
            .collect();
        for a in 0..3 {
            out.pos[a].clear();
            out.pos[a].extend(st.iter().map(|s| s.0[a]));
            out.vel[a].clear();
            out.vel[a].extend(st.iter().map(|s| s.1[a]));
        }
        out.mass.clear();
        out.mass.extend(
            by_id
                .iter()
                .map(|&(_, s)| f64::from(self.store.mass[s as usize])),
        );
    }
}
