//! Emitters (§5.1, §6.1): seeded, deterministic particle sources with a rate, a cone of
//! directions, speed and lifetime jitter, and an active time window.
//!
//! **Emission is a vectorised loop**, the same for the baseline and SLOD: no emitter clusters
//! away the cost of drawing its particles, so at a few ns a particle it caps every speed-up.
//! The random numbers are counter-based ([`uniform`]: a 32-bit integer hash of the seed, the
//! particle's serial number and the draw), so particle `n`'s draws do not depend on any other
//! particle's, and the loop body has no sequential state: LLVM packs it into SIMD lanes. The
//! cone's azimuth uses polynomial sine and cosine ([`sin_cos_turns`]) instead of libm calls,
//! which do not vectorise. Birth moments within a step are stratified (particle `i` of `n` is
//! born in the `i`-th `n`-th of the step, at a random point of it), so a step's particles come
//! out ordered along the stream: SLOD cuts them into clusters without sorting.
//!
//! **Emission volumes** ([`EmissionVolume`], the `storm`'s snow): an emitter may give birth
//! over a box instead of at a point. Its particles are stratified along a space-filling curve
//! through the box (a k-d curve: each level halves the box's longest side, so its cells stay
//! near-cubic however flat the box), and each step covers the next `1/sweep` of the curve, so
//! a step's births are one compact piece of the box, in curve order: consecutive particles
//! are neighbours, and SLOD's batched births (`SlodSim::spawn_phase`) cut them into full
//! clusters without sorting, as they cut a nozzle's stream. Over `sweep` steps the whole box is
//! covered once; the volume's height spreads the sweeps' layers into one another.

use crate::error::{finite, finite3, within_magnitude, within_magnitude3, Result, SlodError};
use crate::store::ParticleBatch;
use glam::Vec3;

/// Most particles an emitter may give birth to a second (a hundred times the large scenes'
/// nozzles). With steps of at most [`crate::system::MAX_FIELD_DT`], a step's births are at
/// most 10⁷ an emitter (issue 20: a scene file's `dt = 1e9` asked for a 28 GB batch of births
/// and aborted).
pub const MAX_RATE: f64 = 1e7;

/// A particle source.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Emitter {
    /// Nozzle position.
    pub(crate) position: Vec3,
    /// Unit direction of the cone's axis.
    pub(crate) direction: Vec3,
    /// Cone half-angle, radians.
    pub(crate) spread: f32,
    /// Mean launch speed, m/s.
    pub(crate) speed: f32,
    /// Relative speed jitter: speed is uniform in `speed·(1 ± jitter)`.
    pub(crate) speed_jitter: f32,
    /// Particles per second.
    pub(crate) rate: f32,
    /// Mean lifetime, s.
    pub(crate) lifetime: f32,
    /// Relative lifetime jitter.
    pub(crate) lifetime_jitter: f32,
    /// Mass of each particle.
    pub(crate) mass: f32,
    /// Emission starts at this simulated time.
    pub(crate) start: f64,
    seed: u32,
    serial: u32,
    carry: f64,
    /// Births over a box instead of at `position`, when set.
    #[serde(default)]
    volume: Option<EmissionVolume>,
    /// Steps that emitted so far: which piece of the volume's curve comes next.
    #[serde(default)]
    sweep_step: u32,
}

/// Levels of the space-filling curve through an emission volume: 2³⁰ cells.
const CURVE_LEVELS: usize = 30;

/// A box an emitter's particles are born in (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EmissionVolume {
    /// Half the box's extent along each axis, m; the box is centred on the emitter's position.
    pub half_extent: Vec3,
    /// Steps in which the births sweep the whole box once (≥ 1).
    pub sweep: u32,
}

impl EmissionVolume {
    /// A checked volume: finite, non-negative half extents and `sweep` ≥ 1.
    ///
    /// ```
    /// use slod::emitter::EmissionVolume;
    /// use glam::Vec3;
    /// assert!(EmissionVolume::new(Vec3::new(40.0, 1.0, 8.0), 30).is_ok());
    /// assert!(EmissionVolume::new(Vec3::new(-1.0, 1.0, 8.0), 30).is_err());
    /// assert!(EmissionVolume::new(Vec3::ONE, 0).is_err());
    /// ```
    pub fn new(half_extent: Vec3, sweep: u32) -> Result<Self> {
        let v = EmissionVolume { half_extent, sweep };
        v.validate()?;
        Ok(v)
    }

