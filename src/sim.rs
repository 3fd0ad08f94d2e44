//! The SLOD engine for field systems: store, clusters and SLOD-tree stepped together.
//!
//! One step (DESIGN "one step, as data flows"): spawn (emitters → master node), dynamics (one
//! kernel call per cluster centre, parallel), cull (deaths by lifetime or floor, found per
//! cluster from its death bound and offset box, so untouched clusters cost two compares),
//! relocate (§4.3). Extraction of absolute positions is on demand.

use crate::cluster::Clusters;
use crate::dynamics::{field::FieldForces, par_chunks6, CHUNK};
use crate::emitter::Emitter;
use crate::error::Result;
use crate::scene::Scene;
use crate::store::{ParticleInit, ParticleStore, NONE};
use crate::tree::SlodTree;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Instant;

/// Wall time of one step's phases, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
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

/// What every field simulation offers the program, the benchmarks and the metrics.
pub trait FieldSim {
    /// Advances one fixed step.
    fn step(&mut self);
    /// Simulated time.
    fn time(&self) -> f64;
    /// The particle store (for ids and masses).
    fn store(&self) -> &ParticleStore;
    /// Simulated bodies: clusters, or particles without SLOD.
    fn bodies(&self) -> usize;
    /// The last step's phase timings.
    fn timings(&self) -> StepTimings;
    /// Absolute positions of all live particles, in store order, into `out` (resized).
    fn extract_positions(&self, out: &mut [Vec<f32>; 3]);
}

pub(crate) fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// The SLOD engine.
#[derive(Debug, Clone)]
pub struct SlodSim {
    /// Particles (offsets from their clusters' frames).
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
    /// The last step's timings.
    pub last: StepTimings,
    /// When `Some`, the paper's eager scheme runs alongside: Δp and Δv of every cluster applied
    /// to every member each step, keyed by particle id (tests compare it with lazy deltas).
    pub eager: Option<BTreeMap<u64, [f64; 6]>>,
    batch: Vec<ParticleInit>,
}

impl SlodSim {
    /// The engine for a scene.
    pub fn new(scene: &Scene) -> Result<Self> {
        scene.forces.validate()?;
        Ok(Self {
            store: ParticleStore::new(),
            clusters: Clusters::new(),
            tree: SlodTree::new(scene.rois.clone())?,
            forces: scene.forces,
            emitters: scene.emitters.clone(),
            floor: scene.floor,
            time: 0.0,
            dt: scene.dt,
            steps: 0,
            topdown_every: scene.topdown_every.max(1),
            last: StepTimings::default(),
            eager: None,
            batch: Vec::new(),
        })
    }

    /// Spawns one checked particle; returns its id.
    pub fn spawn(&mut self, p: &ParticleInit) -> Result<u64> {
        let i = self.store.spawn(p)?;
        Ok(self.insert(i))
    }

    fn insert(&mut self, i: usize) -> u64 {
        let id = self.store.id[i];
        if let Some(e) = self.eager.as_mut() {
            let (p, v) = (self.store.stored_pos(i), self.store.stored_vel(i));
            e.insert(id, [p.x, p.y, p.z, v.x, v.y, v.z].map(f64::from));
        }
        self.tree
            .insert_particle(&mut self.clusters, &mut self.store, i as u32);
        id
    }

    /// Kills the particle at store index `i` (bookkeeping as for deaths in a step).
    pub fn kill(&mut self, i: usize) {
        let c = self.store.owner[i];
        let slot = self.store.slot[i] as usize;
        let empty = self.clusters.take_member(&mut self.store, c, slot);
        self.remove_unowned(i);
        if empty {
            self.tree.remove_empty(&mut self.clusters, c);
        }
    }

    /// Swap-removes an unowned particle from the store and patches the one it moved.
    fn remove_unowned(&mut self, i: usize) {
        if let Some(e) = self.eager.as_mut() {
            e.remove(&self.store.id[i]);
        }
        if self.store.swap_remove(i).is_some() {
            let (o, s) = (self.store.owner[i], self.store.slot[i]);
            if o != NONE {
                self.clusters.members[o as usize][s as usize] = i as u32;
            }
        }
    }

    fn cull(&mut self) {
        let t = self.time as f32;
        let floor = self.floor.unwrap_or(f32::NEG_INFINITY);
        for c in 0..self.clusters.slots() as u32 {
            let ci = c as usize;
            if !self.clusters.alive[ci] {
                continue;
            }
            let fy = self.clusters.frame(c)[1];
            // Two compares decide for the whole cluster; only clusters that may hold a dead
            // member are scanned.
            if self.clusters.min_death[ci] > t
                && (fy + f64::from(self.clusters.off_lo[ci][1])) >= f64::from(floor)
            {
                continue;
            }
            let mut empty = false;
            for k in (0..self.clusters.members[ci].len()).rev() {
                let p = self.clusters.members[ci][k] as usize;
                let y = fy + f64::from(self.store.pos[1][p]);
                if self.store.death[p] <= t || y < f64::from(floor) {
                    empty = self.clusters.take_member(&mut self.store, c, k);
                    self.remove_unowned(p);
                }
            }
            if empty {
                self.tree.remove_empty(&mut self.clusters, c);
            } else {
                self.clusters.recentre(&self.store, c);
            }
        }
    }

