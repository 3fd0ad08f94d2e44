//! Scenes: each builds only the forces, emitters and ROIs it needs ("model only what a scene
//! needs"), as one [`Scene`] that both the SLOD engine and the no-SLOD baseline run.
//!
//! A [`Scene`] is a plain description (public fields, like rapier's parameter structs); both
//! engines check it with [`Scene::validate`] before they take it, and [`Scene::builder`]
//! assembles one and checks it in [`SceneBuilder::build`]. The names and picture boxes of the
//! built-in scenes belong to the comparison ([`crate::compare`]), not to the scenes.

pub mod cones;
#[cfg(feature = "scene-file")]
pub mod file;
pub mod fountain;
pub mod galaxy;
pub mod plummer;
pub mod storm;

use crate::collider::Collider;
use crate::dynamics::field::FieldForces;
use crate::emitter::Emitter;
use crate::error::{Result, SlodError};
use crate::motion::{MotionModel, SplitRule};
use crate::roi::Roi;
use crate::store::Body;

/// A field-system scene.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Scene {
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
    /// Steps between top-down relocation passes (§4.3).
    pub topdown_every: u32,
    /// How clusters' members move (SLOD only).
    pub model: MotionModel,
    /// When linear clusters split (SLOD with the linear model only).
    pub split_rule: SplitRule,
    /// Solids the particles bounce off (§5.1).
    pub colliders: Vec<Collider>,
}

impl Scene {
    /// A scene with `dt`, the given forces and nothing else yet: add emitters, ROIs (the
    /// background last), colliders and a floor, then [`SceneBuilder::build`].
    ///
    /// ```
    /// use slod::prelude::*;
    /// let world = Aabb::new(Vec3::splat(-10.0), Vec3::splat(10.0));
    /// let params = RoiParams::new(16, 0.5, 0.5, 1.5)?;
    /// let forces = FieldForces::new(Vec3::new(0.0, -9.81, 0.0), None, None)?;
    /// let scene = Scene::builder(1.0 / 60.0, forces)
    ///     .roi(Roi::new("background", Region::Everywhere { grid: world }, params)?)
    ///     .floor(0.0)
    ///     .build()?;
    /// assert!(SlodSim::new(&scene).is_ok());
    /// // No background ROI, or a bad step, is an error naming what is wrong.
    /// assert!(Scene::builder(1.0 / 60.0, forces).build().is_err());
    /// assert!(Scene::builder(f32::NAN, forces).build().is_err());
    /// # Ok::<(), slod::SlodError>(())
    /// ```
    pub fn builder(dt: f32, forces: FieldForces) -> SceneBuilder {
        SceneBuilder {
            scene: Scene {
                forces,
                emitters: Vec::new(),
                floor: None,
                rois: Vec::new(),
                dt,
                topdown_every: DEFAULT_TOPDOWN_EVERY,
                model: MotionModel::default(),
                split_rule: SplitRule::default(),
                colliders: Vec::new(),
            },
        }
    }

    /// Checks everything an engine reads: the forces, `dt` (finite and > 0 in `f32`), a
    /// finite floor, the ROIs (each valid, the last a background covering all space), and
    /// `topdown_every` ≥ 1. Emitters and colliders are checked when they are made.
    pub fn validate(&self) -> Result<()> {
        self.forces.validate()?;
        crate::system::check_dt32(crate::error::f32_value(self.dt))?;
        if let Some(y) = self.floor {
            if !y.is_finite() {
                return Err(SlodError::BadParameter {
                    name: "floor",
                    value: crate::error::f32_value(y),
                    why: "the kill plane's height must be finite",
                });
            }
        }
        if self.topdown_every == 0 {
            return Err(SlodError::BadParameter {
                name: "topdown_every",
                value: 0.0,
                why: "steps between top-down passes must be at least 1",
            });
        }
        check_rois(&self.rois)
    }
}

/// Steps between top-down passes in a scene from [`Scene::builder`] (§4.3).
pub const DEFAULT_TOPDOWN_EVERY: u32 = 10;

/// ROIs in precedence order: each valid, the last a background covering all space.
fn check_rois(rois: &[Roi]) -> Result<()> {
    match rois.last() {
        Some(r) if r.region.is_everywhere() => {}
        _ => return Err(SlodError::NoBackground),
    }
    rois.iter().try_for_each(Roi::validate)
}

/// Assembles a [`Scene`] ([`Scene::builder`]); [`SceneBuilder::build`] checks it.
#[derive(Debug, Clone)]
pub struct SceneBuilder {
    scene: Scene,
}

