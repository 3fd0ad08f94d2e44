//! The SLOD engine for field systems: store, clusters and SLOD-tree stepped together.
//!
//! One step (DESIGN "one step, as data flows"):
//!
//! 1. **Spawn.** Each emitter writes its step's particles into a SoA batch, in birth order;
//!    runs of consecutive particles that obey the limits of the ROI they are born in (size,
//!    breadth, θ, λ) become ready-made clusters, and the tree sees one insertion per cluster
//!    (§4.3, Fig. 3), not one per particle.
//! 2. **Dynamics.** One kernel call per cluster centre (§4.4), over SoA lanes.
//! 3. **Cull.** A vectorised pass over two numbers a cluster finds those that may hold a dead
//!    member: their death bound has passed, or their floor test is due
//!    ([`crate::dynamics::descent`]: not before their lowest member could reach the floor) and
//!    their offset box reaches below it. Only they are scanned, and each death moves one
//!    member inside the cluster's block; where particles are cheap to step one by one, a
//!    cluster that reaches the floor is dissolved instead and its survivors finish their fall
//!    loose (`floor.rs`).
//! 4. **Relocate** (§4.3): see [`crate::tree::relocate`].
//!
//! Extraction of absolute positions is on demand: one streaming pass over the clusters'
//! contiguous members.
//!
//! The phases are in `phases.rs`, the choice between the tree and loose particles in
//! `loose.rs` and at the floor in `floor.rs`, and the [`Simulation`] trait for [`SlodSim`] (the step's order of phases, the
//! outputs, by-id edits, saving) in `simulation.rs`.

use crate::cluster::{Clusters, MemberState};
use crate::collider::Collider;
use crate::dynamics::hand_off::HandOff;
use crate::dynamics::{field::FieldForces, par_chunks6_above, vectorised, CHUNK, PAR_MIN};
use crate::emitter::Emitter;
use crate::error::{Result, SlodError};
use crate::motion::{PhiShape, SplitRule};
use crate::roi::{Aabb, RoiParams};
use crate::scene::Scene;
use crate::store::{ParticleBatch, ParticleId, ParticleInit, ParticleStore};
use crate::system::auto::AutoMode;
use crate::system::bookkeeping::check_bookkeeping;
use crate::system::extract::{extract_into, frame_rows, with_order, SharedBuffers};
use crate::system::loose::LooseParticles;
use crate::system::timings::ms;
use crate::system::{Composition, Event, Simulation, StepCounts, StepTimings};
use crate::tree::{rules, SlodTree};
use glam::Vec3;
use std::collections::BTreeMap;
use std::time::Instant;

/// A test's engine for `scene`, with `auto` mode off (the ROIs cluster as the scene says).
#[cfg(test)]
fn fixed(scene: &Scene) -> SlodSim {
    let mut sim = SlodSim::new(scene).expect("a valid scene");
    sim.set_auto(false);
    sim
}

mod error_control;
mod floor;
mod loose;
mod phases;
mod simulation;

/// The most a merge may span under `forces`: in a turbulent wind, what keeps a merged
/// cluster within half the finest octave ([`crate::tree::rules::gust_reach`]), so that the
/// error control's `wider_than_gusts` never undoes a merge; otherwise no cap.
fn merge_cap(forces: &FieldForces) -> Option<f64> {
    forces
        .turbulence
        .map(|t| crate::tree::rules::gust_reach(f64::from(t.finest_length())))
}

