//! The SLOD engine for field systems: store, clusters and SLOD-tree stepped together.
//!
//! One step (DESIGN "one step, as data flows"):
//!
//! 1. **Spawn.** Each emitter writes its step's particles into a SoA batch, in birth order;
//!    runs of consecutive particles that obey the limits of the ROI they are born in (size,
//!    breadth, θ, λ) become ready-made clusters, and the tree sees one insertion per cluster
//!    (§4.3, Fig. 3), not one per particle.
//! 2. **Dynamics.** One kernel call per cluster centre (§4.4), over SoA lanes.
//! 3. **Cull.** A vectorised pass over the clusters finds those that may hold a dead member
//!    (their death bound has passed, or their offset box reaches below the floor); only they
//!    are scanned, and each death moves one member inside the cluster's block.
//! 4. **Relocate** (§4.3): see [`crate::tree::relocate`].
//!
//! Extraction of absolute positions is on demand: one streaming pass over the clusters'
//! contiguous members.

use crate::cluster::{Clusters, MemberState};
use crate::collider::Collider;
use crate::dynamics::{field::FieldForces, par_chunks6, vectorised, CHUNK, PAR_MIN};
use crate::emitter::Emitter;
use crate::error::{Result, SlodError};
use crate::motion::{PhiShape, SplitRule, LANES};
use crate::roi::{Aabb, RoiParams};
use crate::scene::Scene;
use crate::store::{ParticleBatch, ParticleInit, ParticleStore, NONE};
use crate::tree::{rules, SlodTree};
use glam::Vec3;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Instant;

/// Wall time of one step's phases, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct StepTimings {
    /// Emission and insertion of new particles.
    pub spawn_ms: f64,
    /// Force evaluation and integration.
    pub dynamics_ms: f64,
    /// Removal of dead particles.
    pub cull_ms: f64,
    /// SLOD-tree maintenance (zero for the baseline).
    pub relocation_ms: f64,
}

impl StepTimings {
    /// The whole step.
    pub fn total(&self) -> f64 {
        self.spawn_ms + self.dynamics_ms + self.cull_ms + self.relocation_ms
    }
}

/// What one step did, counted: the denominators of its cost per item.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct StepCounts {
    /// Particles born.
    pub births: u64,
    /// Particles that died.
    pub deaths: u64,
    /// Clusters placed again after crossing a cell boundary (0 without SLOD).
    pub relocations: u64,
    /// Bodies integrated: clusters, or particles without SLOD.
    pub bodies: u64,
}

impl StepCounts {
    /// Nanoseconds per item of each phase: (per body of dynamics, per birth of spawn, per
    /// death of cull, per relocation of relocation); `None` where the count is zero.
    pub fn ns_per_item(&self, t: &StepTimings) -> [Option<f64>; 4] {
        let per = |ms: f64, n: u64| (n > 0).then(|| ms * 1e6 / n as f64);
        [
            per(t.dynamics_ms, self.bodies),
            per(t.spawn_ms, self.births),
            per(t.cull_ms, self.deaths),
            per(t.relocation_ms, self.relocations),
        ]
    }
}

/// Live particles, extracted: absolute positions with masses, ids and clusters, all in one
/// order (cluster order under SLOD, store order without).
#[derive(Debug, Clone, Default)]
pub struct Particles {
    /// Positions per axis.
    pub pos: [Vec<f32>; 3],
    /// Masses.
    pub mass: Vec<f32>,
    /// Stable ids.
    pub id: Vec<u64>,
    /// Cluster slot of each particle (empty without SLOD).
    pub owner: Vec<u32>,
}

impl Particles {
    /// Live particles held.
    pub fn len(&self) -> usize {
        self.id.len()
    }

    /// True when none is held.
    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }

    /// The view the metrics read.
    pub fn snapshot(&self) -> crate::metrics::Snapshot<'_> {
        crate::metrics::Snapshot {
            pos: [&self.pos[0], &self.pos[1], &self.pos[2]],
            mass: &self.mass,
            id: &self.id,
        }
    }

    /// Positions keyed by id, sorted by id.
    pub fn by_id(&self) -> Vec<(u64, [f32; 3])> {
        let mut v: Vec<(u64, [f32; 3])> = (0..self.len())
            .map(|i| (self.id[i], [self.pos[0][i], self.pos[1][i], self.pos[2][i]]))
            .collect();
        v.sort_by_key(|e| e.0);
        v
    }
}

/// What every field simulation offers the program, the benchmarks and the metrics.
pub trait FieldSim {
    /// Advances one step of [`FieldSim::dt`].
    fn step(&mut self);
    /// The time step the next [`FieldSim::step`] takes, s.
    fn dt(&self) -> f32;
    /// Sets the time step of the following steps (finite and > 0; otherwise an error, and
    /// nothing changes).
    fn set_dt(&mut self, dt: f32) -> Result<()>;
    /// One step of `dt`, for an engine whose frame time varies: [`FieldSim::set_dt`], then
    /// [`FieldSim::step`].
    fn step_dt(&mut self, dt: f32) -> Result<()> {
        self.set_dt(dt)?;
        self.step();
        Ok(())
    }
    /// Simulated time.
    fn time(&self) -> f64;
    /// Live particles.
    fn particles(&self) -> usize;
    /// Particles ever spawned (the next id).
    fn next_id(&self) -> u64;
    /// Simulated bodies: clusters, or particles without SLOD.
    fn bodies(&self) -> usize;
    /// The last step's phase timings.
    fn timings(&self) -> StepTimings;
    /// The last step's counts.
    fn counts(&self) -> StepCounts;
    /// Absolute positions of all live particles into `out` (resized), in the order of
    /// [`FieldSim::snapshot`]: what a renderer reads each frame.
    fn extract_positions(&self, out: &mut [Vec<f32>; 3]);
    /// Positions, masses, ids (and clusters) of all live particles.
    fn snapshot(&self, out: &mut Particles);
    /// Positions as `Vec3`s into `out` (resized), in the order of [`FieldSim::snapshot`].
    fn positions_vec3(&self, out: &mut Vec<Vec3>) {
        let mut axes = [Vec::new(), Vec::new(), Vec::new()];
        self.extract_positions(&mut axes);
        out.clear();
        out.extend((0..axes[0].len()).map(|i| Vec3::new(axes[0][i], axes[1][i], axes[2][i])));
    }
    /// Positions interleaved as `[x, y, z]` into `out` (resized), the layout a vertex buffer
    /// takes, in the order of [`FieldSim::snapshot`].
    fn positions_interleaved(&self, out: &mut Vec<[f32; 3]>) {
        let mut axes = [Vec::new(), Vec::new(), Vec::new()];
        self.extract_positions(&mut axes);
        out.clear();
        out.extend((0..axes[0].len()).map(|i| [axes[0][i], axes[1][i], axes[2][i]]));
    }
}

