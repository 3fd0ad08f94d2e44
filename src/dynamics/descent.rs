//! How soon a particle can reach the floor (§5.1's kill plane) under field forces: a lower
//! bound on the time, from its height and vertical velocity alone. The cull
//! ([`crate::system::SlodSim::cull_phase`]) tests a cluster against the floor again only once
//! that time has passed for its lowest member, so that a step reads two numbers of most
//! clusters instead of their offset box and Φ's height row.
//!
//! Two lower bounds on the height `y(s)` a time `s` on, each valid under stated forces (`g` is
//! the downward part of gravity, `k` the drag, `W` a bound on the air's downward speed):
//!
//! * **Falling under gravity** (valid when the air never moves down, `W = 0`, or there is no
//!   drag): moving down, drag pushes up or not at all, so `ÿ ≥ −g` whenever `ẏ ≤ 0`, and
//!   `y(s) ≥ y + min(ẏ, 0)·s − ½·g·s²`. Tight for the fountain's droplets.
//! * **Terminal speed** (valid with drag and a bounded `W`): at `ẏ = −(W + √(g/k))` the slip
//!   below the air is at least `√(g/k)`, so drag's push up, `k·|u|·u_y ≥ g`, outweighs gravity:
//!   `ẏ` never falls below `min(ẏ(0), −(W + √(g/k)))`, and `y(s) ≥ y − max(−ẏ, W + √(g/k))·s`.
//!   The bound for gusty air.
//!
//! The time is the later of the valid bounds' times to fall `height` (each is a lower bound),
//! times [`SAFETY`], and at most [`MAX_WAIT`]. The margin covers what the bounds assume and
//! the engine does not do exactly: the integrator's finite step, and linear clusters' members,
//! which move by the centre's linearised flow rather than their own.
//!
//! ```
//! use slod::dynamics::{descent::Descent, field::FieldForces};
//! use glam::Vec3;
//! let still = FieldForces::new(Vec3::new(0.0, -9.81, 0.0), Some(0.05), None).unwrap();
//! let d = Descent::of(&still);
//! // Dropped from rest 1.226 m up: 0.5 s in free fall, so at least 0.8 × 0.5 s.
//! assert!((d.safe_time(1.226, 0.0) - 0.4).abs() < 1e-3);
//! // Rising or not, a particle on the plane may cross it at once.
//! assert_eq!(d.safe_time(0.0, 3.0), 0.0);
//! ```

use crate::dynamics::field::FieldForces;
use crate::roi::Aabb;
use glam::Vec3;

/// The fraction of the bound's time the cull waits.
pub const SAFETY: f64 = 0.8;

/// The longest the cull waits before testing a cluster against the floor again, s: bounds the
/// cost of a bound that is wrong (a member below the floor for at most this long).
pub const MAX_WAIT: f64 = 0.5;

/// A bound on a turbulent wind's components about its mean, in RMS amplitudes: the largest
/// seen over 2·10⁶ samples (4 seeds, random points and times) was 5.71, taken with a 1.2
/// margin as [`crate::dynamics::turbulence::CURVATURE_NORM`] is.
pub const GUST_BOUND_NORM: f64 = 7.0;

/// The bounds of a scene's forces (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Descent {
    /// Downward part of gravity, m/s² (0 when gravity points up).
    fall: f64,
    /// Drag `k`, 1/m (0: none).
    drag: f64,
    /// Bound on the air's downward speed, m/s (infinite: none known, as under a wind whose
    /// vertical part changes with height).
    air_down: f64,
}

impl Descent {
    /// The bounds under `forces` toward the floor (straight down).
    pub fn of(forces: &FieldForces) -> Self {
        Self::toward(forces, Vec3::NEG_Y)
    }

    /// The bounds under `forces` along the unit direction `n`: "down" in the module docs is
    /// `n` (the arguments hold along any direction, drag being isotropic).
    pub fn toward(forces: &FieldForces, n: Vec3) -> Self {
        let along = |v: Vec3| f64::from(v.dot(n));
        let drag = f64::from(forces.drag.unwrap_or(0.0).max(0.0));
        let mut air_down = 0.0;
        if let Some(w) = forces.wind {
            air_down = if w.shear.dot(n) != 0.0 {
                f64::INFINITY
            } else {
                along(w.base).max(0.0)
            };
        }
        if let Some(t) = forces.turbulence {
            air_down += along(t.mean).max(0.0) + GUST_BOUND_NORM * f64::from(t.amplitude.max(0.0));
        }
        Descent {
            fall: along(forces.gravity).max(0.0),
            drag,
            air_down,
        }
    }

