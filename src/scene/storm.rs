//! The storm: snow blown through turbulent wind (issue 19; beyond the paper). Flakes are born
//! over a wide, flat box high above the ground ([`crate::emitter::EmissionVolume`]), fall at
//! their terminal speed under quadratic drag toward the local wind, a curl-noise gust field
//! carried by a mean wind ([`crate::dynamics::turbulence`]), and die on the ground or at the
//! end of their lifetime. Where the fountain's forces cost almost nothing (a bandwidth-bound
//! step), here every particle-step evaluates three octaves of 3-D noise with derivatives: the
//! case the paper's claim is about, that SLODs pay where the dynamics are complicated.
//!
//! The flow's smallest octave (a quarter of [`StormConfig::length_scale`]) is what bounds a
//! linear cluster (the error rule splits clusters wider than it,
//! [`crate::tree::rules::turbulent_error`]); the background's breadth is a small fraction of it.

use super::Scene;
use crate::dynamics::field::FieldForces;
use crate::dynamics::turbulence::Turbulence;
use crate::emitter::{EmissionVolume, Emitter, EmitterSpec};
use crate::error::{Result, SlodError};
use crate::motion::{MotionModel, SplitRule};
use crate::roi::{Aabb, Region, Roi, RoiParams};
use crate::scene::fountain::Scale;
use glam::Vec3;

/// Storm settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StormConfig {
    /// Particle count scale: paper about 20,000 live, large about 1,000,000.
    pub scale: Scale,
    /// Seed of the emitter's random stream and of the wind's pattern.
    pub seed: u64,
    /// Maximum cluster size of the background ROI.
    pub max_cluster: u32,
    /// Velocity-angle limit θ, radians.
    pub theta: f32,
    /// Speed-ratio limit λ.
    pub lambda: f32,
    /// Maximum cluster breadth, m.
    pub breadth: f32,
    /// Grid cell edge, in breadths.
    pub cell_breadths: f32,
    /// The linear model's error tolerance, in breadths ([`STORM_TOLERANCE_BREADTHS`] by
    /// default).
    pub tolerance_breadths: f32,
    /// The wind's largest octave, m (the finest is a quarter of it).
    pub length_scale: f32,
    /// RMS gust speed of each wind component, m/s.
    pub amplitude: f32,
    /// Time step, s.
    pub dt: f32,
    /// How clusters' members move.
    pub model: MotionModel,
    /// When linear clusters split.
    pub split_rule: SplitRule,
}

/// The storm's linear-model tolerance, in breadths (the fountain's,
/// [`crate::roi::TOLERANCE_BREADTHS`], is 0.2). The turbulent error estimate
/// ([`crate::tree::rules::turbulent_error`]) is a bound-like estimate, and the storm's measured
/// error barely moves with it while its splits cost a third of the step. `slod compare storm
/// --scale large --sizes 32,64 --seconds 10` (2-core Xeon, 2026-12-17, linear, speed-up at
/// density error, position error):
///
/// | tolerance, breadths | k = 32 | k = 64 |
/// |---|---|---|
/// | 0.2 | 4.15× at 0.004, 2.07e-4 | 5.41× at 0.004, 2.28e-4 |
/// | 0.8 | 5.48× at 0.005, 2.91e-4 | 7.48× at 0.005, 3.13e-4 |
/// | 1.0 | 5.31× at 0.005, 3.03e-4 | 7.35× at 0.005, 3.26e-4 |
/// | 2.0 | 5.83× at 0.005, 3.31e-4 | 7.99× at 0.005, 3.56e-4 |
/// | 8.0 | 5.73× at 0.005, 3.39e-4 | 7.98× at 0.005, 3.66e-4 |
///
/// Past about 2 breadths the rule that splits clusters wider than the finest gusts
/// ([`crate::tree::rules::wider_than_gusts`]) is what splits. 1.0 takes most of the speed at a
/// position error 1.4× the 0.2 one's; at paper scale the linear density error goes 0.023 →
/// 0.025.
pub const STORM_TOLERANCE_BREADTHS: f32 = 1.0;

impl Default for StormConfig {
    fn default() -> Self {
        Self {
            scale: Scale::Paper,
            seed: 1,
            max_cluster: 16,
            theta: 0.1,
            lambda: 1.1,
            breadth: 1.0,
            cell_breadths: crate::roi::CELL_BREADTHS,
            tolerance_breadths: STORM_TOLERANCE_BREADTHS,
            length_scale: 128.0,
            amplitude: 1.5,
            dt: 1.0 / 60.0,
            model: MotionModel::default(),
            split_rule: SplitRule::default(),
        }
    }
}

