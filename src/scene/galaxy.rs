//! The rotating disk galaxy of §6 (Fig. 4): an exponential disk with a central Plummer bulge,
//! G = 1, total mass 1, disk scale length 1. Circular velocities come from the enclosed mass
//! (softened), so the disk holds together for several rotations (about 20 time units a turn at
//! two scale lengths). Masses follow a two-level spectrum: a few heavy stars among many light
//! ones (by default 10 % of the disk's stars and the whole bulge are heavy, 100 times a light
//! star: the light 88 % of the stars carry 7 % of the mass, which is what makes ignoring them
//! in the heavy stars' forces a fair approximation), and the SLOD-tree partitions by mass (§3.3, §6.1): two ROIs over all space, the heavy
//! band first with small clusters, the light band with large clusters; heavy clusters bypass the
//! light tree when forces are computed.

use super::plummer::recentre;
use super::NbodyScene;
use crate::error::{Result, SlodError};
use crate::motion::MotionModel;
use crate::roi::{Aabb, Region, Roi, RoiParams};
use crate::store::Body;
use glam::DVec3;
use glam::Vec3;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Galaxy settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GalaxyConfig {
    /// Stars.
    pub stars: usize,
    /// Seed of the sampler.
    pub seed: u64,
    /// Fraction of the disk's stars that are heavy (bulge stars are all heavy).
    pub heavy_fraction: f64,
    /// Mass of a heavy star over a light one.
    pub heavy_mass_ratio: f64,
    /// Fraction of the stars in the bulge (all of them heavy: a hot, isotropic bulge never
    /// passes the velocity tests of a merge, so its stars stay single; few and heavy, they stay
    /// cheap).
    pub bulge_fraction: f64,
    /// Bulge Plummer scale.
    pub bulge_scale: f64,
    /// Disk sech² scale height.
    pub disk_height: f64,
    /// Velocity dispersion of the disk, as a fraction of the circular velocity.
    pub dispersion: f64,
    /// Plummer softening length ε.
    pub softening: f64,
    /// Time step.
    pub dt: f64,
    /// Maximum cluster size of the light band.
    pub max_cluster: u32,
    /// Maximum cluster size of the heavy band.
    pub heavy_max_cluster: u32,
    /// Grid cell edge in breadths (see `RoiParams::cell_size`).
    pub cell_breadths: f32,
    /// Maximum cluster breadth (both bands); `None` picks one that keeps about the same number
    /// of stars per grid cell at any star count.
    pub breadth: Option<f32>,
    /// Velocity-angle limit θ of merges, radians.
    pub merge_theta: f32,
    /// Speed-ratio limit λ of merges.
    pub merge_lambda: f32,
    /// Partition by mass (two ROIs); without it one ROI holds every star.
    pub partition: bool,
    /// Heavy clusters ignore the light ones (§6.1); light clusters always feel both. Off by
    /// default: the light band is 7 % of the mass, and ignoring it cost the linear model's
    /// density error 0.04 → 0.27 (issue 18).
    pub bypass: bool,
    /// The linear model's near-field radius factor ([`crate::system::near_field`]); 0 for no
    /// near field (clusters with a heavy star inside are halved instead); `None` picks
    /// [`crate::system::near_field::default_factor`] for the star count.
    pub near_field: Option<f64>,
    /// Most steps between a cluster's near-field evaluations ([`crate::system::near_field`]'s
    /// cadence); `None` picks [`crate::system::near_field::default_every`] for `dt` (8 at the
    /// default step).
    pub near_every: Option<u32>,
    /// How clusters' members move. Rigid by default: on this galaxy the linear model measured
    /// the same density error (0.27 at every k, 10,000 stars, 4 time units: the heavy stars,
    /// which are unclustered, set it) and a 2–4× lower energy drift, but it must split light
    /// clusters wherever a heavy star sits inside one, and runs at 0.6× Barnes-Hut's speed
    /// against the rigid model's 3–4.5× (docs/results.md, "Galaxy: the two motion models").
    pub model: MotionModel,
}