    /// Seconds during which nothing now `height` (m) above the floor, with vertical velocity
    /// at least `vy` (m/s), can reach it (see the module docs), at most [`MAX_WAIT`]: 0 for a
    /// height that is not positive (or NaN).
    pub fn safe_time(&self, height: f64, vy: f64) -> f64 {
        if height.is_nan() || height <= 0.0 {
            return 0.0;
        }
        if height == f64::INFINITY {
            return MAX_WAIT;
        }
        let down = (-vy).max(0.0);
        let mut time = 0.0f64;
        let still_air = self.air_down == 0.0 || self.drag == 0.0;
        if still_air {
            let g = self.fall;
            let s = if g > 0.0 {
                // The root of height − down·s − ½·g·s² = 0, written without cancellation.
                2.0 * height / (down + (down * down + 2.0 * g * height).sqrt())
            } else if down > 0.0 {
                height / down
            } else {
                f64::INFINITY
            };
            time = time.max(s);
        }
        if self.drag > 0.0 && self.air_down.is_finite() {
            let terminal = self.air_down + (self.fall / self.drag).sqrt();
            let speed = down.max(terminal);
            let s = if speed > 0.0 {
                height / speed
            } else {
                f64::INFINITY
            };
            time = time.max(s);
        }
        (SAFETY * time).min(MAX_WAIT)
    }
}

/// How soon anything in a box of positions and velocities can enter another box (a
/// collider's bounds): [`Descent`] toward each of the six axis directions. The boxes stay
/// apart while they stay apart along any one axis, so the time is the latest of the axes'
/// times to close their gaps (each a lower bound), 0 where the boxes meet.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Approach {
    /// Toward +x, −x, +y, −y, +z, −z.
    toward: [Descent; 6],
}

impl Approach {
    /// The bounds under `forces`.
    pub fn of(forces: &FieldForces) -> Self {
        Approach {
            toward: std::array::from_fn(|k| {
                let mut n = Vec3::ZERO;
                n[k / 2] = if k % 2 == 0 { 1.0 } else { -1.0 };
                Descent::toward(forces, n)
            }),
        }
    }

