//! Pinhole and orthographic cameras.
//!
//! World frame: right-handed, **y up**, millimetres (the volume's frame, see [`crate::volume`]). The image has its
//! origin at the top-left corner, x to the right and **y down**; pixel `(px, py)` covers `[px, px+1) x [py, py+1)`
//! and its centre is at `(px + 0.5, py + 0.5)`.
//!
//! [`Camera::ray`] and [`CameraBasis`] share one formula so that a GPU shader rebuilds exactly the CPU's rays:
//!
//! ```text
//! sx = 2 (px + 0.5) / width  - 1          // -1 at the left edge, +1 at the right edge
//! sy = 1 - 2 (py + 0.5) / height          // +1 at the top edge, -1 at the bottom edge
//! perspective:  origin = eye                                   dir = normalize(forward + sx * right + sy * up)
//! orthographic: origin = eye + sx * right + sy * up            dir = forward
//! ```
//!
//! where `right` and `up` are the *scaled* basis vectors of [`CameraBasis`]: perspective
//! `right = r * tan(fov_y / 2) * aspect`, `up = u * tan(fov_y / 2)`; orthographic `right = r * height / 2 * aspect`,
//! `up = u * height / 2`, with `aspect = width / height` and `r`, `u` the unit camera axes.

use glam::{DVec3, Vec3};

/// How the image plane maps to rays.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Projection {
    /// Vertical field of view in degrees, in (0, 180).
    Perspective { fov_y_deg: f32 },
    /// Height of the view volume in world units (mm); the width follows the image aspect.
    Orthographic { height: f32 },
}

/// Errors building a camera.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    #[error("camera {0} must be finite")]
    NonFinite(&'static str),
    #[error("camera eye and target must differ")]
    EyeAtTarget,
    #[error("camera up must be non-zero and not parallel to the view direction")]
    DegenerateUp,
    #[error("orbit distance must be > 0, got {0}")]
    Distance(f32),
    #[error("perspective fov_y_deg must be in (0, 180), got {0}")]
    FieldOfView(f32),
    #[error("orthographic height must be > 0, got {0}")]
    OrthoHeight(f32),
}

/// A ray with a unit direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    pub origin: Vec3,
    pub dir: Vec3,
}

impl Ray {
    pub fn at(&self, t: f32) -> Vec3 {
        self.origin + self.dir * t
    }
}

/// A validated camera. `up` is stored orthonormalised against the view direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    eye: Vec3,
    target: Vec3,
    up: Vec3,
    projection: Projection,
}

/// The camera as plain data for a GPU uniform (std140/WGSL compatible: each vec3 padded to 16 bytes). See the module
/// docs for the ray formula.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct CameraBasis {
    pub eye: [f32; 3],
    /// 0 = perspective, 1 = orthographic.
    pub orthographic: u32,
    /// Unit view direction.
    pub forward: [f32; 3],
    pub width: u32,
    /// Right axis scaled by the half width of the image plane at distance 1 (perspective) or in mm (orthographic).
    pub right: [f32; 3],
    pub height: u32,
    /// Up axis scaled by the half height of the image plane, as `right`.
    pub up: [f32; 3],
    pub _pad: u32,
}

fn check_finite(v: Vec3, what: &'static str) -> Result<(), CameraError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(CameraError::NonFinite(what))
    }
}

fn check_projection(p: Projection) -> Result<(), CameraError> {
    match p {
        // NaN fails both comparisons, so it is rejected here too.
        Projection::Perspective { fov_y_deg } if !(fov_y_deg > 0.0 && fov_y_deg < 180.0) => {
            Err(CameraError::FieldOfView(fov_y_deg))
        }
        Projection::Orthographic { height } if !(height > 0.0 && height.is_finite()) => {
            Err(CameraError::OrthoHeight(height))
        }
        _ => Ok(()),
    }
}