    /// Names the first bad value.
    pub fn validate(&self) -> Result<()> {
        finite3("emission volume half_extent", self.half_extent)?;
        within_magnitude3("half_extent", self.half_extent)?;
        let h = self.half_extent;
        check(
            "half_extent",
            h.min_element() >= 0.0,
            h.min_element(),
            "an emission volume's half extents must be >= 0",
        )?;
        if self.sweep == 0 {
            return Err(SlodError::BadParameter {
                name: "sweep",
                value: 0.0,
                why: "an emission volume is swept in at least 1 step",
            });
        }
        Ok(())
    }

    /// The axis each level of the curve halves, coarsest first: the longest side of the cell
    /// so far (ties: x, then y, then z), none once every side is zero.
    fn levels(&self) -> ([u8; CURVE_LEVELS], [u32; 3]) {
        let mut side = self.half_extent.to_array();
        let mut axes = [3u8; CURVE_LEVELS];
        let mut bits = [0u32; 3];
        for axis in &mut axes {
            let a = (0..3).fold(0, |m, k| if side[k] > side[m] { k } else { m });
            if side[a] <= 0.0 {
                break;
            }
            *axis = a as u8;
            side[a] *= 0.5;
            bits[a] += 1;
        }
        (axes, bits)
    }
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
            value: crate::error::f32_value(value),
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
    /// let mut out = slod::store::ParticleBatch::default();
    /// e.emit(0.0, 0.1, &mut out);
    /// assert_eq!(out.len(), 60);
    /// ```
    pub fn new(spec: EmitterSpec, seed: u64) -> Result<Self> {
        finite3("emitter position", spec.position)?;
        finite3("emitter direction", spec.direction)?;
        within_magnitude3("position", spec.position)?;
        within_magnitude3("direction", spec.direction)?;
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
        within_magnitude("speed", spec.speed)?;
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
            "rate",
            f64::from(spec.rate) <= MAX_RATE,
            spec.rate,
            "at most MAX_RATE (10^7) particles a second",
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
        if !spec.start.is_finite() {
            return Err(SlodError::BadParameter {
                name: "start",
                value: spec.start,
                why: "must be finite",
            });
        }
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
            seed: (seed ^ (seed >> 32)) as u32,
            serial: 0,
            carry: 0.0,
            volume: None,
            sweep_step: 0,
        })
    }

    /// This emitter giving birth over `volume` instead of at its position (checked).
    pub fn with_volume(mut self, volume: EmissionVolume) -> Result<Self> {
        volume.validate()?;
        self.volume = Some(volume);
        Ok(self)
    }

    /// The emission volume, if births are spread over one.
    pub fn volume(&self) -> Option<EmissionVolume> {
        self.volume
    }

    /// An emitter whose random stream is `stream` itself (what [`Emitter::stream`] returns, as
    /// scene files store it), not a seed hashed to one.
    ///
    /// A direction already of unit length (within 1e-5) is kept as given rather than
    /// normalised again, so that a scene written to a file reads back bit for bit.
    pub fn with_stream(spec: EmitterSpec, stream: u32) -> Result<Self> {
        let mut e = Emitter::new(spec, 0)?;
        e.seed = stream;
        if (spec.direction.length() - 1.0).abs() < 1e-5 {
            e.direction = spec.direction;
        }
        Ok(e)
    }

    /// The emitter's random stream.
    pub fn stream(&self) -> u32 {
        self.seed
    }

    /// Changes the emitter's spec (checked as [`Emitter::new`] checks it; on an error nothing
    /// changes). Its random stream goes on where it was, so a moved nozzle does not repeat
    /// the particles it already emitted.
    pub fn set_spec(&mut self, spec: EmitterSpec) -> Result<()> {
        let fresh = Emitter::new(spec, 0)?;
        *self = Emitter {
            seed: self.seed,
            serial: self.serial,
            carry: self.carry,
            volume: self.volume,
            sweep_step: self.sweep_step,
            ..fresh
        };
        Ok(())
    }

    /// The emitter's spec now.
    pub fn spec(&self) -> EmitterSpec {
        EmitterSpec {
            position: self.position,
            direction: self.direction,
            spread: self.spread,
            speed: self.speed,
            speed_jitter: self.speed_jitter,
            rate: self.rate,
            lifetime: self.lifetime,
            lifetime_jitter: self.lifetime_jitter,
            mass: self.mass,
            start: self.start,
        }
    }

    /// Appends the particles emitted during the step `[t, t + dt)` to `out`. Each is placed as
    /// if born at a random moment of its stratum of the step (so a stream has no visible
    /// banding), in birth order: the latest-born (nearest the nozzle) last.
    pub fn emit(&mut self, t: f64, dt: f32, out: &mut ParticleBatch) {
        if t + f64::from(dt) <= self.start {
            return;
        }
        let active = (t + f64::from(dt) - t.max(self.start)).min(f64::from(dt));
        self.carry += f64::from(self.rate) * active;
        let n = self.carry.floor();
        self.carry -= n;
        let n = n as usize;
        if n == 0 {
            return;
        }
        let at = out.grow(n);
        let (u, w) = self.direction.any_orthonormal_pair();
        let cos_max = self.spread.cos();
        let (seed, serial) = (self.seed, self.serial);
        self.serial = self.serial.wrapping_add(n as u32);
        let d = self.direction;
        let (p0, speed, sj, life, lj) = (
            self.position,
            self.speed,
            self.speed_jitter,
            self.lifetime,
            self.lifetime_jitter,
        );
        let end = t + f64::from(dt);
        let m = self.mass;
        let inv_n = 1.0 / n as f32;
        let [px, py, pz] = &mut out.pos;
        let [vx, vy, vz] = &mut out.vel;
        // Exactly `n` long, so that the loop below has no bounds checks (which kept it scalar).
        let r = at..at + n;
        let (px, py, pz) = (&mut px[r.clone()], &mut py[r.clone()], &mut pz[r.clone()]);
        let (vx, vy, vz) = (&mut vx[r.clone()], &mut vy[r.clone()], &mut vz[r.clone()]);
        let (mass, death) = (&mut out.mass[r.clone()], &mut out.death[r]);
        // Births over a volume: particle i's point of the step's piece of the curve.
        let curve = self.volume.map(|v| {
            let (axes, bits) = v.levels();
            let piece = self.sweep_step % v.sweep;
            self.sweep_step = self.sweep_step.wrapping_add(1);
            (v, axes, bits, piece)
        });
        let draw = Draw {
            seed,
            serial,
            cos_max,
            speed,
            speed_jitter: sj,
            life,
            life_jitter: lj,
            dt,
            inv_n,
            end,
            mass: m,
            axes: [d, u, w],
        };
        let out = [px, py, pz, vx, vy, vz, mass, death];
        // Two loops, not one with a branch: the curve's bit loop inside the body made the
        // particle loop an outer loop, which LLVM does not vectorise (measured: 27 ns a
        // particle with a point emitter, either way).
        match curve {
            None => crate::dynamics::vectorised(
                #[inline(always)]
                move || draw.fill(out, Births::At(p0)),
            ),
            Some((vol, axes, bits, piece)) => {
                // The curve's cells first, level by level over all the births (the bit loop
                // outermost, so each inner loop is one vectorised pass), then the particles.
                let mut cells = [vec![0u32; n], vec![0u32; n], vec![0u32; n]];
                crate::dynamics::vectorised(
                    #[inline(always)]
                    || {
                        let along = |i: usize| {
                            let k = serial.wrapping_add(i as u32);
                            (piece as f32 + (i as f32 + uniform(seed, k, 5)) * inv_n)
                                / vol.sweep as f32
                        };
                        curve_cells(&axes, along, &mut cells);
                    },
                );
                let h = vol.half_extent.to_array();
                let scale = bits.map(|b| (1u64 << b) as f32);
                // The cells' centres first, a pass an axis, then the particles from them: read
                // through a closure inside `fill`, the cells' columns kept their bounds checks
                // and the whole particle loop scalar (39 ns a birth on the large storm's
                // emitter, against 6-8 for a point emitter's).
                let mut base = [vec![0.0f32; n], vec![0.0f32; n], vec![0.0f32; n]];
                crate::dynamics::vectorised(
                    #[inline(always)]
                    move || {
                        for (a, b) in base.iter_mut().enumerate() {
                            let (o, h, scale) = (p0[a], h[a], scale[a]);
                            for (b, &c) in b.iter_mut().zip(&cells[a]) {
                                // The cell's centre, relative to the volume's centre.
                                *b = o + h * (2.0 * (c as f32 + 0.5) / scale - 1.0);
                            }
                        }
                        draw.fill(out, Births::Each(&base))
                    },
                );
            }
        }
    }
}

