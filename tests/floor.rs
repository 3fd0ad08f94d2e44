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

/// In still air a cluster that reaches the floor is dissolved and its survivors finish the
/// fall loose (`src/system/field/floor.rs`); they die within a few steps, so they stay a small
/// share of the particles. Under the storm's turbulent wind clusters stay whole.
#[test]
fn clusters_reaching_the_floor_dissolve_in_still_air_only() {
    let mut sim = common::fixed(&common::fountain_with(32, 3, MotionModel::Linear));
    let mut most = 0;
    for _ in 0..480 {
        sim.advance().unwrap();
        most = most.max(sim.loose_particles());
    }
    let n = sim.particles();
    assert!(
        most > 0 && sim.loose_particles() > 0,
        "no cluster was dissolved at the floor"
    );
    assert!(
        most * 5 < n,
        "{most} loose particles at most, of {n}: the survivors do not finish their fall"
    );
    let scene = storm(&StormConfig {
        max_cluster: 32,
        ..StormConfig::default()
    })
    .unwrap();
    let mut sim = common::fixed(&scene);
    let mut deaths = 0;
    for _ in 0..900 {
        sim.advance().unwrap();
        deaths += sim.counts().deaths;
        assert_eq!(sim.loose_particles(), 0, "a storm cluster was dissolved");
    }
    assert!(deaths > 1_000, "the storm's floor was never reached");
}
