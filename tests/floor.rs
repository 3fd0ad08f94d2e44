//! The floor kills at once: after every step no live particle is below it, whether its
//! cluster's floor test was due that step or waited on the descent bound
//! (`slod::dynamics::descent`), in still air (the fountain) and in gusts (the storm).

mod common;

use slod::motion::MotionModel;
use slod::prelude::*;
use slod::scene::storm::{storm, StormConfig};

/// Steps `scene` (auto off) and checks every live particle's height after each step.
fn nothing_below_the_floor(scene: &Scene, steps: usize) {
    let floor = scene.floor.expect("a scene with a floor");
    let mut sim = common::fixed(scene);
    let mut pos = Vec::new();
    let mut deaths = 0u64;
    for step in 0..steps {
        sim.advance().unwrap();
        deaths += sim.counts().deaths;
        sim.positions(&mut pos);
        // Extraction rounds through f32 frames: a millimetre of slack.
        if let Some(p) = pos.iter().find(|p| p.y < floor - 1e-3) {
            panic!("step {step}: a live particle at {p} is below the floor at {floor}");
        }
    }
    assert!(
        deaths > 1_000,
        "the floor was never reached ({deaths} deaths)"
    );
}

#[test]
fn fountain_particles_die_on_reaching_the_floor() {
    for model in [MotionModel::Linear, MotionModel::Rigid] {
        nothing_below_the_floor(&common::fountain_with(32, 3, model), 480);
    }
}

#[test]
fn storm_particles_die_on_reaching_the_floor() {
    for model in [MotionModel::Linear, MotionModel::Rigid] {
        let scene = storm(&StormConfig {
            max_cluster: 32,
            model,
            ..StormConfig::default()
        })
        .unwrap();
        nothing_below_the_floor(&scene, 900);
    }
}