pub(crate) fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// The SLOD engine.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct SlodSim {
    /// Particles (offsets from their clusters' frames, in the clusters' blocks).
    pub store: ParticleStore,
    /// Clusters.
    pub clusters: Clusters,
    /// The SLOD-tree.
    pub tree: SlodTree,
    /// Field forces.
    pub forces: FieldForces,
    /// Emitters.
    pub emitters: Vec<Emitter>,
    /// Kill plane.
    pub floor: Option<f32>,
    /// Simulated time.
    pub time: f64,
    /// Fixed step.
    pub dt: f32,
    /// Steps taken.
    pub steps: u64,
    /// Steps between top-down passes.
    pub topdown_every: u32,
    /// When linear clusters split.
    pub split_rule: SplitRule,
    /// The last step's timings.
    pub last: StepTimings,
    /// The last step's counts.
    pub last_counts: StepCounts,
    /// When `Some`, the paper's eager scheme runs alongside: Δp and Δv of every cluster applied
    /// to every member each step, keyed by particle id (tests compare it with lazy deltas).
    #[serde(skip)]
    pub eager: Option<BTreeMap<u64, [f64; 6]>>,
    #[serde(skip)]
    batch: ParticleBatch,
    #[serde(skip)]
    group: Vec<MemberState>,
    #[serde(skip)]
    candidates: Vec<u32>,
    #[serde(skip)]
    cull_mask: Vec<u8>,
    colliders: Vec<Collider>,
    collisions: usize,
    #[serde(skip)]
    events: Option<Vec<Event>>,
}

/// Something that happened to particles or clusters in a step ([`SlodSim::record_events`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// Particles with ids `first..first + count` were born.
    Born {
        /// The first id.
        first: u64,
        /// How many, with consecutive ids.
        count: u64,
    },
    /// The particle `id` died (its lifetime ended, it passed the floor, or it was killed).
    Died {
        /// Its id.
        id: u64,
    },
    /// Two clusters merged (their masses and velocities, and the merged velocity).
    Merged(crate::cluster::MergeRecord),
    /// Clusters split this step (by the k-D rule or the linear model's rules).
    Split {
        /// How many splits.
        count: u64,
    },
}

impl SlodSim {
    /// The engine for a scene.
    pub fn new(scene: &Scene) -> Result<Self> {
        scene.forces.validate()?;
        crate::scene::check_dt(f64::from(scene.dt))?;
        Ok(Self {
            store: ParticleStore::new(),
            clusters: Clusters::with_shape(PhiShape::of(scene.model, &scene.forces)),
            tree: SlodTree::new(scene.rois.clone())?,
            forces: scene.forces,
            emitters: scene.emitters.clone(),
            floor: scene.floor,
            time: 0.0,
            dt: scene.dt,
            steps: 0,
            topdown_every: scene.topdown_every.max(1),
            split_rule: scene.split_rule,
            last: StepTimings::default(),
            last_counts: StepCounts::default(),
            eager: None,
            batch: ParticleBatch::default(),
            group: Vec::new(),
            candidates: Vec::new(),
            cull_mask: Vec::new(),
            colliders: scene.colliders.clone(),
            collisions: 0,
            events: None,
        })
    }

    /// Starts (or stops) recording [`Event`]s; recorded events wait in a queue until
    /// [`SlodSim::drain_events`].
    pub fn record_events(&mut self, on: bool) {
        self.events = on.then(Vec::new);
        self.clusters.merge_log = on.then(Vec::new);
    }

    /// The events recorded since the last call, oldest first (empty unless
    /// [`SlodSim::record_events`] is on).
    pub fn drain_events(&mut self) -> Vec<Event> {
        let Some(ev) = self.events.as_mut() else {
            return Vec::new();
        };
        if let Some(log) = self.clusters.merge_log.as_mut() {
            ev.extend(log.drain(..).map(Event::Merged));
        }
        std::mem::take(ev)
    }