/// Where an emission's particles are born ([`Draw::fill`]): all at one point, or each at its
/// own (per axis, one entry a particle).
#[derive(Clone, Copy)]
enum Births<'a> {
    At(Vec3),
    Each(&'a [Vec<f32>; 3]),
}

/// What one emission's particles are drawn from ([`Emitter::emit`]): the random stream, the
/// cone of directions (its axis and two orthonormal vectors), speeds, lifetimes and the step.
#[derive(Clone, Copy)]
struct Draw {
    seed: u32,
    serial: u32,
    cos_max: f32,
    speed: f32,
    speed_jitter: f32,
    life: f32,
    life_jitter: f32,
    dt: f32,
    inv_n: f32,
    end: f64,
    mass: f32,
    axes: [Vec3; 3],
}

impl Draw {
    /// Writes particle `i` of the emission into `out` (positions, velocities, mass, death
    /// time, each exactly the emission's length), born at `births` (`k` its draw number). One
    /// particle per iteration, no loop-carried state: the body vectorises (in 256-bit lanes
    /// where the CPU has AVX2; the same IEEE operations, so the same bits).
    #[inline(always)]
    fn fill(self, out: [&mut [f32]; 8], births: Births<'_>) {
        let [px, py, pz, vx, vy, vz, mass, death] = out;
        let n = px.len();
        // Every column exactly `n` long: no bounds checks in the loop.
        let (each, at) = match births {
            Births::Each([bx, by, bz]) => (Some((&bx[..n], &by[..n], &bz[..n])), Vec3::ZERO),
            Births::At(p) => (None, p),
        };
        let (py, pz, vx, vy, vz) = (
            &mut py[..n],
            &mut pz[..n],
            &mut vx[..n],
            &mut vy[..n],
            &mut vz[..n],
        );
        let (mass, death) = (&mut mass[..n], &mut death[..n]);
        let [d, u, w] = self.axes;
        let seed = self.seed;
        for i in 0..n {
            let k = self.serial.wrapping_add(i as u32);
            // Uniform on the spherical cap: cos of the polar angle uniform in [cos_max, 1].
            let cos_a = 1.0 - uniform(seed, k, 0) * (1.0 - self.cos_max);
            let sin_a = (1.0 - cos_a * cos_a).max(0.0).sqrt();
            let (s_phi, c_phi) = sin_cos_turns(uniform(seed, k, 1));
            let v = self.speed * (1.0 + self.speed_jitter * (2.0 * uniform(seed, k, 2) - 1.0));
            let l = self.life * (1.0 + self.life_jitter * (2.0 * uniform(seed, k, 3) - 1.0));
            // Stratified age: the first particle is the oldest.
            let age = self.dt * (1.0 - (i as f32 + uniform(seed, k, 4)) * self.inv_n);
            let dir = d * cos_a + (u * c_phi + w * s_phi) * sin_a;
            let vel = dir * v;
            let birth = match each {
                Some((bx, by, bz)) => Vec3::new(bx[i], by[i], bz[i]),
                None => at,
            };
            let pos = birth + vel * age;
            px[i] = pos.x;
            py[i] = pos.y;
            pz[i] = pos.z;
            vx[i] = vel.x;
            vy[i] = vel.y;
            vz[i] = vel.z;
            mass[i] = self.mass;
            death[i] = (self.end - f64::from(age) + f64::from(l)) as f32;
        }
    }
}