impl Camera {
    /// A camera at `eye` looking at `target`; `up` need only be roughly up (it is orthonormalised).
    pub fn look_at(eye: Vec3, target: Vec3, up: Vec3, projection: Projection) -> Result<Camera, CameraError> {
        check_finite(eye, "eye")?;
        check_finite(target, "target")?;
        check_finite(up, "up")?;
        check_projection(projection)?;
        // Orthonormalise in f64: eye and target may be far from the origin relative to their separation.
        let (e, t, u) = (eye.as_dvec3(), target.as_dvec3(), up.as_dvec3());
        let view = t - e;
        let dist = view.length();
        // Finite inputs give a finite distance; relative threshold because positions may be large.
        if dist <= 1e-6 * e.length().max(t.length()).max(1e-30) {
            return Err(CameraError::EyeAtTarget);
        }
        let f = view / dist;
        let u_len = u.length();
        if u_len == 0.0 {
            return Err(CameraError::DegenerateUp);
        }
        let r = f.cross(u / u_len);
        // sin of the angle between up and the view direction; 1e-6 rad keeps the basis well conditioned in f32.
        if r.length() < 1e-6 {
            return Err(CameraError::DegenerateUp);
        }
        let true_up = r.normalize().cross(f);
        Ok(Camera {
            eye,
            target,
            up: true_up.as_vec3(),
            projection,
        })
    }

    /// A camera orbiting `target` at `distance`, looking at it.
    ///
    /// y-up world: azimuth rotates about +y, starting on +z (azimuth 0) towards +x (azimuth 90); elevation raises the
    /// eye towards +y (90 = straight above, looking down). The eye is
    /// `target + distance * (cos(el) sin(az), sin(el), cos(el) cos(az))` and the camera's up is the direction of
    /// increasing elevation, `(-sin(el) sin(az), cos(el), -sin(el) cos(az))`: world +y projected onto the image plane
    /// for |el| < 90, and still well defined (continuous in both angles) at the poles, where it points away from the
    /// azimuth direction. Angles beyond +-90 pass over the pole (the image turns upside down).
    pub fn orbit(
        azimuth_deg: f32,
        elevation_deg: f32,
        distance: f32,
        target: Vec3,
        projection: Projection,
    ) -> Result<Camera, CameraError> {
        if !azimuth_deg.is_finite() {
            return Err(CameraError::NonFinite("azimuth_deg"));
        }
        if !elevation_deg.is_finite() {
            return Err(CameraError::NonFinite("elevation_deg"));
        }
        if !distance.is_finite() {
            return Err(CameraError::NonFinite("distance"));
        }
        if distance <= 0.0 {
            return Err(CameraError::Distance(distance));
        }
        check_finite(target, "target")?;
        let (sa, ca) = f64::from(azimuth_deg).to_radians().sin_cos();
        let (se, ce) = f64::from(elevation_deg).to_radians().sin_cos();
        let offset = DVec3::new(ce * sa, se, ce * ca) * f64::from(distance);
        let up = DVec3::new(-se * sa, ce, -se * ca);
        let eye = (target.as_dvec3() + offset).as_vec3();
        Camera::look_at(eye, target, up.as_vec3(), projection)
    }

    pub fn eye(&self) -> Vec3 {
        self.eye
    }
    pub fn target(&self) -> Vec3 {
        self.target
    }
    /// Unit camera up, orthogonal to [`Camera::forward`].
    pub fn up(&self) -> Vec3 {
        self.up
    }
    pub fn projection(&self) -> Projection {
        self.projection
    }
    /// Unit view direction.
    pub fn forward(&self) -> Vec3 {
        (self.target.as_dvec3() - self.eye.as_dvec3()).normalize().as_vec3()
    }
    /// Unit right axis (`forward x up`).
    pub fn right(&self) -> Vec3 {
        self.forward().cross(self.up).normalize()
    }

    /// The scaled basis for an image of `width x height` pixels (zero sizes are treated as 1).
    pub fn basis(&self, width: u32, height: u32) -> CameraBasis {
        let (w, h) = (width.max(1), height.max(1));
        let aspect = w as f32 / h as f32;
        let (half_h, ortho) = match self.projection {
            Projection::Perspective { fov_y_deg } => ((0.5 * fov_y_deg).to_radians().tan(), 0),
            Projection::Orthographic { height } => (0.5 * height, 1),
        };
        CameraBasis {
            eye: self.eye.to_array(),
            orthographic: ortho,
            forward: self.forward().to_array(),
            width: w,
            right: (self.right() * (half_h * aspect)).to_array(),
            height: h,
            up: (self.up * half_h).to_array(),
            _pad: 0,
        }
    }

