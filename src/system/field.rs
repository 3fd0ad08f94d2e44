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
use crate::dynamics::{field::FieldForces, par_chunks6, vectorised, CHUNK};
use crate::emitter::Emitter;
use crate::error::{Result, SlodError};
use crate::motion::{PhiShape, SplitRule, LANES};
use crate::roi::{Aabb, Region, RoiParams};
use crate::scene::Scene;
use crate::store::{ParticleBatch, ParticleId, ParticleInit, ParticleStore};
use crate::system::auto::AutoMode;
use crate::system::bookkeeping::check_bookkeeping;
use crate::system::by_id;
use crate::system::extract::{extract_into, frame_rows, snapshot_data, with_order, SharedBuffers};
use crate::system::loose::LooseParticles;
use crate::system::timings::ms;
use crate::system::{
    check_dt32, Composition, Event, ParticleStates, Particles, Simulation, StepCounts, StepTimings,
};
use crate::tree::{rules, SlodTree};
use glam::Vec3;
use std::collections::BTreeMap;
use std::time::Instant;

/// The SLOD engine.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct SlodSim {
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
    batch: ParticleBatch,
    #[serde(skip)]
    group: Vec<MemberState>,
    #[serde(skip)]
    candidates: Vec<u32>,
    #[serde(skip)]
    cull_mask: Vec<u8>,
    /// Scratch of the cull: per member of one cluster, dead or not.
    #[serde(skip)]
    cull_flags: Vec<u8>,
    colliders: Vec<Collider>,
    collisions: usize,
    #[serde(skip)]
    events: Option<Vec<Event>>,
    /// Extraction's reusable buffers (store order, frames).
    #[serde(skip)]
    buffers: SharedBuffers,
    /// Particles of ROIs that do not cluster, stepped one by one by the baseline's kernel.
    loose: LooseParticles,
    /// Per ROI: are its particles loose ([`SlodSim::is_loose`])?
    loose_rois: Vec<bool>,
    /// `auto` mode ([`crate::system::auto`]), on unless [`SlodSim::set_auto`] turned it off.
    auto: Option<AutoMode>,
}

/// Most loose particles that rejoin the SLOD-tree in one step: an insertion costs a few
/// hundred ns, so this bounds the spike when a whole population's ROI starts clustering
/// again; the rest wait (exactly simulated) for later steps.
pub const REHOME_MAX: usize = 1024;

/// How many candidates ahead the cull asks for a candidate's data.
const CULL_AHEAD: usize = 6;