    /// Phase 2½ (with colliders): every cluster whose members' box meets a collider's box is
    /// tested member by member, and one with a member inside is dissolved, its members put
    /// back outside with the bounce applied ([`Collider::resolve`]), and reinserted one by one
    /// (in a collider's fine ROI they stay single). No member is left inside, whatever the
    /// cluster's size or speed. Returns the clusters dissolved.
    pub fn collision_phase(&mut self) -> usize {
        if self.colliders.is_empty() {
            return 0;
        }
        let boxes: Vec<Aabb> = self.colliders.iter().map(Collider::bounds).collect();
        let cl = &self.clusters;
        let store = &self.store;
        let colliders = &self.colliders;
        let hit: Vec<u32> = (0..cl.slots() as u32)
            .filter(|&c| cl.alive[c as usize])
            .filter(|&c| {
                let (lo, hi) = cl.position_bounds(c);
                let meets = |b: &Aabb| {
                    (0..3).all(|a| lo[a] <= f64::from(b.max[a]) && hi[a] >= f64::from(b.min[a]))
                };
                boxes.iter().any(meets)
                    && cl.members(c).any(|s| {
                        let p = Vec3::from(cl.member_state(store, c, s).0.map(|x| x as f32));
                        colliders.iter().any(|k| k.distance(p) < 0.0)
                    })
            })
            .collect();
        let mut states = Vec::new();
        for &c in &hit {
            states.clear();
            self.tree.detach(&mut self.clusters, c);
            self.clusters.dissolve(&mut self.store, c, &mut states);
            for m in &mut states {
                let (mut p, mut v) = (
                    Vec3::from(m.pos.map(|x| x as f32)),
                    Vec3::from(m.vel.map(|x| x as f32)),
                );
                for k in colliders {
                    (p, v) = k.resolve(p, v);
                }
                m.pos = p.as_dvec3().to_array();
                m.vel = v.as_dvec3().to_array();
                if let Some(e) = self.eager.as_mut() {
                    e.insert(m.id, [m.pos, m.vel].concat().try_into().expect("six"));
                }
                self.tree
                    .insert_particle(&mut self.clusters, &mut self.store, m);
            }
        }
        self.collisions = hit.len();
        hit.len()
    }

    /// The GPU composition data of every live particle ([`Composition`]), in the order of
    /// [`FieldSim::extract_positions`].
    pub fn composition(&self, out: &mut Composition) {
        out.frames.clear();
        out.offsets.clear();
        out.cluster.clear();
        let (cl, st) = (&self.clusters, &self.store);
        for c in (0..cl.slots() as u32).filter(|&c| cl.alive[c as usize]) {
            let (b, rows) = frame_rows(cl, c, 0);
            let mut f = [0.0f32; 21];
            f[..3].copy_from_slice(&b);
            for (r, row) in rows.iter().enumerate() {
                f[3 + 6 * r..9 + 6 * r].copy_from_slice(row);
            }
            let k = out.frames.len() as u32;
            out.frames.push(f);
            for s in cl.members(c) {
                out.offsets.push([
                    st.pos[0][s],
                    st.pos[1][s],
                    st.pos[2][s],
                    st.vel[0][s],
                    st.vel[1][s],
                    st.vel[2][s],
                ]);
                out.cluster.push(k);
            }
        }
    }

    /// Clusters dissolved by the last step's collision phase.
    pub fn collisions(&self) -> usize {
        self.collisions
    }

    /// Spawns one checked particle through the master node; returns its id.
    pub fn spawn(&mut self, p: &ParticleInit) -> Result<u64> {
        p.validate()?;
        let id = self.store.take_ids(1);
        if let Some(ev) = self.events.as_mut() {
            ev.push(Event::Born {
                first: id,
                count: 1,
            });
        }
        let m = self.member_of(p, id);
        self.tree
            .insert_particle(&mut self.clusters, &mut self.store, &m);
        Ok(m.id)
    }

    /// A new member from a particle and its id (recorded by the eager scheme when it runs).
    fn member_of(&mut self, p: &ParticleInit, id: u64) -> MemberState {
        let m = MemberState {
            id,
            pos: p.pos.as_dvec3().to_array(),
            vel: p.vel.as_dvec3().to_array(),
            mass: p.mass,
            death: p.death_time,
        };
        if let Some(e) = self.eager.as_mut() {
            e.insert(id, [m.pos, m.vel].concat().try_into().expect("six"));
        }
        m
    }

    /// ROI `r`'s partition parameters.
    pub fn roi_params(&self, r: usize) -> Result<RoiParams> {
        self.tree
            .rois()
            .get(r)
            .map(|t| t.roi.params)
            .ok_or(SlodError::NoSuchRoi(r))
    }

    /// Changes ROI `r`'s partition parameters (validated; see [`SlodTree::set_params`]).
    pub fn set_roi_params(&mut self, r: usize, params: RoiParams) -> Result<()> {
        self.tree
            .set_params(&mut self.clusters, &mut self.store, r, params)
    }

    /// Moves the two view ROIs `first` and `first + 1` (made by [`crate::view::Camera::rois`])
    /// to what `camera` sees now, their grids clipped to the background's grid box.
    pub fn set_camera(&mut self, first: usize, camera: &crate::view::Camera) -> Result<()> {
        let rois = self.tree.rois();
        if first + 2 >= rois.len() {
            return Err(SlodError::NoSuchRoi(first + 1));
        }
        let scene = rois[rois.len() - 1].roi.region.grid_box();
        for (k, region) in camera.regions(scene).into_iter().enumerate() {
            self.set_roi_region(first + k, region)?;
        }
        Ok(())
    }

    /// Changes emitter `e` ([`Emitter::set_spec`]); with `follow`, ROI `follow` (its ROI,
    /// say) moves with the nozzle. On an error nothing changes.
    pub fn set_emitter(
        &mut self,
        e: usize,
        spec: crate::emitter::EmitterSpec,
        follow: Option<usize>,
    ) -> Result<()> {
        let old = self
            .emitters
            .get(e)
            .ok_or(SlodError::BadParameter {
                name: "emitter",
                value: e as f64,
                why: "no emitter with this index",
            })?
            .position;
        let mut next = self.emitters[e].clone();
        next.set_spec(spec)?;
        if let Some(r) = follow {
            let region = self
                .tree
                .rois()
                .get(r)
                .ok_or(SlodError::NoSuchRoi(r))?
                .roi
                .region;
            self.set_roi_region(r, region.translated(spec.position - old))?;
        }
        self.emitters[e] = next;
        Ok(())
    }

