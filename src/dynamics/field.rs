//! Field forces (§6.1): gravity, quadratic air drag, a light, spatially varying wind and a
//! turbulent one ([`crate::dynamics::turbulence`], the `storm` scene). Each is optional, so a
//! scene models only what it needs, and the kernel is specialised on which are present (const
//! generics, and one dispatch on turbulence per pass), so an absent force costs nothing.
//!
//! **Integrator.** Semi-implicit (symplectic) Euler with linearly implicit drag:
//! `u = v − w(p)`, `v' = w + (u + g·dt) / (1 + k·|u|·dt)`, `p' = p + v'·dt`. Gravity alone is
//! the symplectic Euler step (energy error bounded, no drift in a ballistic arc's shape); the
//! drag term is evaluated at the new relative velocity's direction and the old speed, which is
//! unconditionally stable: the relative speed can only shrink toward the terminal speed
//! `√(g/k)` and never overshoots or reverses, whatever `k·|u|·dt` is. That matters because the
//! governor may lengthen steps and clusters can be fast; an explicit drag step goes unstable at
//! `k·|u|·dt > 2`. It is first order, as every per-particle game integrator is; the error
//! metrics compare SLOD with the baseline run by this same integrator.

use crate::dynamics::noise::{by_axis, Lane, LANES};
use crate::dynamics::turbulence::{Air, Turbulence, TurbulenceKernel};
use crate::dynamics::{lanes_of, store_lanes};
use crate::error::{finite, finite3, within_magnitude, within_magnitude3, Result};
use glam::Vec3;
use std::ops::{Add, Div, Mul, Sub};

/// The few float operations the kernel needs, for `f32` (particles) and `f64` (cluster centres).
pub trait Real:
    Copy
    + Default
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + PartialOrd
    + Send
    + Sync
{
    /// Conversion from the parameters' `f32`.
    fn of(x: f32) -> Self;
    /// Conversion from an `f64` constant (rounded for `f32`).
    fn of_f64(x: f64) -> Self;
    /// Conversion from an integer (exact below 2²⁴ in `f32`).
    fn of_i32(i: i32) -> Self;
    /// Conversion to `f32` (rounded for `f64`).
    fn to_f32(self) -> f32;
    /// Truncation toward zero to an integer (saturating, NaN to 0, as Rust's `as`).
    fn to_i32(self) -> i32;
    /// The nearest integer (ties to even) by the magic-number trick: add `1.5·2^m` (`m` the
    /// mantissa width) and read the low bits. Exact for |x| < 2²² (`f32`) or 2³¹ (`f64`);
    /// outside, some integer, never undefined behaviour. Pure float addition and integer
    /// subtraction, so it vectorises on every instruction set, where Rust's saturating `as`
    /// is scalarised (a convert and two conditional moves a lane) and `floor` is a libm call
    /// without SSE4.1.
    fn round_i32(self) -> i32;
    /// Square root.
    fn sqrt(self) -> Self;
}

/// [`Real::round_i32`] for `f32`.
#[inline(always)]
fn round_magic_f32(x: f32) -> i32 {
    ((x + 12_582_912.0).to_bits() as i32).wrapping_sub(0x4B40_0000)
}

/// [`Real::round_i32`] for `f64`.
#[inline(always)]
fn round_magic_f64(x: f64) -> i32 {
    ((x + 6_755_399_441_055_744.0).to_bits() as i64).wrapping_sub(0x4338_0000_0000_0000) as i32
}

impl Real for f32 {
    #[inline(always)]
    fn of(x: f32) -> Self {
        x
    }
    #[inline(always)]
    fn of_f64(x: f64) -> Self {
        x as f32
    }
    #[inline(always)]
    fn of_i32(i: i32) -> Self {
        i as f32
    }
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self
    }
    #[inline(always)]
    fn to_i32(self) -> i32 {
        self as i32
    }
    #[inline(always)]
    fn round_i32(self) -> i32 {
        round_magic_f32(self)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
}

