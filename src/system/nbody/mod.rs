//! N-body systems (§3, §6: the galaxy): self-gravity from a [`Gravity`] solver and
//! kick-drift-kick leapfrog, either on every particle ([`crate::system::NbodyBaseline`], no SLOD) or on the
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
//!
//! # Files
//!
//! * `mod.rs`: [`SlodNbody`], its forces, near field, split rules and read-only views;
//! * `band.rs`: the gathered cluster bodies of one mass band, the solver's view of them;
//! * `simulation.rs`: the [`Simulation`](crate::system::Simulation) trait for [`SlodNbody`]
//!   (the step, outputs, edits, saving).

mod band;
mod simulation;

use crate::cluster::{Clusters, MemberState};
use crate::dynamics::gravity::{ForceStats, Gravity, TIDAL};
use crate::dynamics::hand_off::HandOff;
use crate::error::{Result, SlodError};
use crate::motion::PhiShape;
use crate::roi::Region;
use crate::scene::NbodyScene;
use crate::store::{ParticleStore, NONE};
use crate::system::bookkeeping::check_bookkeeping;
use crate::system::near_field::{Cadence, NearField, Plan, Sources};
use crate::system::timings::ms;
use crate::system::NbodyTimings;
use crate::tree::rules;
use crate::tree::SlodTree;
use band::Band;
use rayon::prelude::*;
use serde::Serialize;
use std::time::Instant;

/// The timings with one force evaluation's build and force times, and its interactions.
pub(crate) fn record(last: NbodyTimings, f: ForceStats) -> (NbodyTimings, u64) {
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

/// Half the diagonal of the box `lo..hi`, squared.
fn radius2(lo: [f64; 3], hi: [f64; 3]) -> f64 {
    (0..3).map(|a| (0.5 * (hi[a] - lo[a])).powi(2)).sum()
}

/// What the near field's [`Plan`] and evaluation read of an engine, borrowed field by field
/// (so that the plan can be made beside the walk, which borrows others mutably).
macro_rules! near_plan_maker {
    ($s:expr) => {
        NearPlanMaker {
            clusters: &$s.clusters,
            radius2: &$s.radius2,
            heavy: &$s.heavy,
            due: &$s.near_due,
            factor: $s.near_factor.unwrap_or(0.0),
            every: $s.near_every,
            step: $s.steps,
            dt: $s.dt,
        }
    };
}

/// The engine's state a near-field [`Plan`] is made from (`near_plan_maker!`).
struct NearPlanMaker<'a> {
    clusters: &'a Clusters,
    radius2: &'a [f64],
    heavy: &'a Band,
    due: &'a [(u64, u64)],
    factor: f64,
    every: u32,
    step: u64,
    dt: f64,
}

impl NearPlanMaker<'_> {
    /// The heavy band gathered for this step, as the near field's sources.
    fn sources(&self) -> Sources<'_> {
        let h = self.heavy;
        Sources {
            slots: &h.slots,
            pos: [&h.pos[0], &h.pos[1], &h.pos[2]],
            mass: &h.mass,
        }
    }

    /// The clusters due this step (kicked at its end and at the next step's start), with the
    /// steps since their last evaluation: those whose turn it is, and those whose members
    /// changed since (a join, merge or split rebases a cluster: its age restarts).
    fn due(&self) -> impl Fn(u32) -> Option<u32> + Sync + '_ {
        let (every, step, dt) = (self.every, self.step, self.dt);
        let (due, age) = (self.due, &self.clusters.age);
        move |c: u32| match due.get(c as usize) {
            None => Some(1),
            Some(&(next, at)) => {
                let since = step.saturating_sub(at);
                if age[c as usize] + 0.5 * dt < since as f64 * dt {
                    Some(1)
                } else {
                    // At most `every` back: an evaluation missed (the cluster took no part)
                    // gave no impulse to close.
                    (step >= next).then_some(since.min(u64::from(every)) as u32)
                }
            }
        }
    }

    /// The cadence this step evaluates under.
    fn cadence(&self) -> Cadence {
        Cadence {
            step: self.step,
            every: self.every,
            dt: self.dt,
        }
    }

    /// The step's [`Plan`].
    fn make(&self) -> Plan {
        Plan::new(
            self.clusters,
            self.radius2,
            &self.sources(),
            self.factor,
            self.due(),
        )
    }
}

