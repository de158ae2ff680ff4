//! What a ray marcher reads of the scalar field: values and gradients at texture coordinates, from the volume's
//! voxels (gradients on the fly, as the scene says) or from a precomputed gradient volume that packs each voxel's
//! value with its gradient, so that one trilinear fetch of four lanes gives both (smoothed or Sobel gradients, or
//! the very central differences computed on the fly).

use glam::Vec3;

use super::scene::Scene;
use crate::volume::gradient::GradientVolume;
use crate::volume::{Texel, Texels};

/// The scalar field of a scene's volume, as its marchers sample it.
pub(crate) trait Field: Copy {
    /// Normalised value (trilinear, clamp-to-edge).
    fn value(&self, p: Vec3) -> f32;
    /// Gradient (normalised value per mm), as [`Scene::gradient`].
    fn gradient(&self, p: Vec3) -> Vec3;
    /// Both at one point.
    #[inline(always)]
    fn value_and_gradient(&self, p: Vec3) -> (f32, Vec3) {
        (self.value(p), self.gradient(p))
    }
}

/// Values from the voxels; gradients as the scene's [`super::scene::Gradients`] say, reading the same voxels.
#[derive(Clone, Copy)]
pub(crate) struct VoxelField<'a, T> {
    pub scene: &'a Scene,
    pub texels: Texels<'a, T>,
}

impl<T: Texel> Field for VoxelField<'_, T> {
    #[inline(always)]
    fn value(&self, p: Vec3) -> f32 {
        self.texels.sample(p)
    }
    #[inline(always)]
    fn gradient(&self, p: Vec3) -> Vec3 {
        self.scene.gradient_in(self.texels, p)
    }
}

/// Values and gradients from a precomputed [`GradientVolume`] (which holds the values too).
#[derive(Clone, Copy)]
pub(crate) struct PackedField<'a> {
    pub voxels: &'a GradientVolume,
}

impl Field for PackedField<'_> {
    #[inline(always)]
    fn value(&self, p: Vec3) -> f32 {
        self.voxels.sample_value(p)
    }
    #[inline(always)]
    fn gradient(&self, p: Vec3) -> Vec3 {
        self.voxels.sample(p)
    }
    #[inline(always)]
    fn value_and_gradient(&self, p: Vec3) -> (f32, Vec3) {
        let lanes = self.voxels.sample_lanes(p);
        (GradientVolume::value_of(lanes), self.voxels.gradient_of(lanes))
    }
}

/// The on-the-fly central differences ([`super::scene::Gradients::CentralPacked`]) read from a volume of each
/// voxel's central difference ([`GradientVolume::central_differences`]): one trilinear fetch of four lanes gives the
/// value and the gradient that [`VoxelField`] reads from 8 and 32 texels, equal up to rounding.
#[derive(Clone, Copy)]
pub(crate) struct CentralField<'a> {
    pub voxels: &'a GradientVolume,
}

impl Field for CentralField<'_> {
    #[inline(always)]
    fn value(&self, p: Vec3) -> f32 {
        self.voxels.sample_value(p)
    }
    #[inline(always)]
    fn gradient(&self, p: Vec3) -> Vec3 {
        self.voxels.sample(p) * self.voxels.face_attenuation(p)
    }
    #[inline(always)]
    fn value_and_gradient(&self, p: Vec3) -> (f32, Vec3) {
        let lanes = self.voxels.sample_lanes(p);
        (
            GradientVolume::value_of(lanes),
            self.voxels.gradient_of(lanes) * self.voxels.face_attenuation(p),
        )
    }
}

/// Evaluates `$body` with `$f` bound to `$scene`'s [`Field`] at its concrete type: the one match on the gradient
/// source and the voxel type per ray.
macro_rules! with_field {
    ($scene:expr, $f:ident => $body:expr) => {
        match &$scene.gradients {
            crate::render::scene::Gradients::Precomputed(g) => {
                let $f = crate::render::field::PackedField { voxels: g };
                $body
            }
            crate::render::scene::Gradients::CentralPacked(g) => {
                let $f = crate::render::field::CentralField { voxels: g };
                $body
            }
            crate::render::scene::Gradients::OnTheFly(_) => {
                with_texels!($scene.volume, texels => {
                    let $f = crate::render::field::VoxelField { scene: $scene, texels };
                    $body
                })
            }
        }
    };
}
