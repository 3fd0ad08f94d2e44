//! `slod compare galaxy|plummer` and the demo's galaxy: the N-body comparison, both motion
//! models against Barnes-Hut at several opening angles and direct summation.

use super::fountain::view_params;
use super::scenes::{gravity, scene as nbody_scene, Kind, SceneArgs};
use super::*;
use crate::dynamics::gravity::{BarnesHut, DirectSum, Gravity};
use crate::metrics::{force_error, lagrangian_error, lagrangian_radii, momentum_drift, Snapshot};
use crate::prelude::*;
use crate::report::{Evolution, FrameSeries, PAPER_NBODY};
use crate::view::CameraPath;

/// Every k-th body with k times the mass.
fn subsample(scene: &crate::scene::NbodyScene, k: usize) -> crate::scene::NbodyScene {
    let mut s = scene.clone();
    s.bodies = scene
        .bodies
        .iter()
        .step_by(k.max(1))
        .map(|b| Body {
            mass: b.mass * k as f64,
            ..*b
        })
        .collect();
    s
}

struct NbodyRun {
    row: Row,
    sim: NbodyBox,
    /// Timed on its first steps only (direct summation at large N): no errors at the end.
    timing_only: bool,
    e0: f64,
    p0: [f64; 3],
    scale: f64,
    evolution: Evolution,
    /// View rows: the first view ROI and the grid box the view regions are clipped to.
    view: Option<(usize, crate::roi::Aabb)>,
    /// With a camera: the largest second difference of a star's image position, px.
    popping: Option<IdPopping>,
    /// SLOD rows of a mass-partitioned scene: light-band stars per light-band cluster, once a
    /// time unit.
    light_sizes: Vec<f64>,
}

/// Light-band stars (mass below `threshold`) per cluster holding them, from a snapshot's
/// owners; `None` without light stars or owners (no SLOD).
fn light_cluster_size(p: &Particles, threshold: f32) -> Option<f64> {
    if p.owner.len() != p.len() {
        return None;
    }
    let mut owners: Vec<u32> = (0..p.len())
        .filter(|&i| p.mass[i] < threshold)
        .map(|i| p.owner[i])
        .collect();
    let stars = owners.len();
    owners.sort_unstable();
    owners.dedup();
    (!owners.is_empty()).then(|| stars as f64 / owners.len() as f64)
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

    fn observe(&mut self, sim: &dyn Simulation<Timings = NbodyTimings>) {
        let cam = self.path.at(sim.time());
        sim.positions_axes(&mut self.pos);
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
    let mut snap = Particles::default();
    sim.snapshot(&mut snap);
    let owners = snap.owner;
    let per: [Vec<f64>; 3] =
        std::array::from_fn(|ax| owners.iter().map(|&c| acc[ax][c as usize]).collect());
    force_error(&per, exact).rms
}

/// `slod compare galaxy|plummer`.
///
/// Direct summation runs throughout up to [`crate::system::DIRECT_ENERGY_MAX`] bodies; above, and up to 200,000, it
/// is timed on its first `direct_steps` steps only (its errors are then `null`).
///
/// The SLOD rows walk their trees at opening angle `slod_theta` (the speed reference is
/// Barnes-Hut at θ = 0.5 whatever it is); rows at another angle than 0.5 say so in their label.
pub fn nbody(
    a: &SceneArgs,
    sizes: &[u32],
    seconds: f64,
    direct_steps: usize,
    slod_theta: f64,
    camera: Option<CameraPath>,
    dir: &Path,
) -> Result<Report> {
    let a = *a;
    let source = NbodySource {
        framing: super::scenes::nbody_framing(a.kind),
        build: Box::new(move |k, model| nbody_scene(&SceneArgs { model, ..a }, k)),
        slod_theta,
    };
    nbody_from(&source, sizes, seconds, direct_steps, camera, dir)
}

/// Where an N-body comparison's scenes come from: its framing, and the scene at a maximum
/// cluster size under a motion model.
pub struct NbodySource<'a> {
    /// Name and picture box.
    pub framing: super::scenes::Framing,
    /// The scene at size `k` under `model`.
    #[allow(clippy::type_complexity)]
    pub build: Box<dyn Fn(u32, MotionModel) -> Result<NbodyScene> + 'a>,
    /// The SLOD engines' Barnes-Hut opening angle.
    pub slod_theta: f64,
}