/// The SLOD engine.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct SlodSim {
    /// The [`crate::snapshot::digest`] of the scene this engine was made from: written in
    /// its snapshots' header, so that a snapshot named with another scene is refused.
    scene_digest: u64,
    /// Particles (offsets from their clusters' frames, in the clusters' blocks).
    store: ParticleStore,
    /// Clusters.
    clusters: Clusters,
    /// The SLOD-tree.
    tree: SlodTree,
    /// Field forces.
    forces: FieldForces,
    /// Emitters.
    emitters: Vec<Emitter>,
    /// Kill plane.
    floor: Option<f32>,
    /// Simulated time.
    time: f64,
    /// Fixed step.
    dt: f32,
    /// Steps taken.
    steps: u64,
    /// Steps between top-down passes.
    topdown_every: u32,
    /// When linear clusters split.
    split_rule: SplitRule,
    /// The last step's timings.
    last: StepTimings,
    /// The last step's counts.
    last_counts: StepCounts,
    /// When `Some`, the paper's eager scheme runs alongside: Δp and Δv of every cluster applied
    /// to every member each step, keyed by particle id (tests compare it with lazy deltas).
    #[serde(skip)]
    eager: Option<BTreeMap<u64, [f64; 6]>>,
    #[serde(skip)]
    births: crate::system::births::Births,
    #[serde(skip)]
    group: Vec<MemberState>,
    #[serde(skip)]
    candidates: Vec<u32>,
    #[serde(skip)]
    cull_mask: Vec<u8>,
    /// Scratch of the cull: the clusters whose floor test or death bound is due.
    #[serde(skip)]
    due_list: Vec<u32>,
    /// Scratch of the cull: per member of one cluster, dead or not.
    #[serde(skip)]
    cull_flags: Vec<u8>,
    /// The error control's measures of this step's tested slots, taken in Φ's pass.
    #[serde(skip)]
    split_probe: error_control::SplitProbe,

    /// Whether the cluster centres' step runs on the pool, measured.
    #[serde(skip)]
    centre_hand_off: HandOff,
    /// The store's next pages, faulted in on an idle core ([`crate::store::prefault`]).
    #[serde(skip)]
    prefault: crate::store::prefault::Prefault,
    /// Whether the whole step runs on a pool worker, measured.
    #[serde(skip)]
    step_hand_off: HandOff,
    /// Scratch of [`SlodSim::dissolve_at_floor`] into a floor group: one cluster's member
    /// states per axis.
    #[serde(skip)]
    floor_states: [Vec<f32>; 6],
    /// Scratch of [`SlodSim::dissolve_at_floor`] into a floor group: the members that survive
    /// the floor.
    #[serde(skip)]
    floor_keep: Vec<u32>,
    /// Scratch of `auto` mode's lower bound on the loose frame (`SlodSim::loose_floor_ns`).
    #[serde(skip)]
    floor_sample: [Vec<f32>; 6],
    colliders: Vec<Collider>,
    collisions: usize,
    #[serde(skip)]
    events: Option<Vec<Event>>,
    /// Extraction's reusable buffers (store order, frames).
    #[serde(skip)]
    buffers: SharedBuffers,
    /// Particles of ROIs that do not cluster, and survivors of clusters dissolved at the floor
    /// (`floor.rs`), stepped one by one by the baseline's kernel.
    loose: LooseParticles,
    /// [`SlodSim::rehome`] stops scanning: no ROI is loose, and a whole cycle moved none since
    /// the ROIs or the forces last changed (particles loose because they fell to the floor
    /// then stay loose until they die). Saved: it decides which particles rejoin the tree,
    /// so a resumed run must have it.
    rehome_quiet: bool,
    /// While a switch to loose is under way ([`DISSOLVE_S`]): the members it dissolves a step,
    /// and the steps it has left (after them every cluster left in a loose ROI goes at once).
    #[serde(skip)]
    dissolve_budget: Option<(usize, usize)>,
    /// Particles [`SlodSim::rehome`] moved in its current cycle; `None` until a cycle starts
    /// at its first part (a cycle begun part-way is no evidence of quiet).
    rehome_cycle: Option<usize>,
    /// Per ROI: are its particles loose ([`SlodSim::is_loose`])?
    loose_rois: Vec<bool>,
    /// `auto` mode ([`crate::system::auto`]), on unless [`SlodSim::set_auto`] turned it off.
    auto: Option<AutoMode>,
}

/// States `auto` mode's lower bound on the loose frame times the kernel on
/// ([`crate::system::auto`], "No probe where clustering plainly pays"): 96 KiB, in L2 on any
/// machine.
pub const LOOSE_FLOOR_SAMPLE: usize = 4096;

/// Most loose particles that rejoin the SLOD-tree in one step: an insertion costs a few
/// hundred ns, so this bounds the spike when a whole population's ROI starts clustering
/// again; the rest wait (exactly simulated) for later steps.
pub const REHOME_MAX: usize = 1024;

/// A switch to loose (`auto` mode's probe or decision, or a ROI's maximum size set to 1)
/// dissolves the clusters of the ROIs it makes loose over this many simulated seconds, an
/// equal share of their members a step, instead of in one step: on the large fountain the
/// whole switch was one step of 29–44 ms in the runs measured. It ends before `auto` mode's probe starts to
/// measure ([`crate::system::auto::PROBE_S`] less [`crate::system::auto::MEASURE_S`]).
pub const DISSOLVE_S: f64 = 0.25;

/// Most steps a switch to loose is spread over, whatever the step.
pub const DISSOLVE_STEPS_MAX: usize = 16;

/// How many candidates ahead the cull asks for a candidate's data.
const CULL_AHEAD: usize = 6;

/// How many due clusters ahead the cull's floor test asks for a cluster's data.
const DUE_AHEAD: usize = 8;