    /// Changes the field forces (checked). Under the linear model a change of Φ's shape (drag
    /// or wind shear switched on or off) rebases every cluster first, so members keep their
    /// states.
    pub fn set_forces(&mut self, forces: FieldForces) -> Result<()> {
        forces.validate()?;
        let model = if self.clusters.shape == PhiShape::Identity {
            crate::motion::MotionModel::Rigid
        } else {
            crate::motion::MotionModel::Linear
        };
        let shape = PhiShape::of(model, &forces);
        if shape != self.clusters.shape {
            self.clusters.set_shape(&mut self.store, shape);
        }
        self.forces = forces;
        Ok(())
    }

    /// Moves or resizes ROI `r` (see [`SlodTree::set_region`]: only its own clusters are
    /// reinserted; clusters of lower ROIs that it now covers rise to it on the next top-down
    /// pass, §4.3).
    pub fn set_roi_region(&mut self, r: usize, region: crate::roi::Region) -> Result<()> {
        self.tree
            .set_region(&mut self.clusters, &mut self.store, r, region)
    }

    /// Applies a governor's decision ([`crate::governor`]): each ROI's maximum cluster size,
    /// and its breadth, tolerance and grid cell as `breadth_scale` times those of `base` (the
    /// parameters the governor started from). A new cell size relays the ROI's grid and
    /// reinserts its clusters, so one call relays at most one ROI: an escalation reaches every
    /// ROI over as many frames as there are ROIs.
    pub fn apply_governor(
        &mut self,
        base: &[RoiParams],
        s: &crate::governor::Settings,
    ) -> Result<()> {
        let scale = s.breadth_scale as f32;
        // A new cell size relays an ROI's grid and reinserts its clusters: at most one ROI's
        // a call, so that the cost is spread over frames.
        let mut relaid = false;
        for (r, (b, &k)) in base.iter().zip(&s.max_cluster).enumerate() {
            let now = self.roi_params(r)?;
            let cell = b.cell_size * scale;
            let p = RoiParams {
                max_cluster: k,
                max_breadth: b.max_breadth * scale,
                tolerance: b.tolerance * scale,
                cell_size: if relaid { now.cell_size } else { cell },
                ..now
            };
            relaid |= p.cell_size != now.cell_size;
            if p != now {
                self.set_roi_params(r, p)?;
            }
        }
        Ok(())
    }

    /// Kills the particle with id `id` (as a death in a step would). O(particles): it searches
    /// the clusters' blocks.
    pub fn kill(&mut self, id: u64) -> Result<()> {
        let (c, s) = self.locate(id)?;
        if let Some(e) = self.eager.as_mut() {
            e.remove(&id);
        }
        if let Some(ev) = self.events.as_mut() {
            ev.push(Event::Died { id });
        }
        if self.clusters.remove_member(&mut self.store, c, s) {
            self.tree.remove_empty(&mut self.clusters, c);
        }
        Ok(())
    }

    /// Writes the whole simulation to `w` (bincode: particles, clusters with their Φ, the
    /// SLOD-tree, emitters with their random streams, forces, colliders, clock), so that
    /// [`SlodSim::load`] resumes it bit for bit. Recorded events, the eager oracle and scratch
    /// buffers are not kept.
    #[cfg(feature = "snapshot")]
    pub fn save(&self, w: impl std::io::Write) -> Result<()> {
        crate::error::write_snapshot(w, self)
    }

    /// Reads a simulation written by [`SlodSim::save`] and checks its bookkeeping.
    #[cfg(feature = "snapshot")]
    pub fn load(r: impl std::io::Read) -> Result<Self> {
        let sim: Self = crate::error::read_snapshot(r)?;
        sim.check_invariants()?;
        Ok(sim)
    }

    /// The cluster and store slot of the live particle `id`. O(particles).
    fn locate(&self, id: u64) -> Result<(u32, usize)> {
        let cl = &self.clusters;
        (0..cl.slots() as u32)
            .filter(|&c| cl.alive[c as usize])
            .find_map(|c| {
                cl.members(c)
                    .find(|&s| self.store.id[s] == id)
                    .map(|s| (c, s))
            })
            .ok_or(SlodError::NoSuchParticle(id))
    }

    /// The position and velocity of the live particle `id`. O(particles): it searches the
    /// clusters' blocks.
    pub fn get(&self, id: u64) -> Result<(Vec3, Vec3)> {
        let (c, s) = self.locate(id)?;
        let (p, v) = self.clusters.member_state(&self.store, c, s);
        Ok((
            Vec3::from(p.map(|x| x as f32)),
            Vec3::from(v.map(|x| x as f32)),
        ))
    }

    /// Puts the live particle `id` at `pos` with velocity `vel` (checked): it leaves its
    /// cluster and is inserted again, keeping its id, mass and death time. O(particles).
    pub fn set(&mut self, id: u64, pos: Vec3, vel: Vec3) -> Result<()> {
        crate::error::check_state(pos, vel)?;
        let (c, s) = self.locate(id)?;
        let m = MemberState {
            id,
            pos: pos.as_dvec3().to_array(),
            vel: vel.as_dvec3().to_array(),
            mass: self.store.mass[s],
            death: self.store.death[s],
        };
        if self.clusters.remove_member(&mut self.store, c, s) {
            self.tree.remove_empty(&mut self.clusters, c);
        }
        if let Some(e) = self.eager.as_mut() {
            e.insert(id, [m.pos, m.vel].concat().try_into().expect("six"));
        }
        self.tree
            .insert_particle(&mut self.clusters, &mut self.store, &m);
        Ok(())
    }