    /// Seconds during which nothing with position in `lo..=hi` and velocity in `vlo..=vhi`
    /// now can enter `b` (times [`SAFETY`], at most [`MAX_WAIT`]); 0 where the boxes meet.
    pub fn safe_time(
        &self,
        (lo, hi): ([f64; 3], [f64; 3]),
        (vlo, vhi): ([f64; 3], [f64; 3]),
        b: &Aabb,
    ) -> f64 {
        let mut time = 0.0f64;
        for a in 0..3 {
            let (min, max) = (f64::from(b.min[a]), f64::from(b.max[a]));
            if hi[a] < min {
                // Closing along +a at most at the fastest member's speed that way.
                time = time.max(self.toward[2 * a].safe_time(min - hi[a], -vhi[a]));
            } else if lo[a] > max {
                time = time.max(self.toward[2 * a + 1].safe_time(lo[a] - max, vlo[a]));
            }
        }
        time
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::field::Wind;
    use crate::dynamics::turbulence::Turbulence;
    use glam::Vec3;

    fn gravity() -> Vec3 {
        Vec3::new(0.0, -9.81, 0.0)
    }

    #[test]
    fn free_fall_and_terminal_speed_bound_the_time() {
        let vacuum = Descent::of(&FieldForces::new(gravity(), None, None).unwrap());
        // 4.905 m from rest: 1 s of free fall, so 0.8 s, capped at MAX_WAIT.
        assert_eq!(vacuum.safe_time(4.905, 0.0), MAX_WAIT);
        // Falling at 10 m/s from 1 m: s = (−10 + √(100 + 19.62)) / 9.81 = 0.095524 s.
        assert!((vacuum.safe_time(1.0, -10.0) - 0.8 * 0.095_524).abs() < 1e-6);
        // Snow (k = 4/m) in gusty air: terminal 1.566 m/s plus 7 × 1.5 m/s of gust.
        let gusts = Turbulence::new(Vec3::new(3.0, 0.0, 0.5), 1.5, 128.0, 0.2, 1).unwrap();
        let storm = FieldForces::new(gravity(), Some(4.0), None)
            .unwrap()
            .with_turbulence(gusts)
            .unwrap();
        let d = Descent::of(&storm);
        let v = 10.5 + (9.81f64 / 4.0).sqrt();
        assert!((d.safe_time(1.0, 0.0) - 0.8 / v).abs() < 1e-9);
        // A wind whose vertical part grows with height has no bound: test every step.
        let shear = Wind {
            base: Vec3::ZERO,
            shear: Vec3::new(0.0, -0.1, 0.0),
        };
        let sheared = FieldForces::new(gravity(), Some(0.05), Some(shear)).unwrap();
        assert_eq!(Descent::of(&sheared).safe_time(3.0, 0.0), 0.0);
        // No floor in reach: no test.
        assert_eq!(vacuum.safe_time(f64::INFINITY, -5.0), MAX_WAIT);
    }

    /// One step of the engine's own kernel for one particle.
    fn step(
        forces: &FieldForces,
        time: f64,
        p: [f64; 3],
        v: [f64; 3],
        dt: f64,
    ) -> ([f64; 3], [f64; 3]) {
        let k = forces.kernel_at::<f64>(time);
        let mut pv = p.map(|x| vec![x]);
        let mut vv = v.map(|x| vec![x]);
        let [a, b, c] = &mut pv;
        let [e, f, g] = &mut vv;
        k.advance_all_portable(forces.shape(), [a, b, c, e, f, g], dt);
        (pv.map(|x| x[0]), vv.map(|x| x[0]))
    }

    /// Still air, a wind (`base`, `shear`) and snow-like gusts, all with drag.
    fn air(base: Vec3, shear: Vec3) -> [FieldForces; 3] {
        let gusts = Turbulence::new(Vec3::new(3.0, -0.5, 0.5), 1.5, 20.0, 0.2, 3).unwrap();
        [
            FieldForces::new(gravity(), Some(0.05), None).unwrap(),
            FieldForces::new(gravity(), Some(0.05), Some(Wind { base, shear })).unwrap(),
            FieldForces::new(gravity(), Some(4.0), None)
                .unwrap()
                .with_turbulence(gusts)
                .unwrap(),
        ]
    }

    /// Uniform numbers in [0, 1) from a xorshift stream.
    fn uniform(mut x: u64) -> impl FnMut() -> f64 {
        move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// Toward a box: a point stays out of a collider's box for the time [`Approach`] gives,
    /// stepped by the engine's own kernel from random states in still air, wind and gusts; the
    /// time is 0 for a point inside, and along −y it is the floor's.
    #[test]
    fn no_stepped_particle_enters_a_box_before_its_time() {
        // A wind with no shear: a shear along an axis leaves that axis no bound at all.
        let cases = air(Vec3::new(2.0, 0.0, -1.0), Vec3::ZERO);
        let bx = Aabb::new(Vec3::new(-1.0, 0.0, -2.0), Vec3::new(1.5, 1.0, 0.5));
        let dt = 1.0 / 60.0;
        let mut r = uniform(0x9E37_79B9_7F4A_7C15);
        let in_box = |p: [f64; 3]| {
            (0..3).all(|k| f64::from(bx.min[k]) <= p[k] && p[k] <= f64::from(bx.max[k]))
        };
        let (mut waited, mut tried) = (0, 0);
        for forces in &cases {
            let a = Approach::of(forces);
            let floor = Descent::of(forces);
            assert_eq!(
                a.safe_time(
                    ([0.0, 2.0, 0.0], [0.0, 2.0, 0.0]),
                    ([0.0; 3], [0.0; 3]),
                    &bx
                ),
                floor.safe_time(1.0, 0.0),
                "straight down onto the box top is the floor's time"
            );
            for _ in 0..2_000 {
                let mut p = [r() * 8.0 - 4.0, r() * 5.0 - 2.0, r() * 8.0 - 4.0];
                let mut v = [r() * 20.0 - 10.0, r() * 24.0 - 12.0, r() * 20.0 - 10.0];
                let wait = a.safe_time((p, p), (v, v), &bx);
                if in_box(p) {
                    assert_eq!(wait, 0.0, "a point inside the box is due at once");
                    continue;
                }
                tried += 1;
                waited += usize::from(wait >= dt);
                let mut time = 0.0;
                while time + dt <= wait {
                    (p, v) = step(forces, time, p, v, dt);
                    time += dt;
                    assert!(!in_box(p), "inside the box after {time} s of {wait}");
                }
            }
        }
        // The bound is not vacuous: most points outside are spared at least one step's test.
        assert!(
            waited * 2 > tried,
            "{waited} of {tried} points waited a step or more"
        );
    }

    /// Particles stepped by the engine's own kernel never reach the floor within the time the
    /// bound gives, from random states, in still air, wind and gusts. (Without [`SAFETY`] they
    /// do: the integrator's step falls `½·g·dt·s` further than the continuous fall.)
    #[test]
    fn no_stepped_particle_beats_the_bound() {
        let cases = air(Vec3::new(2.0, 0.0, 0.0), Vec3::new(0.1, 0.0, 0.0));
        let dt = 1.0 / 60.0;
        let mut r = uniform(0x2545_F491_4F6C_DD1D);
        for forces in &cases {
            let d = Descent::of(forces);
            for _ in 0..2_000 {
                let mut p = [r() * 40.0 - 20.0, r() * 6.0, r() * 40.0 - 20.0];
                let mut v = [r() * 20.0 - 10.0, r() * 24.0 - 12.0, r() * 20.0 - 10.0];
                let wait = d.safe_time(p[1], v[1]);
                let y0 = p[1];
                let mut time = 0.0;
                while time + dt <= wait {
                    (p, v) = step(forces, time, p, v, dt);
                    time += dt;
                    assert!(
                        p[1] > 0.0,
                        "below the floor after {time} s of {wait} (from {y0})"
                    );
                }
            }
        }
    }
}
