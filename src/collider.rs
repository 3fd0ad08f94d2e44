//! Colliders, the critical events of §5.1 (Figs. 6–7): solid planes (half-spaces), spheres and
//! cones that particles bounce off, with restitution and friction.
//!
//! Each shape has a signed distance (negative inside) and an outward normal. A particle found
//! inside after a step is put back on the surface along the normal, its inward normal velocity
//! reversed and scaled by the restitution, its tangential velocity scaled by `1 − friction`.
//!
//! Under SLOD a collider usually gets a fine ROI around it ([`Collider::roi`]) whose clusters
//! are single particles, so particles collide one by one (Fig. 6). That alone would miss a
//! cluster arriving from a coarse ROI fast enough to carry members into the solid within one
//! step, so the engine also tests every cluster whose members' box meets a collider's box, and
//! dissolves any cluster with a member inside before resolving its members one by one
//! ([`crate::system::SlodSim`]'s collision phase): no collision is ever missed, whatever the ROIs.

use crate::error::{within_magnitude, within_magnitude3, Result, SlodError};
use crate::roi::{Aabb, Region, Roi, RoiParams};
use glam::Vec3;

/// A collider's geometry.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum Shape {
    /// The solid half-space below the plane through `point` with outward unit `normal`.
    Plane {
        /// A point of the plane.
        point: Vec3,
        /// Outward unit normal (normalised by [`Collider::new`]).
        normal: Vec3,
    },
    /// A solid ball.
    Sphere {
        /// Centre.
        centre: Vec3,
        /// Radius (> 0).
        radius: f32,
    },
    /// A solid cone: apex, unit axis from the apex towards the base, half-angle and height.
    Cone {
        /// Apex.
        apex: Vec3,
        /// Unit axis from the apex to the base's centre (normalised by [`Collider::new`]).
        axis: Vec3,
        /// Half-angle, radians, in (0, π/2).
        half_angle: f32,
        /// Apex to base, > 0.
        height: f32,
    },
}

/// A shape that particles bounce off.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Collider {
    /// Geometry.
    pub shape: Shape,
    /// Fraction of the normal speed kept on a bounce, in [0, 1].
    pub restitution: f32,
    /// Fraction of the tangential speed lost on a bounce, in [0, 1].
    pub friction: f32,
    /// Name for reports ("collider" unless [`Collider::named`]; not kept by a snapshot).
    #[serde(skip, default = "default_name")]
    pub name: &'static str,
}

fn default_name() -> &'static str {
    "collider"
}

/// How far outside the surface a resolved particle is put (m), so that rounding does not leave
/// it a hair inside.
pub const SKIN: f32 = 1e-4;

/// Half-space colliders' boxes reach this far (m) along the plane.
const PLANE_REACH: f32 = 1e4;

impl Collider {
    /// A checked collider (finite values, positive sizes, coefficients in [0, 1], normals and
    /// axes non-zero).
    ///
    /// ```
    /// use glam::Vec3;
    /// use slod::collider::{Collider, Shape};
    /// let ball = Collider::new(Shape::Sphere { centre: Vec3::ZERO, radius: 1.0 }, 0.5, 0.1).unwrap();
    /// assert!(ball.distance(Vec3::ZERO) < 0.0);
    /// let (p, v) = ball.resolve(Vec3::new(0.0, 0.9, 0.0), Vec3::new(0.0, -2.0, 0.0));
    /// assert!(ball.distance(p) >= 0.0 && v.y > 0.0);
    /// assert!(Collider::new(Shape::Sphere { centre: Vec3::ZERO, radius: -1.0 }, 0.5, 0.1).is_err());
    /// ```
    pub fn new(shape: Shape, restitution: f32, friction: f32) -> Result<Self> {
        let bad = |name, value: f32, why| {
            Err(SlodError::BadParameter {
                name,
                value: f64::from(value),
                why,
            })
        };
        for (name, v) in [("restitution", restitution), ("friction", friction)] {
            if !(0.0..=1.0).contains(&v) {
                return bad(name, v, "must lie in [0, 1]");
            }
        }
        // Within MAX_MAGNITUDE, so that lengths and the particles pushed out to the surface
        // stay far inside f32 (issue 20).
        let unit = |name, v: Vec3| -> Result<Vec3> {
            if v.is_finite() && v.length() > 0.0 {
                within_magnitude3(name, v)?;
                Ok(v.normalize())
            } else {
                Err(SlodError::BadParameter {
                    name,
                    value: f64::from(v.length()),
                    why: "must be a finite non-zero vector",
                })
            }
        };
        let finite = |name, v: Vec3| -> Result<()> {
            if v.is_finite() {
                within_magnitude3(name, v)
            } else {
                Err(SlodError::BadParameter {
                    name,
                    value: f64::NAN,
                    why: "must be finite",
                })
            }
        };
        let shape = match shape {
            Shape::Plane { point, normal } => {
                finite("plane point", point)?;
                Shape::Plane {
                    point,
                    normal: unit("plane normal", normal)?,
                }
            }
            Shape::Sphere { centre, radius } => {
                finite("sphere centre", centre)?;
                if !(radius.is_finite() && radius > 0.0) {
                    return bad("sphere radius", radius, "must be finite and > 0");
                }
                within_magnitude("radius", radius)?;
                shape
            }
            Shape::Cone {
                apex,
                axis,
                half_angle,
                height,
            } => {
                finite("cone apex", apex)?;
                if !(half_angle > 0.0 && half_angle < std::f32::consts::FRAC_PI_2) {
                    return bad("cone half_angle", half_angle, "must lie in (0, π/2)");
                }
                if !(height.is_finite() && height > 0.0) {
                    return bad("cone height", height, "must be finite and > 0");
                }
                within_magnitude("height", height)?;
                Shape::Cone {
                    apex,
                    axis: unit("cone axis", axis)?,
                    half_angle,
                    height,
                }
            }
        };
        Ok(Self {
            shape,
            restitution,
            friction,
            name: "collider",
        })
    }