    /// Phase 1 of [`FieldSim::step`], births in batches: each emitter's particles of this
    /// step, in birth order, are cut into runs that obey the limits of the ROI the run's first
    /// particle is born in; each run becomes one cluster, inserted once. Returns the particles
    /// born. The four phases are public so that benchmarks can time each
    /// (`benches/field_step.rs`); `step` runs them in order, and so must anyone who calls them.
    pub fn spawn_phase(&mut self) -> usize {
        let mut batch = std::mem::take(&mut self.batch);
        let mut group = std::mem::take(&mut self.group);
        let mut born = 0;
        for e in 0..self.emitters.len() {
            batch.clear();
            self.emitters[e].emit(self.time, self.dt, &mut batch);
            let n = batch.len();
            born += n;
            let first_id = self.store.take_ids(n);
            if let (Some(ev), true) = (self.events.as_mut(), n > 0) {
                ev.push(Event::Born {
                    first: first_id,
                    count: n as u64,
                });
            }
            let mut i = 0;
            while i < n {
                let p0 = batch.get(i);
                let r = self.tree.master_find(p0.pos, p0.mass);
                let t = &self.tree.rois()[r as usize];
                let (limits, params) = (*t.limits(), t.roi.params);
                let v0 = p0.vel.as_dvec3().to_array();
                let (mut lo, mut hi) = (p0.pos, p0.pos);
                let mut j = i + 1;
                while j < n && !limits.is_full(j - i) {
                    let p = batch.get(j);
                    let (l, h) = (lo.min(p.pos), hi.max(p.pos));
                    let fits = limits.spans_within(f64::from((h - l).max_element()));
                    let v = p.vel.as_dvec3().to_array();
                    if !fits || !limits.velocities_compatible(v0, v) {
                        break;
                    }
                    (lo, hi) = (l, h);
                    j += 1;
                }
                group.clear();
                for k in i..j {
                    let m = self.member_of(&batch.get(k), first_id + k as u64);
                    group.push(m);
                }
                let c = self
                    .clusters
                    .form(&mut self.store, &group, params.first_particle_velocity);
                self.tree
                    .insert_cluster(&mut self.clusters, &mut self.store, c);
                i = j;
            }
        }
        self.batch = batch;
        self.group = group;
        born
    }

    /// Phase 3, deaths by lifetime or floor. The candidate test is one vectorised pass over the clusters
    /// (death bound passed, or offset box below the floor); only candidates are scanned, from
    /// the end of the block, so the member that fills a hole has been tested already. Returns
    /// the deaths.
    pub fn cull_phase(&mut self) -> usize {
        let t = self.time as f32;
        let floor = f64::from(self.floor.unwrap_or(f32::NEG_INFINITY));
        let cl = &self.clusters;
        let mut cand = std::mem::take(&mut self.candidates);
        cand.clear();
        let n = cl.slots();
        // Branch-free over SoA lanes (`|` and `&`, not `||`), into a byte mask; the rare
        // candidates are then collected.
        let mask = &mut self.cull_mask;
        mask.resize(n, 0);
        let (cy, by, md) = (&cl.centre[1][..n], &cl.bias[..n], &cl.min_death[..n]);
        let (lo, hi, age) = (&cl.off_lo[..n], &cl.off_hi[..n], &cl.age[..n]);
        // The lowest member's height: centre + the smallest of Φ's height row over the
        // offset box (interval arithmetic; per shape, so rigid clusters pay nothing extra).
        let phi = &cl.phi;
        // `if a < b` rather than `f64::min` (whose NaN rule costs a blend): a plain vector
        // minimum. Offsets and bias are finite.
        let low_dev = |c: usize, k: usize, coef: f64| {
            let a = coef * (by[c][k] + f64::from(lo[c][k]));
            let b = coef * (by[c][k] + f64::from(hi[c][k]));
            if a < b {
                a
            } else {
                b
            }
        };
        vectorised(
            #[inline(always)]
            || match cl.shape {
                PhiShape::Identity => {
                    for (c, m) in mask.iter_mut().enumerate() {
                        let low = cy[c] + by[c][1] + f64::from(lo[c][1]);
                        *m = u8::from((md[c] <= t) | (low < floor));
                    }
                }
                PhiShape::Drift => {
                    for (c, m) in mask.iter_mut().enumerate() {
                        let low = cy[c] + by[c][1] + f64::from(lo[c][1]) + low_dev(c, 4, age[c]);
                        *m = u8::from((md[c] <= t) | (low < floor));
                    }
                }
                PhiShape::Drag | PhiShape::DragShear => {
                    // Φ's height row: 1 + x_y on the height offset, P[y,:] on the velocity
                    // offsets, read lane by lane from Φ's blocks.
                    let shear = cl.shape == PhiShape::DragShear;
                    for (c, m) in mask.iter_mut().enumerate() {
                        let (blk, l) = (&phi.blocks[c / LANES], c % LANES);
                        let xy = if shear { f64::from(blk.x[1][l]) } else { 0.0 };
                        let low = cy[c]
                            + low_dev(c, 1, 1.0 + xy)
                            + low_dev(c, 3, f64::from(blk.p[3][l]))
                            + low_dev(c, 4, f64::from(blk.p[4][l]))
                            + low_dev(c, 5, f64::from(blk.p[5][l]));
                        *m = u8::from((md[c] <= t) | (low < floor));
                    }
                }
                PhiShape::Tidal => {
                    // Self-gravity has no floor or deaths in the field kernel's sense; the
                    // general bound keeps the test right should a scene mix them.
                    for (c, m) in mask.iter_mut().enumerate() {
                        let low = cl.position_bounds(c as u32).0[1];
                        *m = u8::from((md[c] <= t) | (low < floor));
                    }
                }
            },
        );
        cand.extend(
            mask.iter()
                .enumerate()
                .filter(|(_, &m)| m != 0)
                .map(|(c, _)| c as u32),
        );
        let mut deaths = 0;
        let mut dead = Vec::new();
        for &c in &cand {
            if !self.clusters.alive[c as usize] {
                continue;
            }
            let ids = (self.eager.is_some() || self.events.is_some()).then_some(&mut dead);
            deaths += self
                .clusters
                .cull_members(&mut self.store, c, t, floor, ids);
            if self.clusters.size(c) == 0 {
                self.tree.remove_empty(&mut self.clusters, c);
            }
        }
        if let Some(e) = self.eager.as_mut() {
            for id in &dead {
                e.remove(id);
            }
        }
        if let Some(ev) = self.events.as_mut() {
            ev.extend(dead.iter().map(|&id| Event::Died { id }));
        }
        self.candidates = cand;
        deaths
    }

