//! The `slod` program: run a scene with or without SLOD, compare every setting side by side,
//! or run the demo.

mod compare;
mod nbody;

use clap::{Parser, Subcommand};
use serde::Serialize;
use slod::baseline::{BaselineSim, BYTES_PER_PARTICLE};
use slod::governor::{FrameCost, Governor, Policy};
use slod::motion::{MotionModel, SplitRule};
use slod::prelude::*;
use slod::scene::cones::{cones, ConesConfig};
use slod::view::CameraPath;
use std::time::Instant;

#[derive(Parser)]
#[command(
    name = "slod",
    about = "Simulation levels of detail for particle systems",
    version
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum SceneName {
    /// The three-stream fountain (field system).
    Fountain,
    /// The rotating disk galaxy (N-body, mass-partitioned).
    Galaxy,
    /// An equal-mass Plummer sphere (N-body).
    Plummer,
    /// Two streams falling on two cones, one with a fine ROI (Fig. 7; field system).
    Cones,
}

/// N-body options shared by `run` and `compare`.
#[derive(clap::Args, Clone, Copy)]
struct NbodyOpts {
    /// Stars (bodies); overrides --scale.
    #[arg(long)]
    stars: Option<usize>,
    /// Maximum cluster size of the heavy band (galaxy; default 1: heavy stars carry most of the
    /// mass, and clustering them costs the most error).
    #[arg(long)]
    heavy_max_cluster: Option<u32>,
    /// Plummer softening length (default 0.05 galaxy, 0.01 plummer).
    #[arg(long)]
    softening: Option<f64>,
    /// Maximum cluster breadth (default: scaled with the star count).
    #[arg(long)]
    breadth: Option<f32>,
    /// Galaxy: grid cell edge in breadths (default 1).
    #[arg(long = "galaxy-cell-breadths")]
    galaxy_cell_breadths: Option<f32>,
    /// Heavy clusters feel the light ones too (no bypass of the lighter subtree).
    #[arg(long)]
    no_bypass: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Run one scene, printing a line about once per simulated second.
    Run {
        /// The scene.
        scene: SceneName,
        /// Simulate every particle with the dedicated baseline loop.
        #[arg(long)]
        no_slod: bool,
        /// N-body: direct summation instead of Barnes-Hut.
        #[arg(long)]
        direct: bool,
        /// N-body: Barnes-Hut opening angle.
        #[arg(long, default_value_t = 0.5)]
        theta: f64,
        /// N-body: Barnes-Hut with quadrupole moments (more accurate at a given θ, costlier a
        /// node).
        #[arg(long)]
        quadrupole: bool,
        /// N-body: compute the energy every this many time units (0: start and end only).
        #[arg(long, value_parser = non_negative_finite)]
        energy_every: Option<f64>,
        #[command(flatten)]
        nbody: NbodyOpts,
        /// Maximum cluster size of the background ROI (the light band for the galaxy).
        #[arg(long, default_value_t = 16)]
        max_cluster: u32,
        /// Simulated seconds (time units for N-body scenes).
        #[arg(long, default_value_t = 15.0, value_parser = positive_finite)]
        seconds: f64,
        /// Fountain: paper (about 2,000 particles a stream, the default) or large (about
        /// 1,000,000 live). Galaxy: paper 10,000 stars, default 100,000, large 1,000,000.
        #[arg(long)]
        scale: Option<Scale>,
        /// Seed of the emitters.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Emitter clusters keep their first particle's velocity (§5.1).
        #[arg(long)]
        first_particle_velocity: bool,
        /// How clusters' members move: rigid (the paper's) or linear (first order). Default:
        /// linear for the fountain, rigid for the N-body scenes.
        #[arg(long)]
        model: Option<MotionModel>,
        /// Fountain, linear model: split clusters on their error estimate or on extent.
        #[arg(long, default_value = "error")]
        split_rule: SplitRule,
        /// Fountain: grid cell edge in breadths (default: `slod::roi::CELL_BREADTHS`).
        #[arg(long)]
        cell_breadths: Option<f32>,
        /// Fountain: maximum cluster size in the emitters' ROIs (default: a quarter of a step's
        /// particles a nozzle, 4 at paper scale; capped at --max-cluster).
        #[arg(long)]
        emitter_max_cluster: Option<u32>,
        /// Fountain: hold this frame budget (ms, the step's own clock) by adjusting the ROIs'
        /// maximum cluster sizes (§5.2).
        #[arg(long, value_parser = positive_finite)]
        budget_ms: Option<f64>,
        /// Fountain, with --budget-ms: the governor's policy.
        #[arg(long, default_value = "model")]
        governor: Policy,
        /// Write the per-frame records here as a JSON array.
        #[arg(long)]
        json: Option<std::path::PathBuf>,
        /// At the end, write the live particles sorted by id here, as little-endian f32 x, y,
        /// z each.
        #[arg(long)]
        positions_out: Option<std::path::PathBuf>,
        /// With SLOD: at the end, save the whole simulation here.
        #[arg(long)]
        save: Option<std::path::PathBuf>,
        /// With SLOD: start from a simulation saved with --save (the scene options must be
        /// the ones it was saved with), and run --seconds more.
        #[arg(long)]
        load: Option<std::path::PathBuf>,
        /// Write a flamegraph of the run here (needs `--features profile`).
        #[arg(long)]
        flamegraph: Option<std::path::PathBuf>,
    },
    /// Run the reference and every setting side by side (one seed, steps interleaved) and
    /// write speed against error: report.json, report.csv and PNG pictures.
    Compare {
        /// The scene.
        scene: SceneName,
        /// Maximum cluster sizes (also the subsampling factors).
        #[arg(long, value_delimiter = ',', default_value = "8,16,32,64")]
        sizes: Vec<u32>,
        /// Simulated seconds (time units for N-body scenes).
        #[arg(long, value_parser = positive_finite)]
        seconds: Option<f64>,
        /// Fountain: paper or large. Galaxy: paper 10,000 stars, default 100,000, large 1M.
        #[arg(long)]
        scale: Option<Scale>,
        /// Seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[command(flatten)]
        nbody: NbodyOpts,
        /// Output folder (default out/compare-SCENE).
        #[arg(long)]
        out: Option<std::path::PathBuf>,
        /// N-body above 20,000 bodies: steps of direct summation to time (its errors are not
        /// computed); 0 leaves it out.
        #[arg(long, default_value_t = 2)]
        direct_steps: usize,
        /// Fountain, linear model: split clusters on their error estimate or on extent.
        #[arg(long, default_value = "error")]
        split_rule: SplitRule,
        /// Fountain: also run SLOD under each governor holding this frame budget (ms), and
        /// draw Fig. 8 (governor.png).
        #[arg(long, value_parser = positive_finite)]
        budget_ms: Option<f64>,
        /// Add `slod-view` rows whose view ROIs follow this camera path (`orbit` round the
        /// fountain, `fly-in` towards the galaxy), and measure every row's density error in
        /// view and popping.
        #[arg(long)]
        camera: Option<CameraPath>,
    },
    /// The demo: `compare` for the fountain and a 10,000-star galaxy, about 90 s on two
    /// cores; prints a table per scene and says where the pictures are.
    Demo {
        /// Output folder.
        #[arg(long, default_value = "out/demo")]
        out: std::path::PathBuf,
    },
    /// Measure memory bandwidth with a parallel triad.
    Bandwidth,
}

