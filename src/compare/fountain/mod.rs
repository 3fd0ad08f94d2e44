//! `slod compare fountain|cones`: the field scenes' comparison, with rows under a governor
//! (§5.2, Fig. 8) and rows whose view ROIs follow a camera (§4).
//!
//! The runs a comparison steps side by side are in `runs.rs`, what it measures of them beyond
//! the common rows (popping, per-item costs, density near colliders, streaks) in
//! `measures.rs`.

mod measures;
mod runs;

use super::*;
use crate::governor::{Governor, Policy};
use crate::metrics::position_error;
use crate::motion::SplitRule;
use crate::prelude::*;
use crate::report::{ColliderError, FrameSeries, GovernedSeries, PAPER_FOUNTAIN};
use crate::scene::cones::ConesConfig;
use crate::view::CameraPath;
use measures::{near_collider_density_error, trail_of, ItemCosts, Popping};
use runs::{fixed, FountainRun, GovernedRun, ViewRun};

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
                    model: rows[first_governed + i].model.clone().unwrap_or_default(),
                    policy: g.governor.policy().to_string(),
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
                "{}, {} particles: frame time under a {:.3} ms budget, with and without SLOD (Fig. 8)",
                framing.name,
                report.particles,
                report.governed[0].budget_ms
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