/// The cells of the k-d curve through a volume (axes per level `axes`) at the fractions
/// `along(i)` (in `[0, 1)`) of its length, one per entry of `cells` (per axis: the cell's index
/// along it): the cell the curve's `⌊along·2³⁰⌋`-th step is in. The index's bits go to their
/// levels' axes, one level at a time over every entry, so each pass is a vectorised loop.
#[inline(always)]
fn curve_cells(axes: &[u8; CURVE_LEVELS], along: impl Fn(usize) -> f32, cells: &mut [Vec<u32>; 3]) {
    let n = cells[0].len();
    // A loop into a buffer, not `map().collect()` (whose out-of-line `from_iter` ran scalar,
    // outside the AVX2 build: 38 % of an emission's samples), and through `i32` (the value is
    // at most 2³⁰, so the same bits; Rust's saturating `as u32` has no AVX2 form).
    let mut index = vec![0u32; n];
    for (i, x) in index.iter_mut().enumerate() {
        let v = (along(i).clamp(0.0, 1.0) * (1u32 << CURVE_LEVELS) as f32) as i32 as u32;
        *x = v.min((1u32 << CURVE_LEVELS) - 1);
    }
    for (level, &axis) in axes.iter().enumerate() {
        // Levels past the curve's last carry the axis 3: no cell's index takes their bit.
        let Some(c) = cells.get_mut(axis as usize) else {
            continue;
        };
        let shift = CURVE_LEVELS - 1 - level;
        for (ci, &x) in c[..n].iter_mut().zip(&index) {
            *ci = (*ci << 1) | ((x >> shift) & 1);
        }
    }
}