impl Real for f64 {
    #[inline(always)]
    fn of(x: f32) -> Self {
        f64::from(x)
    }
    #[inline(always)]
    fn of_f64(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn of_i32(i: i32) -> Self {
        f64::from(i)
    }
    #[inline(always)]
    fn to_f32(self) -> f32 {
        self as f32
    }
    #[inline(always)]
    fn to_i32(self) -> i32 {
        self as i32
    }
    #[inline(always)]
    fn round_i32(self) -> i32 {
        round_magic_f64(self)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
}

/// A wind field `w(p) = base + shear·p.y` (stronger with height).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wind {
    /// Wind at height 0, m/s.
    pub base: Vec3,
    /// Change of wind per metre of height, 1/s.
    pub shear: Vec3,
}

/// How far, as a fraction of a turbulent wind's finest octave, a cluster's centre may cross the
/// gust pattern before the wind's Jacobian at it is evaluated again
/// ([`FieldForces::jacobian_every`]).
pub const JACOBIAN_STALE_FRACTION: f32 = 0.02;

/// Most steps between evaluations of the wind's Jacobian at a centre.
pub const JACOBIAN_EVERY_MAX: u32 = 8;

/// Largest velocity gradient of the air, 1/s: a wind's shear components and a turbulent
/// wind's amplitude over its length scale (a hundred times the fountain's shear, a thousand
/// times the storm's gusts). Under the linear model a cluster's Φ grows by about `1 + G·dt` a
/// step in a gradient `G`: a shear of 10⁹ 1/s overflowed it to NaN within five steps (issue
/// 20).
pub const MAX_AIR_GRADIENT: f32 = 10.0;

/// The forces of a field system.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FieldForces {
    /// Gravitational acceleration, m/s².
    pub gravity: Vec3,
    /// Quadratic drag per unit mass `k` (1/m): acceleration `−k·|u|·u` with `u` the velocity
    /// relative to the air. `None`: no air.
    pub drag: Option<f32>,
    /// Wind; only meaningful with drag (the air moves the particles through drag).
    pub wind: Option<Wind>,
    /// Turbulent wind, added to [`FieldForces::wind`]; needs drag
    /// ([`FieldForces::with_turbulence`]).
    #[serde(default)]
    pub turbulence: Option<Turbulence>,
}

impl FieldForces {
    /// Checked forces.
    ///
    /// ```
    /// use slod::dynamics::field::FieldForces;
    /// use glam::Vec3;
    /// let f = FieldForces::new(Vec3::new(0.0, -9.81, 0.0), Some(0.02), None).unwrap();
    /// assert!(FieldForces::new(Vec3::NAN, None, None).is_err());
    /// ```
    pub fn new(gravity: Vec3, drag: Option<f32>, wind: Option<Wind>) -> Result<Self> {
        let f = Self {
            gravity,
            drag,
            wind,
            turbulence: None,
        };
        f.validate()?;
        Ok(f)
    }

    /// These forces with a turbulent wind added (checked: the wind's own ranges, and drag
    /// must be present, since the air moves the particles only through drag).
    ///
    /// ```
    /// use slod::dynamics::field::FieldForces;
    /// use slod::dynamics::turbulence::Turbulence;
    /// use glam::Vec3;
    /// let storm = Turbulence::new(Vec3::new(4.0, 0.0, 0.0), 1.5, 40.0, 0.0, 1).unwrap();
    /// let g = Vec3::new(0.0, -9.81, 0.0);
    /// assert!(FieldForces::new(g, Some(4.0), None).unwrap().with_turbulence(storm).is_ok());
    /// // Without drag the air cannot move anything: refused.
    /// assert!(FieldForces::new(g, None, None).unwrap().with_turbulence(storm).is_err());
    /// ```
    pub fn with_turbulence(self, turbulence: Turbulence) -> Result<Self> {
        let f = Self {
            turbulence: Some(turbulence),
            ..self
        };
        f.validate()?;
        Ok(f)
    }

