//! `slod run galaxy|plummer` and the N-body scenes of `slod compare`: the N-body half of the
//! program.

use serde::Serialize;
use slod::dynamics::gravity::{BarnesHut, DirectSum, Gravity};
use slod::motion::MotionModel;
use slod::nbody::{NbodyBaseline, NbodySim, ParticleStates, SlodNbody};
use slod::scene::galaxy::{galaxy, GalaxyConfig};
use slod::scene::plummer::{plummer, PlummerConfig};
use slod::scene::NbodyScene;
use std::path::Path;

type Res<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// Which N-body scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// The rotating disk galaxy.
    Galaxy,
    /// The equal-mass Plummer sphere.
    Plummer,
}

/// Scene knobs the command line sets.
#[derive(Debug, Clone, Copy)]
pub struct SceneArgs {
    pub kind: Kind,
    pub stars: usize,
    pub seed: u64,
    pub max_cluster: u32,
    pub heavy_max_cluster: Option<u32>,
    pub softening: Option<f64>,
    pub breadth: Option<f32>,
    pub cell_breadths: Option<f32>,
    pub bypass: bool,
    pub model: MotionModel,
}

/// The scene for `a` at maximum cluster size `k`.
pub fn scene(a: &SceneArgs, k: u32) -> slod::Result<NbodyScene> {
    match a.kind {
        Kind::Galaxy => {
            let d = GalaxyConfig::default();
            galaxy(&GalaxyConfig {
                stars: a.stars,
                seed: a.seed,
                max_cluster: k,
                heavy_max_cluster: a.heavy_max_cluster.unwrap_or(1),
                softening: a.softening.unwrap_or(d.softening),
                breadth: a.breadth,
                cell_breadths: a.cell_breadths.unwrap_or(d.cell_breadths),
                bypass: a.bypass,
                model: a.model,
                ..d
            })
        }
        Kind::Plummer => {
            let d = PlummerConfig::default();
            plummer(&PlummerConfig {
                bodies: a.stars,
                seed: a.seed,
                max_cluster: k,
                softening: a.softening.unwrap_or(d.softening),
                model: a.model,
                ..d
            })
        }
    }
}

/// Direct summation or Barnes-Hut (monopoles) at `theta`.
pub fn gravity(direct: bool, theta: f64, softening: f64) -> slod::Result<Gravity> {
    Ok(if direct {
        Gravity::Direct(DirectSum::new(softening)?)
    } else {
        Gravity::BarnesHut(BarnesHut::new(theta, softening)?)
    })
}

/// Turns on quadrupole moments when the solver is Barnes-Hut.
fn with_quadrupoles(g: Gravity, on: bool) -> Gravity {
    match g {
        Gravity::BarnesHut(b) => Gravity::BarnesHut(b.with_quadrupoles(on)),
        d => d,
    }
}

#[derive(Serialize)]
struct Frame {
    time: f64,
    bodies: usize,
    clusters: usize,
    interactions: u64,
    step_ms: f64,
    build_ms: f64,
    force_ms: f64,
    integrate_ms: f64,
    relocate_ms: f64,
    energy_drift: Option<f64>,
}

fn energy(sim: &dyn NbodySim, softening: f64, st: &mut ParticleStates) -> slod::Result<f64> {
    sim.states(st);
    st.total_energy(softening)
}

/// `|e − e0| / |e0|`, or `None` for a system without energy (one body at rest).
pub fn relative_drift(e: f64, e0: f64) -> Option<f64> {
    (e0 != 0.0).then(|| ((e - e0) / e0).abs())
}