impl SlodSim {
    /// The engine for a scene.
    pub fn new(scene: &Scene) -> Result<Self> {
        scene.validate()?;
        Ok(Self {
            scene_digest: crate::snapshot::digest(scene),
            store: ParticleStore::new(),
            clusters: Clusters::with_shape(PhiShape::of(scene.model, &scene.forces)),
            tree: {
                let mut tree = SlodTree::new(scene.rois.clone())?;
                tree.set_reach_cap(merge_cap(&scene.forces));
                tree
            },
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
            births: Default::default(),
            group: Vec::new(),
            candidates: Vec::new(),
            cull_mask: Vec::new(),
            due_list: Vec::new(),
            cull_flags: Vec::new(),
            split_probe: Default::default(),

            floor_sample: Default::default(),
            floor_states: Default::default(),
            floor_keep: Vec::new(),
            centre_hand_off: HandOff::default(),
            prefault: Default::default(),
            step_hand_off: HandOff::default(),
            colliders: scene.colliders.clone(),
            collisions: 0,
            events: None,
            buffers: SharedBuffers::default(),
            loose: LooseParticles::default(),
            rehome_quiet: false,
            dissolve_budget: None,
            rehome_cycle: None,
            loose_rois: scene
                .rois
                .iter()
                .map(|r| r.params.max_cluster <= 1)
                .collect(),
            auto: Some(AutoMode::default()),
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

    /// The GPU composition data of every live particle ([`Composition`]), in the order of
    /// [`Simulation::positions`].
    pub fn composition(&self, out: &mut Composition) {
        out.frames.clear();
        out.offsets.clear();
        out.cluster.clear();
        let (cl, st) = (&self.clusters, &self.store);
        with_order(cl, &self.buffers, |order| {
            for c in order {
                let (b, rows) = frame_rows(cl, c, 0);
                let mut f = [0.0f32; 21];
                f[..3].copy_from_slice(&b);
                for (r, row) in rows.iter().enumerate() {
                    f[3 + 6 * r..9 + 6 * r].copy_from_slice(row);
                }
                let k = out.frames.len() as u32;
                out.frames.push(f);
                for s in cl.members(c) {
                    out.offsets.push(st.six(s));
                    out.cluster.push(k);
                }
            }
        });
        // Loose particles: one identity frame at the origin, their offsets their states.
        if !self.loose.is_empty() {
            let k = out.frames.len() as u32;
            let mut f = [0.0f32; 21];
            for r in 0..3 {
                f[3 + 6 * r + r] = 1.0;
            }
            out.frames.push(f);
            for (_, _, six) in self.loose.rows() {
                out.offsets.push(six);
                out.cluster.push(k);
            }
        }
    }

    /// The SLOD-tree's counters since the start (relocation hops, searches, merges, splits).
    pub fn tree_stats(&self) -> crate::tree::TreeStats {
        self.tree.stats
    }

    /// The SLOD-tree, read-only: its ROIs in precedence order and their grids.
    pub fn tree(&self) -> &SlodTree {
        &self.tree
    }

    /// The clusters, read-only (sizes, centres, members' ranges).
    pub fn cluster_set(&self) -> &Clusters {
        &self.clusters
    }

    /// The emitters, read-only (change one with [`SlodSim::set_emitter`]).
    pub fn emitters(&self) -> &[Emitter] {
        &self.emitters
    }

    /// The field forces (change them with [`SlodSim::set_forces`]).
    pub fn forces(&self) -> FieldForces {
        self.forces
    }

    /// The colliders, read-only.
    pub fn colliders(&self) -> &[Collider] {
        &self.colliders
    }

    /// Clusters dissolved by the last step's collision phase.
    pub fn collisions(&self) -> usize {
        self.collisions
    }

    /// Spawns one checked particle through the master node; returns its id.
    pub fn spawn(&mut self, p: &ParticleInit) -> Result<ParticleId> {
        p.validate()?;
        let id = self.store.take_ids(1);
        if let Some(ev) = self.events.as_mut() {
            ev.push(Event::Born {
                first: ParticleId::from_raw(id),
                count: 1,
            });
        }
        let m = self.member_of(p, id);
        self.place(&m);
        Ok(ParticleId::from_raw(m.id))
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

    /// Changes ROI `r`'s partition parameters (validated). Clusters adapt as they are next
    /// placed (§5.2); a new cell size relays the ROI's grid and reinserts its clusters.
    pub fn set_roi_params(&mut self, r: usize, params: RoiParams) -> Result<()> {
        self.tree
            .set_params(&mut self.clusters, &mut self.store, r, params)?;
        self.refresh_loose();
        Ok(())
    }

    /// Moves the two view ROIs `first` and `first + 1` (made by [`crate::view::Camera::rois`])
    /// to what `camera` sees now, their grids clipped to the background's grid box.
    pub fn set_camera(&mut self, first: usize, camera: &crate::view::Camera) -> Result<()> {
        let rois = self.tree.rois();
        // Checked: `first + 2` overflowed for the largest indices (a panic through the C ABI
        // in a debug build, issue 20).
        if first.checked_add(2).is_none_or(|end| end >= rois.len()) {
            return Err(SlodError::NoSuchRoi(first.saturating_add(1)));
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
        let shape = PhiShape::of(self.clusters.model(), &forces);
        if shape != self.clusters.shape {
            self.clusters.set_shape(&mut self.store, shape);
        }
        // The floor and collider tests' due times were bounds under the old forces, and the
        // wind stored at the centres was the old wind.
        self.clusters.bound_tests_due_now();
        self.clusters.phi.wind_stale();
        // Which loose particles may reach the floor soon was a bound under the old forces.
        self.rehome_quiet = false;
        self.tree.set_reach_cap(merge_cap(&forces));
        self.forces = forces;
        Ok(())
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
        // The governor sets the sizes itself: `auto` mode stays out of its way.
        if self.auto.is_some() {
            self.set_auto(false);
        }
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

    /// Reads a simulation written by [`Simulation::save`] (which keeps particles, clusters
    /// with their Φ, the SLOD-tree, emitters with their random streams, forces, colliders and
    /// the clock; not recorded events, the eager oracle or scratch buffers) and checks its bookkeeping.
    #[cfg(feature = "snapshot")]
    pub fn load(r: impl std::io::Read) -> Result<Self> {
        let sim: Self = crate::snapshot::read(r, crate::snapshot::EngineKind::FieldSlod)?;
        sim.check_invariants()?;
        Ok(sim)
    }

    /// [`Self::load`], refusing a snapshot made from another scene than `scene`
    /// ([`crate::snapshot::SnapshotError::WrongScene`], from the header's scene digest, before
    /// anything is decoded): what a program that names a scene and a snapshot together calls.
    #[cfg(feature = "snapshot")]
    pub fn load_for(r: impl std::io::Read, scene: &Scene) -> Result<Self> {
        let digest = Some(crate::snapshot::digest(scene));
        let sim: Self =
            crate::snapshot::read_for(r, crate::snapshot::EngineKind::FieldSlod, digest)?;
        sim.check_invariants()?;
        Ok(sim)
    }

    /// Runs the paper's eager scheme alongside (a testing aid): Δp and Δv of every cluster
    /// applied to every member each step, keyed by particle id, so that tests can compare it
    /// with the lazy deltas. Costs O(particles) a step.
    pub fn track_eager(&mut self) {
        let mut e = BTreeMap::new();
        let cl = &self.clusters;
        for c in (0..cl.slots() as u32).filter(|&c| cl.alive[c as usize]) {
            for s in cl.members(c) {
                let (p, v) = cl.member_state(&self.store, c, s);
                e.insert(self.store.id[s], [p, v].concat().try_into().expect("six"));
            }
        }
        for m in self.loose.members() {
            e.insert(m.id, [m.pos, m.vel].concat().try_into().expect("six"));
        }
        self.eager = Some(e);
    }

    /// The eager scheme's states by particle number ([`SlodSim::track_eager`]).
    pub fn eager_states(&self) -> Option<&BTreeMap<u64, [f64; 6]>> {
        self.eager.as_ref()
    }

    /// Positions (`vel` false) or velocities of every live particle: the clusters' members
    /// through their frames, in store order, then the loose particles as they are.
    /// Timed, for `auto` mode's frame price.
    fn extract(&self, vel: bool, out: &mut [Vec<f32>; 3]) {
        let t0 = Instant::now();
        if self.clusters.live() == 0 {
            out.iter_mut().for_each(Vec::clear);
        } else {
            let base = if vel { 3 } else { 0 };
            extract_into(&self.store, &self.clusters, base, &self.buffers, out);
        }
        self.loose.append_axes(vel, out);
        self.buffers.add_extract_ms(ms(t0));
    }

    /// Checks the bookkeeping (see [`check_bookkeeping`]).
    pub fn check_invariants(&self) -> Result<()> {
        check_bookkeeping(
            &self.store,
            &self.clusters,
            &self.tree,
            &self.loose.rows().map(|(id, _, _)| id).collect::<Vec<_>>(),
        )
    }
}