#[derive(Serialize)]
struct Frame {
    time: f64,
    particles: usize,
    clusters: usize,
    mean_cluster_size: f64,
    step_ms: f64,
    spawn_ms: f64,
    dynamics_ms: f64,
    cull_ms: f64,
    relocation_ms: f64,
    extraction_ms: f64,
    /// Particles inside a collider after the step (must stay 0).
    penetrations: usize,
    /// This step's births, deaths and relocations.
    births: u64,
    deaths: u64,
    relocations: u64,
    /// Each phase's time over its count (dynamics per body, spawn per birth, cull per death,
    /// relocation per relocation); `null` where the count is zero.
    ns_per_cluster: Option<f64>,
    ns_per_birth: Option<f64>,
    ns_per_death: Option<f64>,
    ns_per_relocation: Option<f64>,
    /// Cumulative since the start.
    bottom_up_hops: u64,
    top_down_searches: u64,
    merges: u64,
    splits: u64,
    /// The governor's budget (`null` without one).
    budget_ms: Option<f64>,
    /// The frame time the governor read: the step's own clock.
    frame_ms: f64,
    /// The background ROI's maximum cluster size now (`null` without a governor).
    max_cluster: Option<u32>,
    /// Every ROI's maximum cluster size now, precedence order (`null` without a governor).
    roi_max_cluster: Option<Vec<u32>>,
}

