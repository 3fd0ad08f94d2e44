//! The `slod` program: run a scene with or without SLOD, compare every setting side by side,
//! or run the demo.

use clap::{Parser, Subcommand};
use slod::compare::scenes::{self, field_scene, FieldArgs, FieldKind, Kind, SceneArgs};
use slod::compare::{self, profile, run};
use slod::governor::Policy;
use slod::motion::{MotionModel, SplitRule};
use slod::scene::fountain::Scale;
use slod::view::CameraPath;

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

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum SceneName {
    /// The three-stream fountain (field system).
    Fountain,
    /// The rotating disk galaxy (N-body, mass-partitioned).
    Galaxy,
    /// An equal-mass Plummer sphere (N-body).
    Plummer,
    /// Two streams falling on two cones, one with a fine ROI (Fig. 7; field system).
    Cones,
    /// Snow blown through turbulent (curl-noise) wind (field system; paper about 20,000 live
    /// particles, large about 1,000,000).
    Storm,
}

/// The options of `slod compare`.
#[derive(clap::Args)]
struct CompareArgs {
    #[command(flatten)]
    which: Which,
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
    /// N-body: the SLOD engines' Barnes-Hut opening angle (the speed reference stays
    /// Barnes-Hut at θ = 0.5; rows at another angle say so in their label).
    #[arg(long, value_parser = positive_finite, default_value_t = 0.5)]
    slod_theta: f64,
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
}

/// The options of `slod run`.
#[derive(clap::Args)]
struct RunArgs {
    #[command(flatten)]
    which: Which,
    /// Simulate every particle with the dedicated baseline loop.
    #[arg(long)]
    no_slod: bool,
    /// Field scenes: turn `auto` mode off, so that the ROIs cluster as configured even where
    /// it costs more than simulating every particle (a governor turns it off too).
    #[arg(long)]
    no_auto: bool,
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
    /// Simulated seconds (time units for N-body scenes; default 15, or the file's).
    #[arg(long, value_parser = positive_finite)]
    seconds: Option<f64>,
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
    /// Write the per-frame records here as a JSON array (one record a line, written as the
    /// run goes).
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
}

/// A built-in scene by name, or a scene file.
#[derive(clap::Args, Clone)]
struct Which {
    /// The scene (or --scene FILE).
    scene: Option<SceneName>,
    /// A scene file (TOML; see `slod scene dump`).
    #[arg(long = "scene", conflicts_with = "scene")]
    scene_file: Option<std::path::PathBuf>,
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
    /// Heavy clusters ignore the light ones (§6.1's bypass of the lighter subtree; off by
    /// default: the light band's pull matters to the heavy stars' orbits).
    #[arg(long)]
    bypass: bool,
    /// Galaxy, linear model: heavy stars within this many cluster radii act on each of a
    /// cluster's members (the near field: exact pairs within 1.5 radii, a second-order
    /// expansion about the centre beyond; default 3 up to 10,000 stars, falling as
    /// sqrt(10^4 / stars) to 1 from 90,000 on; 0 for none: clusters with a heavy star inside
    /// are halved instead).
    #[arg(long)]
    near_field: Option<f64>,
    /// Galaxy, linear model: most steps between a cluster's near-field evaluations, each
    /// kicking with the impulse of the steps around it, the interval chosen per cluster from
    /// its residual and nearest perturber (default: 0.08 time units of steps, 8 at dt = 0.01;
    /// 1 evaluates every step).
    #[arg(long)]
    near_every: Option<u32>,
}

