//! An equal-mass Plummer sphere in virial equilibrium (Aarseth, Hénon and Wielen 1974), in
//! Hénon units: G = 1, total mass 1, total energy −1/4 (virial radius 1). The accuracy test
//! bed of the N-body solvers: its energy and momentum are known and conserved.

use super::NbodyScene;
use crate::error::{Result, SlodError};
use crate::motion::MotionModel;
use crate::roi::{Aabb, Region, Roi, RoiParams};
use crate::store::Body;
use glam::DVec3;
use glam::Vec3;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Plummer sphere settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlummerConfig {
    /// Bodies.
    pub bodies: usize,
    /// Seed of the sampler.
    pub seed: u64,
    /// Plummer softening length ε.
    pub softening: f64,
    /// Time step.
    pub dt: f64,
    /// Maximum cluster size under SLOD.
    pub max_cluster: u32,
    /// How clusters' members move.
    pub model: MotionModel,
}

impl Default for PlummerConfig {
    fn default() -> Self {
        Self {
            bodies: 2_000,
            seed: 1,
            softening: 0.01,
            dt: 1e-3,
            max_cluster: 1,
            model: MotionModel::default(),
        }
    }
}

/// Positions and velocities of a Plummer sphere in Hénon units, centre of mass and momentum
/// at rest, each body of mass `1/n`, as `f64` triples.
pub fn plummer_states(n: usize, seed: u64) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let mut pos = Vec::with_capacity(n);
    let mut vel = Vec::with_capacity(n);
    // Structural length a = 3π/16 and velocity scale 1/sqrt(a) give E = −1/4.
    let a = 3.0 * std::f64::consts::PI / 16.0;
    let vscale = 1.0 / a.sqrt();
    let unit = |rng: &mut Pcg64Mcg| {
        let z: f64 = 2.0 * rng.random::<f64>() - 1.0;
        let phi: f64 = 2.0 * std::f64::consts::PI * rng.random::<f64>();
        let s = (1.0 - z * z).sqrt();
        [s * phi.cos(), s * phi.sin(), z]
    };
    while pos.len() < n {
        // Mass fraction below 0.999 (the usual cut of the infinite tail).
        let x: f64 = rng.random::<f64>() * 0.999;
        if x <= 0.0 {
            continue;
        }
        let r = 1.0 / (x.powf(-2.0 / 3.0) - 1.0).sqrt();
        // q = v / v_escape from g(q) = q² (1 − q²)^{7/2}, by rejection (max of g < 0.1).
        let q = loop {
            let q: f64 = rng.random();
            let g: f64 = rng.random::<f64>() * 0.1;
            if g < q * q * (1.0 - q * q).powf(3.5) {
                break q;
            }
        };
        let v = q * std::f64::consts::SQRT_2 * (1.0 + r * r).powf(-0.25);
        let (u, w) = (unit(&mut rng), unit(&mut rng));
        pos.push(u.map(|c| c * r * a));
        vel.push(w.map(|c| c * v * vscale));
    }
    recentre(&mut pos, &mut vel, &vec![1.0; n]);
    (pos, vel)
}

/// Moves `pos`/`vel` so that the centre of mass is at the origin and at rest.
pub(crate) fn recentre(pos: &mut [[f64; 3]], vel: &mut [[f64; 3]], mass: &[f64]) {
    let total: f64 = mass.iter().sum();
    if total <= 0.0 {
        return;
    }
    for s in [pos, vel] {
        let mut c = [0.0; 3];
        for (p, &m) in s.iter().zip(mass) {
            for a in 0..3 {
                c[a] += m * p[a];
            }
        }
        for p in s.iter_mut() {
            for a in 0..3 {
                p[a] -= c[a] / total;
            }
        }
    }
}

/// The Plummer scene: one background ROI over the sphere (no mass partition: all masses are
/// equal, so this scene needs none).
///
/// ```
/// use slod::scene::plummer::{plummer, PlummerConfig};
/// let s = plummer(&PlummerConfig { bodies: 500, ..Default::default() }).unwrap();
/// assert_eq!(s.bodies.len(), 500);
/// assert!(plummer(&PlummerConfig { bodies: 0, ..Default::default() }).is_err());
/// ```
pub fn plummer(cfg: &PlummerConfig) -> Result<NbodyScene> {
    super::check_body_count(cfg.bodies)?;
    if cfg.bodies == 0 {
        return Err(SlodError::BadParameter {
            name: "bodies",
            value: 0.0,
            why: "a Plummer sphere needs at least one body",
        });
    }
    let (pos, vel) = plummer_states(cfg.bodies, cfg.seed);
    // f32-exact, as the SLOD store keeps it (see the galaxy).
    let m = f64::from(1.0 / cfg.bodies as f32);
    let bodies = pos
        .iter()
        .zip(&vel)
        .map(|(p, v)| Body {
            pos: DVec3::from(*p),
            vel: DVec3::from(*v),
            mass: m,
        })
        .collect();
    let breadth = (0.6 * (1e4 / cfg.bodies as f64).cbrt()).clamp(0.05, 2.0) as f32;
    let params = RoiParams {
        cell_size: super::galaxy::NBODY_CELL_BREADTHS * breadth,
        ..RoiParams::new(cfg.max_cluster, breadth, 0.5, 1.5)?
    };
    let grid = Aabb::new(Vec3::splat(-4.0), Vec3::splat(4.0));
    let rois = vec![Roi::new("background", Region::Everywhere { grid }, params)?];
    // Checked whole, so that a bad softening or dt is refused here, where a scene file names
    // its line (a NaN softening passed before, issue 20).
    let scene = NbodyScene {
        bodies,
        rois,
        heavy_rois: 0,
        bypass: false,
        near_field: None,
        near_every: 1,
        dt: cfg.dt,
        softening: cfg.softening,
        model: cfg.model,
    };
    scene.validate()?;
    Ok(scene)
}