    /// The ray through pixel `(px, py)` (fractional positions allowed; the ray passes through `(px+0.5, py+0.5)`).
    pub fn ray(&self, px: f32, py: f32, width: u32, height: u32) -> Ray {
        self.basis(width, height).ray(px, py)
    }
}

impl CameraBasis {
    /// The module-level formula; shaders must implement exactly this.
    pub fn ray(&self, px: f32, py: f32) -> Ray {
        let sx = 2.0 * (px + 0.5) / self.width.max(1) as f32 - 1.0;
        let sy = 1.0 - 2.0 * (py + 0.5) / self.height.max(1) as f32;
        let eye = Vec3::from_array(self.eye);
        let forward = Vec3::from_array(self.forward);
        let offset = Vec3::from_array(self.right) * sx + Vec3::from_array(self.up) * sy;
        if self.orthographic != 0 {
            Ray {
                origin: eye + offset,
                dir: forward,
            }
        } else {
            Ray {
                origin: eye,
                dir: (forward + offset).normalize(),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PERSP: Projection = Projection::Perspective { fov_y_deg: 45.0 };

    fn close(a: Vec3, b: Vec3, tol: f32) -> bool {
        (a - b).abs().max_element() <= tol
    }

    #[test]
    fn centre_pixel_looks_at_target() {
        let target = Vec3::new(10.0, -3.0, 5.0);
        for proj in [PERSP, Projection::Orthographic { height: 50.0 }] {
            let cam = Camera::look_at(Vec3::new(100.0, 40.0, -70.0), target, Vec3::Y, proj).unwrap();
            // Odd sizes have a pixel whose centre is the image centre.
            let ray = cam.ray(50.0, 30.0, 101, 61);
            let to_target = (target - ray.origin).normalize();
            assert!(close(ray.dir, to_target, 1e-5), "{proj:?}: {ray:?}");
            assert!((ray.dir.length() - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn orbit_zero_is_on_plus_z() {
        let cam = Camera::orbit(0.0, 0.0, 300.0, Vec3::ZERO, PERSP).unwrap();
        assert!(close(cam.eye(), Vec3::new(0.0, 0.0, 300.0), 1e-4));
        assert!(close(cam.forward(), -Vec3::Z, 1e-6));
        assert!(close(cam.up(), Vec3::Y, 1e-6));
        assert!(close(cam.right(), Vec3::X, 1e-6));
        let cam = Camera::orbit(90.0, 0.0, 2.0, Vec3::ZERO, PERSP).unwrap();
        assert!(close(cam.eye(), Vec3::new(2.0, 0.0, 0.0), 1e-5));
        let cam = Camera::orbit(0.0, 30.0, 2.0, Vec3::ZERO, PERSP).unwrap();
        assert!(cam.eye().y > 0.9);
    }

    #[test]
    fn orbit_poles_are_stable() {
        for el in [90.0, -90.0, 89.9999, -89.9999] {
            for az in [0.0, 37.0, 180.0] {
                let cam = Camera::orbit(az, el, 5.0, Vec3::ONE, PERSP).unwrap();
                let b = cam.basis(64, 64);
                assert!(Vec3::from_array(b.right).is_finite() && Vec3::from_array(b.up).is_finite());
                assert!(cam.up().dot(cam.forward()).abs() < 1e-5);
                assert!((cam.up().length() - 1.0).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn image_orientation() {
        let cam = Camera::orbit(0.0, 0.0, 10.0, Vec3::ZERO, PERSP).unwrap();
        // Top-left pixel looks up and to the left; y grows downwards in the image.
        let tl = cam.ray(0.0, 0.0, 100, 50);
        assert!(tl.dir.x < 0.0 && tl.dir.y > 0.0);
        let br = cam.ray(99.0, 49.0, 100, 50);
        assert!(br.dir.x > 0.0 && br.dir.y < 0.0);
        // Vertical fov: the top edge is at fov/2 from the axis.
        let top = cam.ray(49.5, -0.5, 100, 50);
        let angle = top.dir.angle_between(cam.forward()).to_degrees();
        assert!((angle - 22.5).abs() < 1e-3, "{angle}");
    }

    #[test]
    fn ortho_rays_are_parallel() {
        let cam = Camera::orbit(30.0, 20.0, 100.0, Vec3::ZERO, Projection::Orthographic { height: 40.0 }).unwrap();
        let a = cam.ray(0.0, 0.0, 80, 40);
        let b = cam.ray(79.0, 39.0, 80, 40);
        assert!(close(a.dir, b.dir, 1e-7));
        // The view spans 40 mm vertically: pixel centres at the extremes are 39 pixels (39 mm) apart.
        let d = (a.origin - b.origin).dot(cam.up());
        assert!((d - 39.0).abs() < 1e-3, "{d}");
    }

    #[test]
    fn basis_matches_ray() {
        let cam = Camera::orbit(12.0, -40.0, 50.0, Vec3::new(1.0, 2.0, 3.0), PERSP).unwrap();
        let b = cam.basis(320, 200);
        assert_eq!(b.width, 320);
        assert_eq!(std::mem::size_of::<CameraBasis>(), 64);
        let r = cam.ray(17.25, 133.5, 320, 200);
        assert_eq!(r, b.ray(17.25, 133.5));
    }

    #[test]
    fn errors() {
        let e = Vec3::new(0.0, 0.0, 5.0);
        assert_eq!(Camera::look_at(e, e, Vec3::Y, PERSP), Err(CameraError::EyeAtTarget));
        assert_eq!(
            Camera::look_at(e, Vec3::ZERO, Vec3::Z, PERSP),
            Err(CameraError::DegenerateUp)
        );
        assert_eq!(
            Camera::look_at(e, Vec3::ZERO, Vec3::ZERO, PERSP),
            Err(CameraError::DegenerateUp)
        );
        assert_eq!(
            Camera::look_at(Vec3::NAN, Vec3::ZERO, Vec3::Y, PERSP),
            Err(CameraError::NonFinite("eye"))
        );
        for fov in [0.0, 180.0, -5.0, f32::NAN, f32::INFINITY] {
            let p = Projection::Perspective { fov_y_deg: fov };
            assert!(matches!(
                Camera::look_at(e, Vec3::ZERO, Vec3::Y, p),
                Err(CameraError::FieldOfView(_))
            ));
        }
        for h in [0.0, -1.0, f32::NAN, f32::INFINITY] {
            let p = Projection::Orthographic { height: h };
            assert!(matches!(
                Camera::look_at(e, Vec3::ZERO, Vec3::Y, p),
                Err(CameraError::OrthoHeight(_))
            ));
        }
        assert_eq!(
            Camera::orbit(0.0, 0.0, 0.0, Vec3::ZERO, PERSP),
            Err(CameraError::Distance(0.0))
        );
        assert_eq!(
            Camera::orbit(0.0, 0.0, -1.0, Vec3::ZERO, PERSP),
            Err(CameraError::Distance(-1.0))
        );
        assert!(Camera::orbit(f32::NAN, 0.0, 1.0, Vec3::ZERO, PERSP).is_err());
        assert!(Camera::orbit(0.0, f32::INFINITY, 1.0, Vec3::ZERO, PERSP).is_err());
        assert!(Camera::orbit(0.0, 0.0, f32::INFINITY, Vec3::ZERO, PERSP).is_err());
        let msg = CameraError::FieldOfView(200.0).to_string();
        assert!(msg.contains("fov_y_deg"));
    }

    #[test]
    fn zero_image_size_does_not_panic() {
        let cam = Camera::orbit(0.0, 0.0, 10.0, Vec3::ZERO, PERSP).unwrap();
        assert!(cam.ray(0.0, 0.0, 0, 0).dir.is_finite());
    }
}
