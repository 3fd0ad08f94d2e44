//! Shared helpers for the integration tests (included with `mod common;`).
#![allow(dead_code)]

use slod::motion::MotionModel;
use slod::prelude::*;

/// The paper-scale fountain at a maximum cluster size (the default motion model).
pub fn fountain_at(max_cluster: u32, seed: u64) -> Scene {
    fountain_with(max_cluster, seed, MotionModel::default())
}

/// The paper-scale fountain at a maximum cluster size, under a motion model.
pub fn fountain_with(max_cluster: u32, seed: u64, model: MotionModel) -> Scene {
    fountain(&FountainConfig {
        max_cluster,
        seed,
        model,
        ..FountainConfig::default()
    })
    .expect("valid fountain")
}

/// The paper-scale storm at a maximum cluster size, under a motion model.
pub fn storm_with(max_cluster: u32, model: MotionModel) -> Scene {
    use slod::scene::storm::{storm, StormConfig};
    storm(&StormConfig {
        max_cluster,
        model,
        ..StormConfig::default()
    })
    .expect("valid storm")
}

/// Positions of a simulation keyed by particle id.
pub fn positions_by_id<S: Simulation>(sim: &S) -> Vec<(ParticleId, [f32; 3])> {
    snapshot(sim).by_id()
}

/// Everything a simulation extracts, in one order.
pub fn snapshot<S: Simulation>(sim: &S) -> Particles {
    let mut p = Particles::default();
    sim.snapshot(&mut p);
    p
}

/// The SLOD engine with `auto` mode off: the ROIs cluster as the scene says, whatever it
/// costs. Tests of what clustering does use it (and tests that compare runs bit for bit:
/// `auto` decides on measured frame times, which differ between runs).
pub fn fixed(scene: &Scene) -> SlodSim {
    let mut sim = SlodSim::new(scene).expect("a valid scene");
    sim.set_auto(false);
    sim
}