    fn dynamics(&mut self) {
        let kernel = self.forces.kernel::<f64>();
        let shape = self.forces.shape();
        let dt = f64::from(self.dt);
        let old = self.eager.as_ref().map(|_| self.clusters.clone());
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
                for &p in &old.members[c] {
                    let s = eager
                        .get_mut(&self.store.id[p as usize])
                        .expect("every member has an eager state");
                    for a in 0..6 {
                        s[a] += d[a];
                    }
                }
            }
        }
    }

    /// Absolute velocities of all live particles, in store order.
    pub fn extract_velocities(&self, out: &mut [Vec<f32>; 3]) {
        self.extract(out, 3);
    }

    fn extract(&self, out: &mut [Vec<f32>; 3], base: usize) {
        extract_into(&self.store, &self.clusters, base, out);
    }

    /// Checks the bookkeeping (see [`check_bookkeeping`]).
    pub fn check_invariants(&self) -> std::result::Result<(), String> {
        check_bookkeeping(&self.store, &self.clusters, &self.tree)
    }
}

/// Checks the bookkeeping: every live particle in exactly one live cluster at the slot it
/// records, every live cluster in exactly one leaf, which is a leaf of its ROI, and cluster
/// masses equal their members' sums.
pub fn check_bookkeeping(
    store: &ParticleStore,
    cl: &Clusters,
    tree: &SlodTree,
) -> std::result::Result<(), String> {
    {
        let mut seen = vec![0u32; store.len()];
        let mut live = 0;
        for c in 0..cl.slots() {
            if !cl.alive[c] {
                if !cl.members[c].is_empty() {
                    return Err(format!("free cluster {c} has members"));
                }
                continue;
            }
            live += 1;
            if cl.members[c].is_empty() {
                return Err(format!("live cluster {c} is empty"));
            }
            let mut m = 0.0;
            for (k, &p) in cl.members[c].iter().enumerate() {
                let p = p as usize;
                if p >= store.len() {
                    return Err(format!("cluster {c} names particle {p} past the store"));
                }
                seen[p] += 1;
                if store.owner[p] as usize != c || store.slot[p] as usize != k {
                    return Err(format!(
                        "particle {p} records owner {} slot {}, is in {c} at {k}",
                        store.owner[p], store.slot[p]
                    ));
                }
                m += f64::from(store.mass[p]);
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
        if let Some(p) = seen.iter().position(|&k| k != 1) {
            return Err(format!("particle {p} is in {} clusters", seen[p]));
        }
        Ok(())
    }
}

impl FieldSim for SlodSim {
    fn step(&mut self) {
        let t0 = Instant::now();
        let mut batch = std::mem::take(&mut self.batch);
        batch.clear();
        for e in &mut self.emitters {
            e.emit(self.time, self.dt, &mut batch);
        }
        for p in &batch {
            let i = self.store.push_unchecked(p);
            self.insert(i);
        }
        self.batch = batch;
        self.last.spawn_ms = ms(t0);
        let t1 = Instant::now();
        self.dynamics();
        self.time += f64::from(self.dt);
        self.steps += 1;
        self.last.dynamics_ms = ms(t1);
        let t2 = Instant::now();
        self.cull();
        self.last.cull_ms = ms(t2);
        let t3 = Instant::now();
        let top_down = self.steps.is_multiple_of(u64::from(self.topdown_every));
        self.tree
            .relocate_all(&mut self.clusters, &mut self.store, top_down);
        self.last.relocation_ms = ms(t3);
    }

    fn time(&self) -> f64 {
        self.time
    }

    fn store(&self) -> &ParticleStore {
        &self.store
    }

    fn bodies(&self) -> usize {
        self.clusters.live()
    }

    fn timings(&self) -> StepTimings {
        self.last
    }

    fn extract_positions(&self, out: &mut [Vec<f32>; 3]) {
        self.extract(out, 0);
    }
}

/// Absolute positions (`base` 0) or velocities (`base` 3) of every particle of `store`, in
/// store order, from the clusters' frames and the stored offsets.
pub(crate) fn extract_into(
    store: &ParticleStore,
    clusters: &Clusters,
    base: usize,
    out: &mut [Vec<f32>; 3],
) {
    let n = store.len();
    // One f32 frame per cluster first (O(clusters)), then one streaming pass over the
    // particles: a gather of the frame and an add, in parallel chunks.
    let frames: Vec<[f32; 3]> = (0..clusters.slots() as u32)
        .map(|c| {
            let f = clusters.frame(c);
            [f[base] as f32, f[base + 1] as f32, f[base + 2] as f32]
        })
        .collect();
    let src = if base == 0 { &store.pos } else { &store.vel };
    for (a, o) in out.iter_mut().enumerate() {
        o.resize(n, 0.0);
        o.par_chunks_mut(CHUNK).enumerate().for_each(|(k, chunk)| {
            let start = k * CHUNK;
            let owner = &store.owner[start..start + chunk.len()];
            let off = &src[a][start..start + chunk.len()];
            for ((x, &c), &d) in chunk.iter_mut().zip(owner).zip(off) {
                *x = frames[c as usize][a] + d;
            }
        });
    }
}