    /// Names the first bad value.
    pub fn validate(&self) -> Result<()> {
        finite3("gravity", self.gravity)?;
        within_magnitude3("gravity", self.gravity)?;
        if let Some(k) = self.drag {
            finite("drag coefficient", "k", k)?;
            if k < 0.0 {
                return Err(crate::SlodError::BadParameter {
                    name: "drag",
                    value: f64::from(k),
                    why: "must be >= 0",
                });
            }
            within_magnitude("drag", k)?;
        }
        if let Some(w) = self.wind {
            finite3("wind base", w.base)?;
            finite3("wind shear", w.shear)?;
            within_magnitude3("base", w.base)?;
            if w.shear.abs().max_element() > MAX_AIR_GRADIENT {
                return Err(crate::SlodError::BadParameter {
                    name: "shear",
                    value: f64::from(w.shear.abs().max_element()),
                    why: "a wind's shear is at most MAX_AIR_GRADIENT (10 1/s)",
                });
            }
        }
        if let Some(t) = &self.turbulence {
            t.validate()?;
            if self.drag.is_none() {
                return Err(crate::SlodError::BadParameter {
                    name: "turbulence",
                    value: f64::NAN,
                    why: "a turbulent wind needs drag: the air moves particles only through it",
                });
            }
        }
        Ok(())
    }

    /// The kernel constants in precision `T` at time 0 ([`FieldForces::kernel_at`]).
    pub fn kernel<T: Real>(&self) -> Kernel<T> {
        self.kernel_at(0.0)
    }

    /// The kernel constants in precision `T` for a step that starts at time `t` (only a
    /// turbulent wind depends on it).
    pub fn kernel_at<T: Real>(&self, t: f64) -> Kernel<T> {
        let w = self.wind.unwrap_or(Wind {
            base: Vec3::ZERO,
            shear: Vec3::ZERO,
        });
        Kernel {
            g: self.gravity.to_array().map(T::of),
            k: T::of(self.drag.unwrap_or(0.0)),
            wind_base: w.base.to_array().map(T::of),
            wind_shear: w.shear.to_array().map(T::of),
            turbulence: self
                .turbulence
                .filter(|_| self.drag.is_some())
                .map(|tb| tb.kernel_at(t)),
        }
    }
    /// How far, m, a cluster's centre may move from where the turbulent wind was last
    /// evaluated at it before it is evaluated again (between evaluations the wind there is the
    /// last one's first-order expansion, [`crate::motion::WindJacobianBlock`]): the
    /// [`JACOBIAN_STALE_FRACTION`] of the finest octave that [`FieldForces::jacobian_every`]
    /// allows between Jacobians. Infinite without turbulence.
    pub fn wind_reach(&self) -> f32 {
        self.turbulence.map_or(f32::INFINITY, |t| {
            JACOBIAN_STALE_FRACTION * t.finest_length()
        })
    }

