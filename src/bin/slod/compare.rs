//! `slod compare <scene>` and `slod demo`: every setting run side by side from one seed, speed
//! against error, written as report.json, report.csv and PNG pictures.

use crate::nbody::{gravity, scene as nbody_scene, Kind, SceneArgs};
use indicatif::{ProgressBar, ProgressStyle};
use slod::baseline::BaselineSim;
use slod::collider::Collider;
use slod::dynamics::gravity::{BarnesHut, DirectSum, Gravity};
use slod::governor::{FrameCost, Governor, Policy};
use slod::metrics::{
    density_error, force_error, lagrangian_error, lagrangian_radii, momentum_drift, position_error,
    Snapshot,
};
use slod::motion::{MotionModel, SplitRule};
use slod::nbody::{NbodyBaseline, NbodySim, ParticleStates, SlodNbody};
use slod::prelude::*;
use slod::report::plot::{self, Panel};
use slod::report::{
    ColliderError, Evolution, FrameSeries, GovernedSeries, Report, Row, PAPER_FOUNTAIN, PAPER_NBODY,
};
use slod::scene::cones::ConesConfig;
use slod::view::{Camera, CameraPath};
use std::path::Path;
use std::time::Instant;

type Res<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// Largest N for which direct summation runs the whole comparison (the limit up to which
/// energies are computed by direct summation too).
const DIRECT_MAX: usize = slod::nbody::DIRECT_ENERGY_MAX;
/// Largest N for which the force error is measured against direct summation (once, at the
/// start); above it against Barnes-Hut at θ = 0.2.
const DIRECT_FORCE_MAX: usize = 50_000;

/// A progress bar over `steps` steps (drawn on stderr, hidden when it is not a terminal).
pub(crate) fn bar(steps: usize, prefix: &str) -> ProgressBar {
    let pb = ProgressBar::new(steps as u64);
    pb.set_style(
        ProgressStyle::with_template(
            "{prefix:>10} [{bar:40}] {pos}/{len} steps, {elapsed} ({eta} left)",
        )
        .expect("the template is valid")
        .progress_chars("=> "),
    );
    pb.set_prefix(prefix.to_string());
    pb
}

/// Step and extraction times of one setting.
#[derive(Default, Clone)]
struct Times {
    time: Vec<f64>,
    step: Vec<f64>,
    extract: Vec<f64>,
    size: Vec<f64>,
}

fn med(v: &[f64]) -> f64 {
    crate::median(&mut v.to_vec())
}

fn min_max(v: &[f64]) -> (f64, f64) {
    v.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        })
}

