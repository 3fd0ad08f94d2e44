//! A Bevy `App` with `MinimalPlugins`, stepped frame by frame at a fixed 60 Hz clock: the
//! plugin's particles equal the library's run of the same scene and steps, bit for bit; the
//! SLOD switch, the camera link and the budget work through their resources.

use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use bevy_slod::{SlodBudget, SlodParticles, SlodPlugin, SlodSimulation, SlodView};
use slod::scene::fountain::{fountain, FountainConfig};
use slod::system::{Simulation, SlodSim};
use std::time::Duration;

const FRAMES: usize = 120;

fn app() -> App {
    let mut app = App::new();
    app.add_plugins(MinimalPlugins)
        .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f64(
            1.0 / 60.0,
        )))
        .add_plugins(SlodPlugin::new(
            fountain(&FountainConfig::default()).unwrap(),
        ));
    app
}

#[test]
fn the_plugin_steps_the_library_simulation_frame_by_frame() {
    let mut app = app();
    for _ in 0..FRAMES {
        app.update();
    }
    let p = app.world().resource::<SlodParticles>();
    let dt = Duration::from_secs_f64(1.0 / 60.0).as_secs_f64();
    let steps = (p.time / dt).round() as usize;
    assert!(
        steps + 2 >= FRAMES && steps <= FRAMES,
        "{steps} steps in {FRAMES} frames"
    );
    // The library alone, the same steps.
    let mut sim = SlodSim::new(&fountain(&FountainConfig::default()).unwrap()).unwrap();
    for _ in 0..steps {
        sim.step(dt).unwrap();
    }
    let mut expected = Vec::new();
    sim.positions_interleaved(&mut expected);
    assert!(expected.len() > 500, "the fountain is running");
    assert_eq!(p.positions.len(), sim.particles());
    assert_eq!(p.positions, expected, "bit for bit");
    assert_eq!(p.clusters.len(), p.positions.len());
    assert_eq!(p.cluster_count, sim.clusters());
}

#[test]
fn the_switch_the_camera_and_the_budget_go_through_resources() {
    let mut app = app();
    for _ in 0..30 {
        app.update();
    }
    let slod_clusters = app.world().resource::<SlodParticles>().cluster_count;
    app.world_mut()
        .resource_mut::<SlodSimulation>()
        .set_slod(false);
    app.update();
    let p = app.world().resource::<SlodParticles>();
    assert_eq!(
        p.cluster_count,
        p.positions.len(),
        "no SLOD: every particle its own"
    );
    assert!(p.clusters.is_empty());
    assert!(slod_clusters < p.positions.len(), "SLOD clustered");
    // The camera moves ROIs 0 and 1 to what it sees; ROIs that are not there are an error,
    // kept for the game to read.
    let cam = slod::view::Camera::new(
        slod::glam::Vec3::new(0.0, 3.0, 12.0),
        slod::glam::Vec3::new(0.0, 3.0, 0.0),
        0.8,
        1.5,
        0.1,
        40.0,
    )
    .unwrap();
    app.world_mut().resource_mut::<SlodView>().camera = Some(cam);
    app.update();
    let mut sim = app.world_mut().resource_mut::<SlodSimulation>();
    assert!(sim.last_error.is_none(), "{:?}", sim.last_error);
    let region = sim.slod_mut().tree().rois()[0].roi.region;
    assert!(
        matches!(region, slod::roi::Region::Cone { .. }),
        "{region:?}"
    );
    app.world_mut().resource_mut::<SlodView>().first_roi = 3;
    app.update();
    assert!(app
        .world()
        .resource::<SlodSimulation>()
        .last_error
        .is_some());
    app.world_mut().resource_mut::<SlodView>().camera = None;
    app.world_mut()
        .resource_mut::<SlodSimulation>()
        .set_slod(true);
    app.world_mut().resource_mut::<SlodBudget>().budget_ms = Some(0.05);
    for _ in 0..5 {
        app.update();
    }
    let sim = app.world().resource::<SlodSimulation>();
    assert!(sim.last_error.is_none(), "{:?}", sim.last_error);
    assert!(app.world().resource::<SlodBudget>().last_step_ms > 0.0);
}