    /// Steps between evaluations of a turbulent wind's Jacobian at a cluster's centre
    /// ([`crate::motion::WindJacobianBlock`]; 1 without turbulence): as many as keep a
    /// centre's path across the gust pattern since the last evaluation within
    /// [`JACOBIAN_STALE_FRACTION`] of the finest octave, from 1 to [`JACOBIAN_EVERY_MAX`].
    ///
    /// The pattern is carried by the turbulence's mean wind, so a centre crosses it at about
    /// the base wind's speed, plus three RMS gusts, the fall speed relative to the air
    /// (`√(g/k)`, terminal under quadratic drag) and the octaves' sliding. `W`'s entries vary
    /// over the finest length `L₂`, so a path `δ` leaves `W` off by about `δ/L₂` of itself.
    /// The storm (finest octave 32 m, 6.3 m/s across it at 60 steps a second) refreshes
    /// every 6 steps.
    ///
    /// ```
    /// use slod::dynamics::{field::FieldForces, turbulence::Turbulence};
    /// use glam::Vec3;
    /// let air = FieldForces::new(Vec3::new(0.0, -9.81, 0.0), Some(4.0), None).unwrap();
    /// assert_eq!(air.jacobian_every(1.0 / 60.0), 1); // no turbulence
    /// let gusts = Turbulence::new(Vec3::new(3.0, 0.0, 0.5), 1.5, 128.0, 0.2, 1).unwrap();
    /// let storm = air.with_turbulence(gusts).unwrap();
    /// assert_eq!(storm.jacobian_every(1.0 / 60.0), 6);
    /// assert_eq!(storm.jacobian_every(1.0), 1); // 6 m a step: every step
    /// ```
    pub fn jacobian_every(&self, dt: f32) -> u32 {
        let (Some(t), Some(k)) = (self.turbulence, self.drag) else {
            return 1;
        };
        let fall = if k > 0.0 {
            (self.gravity.length() / k).sqrt()
        } else {
            0.0
        };
        let base = self.wind.map_or(0.0, |w| w.base.length());
        let across = base + 3.0 * t.amplitude + fall + t.evolution;
        let steps = JACOBIAN_STALE_FRACTION * t.finest_length() / (across * dt);
        if steps.is_finite() {
            (steps.floor() as u32).clamp(1, JACOBIAN_EVERY_MAX)
        } else {
            JACOBIAN_EVERY_MAX
        }
    }

    /// Which specialisation applies: (drag present, wind present).
    pub fn shape(&self) -> (bool, bool) {
        (
            self.drag.is_some(),
            self.drag.is_some() && self.wind.is_some(),
        )
    }
}

/// Loop-invariant constants of the field kernel.
#[derive(Debug, Clone, Copy)]
pub struct Kernel<T> {
    pub(crate) g: [T; 3],
    pub(crate) k: T,
    pub(crate) wind_base: [T; 3],
    pub(crate) wind_shear: [T; 3],
    /// The turbulent wind at the step's start, when there is one (drag present).
    pub(crate) turbulence: Option<TurbulenceKernel<T>>,
}

impl<T: Real> Kernel<T> {
    /// Does this kernel step in a turbulent wind (the costly path)?
    pub fn is_turbulent(&self) -> bool {
        self.turbulence.is_some()
    }

    /// One integrator step of one body (see the module docs). Branch-free, so it vectorises
    /// when inlined into a loop over SoA lanes.
    #[inline(always)]
    pub fn advance<const DRAG: bool, const WIND: bool>(
        &self,
        p: &mut [T; 3],
        v: &mut [T; 3],
        dt: T,
    ) {
        if DRAG {
            let w: [T; 3] = if WIND {
                std::array::from_fn(|a| self.wind_base[a] + self.wind_shear[a] * p[1])
            } else {
                [T::of(0.0); 3]
            };
            self.drag_toward(w, p, v, dt);
        } else {
            for a in 0..3 {
                v[a] = v[a] + self.g[a] * dt;
                p[a] = p[a] + v[a] * dt;
            }
        }
    }

    /// The drag step toward the air's velocity `w` (see the module docs), for a caller that
    /// has the wind already (the clusters' centres under turbulence, [`crate::motion`]).
    #[inline(always)]
    pub fn drag_step_toward(&self, w: [T; 3], p: &mut [T; 3], v: &mut [T; 3], dt: T) {
        self.drag_toward(w, p, v, dt);
    }

    /// [`Kernel::drag_step_toward`] on [`LANES`] bodies at once, lane `l` of each axis array
    /// one body: the scalar step itself lane by lane (so each lane's bits are its), in one
    /// fixed-length loop over arrays that vectorises (the turbulent clusters' centres took the
    /// scalar step over their block's slices: 16 % of Φ's turbulent pass).
    #[inline(always)]
    pub fn drag_step_toward_lanes(
        &self,
        w: &[[T; LANES]; 3],
        p: &mut [[T; LANES]; 3],
        v: &mut [[T; LANES]; 3],
        dt: T,
    ) {
        for l in 0..LANES {
            let mut pl = [p[0][l], p[1][l], p[2][l]];
            let mut vl = [v[0][l], v[1][l], v[2][l]];
            self.drag_toward([w[0][l], w[1][l], w[2][l]], &mut pl, &mut vl, dt);
            for a in 0..3 {
                (p[a][l], v[a][l]) = (pl[a], vl[a]);
            }
        }
    }