/// The N-body scenes' default cell edge, in breadths: one, as before cells and breadths were
/// set apart. Stars move a fraction of a cell a step, so cells are no relocation hot spot here,
/// and larger cells measurably worsened the energy drift (the merge search then looks among the
/// last arrivals of a cell several breadths wide): see docs/results.md, "Where the SLOD
/// galaxy's error comes from".
pub const NBODY_CELL_BREADTHS: f32 = 1.0;

impl Default for GalaxyConfig {
    fn default() -> Self {
        Self {
            stars: 100_000,
            seed: 1,
            heavy_fraction: 0.1,
            heavy_mass_ratio: 100.0,
            bulge_fraction: 0.02,
            bulge_scale: 0.2,
            disk_height: 0.05,
            dispersion: 0.05,
            softening: 0.05,
            dt: 0.01,
            max_cluster: 16,
            heavy_max_cluster: 1,
            cell_breadths: NBODY_CELL_BREADTHS,
            breadth: None,
            merge_theta: 0.3,
            merge_lambda: 1.3,
            partition: true,
            bypass: false,
            near_field: None,
            near_every: None,
            model: MotionModel::Rigid,
        }
    }
}

impl GalaxyConfig {
    /// Mass of a light star and the heavy/light threshold.
    pub fn masses(&self) -> (f64, f64) {
        let n = self.stars as f64;
        let heavy = self.bulge_fraction + (1.0 - self.bulge_fraction) * self.heavy_fraction;
        let light = 1.0 / (n * (1.0 - heavy) + n * heavy * self.heavy_mass_ratio);
        (light, light * self.heavy_mass_ratio.sqrt())
    }

    /// The near-field radius factor used: the configured one, or
    /// [`crate::system::near_field::default_factor`] for the star count.
    pub fn near_field(&self) -> f64 {
        self.near_field
            .unwrap_or_else(|| crate::system::near_field::default_factor(self.stars))
    }

    /// The breadth used: the configured one, or `0.8 · sqrt(10⁴ / stars)` within [0.05, 2].
    pub fn breadth(&self) -> f32 {
        self.breadth
            .unwrap_or((0.8 * (1e4 / self.stars.max(1) as f64).sqrt()).clamp(0.05, 2.0) as f32)
    }
}