    /// The same collider with a name for reports.
    pub fn named(self, name: &'static str) -> Self {
        Self { name, ..self }
    }

    /// Signed distance of `p` to the surface, negative inside (exact for the plane and the
    /// sphere; for the cone the larger of the distances to its side and its base planes, exact
    /// near the side and the base and a lower bound of the true distance elsewhere).
    #[inline]
    pub fn distance(&self, p: Vec3) -> f32 {
        match self.shape {
            Shape::Plane { point, normal } => (p - point).dot(normal),
            Shape::Sphere { centre, radius } => (p - centre).length() - radius,
            Shape::Cone {
                apex,
                axis,
                half_angle,
                height,
            } => {
                let f = ConePoint::new(p, apex, axis, half_angle);
                f.side.max(f.y - height)
            }
        }
    }

    /// Outward unit normal of the surface nearest `p` (the gradient of [`Self::distance`]).
    #[inline]
    pub fn normal(&self, p: Vec3) -> Vec3 {
        match self.shape {
            Shape::Plane { normal, .. } => normal,
            Shape::Sphere { centre, .. } => (p - centre).try_normalize().unwrap_or(Vec3::Y),
            Shape::Cone {
                apex,
                axis,
                half_angle,
                height,
            } => {
                let f = ConePoint::new(p, apex, axis, half_angle);
                if f.y - height > f.side {
                    axis
                } else {
                    let out = f
                        .radial
                        .try_normalize()
                        .unwrap_or_else(|| axis.any_orthonormal_vector());
                    (out * f.cos - axis * f.sin).normalize()
                }
            }
        }
    }

    /// Puts a particle found inside back on the surface with the bounce applied (see the
    /// module docs); a particle outside is returned unchanged.
    #[inline]
    pub fn resolve(&self, p: Vec3, v: Vec3) -> (Vec3, Vec3) {
        let d = self.distance(p);
        if d >= 0.0 {
            return (p, v);
        }
        let n = self.normal(p);
        let p = p + n * (SKIN - d);
        let vn = v.dot(n);
        let vt = v - vn * n;
        let vn = if vn < 0.0 { -self.restitution * vn } else { vn };
        (p, vt * (1.0 - self.friction) + vn * n)
    }

    /// A box holding the solid (a half-space's reaches 10 km along the plane and
    /// that far below it).
    pub fn bounds(&self) -> Aabb {
        match self.shape {
            Shape::Plane { point, normal } => {
                // Thin along the normal's dominant axis only when the plane is axis-aligned.
                let mut lo = point - Vec3::splat(PLANE_REACH);
                let mut hi = point + Vec3::splat(PLANE_REACH);
                for a in 0..3 {
                    if normal[a] == 1.0 {
                        hi[a] = point[a];
                    } else if normal[a] == -1.0 {
                        lo[a] = point[a];
                    }
                }
                Aabb::new(lo, hi)
            }
            Shape::Sphere { centre, radius } => Aabb::around(centre, radius),
            Shape::Cone {
                apex,
                axis,
                half_angle,
                height,
            } => {
                let base = apex + axis * height;
                let rb = height * half_angle.tan();
                let lo = apex.min(base) - Vec3::splat(rb);
                let hi = apex.max(base) + Vec3::splat(rb);
                Aabb::new(lo, hi)
            }
        }
    }