impl SceneBuilder {
    /// Adds a particle source.
    pub fn emitter(mut self, e: Emitter) -> Self {
        self.scene.emitters.push(e);
        self
    }

    /// Adds an ROI after those added before (lower precedence); the last one added must be
    /// the background.
    pub fn roi(mut self, r: Roi) -> Self {
        self.scene.rois.push(r);
        self
    }

    /// Adds a solid the particles bounce off (§5.1).
    pub fn collider(mut self, c: Collider) -> Self {
        self.scene.colliders.push(c);
        self
    }

    /// Particles below height `y` die.
    pub fn floor(mut self, y: f32) -> Self {
        self.scene.floor = Some(y);
        self
    }

    /// How clusters' members move (SLOD only).
    pub fn model(mut self, m: MotionModel) -> Self {
        self.scene.model = m;
        self
    }

    /// When linear clusters split.
    pub fn split_rule(mut self, r: SplitRule) -> Self {
        self.scene.split_rule = r;
        self
    }

    /// Steps between top-down relocation passes (§4.3).
    pub fn topdown_every(mut self, n: u32) -> Self {
        self.scene.topdown_every = n;
        self
    }

    /// The scene, checked by [`Scene::validate`].
    pub fn build(self) -> Result<Scene> {
        self.scene.validate()?;
        Ok(self.scene)
    }
}

impl NbodyScene {
    /// Checks everything an engine reads: `dt` (at most [`MAX_NBODY_DT`]), the softening
    /// (finite, in [0, 10⁹]), the body count
    /// (at most [`MAX_BODIES`]), every body, and `heavy_rois` against the ROIs (checked
    /// themselves by the SLOD engine, which alone uses them).
    pub fn validate(&self) -> Result<()> {
        crate::system::check_nbody_dt(self.dt)?;
        if !(self.softening.is_finite() && self.softening >= 0.0) {
            return Err(SlodError::BadParameter {
                name: "softening",
                value: self.softening,
                why: "must be finite and >= 0",
            });
        }
        if self.softening > f64::from(crate::error::MAX_MAGNITUDE) {
            return Err(SlodError::BadParameter {
                name: "softening",
                value: self.softening,
                why: "must be at most 10^9 (MAX_MAGNITUDE: the force kernels square it in f32)",
            });
        }
        if let Some(f) = self.near_field {
            if !(f.is_finite() && f > 0.0) {
                return Err(SlodError::BadParameter {
                    name: "near_field",
                    value: f,
                    why: "the near-field radius factor must be finite and > 0",
                });
            }
        }
        if !(1..=crate::system::near_field::MAX_NEAR_EVERY).contains(&self.near_every) {
            return Err(SlodError::BadParameter {
                name: "near_every",
                value: f64::from(self.near_every),
                why: "steps between near-field evaluations must be 1 to 65536",
            });
        }
        check_body_count(self.bodies.len())?;
        self.bodies.iter().try_for_each(Body::validate)
    }
}

/// An N-body scene: initial bodies and the SLOD-tree that clusters them.
#[derive(Debug, Clone, serde::Serialize)]
pub struct NbodyScene {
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
    /// How clusters' members move (SLOD only; linear clusters split when their members
    /// spread past twice the breadth).
    pub model: MotionModel,
    /// Under the linear model with a mass partition: heavy bodies within this many cluster
    /// radii of a cluster's centre act on each of its members ([`crate::system::near_field`]:
    /// in exact pairs within 1.5 radii, by their pull's second-order expansion beyond);
    /// `None` for none (clusters with a heavy body inside are halved instead).
    pub near_field: Option<f64>,
    /// Most steps between a cluster's near-field evaluations (1 to 65,536; each kicks with the
    /// impulse of the steps around it, the interval chosen per cluster:
    /// [`crate::system::near_field`]'s cadence): 1 evaluates every cluster's near field every
    /// step.
    #[serde(skip_serializing_if = "is_every_step")]
    pub near_every: u32,
}

/// Whether a near-field cadence is every step (left out of a scene's serialised form, so the
/// digest of a scene without a cadence is what it was before the cadence existed).
fn is_every_step(every: &u32) -> bool {
    *every == 1
}

/// Longest step of an N-body scene, time units (G = 1, total mass 1: about a dynamical time
/// of the scenes, a hundred times their steps). Longer steps ran the scenes to NaN in a few
/// steps (issue 20).
pub const MAX_NBODY_DT: f64 = 1.0;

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