    fn dynamics(&mut self) {
        let kernel = self.forces.kernel::<f64>();
        let shape = self.forces.shape();
        let dt = f64::from(self.dt);
        let old = self.eager.as_ref().map(|_| self.clusters.clone());
        // Φ first: its Jacobian is taken at the state before the step.
        let cl = &mut self.clusters;
        cl.phi.advance(
            cl.shape,
            &self.forces.kernel::<f32>(),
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
        par_chunks6([cx, cy, cz, vx, vy, vz], CHUNK, |_, s| {
            kernel.advance_all(shape, s, dt)
        });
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

    /// Phase 4: relocation (§4.3), with the top-down pass and the linear model's error
    /// control every `topdown_every` steps, and compaction when the store has decayed.
    /// Returns the relocations.
    pub fn relocation_phase(&mut self) -> usize {
        let top_down = self.steps.is_multiple_of(u64::from(self.topdown_every));
        let relocations = self
            .tree
            .relocate_all(&mut self.clusters, &mut self.store, top_down);
        if top_down {
            self.split_linear();
        }
        self.clusters.compact(&mut self.store);
        relocations
    }

    /// The linear model's error control, run with the top-down pass (the estimate only grows
    /// between passes): every linear cluster whose split rule fires is halved
    /// ([`crate::tree::rules::linear_error`], [`SplitRule`]). Returns the splits.
    fn split_linear(&mut self) -> usize {
        let cl = &self.clusters;
        if cl.shape == PhiShape::Identity {
            return 0;
        }
        let k = f64::from(self.forces.drag.unwrap_or(0.0));
        let shear = self
            .forces
            .wind
            .map_or(0.0, |w| f64::from(w.shear.length()));
        let mut split = std::mem::take(&mut self.candidates);
        split.clear();
        for c in (0..cl.slots() as u32).filter(|&c| cl.alive[c as usize] && cl.size(c) > 1) {
            let i = c as usize;
            let limits = self.tree.rois()[cl.roi[i] as usize].limits();
            let fires = match self.split_rule {
                SplitRule::Error => {
                    if k == 0.0 {
                        continue;
                    }
                    let (b, lo, hi) = (cl.bias[i], cl.off_lo[i], cl.off_hi[i]);
                    let dev = |j: usize| {
                        let (a, z) = (b[j] + f64::from(lo[j]), b[j] + f64::from(hi[j]));
                        a.abs().max(z.abs())
                    };
                    let dv = (dev(3).powi(2) + dev(4).powi(2) + dev(5).powi(2)).sqrt();
                    let err = rules::linear_error(k, shear, dv, dev(1), cl.age[i]);
                    limits.past_tolerance(err)
                }
                SplitRule::Extent => {
                    let (lo, hi) = cl.position_bounds(c);
                    limits.overstretched(lo, hi)
                }
            };
            if fires {
                split.push(c);
            }
        }
        for &c in &split {
            if self.clusters.alive[c as usize] {
                self.tree.halve(&mut self.clusters, &mut self.store, c);
            }
        }
        let n = split.len();
        self.candidates = split;
        n
    }

    /// Absolute velocities of all live particles, in the order of [`FieldSim::snapshot`].
    pub fn extract_velocities(&self, out: &mut [Vec<f32>; 3]) {
        extract_into(&self.store, &self.clusters, 3, out);
    }

    /// Checks the bookkeeping (see [`check_bookkeeping`]).
    pub fn check_invariants(&self) -> Result<()> {
        check_bookkeeping(&self.store, &self.clusters, &self.tree)
    }
}

/// Checks the bookkeeping: every live cluster owns a block of the store that no other block
/// overlaps and that holds its members; member counts add up to the live particles, no id is
/// held twice, cluster masses equal their members' sums, and every live cluster sits in
/// exactly one leaf, which is a leaf of its ROI. A violation is
/// [`SlodError::BrokenInvariant`], saying what is wrong.
pub fn check_bookkeeping(store: &ParticleStore, cl: &Clusters, tree: &SlodTree) -> Result<()> {
    bookkeeping(store, cl, tree).map_err(SlodError::BrokenInvariant)
}

fn bookkeeping(
    store: &ParticleStore,
    cl: &Clusters,
    tree: &SlodTree,
) -> std::result::Result<(), String> {
    let mut used = vec![false; store.slots()];
    let mut ids = Vec::with_capacity(store.len());
    let mut live = 0;
    for c in 0..cl.slots() {
        if !cl.alive[c] {
            if cl.count[c] != 0 || cl.start[c] != NONE {
                return Err(format!("free cluster {c} holds a block"));
            }
            continue;
        }
        live += 1;
        let n = cl.count[c] as usize;
        if n == 0 {
            return Err(format!("live cluster {c} is empty"));
        }
        let cap = 1usize << cl.class[c];
        let start = cl.start[c] as usize;
        if n > cap || start + cap > store.slots() {
            return Err(format!(
                "cluster {c}: {n} members in a block of {cap} at {start}, store has {}",
                store.slots()
            ));
        }
        if let Some(k) = (start..start + cap).find(|&s| used[s]) {
            return Err(format!("cluster {c}'s block overlaps another at slot {k}"));
        }
        used[start..start + cap].iter_mut().for_each(|u| *u = true);
        let mut m = 0.0;
        for s in cl.members(c as u32) {
            ids.push(store.id[s]);
            m += f64::from(store.mass[s]);
        }
        if (m - cl.mass[c]).abs() > 1e-9 * m.max(1e-30) + 1e-30 {
            return Err(format!("cluster {c} mass {} != members' {m}", cl.mass[c]));
        }
        let leaf = cl.node[c];
        let node = tree
            .arena
            .nodes
            .get(leaf as usize)
            .ok_or(format!("cluster {c} has no leaf"))?;
        if !node.is_leaf() || node.roi != cl.roi[c] {
            return Err(format!(
                "cluster {c} sits in node {leaf}, not a leaf of ROI {}",
                cl.roi[c]
            ));
        }
        let holders = tree.arena.clusters[leaf as usize]
            .iter()
            .filter(|&&x| x as usize == c)
            .count();
        if holders != 1 {
            return Err(format!("cluster {c} is listed {holders} times in its leaf"));
        }
    }
    if live != cl.live() {
        return Err(format!("{live} live clusters, counter says {}", cl.live()));
    }
    let listed: usize = tree.arena.clusters.iter().map(Vec::len).sum();
    if listed != live {
        return Err(format!("leaves list {listed} clusters, {live} are live"));
    }
    if ids.len() != store.len() {
        return Err(format!(
            "clusters hold {} particles, the store counts {}",
            ids.len(),
            store.len()
        ));
    }
    ids.sort_unstable();
    if let Some(w) = ids.windows(2).find(|w| w[0] == w[1]) {
        return Err(format!("particle {} is held twice", w[0]));
    }
    if let Some(&id) = ids.last() {
        if id >= store.next_id() {
            return Err(format!("id {id} was never handed out"));
        }
    }
    Ok(())
}

impl FieldSim for SlodSim {
    fn step(&mut self) {
        let splits_before = self.tree.stats.splits;
        let t0 = Instant::now();
        let births = self.spawn_phase();
        self.last.spawn_ms = ms(t0);
        let t1 = Instant::now();
        self.dynamics_phase();
        self.collision_phase();
        self.last.dynamics_ms = ms(t1);
        let t2 = Instant::now();
        let deaths = self.cull_phase();
        self.last.cull_ms = ms(t2);
        let t3 = Instant::now();
        let relocations = self.relocation_phase();
        self.last.relocation_ms = ms(t3);
        self.last_counts = StepCounts {
            births: births as u64,
            deaths: deaths as u64,
            relocations: relocations as u64,
            bodies: self.clusters.live() as u64,
        };
        let splits = self.tree.stats.splits - splits_before;
        if let (Some(ev), true) = (self.events.as_mut(), splits > 0) {
            ev.push(Event::Split { count: splits });
        }
    }

    fn time(&self) -> f64 {
        self.time
    }

    fn dt(&self) -> f32 {
        self.dt
    }

    fn set_dt(&mut self, dt: f32) -> Result<()> {
        crate::scene::check_dt(f64::from(dt))?;
        self.dt = dt;
        Ok(())
    }

    fn particles(&self) -> usize {
        self.store.len()
    }

    fn next_id(&self) -> u64 {
        self.store.next_id()
    }

    fn bodies(&self) -> usize {
        self.clusters.live()
    }

    fn timings(&self) -> StepTimings {
        self.last
    }

    fn counts(&self) -> StepCounts {
        self.last_counts
    }

    fn extract_positions(&self, out: &mut [Vec<f32>; 3]) {
        extract_into(&self.store, &self.clusters, 0, out);
    }

    fn snapshot(&self, out: &mut Particles) {
        extract_into(&self.store, &self.clusters, 0, &mut out.pos);
        snapshot_data(&self.store, &self.clusters, out);
    }
}

/// Masses, ids and owners of every live particle, in extraction order.
pub(crate) fn snapshot_data(store: &ParticleStore, cl: &Clusters, out: &mut Particles) {
    out.mass.clear();
    out.id.clear();
    out.owner.clear();
    for c in (0..cl.slots() as u32).filter(|&c| cl.alive[c as usize]) {
        let r = cl.members(c);
        out.mass.extend_from_slice(&store.mass[r.clone()]);
        out.id.extend_from_slice(&store.id[r.clone()]);
        out.owner.extend(std::iter::repeat_n(c, r.len()));
    }
}

/// `out_a[j] = base[a] + rows[a] · (offsets of member j)` for the three axes: one pass over the
/// six offset streams. Separate slice parameters (each `noalias` to LLVM) and one length, so
/// the loop has no bounds checks and no reloads, and packs into SIMD lanes.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn apply_rows(
    o0: &mut [f32],
    o1: &mut [f32],
    o2: &mut [f32],
    px: &[f32],
    py: &[f32],
    pz: &[f32],
    vx: &[f32],
    vy: &[f32],
    vz: &[f32],
    rows: &[[f32; 6]; 3],
    base: &[f32; 3],
) {
    let n = o0.len();
    let (o1, o2) = (&mut o1[..n], &mut o2[..n]);
    let (px, py, pz, vx, vy, vz) = (&px[..n], &py[..n], &pz[..n], &vx[..n], &vy[..n], &vz[..n]);
    for j in 0..n {
        let d = [px[j], py[j], pz[j], vx[j], vy[j], vz[j]];
        let v: [f32; 3] = std::array::from_fn(|a| {
            let r = rows[a];
            base[a]
                + r[0] * d[0]
                + r[1] * d[1]
                + r[2] * d[2]
                + r[3] * d[3]
                + r[4] * d[4]
                + r[5] * d[5]
        });
        o0[j] = v[0];
        o1[j] = v[1];
        o2[j] = v[2];
    }
}

/// Cluster `c`'s frame for positions (`base` 0) or velocities (`base` 3): a member with stored
/// offsets `d` (position then velocity) is at `b + R·d`, with `b` the centre plus Φ applied to
/// the frame bias and `R` rows `base..base + 3` of Φ (rigid: `b` the frame, `R` the identity
/// on the matching three offsets).
fn frame_rows(clusters: &Clusters, c: u32, base: usize) -> ([f32; 3], [[f32; 6]; 3]) {
    let phi = clusters.phi_of(c);
    let dev = phi.apply(clusters.bias[c as usize]);
    let centre = if base == 0 {
        clusters.centre_of(c)
    } else {
        clusters.velocity_of(c)
    };
    let rows: [[f32; 6]; 3] = std::array::from_fn(|ax| phi.row(base + ax).map(|x| x as f32));
    let b: [f32; 3] = std::array::from_fn(|ax| (centre[ax] + dev[base + ax]) as f32);
    (b, rows)
}

/// What a renderer needs to compose particle positions on the GPU instead of reading them
/// back ([`SlodSim::composition`]): per cluster a frame, per member its stored offsets and its
/// cluster. Member `i` of cluster `c = cluster[i]` is at
///
/// `p_i = b_c + R_c · d_i`,
///
/// with `b_c = frames[c][0..3]`, `R_c` the 3×6 matrix `frames[c][3..21]` (row-major) and
/// `d_i = offsets[i]` (position offset, then velocity offset). Under the rigid model `R_c` is
/// `[I | 0]`; under the linear one it is the position rows of the cluster's Φ. The frames
/// change every step, the offsets only when membership changes, so a renderer uploads the
/// small `frames` buffer each frame and the large ones when [`StepCounts`] say members moved.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Composition {
    /// Per live cluster: `b` then `R` row-major, 21 floats.
    pub frames: Vec<[f32; 21]>,
    /// Per live member, in the order of [`FieldSim::extract_positions`]: its six offsets.
    pub offsets: Vec<[f32; 6]>,
    /// Per live member: its cluster's index into `frames`.
    pub cluster: Vec<u32>,
}

