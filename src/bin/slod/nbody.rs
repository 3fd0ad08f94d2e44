//! `slod run galaxy|plummer` and `slod sweep galaxy|plummer`: the N-body half of the program.

use serde::Serialize;
use slod::dynamics::gravity::{BarnesHut, DirectSum, Gravity};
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
    pub bypass: bool,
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
                bypass: a.bypass,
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
                ..d
            })
        }
    }
}

/// Direct summation or Barnes-Hut at `theta`.
pub fn gravity(direct: bool, theta: f64, softening: f64) -> slod::Result<Gravity> {
    Ok(if direct {
        Gravity::Direct(DirectSum::new(softening)?)
    } else {
        Gravity::BarnesHut(BarnesHut::new(theta, softening)?)
    })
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

/// `slod run galaxy|plummer`.
#[allow(clippy::too_many_arguments)]
pub fn run(
    a: &SceneArgs,
    no_slod: bool,
    direct: bool,
    theta: f64,
    seconds: f64,
    energy_every: Option<f64>,
    json: Option<&Path>,
) -> Res<()> {
    let sc = scene(a, a.max_cluster)?;
    let g = gravity(direct, theta, sc.softening)?;
    let mut sim: Box<dyn NbodySim> = if no_slod {
        Box::new(NbodyBaseline::new(&sc, g)?)
    } else {
        Box::new(SlodNbody::new(&sc, g)?)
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
    let steps = (seconds / sc.dt).round() as usize;
    let per_unit = (1.0 / sc.dt).round().max(1.0) as usize;
    let energy_steps = if every > 0.0 {
        ((every / sc.dt).round() as usize).max(1)
    } else {
        usize::MAX
    };
    let mut frames = Vec::with_capacity(steps);
    for s in 1..=steps {
        sim.step()?;
        let tm = sim.timings();
        let drift = if s % energy_steps == 0 || s == steps {
            Some(((energy(sim.as_ref(), sc.softening, &mut st)? - e0) / e0).abs())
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
            println!(
                "t={:6.2} bodies={} clusters={:8} interactions/step={:.3e}  step {:8.3} ms (build {:.3}, force {:.3}, integrate {:.3}, relocate {:.3})  energy drift {}",
                f.time, f.bodies, f.clusters, f.interactions as f64, f.step_ms, f.build_ms, f.force_ms, f.integrate_ms, f.relocate_ms,
                f.energy_drift.map_or("-".into(), |e| format!("{e:.2e}"))
            );
        }
        frames.push(f);
    }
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
    Ok(())
}

#[derive(Serialize)]
struct SweepRow {
    method: String,
    max_cluster: Option<u32>,
    theta: Option<f64>,
    mean_cluster_size: f64,
    steps: usize,
    step_ms_median: f64,
    speedup_vs_barnes_hut: f64,
    speedup_vs_direct: Option<f64>,
    paper_speedup: Option<f64>,
    energy_drift: Option<f64>,
}

/// `slod sweep galaxy|plummer`: direct sum, no-SLOD Barnes-Hut (θ = 0.5) and SLOD at each
/// size, stepped in lock-step with the order rotated each step, from one seed.
pub fn sweep(
    a: &SceneArgs,
    sizes: &[u32],
    seconds: f64,
    direct_steps: usize,
    json: Option<&Path>,
) -> Res<()> {
    let base = scene(a, 1)?;
    let eps = base.softening;
    let steps = (seconds / base.dt).round().max(1.0) as usize;
    // Direct sum runs the whole sweep only while it is affordable; above that it is timed for
    // `direct_steps` steps and its drift is not reported.
    let direct_full = base.bodies.len() <= 20_000;
    let mut names: Vec<(String, Option<u32>, Option<f64>)> = Vec::new();
    let mut sims: Vec<Box<dyn NbodySim>> = Vec::new();
    sims.push(Box::new(NbodyBaseline::new(
        &base,
        gravity(true, 0.0, eps)?,
    )?));
    names.push(("direct".into(), None, None));
    sims.push(Box::new(NbodyBaseline::new(
        &base,
        gravity(false, 0.5, eps)?,
    )?));
    names.push(("barnes-hut".into(), None, Some(0.5)));
    for &k in sizes {
        sims.push(Box::new(SlodNbody::new(
            &scene(a, k)?,
            gravity(false, 0.5, eps)?,
        )?));
        names.push(("slod".into(), Some(k), Some(0.5)));
    }
    let mut st = ParticleStates::default();
    let e0 = energy(sims[1].as_ref(), eps, &mut st)?;
    let n = sims.len();
    let mut step_ms = vec![Vec::new(); n];
    let mut sizes_seen = vec![Vec::new(); n];
    println!(
        "sweep {}: {} stars, {n} settings, {steps} steps, interleaved step by step (order rotated){}",
        base.name,
        base.bodies.len(),
        if direct_full { "" } else { "; direct sum timed on its first steps only" }
    );
    for s in 0..steps {
        for k in 0..n {
            let j = (s + k) % n;
            if j == 0 && !direct_full && s >= direct_steps {
                continue;
            }
            sims[j].step()?;
            step_ms[j].push(sims[j].timings().total());
            sizes_seen[j].push(sims[j].particles() as f64 / sims[j].bodies().max(1) as f64);
        }
        if (s + 1) % (steps / 10).max(1) == 0 {
            println!(
                "  {:3.0}% t={:.2}",
                100.0 * (s + 1) as f64 / steps as f64,
                sims[1].time()
            );
        }
    }
    let paper = [(8, 14.28), (16, 45.94), (32, 122.78), (64, 295.67)];
    let med: Vec<f64> = step_ms
        .iter()
        .map(|v| crate::median(&mut v.clone()))
        .collect();
    let mut rows = Vec::new();
    for j in 0..n {
        let ran_full = j != 0 || direct_full;
        let drift = if ran_full {
            Some(((energy(sims[j].as_ref(), eps, &mut st)? - e0) / e0).abs())
        } else {
            None
        };
        let (method, k, theta) = names[j].clone();
        let mean = sizes_seen[j].iter().sum::<f64>() / sizes_seen[j].len().max(1) as f64;
        rows.push(SweepRow {
            method,
            max_cluster: k,
            theta,
            mean_cluster_size: mean,
            steps: step_ms[j].len(),
            step_ms_median: med[j],
            speedup_vs_barnes_hut: med[1] / med[j],
            speedup_vs_direct: Some(med[0] / med[j]),
            paper_speedup: k.and_then(|k| paper.iter().find(|p| p.0 == k).map(|p| p.1)),
            energy_drift: drift,
        });
    }
    println!(
        "\n{}, {} stars, {seconds} time units ({steps} steps of {}), softening {eps}",
        base.name,
        base.bodies.len(),
        base.dt
    );
    println!("| method | max cluster | mean cluster size | step ms (median) | speed-up vs no-SLOD Barnes-Hut | speed-up vs direct | paper Fig. 5 | energy drift |");
    println!("|---|---|---|---|---|---|---|---|");
    for r in &rows {
        println!(
            "| {} | {} | {:.1} | {:.3} | {:.2} | {:.1} | {} | {} |",
            r.method,
            r.max_cluster.map_or("-".into(), |k| k.to_string()),
            r.mean_cluster_size,
            r.step_ms_median,
            r.speedup_vs_barnes_hut,
            r.speedup_vs_direct.unwrap_or(f64::NAN),
            r.paper_speedup.map_or("-".into(), |p| format!("{p:.2}")),
            r.energy_drift.map_or("-".into(), |e| format!("{e:.2e}")),
        );
    }
    if let Some(path) = json {
        std::fs::write(path, serde_json::to_string_pretty(&rows)?)?;
    }
    Ok(())
}