    /// The drag step toward the air's velocity `w` at `p` (see the module docs).
    #[inline(always)]
    fn drag_toward(&self, w: [T; 3], p: &mut [T; 3], v: &mut [T; 3], dt: T) {
        let u: [T; 3] = std::array::from_fn(|a| v[a] - w[a]);
        let speed = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
        let inv = T::of(1.0) / (T::of(1.0) + self.k * speed * dt);
        for a in 0..3 {
            v[a] = w[a] + (u[a] + self.g[a] * dt) * inv;
            p[a] = p[a] + v[a] * dt;
        }
    }

    /// The air's velocity at [`LANES`] points under a turbulent wind: the wind
    /// `base + shear·y` plus the turbulence, and with `JACOBIAN` its Jacobian `W = ∂w/∂p`
    /// (row `i` is `∇w_i`) and its rate of change `∂w/∂t` (the steady wind adds none).
    /// Whole-lane operations: SIMD across the points.
    #[inline(always)]
    pub fn turbulent_air<const JACOBIAN: bool>(
        &self,
        tk: &TurbulenceKernel<T>,
        p: &[Lane<T>; 3],
    ) -> Air<T> {
        let Air {
            w: t,
            mut jac,
            rate,
        } = tk.wind::<JACOBIAN>(p);
        let w = by_axis!(|a| Lane::splat(self.wind_base[a])
            + Lane::splat(self.wind_shear[a]) * p[1]
            + t[a]);
        if JACOBIAN {
            for (row, &s) in jac.iter_mut().zip(&self.wind_shear) {
                row[1] = row[1] + Lane::splat(s);
            }
        }
        Air { w, jac, rate }
    }

    /// One integrator step of [`LANES`] bodies in a turbulent wind (drag present): the step of
    /// [`Kernel::advance`] toward the local air's velocity, lane by lane.
    #[inline(always)]
    pub fn advance_turbulent_lanes(
        &self,
        tk: &TurbulenceKernel<T>,
        p: &mut [Lane<T>; 3],
        v: &mut [Lane<T>; 3],
        dt: T,
    ) {
        let w = self.turbulent_air::<false>(tk, p).w;
        self.drag_toward_lanes(&w, p, v, dt);
    }

    /// The drag step toward the air's velocities `w` ([`Kernel::drag_step_toward`]) of
    /// [`LANES`] bodies at once, as whole-lane operations.
    #[inline(always)]
    pub fn drag_toward_lanes(
        &self,
        w: &[Lane<T>; 3],
        p: &mut [Lane<T>; 3],
        v: &mut [Lane<T>; 3],
        dt: T,
    ) {
        let u: [Lane<T>; 3] = by_axis!(|a| v[a] - w[a]);
        let speed = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
        let kdt = self.k * dt;
        let mut inv = Lane::splat(T::of(1.0));
        for l in 0..LANES {
            inv.0[l] = T::of(1.0) / (T::of(1.0) + kdt * speed.0[l]);
        }
        let dtl = Lane::splat(dt);
        for a in 0..3 {
            v[a] = w[a] + (u[a] + Lane::splat(self.g[a] * dt)) * inv;
            p[a] = p[a] + v[a] * dtl;
        }
    }

    /// [`Kernel::advance_turbulent_lanes`] for one body (lane 0; the same bits as a lane of a
    /// full call).
    pub fn advance_turbulent(
        &self,
        tk: &TurbulenceKernel<T>,
        p: &mut [T; 3],
        v: &mut [T; 3],
        dt: T,
    ) {
        let zero = Lane::splat(T::of(0.0));
        let (mut pl, mut vl) = ([zero; 3], [zero; 3]);
        for a in 0..3 {
            pl[a].0[0] = p[a];
            vl[a].0[0] = v[a];
        }
        self.advance_turbulent_lanes(tk, &mut pl, &mut vl, dt);
        for a in 0..3 {
            p[a] = pl[a].0[0];
            v[a] = vl[a].0[0];
        }
    }

