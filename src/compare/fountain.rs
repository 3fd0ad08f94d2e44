//! `slod compare fountain|cones`: the field scenes' comparison, with rows under a governor
//! (§5.2, Fig. 8) and rows whose view ROIs follow a camera (§4).

use super::*;
use crate::collider::Collider;
use crate::governor::{FrameCost, Governor, Policy};
use crate::metrics::position_error;
use crate::motion::SplitRule;
use crate::prelude::*;
use crate::report::{ColliderError, FrameSeries, GovernedSeries, PAPER_FOUNTAIN};
use crate::scene::cones::ConesConfig;
use crate::view::CameraPath;

/// The view ROIs' parameters: the background's size over `div` (at least 1), with the breadth
/// (and grid cell, and tolerance) shrunk by the same factor's square root.
pub(super) fn view_params(
    bg: &crate::roi::RoiParams,
    k: u32,
    div: u32,
) -> crate::Result<crate::roi::RoiParams> {
    let shrink = (div as f32).sqrt();
    let p = crate::roi::RoiParams {
        max_cluster: (k / div).max(1),
        max_breadth: bg.max_breadth / shrink,
        cell_size: bg.cell_size / shrink,
        tolerance: bg.tolerance / shrink,
        ..*bg
    };
    p.validate()?;
    Ok(p)
}

/// How wide the band around a collider is whose particles [`ColliderError`] compares, m.
const COLLIDER_BAND: f32 = 0.3;