/// A uniform draw in `[0, 1)`: draw `d` of particle `k` of the stream `seed`. A counter-based
/// generator: two rounds of a 32-bit multiply–xorshift hash (the `lowbias32` constants), so
/// every particle's draws are independent of the others' and the loop over particles
/// vectorises. Deterministic across machines and thread counts.
#[inline(always)]
pub fn uniform(seed: u32, k: u32, d: u32) -> f32 {
    let mut x = seed ^ k.wrapping_mul(0x9E37_79B9) ^ d.wrapping_mul(0x85EB_CA6B);
    for _ in 0..2 {
        x ^= x >> 16;
        x = x.wrapping_mul(0x7FEB_352D);
        x ^= x >> 15;
        x = x.wrapping_mul(0x846C_A68B);
        x ^= x >> 16;
    }
    (x >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// `(sin, cos)` of `2π·u` for `u` in `[0, 1)`: branch-free polynomials (Taylor to degree 11 and
/// 12 on `[-π/2, π/2]`, error below 1e-7), so a loop over particles vectorises.
#[inline(always)]
pub fn sin_cos_turns(u: f32) -> (f32, f32) {
    use std::f32::consts::{PI, TAU};
    // x in [-π, π), folded into [-π/2, π/2] with the cosine's sign flipped.
    let x = TAU * u - PI;
    let half = PI * 0.5;
    let folded = x.abs() > half;
    let y = if folded { x.signum() * PI - x } else { x };
    let y2 = y * y;
    let s = y
        * (1.0
            + y2 * (-1.0 / 6.0
                + y2 * (1.0 / 120.0
                    + y2 * (-1.0 / 5040.0 + y2 * (1.0 / 362_880.0 - y2 / 39_916_800.0)))));
    let c = 1.0
        + y2 * (-0.5
            + y2 * (1.0 / 24.0
                + y2 * (-1.0 / 720.0
                    + y2 * (1.0 / 40_320.0 + y2 * (-1.0 / 3_628_800.0 + y2 / 479_001_600.0)))));
    let c = if folded { -c } else { c };
    // sin(2πu) = -sin(x), cos(2πu) = -cos(x), since x = 2πu - π.
    (-s, -c)
}