/// Height of the emission box's centre, m.
const CLOUD_HEIGHT: f32 = 14.0;
/// The emission box: centred at `(CLOUD_X, CLOUD_HEIGHT, 0)`, this half extent (m). It
/// reaches upwind of the view so the view fills with flakes in every part.
const CLOUD_HALF: Vec3 = Vec3::new(60.0, 1.0, 8.0);
/// The emission box's centre along the mean wind, m.
const CLOUD_X: f32 = -20.0;
/// Steps in which the births sweep the whole box (see [`EmissionVolume`]): half a second.
const SWEEP_STEPS: u32 = 30;
/// The mean wind, m/s.
const MEAN_WIND: Vec3 = Vec3::new(3.0, 0.0, 0.5);
/// Quadratic drag of a snowflake, 1/m: terminal speed `√(g/k)` ≈ 1.57 m/s.
const SNOW_DRAG: f32 = 4.0;
/// Mean lifetime, s: about the fall from the cloud.
const LIFETIME: f32 = 10.0;
/// A flake's mean life, s: down- and updrafts land most before [`LIFETIME`] (measured with
/// `slod run storm --no-slod`: 12,100 live at 2,100 born a second).
const MEAN_LIFE: f32 = 5.8;
/// The speed at which the wind's octaves slide over one another, m/s.
const EVOLUTION: f32 = 0.2;

/// The picture box of the storm (its x–y plane: along the wind, and height).
pub fn view() -> Aabb {
    Aabb::new(Vec3::new(-50.0, 0.0, -8.0), Vec3::new(50.0, 16.0, 8.0))
}

/// Live particles the scale keeps, about.
pub fn live_particles(scale: Scale) -> f32 {
    match scale {
        Scale::Paper => 20_000.0,
        Scale::Large => 1_000_000.0,
    }
}

/// Builds the storm.
///
/// ```
/// use slod::scene::storm::{storm, StormConfig};
/// let scene = storm(&StormConfig::default()).unwrap();
/// assert_eq!(scene.emitters.len(), 1);
/// assert!(scene.forces.turbulence.is_some());
/// ```
pub fn storm(cfg: &StormConfig) -> Result<Scene> {
    if !(cfg.dt.is_finite() && cfg.dt > 0.0) {
        return Err(SlodError::BadParameter {
            name: "dt",
            value: f64::from(cfg.dt),
            why: "must be finite and > 0",
        });
    }
    // Flakes live MEAN_LIFE on average: most land before their lifetime ends.
    let rate = live_particles(cfg.scale) / MEAN_LIFE;
    let launch = MEAN_WIND - Vec3::Y * 1.57;
    let spec = EmitterSpec {
        position: Vec3::new(CLOUD_X, CLOUD_HEIGHT, 0.0),
        direction: launch,
        spread: 0.02,
        speed: launch.length(),
        speed_jitter: 0.02,
        rate,
        lifetime: LIFETIME,
        lifetime_jitter: 0.1,
        mass: 1e-5,
        start: 0.0,
    };
    let emitter = Emitter::new(spec, super::emitter_seed(cfg.seed, 0))?
        .with_volume(EmissionVolume::new(CLOUD_HALF, SWEEP_STEPS)?)?;
    let grid = Aabb::new(Vec3::new(-100.0, -2.0, -30.0), Vec3::new(140.0, 40.0, 30.0));
    let params = RoiParams {
        cell_size: cfg.cell_breadths * cfg.breadth,
        tolerance: cfg.tolerance_breadths * cfg.breadth,
        ..RoiParams::new(cfg.max_cluster, cfg.breadth, cfg.theta, cfg.lambda)?
    };
    params.validate()?;
    let turbulence = Turbulence::new(
        MEAN_WIND,
        cfg.amplitude,
        cfg.length_scale,
        EVOLUTION,
        (cfg.seed ^ (cfg.seed >> 32)) as u32,
    )?;
    let forces = FieldForces::new(Vec3::new(0.0, -9.81, 0.0), Some(SNOW_DRAG), None)?
        .with_turbulence(turbulence)?;
    Ok(Scene {
        forces,
        emitters: vec![emitter],
        floor: Some(0.0),
        rois: vec![Roi::new("background", Region::Everywhere { grid }, params)?],
        dt: cfg.dt,
        topdown_every: super::DEFAULT_TOPDOWN_EVERY,
        model: cfg.model,
        split_rule: cfg.split_rule,
        colliders: Vec::new(),
    })
}