#[derive(Subcommand)]
enum Command {
    /// Run one scene, printing a line about once per simulated second.
    Run(Box<RunArgs>),
    /// Run the reference and every setting side by side (one seed, steps interleaved) and
    /// write speed against error: report.json, report.csv and PNG pictures.
    Compare(Box<CompareArgs>),
    /// The demo: `compare` for the paper-scale fountain and storm and a 10,000-star galaxy
    /// (about a minute on 2 cores).
    Demo {
        /// Output folder.
        #[arg(long, default_value = "out/demo")]
        out: std::path::PathBuf,
    },
    /// Measure memory bandwidth with a parallel triad.
    Bandwidth,
    /// A live window: SLOD on and off (S), clusters tinted (C), ROI outlines (R), the frame
    /// time and the governor's budget; drag to orbit (feature `viewer`).
    #[cfg(feature = "viewer")]
    View {
        #[command(flatten)]
        which: Which,
        /// Render --frames frames off-screen, write this PNG and exit.
        #[arg(long)]
        screenshot: Option<std::path::PathBuf>,
        /// Frames before the screenshot.
        #[arg(long, default_value_t = 120)]
        frames: usize,
        /// Hold this frame budget (ms) over the SLOD engine.
        #[arg(long, value_parser = positive_finite)]
        budget_ms: Option<f64>,
    },
    /// Scene files: `slod scene dump NAME` writes a built-in scene (fountain, cones, storm,
    /// galaxy, plummer) as TOML.
    Scene {
        #[arg(value_parser = ["dump"])]
        action: String,
        name: String,
    },
}

/// A finite number > 0 (simulated times: an infinite one would never end).
fn positive_finite(s: &str) -> Result<f64, String> {
    s.parse::<f64>()
        .ok()
        .filter(|v| v.is_finite() && *v > 0.0)
        .ok_or(format!("{s:?} is not a finite number > 0"))
}

/// A finite number >= 0.
fn non_negative_finite(s: &str) -> Result<f64, String> {
    positive_finite(s).or_else(|e| {
        if s.parse() == Ok(0.0) {
            Ok(0.0)
        } else {
            Err(e)
        }
    })
}