/// Steps every setting `steps` times in lock-step: one step of each in turn, the order rotated
/// every step, so machine noise hits all settings alike. `step` advances one setting once and
/// records into its [`Times`]; a setting for which `active(j, s)` is false sits out step `s`.
fn lockstep<T>(
    items: &mut [T],
    steps: usize,
    label: &str,
    active: impl Fn(usize, usize) -> bool,
    mut step: impl FnMut(usize, &mut T, &mut Times) -> Res<()>,
) -> Res<Vec<Times>> {
    let n = items.len();
    let mut times = vec![Times::default(); n];
    let pb = bar(steps, label);
    for s in 0..steps {
        for j in (0..n).map(|k| (s + k) % n) {
            if active(j, s) {
                step(j, &mut items[j], &mut times[j])?;
            }
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok(times)
}

/// Times one extraction of every particle's position (what a renderer pays each frame).
fn time_extraction(extract: impl FnOnce(&mut [Vec<f32>; 3]), out: &mut [Vec<f32>; 3]) -> f64 {
    let t = Instant::now();
    extract(out);
    std::hint::black_box(&*out);
    t.elapsed().as_secs_f64() * 1e3
}

/// The motion models every comparison runs, in report order.
const MODELS: [MotionModel; 2] = [MotionModel::Rigid, MotionModel::Linear];

fn row(method: &str, k: Option<u32>, theta: Option<f64>, t: &Times) -> Row {
    let (lo, hi) = min_max(&t.step);
    Row {
        method: method.into(),
        model: None,
        max_cluster: k,
        theta,
        mean_cluster_size: t.size.iter().sum::<f64>() / t.size.len().max(1) as f64,
        step_ms_median: med(&t.step),
        step_ms_min: lo,
        step_ms_max: hi,
        speedup: None,
        extract_ms_median: med(&t.extract),
        speedup_with_extraction: None,
        position_error: None,
        density_error: None,
        energy_drift: None,
        momentum_drift: None,
        lagrangian_error: None,
        force_error_rms: None,
        paper_speedup: None,
        governor: None,
        budget_ms: None,
        within_budget: None,
        collider_error: None,
        density_error_in_view: None,
        popping_px: None,
    }
}

/// The view ROIs' parameters: the background's size over `div` (at least 1), with the breadth
/// (and grid cell, and tolerance) shrunk by the same factor's square root.
fn view_params(bg: &slod::roi::RoiParams, k: u32, div: u32) -> slod::Result<slod::roi::RoiParams> {
    let shrink = (div as f32).sqrt();
    let p = slod::roi::RoiParams {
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
    let view = slod::roi::Aabb::new(b.min - band, b.max + band);
    density_error(near(reference).snapshot(), near(test).snapshot(), &view)
}

/// The particles `f` keeps, at the positions it gives them (masses and ids kept).
fn mapped(p: &Particles, f: impl Fn(glam::Vec3) -> Option<[f32; 3]>) -> Particles {
    let mut out = Particles::default();
    for i in 0..p.len() {
        if let Some(q) = f(glam::Vec3::new(p.pos[0][i], p.pos[1][i], p.pos[2][i])) {
            for (axis, v) in out.pos.iter_mut().zip(q) {
                axis.push(v);
            }
            out.mass.push(p.mass[i]);
            out.id.push(p.id[i]);
        }
    }
    out
}

fn set_speedups(rows: &mut [Row], reference: usize) {
    let (s, e) = (
        rows[reference].step_ms_median,
        rows[reference].extract_ms_median,
    );
    for r in rows.iter_mut() {
        r.speedup = Some(s / r.step_ms_median);
        r.speedup_with_extraction = Some((s + e) / (r.step_ms_median + r.extract_ms_median));
    }
}

fn paper(table: &[(u32, f64)], r: &Row) -> Option<f64> {
    (r.method == "slod")
        .then(|| {
            r.max_cluster
                .and_then(|k| table.iter().find(|p| p.0 == k).map(|p| p.1))
        })
        .flatten()
}

fn write_all(report: &Report, dir: &Path, paper_table: &[(u32, f64)]) -> Res<()> {
    std::fs::create_dir_all(dir)?;
    report.write_json(dir)?;
    report.write_csv(dir)?;
    plot::speedup_chart(&dir.join("speedup.png"), report, paper_table)?;
    plot::pareto_chart(&dir.join("pareto.png"), report)?;
    Ok(())
}

/// The middle requested size: the one shown in the snapshot pictures.
fn shown(sizes: &[u32]) -> Option<usize> {
    (!sizes.is_empty()).then(|| (sizes.len() - 1) / 2)
}

/// A fountain run of a comparison: a plain sim, or a SLOD sim under a governor.
enum FountainRun {
    Plain(Box<dyn FieldSim>),
    Governed(Box<GovernedRun>),
    View(Box<ViewRun>),
}

/// A SLOD sim, the governor holding its budget, the ROI parameters it started from, and the
/// background size after each step.
struct GovernedRun {
    sim: SlodSim,
    governor: Governor,
    base: Vec<slod::roi::RoiParams>,
    max_cluster: Vec<u32>,
}

impl FountainRun {
    fn sim(&self) -> &dyn FieldSim {
        match self {
            FountainRun::Plain(s) => s.as_ref(),
            FountainRun::Governed(g) => &g.sim,
            FountainRun::View(v) => &v.sim,
        }
    }

    fn step(&mut self) -> Res<()> {
        match self {
            FountainRun::Plain(s) => s.step(),
            FountainRun::Governed(g) => {
                g.sim.step();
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
                v.sim.step();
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
    last: std::collections::HashMap<u64, ([f32; 2], Option<[f32; 2]>)>,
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

    fn observe(&mut self, sim: &dyn FieldSim) {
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

/// The density error (as [`density_error`]) of what `cam` sees: both sets of particles
/// projected into the image, those inside it compared over it.
fn density_error_in_view(reference: &Particles, test: &Particles, cam: &Camera) -> f64 {
    let seen = |p: &Particles| mapped(p, |x| cam.project_visible(x).map(|s| [s[0], s[1], 0.0]));
    let image = slod::roi::Aabb::new(glam::Vec3::new(-1.0, -1.0, -1.0), glam::Vec3::ONE);
    density_error(seen(reference).snapshot(), seen(test).snapshot(), &image)
}

/// The second difference of an image position over three frames (`s` now, `s1` and `s2`
/// before), in pixels of a 1080-line view.
fn jump_px(s: [f32; 2], s1: [f32; 2], s2: [f32; 2]) -> f64 {
    let d = [s[0] - 2.0 * s1[0] + s2[0], s[1] - 2.0 * s1[1] + s2[1]];
    f64::from((d[0] * d[0] + d[1] * d[1]).sqrt()) * f64::from(Camera::pixels_per_unit())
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
) -> Res<Report> {
    let cfg = |k: u32, model: MotionModel| FountainConfig {
        scale,
        seed,
        max_cluster: k,
        model,
        split_rule,
        ..FountainConfig::default()
    };
    let build = |k: u32, model: MotionModel| -> slod::Result<slod::scene::Scene> {
        if cones {
            let d = ConesConfig::default();
            slod::scene::cones::cones(&ConesConfig {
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
            slod::scene::fountain::fountain(&cfg(k, model))
        }
    };
    let base = build(1, MotionModel::Rigid)?;
    let mut sims: Vec<(Row, FountainRun)> = Vec::new();
    let blank = |m: &str, k| row(m, k, None, &Times::default());
    let plain = |s: Box<dyn FieldSim>| FountainRun::Plain(s);
    sims.push((
        blank("no-slod", None),
        plain(Box::new(BaselineSim::new(&base)?)),
    ));
    for model in MODELS {
        for &k in sizes {
            let scene = build(k, model)?;
            let mut r = blank("slod", Some(k));
            r.model = Some(model.to_string());
            sims.push((r, plain(Box::new(SlodSim::new(&scene)?))));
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
                        sim: SlodSim::new(&scene)?,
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
                let sim = SlodSim::new(&scene)?;
                let base_params = (0..scene.rois.len())
                    .map(|r| sim.roi_params(r))
                    .collect::<slod::Result<Vec<_>>>()?;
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
    let mut popping: Vec<Option<Popping>> = (0..n).map(|_| camera.map(Popping::new)).collect();
    let mut out = [Vec::new(), Vec::new(), Vec::new()];
    let times = lockstep(
        &mut sims,
        steps,
        &base.name,
        |_, _| true,
        |j, (_, run), t| {
            run.step()?;
            let sim = run.sim();
            if let Some(p) = popping[j].as_mut() {
                p.observe(sim);
            }
            t.extract
                .push(time_extraction(|o| sim.extract_positions(o), &mut out));
            t.step.push(sim.timings().total());
            t.time.push(sim.time());
            t.size
                .push(sim.particles() as f64 / sim.bodies().max(1) as f64);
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
        if let Some(b) = r0.budget_ms {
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
        r.density_error = Some(density_error(reference, test, &base.view));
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
        scene: base.name.clone(),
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
                base.name, report.governed[0].budget_ms
            ),
            &report.frames[0],
            &report.governed,
        )?;
    }
    plot::frame_time_chart(
        &dir.join("frame_time.png"),
        &format!(
            "{}: step time over simulated time, with and without SLOD (as Fig. 8)",
            base.name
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
                    sims[j].1.sim().bodies(),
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
    let panels = snapshot_panels(reference_panel, shown_runs, "particle");
    plot::snapshots(&dir.join("snapshots.png"), &base.view, "m", &panels)?;
    Ok(report)
}

/// One SLOD run as a snapshot shows it: (what it is, e.g. "rigid", its clusters, positions,
/// the particles' clusters).
type ShownSlod<'a> = (String, usize, &'a [Vec<f32>; 3], Option<&'a [u32]>);

/// The SLOD runs (one per motion model) and the subsampled run of the same size k, as the
/// snapshots show them: (k, SLOD runs, subsampled positions).
type ShownRuns<'a> = (u32, Vec<ShownSlod<'a>>, &'a [Vec<f32>; 3]);

/// The snapshot panels of every scene: the reference, then SLOD tinted by cluster and
/// subsampling at the shown size. `noun` names a particle of the scene ("star").
fn snapshot_panels<'a>(
    reference: (String, &'a [Vec<f32>; 3]),
    shown: Option<ShownRuns<'a>>,
    noun: &str,
) -> Vec<Panel<'a>> {
    let panel = |title, p: &'a [Vec<f32>; 3], cluster| Panel {
        title,
        x: &p[0],
        y: &p[1],
        cluster,
    };
    let mut panels = vec![panel(reference.0, reference.1, None)];
    if let Some((k, runs, sub)) = shown {
        for (what, clusters, slod, owners) in runs {
            panels.push(panel(
                format!("SLOD {what}, max cluster {k} ({clusters} clusters), tinted by cluster"),
                slod,
                owners,
            ));
        }
        panels.push(panel(format!("subsample, every {k}th {noun}"), sub, None));
    }
    panels
}

/// Every k-th body with k times the mass.
fn subsample(scene: &slod::scene::NbodyScene, k: usize) -> slod::scene::NbodyScene {
    let mut s = scene.clone();
    s.bodies = scene
        .bodies
        .iter()
        .step_by(k.max(1))
        .map(|b| ParticleInit {
            mass: b.mass * k as f32,
            ..*b
        })
        .collect();
    s
}

struct NbodyRun {
    row: Row,
    sim: Box<dyn NbodySim>,
    /// Timed on its first steps only (direct summation at large N): no errors at the end.
    timing_only: bool,
    e0: f64,
    p0: [f64; 3],
    scale: f64,
    evolution: Evolution,
    /// View rows: the first view ROI and the grid box the view regions are clipped to.
    view: Option<(usize, slod::roi::Aabb)>,
    /// With a camera: the largest second difference of a star's image position, px.
    popping: Option<IdPopping>,
}

/// [`Popping`] for N-body runs, whose positions come in id order: the last two image
/// positions of every star.
struct IdPopping {
    path: CameraPath,
    last: Vec<[Option<[f32; 2]>; 2]>,
    pos: [Vec<f32>; 3],
    max_px: f64,
}

impl IdPopping {
    fn new(path: CameraPath) -> Self {
        Self {
            path,
            last: Vec::new(),
            pos: [Vec::new(), Vec::new(), Vec::new()],
            max_px: 0.0,
        }
    }

    fn observe(&mut self, sim: &dyn NbodySim) {
        let cam = self.path.at(sim.time());
        sim.extract_positions(&mut self.pos);
        let n = self.pos[0].len();
        self.last.resize(n, [None, None]);
        for i in 0..n {
            let p = glam::Vec3::new(self.pos[0][i], self.pos[1][i], self.pos[2][i]);
            let s = cam.project_visible(p);
            if let (Some(s), [Some(s1), Some(s2)]) = (s, self.last[i]) {
                self.max_px = self.max_px.max(jump_px(s, s1, s2));
            }
            self.last[i] = [s, self.last[i][0]];
        }
    }
}

/// RMS force error of a SLOD N-body sim's start-up forces: each particle feels its cluster's
/// acceleration.
fn slod_force_error(sim: &SlodNbody, exact: &[Vec<f64>; 3]) -> f64 {
    let acc = sim.cluster_accelerations();
    let owners = sim.owners().unwrap_or_default();
    let per: [Vec<f64>; 3] =
        std::array::from_fn(|ax| owners.iter().map(|&c| acc[ax][c as usize]).collect());
    force_error(&per, exact).rms
}

/// `slod compare galaxy|plummer`.
///
/// Direct summation runs throughout up to [`DIRECT_MAX`] bodies; above, and up to 200,000, it
/// is timed on its first `direct_steps` steps only (its errors are then `null`).
pub fn nbody(
    a: &SceneArgs,
    sizes: &[u32],
    seconds: f64,
    direct_steps: usize,
    camera: Option<CameraPath>,
    dir: &Path,
) -> Res<Report> {
    let base = nbody_scene(a, 1)?;
    let eps = base.softening;
    let n_all = base.bodies.len();
    let direct_runs = n_all <= DIRECT_MAX;
    // Initial forces on every particle: the force-error reference.
    let force_reference = if n_all <= DIRECT_FORCE_MAX {
        Gravity::Direct(DirectSum::new(eps)?)
    } else {
        Gravity::BarnesHut(BarnesHut::new(0.2, eps)?)
    };
    // The direct run's own start-up forces are the reference when it runs.
    let reference_run = NbodyBaseline::new(&base, force_reference)?;
    let exact = reference_run.accelerations().clone();
    let mut runs: Vec<NbodyRun> = Vec::new();
    let blank = |m: &str, k, th| row(m, k, th, &Times::default());
    let mut add =
        |row: Row, sim: Box<dyn NbodySim>, force_rms: Option<f64>, timing_only| -> Res<()> {
            let mut st = ParticleStates::default();
            sim.states(&mut st);
            let e0 = st.total_energy(eps)?;
            let (p0, scale) = st.momentum();
            let mut row = row;
            row.force_error_rms = force_rms;
            runs.push(NbodyRun {
                row,
                sim,
                timing_only,
                e0,
                p0,
                scale,
                evolution: Evolution::default(),
                view: None,
                popping: camera.map(IdPopping::new),
            });
            Ok(())
        };
    let direct_timed = !direct_runs && direct_steps > 0 && n_all <= 200_000;
    if direct_runs || direct_timed {
        let sim = if n_all <= DIRECT_FORCE_MAX {
            reference_run
        } else {
            NbodyBaseline::new(&base, gravity(true, 0.0, eps)?)?
        };
        let e = force_error(sim.accelerations(), &exact).rms;
        add(
            blank("direct", None, None),
            Box::new(sim),
            Some(e),
            direct_timed,
        )?;
    }
    for theta in [0.3, 0.5, 0.7, 1.0] {
        let sim = NbodyBaseline::new(&base, gravity(false, theta, eps)?)?;
        let e = force_error(sim.accelerations(), &exact).rms;
        add(
            blank("barnes-hut", None, Some(theta)),
            Box::new(sim),
            Some(e),
            false,
        )?;
    }
    for model in MODELS {
        for &k in sizes {
            let sc = nbody_scene(&SceneArgs { model, ..*a }, k)?;
            let sim = SlodNbody::new(&sc, gravity(false, 0.5, eps)?)?;
            let e = slod_force_error(&sim, &exact);
            let mut r = blank("slod", Some(k), Some(0.5));
            r.model = Some(model.to_string());
            add(r, Box::new(sim), Some(e), false)?;
        }
    }
    for &k in sizes {
        let sim = NbodyBaseline::new(&subsample(&base, k as usize), gravity(false, 0.5, eps)?)?;
        let kept: [Vec<f64>; 3] =
            std::array::from_fn(|ax| exact[ax].iter().step_by(k as usize).copied().collect());
        let e = force_error(sim.accelerations(), &kept).rms;
        add(
            blank("subsample", Some(k), Some(0.5)),
            Box::new(sim),
            Some(e),
            false,
        )?;
    }
    // View rows: the light band gets two view ROIs ahead of its background (k/8 and k/2).
    let mut views = Vec::new();
    if let Some(path) = camera {
        for model in MODELS {
            for &k in sizes {
                let mut sc = nbody_scene(&SceneArgs { model, ..*a }, k)?;
                let first = sc.heavy_rois;
                let light = sc.rois[first].clone();
                let grid = light.region.grid_box();
                let [mut c, mut o] = path.at(0.0).rois(
                    grid,
                    view_params(&light.params, k, 8)?,
                    view_params(&light.params, k, 2)?,
                )?;
                if let Some((lo, hi)) = light.mass_band {
                    c = c.with_mass_band(lo, hi)?;
                    o = o.with_mass_band(lo, hi)?;
                }
                sc.rois.insert(first, o);
                sc.rois.insert(first, c);
                let sim = SlodNbody::new(&sc, gravity(false, 0.5, eps)?)?;
                let e = slod_force_error(&sim, &exact);
                let mut r = blank("slod-view", Some(k), Some(0.5));
                r.model = Some(model.to_string());
                add(r, Box::new(sim), Some(e), false)?;
                views.push((first, grid));
            }
        }
    }
    let first_view = runs.len() - views.len();
    for (r, v) in runs[first_view..].iter_mut().zip(views) {
        r.view = Some(v);
    }
    let steps = (seconds / base.dt).round().max(1.0) as usize;
    let n = runs.len();
    let mut out = [Vec::new(), Vec::new(), Vec::new()];
    let timing_only: Vec<bool> = runs.iter().map(|r| r.timing_only).collect();
    let active = |j: usize, s: usize| !timing_only[j] || s < direct_steps;
    let per_unit = (1.0 / base.dt).round().max(1.0) as usize;
    let mut st = ParticleStates::default();
    let times = lockstep(&mut runs, steps, &base.name, active, |_, r, t| {
        let sim = &mut r.sim;
        if let (Some((first, grid)), Some(path)) = (r.view, camera) {
            let cam = path.at(sim.time());
            for (k, region) in cam.regions(grid).into_iter().enumerate() {
                sim.set_roi_region(first + k, region)?;
            }
        }
        sim.step()?;
        if let Some(p) = r.popping.as_mut() {
            p.observe(sim.as_ref());
        }
        // Once a time unit (outside the step's own timings): energy and Lagrangian radii.
        if !r.timing_only && (t.time.len() + 1).is_multiple_of(per_unit) {
            sim.states(&mut st);
            let e = &mut r.evolution;
            e.time.push(sim.time());
            e.energy_drift
                .push(crate::nbody::relative_drift(st.total_energy(eps)?, r.e0));
            e.lagrangian_radii.push(lagrangian_radii(
                [&st.pos[0], &st.pos[1], &st.pos[2]],
                &st.mass,
            ));
        }
        t.extract
            .push(time_extraction(|o| sim.extract_positions(o), &mut out));
        t.step.push(sim.timings().total());
        t.time.push(sim.time());
        t.size
            .push(sim.particles() as f64 / sim.bodies().max(1) as f64);
        Ok(())
    })?;
    // The most accurate run N allows is the error reference; Barnes-Hut θ = 0.5 the speed one.
    let theta_run = |th: f64| {
        runs.iter()
            .position(|r| r.row.method == "barnes-hut" && r.row.theta == Some(th))
            .expect("every θ runs")
    };
    let reference = if direct_runs { 0 } else { theta_run(0.3) };
    let speed_ref = theta_run(0.5);
    let mut finals: Vec<ParticleStates> = Vec::with_capacity(n);
    for r in &runs {
        let mut st = ParticleStates::default();
        r.sim.states(&mut st);
        finals.push(st);
    }
    let ref_radii = {
        let f = &finals[reference];
        lagrangian_radii([&f.pos[0], &f.pos[1], &f.pos[2]], &f.mass)
    };
    let f32s = |st: &ParticleStates| -> ([Vec<f32>; 3], Vec<f32>) {
        (
            std::array::from_fn(|a| st.pos[a].iter().map(|&v| v as f32).collect()),
            st.mass.iter().map(|&m| m as f32).collect(),
        )
    };
    let (rp, rm) = f32s(&finals[reference]);
    let ids: Vec<u64> = (0..rm.len() as u64).collect();
    let ref_snap = Snapshot {
        pos: [&rp[0], &rp[1], &rp[2]],
        mass: &rm,
        id: &ids,
    };
    let mut rows = Vec::with_capacity(n);
    let mut pictures = Vec::with_capacity(n);
    for (j, r) in runs.iter().enumerate() {
        let mut row = row(&r.row.method, r.row.max_cluster, r.row.theta, &times[j]);
        row.force_error_rms = r.row.force_error_rms;
        row.model.clone_from(&r.row.model);
        if r.timing_only {
            rows.push(row);
            pictures.push([Vec::new(), Vec::new(), Vec::new()]);
            continue;
        }
        let st = &finals[j];
        let e1 = st.total_energy(eps)?;
        row.energy_drift = crate::nbody::relative_drift(e1, r.e0);
        row.momentum_drift = Some(momentum_drift(r.p0, st.momentum().0, r.scale));
        row.lagrangian_error = Some(lagrangian_error(
            ref_radii,
            lagrangian_radii([&st.pos[0], &st.pos[1], &st.pos[2]], &st.mass),
        ));
        let (p, m) = f32s(st);
        let tid: Vec<u64> = (0..m.len() as u64).collect();
        let snap = Snapshot {
            pos: [&p[0], &p[1], &p[2]],
            mass: &m,
            id: &tid,
        };
        row.density_error = Some(density_error(ref_snap, snap, &base.view));
        if let Some(path) = camera {
            let cam = path.at(times[j].time.last().copied().unwrap_or(0.0));
            let as_particles = |p: &[Vec<f32>; 3], m: &[f32]| Particles {
                pos: p.clone(),
                mass: m.to_vec(),
                id: (0..m.len() as u64).collect(),
                owner: Vec::new(),
            };
            row.density_error_in_view = Some(density_error_in_view(
                &as_particles(&rp, &rm),
                &as_particles(&p, &m),
                &cam,
            ));
            row.popping_px = r.popping.as_ref().map(|p| p.max_px);
        }
        row.paper_speedup = paper(&PAPER_NBODY, &row);
        rows.push(row);
        pictures.push(p);
    }
    set_speedups(&mut rows, speed_ref);
    let reference_name = if direct_runs {
        "direct".to_string()
    } else {
        "barnes-hut θ=0.3".to_string()
    };
    let frames = runs
        .iter()
        .enumerate()
        .filter(|(_, r)| r.row.method != "subsample")
        .map(|(j, _)| FrameSeries {
            label: rows[j].label(),
            time: times[j].time.clone(),
            step_ms: times[j].step.clone(),
        })
        .collect();
    let report = Report {
        scene: base.name.clone(),
        particles: n_all,
        reference: reference_name.clone(),
        speed_reference: "barnes-hut θ=0.5".into(),
        seconds,
        steps,
        frames,
        governed: Vec::new(),
        evolution: runs
            .iter()
            .enumerate()
            .filter(|(_, r)| !r.timing_only)
            .map(|(j, r)| Evolution {
                label: rows[j].label(),
                ..r.evolution.clone()
            })
            .collect(),
        rows,
    };
    write_all(&report, dir, &PAPER_NBODY)?;
    let first_slod = runs.iter().position(|r| r.row.method == "slod");
    let owners: Vec<Option<Vec<u32>>> = runs.iter().map(|r| r.sim.owners()).collect();
    let shown_runs = shown(sizes).zip(first_slod).map(|(i, f)| {
        let slods = MODELS
            .iter()
            .enumerate()
            .map(|(m, model)| {
                let j = f + m * sizes.len() + i;
                (
                    model.to_string(),
                    runs[j].sim.bodies(),
                    &pictures[j],
                    owners[j].as_deref(),
                )
            })
            .collect();
        (
            sizes[i],
            slods,
            &pictures[f + MODELS.len() * sizes.len() + i],
        )
    });
    let panels = snapshot_panels(
        (
            format!("reference: {reference_name}, {n_all} stars"),
            &pictures[reference],
        ),
        shown_runs,
        "star",
    );
    plot::snapshots(
        &dir.join("snapshots.png"),
        &base.view,
        "length units",
        &panels,
    )?;
    plot::frame_time_chart(
        &dir.join("frame_time.png"),
        &format!("{}: step time over simulated time", base.name),
        "N-body time units",
        &report.frames,
    )?;
    Ok(report)
}

/// Prints a report and where its files are.
pub fn print(report: &Report, dir: &Path) {
    println!(
        "\n{}: {} particles, {} steps ({} simulated), errors against {}, speed-ups against {}",
        report.scene,
        report.particles,
        report.steps,
        report.seconds,
        report.reference,
        report.speed_reference
    );
    print!("{}", report.markdown());
    if report
        .rows
        .iter()
        .any(|r| r.density_error_in_view.is_some())
    {
        println!("\nwith the camera: density error in view, and popping (px of a 1080-line view):");
        for r in &report.rows {
            if let (Some(e), Some(p)) = (r.density_error_in_view, r.popping_px) {
                println!(
                    "  {:<22} step {:.3} ms  in view {e:.3}  whole scene {:.3}  popping {p:.2} px",
                    r.label(),
                    r.step_ms_median,
                    r.density_error.unwrap_or(f64::NAN)
                );
            }
        }
    }
    for r in &report.rows {
        if let Some(errors) = &r.collider_error {
            let e: Vec<String> = errors
                .iter()
                .map(|e| format!("{} {:.3}", e.collider, e.density_error))
                .collect();
            println!("  {}: density error near {}", r.label(), e.join(", "));
        }
    }
    for r in report.rows.iter().filter(|r| r.budget_ms.is_some()) {
        println!(
            "  {}: budget {:.3} ms, {:.1} % of frames after the first second within 1.1 B",
            r.label(),
            r.budget_ms.unwrap_or(0.0),
            100.0 * r.within_budget.unwrap_or(0.0)
        );
    }
    if !report.evolution.is_empty() {
        println!("\nenergy drift and half-mass radius once a time unit:");
        for e in &report.evolution {
            let drift: Vec<String> = e
                .energy_drift
                .iter()
                .map(|d| d.map_or("-".into(), |d| format!("{d:.1e}")))
                .collect();
            let r50: Vec<String> = e
                .lagrangian_radii
                .iter()
                .map(|r| format!("{:.3}", r[1]))
                .collect();
            println!(
                "  {:<20} drift {}  r50 {}",
                e.label,
                drift.join(" "),
                r50.join(" ")
            );
        }
    }
    println!(
        "wrote {0}/report.json, {0}/report.csv and {0}/{{speedup,pareto,frame_time,snapshots}}.png",
        dir.display()
    );
}

/// The scene knobs of `slod demo`'s galaxy.
pub fn demo_galaxy(seed: u64) -> SceneArgs {
    SceneArgs {
        kind: Kind::Galaxy,
        stars: 10_000,
        seed,
        max_cluster: 1,
        heavy_max_cluster: None,
        softening: None,
        breadth: None,
        cell_breadths: None,
        bypass: true,
        model: MotionModel::Rigid,
    }
}
