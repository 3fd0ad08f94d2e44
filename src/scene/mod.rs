//! Scenes: each builds only the forces, emitters and ROIs it needs ("model only what a scene
//! needs"), as one [`Scene`] that both the SLOD engine and the no-SLOD baseline run.

pub mod cones;
pub mod fountain;
pub mod galaxy;
pub mod plummer;

use crate::collider::Collider;
use crate::dynamics::field::FieldForces;
use crate::emitter::Emitter;
use crate::motion::{MotionModel, SplitRule};
use crate::roi::{Aabb, Roi};
use crate::store::Body;

/// A field-system scene.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Name for reports.
    pub name: String,
    /// The forces present.
    pub forces: FieldForces,
    /// Particle sources.
    pub emitters: Vec<Emitter>,
    /// Particles below this height die.
    pub floor: Option<f32>,
    /// ROIs in precedence order, the background last (used by SLOD only).
    pub rois: Vec<Roi>,
    /// Fixed time step, s.
    pub dt: f32,
    /// The view rectangle for pictures and the density error (x–y plane of this box).
    pub view: Aabb,
    /// Steps between top-down relocation passes (§4.3).
    pub topdown_every: u32,
    /// How clusters' members move (SLOD only).
    pub model: MotionModel,
    /// When linear clusters split (SLOD with the linear model only).
    pub split_rule: SplitRule,
    /// Solids the particles bounce off (§5.1).
    pub colliders: Vec<Collider>,
}

/// An N-body scene: initial bodies and the SLOD-tree that clusters them.
#[derive(Debug, Clone)]
pub struct NbodyScene {
    /// Name for reports.
    pub name: String,
    /// Initial states.
    pub bodies: Vec<Body>,
    /// ROIs in precedence order, the background last (used by SLOD only).
    pub rois: Vec<Roi>,
    /// The first `heavy_rois` ROIs hold the heavy band (§6.1); 0 for no mass partition.
    pub heavy_rois: usize,
    /// Heavy clusters bypass the light tree.
    pub bypass: bool,
    /// Fixed time step.
    pub dt: f64,
    /// Plummer softening length ε.
    pub softening: f64,
    /// The view box for pictures and the density error (its x–y plane).
    pub view: Aabb,
    /// How clusters' members move (SLOD only; linear clusters split when their members
    /// spread past twice the breadth).
    pub model: MotionModel,
}

/// Most bodies an N-body scene may ask for: refused above this before anything is allocated
/// (a request for 10¹⁴ stars would otherwise abort on a petabyte allocation).
pub const MAX_BODIES: usize = 100_000_000;

/// Refuses an N-body body count above [`MAX_BODIES`], naming it, before anything is
/// allocated.
pub(crate) fn check_body_count(n: usize) -> crate::error::Result<()> {
    if n > MAX_BODIES {
        return Err(crate::error::SlodError::BadParameter {
            name: "bodies",
            value: n as f64,
            why: "more than MAX_BODIES (10^8): refused before allocating",
        });
    }
    Ok(())
}

/// The seed of a scene's `k`-th emitter from the scene's seed: distinct streams per emitter,
/// the same for one seed on every run.
pub(crate) fn emitter_seed(seed: u64, k: usize) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(k as u64)
}