/// Absolute positions (`base` 0) or velocities (`base` 3) of every live particle, cluster by
/// cluster in slot order, from the clusters' frames and the stored offsets.
pub(crate) fn extract_into(
    store: &ParticleStore,
    clusters: &Clusters,
    base: usize,
    out: &mut [Vec<f32>; 3],
) {
    let n = store.len();
    let src = if base == 0 { &store.pos } else { &store.vel };
    // Work items: runs of clusters holding about CHUNK particles, each with its own slice of
    // the output (prefix sums of member counts), so the pass is parallel and each item
    // streams: per cluster one f32 frame, then a contiguous add over its block.
    let mut items: Vec<(u32, u32, usize)> = Vec::new();
    let (mut first, mut held) = (0u32, 0usize);
    let slots = clusters.slots() as u32;
    for c in 0..slots {
        if clusters.alive[c as usize] {
            held += clusters.size(c);
        }
        if held >= CHUNK || c + 1 == slots {
            items.push((first, c + 1, held));
            (first, held) = (c + 1, 0);
        }
    }
    for o in out.iter_mut() {
        o.resize(n, 0.0);
    }
    let [ox, oy, oz] = out;
    let (mut rx, mut ry, mut rz) = (&mut ox[..], &mut oy[..], &mut oz[..]);
    let mut work = Vec::with_capacity(items.len());
    for &(a, b, len) in &items {
        let (hx, tx) = std::mem::take(&mut rx).split_at_mut(len);
        let (hy, ty) = std::mem::take(&mut ry).split_at_mut(len);
        let (hz, tz) = std::mem::take(&mut rz).split_at_mut(len);
        (rx, ry, rz) = (tx, ty, tz);
        work.push((a, b, [hx, hy, hz]));
    }
    let rigid = clusters.shape == PhiShape::Identity;
    let run = |(a, b, mut o): (u32, u32, [&mut [f32]; 3])| {
        let mut k = 0;
        for c in (a..b).filter(|&c| clusters.alive[c as usize]) {
            let r = clusters.members(c);
            let len = r.len();
            if rigid {
                // Rigid: the frame plus the stored offset.
                let f = clusters.frame(c);
                for (ax, oa) in o.iter_mut().enumerate() {
                    let fa = f[base + ax] as f32;
                    for (x, &d) in oa[k..k + len].iter_mut().zip(&src[ax][r.clone()]) {
                        *x = fa + d;
                    }
                }
            } else {
                // Linear: row `base + ax` of Φ applied to (bias + offset), i.e. a per-cluster
                // constant plus that row over the member's six offsets.
                let (fr, rows) = frame_rows(clusters, c, base);
                let st = &store;
                let (ox, oy, oz) = (
                    &st.pos[0][r.clone()],
                    &st.pos[1][r.clone()],
                    &st.pos[2][r.clone()],
                );
                let (vx, vy, vz) = (
                    &st.vel[0][r.clone()],
                    &st.vel[1][r.clone()],
                    &st.vel[2][r.clone()],
                );
                let [o0, o1, o2] = &mut o;
                let (o0, o1, o2) = (
                    &mut o0[k..k + len],
                    &mut o1[k..k + len],
                    &mut o2[k..k + len],
                );
                vectorised(
                    #[inline(always)]
                    || apply_rows(o0, o1, o2, ox, oy, oz, vx, vy, vz, &rows, &fr),
                );
            }
            k += len;
        }
    };
    if n < PAR_MIN {
        work.into_iter().for_each(run);
    } else {
        work.into_par_iter().for_each(run);
    }
}