/// What a governor decided after a frame: its budget and every ROI's size.
type Governed = Option<(f64, Vec<u32>)>;

/// The fountain options of `slod run` that are not the scale, seed or cluster size.
struct FountainOpts {
    model: MotionModel,
    split_rule: SplitRule,
    first_particle_velocity: bool,
    cell_breadths: Option<f32>,
    emitter_max_cluster: Option<u32>,
}

/// The field scene `sn` (fountain or cones).
fn field_scene(
    sn: SceneName,
    scale: Scale,
    seed: u64,
    max_cluster: u32,
    o: &FountainOpts,
) -> slod::Result<Scene> {
    if let SceneName::Cones = sn {
        let d = ConesConfig::default();
        return cones(&ConesConfig {
            seed,
            max_cluster,
            model: o.model,
            rate: match scale {
                Scale::Paper => d.rate,
                Scale::Large => 60.0 * d.rate,
            },
            ..d
        });
    }
    scene_for(scale, seed, max_cluster, o)
}

fn scene_for(scale: Scale, seed: u64, max_cluster: u32, o: &FountainOpts) -> slod::Result<Scene> {
    let d = FountainConfig::default();
    fountain(&FountainConfig {
        scale,
        seed,
        max_cluster,
        first_particle_velocity: o.first_particle_velocity,
        model: o.model,
        split_rule: o.split_rule,
        cell_breadths: o.cell_breadths.unwrap_or(d.cell_breadths),
        emitter_max_cluster: o.emitter_max_cluster,
        ..d
    })
}

/// A finite number > 0 (simulated times: an infinite one would never end).
fn positive_finite(s: &str) -> std::result::Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("{s:?} is not a finite number > 0")),
    }
}

/// A finite number >= 0.
fn non_negative_finite(s: &str) -> std::result::Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!("{s:?} is not a finite number >= 0")),
    }
}

fn nbody_args(
    sn: SceneName,
    o: &NbodyOpts,
    scale: Option<Scale>,
    seed: u64,
    max_cluster: u32,
    model: MotionModel,
) -> nbody::SceneArgs {
    let stars = o.stars.unwrap_or(match scale {
        Some(Scale::Paper) => 10_000,
        None => 100_000,
        Some(Scale::Large) => 1_000_000,
    });
    nbody::SceneArgs {
        kind: if matches!(sn, SceneName::Galaxy) {
            nbody::Kind::Galaxy
        } else {
            nbody::Kind::Plummer
        },
        stars,
        seed,
        max_cluster,
        heavy_max_cluster: o.heavy_max_cluster,
        softening: o.softening,
        breadth: o.breadth,
        cell_breadths: o.galaxy_cell_breadths,
        bypass: !o.no_bypass,
        model,
    }
}

fn main() {
    if let Err(e) = real_main() {
        eprintln!("slod: {e}");
        std::process::exit(2);
    }
}

