//! The two cones of Fig. 7 (§5.1): a stream falls on each of two solid cones and splashes off.
//! The right cone has a fine ROI of single particles around it and its whole stream (from the
//! cone's base up past the nozzle, [`FINE_TOP`]); the left one has only the background's, so its particles arrive in clusters, which the engine's
//! collision phase dissolves on contact (no collision is missed), and which re-merge after
//! leaving. Gravity and drag only; particles die at the floor.

use super::Scene;
use crate::collider::{Collider, Shape};
use crate::dynamics::field::FieldForces;
use crate::emitter::{Emitter, EmitterSpec};
use crate::error::Result;
use crate::motion::{MotionModel, SplitRule};
use crate::roi::{Aabb, Region, Roi, RoiParams};
use glam::Vec3;

/// Cones settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConesConfig {
    /// Seed of the emitters.
    pub seed: u64,
    /// Particles a second per stream.
    pub rate: f32,
    /// Maximum cluster size of the background ROI.
    pub max_cluster: u32,
    /// Maximum cluster breadth of the background, m.
    pub breadth: f32,
    /// Time step, s.
    pub dt: f32,
    /// How clusters' members move.
    pub model: MotionModel,
}

impl Default for ConesConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            rate: 1_000.0,
            max_cluster: 16,
            breadth: 0.3,
            dt: 1.0 / 60.0,
            model: MotionModel::default(),
        }
    }
}

/// Margin of the right cone's fine ROI around its box, m.
pub const FINE_MARGIN: f32 = 0.5;
/// The right cone's fine ROI reaches up to this height, past its nozzle (5.5 m; the fine ROI
/// comes first in precedence, so it holds the nozzle too): the stream is resolved particle by
/// particle from birth to the floor. Measured: with the fine ROI stopping below the nozzle's
/// ROI, the emitter's clusters of 2 alone left a density error of 0.2 near the right cone: a
/// stream landing near an apex is chaotic, and centimetres of frozen spread decide the side a
/// particle slides down.
pub const FINE_TOP: f32 = 6.0;

/// Builds the scene: the left cone is collider 0 (coarse), the right one collider 1 (fine).
///
/// ```
/// use slod::scene::cones::{cones, ConesConfig};
/// let s = cones(&ConesConfig::default()).unwrap();
/// assert_eq!(s.colliders.len(), 2);
/// assert_eq!(s.rois.len(), 4); // the right cone's, two emitters', the background
/// ```
pub fn cones(cfg: &ConesConfig) -> Result<Scene> {
    let cone = |x: f32| Shape::Cone {
        apex: Vec3::new(x, 2.0, 0.0),
        axis: Vec3::NEG_Y,
        half_angle: 0.5,
        height: 2.0,
    };
    let left = Collider::new(cone(-2.0), 0.35, 0.1)?.named("left cone (coarse)");
    let right = Collider::new(cone(2.0), 0.35, 0.1)?.named("right cone (fine)");
    let fine = RoiParams {
        cell_size: 0.2,
        ..RoiParams::new(1, 0.05, 0.4, 1.3)?
    };
    let around = right.bounds();
    let fine_box = Aabb::new(
        around.min - Vec3::splat(FINE_MARGIN),
        Vec3::new(
            around.max.x + FINE_MARGIN,
            FINE_TOP,
            around.max.z + FINE_MARGIN,
        ),
    );
    let mut rois = vec![Roi::new("right cone", Region::Box(fine_box), fine)?];
    let mut emitters = Vec::new();
    let nozzle = RoiParams {
        cell_size: 0.4,
        ..RoiParams::new(4.min(cfg.max_cluster), 0.1, 0.4, 1.3)?
    };
    for (k, x) in [-2.1f32, 2.1].into_iter().enumerate() {
        let position = Vec3::new(x, 5.5, 0.0);
        let spec = EmitterSpec {
            position,
            direction: Vec3::NEG_Y,
            spread: 0.08,
            speed: 1.5,
            speed_jitter: 0.05,
            rate: cfg.rate,
            lifetime: 5.0,
            lifetime_jitter: 0.2,
            mass: 1e-4,
            start: 0.0,
        };
        emitters.push(Emitter::new(spec, super::emitter_seed(cfg.seed, k))?);
        rois.push(Roi::new(
            &format!("emitter {k}"),
            Region::Box(Aabb::around(position, 0.4)),
            nozzle,
        )?);
    }
    let grid = Aabb::new(Vec3::new(-6.0, 0.0, -4.0), Vec3::new(6.0, 6.0, 4.0));
    let params = RoiParams {
        cell_size: 4.0 * cfg.breadth,
        ..RoiParams::new(cfg.max_cluster, cfg.breadth, 0.4, 1.3)?
    };
    rois.push(Roi::new("background", Region::Everywhere { grid }, params)?);
    Ok(Scene {
        forces: FieldForces::new(Vec3::new(0.0, -9.81, 0.0), Some(0.03), None)?,
        emitters,
        floor: Some(0.0),
        rois,
        dt: cfg.dt,
        topdown_every: 10,
        model: cfg.model,
        split_rule: SplitRule::default(),
        colliders: vec![left, right],
    })
}