impl SlodSim {
    /// The engine for a scene.
    pub fn new(scene: &Scene) -> Result<Self> {
        scene.validate()?;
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
            cull_flags: Vec::new(),
            colliders: scene.colliders.clone(),
            collisions: 0,
            events: None,
            buffers: SharedBuffers::default(),
            loose: LooseParticles::default(),
            loose_rois: scene
                .rois
                .iter()
                .map(|r| r.params.max_cluster <= 1)
                .collect(),
            auto: Some(AutoMode::default()),
        })
    }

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

    /// Puts particle `m` where the master node sends it: loose if its ROI is loose, else into
    /// the SLOD-tree.
    fn place(&mut self, m: &MemberState) {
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
    fn refresh_loose(&mut self) {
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
        self.dissolve_loose_clusters();
        self.rehome(0, 1);
    }

    /// Dissolves every cluster that sits in a loose ROI, its members made loose. Returns the
    /// clusters dissolved. A scan of the slots' ROI numbers, run only while some ROIs are loose
    /// and some are not (clusters reach a loose ROI by relocation).
    fn dissolve_loose_clusters(&mut self) -> usize {
        let any = self.loose_rois.iter().any(|&l| l);
        let all = self.loose_rois.iter().all(|&l| l);
        if !any || (all && self.clusters.live() == 0) {
            return 0;
        }
        let cl = &self.clusters;
        let hit: Vec<u32> = (0..cl.slots() as u32)
            .filter(|&c| cl.alive[c as usize] && self.loose_rois[cl.roi[c as usize] as usize])
            .collect();
        let mut states = std::mem::take(&mut self.group);
        for &c in &hit {
            states.clear();
            self.tree.detach(&mut self.clusters, c);
            self.clusters.dissolve(&mut self.store, c, &mut states);
            for m in &states {
                self.loose.push(m);
            }
        }
        self.group = states;
        hit.len()
    }

    /// Sends the loose particles among the `part`-th of `parts` equal index ranges whose ROI
    /// now clusters into the SLOD-tree, [`REHOME_MAX`] at most. Returns how many moved. Spread over steps like the
    /// error control: a loose particle simulated a few steps longer is exact, so a delay
    /// costs time, never accuracy.
    fn rehome(&mut self, part: usize, parts: usize) -> usize {
        if self.loose.is_empty() || self.loose_rois.iter().all(|&l| l) {
            return 0;
        }
        let n = self.loose.len();
        let (from, to) = (n * part / parts, n * (part + 1) / parts);
        let mut moved = 0;
        // Highest index first: the particle a removal swaps in comes from above the range's
        // unvisited part.
        for i in (from..to).rev() {
            if moved == REHOME_MAX {
                break;
            }
            let (p, _) = self.loose.state(i);
            let r = self.tree.master_find(p, self.loose.store.mass[i]) as usize;
            if !self.loose_rois[r] {
                let m = self.loose.take(i);
                self.tree
                    .insert_particle(&mut self.clusters, &mut self.store, &m);
                moved += 1;
            }
        }
        moved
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
        let l = &self.loose.store;
        if !l.is_empty() {
            let k = out.frames.len() as u32;
            let mut f = [0.0f32; 21];
            for r in 0..3 {
                f[3 + 6 * r + r] = 1.0;
            }
            out.frames.push(f);
            for i in 0..l.len() {
                out.offsets.push(l.six(i));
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
        let shape = PhiShape::of(self.clusters.model(), &forces);
        if shape != self.clusters.shape {
            self.clusters.set_shape(&mut self.store, shape);
        }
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
        for i in 0..self.loose.len() {
            let m = self.loose.member(i);
            e.insert(m.id, [m.pos, m.vel].concat().try_into().expect("six"));
        }
        self.eager = Some(e);
    }

    /// The eager scheme's states by particle number ([`SlodSim::track_eager`]).
    pub fn eager_states(&self) -> Option<&BTreeMap<u64, [f64; 6]>> {
        self.eager.as_ref()
    }

    /// Phase 1 of [`Simulation::step`], births in batches: each emitter's particles of this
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
                    first: ParticleId::from_raw(first_id),
                    count: n as u64,
                });
            }
            if self.loose_rois.iter().all(|&l| l) && self.eager.is_none() {
                // Every ROI is loose: the batch goes to the flat array as it is.
                for k in 0..n {
                    self.loose.push_from_batch(&batch, k, first_id + k as u64);
                }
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
        if self.clusters.live() == 0 {
            return self.cull_loose(Vec::new());
        }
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
                PhiShape::DragTurbulent => {
                    // Φ's full height row: X[y,:] on the position offsets (plus the identity's
                    // 1), P[y,:] on the velocity offsets.
                    for (c, m) in mask.iter_mut().enumerate() {
                        let (blk, l) = (&phi.blocks[c / LANES], c % LANES);
                        let x = &phi.tidal[c / LANES].x;
                        let low = cy[c]
                            + low_dev(c, 0, f64::from(x[3][l]))
                            + low_dev(c, 1, 1.0 + f64::from(x[4][l]))
                            + low_dev(c, 2, f64::from(x[5][l]))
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
        for (j, &c) in cand.iter().enumerate() {
            if let Some(&ahead) = cand.get(j + CULL_AHEAD) {
                self.clusters.prefetch_cull(&self.store, ahead);
            }
            if !self.clusters.alive[c as usize] {
                continue;
            }
            let ids = (self.eager.is_some() || self.events.is_some()).then_some(&mut dead);
            deaths +=
                self.clusters
                    .cull_members(&mut self.store, c, t, floor, &mut self.cull_flags, ids);
            if self.clusters.size(c) == 0 {
                self.tree.remove_empty(&mut self.clusters, c);
            }
        }
        self.candidates = cand;
        deaths + self.cull_loose(dead)
    }

    /// Removes the loose particles the dynamics found dead, and reports `dead` (the ids of
    /// clustered members that died, when they are recorded) with them. Returns the loose
    /// deaths.
    fn cull_loose(&mut self, mut dead: Vec<u64>) -> usize {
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

    fn dynamics(&mut self) {
        let kernel = self.forces.kernel_at::<f64>(self.time);
        let shape = self.forces.shape();
        let dt = f64::from(self.dt);
        self.dynamics_loose(dt);
        if self.clusters.live() == 0 {
            // Every particle loose: no cluster lane to step (free slots included).
            return;
        }
        let old = self.eager.as_ref().map(|_| self.clusters.clone());
        // Φ first: its Jacobian is taken at the state before the step.
        let cl = &mut self.clusters;
        let turbulent = cl.shape == PhiShape::DragTurbulent;
        if turbulent {
            // Under turbulence Φ's update evaluates the wind at each centre and steps the
            // centres with it (the noise is most of the cost: once, not twice).
            let k32 = self.forces.kernel_at::<f32>(self.time);
            cl.phi
                .advance_turbulent(&k32, &kernel, &mut cl.centre, &mut cl.velocity, dt);
        }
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
            par_chunks6([cx, cy, cz, vx, vy, vz], CHUNK, |_, s| {
                kernel.advance_all(shape, s, dt)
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

    /// Loose particles: the baseline's pass, colliders and deaths found in it.
    fn dynamics_loose(&mut self, dt: f64) {
        if self.loose.is_empty() {
            return;
        }
        let t = (self.time + dt) as f32;
        let floor = self.floor.unwrap_or(f32::NEG_INFINITY);
        self.loose
            .advance(&self.forces, &self.colliders, floor, t, self.dt);
        if let Some(e) = self.eager.as_mut() {
            for i in 0..self.loose.len() {
                let m = self.loose.member(i);
                e.insert(m.id, [m.pos, m.vel].concat().try_into().expect("six"));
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
        self.split_linear(part, parts as usize);
        self.dissolve_loose_clusters();
        self.rehome(part, parts as usize);
        self.clusters.compact(&mut self.store);
        relocations
    }

    /// The linear model's error control: every linear cluster whose split rule fires is halved
    /// ([`crate::tree::rules::linear_error`], [`SplitRule`]). Returns the splits.
    ///
    /// Spread over steps: each step tests the `part`-th of `parts` equal ranges of cluster
    /// slots, so a cluster is tested about once every `parts` steps (`topdown_every`, as when
    /// the whole pass ran with the top-down pass; the ranges follow the slot count, so a
    /// slot near a boundary can wait one more cycle while slots are added) and no step pays
    /// for all the splits at once.
    /// Run every 10th step, the splits of the large fountain took 15-24 ms, the p99 frame.
    fn split_linear(&mut self, part: usize, parts: usize) -> usize {
        let cl = &self.clusters;
        if cl.shape == PhiShape::Identity {
            return 0;
        }
        let k = f64::from(self.forces.drag.unwrap_or(0.0));
        let shear = self
            .forces
            .wind
            .map_or(0.0, |w| f64::from(w.shear.length()));
        // A turbulent wind: its typical curvature, the finest octave's length and the
        // relaxation rate at the terminal slip speed (rules::turbulent_error).
        let turbulence = self.forces.turbulence.filter(|_| k > 0.0).map(|t| {
            let g = f64::from(self.forces.gravity.length());
            let relax = 2.0 * (k * g).sqrt();
            (t.curvature_rms(), f64::from(t.finest_length()), relax)
        });
        let mut split = std::mem::take(&mut self.candidates);
        split.clear();
        let (from, to) = (cl.slots() * part / parts, cl.slots() * (part + 1) / parts);
        for c in (from as u32..to as u32).filter(|&c| cl.alive[c as usize] && cl.size(c) > 1) {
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
                    if let Some((kappa, finest, relax)) = turbulence {
                        let (lo, hi) = cl.position_bounds(c);
                        let centre = cl.centre_of(c);
                        let radius = (0..3)
                            .map(|a| (hi[a] - centre[a]).max(centre[a] - lo[a]).powi(2))
                            .sum::<f64>()
                            .sqrt();
                        let err = rules::turbulent_error(kappa, radius, k, relax, dv, cl.age[i]);
                        rules::wider_than_gusts(radius, finest) || limits.past_tolerance(err)
                    } else {
                        let err = rules::linear_error(k, shear, dv, dev(1), cl.age[i]);
                        limits.past_tolerance(err)
                    }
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
            &self.loose.store.id,
        )
    }
}

impl Simulation for SlodSim {
    type Timings = StepTimings;

    fn step(&mut self, dt: f64) -> Result<()> {
        self.dt = check_dt32(dt)?;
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
            bodies: (self.clusters.live() + self.loose.len()) as u64,
            interactions: 0,
        };
        if let Some(auto) = self.auto.as_mut() {
            let frame = self.last.total() + self.buffers.take_extract_ms();
            let n = self.store.len() + self.loose.len();
            let (b, d) = (births as u64, deaths as u64);
            if auto.observe(f64::from(self.dt), frame, n, b, d) {
                self.refresh_loose();
            }
        }
        let splits = self.tree.stats.splits - splits_before;
        if let (Some(ev), true) = (self.events.as_mut(), splits > 0) {
            ev.push(Event::Split { count: splits });
        }
        Ok(())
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
        let l = &self.loose.store;
        out.mass.extend_from_slice(&l.mass);
        out.id.extend(l.id.iter().map(|&i| ParticleId::from_raw(i)));
        out.owner
            .extend(std::iter::repeat_n(crate::store::NONE, l.len()));
    }

    fn states(&self, out: &mut ParticleStates) {
        let (cl, store) = (&self.clusters, &self.store);
        out.clear();
        with_order(cl, &self.buffers, |order| {
            for c in order {
                for s in cl.members(c) {
                    out.push(cl.member_state(store, c, s), f64::from(store.mass[s]));
                }
            }
        });
        for i in 0..self.loose.len() {
            let m = self.loose.member(i);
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
            self,
        )
    }
}