/// SLOD: the solver's bodies are cluster centres.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct SlodNbody {
    /// The [`crate::snapshot::digest`] of the scene this engine was made from: written in
    /// its snapshots' header, so that a snapshot named with another scene is refused.
    scene_digest: u64,
    /// Particles (offsets from their clusters' frames).
    store: ParticleStore,
    /// Clusters.
    clusters: Clusters,
    /// The SLOD-tree.
    tree: SlodTree,
    /// The solver.
    gravity: Gravity,
    /// The first `heavy_rois` ROIs are the heavy band.
    heavy_rois: usize,
    /// Heavy clusters bypass the light tree.
    bypass: bool,
    /// Fixed step.
    dt: f64,
    /// Simulated time.
    time: f64,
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
    /// Whether the whole step runs on a pool worker, measured.
    #[serde(skip)]
    step_hand_off: HandOff,
    /// The accelerations are not those of the clusters (a particle was set or killed): the
    /// next step evaluates them first.
    stale: bool,
    /// ROI moves asked for since the last step, applied in the next step after the drift (where
    /// relocation happens), so that every cluster the force evaluation sees is placed.
    pending_regions: Vec<(usize, Region)>,
    /// Clusters relocated by the last step.
    relocations: u64,
    last: NbodyTimings,
    interactions: u64,
    /// The near field's radius factor (linear model with a mass partition), if on.
    near_factor: Option<f64>,
    /// The near field of the last force evaluation: members' residuals, kicked with the
    /// centres.
    near: NearField,
    /// Most steps between a cluster's near-field evaluations ([`NbodyScene::near_every`]).
    #[serde(default = "every_step")]
    near_every: u32,
    /// Steps taken (the near field's cadence counts them).
    #[serde(default)]
    steps: u64,
    /// Per cluster slot: the step its near field is next due, and the step it was last
    /// evaluated (slots past the end are due).
    #[serde(default)]
    near_due: Vec<(u64, u64)>,
}

/// The near-field cadence of an engine from before the cadence existed: every step.
fn every_step() -> u32 {
    1
}