fn real_main() -> std::result::Result<(), Box<dyn std::error::Error>> {
    match Cli::parse().command {
        Command::Run {
            scene: sn @ (SceneName::Galaxy | SceneName::Plummer),
            no_slod,
            direct,
            theta,
            quadrupole,
            energy_every,
            nbody: o,
            max_cluster,
            seconds,
            scale,
            seed,
            json,
            flamegraph,
            model,
            positions_out,
            save,
            load,
            ..
        } => {
            let a = nbody_args(
                sn,
                &o,
                scale,
                seed,
                max_cluster,
                model.unwrap_or(MotionModel::Rigid),
            );
            let guard = start_profile(flamegraph.is_some())?;
            nbody::run(
                &a,
                no_slod,
                direct,
                theta,
                quadrupole,
                seconds,
                energy_every,
                json.as_deref(),
                positions_out.as_deref(),
                save.as_deref(),
                load.as_deref(),
            )?;
            finish_profile(guard, flamegraph.as_deref())?;
        }
        Command::Run {
            scene: sn @ (SceneName::Fountain | SceneName::Cones),
            no_slod,
            max_cluster,
            seconds,
            scale,
            seed,
            first_particle_velocity,
            cell_breadths,
            emitter_max_cluster,
            model,
            split_rule,
            json,
            flamegraph,
            budget_ms,
            governor,
            positions_out,
            save,
            load,
            ..
        } => {
            if no_slod && budget_ms.is_some() {
                return Err("--budget-ms governs SLOD's cluster sizes; it needs SLOD".into());
            }
            if no_slod && (save.is_some() || load.is_some()) {
                return Err("--save and --load keep a SLOD simulation; they need SLOD".into());
            }
            let scale = scale.unwrap_or(Scale::Paper);
            let opts = FountainOpts {
                model: model.unwrap_or_default(),
                split_rule,
                first_particle_velocity,
                cell_breadths,
                emitter_max_cluster,
            };
            let scene = field_scene(sn, scale, seed, max_cluster, &opts)?;
            let guard = start_profile(flamegraph.is_some())?;
            let frames = if no_slod {
                let gbs = slod::bandwidth::triad_gbs(1 << 25, 5);
                println!("memory bandwidth (parallel triad): {gbs:.1} GB/s");
                let mut sim = BaselineSim::new(&scene)?;
                run(
                    &mut sim,
                    &scene,
                    seconds,
                    |_| (0, 0, 0, 0),
                    |_, _| Ok(None),
                    Some(gbs),
                    positions_out.as_deref(),
                )?
            } else {
                let mut sim = match &load {
                    Some(path) => {
                        SlodSim::load(std::io::BufReader::new(std::fs::File::open(path)?))?
                    }
                    None => SlodSim::new(&scene)?,
                };
                let base = (0..scene.rois.len())
                    .map(|r| sim.roi_params(r))
                    .collect::<slod::Result<Vec<_>>>()?;
                let mut gov = budget_ms
                    .map(|b| {
                        let sizes = base.iter().map(|p| p.max_cluster).collect();
                        Governor::new(b, governor, sizes, GOVERNOR_MAX_CLUSTER)
                    })
                    .transpose()?;
                let frames = run(
                    &mut sim,
                    &scene,
                    seconds,
                    |s: &SlodSim| {
                        let st = s.tree.stats;
                        (
                            st.bottom_up_hops,
                            st.top_down_searches,
                            st.merges,
                            st.splits,
                        )
                    },
                    |s: &mut SlodSim, c: &FrameCost| -> slod::Result<Governed> {
                        let Some(g) = gov.as_mut() else {
                            return Ok(None);
                        };
                        let settings = g.observe(c);
                        s.apply_governor(&base, &settings)?;
                        Ok(Some((g.budget_ms(), settings.max_cluster)))
                    },
                    None,
                    positions_out.as_deref(),
                )?;
                if let Some(path) = &save {
                    sim.save(std::io::BufWriter::new(std::fs::File::create(path)?))?;
                    println!(
                        "saved the simulation at t = {:.3} s to {}",
                        sim.time(),
                        path.display()
                    );
                }
                frames
            };
            finish_profile(guard, flamegraph.as_deref())?;
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_string_pretty(&frames)?)?;
                println!("wrote {} frames to {}", frames.len(), path.display());
            }
        }
        Command::Compare {
            scene,
            sizes,
            seconds,
            scale,
            seed,
            nbody: o,
            out,
            direct_steps,
            split_rule,
            budget_ms,
            camera,
        } => {
            let name = match scene {
                SceneName::Fountain => "fountain",
                SceneName::Galaxy => "galaxy",
                SceneName::Plummer => "plummer",
                SceneName::Cones => "cones",
            };
            if budget_ms.is_some() && !matches!(scene, SceneName::Fountain | SceneName::Cones) {
                return Err("--budget-ms governs the fountain; the N-body scenes have none".into());
            }
            let dir = out.unwrap_or_else(|| format!("out/compare-{name}").into());
            let report = if let SceneName::Fountain | SceneName::Cones = scene {
                compare::fountain(
                    matches!(scene, SceneName::Cones),
                    &sizes,
                    seconds.unwrap_or(15.0),
                    scale.unwrap_or(Scale::Paper),
                    seed,
                    split_rule,
                    budget_ms,
                    camera,
                    &dir,
                )?
            } else {
                let a = nbody_args(scene, &o, scale, seed, 1, MotionModel::Rigid);
                compare::nbody(
                    &a,
                    &sizes,
                    seconds.unwrap_or(1.0),
                    direct_steps,
                    camera,
                    &dir,
                )?
            };
            compare::print(&report, &dir);
        }
        Command::Demo { out } => {
            let sizes = [8, 16, 32, 64];
            let t = Instant::now();
            println!("slod demo: the fountain (paper scale, 15 s) and a 10,000-star galaxy (4 time units), every setting side by side");
            let dir = out.join("fountain");
            let f = compare::fountain(
                false,
                &sizes,
                15.0,
                Scale::Paper,
                1,
                SplitRule::default(),
                None,
                None,
                &dir,
            )?;
            compare::print(&f, &dir);
            let dir = out.join("galaxy");
            let g = compare::nbody(&compare::demo_galaxy(1), &sizes, 4.0, 0, None, &dir)?;
            compare::print(&g, &dir);
            println!(
                "\ndemo finished in {:.0} s; pictures in {}/fountain and {}/galaxy",
                t.elapsed().as_secs_f64(),
                out.display(),
                out.display()
            );
        }
        Command::Bandwidth => {
            println!(
                "{:.1} GB/s (parallel triad, best of 5, 3 x 128 MiB)",
                slod::bandwidth::triad_gbs(1 << 25, 5)
            );
        }
    }
    Ok(())
}