/// Density error (as [`density_error`]) of the particles within [`COLLIDER_BAND`] of `k`'s
/// surface, over its box grown by the band.
fn near_collider_density_error(reference: &Particles, test: &Particles, k: &Collider) -> f64 {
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

/// A fountain run of a comparison: a plain sim, or a SLOD sim under a governor or a camera.
enum FountainRun {
    Plain(FieldBox),
    Governed(Box<GovernedRun>),
    View(Box<ViewRun>),
}

/// A SLOD sim, the governor holding its budget, the ROI parameters it started from, and the
/// background size after each step.
struct GovernedRun {
    sim: SlodSim,
    governor: Governor,
    base: Vec<crate::roi::RoiParams>,
    max_cluster: Vec<u32>,
}

impl FountainRun {
    fn sim(&self) -> &dyn Simulation<Timings = StepTimings> {
        match self {
            FountainRun::Plain(s) => s.as_ref(),
            FountainRun::Governed(g) => &g.sim,
            FountainRun::View(v) => &v.sim,
        }
    }

    fn step(&mut self) -> Result<()> {
        match self {
            FountainRun::Plain(s) => s.advance()?,
            FountainRun::Governed(g) => {
                g.sim.advance()?;
                let (tm, n) = (g.sim.timings(), g.sim.counts());
                let settings = g.governor.observe(&FrameCost::of_step(&tm, &n));
                g.sim.apply_governor(&g.base, &settings)?;
                g.max_cluster
                    .push(settings.max_cluster.last().copied().unwrap_or(0));
            }
            FountainRun::View(v) => {
                // The view ROIs follow the camera, then the step.
                let cam = v.path.at(v.sim.time());
                v.sim.set_camera(v.first, &cam)?;
                v.sim.advance()?;
            }
        }
        Ok(())
    }
}

/// A SLOD sim whose ROIs `first` and `first + 1` follow a camera along `path`.
struct ViewRun {
    sim: SlodSim,
    path: CameraPath,
    first: usize,
}

/// Popping (Chenney and Forsyth's consistency): the largest second difference of a particle's
/// position in the image over three frames, in pixels of a 1080-line view. Smooth motion
/// (gravity, drag, the orbiting camera) gives a small one; a split or merge changes a
/// particle's velocity at once and shows as a spike. The no-SLOD row gives the scene's own
/// level.
struct Popping {
    path: CameraPath,
    last: std::collections::HashMap<ParticleId, ([f32; 2], Option<[f32; 2]>)>,
    snap: Particles,
    max_px: f64,
}

impl Popping {
    fn new(path: CameraPath) -> Self {
        Self {
            path,
            last: Default::default(),
            snap: Particles::default(),
            max_px: 0.0,
        }
    }

    fn observe(&mut self, sim: &dyn Simulation<Timings = StepTimings>) {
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
struct ItemCosts {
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
    fn add(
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
    fn set(&self, r: &mut Row, colliders: bool) {
        let per = |ms: f64, n: u64| (n > 0).then(|| ms * 1e6 / n as f64);
        r.ns_per_birth = per(self.spawn_ms, self.births);
        r.ns_per_death = per(self.cull_ms, self.deaths);
        r.ns_per_relocation = per(self.relocation_ms, self.relocations);
        r.ns_per_cluster_step = per(self.dynamics_ms, self.bodies);
        r.extract_ns_per_particle = per(self.extract_ms, self.particles);
        r.penetrations = colliders.then_some(self.penetrations);
    }
}

/// The governor policies a `--budget-ms` comparison runs, in report order.
const POLICIES: [Policy; 2] = [Policy::Model, Policy::Paper];

/// Largest background cluster size a comparison's governors may set.
const GOVERNED_MAX_CLUSTER: u32 = 512;

/// `slod compare fountain` (or, with `cones`, `slod compare cones`, whose rows also carry each
/// collider's density error); with `budget_ms`, governed rows too (one per motion model and
/// policy, starting at the first size), and Fig. 8's picture.
#[allow(clippy::too_many_arguments)]
pub fn fountain(
    cones: bool,
    sizes: &[u32],
    seconds: f64,
    scale: Scale,
    seed: u64,
    split_rule: SplitRule,
    budget_ms: Option<f64>,
    camera: Option<CameraPath>,
    dir: &Path,
) -> Result<Report> {
    let cfg = move |k: u32, model: MotionModel| FountainConfig {
        scale,
        seed,
        max_cluster: k,
        model,
        split_rule,
        ..FountainConfig::default()
    };
    let build = move |k: u32, model: MotionModel| -> crate::Result<crate::scene::Scene> {
        if cones {
            let d = ConesConfig::default();
            crate::scene::cones::cones(&ConesConfig {
                seed,
                max_cluster: k,
                model,
                rate: match scale {
                    Scale::Paper => d.rate,
                    Scale::Large => 60.0 * d.rate,
                },
                ..d
            })
        } else {
            crate::scene::fountain::fountain(&cfg(k, model))
        }
    };
    let source = FieldSource {
        framing: if cones {
            super::scenes::cones_framing()
        } else {
            super::scenes::fountain_framing()
        },
        build: Box::new(build),
    };
    field_from(&source, sizes, seconds, budget_ms, camera, dir)
}

/// `slod compare storm`: the storm (snow in turbulent wind, issue 19) at `scale`, every
/// setting side by side as [`fountain()`] runs them; the snapshots draw each particle's
/// streak over its last [`STREAK_STEPS`] steps, which shows the gusts.
#[allow(clippy::too_many_arguments)]
pub fn storm(
    sizes: &[u32],
    seconds: f64,
    scale: Scale,
    seed: u64,
    split_rule: SplitRule,
    budget_ms: Option<f64>,
    camera: Option<CameraPath>,
    dir: &Path,
) -> Result<Report> {
    let build = move |k: u32, model: MotionModel| {
        crate::scene::storm::storm(&crate::scene::storm::StormConfig {
            scale,
            seed,
            max_cluster: k,
            model,
            split_rule,
            ..Default::default()
        })
    };
    let source = FieldSource {
        framing: super::scenes::storm_framing(),
        build: Box::new(build),
    };
    field_from(&source, sizes, seconds, budget_ms, camera, dir)
}

/// Steps over which the snapshots of a scene with a turbulent wind draw each particle's streak
/// (0.75 s at 60 steps a second).
pub const STREAK_STEPS: usize = 45;

/// Most streaks a snapshot panel draws (every n-th particle's above it, so the picture stays
/// legible and quick to draw).
const STREAKS_MAX: usize = 60_000;

/// Positions `earlier` (matched by id) for the particles of `now`, in `now`'s order; NaN for
/// particles born since.
fn trail_of(now: &Particles, earlier: &Particles) -> [Vec<f32>; 2] {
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

/// Where a field comparison's scenes come from: its framing, and the scene at a maximum
/// cluster size under a motion model.
pub struct FieldSource<'a> {
    /// Name and picture box.
    pub framing: super::scenes::Framing,
    /// The scene at size `k` under `model`.
    #[allow(clippy::type_complexity)]
    pub build: Box<dyn Fn(u32, MotionModel) -> Result<Scene> + 'a>,
}

impl FieldSource<'_> {
    /// A written-down scene (a scene file's): at size `k` the background ROI takes `k`, every
    /// other ROI the smaller of its own size and `k` (as the built-in scenes cap their emitter
    /// ROIs), and `model` replaces the file's motion model.
    pub fn of_scene(scene: Scene, framing: super::scenes::Framing) -> FieldSource<'static> {
        FieldSource {
            framing,
            build: Box::new(move |k, model| {
                let mut s = scene.clone();
                s.model = model;
                let last = s.rois.len().saturating_sub(1);
                for (r, roi) in s.rois.iter_mut().enumerate() {
                    let own = roi.params.max_cluster;
                    roi.params.max_cluster = if r == last { k } else { own.min(k) };
                    roi.params.validate()?;
                }
                Ok(s)
            }),
        }
    }
}

/// The SLOD engine with `auto` mode off: a fixed-size row measures what its size costs, and
/// a governed one sets the sizes itself.
fn fixed(scene: &Scene) -> Result<SlodSim> {
    let mut sim = SlodSim::new(scene)?;
    sim.set_auto(false);
    Ok(sim)
}

/// [`fountain()`] for any source of scenes (a scene file, say).
pub fn field_from(
    source: &FieldSource,
    sizes: &[u32],
    seconds: f64,
    budget_ms: Option<f64>,
    camera: Option<CameraPath>,
    dir: &Path,
) -> Result<Report> {
    let build = &source.build;
    let base = build(1, MotionModel::Rigid)?;
    let framing = source.framing;
    let mut sims: Vec<(Row, FountainRun)> = Vec::new();
    let blank = |m: &str, k| row(m, k, None, &Times::default());
    let plain = |s: FieldBox| FountainRun::Plain(s);
    sims.push((
        blank("no-slod", None),
        plain(Box::new(BaselineSim::new(&base)?)),
    ));
    for model in MODELS {
        for &k in sizes {
            let scene = build(k, model)?;
            let mut r = blank("slod", Some(k));
            r.model = Some(model.to_string());
            sims.push((r, plain(Box::new(fixed(&scene)?))));
        }
    }
    // `auto` mode (on by default) at the largest size: it clusters only where it measured
    // that clustering pays (crate::system::auto).
    if let Some(&k) = sizes.iter().max() {
        for model in MODELS {
            let mut r = blank("slod-auto", Some(k));
            r.model = Some(model.to_string());
            sims.push((r, plain(Box::new(SlodSim::new(&build(k, model)?)?))));
        }
    }
    for &k in sizes {
        // Every k-th particle with k times the mass: the emitters run at 1/k of the rate.
        let mut scene = base.clone();
        for e in &mut scene.emitters {
            e.rate /= k as f32;
            e.mass *= k as f32;
        }
        sims.push((
            blank("subsample", Some(k)),
            plain(Box::new(BaselineSim::new(&scene)?)),
        ));
    }
    if let Some(path) = camera {
        for model in MODELS {
            for &k in sizes {
                let mut scene = build(k, model)?;
                let bg = scene.rois.last().expect("a background").params;
                let grid = scene.rois.last().expect("a background").region.grid_box();
                let fine = view_params(&bg, k, 8)?;
                let medium = view_params(&bg, k, 2)?;
                let first = scene.rois.len() - 1;
                let [c, o] = path.at(0.0).rois(grid, fine, medium)?;
                scene.rois.insert(first, o);
                scene.rois.insert(first, c);
                let mut r = blank("slod-view", Some(k));
                r.model = Some(model.to_string());
                sims.push((
                    r,
                    FountainRun::View(Box::new(ViewRun {
                        sim: fixed(&scene)?,
                        path,
                        first,
                    })),
                ));
            }
        }
    }
    let first_governed = sims.len();
    if let Some(b) = budget_ms {
        let k0 = sizes.first().copied().unwrap_or(8);
        for model in MODELS {
            for policy in POLICIES {
                let scene = build(k0, model)?;
                let sim = fixed(&scene)?;
                let base_params = (0..scene.rois.len())
                    .map(|r| sim.roi_params(r))
                    .collect::<crate::Result<Vec<_>>>()?;
                let start = base_params.iter().map(|p| p.max_cluster).collect();
                let governor = Governor::new(b, policy, start, GOVERNED_MAX_CLUSTER)?;
                let mut r = blank("slod-governed", None);
                r.model = Some(model.to_string());
                r.governor = Some(policy.to_string());
                r.budget_ms = Some(b);
                sims.push((
                    r,
                    FountainRun::Governed(Box::new(GovernedRun {
                        sim,
                        governor,
                        base: base_params,
                        max_cluster: Vec::new(),
                    })),
                ));
            }
        }
    }
    let steps = (seconds / f64::from(base.dt)).round().max(1.0) as usize;
    let n = sims.len();
    // Streaks (turbulent scenes): the pictured runs' particles STREAK_STEPS before the end.
    let pictured: Vec<usize> = shown(sizes)
        .map(|i| {
            let mut v = vec![0];
            v.extend((0..MODELS.len()).map(|m| 1 + m * sizes.len() + i));
            v.push(1 + MODELS.len() * sizes.len() + i);
            v
        })
        .unwrap_or_else(|| vec![0]);
    let streaks = base.forces.turbulence.is_some() && steps > STREAK_STEPS;
    let mut earlier: Vec<Option<Particles>> = (0..n).map(|_| None).collect();
    let mut popping: Vec<Option<Popping>> = (0..n).map(|_| camera.map(Popping::new)).collect();
    let mut costs = vec![ItemCosts::default(); n];
    let mut out = [Vec::new(), Vec::new(), Vec::new()];
    let times = lockstep(
        &mut sims,
        steps,
        framing.name,
        |_, _| true,
        |j, (_, run), t| {
            run.step()?;
            let sim = run.sim();
            if let Some(p) = popping[j].as_mut() {
                p.observe(sim);
            }
            t.record(sim, &mut out);
            if streaks && t.step.len() == steps - STREAK_STEPS && pictured.contains(&j) {
                let mut p = Particles::default();
                sim.snapshot(&mut p);
                earlier[j] = Some(p);
            }
            let extract_ms = t.extract.last().copied().unwrap_or(0.0);
            costs[j].add(sim, extract_ms, &out, &base.colliders);
            Ok(())
        },
    )?;
    let mut rows = Vec::with_capacity(n);
    let mut finals: Vec<Particles> = Vec::with_capacity(n);
    for (_, run) in &sims {
        let mut p = Particles::default();
        run.sim().snapshot(&mut p);
        finals.push(p);
    }
    let reference = finals[0].snapshot();
    for (j, (r0, _)) in sims.iter().enumerate() {
        let mut r = row(&r0.method, r0.max_cluster, None, &times[j]);
        r.model.clone_from(&r0.model);
        r.governor.clone_from(&r0.governor);
        r.budget_ms = r0.budget_ms;
        costs[j].set(&mut r, !base.colliders.is_empty());
        if let Some(b) = r0.budget_ms {
            // Frames as the governor saw them (the step's own clock), within 1.1 B.
            let after: Vec<f64> = times[j]
                .time
                .iter()
                .zip(&times[j].step)
                .filter(|(t, _)| **t > 1.0)
                .map(|(_, &s)| s)
                .collect();
            let within = after.iter().filter(|&&s| s <= 1.1 * b).count();
            r.within_budget = Some(within as f64 / after.len().max(1) as f64);
        }
        let test = finals[j].snapshot();
        // Subsampled runs hold other particles (other ids): no position error.
        if r.method != "subsample" {
            r.position_error = position_error(reference, test);
        }
        r.density_error = Some(density_error(reference, test, &framing.view));
        if let Some(path) = camera {
            let cam = path.at(times[j].time.last().copied().unwrap_or(0.0));
            r.density_error_in_view = Some(density_error_in_view(&finals[0], &finals[j], &cam));
            r.popping_px = popping[j].as_ref().map(|p| p.max_px);
        }
        if !base.colliders.is_empty() {
            r.collider_error = Some(
                base.colliders
                    .iter()
                    .map(|k| ColliderError {
                        collider: k.name.to_string(),
                        density_error: near_collider_density_error(&finals[0], &finals[j], k),
                    })
                    .collect(),
            );
        }
        r.paper_speedup = paper(&PAPER_FOUNTAIN, &r);
        rows.push(r);
    }
    set_speedups(&mut rows, 0);
    let frames = (0..=MODELS.len() * sizes.len())
        .map(|j| FrameSeries {
            label: rows[j].label(),
            time: times[j].time.clone(),
            step_ms: times[j].step.clone(),
        })
        .collect();
    let report = Report {
        scene: framing.name.to_string(),
        particles: finals[0].len(),
        reference: "no-slod".into(),
        speed_reference: "no-slod".into(),
        seconds,
        steps,
        frames,
        evolution: Vec::new(),
        governed: sims[first_governed..]
            .iter()
            .enumerate()
            .filter_map(|(i, (_, run))| match run {
                FountainRun::Governed(g) => Some(GovernedSeries {
                    label: rows[first_governed + i].label(),
                    budget_ms: g.governor.budget_ms(),
                    time: times[first_governed + i].time.clone(),
                    frame_ms: times[first_governed + i].step.clone(),
                    max_cluster: g.max_cluster.clone(),
                }),
                FountainRun::Plain(_) | FountainRun::View(_) => None,
            })
            .collect(),
        rows,
    };
    write_all(&report, dir, &PAPER_FOUNTAIN)?;
    if !report.governed.is_empty() {
        plot::governor_chart(
            &dir.join("governor.png"),
            &format!(
                "{}: frame time under a {:.3} ms budget, with and without SLOD (Fig. 8)",
                framing.name, report.governed[0].budget_ms
            ),
            &report.frames[0],
            &report.governed,
        )?;
    }
    plot::frame_time_chart(
        &dir.join("frame_time.png"),
        &format!(
            "{}: step time over simulated time, with and without SLOD (as Fig. 8)",
            framing.name
        ),
        "s",
        &report.frames,
    )?;
    let reference_panel = (
        format!("reference: no SLOD, {} particles", finals[0].len()),
        &finals[0].pos,
    );
    let shown_runs = shown(sizes).map(|i| {
        let runs = MODELS
            .iter()
            .enumerate()
            .map(|(m, model)| {
                let j = 1 + m * sizes.len() + i;
                let owners = Some(&finals[j].owner[..]);
                (
                    model.to_string(),
                    sims[j].1.sim().clusters(),
                    &finals[j].pos,
                    owners,
                )
            })
            .collect();
        (
            sizes[i],
            runs,
            &finals[1 + MODELS.len() * sizes.len() + i].pos,
        )
    });
    let mut panels = snapshot_panels(reference_panel, shown_runs, "particle");
    let trails: Vec<Option<[Vec<f32>; 2]>> = pictured
        .iter()
        .map(|&j| earlier[j].as_ref().map(|e| trail_of(&finals[j], e)))
        .collect();
    for (panel, trail) in panels.iter_mut().zip(&trails) {
        panel.trail = trail.as_ref().map(|[x, y]| (&x[..], &y[..]));
    }
    plot::snapshots(&dir.join("snapshots.png"), &framing.view, "m", &panels)?;
    Ok(report)
}
