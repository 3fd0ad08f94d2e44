//! A Bevy plugin for slod: [`SlodPlugin`] steps a slod simulation each frame from Bevy's
//! [`Time`] and writes the live particles into the [`SlodParticles`] resource, which a renderer
//! draws (instanced quads, a point mesh, a GPU buffer).
//!
//! ```no_run
//! use bevy::prelude::*;
//! use bevy_slod::{SlodParticles, SlodPlugin};
//! use slod::scene::fountain::{fountain, FountainConfig};
//!
//! let scene = fountain(&FountainConfig::default()).expect("a valid fountain");
//! App::new()
//!     .add_plugins(MinimalPlugins)
//!     .add_plugins(SlodPlugin::new(scene))
//!     .add_systems(Update, |p: Res<SlodParticles>| println!("{} particles", p.positions.len()))
//!     .run();
//! ```
//!
//! * **SLOD on and off.** [`SlodSimulation::set_slod`] switches between the SLOD engine and
//!   the no-SLOD baseline, which both run from the same scene (so the switch shows the same
//!   moment).
//! * **Camera → view ROIs.** Put a camera in [`SlodView`] (from the Bevy camera's transform,
//!   say) and the two view ROIs starting at `first_roi` follow it before each step (§4).
//! * **Frame budget.** [`SlodBudget`] holds the governor's budget; while it is set the governor
//!   adjusts the ROIs' cluster sizes after each step (§5.2), and `last_step_ms` is there to draw.
//! * **Steps.** Each frame takes one step of Bevy's delta time, clamped to
//!   [`SlodSimulation::max_dt`] (a hitch does not become one huge step); a frame with no time
//!   (the first) takes none. Errors (a bad ROI from the user's camera, say) are kept in
//!   [`SlodSimulation::last_error`], not panics.

use bevy::prelude::*;
use slod::governor::{FrameCost, Governor, Policy};
use slod::roi::RoiParams;
use slod::scene::Scene;
use slod::system::{BaselineSim, Particles, Simulation, SlodSim};
use slod::view::Camera as SlodCamera;

/// The plugin: inserts [`SlodSimulation`], [`SlodParticles`], [`SlodView`] and [`SlodBudget`]
/// and steps the simulation in `Update`.
pub struct SlodPlugin {
    scene: Scene,
}

impl SlodPlugin {
    /// A plugin for `scene` (a field scene: built in Rust, or read from a scene file).
    pub fn new(scene: Scene) -> Self {
        Self { scene }
    }

    /// A plugin for the field scene in the TOML file at `path`.
    pub fn from_file(path: &std::path::Path) -> slod::Result<Self> {
        match slod::scene::file::SceneFile::read(path)?.scene {
            slod::scene::file::Described::Field(scene) => Ok(Self::new(scene)),
            slod::scene::file::Described::Nbody(_) => Err(slod::SlodError::Incompatible {
                option: "SlodPlugin::from_file",
                why: "the plugin runs field scenes",
            }),
        }
    }
}

impl Plugin for SlodPlugin {
    fn build(&self, app: &mut App) {
        let sim = SlodSimulation::new(&self.scene).unwrap_or_else(|e| {
            // The scene was checked when built; a failure here is the caller's bad scene.
            panic!("SlodPlugin: the scene is not valid: {e}")
        });
        app.insert_resource(sim)
            .init_resource::<SlodParticles>()
            .init_resource::<SlodView>()
            .init_resource::<SlodBudget>()
            .add_systems(Update, step_slod);
    }
}

/// The simulation: the SLOD engine and the no-SLOD baseline of one scene.
#[derive(Resource)]
pub struct SlodSimulation {
    slod: SlodSim,
    baseline: BaselineSim,
    use_slod: bool,
    base_params: Vec<RoiParams>,
    governor: Option<Governor>,
    /// The longest step a frame takes, s.
    pub max_dt: f64,
    /// The last error of a step or an ROI move (`None` after a clean frame).
    pub last_error: Option<slod::SlodError>,
}

impl SlodSimulation {
    /// Both engines for `scene`.
    pub fn new(scene: &Scene) -> slod::Result<Self> {
        let slod = SlodSim::new(scene)?;
        let base_params = (0..scene.rois.len())
            .map(|r| slod.roi_params(r))
            .collect::<slod::Result<_>>()?;
        Ok(Self {
            baseline: BaselineSim::new(scene)?,
            slod,
            use_slod: true,
            base_params,
            governor: None,
            max_dt: 1.0 / 20.0,
            last_error: None,
        })
    }

