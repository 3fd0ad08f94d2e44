//! What a field comparison measures of its runs beyond the common rows: popping in the
//! image (Chenney and Forsyth's consistency, for the camera rows of §4), each phase's cost
//! per item, the density error near each collider (§5.1), and the streaks a turbulent
//! scene's snapshots draw.

use crate::collider::Collider;
use crate::compare::{jump_px, mapped};
use crate::metrics::density_error;
use crate::report::Row;
use crate::store::ParticleId;
use crate::system::{Particles, Simulation, StepTimings};
use crate::view::CameraPath;

/// How wide the band around a collider is whose particles
/// [`ColliderError`](crate::report::ColliderError) compares, m.
const COLLIDER_BAND: f32 = 0.3;

/// Density error (as [`density_error`]) of the particles within [`COLLIDER_BAND`] of `k`'s
/// surface, over its box grown by the band.
pub(super) fn near_collider_density_error(
    reference: &Particles,
    test: &Particles,
    k: &Collider,
) -> f64 {
    let near = |p: &Particles| {
        mapped(p, |x| {
            (k.distance(x) < COLLIDER_BAND).then_some(x.to_array())
        })
    };
    let b = k.bounds();
    let band = glam::Vec3::splat(COLLIDER_BAND);
    let view = crate::roi::Aabb::new(b.min - band, b.max + band);
    density_error(near(reference).snapshot(), near(test).snapshot(), &view)
}

/// Popping (Chenney and Forsyth's consistency): the largest second difference of a particle's
/// position in the image over three frames, in pixels of a 1080-line view. Smooth motion
/// (gravity, drag, the orbiting camera) gives a small one; a split or merge changes a
/// particle's velocity at once and shows as a spike. The no-SLOD row gives the scene's own
/// level.
pub(super) struct Popping {
    path: CameraPath,
    last: std::collections::HashMap<ParticleId, ([f32; 2], Option<[f32; 2]>)>,
    snap: Particles,
    pub(super) max_px: f64,
}

impl Popping {
    pub(super) fn new(path: CameraPath) -> Self {
        Self {
            path,
            last: Default::default(),
            snap: Particles::default(),
            max_px: 0.0,
        }
    }

    pub(super) fn observe(&mut self, sim: &dyn Simulation<Timings = StepTimings>) {
        let cam = self.path.at(sim.time());
        sim.snapshot(&mut self.snap);
        let mut next = std::collections::HashMap::with_capacity(self.snap.len());
        for i in 0..self.snap.len() {
            let p = glam::Vec3::new(
                self.snap.pos[0][i],
                self.snap.pos[1][i],
                self.snap.pos[2][i],
            );
            let Some(s) = cam.project_visible(p) else {
                continue;
            };
            let id = self.snap.id[i];
            let before = self.last.get(&id).copied();
            if let Some((s1, Some(s2))) = before {
                self.max_px = self.max_px.max(jump_px(s, s1, s2));
            }
            next.insert(id, (s, before.map(|b| b.0)));
        }
        self.last = next;
    }
}

/// A field run's per-item costs over its measured steps: each phase's time and count summed,
/// so that a row's cost per item is the phase's total time over its total count (the mean
/// over the run, weighted by the items), and the most particles inside a collider in a frame.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct ItemCosts {
    spawn_ms: f64,
    births: u64,
    cull_ms: f64,
    deaths: u64,
    relocation_ms: f64,
    relocations: u64,
    dynamics_ms: f64,
    bodies: u64,
    extract_ms: f64,
    particles: u64,
    penetrations: u64,
}

impl ItemCosts {
    /// Adds the step `sim` just took, whose extraction took `extract_ms` and gave `out`.
    pub(super) fn add(
        &mut self,
        sim: &dyn Simulation<Timings = StepTimings>,
        extract_ms: f64,
        out: &[Vec<f32>; 3],
        colliders: &[Collider],
    ) {
        let (t, n) = (sim.timings(), sim.counts());
        self.spawn_ms += t.spawn_ms;
        self.births += n.births;
        self.cull_ms += t.cull_ms;
        self.deaths += n.deaths;
        self.relocation_ms += t.relocation_ms;
        self.relocations += n.relocations;
        self.dynamics_ms += t.dynamics_ms;
        self.bodies += n.bodies;
        self.extract_ms += extract_ms;
        self.particles += out[0].len() as u64;
        let inside = crate::collider::penetrations(colliders, out) as u64;
        self.penetrations = self.penetrations.max(inside);
    }

    /// Sets `r`'s per-item costs (`None` where a count is zero), and its penetrations where
    /// the scene has colliders.
    pub(super) fn set(&self, r: &mut Row, colliders: bool) {
        let per = |ms: f64, n: u64| (n > 0).then(|| ms * 1e6 / n as f64);
        r.ns_per_birth = per(self.spawn_ms, self.births);
        r.ns_per_death = per(self.cull_ms, self.deaths);
        r.ns_per_relocation = per(self.relocation_ms, self.relocations);
        r.ns_per_cluster_step = per(self.dynamics_ms, self.bodies);
        r.extract_ns_per_particle = per(self.extract_ms, self.particles);
        r.penetrations = colliders.then_some(self.penetrations);
    }
}

/// Most streaks a snapshot panel draws (every n-th particle's above it, so the picture stays
/// legible and quick to draw).
const STREAKS_MAX: usize = 60_000;

/// Positions `earlier` (matched by id) for the particles of `now`, in `now`'s order; NaN for
/// particles born since.
pub(super) fn trail_of(now: &Particles, earlier: &Particles) -> [Vec<f32>; 2] {
    let at: std::collections::HashMap<ParticleId, (f32, f32)> = (0..earlier.len())
        .map(|i| (earlier.id[i], (earlier.pos[0][i], earlier.pos[1][i])))
        .collect();
    let every = now.len().div_ceil(STREAKS_MAX).max(1);
    let mut out = [Vec::with_capacity(now.len()), Vec::with_capacity(now.len())];
    for i in 0..now.len() {
        let p = at
            .get(&now.id[i])
            .filter(|_| i % every == 0)
            .copied()
            .unwrap_or((f32::NAN, f32::NAN));
        out[0].push(p.0);
        out[1].push(p.1);
    }
    out
}
