//! slod inside a game loop: a custom sparks effect (one emitter, gravity and drag, a floor),
//! stepped at the engine's variable frame time, with a fine ROI that follows the player each
//! frame, positions copied into an interleaved vertex buffer, and the event queue read.
//!
//! ```sh
//! cargo run --release --example game_loop
//! ```

use slod::prelude::*;
use slod::system::Event;

fn main() -> slod::Result<()> {
    // The effect: sparks from a nozzle, clustered coarsely far away and finely near the player.
    let sparks = Emitter::new(
        EmitterSpec {
            position: Vec3::new(0.0, 1.0, 0.0),
            direction: Vec3::Y,
            spread: 0.5,
            speed: 6.0,
            speed_jitter: 0.2,
            rate: 4_000.0,
            lifetime: 2.0,
            lifetime_jitter: 0.3,
            mass: 1e-3,
            start: 0.0,
        },
        7,
    )?;
    let world = Aabb::new(Vec3::new(-10.0, 0.0, -10.0), Vec3::new(10.0, 10.0, 10.0));
    let near = Roi::new(
        "near the player",
        Region::Box(Aabb::around(Vec3::ZERO, 2.0)),
        RoiParams::new(2, 0.1, 0.5, 1.5)?,
    )?;
    let background = Roi::new(
        "background",
        Region::Everywhere { grid: world },
        RoiParams::new(32, 0.5, 0.5, 1.5)?,
    )?;
    let forces = FieldForces::new(Vec3::new(0.0, -9.81, 0.0), Some(0.05), None)?;
    let scene = Scene::builder(1.0 / 60.0, forces) // checked in build()
        .emitter(sparks)
        .floor(0.0)
        .roi(near)
        .roi(background) // the last ROI covers all space
        .model(MotionModel::Linear)
        .build()?;
    let mut sim = SlodSim::new(&scene)?;
    sim.record_events(true);
    let mut vertex_buffer: Vec<[f32; 3]> = Vec::new();
    let (mut born, mut died, mut merges) = (0u64, 0u64, 0u64);
    for frame in 0..600 {
        // The engine's frame time wobbles between 60 and 120 Hz.
        let dt = if frame % 3 == 0 {
            1.0 / 120.0
        } else {
            1.0 / 60.0
        };
        // The player walks round the nozzle; the fine ROI goes with them.
        let a = frame as f32 * 0.01;
        let player = Vec3::new(3.0 * a.cos(), 1.5, 3.0 * a.sin());
        sim.set_roi_region(0, Region::Box(Aabb::around(player, 2.0)))?;
        sim.step(dt)?;
        sim.positions_interleaved(&mut vertex_buffer); // upload this to the GPU
        for e in sim.drain_events() {
            match e {
                Event::Born { count, .. } => born += count,
                Event::Died { .. } => died += 1,
                Event::Merged(_) => merges += 1,
                Event::Split { .. } => {}
            }
        }
        if frame % 120 == 119 {
            println!(
                "t = {:5.2} s: {:6} sparks in {:5} clusters, buffer of {} vertices",
                sim.time(),
                sim.particles(),
                sim.clusters(),
                vertex_buffer.len()
            );
        }
    }
    println!("events: {born} born, {died} died, {merges} merges");
    assert_eq!(
        born - died,
        sim.particles() as u64,
        "every spark accounted for"
    );
    Ok(())
}