/// Largest background cluster size the governor may set.
const GOVERNOR_MAX_CLUSTER: u32 = 512;

fn run<S: FieldSim>(
    sim: &mut S,
    scene: &Scene,
    seconds: f64,
    counters: impl Fn(&S) -> (u64, u64, u64, u64),
    mut govern: impl FnMut(&mut S, &FrameCost) -> slod::Result<Governed>,
    bandwidth: Option<f64>,
    positions_out: Option<&std::path::Path>,
) -> std::result::Result<Vec<Frame>, Box<dyn std::error::Error>> {
    let steps = ((seconds / f64::from(scene.dt)).round() as usize).max(1);
    let mut out = [Vec::new(), Vec::new(), Vec::new()];
    let mut frames = Vec::with_capacity(steps);
    let mut next_print = 1.0;
    let pb = compare::bar(steps, &scene.name);
    for _ in 0..steps {
        sim.step();
        pb.inc(1);
        let t = Instant::now();
        sim.extract_positions(&mut out);
        std::hint::black_box(&out);
        let extraction_ms = t.elapsed().as_secs_f64() * 1e3;
        let tm = sim.timings();
        let (bottom_up_hops, top_down_searches, merges, splits) = counters(sim);
        let particles = sim.particles();
        let clusters = sim.bodies();
        let n = sim.counts();
        let [ns_per_cluster, ns_per_birth, ns_per_death, ns_per_relocation] = n.ns_per_item(&tm);
        let governed = govern(sim, &FrameCost::of_step(&tm, &n))?;
        let f = Frame {
            time: sim.time(),
            particles,
            clusters,
            mean_cluster_size: particles as f64 / clusters.max(1) as f64,
            step_ms: tm.total(),
            spawn_ms: tm.spawn_ms,
            dynamics_ms: tm.dynamics_ms,
            cull_ms: tm.cull_ms,
            relocation_ms: tm.relocation_ms,
            extraction_ms,
            births: n.births,
            deaths: n.deaths,
            relocations: n.relocations,
            ns_per_cluster,
            ns_per_birth,
            ns_per_death,
            ns_per_relocation,
            bottom_up_hops,
            top_down_searches,
            merges,
            splits,
            penetrations: slod::collider::penetrations(&scene.colliders, &out),
            budget_ms: governed.as_ref().map(|g| g.0),
            frame_ms: tm.total(),
            max_cluster: governed.as_ref().and_then(|g| g.1.last().copied()),
            roi_max_cluster: governed.map(|g| g.1),
        };
        if f.time + 1e-9 >= next_print {
            next_print += 1.0;
            let mut line = format!(
                "t={:5.2}s particles={:8} clusters={:8} mean size={:6.2}  step {:7.3} ms (spawn {:.3}, dynamics {:.3}, cull {:.3}, relocation {:.3}) extraction {:.3} ms",
                f.time, f.particles, f.clusters, f.mean_cluster_size, f.step_ms, f.spawn_ms, f.dynamics_ms, f.cull_ms, f.relocation_ms, f.extraction_ms
            );
            let ns = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.0}"));
            line += &format!(
                "  births {} ({} ns each), deaths {} ({} ns), relocations {} ({} ns), {} ns a body",
                f.births,
                ns(f.ns_per_birth),
                f.deaths,
                ns(f.ns_per_death),
                f.relocations,
                ns(f.ns_per_relocation),
                ns(f.ns_per_cluster)
            );
            if let (Some(b), Some(k)) = (f.budget_ms, f.max_cluster) {
                line += &format!("  budget {b:.3} ms, max cluster {k}");
            }
            if let Some(gbs) = bandwidth {
                let bytes = (particles * BYTES_PER_PARTICLE) as f64;
                line += &format!(
                    "  dynamics moves {:.1} MB at {:.1} GB/s ({:.0}% of triad)",
                    bytes / 1e6,
                    bytes / (f.dynamics_ms * 1e6),
                    100.0 * bytes / (f.dynamics_ms * 1e6) / gbs
                );
            }
            // `suspend`, not `ProgressBar::println`: the latter prints nothing when the bar is
            // hidden (output piped to a file).
            pb.suspend(|| println!("{line}"));
        }
        frames.push(f);
    }
    pb.finish_and_clear();
    print_steady_state(&frames);
    print_governed(&frames);
    if let Some(path) = positions_out {
        let mut p = Particles::default();
        sim.snapshot(&mut p);
        let mut order: Vec<usize> = (0..p.len()).collect();
        order.sort_unstable_by_key(|&i| p.id[i]);
        let pos: [Vec<f32>; 3] =
            std::array::from_fn(|a| order.iter().map(|&i| p.pos[a][i]).collect());
        write_positions(path, &pos)?;
    }
    Ok(frames)
}