impl SlodNbody {
    /// The SLOD engine for a scene: every body is inserted through the master node, then the
    /// initial forces are evaluated.
    pub fn new(scene: &NbodyScene, gravity: Gravity) -> Result<Self> {
        scene.validate()?;
        if scene.heavy_rois >= scene.rois.len().max(1) {
            return Err(SlodError::NoSuchRoi(scene.heavy_rois));
        }
        let mut s = Self {
            scene_digest: crate::snapshot::digest(scene),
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
            step_hand_off: HandOff::default(),
            stale: false,
            pending_regions: Vec::new(),
            relocations: 0,
            last: NbodyTimings::default(),
            interactions: 0,
            near_factor: scene.near_field.filter(|_| scene.heavy_rois > 0),
            near: NearField::default(),
            near_every: scene.near_every,
            steps: 0,
            near_due: Vec::new(),
        };
        for b in &scene.bodies {
            b.validate()?;
            let m = MemberState {
                id: s.store.take_ids(1),
                pos: b.pos.to_array(),
                vel: b.vel.to_array(),
                mass: b.mass as f32,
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

    /// Do some clusters carry members under the linear model, as of the last force
    /// evaluation? It took tidal tensors only then; with none (as at maximum cluster 1) every
    /// cluster is a singleton until the next relocation, and Φ's kick and drift and the near
    /// field change no member (a singleton's deviation is zero).
    fn carries(&self) -> bool {
        self.linear() && !self.tidal[0].is_empty()
    }

    fn forces(&mut self) -> Result<()> {
        let cl = &self.clusters;
        // Tidal tensors only where some cluster has members to carry (a singleton needs none:
        // at maximum cluster 1 the linear model costs what the rigid one does).
        let linear = self.linear() && (0..cl.slots()).any(|c| cl.alive[c] && cl.count[c] > 1);
        let h = self.heavy_rois as u32;
        // Without the bypass every body feels every other: one tree over all of them walks
        // less than a heavy and a light tree each walked by every target. The heavy band is
        // still gathered, as the near field's sources.
        let one_tree = h == 0 || !self.bypass;
        if h > 0 && one_tree && self.near_factor.is_some() && linear {
            self.heavy.gather(cl, None, |c| cl.roi[c as usize] < h);
        }
        // The near field's plan (the clusters due, the perturbers' grid) needs only
        // positions: on a pool worker it is made beside the walk, whose tree build runs on one
        // thread (a join there costs no hand-off).
        let wants_near = linear && self.near_on();
        let (plan_of, mut plan) = (near_plan_maker!(self), None);
        let f = if one_tree {
            let r2 = linear.then_some(&self.radius2[..]);
            self.light.gather(cl, r2, |_| true);
            let (lb, lt) = self.light.split(linear);
            let gravity = &mut self.gravity;
            let walk = || gravity.accelerations_tidal(lb.0, lb.1, lt);
            if wants_near && rayon::current_thread_index().is_some() {
                let (f, p) = rayon::join(walk, || plan_of.make());
                plan = Some(p);
                f?
            } else {
                walk()?
            }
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
        if !one_tree {
            self.heavy
                .scatter(&mut self.acc, linear.then_some((tidal, conc)));
        }
        (self.last, self.interactions) = record(self.last, f);
        let t = Instant::now();
        if wants_near && plan.is_none() {
            plan = Some(near_plan_maker!(self).make());
        }
        self.near_field(plan);
        self.last.near_ms = ms(t);
        self.interactions += self.near.pairs;
        self.stale = false;
        Ok(())
    }

    /// Is the near field on ([`crate::system::near_field`])?
    fn near_on(&self) -> bool {
        self.linear() && self.near_factor.is_some() && self.heavy_rois > 0
    }

    /// The near field of the clusters as they are now, against the heavy band gathered by
    /// [`SlodNbody::forces`], over `plan` (`None` when no cluster has members to carry, and
    /// the heavy band was not gathered).
    fn near_field(&mut self, plan: Option<Plan>) {
        let (Some(plan), Some(factor)) = (plan, self.near_factor) else {
            self.near = NearField::default();
            return;
        };
        let maker = near_plan_maker!(self);
        let (sources, due, cadence) = (maker.sources(), maker.due(), maker.cadence());
        let eps = self.gravity.softening();
        // Under the bypass only the light band's clusters went unfelt by the heavy bodies.
        let (bypass, roi, heavy) = (self.bypass, &self.clusters.roi, self.heavy_rois as u32);
        self.near.evaluate(
            plan,
            &self.clusters,
            &self.store,
            &self.radius2,
            &sources,
            eps * eps,
            factor,
            crate::system::near_field::NEAR_EXACT.min(factor),
            |c| bypass && roi[c as usize] >= heavy,
            due,
            cadence,
            &mut self.acc,
        );
        if self.near_due.len() < self.clusters.slots() {
            self.near_due.resize(self.clusters.slots(), (0, 0));
        }
        for &(c, next) in &self.near.next {
            self.near_due[c as usize] = (next, cadence.step);
        }
    }

    /// Member–perturber pairs of the last force evaluation (0 without the near field).
    pub fn near_pairs(&self) -> u64 {
        self.near.pairs
    }

    /// The linear model's split rules: halves every cluster whose members now span more than
    /// twice its ROI's breadth, or whose last tidal concentration passed
    /// [`rules::CONCENTRATION_MAX`] (a source inside it). Returns the splits.
    /// The radii are measured here once a step and kept for the forces' tidal smoothing.
    fn split_overstretched(&mut self) -> usize {
        let near = self.near_on();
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
            if !near && conc.get(i).is_some_and(|&k| k > rules::CONCENTRATION_MAX) {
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

    /// How many ROIs, from the first, hold the heavy band (0: no mass partition).
    pub fn heavy_rois(&self) -> usize {
        self.heavy_rois
    }

    /// The SLOD-tree, read-only.
    pub fn tree(&self) -> &SlodTree {
        &self.tree
    }

    /// The clusters, read-only.
    pub fn cluster_set(&self) -> &Clusters {
        &self.clusters
    }

    /// Clusters halved by the extent rule in the last step (linear model).
    pub fn splits(&self) -> usize {
        self.splits
    }

    /// Tidal tensors of the live clusters, by slot (linear model; empty under the rigid one).
    /// A single body's is zero: the walk takes the plain kernel for it
    /// ([`crate::dynamics::gravity::TidalOut::wanted`]).
    pub fn cluster_tidal_tensors(&self) -> &[Vec<f64>; TIDAL] {
        &self.tidal
    }

    /// Reads a simulation written by [`Simulation::save`](crate::system::Simulation::save)
    /// (which keeps everything but the solver's arenas and the gathered bands, made afresh) and
    /// checks its bookkeeping.
    #[cfg(feature = "snapshot")]
    pub fn load(r: impl std::io::Read) -> Result<Self> {
        let sim: Self = crate::snapshot::read(r, crate::snapshot::EngineKind::NbodySlod)?;
        sim.check_invariants()?;
        Ok(sim)
    }

    /// [`Self::load`], refusing a snapshot made from another scene than `scene`
    /// ([`crate::snapshot::SnapshotError::WrongScene`], from the header's scene digest, before
    /// anything is decoded): what a program that names a scene and a snapshot together calls.
    #[cfg(feature = "snapshot")]
    pub fn load_for(r: impl std::io::Read, scene: &NbodyScene) -> Result<Self> {
        let digest = Some(crate::snapshot::digest(scene));
        let sim: Self =
            crate::snapshot::read_for(r, crate::snapshot::EngineKind::NbodySlod, digest)?;
        sim.check_invariants()?;
        Ok(sim)
    }

    /// Checks the bookkeeping (see [`check_bookkeeping`]).
    pub fn check_invariants(&self) -> Result<()> {
        check_bookkeeping(&self.store, &self.clusters, &self.tree, &[])
    }

    /// (cluster, store slot) of every live body in id order, the baseline's order. While none
    /// was killed the ids are `0..n` and each lands at its own index (O(n)); after a kill they
    /// are sorted.
    fn slots_by_id(&self) -> Vec<(u32, u32)> {
        let (cl, store) = (&self.clusters, &self.store);
        let live = (0..cl.slots() as u32).filter(|&c| cl.alive[c as usize]);
        if store.len() as u64 == store.next_raw() {
            let mut by_id = vec![(NONE, NONE); store.len()];
            for c in live {
                for s in cl.members(c) {
                    by_id[store.id[s] as usize] = (c, s as u32);
                }
            }
            return by_id;
        }
        let mut held: Vec<(u64, u32, u32)> = live
            .flat_map(|c| cl.members(c).map(move |s| (store.id[s], c, s as u32)))
            .collect();
        held.sort_unstable_by_key(|h| h.0);
        held.into_iter().map(|(_, c, s)| (c, s)).collect()
    }

    /// Absolute `f64` states of the bodies at `slots` (through Φ under the linear model).
    fn member_states(&self, slots: &[(u32, u32)]) -> Vec<([f64; 3], [f64; 3])> {
        let (cl, store) = (&self.clusters, &self.store);
        slots
            .par_iter()
            .map(|&(c, s)| cl.member_state(store, c, s as usize))
            .collect()
    }

    /// Positions (`half` 0) or velocities (1) of every live body in id order, in `f32`.
    fn axes_f32(&self, half: usize, slots: &[(u32, u32)], out: &mut [Vec<f32>; 3]) {
        let st = self.member_states(slots);
        for (a, o) in out.iter_mut().enumerate() {
            o.clear();
            o.extend(st.iter().map(|s| [s.0, s.1][half][a] as f32));
        }
    }

    /// The accelerations (and under the linear model the tidal tensors and radii) of every
    /// live cluster, again after a set or kill changed clusters.
    fn refresh(&mut self) -> Result<()> {
        self.clusters.compact(&mut self.store);
        if self.linear() {
            self.measure_radii(|_| true);
        }
        // Every cluster's near field again: the evaluation this replaces was the one whose
        // impulses the next step's first kick gives.
        self.near_due.clear();
        self.forces()
    }

    /// The Plummer softening length ε of its gravity.
    pub fn softening(&self) -> f64 {
        self.gravity.softening()
    }

    /// Accelerations of the live clusters, by slot (for tests of the mass partition).
    pub fn cluster_accelerations(&self) -> &[Vec<f64>; 3] {
        &self.acc
    }
}

#[cfg(test)]
mod tests {
    use super::SlodNbody;
    use crate::dynamics::gravity::{BarnesHut, Gravity};
    use crate::motion::MotionModel;
    use crate::scene::galaxy::{galaxy, GalaxyConfig};
    use crate::system::Simulation;

    /// On a cadence the clusters take turns: a step evaluates a fraction of them, and no
    /// cluster that stays a target waits longer than the cadence allows.
    #[test]
    fn clusters_take_turns_on_the_near_field_cadence_and_none_waits_past_it() {
        let scene = galaxy(&GalaxyConfig {
            stars: 2_000,
            max_cluster: 16,
            model: MotionModel::Linear,
            ..Default::default()
        })
        .expect("a galaxy");
        let every = scene.near_every;
        assert_eq!(every, 8, "the galaxy's default cadence at dt = 0.01");
        let bh = Gravity::BarnesHut(BarnesHut::new(0.5, scene.softening).expect("theta"));
        let mut sim = SlodNbody::new(&scene, bh).expect("an engine");
        let mut last: Vec<Option<u64>> = Vec::new();
        let (mut evaluated, mut targets) = (0usize, 0usize);
        for _ in 0..80 {
            sim.advance().expect("a step");
            let step = sim.steps;
            last.resize(sim.clusters.slots(), None);
            for &(c, next) in &sim.near.next {
                assert!(
                    next > step && next <= step + u64::from(every),
                    "slot {c}: {next}"
                );
                last[c as usize] = Some(step);
            }
            evaluated += sim.near.next.len();
            for (c, seen) in last.iter_mut().enumerate() {
                let target = sim.clusters.alive[c]
                    && sim.clusters.size(c as u32) >= 2
                    && sim.radius2.get(c).is_some_and(|&r| r > 0.0);
                if !target {
                    *seen = None;
                    continue;
                }
                targets += 1;
                if let Some(at) = *seen {
                    assert!(
                        step - at < u64::from(every),
                        "slot {c} last evaluated at {at}, now {step}"
                    );
                }
            }
        }
        // Turns: about one in four to eight a step (a cluster near a perturber every step).
        eprintln!("near-field cadence: {evaluated} evaluations for {targets} cluster-steps");
        assert!(evaluated > 0, "the near field ran");
        assert!(
            (evaluated as f64) < 0.6 * targets as f64,
            "{evaluated} evaluations for {targets} cluster-steps"
        );
    }
}