fn nbody_args(
    sn: SceneName,
    o: &NbodyOpts,
    scale: Option<Scale>,
    seed: u64,
    max_cluster: u32,
    model: MotionModel,
) -> SceneArgs {
    let kind = match sn {
        SceneName::Galaxy => Kind::Galaxy,
        _ => Kind::Plummer,
    };
    SceneArgs {
        stars: o.stars.unwrap_or(scenes::stars_for(scale)),
        seed,
        max_cluster,
        heavy_max_cluster: o.heavy_max_cluster,
        softening: o.softening,
        breadth: o.breadth,
        cell_breadths: o.galaxy_cell_breadths,
        bypass: o.bypass,
        near_field: o.near_field,
        near_every: o.near_every,
        model,
        ..SceneArgs::new(kind)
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
        Command::Run(r) => {
            let guard = profile::start(r.flamegraph.is_some())?;
            let how = run::FieldRun {
                no_slod: r.no_slod,
                no_auto: r.no_auto,
                seconds: r.seconds.unwrap_or(15.0),
                budget: r.budget_ms.map(|b| (b, r.governor)),
                positions_out: r.positions_out.clone(),
                save: r.save.clone(),
                load: r.load.clone(),
                json: r.json.clone(),
            };
            let nb = run::NbodyRun {
                no_slod: r.no_slod,
                direct: r.direct,
                theta: r.theta,
                quadrupole: r.quadrupole,
                seconds: how.seconds,
                energy_every: r.energy_every,
                positions_out: how.positions_out.clone(),
                save: how.save.clone(),
                load: how.load.clone(),
                json: how.json.clone(),
            };
            match (r.which.scene, &r.which.scene_file) {
                (None, Some(path)) => run::file(path, r.seconds, &how)?,
                // A snapshot says what it holds: a field or N-body SLOD one runs on by itself.
                // Its header alone picks the engine, whose load then checks the whole file
                // (any other header goes to the field engine, whose load says why).
                (None, None) if r.load.is_some() => {
                    let path = r.load.as_deref().expect("guarded");
                    let file =
                        std::fs::File::open(path).map_err(|e| slod::SlodError::io(path, &e))?;
                    match slod::snapshot::peek(file).map(|h| h.kind) {
                        Ok(slod::snapshot::EngineKind::NbodySlod) => run::nbody_snapshot(&nb)?,
                        _ => run::field_snapshot(&how)?,
                    }
                }
                (None, None) => return Err("give a scene name, --scene FILE or --load F".into()),
                (Some(sn @ (SceneName::Galaxy | SceneName::Plummer)), _) => {
                    let model = r.model.unwrap_or(MotionModel::Rigid);
                    let a = nbody_args(sn, &r.nbody, r.scale, r.seed, r.max_cluster, model);
                    let sc = scenes::scene(&a, a.max_cluster)?;
                    let name = scenes::nbody_framing(a.kind).name;
                    run::nbody(&sc, name, &nb)?;
                }
                (Some(sn), _) => {
                    let kind = match sn {
                        SceneName::Cones => FieldKind::Cones,
                        SceneName::Storm => FieldKind::Storm,
                        _ => FieldKind::Fountain,
                    };
                    let a = FieldArgs {
                        scale: r.scale.unwrap_or(Scale::Paper),
                        seed: r.seed,
                        max_cluster: r.max_cluster,
                        model: r.model.unwrap_or_default(),
                        split_rule: r.split_rule,
                        first_particle_velocity: r.first_particle_velocity,
                        cell_breadths: r.cell_breadths,
                        emitter_max_cluster: r.emitter_max_cluster,
                        ..FieldArgs::new(kind)
                    };
                    let name = scenes::field_framing(kind).name;
                    run::field(&field_scene(&a)?, name, &how)?;
                }
            }
            profile::finish(guard, r.flamegraph.as_deref())?;
        }
        Command::Compare(args) => {
            let CompareArgs {
                which: Which { scene, scene_file },
                sizes,
                seconds,
                scale,
                seed,
                nbody: o,
                out,
                direct_steps,
                slod_theta,
                split_rule,
                budget_ms,
                camera,
            } = *args;
            let name = match (scene, &scene_file) {
                (Some(sn), _) => format!("{sn:?}").to_lowercase(),
                (None, Some(p)) => p
                    .file_stem()
                    .map_or("scene".into(), |s| s.to_string_lossy().into()),
                (None, None) => return Err("give a scene name or --scene FILE".into()),
            };
            let dir = out.unwrap_or_else(|| format!("out/compare-{name}").into());
            let report = match scene {
                None => {
                    let path = scene_file.as_deref().expect("checked above");
                    compare::file(path, &sizes, seconds, direct_steps, budget_ms, camera, &dir)?
                }
                Some(sn @ (SceneName::Fountain | SceneName::Cones)) => {
                    let cones = matches!(sn, SceneName::Cones);
                    let (secs, scale) = (seconds.unwrap_or(15.0), scale.unwrap_or(Scale::Paper));
                    compare::fountain(
                        cones, &sizes, secs, scale, seed, split_rule, budget_ms, camera, &dir,
                    )?
                }
                Some(SceneName::Storm) => {
                    let (secs, scale) = (seconds.unwrap_or(15.0), scale.unwrap_or(Scale::Paper));
                    compare::storm(
                        &sizes, secs, scale, seed, split_rule, budget_ms, camera, &dir,
                    )?
                }
                Some(sn) if budget_ms.is_none() => {
                    let a = nbody_args(sn, &o, scale, seed, 1, MotionModel::Rigid);
                    let secs = seconds.unwrap_or(1.0);
                    compare::nbody(&a, &sizes, secs, direct_steps, slod_theta, camera, &dir)?
                }
                Some(_) => return Err("--budget-ms governs field scenes; N-body has none".into()),
            };
            compare::print(&report, &dir);
        }
        Command::Demo { out } => compare::demo(&out)?,
        Command::Scene { name, .. } => print!("{}", scenes::dump(&name)?),
        #[cfg(feature = "viewer")]
        Command::View {
            which: w,
            screenshot,
            frames,
            budget_ms,
        } => {
            let name = w.scene.map(|s| format!("{s:?}").to_lowercase());
            let shot = screenshot.map(|p| (p, frames));
            slod::viewer::command(name.as_deref(), w.scene_file.as_deref(), shot, budget_ms)?;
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
