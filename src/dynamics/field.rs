//! Field forces (§6.1): gravity, quadratic air drag and a light, spatially varying wind. Each is
//! optional, so a scene models only what it needs, and the kernel is specialised on which are
//! present (const generics), so an absent force costs nothing.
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

use crate::error::{finite, finite3, Result};
use glam::Vec3;
use std::ops::{Add, Div, Mul, Sub};

/// The few float operations the kernel needs, for `f32` (particles) and `f64` (cluster centres).
pub trait Real:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Send
    + Sync
{
    /// Conversion from the parameters' `f32`.
    fn of(x: f32) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
}

impl Real for f32 {
    #[inline(always)]
    fn of(x: f32) -> Self {
        x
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
        };
        f.validate()?;
        Ok(f)
    }

    /// Names the first bad value.
    pub fn validate(&self) -> Result<()> {
        finite3("gravity", self.gravity)?;
        if let Some(k) = self.drag {
            finite("drag coefficient", "k", k)?;
            if k < 0.0 {
                return Err(crate::SlodError::BadParameter {
                    name: "drag",
                    value: f64::from(k),
                    why: "must be >= 0",
                });
            }
        }
        if let Some(w) = self.wind {
            finite3("wind base", w.base)?;
            finite3("wind shear", w.shear)?;
        }
        Ok(())
    }

    /// The kernel constants in precision `T`.
    pub fn kernel<T: Real>(&self) -> Kernel<T> {
        let w = self.wind.unwrap_or(Wind {
            base: Vec3::ZERO,
            shear: Vec3::ZERO,
        });
        Kernel {
            g: self.gravity.to_array().map(T::of),
            k: T::of(self.drag.unwrap_or(0.0)),
            wind_base: w.base.to_array().map(T::of),
            wind_shear: w.shear.to_array().map(T::of),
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
}

impl<T: Real> Kernel<T> {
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
            let u: [T; 3] = std::array::from_fn(|a| v[a] - w[a]);
            let speed = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
            let inv = T::of(1.0) / (T::of(1.0) + self.k * speed * dt);
            for a in 0..3 {
                v[a] = w[a] + (u[a] + self.g[a] * dt) * inv;
                p[a] = p[a] + v[a] * dt;
            }
        } else {
            for a in 0..3 {
                v[a] = v[a] + self.g[a] * dt;
                p[a] = p[a] + v[a] * dt;
            }
        }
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
        let s = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
        let inv = T::of(1.0) / (T::of(1.0) + self.k * s * dt);
        // inv·k·dt/s, or 0 at rest: a select, not a branch, so the caller's loop vectorises.
        let f = if s > zero {
            inv * self.k * dt / s
        } else {
            zero
        };
        let q: [T; 3] = std::array::from_fn(|a| u[a] + self.g[a] * dt);
        let a: [[T; 3]; 3] = std::array::from_fn(|r| {
            std::array::from_fn(|k| {
                let id = if r == k { T::of(1.0) } else { zero };
                inv * (id - f * q[r] * u[k])
            })
        });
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

    /// [`Kernel::advance_all`] for the build's baseline instruction set.
    #[inline(always)]
    pub fn advance_all_portable(&self, shape: (bool, bool), s: [&mut [T]; 6], dt: T) {
        match shape {
            (true, true) => self.advance_lanes::<true, true>(s, dt),
            (true, false) => self.advance_lanes::<true, false>(s, dt),
            _ => self.advance_lanes::<false, false>(s, dt),
        }
    }
}
