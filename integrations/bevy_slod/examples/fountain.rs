//! The fountain in a Bevy window (feature `render`): particles drawn as gizmo points, tinted by
//! cluster; `S` switches SLOD on and off, `C` the tint; the camera circles the fountain.
//!
//! ```sh
//! cargo run --release -p bevy_slod --features render --example fountain
//! SLOD_SCREENSHOT=shot.png cargo run --release -p bevy_slod --features render --example fountain
//! ```
//!
//! With `SLOD_SCREENSHOT` set, the example saves the window after 180 frames and exits.

use bevy::prelude::*;
use bevy::render::view::screenshot::{save_to_disk, Screenshot};
use bevy_slod::{SlodParticles, SlodPlugin, SlodSimulation};
use slod::scene::fountain::{fountain, FountainConfig};

#[derive(Resource)]
struct Tint(bool);

fn main() {
    let scene = fountain(&FountainConfig::default()).expect("a valid fountain");
    App::new()
        .add_plugins(DefaultPlugins)
        .add_plugins(SlodPlugin::new(scene))
        .insert_resource(Tint(true))
        .add_systems(Startup, setup)
        .add_systems(Update, (keys, orbit, draw, screenshot))
        .run();
}

fn setup(mut commands: Commands) {
    commands.spawn((
        Camera3d::default(),
        Transform::from_xyz(0.0, 4.0, 14.0).looking_at(Vec3::new(0.0, 3.0, 0.0), Vec3::Y),
    ));
}

fn keys(input: Res<ButtonInput<KeyCode>>, mut sim: ResMut<SlodSimulation>, mut tint: ResMut<Tint>) {
    if input.just_pressed(KeyCode::KeyS) {
        let on = sim.slod_on();
        sim.set_slod(!on);
    }
    if input.just_pressed(KeyCode::KeyC) {
        tint.0 = !tint.0;
    }
}

fn orbit(time: Res<Time>, mut cams: Query<&mut Transform, With<Camera3d>>) {
    let a = 0.2 * time.elapsed_secs();
    for mut t in &mut cams {
        *t = Transform::from_xyz(14.0 * a.sin(), 4.0, 14.0 * a.cos())
            .looking_at(Vec3::new(0.0, 3.0, 0.0), Vec3::Y);
    }
}

fn draw(particles: Res<SlodParticles>, tint: Res<Tint>, mut gizmos: Gizmos) {
    for (i, p) in particles.positions.iter().enumerate() {
        let colour = match (tint.0, particles.clusters.get(i)) {
            (true, Some(&c)) => Color::hsl((c.wrapping_mul(47) % 360) as f32, 0.8, 0.6),
            _ => Color::WHITE,
        };
        gizmos.sphere(Vec3::from_array(*p), 0.02, colour);
    }
}

/// With `SLOD_SCREENSHOT=FILE`: saves the window at frame 180, exits at frame 200.
fn screenshot(mut commands: Commands, mut frame: Local<u32>, mut exit: MessageWriter<AppExit>) {
    let Some(path) = std::env::var_os("SLOD_SCREENSHOT") else {
        return;
    };
    *frame += 1;
    if *frame == 180 {
        commands
            .spawn(Screenshot::primary_window())
            .observe(save_to_disk(std::path::PathBuf::from(path)));
    }
    if *frame == 200 {
        exit.write(AppExit::Success);
    }
}