/// Samples the galaxy's stars.
///
/// ```
/// use slod::scene::galaxy::{galaxy, GalaxyConfig};
/// let s = galaxy(&GalaxyConfig { stars: 1_000, ..Default::default() }).unwrap();
/// assert_eq!(s.bodies.len(), 1_000);
/// assert_eq!(s.rois.len(), 2); // heavy band, light band
/// assert!(galaxy(&GalaxyConfig { stars: 0, ..Default::default() }).is_err());
/// ```
pub fn galaxy(cfg: &GalaxyConfig) -> Result<NbodyScene> {
    const MAX: f64 = crate::error::MAX_MAGNITUDE as f64;
    let bad = |name, value: f64, why| Err(SlodError::BadParameter { name, value, why });
    if cfg.stars == 0 {
        return bad("stars", 0.0, "a galaxy needs at least one star");
    }
    if cfg.stars > super::MAX_BODIES {
        return bad(
            "stars",
            cfg.stars as f64,
            "more than MAX_BODIES (10^8): refused before allocating",
        );
    }
    for (name, v) in [
        ("heavy_fraction", cfg.heavy_fraction),
        ("bulge_fraction", cfg.bulge_fraction),
    ] {
        if !(0.0..=1.0).contains(&v) {
            return bad(name, v, "fractions must lie in [0, 1]");
        }
    }
    // At most MAX_MAGNITUDE: a light star's mass, 1 / (N · ratio), must not round to 0 in
    // the f32 store (a ratio of 1e30 made massless clusters, issue 20).
    if !(cfg.heavy_mass_ratio >= 1.0 && cfg.heavy_mass_ratio <= MAX) {
        return bad(
            "heavy_mass_ratio",
            cfg.heavy_mass_ratio,
            "must lie in [1, 10^9] (MAX_MAGNITUDE)",
        );
    }
    if !(cfg.dt > 0.0 && cfg.dt.is_finite()) {
        return bad("dt", cfg.dt, "the time step must be finite and > 0");
    }
    for (name, v) in [
        ("softening", cfg.softening),
        ("bulge_scale", cfg.bulge_scale),
        ("disk_height", cfg.disk_height),
        ("dispersion", cfg.dispersion),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return bad(name, v, "must be finite and >= 0");
        }
        // Lengths and the dispersion scale the stars' positions and speeds, which the engines
        // square in f32 (a bulge scale of 1e30 stepped to NaN, issue 20).
        if v > MAX {
            return bad(name, v, "must be at most 10^9 (MAX_MAGNITUDE)");
        }
    }
    let mut rng = Pcg64Mcg::seed_from_u64(cfg.seed);
    let n = cfg.stars;
    let (light, threshold) = cfg.masses();
    let mut pos = Vec::with_capacity(n);
    let mut mass = Vec::with_capacity(n);
    let mut in_disk = Vec::with_capacity(n);
    for _ in 0..n {
        let bulge = rng.random::<f64>() < cfg.bulge_fraction;
        let heavy = bulge || rng.random::<f64>() < cfg.heavy_fraction;
        mass.push(if heavy {
            light * cfg.heavy_mass_ratio
        } else {
            light
        });
        let phi = 2.0 * std::f64::consts::PI * rng.random::<f64>();
        if bulge {
            // Plummer bulge: r = a / sqrt(X^{-2/3} − 1), cut at 99 % of its mass.
            let x = (rng.random::<f64>() * 0.99).max(1e-12);
            let r = cfg.bulge_scale / (x.powf(-2.0 / 3.0) - 1.0).sqrt();
            let z = 2.0 * rng.random::<f64>() - 1.0;
            let s = (1.0 - z * z).sqrt();
            pos.push([r * s * phi.cos(), r * s * phi.sin(), r * z]);
            in_disk.push(false);
        } else {
            // Exponential disk: R e^{−R} is Gamma(2), the sum of two unit exponentials;
            // truncated at 6 scale lengths. sech² vertical profile: z = h artanh(2u − 1).
            let r = loop {
                let r = -(rng.random::<f64>().max(1e-300) * rng.random::<f64>().max(1e-300)).ln();
                if r < 6.0 {
                    break r;
                }
            };
            let u = rng.random::<f64>().clamp(1e-9, 1.0 - 1e-9);
            let z = cfg.disk_height * (2.0 * u - 1.0).atanh();
            pos.push([r * phi.cos(), r * phi.sin(), z]);
            in_disk.push(true);
        }
    }
    // Enclosed mass by spherical radius, then the softened circular speed.
    let mut by_r: Vec<usize> = (0..n).collect();
    let radius = |p: &[f64; 3]| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
    by_r.sort_by(|&a, &b| radius(&pos[a]).total_cmp(&radius(&pos[b])).then(a.cmp(&b)));
    let mut enclosed = vec![0.0; n];
    let mut acc = 0.0;
    for &i in &by_r {
        acc += mass[i];
        enclosed[i] = acc;
    }
    let eps2 = cfg.softening * cfg.softening;
    let mut vel = Vec::with_capacity(n);
    for i in 0..n {
        let p = pos[i];
        let r = radius(&p);
        let vc = (enclosed[i] * r * r / (r * r + eps2).powf(1.5)).sqrt();
        let mut gauss = || {
            let u1: f64 = rng.random::<f64>().max(1e-300);
            let u2: f64 = rng.random();
            (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
        };
        if in_disk[i] {
            let rc = (p[0] * p[0] + p[1] * p[1]).sqrt().max(1e-12);
            let s = cfg.dispersion * vc;
            vel.push([
                -vc * p[1] / rc + s * gauss(),
                vc * p[0] / rc + s * gauss(),
                s * gauss(),
            ]);
        } else {
            // Isotropic bulge, σ² = v_c² / 3.
            let s = vc / 3f64.sqrt();
            vel.push([s * gauss(), s * gauss(), s * gauss()]);
        }
    }
    // The sampled counts fluctuate: scale the masses to a total of exactly 1 (a fraction of a
    // per cent, far inside the factor sqrt(ratio) between each band and the threshold).
    let total: f64 = mass.iter().sum();
    mass.iter_mut().for_each(|m| *m /= total);
    recentre(&mut pos, &mut vel, &mass);
    let bodies = (0..n)
        .map(|i| Body {
            pos: DVec3::from(pos[i]),
            vel: DVec3::from(vel[i]),
            // f32-exact: the SLOD store keeps masses in f32, so both engines integrate the
            // same masses (positions and velocities keep f64).
            mass: f64::from(mass[i] as f32),
        })
        .collect();
    let breadth = cfg.breadth();
    let grid = Aabb::new(Vec3::new(-8.0, -8.0, -2.0), Vec3::new(8.0, 8.0, 2.0));
    let params = |k| -> Result<RoiParams> {
        let p = RoiParams {
            cell_size: cfg.cell_breadths * breadth,
            ..RoiParams::new(k, breadth, cfg.merge_theta, cfg.merge_lambda)?
        };
        p.validate()?;
        Ok(p)
    };
    let light_roi = Roi::new(
        "light",
        Region::Everywhere { grid },
        params(cfg.max_cluster)?,
    )?;
    let rois = if cfg.partition {
        let t = threshold as f32;
        vec![
            Roi::new(
                "heavy",
                Region::Everywhere { grid },
                params(cfg.heavy_max_cluster)?,
            )?
            .with_mass_band(t, f32::INFINITY)?,
            light_roi.with_mass_band(0.0, t)?,
        ]
    } else {
        vec![light_roi]
    };
    let scene = NbodyScene {
        bodies,
        heavy_rois: usize::from(cfg.partition),
        bypass: cfg.partition && cfg.bypass,
        near_field: Some(cfg.near_field()).filter(|&f| f > 0.0),
        near_every: cfg
            .near_every
            .unwrap_or_else(|| crate::system::near_field::default_every(cfg.dt)),
        rois,
        dt: cfg.dt,
        softening: cfg.softening,
        model: cfg.model,
    };
    scene.validate()?;
    Ok(scene)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::system::near_field::{default_factor, NEAR_FACTOR};

    #[test]
    fn the_near_field_factor_follows_the_star_count_unless_set() {
        assert_eq!(default_factor(2_000), NEAR_FACTOR);
        assert_eq!(default_factor(10_000), NEAR_FACTOR);
        assert!((default_factor(40_000) - 1.5).abs() < 1e-12);
        assert_eq!(default_factor(100_000), 1.0);
        assert_eq!(default_factor(1_000_000), 1.0);
        assert_eq!(default_factor(0), NEAR_FACTOR);
        let cfg = |stars, near_field| GalaxyConfig {
            stars,
            near_field,
            model: MotionModel::Linear,
            ..Default::default()
        };
        assert_eq!(
            galaxy(&cfg(2_000, None)).unwrap().near_field,
            Some(NEAR_FACTOR)
        );
        assert_eq!(galaxy(&cfg(40_000, None)).unwrap().near_field, Some(1.5));
        assert_eq!(
            galaxy(&cfg(40_000, Some(2.5))).unwrap().near_field,
            Some(2.5)
        );
        assert_eq!(galaxy(&cfg(2_000, Some(0.0))).unwrap().near_field, None);
    }
}
