//! Diffuse shading, shared by every mode and by the GPU shaders (which mirror [`shading_factor`] line by line).
//!
//! A headlight: the light comes from the viewer along the current ray direction. The factor scales what a sample
//! reflects (premultiplied colour in RGBA mode, the layer reflectance R in the Kubelka-Munk modes; transmittance
//! is never changed, so R + T <= 1 still holds):
//!
//! ```text
//! f = 1 + w * (ambient + diffuse * |n . l| - 1),   w = clamp(|g| * min_spacing / SURFACE_GRADIENT, 0, 1)
//! ```
//!
//! `w` fades shading in with the gradient magnitude `|g|` (normalised value per mm), so homogeneous regions, whose
//! gradient direction is noise, stay unshaded, and a zero gradient gives exactly f = 1 (no NaN from normalising).

use glam::Vec3;

/// Change of normalised value per voxel at which a sample counts as fully a surface (5% of the range per voxel).
pub const SURFACE_GRADIENT: f32 = 0.05;

/// Diffuse shading parameters. `ambient + diffuse <= 1` keeps reflectance from growing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shading {
    pub ambient: f32,
    pub diffuse: f32,
}

impl Default for Shading {
    fn default() -> Self {
        Self {
            ambient: 0.3,
            diffuse: 0.7,
        }
    }
}

/// The shading factor for a sample with gradient `gradient` (per mm) on a ray travelling along unit `dir`.
#[inline]
pub fn shading_factor(gradient: Vec3, dir: Vec3, min_spacing_mm: f32, shading: Shading) -> f32 {
    let len = gradient.length();
    // Zero, NaN and infinite gradients leave the sample unshaded.
    if !len.is_finite() || len <= 0.0 || len.is_nan() {
        return 1.0;
    }
    let w = (len * min_spacing_mm / SURFACE_GRADIENT).clamp(0.0, 1.0);
    let cos = (gradient.dot(dir) / len).abs().min(1.0);
    1.0 + w * (shading.ambient + shading.diffuse * cos - 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_and_non_finite_gradients_do_not_shade() {
        let s = Shading::default();
        assert_eq!(shading_factor(Vec3::ZERO, Vec3::Z, 1.0, s), 1.0);
        assert_eq!(shading_factor(Vec3::splat(f32::NAN), Vec3::Z, 1.0, s), 1.0);
        assert_eq!(shading_factor(Vec3::splat(f32::INFINITY), Vec3::Z, 1.0, s), 1.0);
    }

    #[test]
    fn strong_surfaces_get_lambert_shading() {
        let s = Shading::default();
        let facing = shading_factor(Vec3::new(0.0, 0.0, -10.0), Vec3::Z, 1.0, s);
        assert!((facing - 1.0).abs() < 1e-6);
        let edge_on = shading_factor(Vec3::new(10.0, 0.0, 0.0), Vec3::Z, 1.0, s);
        assert!((edge_on - s.ambient).abs() < 1e-6);
        // Weak gradients fade towards unshaded.
        let weak = shading_factor(Vec3::new(0.01, 0.0, 0.0), Vec3::Z, 1.0, s);
        assert!(weak > 0.85 && weak < 1.0, "{weak}");
    }
}
