//! Emitters (§5.1, §6.1): seeded, deterministic particle sources with a rate, a cone of
//! directions, speed and lifetime jitter, and an active time window.

use crate::error::{finite, finite3, Result, SlodError};
use crate::store::ParticleInit;
use glam::Vec3;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// A particle source.
#[derive(Debug, Clone)]
pub struct Emitter {
    /// Nozzle position.
    pub position: Vec3,
    /// Unit direction of the cone's axis.
    pub direction: Vec3,
    /// Cone half-angle, radians.
    pub spread: f32,
    /// Mean launch speed, m/s.
    pub speed: f32,
    /// Relative speed jitter: speed is uniform in `speed·(1 ± jitter)`.
    pub speed_jitter: f32,
    /// Particles per second.
    pub rate: f32,
    /// Mean lifetime, s.
    pub lifetime: f32,
    /// Relative lifetime jitter.
    pub lifetime_jitter: f32,
    /// Mass of each particle.
    pub mass: f32,
    /// Emission starts at this simulated time.
    pub start: f64,
    rng: Pcg64Mcg,
    carry: f64,
}

/// What an emitter is made from (checked by [`Emitter::new`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EmitterSpec {
    /// Nozzle position.
    pub position: Vec3,
    /// Cone axis (normalised by `new`).
    pub direction: Vec3,
    /// Cone half-angle, radians, in [0, π].
    pub spread: f32,
    /// Mean launch speed.
    pub speed: f32,
    /// Relative speed jitter in [0, 1).
    pub speed_jitter: f32,
    /// Particles per second (>= 0).
    pub rate: f32,
    /// Mean lifetime (> 0).
    pub lifetime: f32,
    /// Relative lifetime jitter in [0, 1).
    pub lifetime_jitter: f32,
    /// Particle mass (>= 0).
    pub mass: f32,
    /// Start time.
    pub start: f64,
}

fn check(name: &'static str, ok: bool, value: f32, why: &'static str) -> Result<()> {
    if ok {
        Ok(())
    } else {
        Err(SlodError::BadParameter {
            name,
            value: f64::from(value),
            why,
        })
    }
}

impl Emitter {
    /// A checked emitter with its own seeded random stream.
    ///
    /// ```
    /// use slod::emitter::{Emitter, EmitterSpec};
    /// use glam::Vec3;
    /// let spec = EmitterSpec { position: Vec3::ZERO, direction: Vec3::Y, spread: 0.1, speed: 5.0,
    ///     speed_jitter: 0.05, rate: 600.0, lifetime: 3.0, lifetime_jitter: 0.1, mass: 1e-3, start: 0.0 };
    /// let mut e = Emitter::new(spec, 7).unwrap();
    /// let mut out = Vec::new();
    /// e.emit(0.0, 0.1, &mut out);
    /// assert_eq!(out.len(), 60);
    /// ```
    pub fn new(spec: EmitterSpec, seed: u64) -> Result<Self> {
        finite3("emitter position", spec.position)?;
        finite3("emitter direction", spec.direction)?;
        check(
            "direction",
            spec.direction.length() > 0.0,
            spec.direction.length(),
            "must be nonzero",
        )?;
        check(
            "spread",
            (0.0..=std::f32::consts::PI).contains(&spec.spread),
            spec.spread,
            "must be in [0, pi]",
        )?;
        check(
            "speed",
            spec.speed.is_finite() && spec.speed >= 0.0,
            spec.speed,
            "must be finite and >= 0",
        )?;
        check(
            "speed_jitter",
            (0.0..1.0).contains(&spec.speed_jitter),
            spec.speed_jitter,
            "must be in [0, 1)",
        )?;
        check(
            "rate",
            spec.rate.is_finite() && spec.rate >= 0.0,
            spec.rate,
            "must be finite and >= 0",
        )?;
        check(
            "lifetime",
            spec.lifetime.is_finite() && spec.lifetime > 0.0,
            spec.lifetime,
            "must be finite and > 0",
        )?;
        check(
            "lifetime_jitter",
            (0.0..1.0).contains(&spec.lifetime_jitter),
            spec.lifetime_jitter,
            "must be in [0, 1)",
        )?;
        finite("emitter mass", "m", spec.mass)?;
        if spec.mass < 0.0 {
            return Err(SlodError::NegativeMass(spec.mass));
        }
        Ok(Self {
            position: spec.position,
            direction: spec.direction.normalize(),
            spread: spec.spread,
            speed: spec.speed,
            speed_jitter: spec.speed_jitter,
            rate: spec.rate,
            lifetime: spec.lifetime,
            lifetime_jitter: spec.lifetime_jitter,
            mass: spec.mass,
            start: spec.start,
            rng: Pcg64Mcg::seed_from_u64(seed),
            carry: 0.0,
        })
    }

    /// Appends the particles emitted during the step `[t, t + dt)` to `out`. Each is placed as
    /// if born at a uniformly random moment in the step (so a stream has no visible banding).
    pub fn emit(&mut self, t: f64, dt: f32, out: &mut Vec<ParticleInit>) {
        if t + f64::from(dt) <= self.start {
            return;
        }
        let active = (t + f64::from(dt) - t.max(self.start)).min(f64::from(dt));
        self.carry += f64::from(self.rate) * active;
        let n = self.carry.floor();
        self.carry -= n;
        let (u, w) = self.direction.any_orthonormal_pair();
        let cos_max = self.spread.cos();
        for _ in 0..n as usize {
            // Uniform on the spherical cap: cos of the polar angle uniform in [cos_max, 1].
            let cos_a = 1.0 - self.rng.random::<f32>() * (1.0 - cos_max);
            let sin_a = (1.0 - cos_a * cos_a).max(0.0).sqrt();
            let phi = self.rng.random::<f32>() * std::f32::consts::TAU;
            let dir = self.direction * cos_a + (u * phi.cos() + w * phi.sin()) * sin_a;
            let speed =
                self.speed * (1.0 + self.speed_jitter * (2.0 * self.rng.random::<f32>() - 1.0));
            let life = self.lifetime
                * (1.0 + self.lifetime_jitter * (2.0 * self.rng.random::<f32>() - 1.0));
            let age = self.rng.random::<f32>() * dt;
            let vel = dir * speed;
            out.push(ParticleInit {
                pos: self.position + vel * age,
                vel,
                mass: self.mass,
                death_time: (t + f64::from(dt - age) + f64::from(life)) as f32,
            });
        }
    }
}