    /// The Jacobian of one [`Kernel::advance_turbulent`] step at `(p, v)`: `A = ∂v'/∂v` as in
    /// [`Kernel::jacobian`] and the full `C = ∂v'/∂p = (I − A)·W`, `W = ∂w/∂p` from the noise's
    /// Hessians. The scalar reference of the clusters' Φ update under turbulence
    /// ([`crate::motion`]).
    pub fn jacobian_turbulent(
        &self,
        tk: &TurbulenceKernel<T>,
        p: [T; 3],
        v: [T; 3],
        dt: T,
    ) -> ([[T; 3]; 3], [[T; 3]; 3]) {
        let zero = T::of(0.0);
        let mut pl = [Lane::splat(zero); 3];
        for a in 0..3 {
            pl[a].0[0] = p[a];
        }
        let air = self.turbulent_air::<true>(tk, &pl);
        let w = air.w.map(|x| x.0[0]);
        let wj = air.jac.map(|r| r.map(|x| x.0[0]));
        let u: [T; 3] = std::array::from_fn(|a| v[a] - w[a]);
        let a = self.slip_jacobian(u, dt);
        let c = std::array::from_fn(|r| {
            std::array::from_fn(|k| {
                let mut x = wj[r][k];
                for j in 0..3 {
                    x = x - a[r][j] * wj[j][k];
                }
                x
            })
        });
        (a, c)
    }

    /// `A = ∂v'/∂v` of one drag step whose slip (velocity less the air's) is `u`:
    /// `inv·(I − inv·k·dt·q⊗u/s)` with `s = |u|`, `q = u + g·dt`, `inv = 1/(1 + k·s·dt)`
    /// ([`Kernel::jacobian`] and [`Kernel::jacobian_turbulent`] share it).
    #[inline(always)]
    fn slip_jacobian(&self, u: [T; 3], dt: T) -> [[T; 3]; 3]
    where
        T: PartialOrd,
    {
        let zero = T::of(0.0);
        let s = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
        let inv = T::of(1.0) / (T::of(1.0) + self.k * s * dt);
        // inv·k·dt/s, or 0 at rest: a select, not a branch, so the caller's loop vectorises.
        let f = if s > zero {
            inv * self.k * dt / s
        } else {
            zero
        };
        let q: [T; 3] = std::array::from_fn(|a| u[a] + self.g[a] * dt);
        std::array::from_fn(|r| {
            std::array::from_fn(|k| {
                let id = if r == k { T::of(1.0) } else { zero };
                inv * (id - f * q[r] * u[k])
            })
        })
    }

    /// The Jacobian of one [`Kernel::advance`] step at `(p, v)` (drag present): `A = ∂v'/∂v`
    /// and, with `SHEAR`, the vector `c` with `∂v'/∂p = c ⊗ e_y` (the wind varies with height
    /// only). Then `∂p'/∂v = dt·A` and `∂p'/∂p = I + dt·c ⊗ e_y`, since `p' = p + dt·v'`.
    ///
    /// With `u = v − w(p)`, `s = |u|`, `q = u + g·dt` and `inv = 1/(1 + k·s·dt)`:
    /// `v' = w + q·inv`, so `A = inv·(I − inv·k·dt·q⊗u/s)` and `∂v'/∂p = (I − A)·∂w/∂p`,
    /// i.e. `c = (I − A)·shear`. At `s = 0` the `q⊗u/s` term is dropped (its limit depends on
    /// the direction of approach; it multiplies `k·dt`, and `u = 0` is a measure-zero state).
    #[inline(always)]
    pub fn jacobian<const SHEAR: bool>(&self, p: [T; 3], v: [T; 3], dt: T) -> ([[T; 3]; 3], [T; 3])
    where
        T: PartialOrd,
    {
        let zero = T::of(0.0);
        let w: [T; 3] = std::array::from_fn(|a| self.wind_base[a] + self.wind_shear[a] * p[1]);
        let u: [T; 3] = std::array::from_fn(|a| v[a] - w[a]);
        let a = self.slip_jacobian(u, dt);
        let c: [T; 3] = if SHEAR {
            std::array::from_fn(|r| {
                let mut s = self.wind_shear[r];
                for (&ark, &wk) in a[r].iter().zip(&self.wind_shear) {
                    s = s - ark * wk;
                }
                s
            })
        } else {
            [zero; 3]
        };
        (a, c)
    }

