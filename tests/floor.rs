//! The floor kills at once: after every step no live particle is below it, whether its
//! cluster's floor test was due that step or waited on the descent bound
//! (`slod::dynamics::descent`), in still air (the fountain) and in gusts (the storm).

mod common;

use slod::motion::MotionModel;
use slod::prelude::*;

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
        let scene = common::storm_with(32, model);
        nothing_below_the_floor(&scene, 900);
    }
}

/// In still air a cluster that reaches the floor is dissolved and its survivors finish the
/// fall loose (`src/system/field/floor.rs`); they die within a few steps, so they stay a small
/// share of the particles. Under the storm's turbulent wind a linear cluster is dissolved into
/// a floor group (`src/system/floor_groups.rs`), whose members die as they reach the floor too;
/// a rigid cluster stays whole.
#[test]
fn clusters_reaching_the_floor_dissolve_and_their_survivors_finish_the_fall() {
    fn most_loose(sim: &mut SlodSim, steps: usize) -> (usize, u64) {
        let (mut most, mut deaths) = (0, 0);
        for _ in 0..steps {
            sim.advance().unwrap();
            deaths += sim.counts().deaths;
            most = most.max(sim.loose_particles());
        }
        (most, deaths)
    }
    let mut sim = common::fixed(&common::fountain_with(32, 3, MotionModel::Linear));
    let (most, _) = most_loose(&mut sim, 480);
    let n = sim.particles();
    assert!(
        most > 0 && sim.loose_particles() > 0,
        "no cluster was dissolved at the floor"
    );
    assert!(
        most * 5 < n,
        "{most} loose particles at most, of {n}: the survivors do not finish their fall"
    );
    for model in [MotionModel::Linear, MotionModel::Rigid] {
        let scene = common::storm_with(32, model);
        let mut sim = common::fixed(&scene);
        let (most, deaths) = most_loose(&mut sim, 900);
        assert!(deaths > 1_000, "the storm's floor was never reached");
        let n = sim.particles();
        match model {
            MotionModel::Linear => {
                assert!(
                    most > 0,
                    "no storm cluster was dissolved into a floor group"
                );
                assert_eq!(
                    sim.loose_particles(),
                    sim.floor_grouped(),
                    "the floor groups' members left them"
                );
                assert!(
                    most * 4 < n,
                    "{most} in floor groups at most, of {n}: they do not finish their fall"
                );
            }
            MotionModel::Rigid => assert_eq!(most, 0, "a rigid storm cluster was dissolved"),
        }
    }
}
