//! Shared helpers for the integration tests (included with `mod common;`).
#![allow(dead_code)]

use slod::prelude::*;

/// The paper-scale fountain at a maximum cluster size.
pub fn fountain_at(max_cluster: u32, seed: u64) -> Scene {
    fountain(&FountainConfig {
        max_cluster,
        seed,
        ..FountainConfig::default()
    })
    .expect("valid fountain")
}

/// Positions of a simulation keyed by particle id.
pub fn positions_by_id<S: FieldSim>(sim: &S) -> Vec<(u64, [f32; 3])> {
    let mut out = [Vec::new(), Vec::new(), Vec::new()];
    sim.extract_positions(&mut out);
    let mut v: Vec<(u64, [f32; 3])> = sim
        .store()
        .id
        .iter()
        .enumerate()
        .map(|(i, &id)| (id, [out[0][i], out[1][i], out[2][i]]))
        .collect();
    v.sort_by_key(|e| e.0);
    v
}