/// [`nbody()`] for any source of scenes (a scene file's generator, say).
pub fn nbody_from(
    source: &NbodySource,
    sizes: &[u32],
    seconds: f64,
    direct_steps: usize,
    camera: Option<CameraPath>,
    dir: &Path,
) -> Result<Report> {
    let base = (source.build)(1, MotionModel::Rigid)?;
    let framing = source.framing;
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
    let mut add = |row: Row, sim: NbodyBox, force_rms: Option<f64>, timing_only| -> Result<()> {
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
            light_sizes: Vec::new(),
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
            let sc = (source.build)(k, model)?;
            let sim = SlodNbody::new(&sc, gravity(false, source.slod_theta, eps)?)?;
            let e = slod_force_error(&sim, &exact);
            let mut r = blank("slod", Some(k), Some(source.slod_theta));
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
                let mut sc = (source.build)(k, model)?;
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
                let sim = SlodNbody::new(&sc, gravity(false, source.slod_theta, eps)?)?;
                let e = slod_force_error(&sim, &exact);
                let mut r = blank("slod-view", Some(k), Some(source.slod_theta));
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
    let mut snap = Particles::default();
    // The light band's upper mass bound (mass-partitioned scenes).
    let light_below = (base.heavy_rois > 0)
        .then(|| base.rois.get(base.heavy_rois).and_then(|r| r.mass_band))
        .flatten()
        .map(|(_, hi)| hi);
    let times = lockstep(&mut runs, steps, framing.name, active, |_, r, t| {
        let sim = &mut r.sim;
        if let (Some((first, grid)), Some(path)) = (r.view, camera) {
            let cam = path.at(sim.time());
            for (k, region) in cam.regions(grid).into_iter().enumerate() {
                sim.set_roi_region(first + k, region)?;
            }
        }
        sim.advance()?;
        if let Some(p) = r.popping.as_mut() {
            p.observe(sim.as_ref());
        }
        // Once a time unit (outside the step's own timings): energy and Lagrangian radii.
        if !r.timing_only && (t.time.len() + 1).is_multiple_of(per_unit) {
            sim.states(&mut st);
            let e = &mut r.evolution;
            e.time.push(sim.time());
            e.energy_drift
                .push(super::run::relative_drift(st.total_energy(eps)?, r.e0));
            e.lagrangian_radii.push(lagrangian_radii(
                [&st.pos[0], &st.pos[1], &st.pos[2]],
                &st.mass,
            ));
            if let (Some(t), true) = (light_below, r.row.method.starts_with("slod")) {
                sim.snapshot(&mut snap);
                r.light_sizes.extend(light_cluster_size(&snap, t));
            }
        }
        t.record(sim.as_ref(), &mut out);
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
    let ids: Vec<ParticleId> = (0..rm.len() as u64).map(ParticleId::from_raw).collect();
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
        row.light_mean_cluster_size = (!r.light_sizes.is_empty())
            .then(|| r.light_sizes.iter().sum::<f64>() / r.light_sizes.len() as f64);
        if r.timing_only {
            rows.push(row);
            pictures.push([Vec::new(), Vec::new(), Vec::new()]);
            continue;
        }
        let st = &finals[j];
        let e1 = st.total_energy(eps)?;
        row.energy_drift = super::run::relative_drift(e1, r.e0);
        row.momentum_drift = Some(momentum_drift(r.p0, st.momentum().0, r.scale));
        row.lagrangian_error = Some(lagrangian_error(
            ref_radii,
            lagrangian_radii([&st.pos[0], &st.pos[1], &st.pos[2]], &st.mass),
        ));
        let (p, m) = f32s(st);
        let tid: Vec<ParticleId> = (0..m.len() as u64).map(ParticleId::from_raw).collect();
        let snap = Snapshot {
            pos: [&p[0], &p[1], &p[2]],
            mass: &m,
            id: &tid,
        };
        row.density_error = Some(density_error(ref_snap, snap, &framing.view));
        if let Some(path) = camera {
            let cam = path.at(times[j].time.last().copied().unwrap_or(0.0));
            let as_particles = |p: &[Vec<f32>; 3], m: &[f32]| Particles {
                pos: p.clone(),
                mass: m.to_vec(),
                id: (0..m.len() as u64).map(ParticleId::from_raw).collect(),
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
        scene: framing.name.to_string(),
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
    let owners: Vec<Option<Vec<u32>>> = runs
        .iter()
        .map(|r| {
            let mut snap = Particles::default();
            r.sim.snapshot(&mut snap);
            (!snap.owner.is_empty()).then_some(snap.owner)
        })
        .collect();
    let shown_runs = shown(sizes).zip(first_slod).map(|(i, f)| {
        let slods = MODELS
            .iter()
            .enumerate()
            .map(|(m, model)| {
                let j = f + m * sizes.len() + i;
                (
                    model.to_string(),
                    runs[j].sim.clusters(),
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
        &framing.view,
        "length units",
        &panels,
    )?;
    plot::frame_time_chart(
        &dir.join("frame_time.png"),
        &format!("{}: step time over simulated time", framing.name),
        "N-body time units",
        &report.frames,
    )?;
    Ok(report)
}

/// The scene knobs of `slod demo`'s galaxy.
pub fn demo_galaxy(seed: u64) -> SceneArgs {
    SceneArgs {
        stars: 10_000,
        seed,
        max_cluster: 1,
        ..SceneArgs::new(Kind::Galaxy)
    }
}