    /// A fine ROI around the collider (its box grown by `margin`), so that particles near it
    /// are simulated one by one (§5.1, Fig. 6).
    pub fn roi(&self, name: &str, margin: f32, params: RoiParams) -> Result<Roi> {
        let b = self.bounds();
        Roi::new(
            name,
            Region::Box(Aabb::new(
                b.min - Vec3::splat(margin),
                b.max + Vec3::splat(margin),
            )),
            params,
        )
    }
}

/// A point in a cone's frame: its height `y` along the axis from the apex, its radial offset,
/// the half-angle's sine and cosine, and its signed distance to the side.
struct ConePoint {
    y: f32,
    radial: Vec3,
    sin: f32,
    cos: f32,
    side: f32,
}

impl ConePoint {
    #[inline]
    fn new(p: Vec3, apex: Vec3, axis: Vec3, half_angle: f32) -> Self {
        let q = p - apex;
        let y = q.dot(axis);
        let radial = q - y * axis;
        let (sin, cos) = half_angle.sin_cos();
        Self {
            y,
            radial,
            sin,
            cos,
            side: radial.length() * cos - y * sin,
        }
    }
}

/// The particles of `pos` inside any collider by more than [`SKIN`] (what must never happen
/// after a step).
pub fn penetrations(colliders: &[Collider], pos: &[Vec<f32>; 3]) -> usize {
    if colliders.is_empty() {
        return 0;
    }
    (0..pos[0].len())
        .filter(|&i| {
            let p = Vec3::new(pos[0][i], pos[1][i], pos[2][i]);
            colliders.iter().any(|c| c.distance(p) < -SKIN)
        })
        .count()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cone() -> Collider {
        let shape = Shape::Cone {
            apex: Vec3::new(0.0, 2.0, 0.0),
            axis: Vec3::new(0.0, -1.0, 0.0),
            half_angle: 0.6,
            height: 2.0,
        };
        Collider::new(shape, 0.4, 0.2).unwrap()
    }

    #[test]
    fn distances_and_normals_agree_with_finite_differences() {
        let sphere = Shape::Sphere {
            centre: Vec3::new(1.0, 0.5, -0.5),
            radius: 0.7,
        };
        let plane = Shape::Plane {
            point: Vec3::new(0.0, 0.2, 0.0),
            normal: Vec3::new(0.1, 1.0, 0.0),
        };
        for c in [
            cone(),
            Collider::new(sphere, 0.5, 0.0).unwrap(),
            Collider::new(plane, 0.5, 0.0).unwrap(),
        ] {
            for p in [
                Vec3::new(0.3, 1.2, 0.1),
                Vec3::new(-0.8, 0.9, 0.4),
                Vec3::new(1.2, 0.6, -0.3),
            ] {
                let h = 1e-3;
                let g = Vec3::new(
                    c.distance(p + Vec3::X * h) - c.distance(p - Vec3::X * h),
                    c.distance(p + Vec3::Y * h) - c.distance(p - Vec3::Y * h),
                    c.distance(p + Vec3::Z * h) - c.distance(p - Vec3::Z * h),
                ) / (2.0 * h);
                assert!(
                    (g - c.normal(p)).length() < 1e-2,
                    "{c:?} at {p}: {g} {}",
                    c.normal(p)
                );
            }
        }
    }

    #[test]
    fn resolving_puts_particles_outside_and_bounces_them() {
        let c = cone();
        // Inside, near the side, falling.
        let p = Vec3::new(0.3, 1.2, 0.0);
        assert!(c.distance(p) < 0.0);
        let v = Vec3::new(0.0, -5.0, 0.0);
        let (q, w) = c.resolve(p, v);
        assert!(c.distance(q) > 0.0);
        let n = c.normal(q);
        assert!(w.dot(n) > 0.0, "moves outward after the bounce");
        assert!(
            w.dot(n) <= 0.4 * (-v.dot(n)) + 1e-5,
            "restitution bounds the rebound"
        );
        // Outside: unchanged.
        let far = Vec3::new(3.0, 1.0, 0.0);
        assert_eq!(c.resolve(far, v), (far, v));
        assert!(c.bounds().contains(Vec3::new(0.0, 1.0, 0.0)));
    }
}