    /// Advances SoA lanes in place (the baseline's and the clusters' hot loop). The loop body
    /// is the branch-free kernel over six parallel slices, which LLVM turns into packed SIMD.
    #[inline(always)]
    pub fn advance_lanes<const DRAG: bool, const WIND: bool>(&self, s: [&mut [T]; 6], dt: T) {
        let [px, py, pz, vx, vy, vz] = s;
        let n = px.len();
        let (py, pz, vx, vy, vz) = (
            &mut py[..n],
            &mut pz[..n],
            &mut vx[..n],
            &mut vy[..n],
            &mut vz[..n],
        );
        for i in 0..n {
            let mut p = [px[i], py[i], pz[i]];
            let mut v = [vx[i], vy[i], vz[i]];
            self.advance::<DRAG, WIND>(&mut p, &mut v, dt);
            px[i] = p[0];
            py[i] = p[1];
            pz[i] = p[2];
            vx[i] = v[0];
            vy[i] = v[1];
            vz[i] = v[2];
        }
    }

    /// Advances SoA lanes, dispatching once on which forces are present and on the CPU's
    /// vector width ([`crate::dynamics::vectorised`]: AVX2 gives 8 `f32` or 4 `f64` lanes
    /// where SSE2 gives 4 or 2, with the same bits).
    pub fn advance_all(&self, shape: (bool, bool), s: [&mut [T]; 6], dt: T) {
        crate::dynamics::vectorised(
            #[inline(always)]
            || self.advance_all_portable(shape, s, dt),
        );
    }

    /// [`Kernel::advance_lanes`] in a turbulent wind: [`LANES`] bodies at a time, loaded into
    /// lane vectors (the tail's unused lanes at the origin, not written back), so the whole
    /// curl and drag step are SIMD across bodies (no gathers: the noise's gradients come from
    /// an integer hash, not a table).
    #[inline(always)]
    pub fn advance_lanes_turbulent(&self, tk: &TurbulenceKernel<T>, s: [&mut [T]; 6], dt: T) {
        let n = s[0].len();
        debug_assert!(s.iter().all(|c| c.len() == n));
        let zero = Lane::splat(T::of(0.0));
        let mut start = 0;
        while start < n {
            let r = start..n.min(start + LANES);
            let (mut p, mut v) = ([zero; 3], [zero; 3]);
            for a in 0..3 {
                p[a].0 = lanes_of(&s[a][r.clone()], |x| x);
                v[a].0 = lanes_of(&s[3 + a][r.clone()], |x| x);
            }
            self.advance_turbulent_lanes(tk, &mut p, &mut v, dt);
            for a in 0..3 {
                store_lanes(&mut s[a][r.clone()], &p[a].0);
                store_lanes(&mut s[3 + a][r.clone()], &v[a].0);
            }
            start = r.end;
        }
    }

    /// [`Kernel::advance_all`] for the build's baseline instruction set.
    #[inline(always)]
    pub fn advance_all_portable(&self, shape: (bool, bool), s: [&mut [T]; 6], dt: T) {
        if let (Some(tk), true) = (&self.turbulence, shape.0) {
            return self.advance_lanes_turbulent(tk, s, dt);
        }
        match shape {
            (true, true) => self.advance_lanes::<true, true>(s, dt),
            (true, false) => self.advance_lanes::<true, false>(s, dt),
            _ => self.advance_lanes::<false, false>(s, dt),
        }
    }
}