/// Writes positions (already in id order) as little-endian `f32` x, y, z per particle.
pub fn write_positions(path: &std::path::Path, pos: &[Vec<f32>; 3]) -> std::io::Result<()> {
    let mut bytes = Vec::with_capacity(pos[0].len() * 12);
    for i in 0..pos[0].len() {
        for axis in pos {
            bytes.extend_from_slice(&axis[i].to_le_bytes());
        }
    }
    std::fs::write(path, bytes)?;
    println!(
        "wrote {} positions (sorted by id, f32 LE x y z) to {}",
        pos[0].len(),
        path.display()
    );
    Ok(())
}

/// With a governor: how well it held the budget after the first second (frames within
/// 1.1 B), and the background size's range over the last 3 s.
fn print_governed(frames: &[Frame]) {
    let Some(b) = frames.iter().find_map(|f| f.budget_ms) else {
        return;
    };
    let after: Vec<&Frame> = frames.iter().filter(|f| f.time > 1.0).collect();
    let within = after.iter().filter(|f| f.frame_ms <= 1.1 * b).count();
    let end = frames.last().map_or(0.0, |f| f.time);
    let ks: Vec<u32> = frames
        .iter()
        .filter(|f| f.time > end - 3.0)
        .filter_map(|f| f.max_cluster)
        .collect();
    let (lo, hi) = (
        ks.iter().min().copied().unwrap_or(0),
        ks.iter().max().copied().unwrap_or(0),
    );
    println!(
        "governor: budget {b:.3} ms; after the first second {within} of {} frames ({:.1} %) within 1.1 B; background max cluster {lo}..{hi} over the last 3 s",
        after.len(),
        100.0 * within as f64 / after.len().max(1) as f64
    );
}