    /// Shows (and times) the SLOD engine when `on`, the baseline otherwise.
    pub fn set_slod(&mut self, on: bool) {
        self.use_slod = on;
    }

    /// Is the SLOD engine the one shown?
    pub fn slod_on(&self) -> bool {
        self.use_slod
    }

    /// The engine shown.
    pub fn shown(&self) -> &dyn Simulation<Timings = slod::system::StepTimings> {
        if self.use_slod {
            &self.slod
        } else {
            &self.baseline
        }
    }

    /// The SLOD engine (for its ROIs, emitters and events).
    pub fn slod_mut(&mut self) -> &mut SlodSim {
        &mut self.slod
    }
}

/// The live particles of the shown engine after this frame's step: what a renderer draws.
#[derive(Resource, Default)]
pub struct SlodParticles {
    /// Positions, in the order of `slod::system::Simulation::snapshot`.
    pub positions: Vec<[f32; 3]>,
    /// Each particle's cluster (a tint index; empty without SLOD).
    pub clusters: Vec<u32>,
    /// Clusters integrated.
    pub cluster_count: usize,
    /// Simulated time, s.
    pub time: f64,
    snapshot: Particles,
}

/// The camera the view ROIs follow, when set.
#[derive(Resource, Default)]
pub struct SlodView {
    /// The first of the two view ROIs (made by `slod::view::Camera::rois`).
    pub first_roi: usize,
    /// The camera this frame; `None` leaves the ROIs where they are.
    pub camera: Option<SlodCamera>,
}

/// The governor's frame budget.
#[derive(Resource, Default)]
pub struct SlodBudget {
    /// The budget, ms; `None`: no governor.
    pub budget_ms: Option<f64>,
    /// The last step's time, ms.
    pub last_step_ms: f64,
}

/// The `Update` system: the view ROIs follow the camera, one step of the frame's time, the
/// governor, then the particles out.
pub fn step_slod(
    time: Res<Time>,
    mut sim: ResMut<SlodSimulation>,
    mut out: ResMut<SlodParticles>,
    view: Res<SlodView>,
    mut budget: ResMut<SlodBudget>,
) {
    let dt = time.delta_secs_f64().min(sim.max_dt);
    let result = frame(&mut sim, dt, &view, &mut budget);
    sim.last_error = result.err();
    let SlodParticles {
        positions,
        clusters,
        snapshot,
        ..
    } = &mut *out;
    sim.shown().snapshot(snapshot);
    positions.clear();
    positions.extend(
        (0..snapshot.len()).map(|i| [snapshot.pos[0][i], snapshot.pos[1][i], snapshot.pos[2][i]]),
    );
    clusters.clone_from(&snapshot.owner);
    out.cluster_count = sim.shown().clusters();
    out.time = sim.shown().time();
}

fn frame(
    sim: &mut SlodSimulation,
    dt: f64,
    view: &SlodView,
    budget: &mut SlodBudget,
) -> slod::Result<()> {
    if let Some(cam) = &view.camera {
        sim.slod.set_camera(view.first_roi, cam)?;
    }
    if dt <= 0.0 {
        return Ok(());
    }
    sim.slod.step(dt)?;
    sim.baseline.step(dt)?;
    match (budget.budget_ms, sim.governor.as_mut()) {
        (Some(b), Some(g)) if g.budget_ms() != b => g.set_budget_ms(b)?,
        (Some(b), None) => {
            let sizes = sim.base_params.iter().map(|p| p.max_cluster).collect();
            sim.governor = Some(Governor::new(b, Policy::Model, sizes, 512)?);
        }
        (None, Some(_)) => sim.governor = None,
        _ => {}
    }
    if let Some(g) = sim.governor.as_mut() {
        let settings = g.observe(&FrameCost::of_step(&sim.slod.timings(), &sim.slod.counts()));
        let base = sim.base_params.clone();
        sim.slod.apply_governor(&base, &settings)?;
    }
    budget.last_step_ms = sim.shown().step_ms();
    Ok(())
}
