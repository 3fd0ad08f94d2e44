//! The fountain of §6.1: three streams of water particles under gravity, air drag and a light
//! wind; the second stream starts at 5 s, the third at 10 s. Each emitter sits in a small fine
//! ROI (§5.1); a background ROI covers all space. Nothing else is modelled: no collider, no
//! speed axis, because this scene needs none.

use super::Scene;
use crate::dynamics::field::{FieldForces, Wind};
use crate::emitter::{Emitter, EmitterSpec};
use crate::error::{Result, SlodError};
use crate::motion::{MotionModel, SplitRule};
use crate::roi::{Aabb, Region, Roi, RoiParams};
use glam::Vec3;

/// How many particles the fountain keeps alive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scale {
    /// About 2,000 live particles per stream, as the paper.
    Paper,
    /// About 1,000,000 live particles once all three streams run.
    Large,
}

impl std::str::FromStr for Scale {
    type Err = SlodError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "paper" => Ok(Scale::Paper),
            "large" => Ok(Scale::Large),
            _ => Err(SlodError::BadChoice {
                name: "scale",
                value: s.to_string(),
                choices: "paper, large",
            }),
        }
    }
}

/// Fountain settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FountainConfig {
    /// Particle count scale.
    pub scale: Scale,
    /// Seed of the emitters' random streams.
    pub seed: u64,
    /// Maximum cluster size of the background ROI.
    pub max_cluster: u32,
    /// Maximum cluster size near the emitters (capped at `max_cluster`). `None`: what a
    /// nozzle emits in a quarter of a step ([`emitter_cluster_for`]): 4 at the paper's scale,
    /// as in §5.1, and the same stretch of stream at any other density.
    pub emitter_max_cluster: Option<u32>,
    /// Use the first particle's velocity for emitter clusters (§5.1).
    pub first_particle_velocity: bool,
    /// Velocity-angle limit θ, radians.
    pub theta: f32,
    /// Speed-ratio limit λ.
    pub lambda: f32,
    /// Maximum cluster breadth of the background, m.
    pub breadth: f32,
    /// Grid cell edge of every ROI, in breadths (see `RoiParams::cell_size`).
    pub cell_breadths: f32,
    /// Time step, s.
    pub dt: f32,
    /// How clusters' members move.
    pub model: MotionModel,
    /// When linear clusters split.
    pub split_rule: SplitRule,
}

impl Default for FountainConfig {
    fn default() -> Self {
        Self {
            scale: Scale::Paper,
            seed: 1,
            max_cluster: 16,
            emitter_max_cluster: None,
            first_particle_velocity: false,
            theta: 0.15,
            lambda: 1.15,
            breadth: 0.5,
            cell_breadths: crate::roi::CELL_BREADTHS,
            dt: 1.0 / 60.0,
            model: MotionModel::default(),
            split_rule: SplitRule::default(),
        }
    }
}

/// Seconds a droplet is in flight, about (launch at 9.5 m/s, 1 m up, to the floor): sets the
/// emission rate for a live-particle target.
const FLIGHT_TIME: f32 = 2.0;

/// The default maximum cluster size near a nozzle that emits `rate` particles a second at
/// step `dt`: a quarter of a step's particles, at least 1. The emitter ROI (§5.1) is there to
/// keep clusters short where the stream is born; what "short" means is a stretch of stream,
/// not a particle count. At the paper's scale (1,000 a second, 60 steps a second) this is 4;
/// at the large scale, where a nozzle emits 166 times as densely, a count of 4 made clusters
/// 166 times shorter, and their births, exits and merges cost more than the baseline spends
/// on the particles (measured in docs/results.md, "Layout choices, measured").
///
/// ```
/// use slod::scene::fountain::emitter_cluster_for;
/// assert_eq!(emitter_cluster_for(1_000.0, 1.0 / 60.0), 4);
/// ```
pub fn emitter_cluster_for(rate: f32, dt: f32) -> u32 {
    ((rate * dt / 4.0).round() as u32).max(1)
}

/// Maximum cluster breadth in the emitters' ROIs, m.
const EMITTER_BREADTH: f32 = 0.1;

/// Builds the fountain.
///
/// ```
/// use slod::scene::fountain::{fountain, FountainConfig};
/// let scene = fountain(&FountainConfig::default()).unwrap();
/// assert_eq!(scene.emitters.len(), 3);
/// assert_eq!(scene.rois.len(), 4); // three emitter ROIs, then the background
/// ```
pub fn fountain(cfg: &FountainConfig) -> Result<Scene> {
    let per_stream = match cfg.scale {
        Scale::Paper => 2_000.0,
        Scale::Large => 333_000.0,
    };
    if !(cfg.dt.is_finite() && cfg.dt > 0.0) {
        return Err(SlodError::BadParameter {
            name: "dt",
            value: f64::from(cfg.dt),
            why: "must be finite and > 0",
        });
    }
    let rate = per_stream / FLIGHT_TIME;
    let nozzles = [
        (Vec3::new(0.0, 1.0, 0.0), Vec3::new(0.05, 1.0, 0.0), 0.0),
        (Vec3::new(-2.5, 1.0, 0.0), Vec3::new(0.45, 1.0, 0.1), 5.0),
        (Vec3::new(2.5, 1.0, 0.0), Vec3::new(-0.45, 1.0, -0.1), 10.0),
    ];
    let mut emitters = Vec::new();
    let mut rois = Vec::new();
    let emitter_params = RoiParams {
        first_particle_velocity: cfg.first_particle_velocity,
        cell_size: cfg.cell_breadths * EMITTER_BREADTH,
        ..RoiParams::new(
            cfg.emitter_max_cluster
                .unwrap_or_else(|| emitter_cluster_for(rate, cfg.dt))
                .min(cfg.max_cluster),
            EMITTER_BREADTH,
            cfg.theta,
            cfg.lambda,
        )?
    };
    emitter_params.validate()?;
    for (k, &(position, direction, start)) in nozzles.iter().enumerate() {
        let spec = EmitterSpec {
            position,
            direction,
            spread: 0.06,
            speed: 9.5,
            speed_jitter: 0.04,
            rate,
            lifetime: 4.0,
            lifetime_jitter: 0.2,
            mass: 1e-4,
            start,
        };
        emitters.push(Emitter::new(spec, super::emitter_seed(cfg.seed, k))?);
        rois.push(Roi::new(
            &format!("emitter {k}"),
            Region::Box(Aabb::around(position + Vec3::Y * 0.3, 0.4)),
            emitter_params,
        )?);
    }
    let grid = Aabb::new(Vec3::new(-8.0, 0.0, -6.0), Vec3::new(8.0, 8.0, 6.0));
    let params = RoiParams {
        cell_size: cfg.cell_breadths * cfg.breadth,
        ..RoiParams::new(cfg.max_cluster, cfg.breadth, cfg.theta, cfg.lambda)?
    };
    params.validate()?;
    rois.push(Roi::new("background", Region::Everywhere { grid }, params)?);
    let forces = FieldForces::new(
        Vec3::new(0.0, -9.81, 0.0),
        Some(0.03),
        Some(Wind {
            base: Vec3::new(0.4, 0.0, 0.15),
            shear: Vec3::new(0.12, 0.0, 0.0),
        }),
    )?;
    Ok(Scene {
        forces,
        emitters,
        floor: Some(0.0),
        rois,
        dt: cfg.dt,
        topdown_every: 10,
        model: cfg.model,
        split_rule: cfg.split_rule,
        colliders: Vec::new(),
    })
}
