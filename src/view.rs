//! ROIs that follow the viewer (§4, §4.3): a camera gives three regions in precedence order,
//! the centre of the view (fine), the rest of the view (medium) and everything else (the
//! background, coarse), and they move with the camera every frame.
//!
//! Both view regions are cones from the eye ([`Region::Cone`]): the central one has a third of
//! the vertical half-angle, the outer one circumscribes the frustum (its half-angle reaches
//! the corners of the image). A cone is a cheap, rotation-free containment test (one dot
//! product and one length), and the frustum's corners are where a renderer's detail matters
//! least; the cost is that the outer cone also holds a sliver outside the frustum's sides.
//! Moving a view ROI relays only its own grid and reinserts only its own clusters; the
//! background's clusters that the view now covers rise to it on the next top-down pass (§4.3).
//!
//! The measures a viewer cares about live here too: particles projected through the camera
//! ([`Camera::project`]) for the density error over what the camera sees, and the pixel scale
//! of a 1080-line image for popping.

use crate::error::{Result, SlodError};
use crate::roi::{Aabb, Region, Roi, RoiParams};
use glam::Vec3;

/// A pinhole camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// The eye.
    pub position: Vec3,
    /// The point looked at.
    pub look_at: Vec3,
    /// Vertical field of view, radians, in (0, π).
    pub fov_y: f32,
    /// Width over height of the image.
    pub aspect: f32,
    /// Near and far distances along the view axis.
    pub near: f32,
    /// Far distance.
    pub far: f32,
}

/// Image lines of the view whose pixels popping is measured in.
pub const LINES: f32 = 1080.0;

impl Camera {
    /// A checked camera (finite, eye apart from the target, 0 < near < far, fov in (0, π),
    /// aspect > 0).
    pub fn new(
        position: Vec3,
        look_at: Vec3,
        fov_y: f32,
        aspect: f32,
        near: f32,
        far: f32,
    ) -> Result<Self> {
        let bad = |name, value: f32, why| {
            Err(SlodError::BadParameter {
                name,
                value: f64::from(value),
                why,
            })
        };
        if !(position.is_finite() && look_at.is_finite()) || position == look_at {
            return bad(
                "camera",
                f32::NAN,
                "the eye and target must be finite and apart",
            );
        }
        if !(fov_y > 0.0 && fov_y < std::f32::consts::PI) {
            return bad("fov_y", fov_y, "must lie in (0, π)");
        }
        if !(aspect.is_finite() && aspect > 0.0) {
            return bad("aspect", aspect, "must be finite and > 0");
        }
        if !(near > 0.0 && far > near && far.is_finite()) {
            return bad("near", near, "need 0 < near < far, finite");
        }
        Ok(Self {
            position,
            look_at,
            fov_y,
            aspect,
            near,
            far,
        })
    }

    /// Unit view direction.
    pub fn forward(&self) -> Vec3 {
        (self.look_at - self.position).normalize()
    }

    /// The camera's right and up unit vectors (world up is +y; a camera looking straight up
    /// or down takes +z as its up).
    fn basis(&self) -> (Vec3, Vec3, Vec3) {
        let f = self.forward();
        let right = f.cross(Vec3::Y).try_normalize().unwrap_or(Vec3::X);
        (f, right, right.cross(f))
    }

    /// Normalised image coordinates of `p` (x and y in [−1, 1] inside the image, y up), or
    /// `None` behind the near plane or past the far one.
    #[inline]
    pub fn project(&self, p: Vec3) -> Option<[f32; 2]> {
        let (f, r, u) = self.basis();
        let d = p - self.position;
        let z = d.dot(f);
        if z < self.near || z > self.far {
            return None;
        }
        let t = (0.5 * self.fov_y).tan();
        Some([d.dot(r) / (z * t * self.aspect), d.dot(u) / (z * t)])
    }

    /// [`Camera::project`], for points inside the image only.
    #[inline]
    pub fn project_visible(&self, p: Vec3) -> Option<[f32; 2]> {
        self.project(p)
            .filter(|s| s[0].abs() <= 1.0 && s[1].abs() <= 1.0)
    }

    /// Pixels per unit of normalised image height in a [`LINES`]-line image.
    pub fn pixels_per_unit() -> f32 {
        0.5 * LINES
    }