/// Medians over the last 3 simulated seconds (the whole run if shorter): where a step's time
/// goes once the scene is steady, per phase and per item.
fn print_steady_state(frames: &[Frame]) {
    let Some(end) = frames.last().map(|f| f.time) else {
        return;
    };
    let last: Vec<&Frame> = frames.iter().filter(|f| f.time > end - 3.0).collect();
    let med = |g: &dyn Fn(&Frame) -> f64| {
        let mut v: Vec<f64> = last.iter().map(|f| g(f)).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let ns = |g: &dyn Fn(&Frame) -> Option<f64>| {
        let mut v: Vec<f64> = last.iter().filter_map(|f| g(f)).collect();
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2)
            .map_or("-".to_string(), |x| format!("{x:.0}"))
    };
    println!(
        "median of the last {} steps: step {:.3} ms (spawn {:.3}, dynamics {:.3}, cull {:.3}, relocation {:.3}), extraction {:.3} ms; {:.0} particles in {:.0} bodies; births {:.0} ({} ns each), deaths {:.0} ({} ns), relocations {:.0} ({} ns), {} ns a body",
        last.len(),
        med(&|f| f.step_ms),
        med(&|f| f.spawn_ms),
        med(&|f| f.dynamics_ms),
        med(&|f| f.cull_ms),
        med(&|f| f.relocation_ms),
        med(&|f| f.extraction_ms),
        med(&|f| f.particles as f64),
        med(&|f| f.clusters as f64),
        med(&|f| f.births as f64),
        ns(&|f| f.ns_per_birth),
        med(&|f| f.deaths as f64),
        ns(&|f| f.ns_per_death),
        med(&|f| f.relocations as f64),
        ns(&|f| f.ns_per_relocation),
        ns(&|f| f.ns_per_cluster),
    );
}

/// Median (upper middle) of `v`, sorted in place; NaN for no values.
pub(crate) fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

#[cfg(feature = "profile")]
type Guard = Option<pprof::ProfilerGuard<'static>>;
/// Stands in for the profiler guard in builds without the `profile` feature.
#[cfg(not(feature = "profile"))]
struct Guard;

#[cfg(feature = "profile")]
fn start_profile(on: bool) -> std::result::Result<Guard, Box<dyn std::error::Error>> {
    Ok(if on {
        Some(
            pprof::ProfilerGuardBuilder::default()
                .frequency(250)
                .build()?,
        )
    } else {
        None
    })
}

#[cfg(not(feature = "profile"))]
fn start_profile(on: bool) -> std::result::Result<Guard, Box<dyn std::error::Error>> {
    if on {
        return Err("--flamegraph needs a build with `--features profile`".into());
    }
    Ok(Guard)
}

#[cfg(feature = "profile")]
fn finish_profile(
    guard: Guard,
    path: Option<&std::path::Path>,
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    if let (Some(g), Some(path)) = (guard, path) {
        let report = g.report().build()?;
        report.flamegraph(std::fs::File::create(path)?)?;
        println!("wrote flamegraph to {}", path.display());
    }
    Ok(())
}

#[cfg(not(feature = "profile"))]
fn finish_profile(
    _: Guard,
    _: Option<&std::path::Path>,
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    Ok(())
}