/// `slod run galaxy|plummer`.
#[allow(clippy::too_many_arguments)]
pub fn run(
    a: &SceneArgs,
    no_slod: bool,
    direct: bool,
    theta: f64,
    quadrupole: bool,
    seconds: f64,
    energy_every: Option<f64>,
    json: Option<&Path>,
    positions_out: Option<&Path>,
    save: Option<&Path>,
    load: Option<&Path>,
) -> Res<()> {
    if no_slod && (save.is_some() || load.is_some()) {
        return Err("--save and --load keep a SLOD simulation; they need SLOD".into());
    }
    let sc = scene(a, a.max_cluster)?;
    let g = with_quadrupoles(gravity(direct, theta, sc.softening)?, quadrupole);
    let mut sim: Box<dyn NbodySim> = match (no_slod, load) {
        (true, _) => Box::new(NbodyBaseline::new(&sc, g)?),
        (false, Some(path)) => Box::new(SlodNbody::load(std::io::BufReader::new(
            std::fs::File::open(path)?,
        ))?),
        (false, None) => Box::new(SlodNbody::new(&sc, g)?),
    };
    let n = sim.particles();
    // Energy needs a full potential evaluation: every simulated time unit up to 200k
    // particles, else only at the start and the end (unless asked).
    let every = energy_every.unwrap_or(if n <= 200_000 { 1.0 } else { 0.0 });
    let mut st = ParticleStates::default();
    let e0 = energy(sim.as_ref(), sc.softening, &mut st)?;
    println!(
        "{} {} stars, {} bodies, {} (theta {theta}, softening {}), dt {}, initial energy {e0:.6}",
        sc.name,
        n,
        sim.bodies(),
        if no_slod { "no SLOD" } else { "SLOD" },
        sc.softening,
        sc.dt
    );
    let steps = ((seconds / sc.dt).round() as usize).max(1);
    let per_unit = (1.0 / sc.dt).round().max(1.0) as usize;
    let energy_steps = if every > 0.0 {
        ((every / sc.dt).round() as usize).max(1)
    } else {
        usize::MAX
    };
    let mut frames = Vec::with_capacity(steps);
    let pb = crate::compare::bar(steps, &sc.name);
    for s in 1..=steps {
        sim.step()?;
        pb.inc(1);
        let tm = sim.timings();
        let drift = if s % energy_steps == 0 || s == steps {
            relative_drift(energy(sim.as_ref(), sc.softening, &mut st)?, e0)
        } else {
            None
        };
        let f = Frame {
            time: sim.time(),
            bodies: n,
            clusters: sim.bodies(),
            interactions: sim.interactions(),
            step_ms: tm.total(),
            build_ms: tm.build_ms,
            force_ms: tm.force_ms,
            integrate_ms: tm.integrate_ms,
            relocate_ms: tm.relocate_ms,
            energy_drift: drift,
        };
        if s % per_unit == 0 || s == steps {
            let line = format!(
                "t={:6.2} bodies={} clusters={:8} interactions/step={:.3e}  step {:8.3} ms (build {:.3}, force {:.3}, integrate {:.3}, relocate {:.3})  energy drift {}",
                f.time, f.bodies, f.clusters, f.interactions as f64, f.step_ms, f.build_ms, f.force_ms, f.integrate_ms, f.relocate_ms,
                f.energy_drift.map_or("-".into(), |e| format!("{e:.2e}"))
            );
            pb.suspend(|| println!("{line}"));
        }
        frames.push(f);
    }
    pb.finish_and_clear();
    let mut v: Vec<f64> = frames.iter().map(|f| f.step_ms).collect();
    println!(
        "median step {:.3} ms over {} steps",
        crate::median(&mut v),
        v.len()
    );
    if let Some(path) = json {
        std::fs::write(path, serde_json::to_string_pretty(&frames)?)?;
        println!("wrote {} frames to {}", frames.len(), path.display());
    }
    if let Some(path) = save {
        sim.save_to(&mut std::io::BufWriter::new(std::fs::File::create(path)?))?;
        println!(
            "saved the simulation at t = {:.3} to {}",
            sim.time(),
            path.display()
        );
    }
    if let Some(path) = positions_out {
        // N-body extraction is in id order already.
        let mut pos = [Vec::new(), Vec::new(), Vec::new()];
        sim.extract_positions(&mut pos);
        crate::write_positions(path, &pos)?;
    }
    Ok(())
}