    /// The two view regions: the central cone (a third of the vertical half-angle) and the
    /// cone circumscribing the frustum, their grids clipped to `scene` (the box where
    /// particles can be).
    pub fn regions(&self, scene: Aabb) -> [Region; 2] {
        let half = 0.5 * self.fov_y;
        let t = half.tan();
        let corner = (t * (1.0 + self.aspect * self.aspect).sqrt()).atan();
        let cone = |h: f32| {
            let axis = self.forward();
            // The cone's box: the apex and the far disc, clipped to the scene.
            let r = self.far * h.tan();
            let far_c = self.position + axis * self.far;
            let lo = self.position.min(far_c - Vec3::splat(r)).max(scene.min);
            let hi = self.position.max(far_c + Vec3::splat(r)).min(scene.max);
            Region::Cone {
                apex: self.position,
                axis,
                cos_half: h.cos(),
                near: self.near,
                far: self.far,
                grid: Aabb::new(lo.min(hi), hi.max(lo)),
            }
        };
        [cone(half / 3.0), cone(corner)]
    }

    /// The two view ROIs in precedence order, with the fine and the medium parameters.
    pub fn rois(&self, scene: Aabb, fine: RoiParams, medium: RoiParams) -> Result<[Roi; 2]> {
        let [c, o] = self.regions(scene);
        Ok([
            Roi::new("view centre", c, fine)?,
            Roi::new("view", o, medium)?,
        ])
    }
}

/// A camera that moves.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub enum CameraPath {
    /// Circles `centre` at `radius` and `height` above it, once every `period` seconds,
    /// looking at it.
    Orbit {
        /// What it looks at.
        centre: Vec3,
        /// Horizontal distance.
        radius: f32,
        /// Height above the centre.
        height: f32,
        /// Seconds a turn.
        period: f32,
    },
    /// Flies from `from` towards `to` over `seconds`, looking at `to`.
    FlyIn {
        /// Start.
        from: Vec3,
        /// Target, looked at.
        to: Vec3,
        /// Duration of the flight (it stays at the end after).
        seconds: f32,
    },
}

impl CameraPath {
    /// The orbit around the fountain used by `slod compare fountain --camera orbit`.
    pub fn fountain_orbit() -> Self {
        CameraPath::Orbit {
            centre: Vec3::new(0.0, 2.5, 0.0),
            radius: 9.0,
            height: 1.5,
            period: 30.0,
        }
    }

    /// The fly-in towards the galaxy used by `slod compare galaxy --camera fly-in`: from above
    /// the disk's edge to 10 % of the way from the centre, over 4 time units.
    pub fn galaxy_fly_in() -> Self {
        CameraPath::FlyIn {
            from: Vec3::new(3.0, -10.0, 7.0),
            to: Vec3::ZERO,
            seconds: 4.0,
        }
    }

    /// The camera at time `t` (vertical fov 50°, 16:9, near 0.1, far 40).
    pub fn at(&self, t: f64) -> Camera {
        let t = t as f32;
        let (position, look_at) = match *self {
            CameraPath::Orbit {
                centre,
                radius,
                height,
                period,
            } => {
                let a = std::f32::consts::TAU * t / period.max(1e-6);
                (
                    centre + Vec3::new(radius * a.cos(), height, radius * a.sin()),
                    centre,
                )
            }
            CameraPath::FlyIn { from, to, seconds } => {
                let s = (t / seconds.max(1e-6)).clamp(0.0, 0.9);
                (from + (to - from) * s, to)
            }
        };
        Camera {
            position,
            look_at,
            fov_y: 50f32.to_radians(),
            aspect: 16.0 / 9.0,
            near: 0.1,
            far: 40.0,
        }
    }
}

impl std::str::FromStr for CameraPath {
    type Err = SlodError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "orbit" => Ok(CameraPath::fountain_orbit()),
            "fly-in" => Ok(CameraPath::galaxy_fly_in()),
            _ => Err(SlodError::BadChoice {
                name: "camera",
                value: s.to_string(),
                choices: "orbit, fly-in",
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_view_regions_hold_what_the_camera_sees_centre_first() {
        let cam = CameraPath::fountain_orbit().at(3.0);
        let scene = Aabb::new(Vec3::splat(-20.0), Vec3::splat(20.0));
        let [centre, view] = cam.regions(scene);
        // The point looked at is in both; a point behind the eye in neither.
        assert!(centre.contains(cam.look_at) && view.contains(cam.look_at));
        let behind = cam.position - cam.forward() * 2.0;
        assert!(!centre.contains(behind) && !view.contains(behind));
        // Every point that projects inside the image is in the outer cone.
        for i in 0..200 {
            let f = i as f32;
            let p =
                cam.look_at + Vec3::new((f * 1.3).sin(), (f * 0.7).cos(), (f * 2.1).sin()) * 6.0;
            if let Some([x, y]) = cam.project(p) {
                if x.abs() <= 1.0 && y.abs() <= 1.0 {
                    assert!(view.contains(p), "{p} projects to ({x}, {y})");
                }
            }
        }
        assert_eq!(
            cam.project(cam.look_at)
                .map(|[x, y]| (x.abs() < 1e-5, y.abs() < 1e-5)),
            Some((true, true))
        );
    }
}
