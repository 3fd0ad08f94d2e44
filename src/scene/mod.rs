//! Scenes: each builds only the forces, emitters and ROIs it needs ("model only what a scene
//! needs"), as one [`Scene`] that both the SLOD engine and the no-SLOD baseline run.

pub mod fountain;

use crate::dynamics::field::FieldForces;
use crate::emitter::Emitter;
use crate::roi::{Aabb, Roi};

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
}
