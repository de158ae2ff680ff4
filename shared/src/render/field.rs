//! What a ray marcher reads of the scalar field: values and gradients at texture coordinates, from the volume's
//! voxels (gradients on the fly, as the scene says) or from a precomputed gradient volume that packs each voxel's
//! value with its gradient, so that one trilinear fetch of four lanes gives both (smoothed or Sobel gradients, or
//! the very central differences computed on the fly).

use glam::Vec3;

use super::scene::Scene;
use crate::volume::gradient::{CellCache, GradientVolume};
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
    /// What one ray keeps between its samples to read the next one faster (nothing by default).
    type Cache: Default + Copy;
    /// [`Field::value`], bit for bit, through a ray's cache.
    #[inline(always)]
    fn value_cached(&self, p: Vec3, _cache: &mut Self::Cache) -> f32 {
        self.value(p)
    }
    /// [`Field::gradient`], bit for bit, through a ray's cache.
    #[inline(always)]
    fn gradient_cached(&self, p: Vec3, _cache: &mut Self::Cache) -> Vec3 {
        self.gradient(p)
    }
    /// [`Field::value_and_gradient`], bit for bit, through a ray's cache.
    #[inline(always)]
    fn value_and_gradient_cached(&self, p: Vec3, _cache: &mut Self::Cache) -> (f32, Vec3) {
        self.value_and_gradient(p)
    }
}

/// Values from the voxels; gradients as the scene's [`super::scene::Gradients`] say, reading the same voxels.
#[derive(Clone, Copy)]
pub(crate) struct VoxelField<'a, T> {
    pub scene: &'a Scene,
    pub texels: Texels<'a, T>,
}

impl<T: Texel> Field for VoxelField<'_, T> {
    type Cache = ();
    #[inline(always)]
    fn value(&self, p: Vec3) -> f32 {
        self.texels.sample(p)
    }
    #[inline(always)]
    fn gradient(&self, p: Vec3) -> Vec3 {
        self.scene.gradient_in(self.texels, p)
    }
}

/// Values and gradients from a packed [`GradientVolume`] (which holds the values too): precomputed gradients, or
/// with `CENTRAL` the on-the-fly central differences ([`super::scene::Gradients::CentralPacked`]) read from each
/// voxel's central difference ([`GradientVolume::central_differences`]), attenuated at the faces as the on-the-fly
/// stencil is. Either way one trilinear fetch of four lanes gives value and gradient (where [`VoxelField`] reads 8
/// and 32 texels).
#[derive(Clone, Copy)]
pub(crate) struct PackedField<'a, const CENTRAL: bool> {
    pub voxels: &'a GradientVolume,
}

impl<const CENTRAL: bool> PackedField<'_, CENTRAL> {
    #[inline(always)]
    fn at_faces(&self, g: Vec3, p: Vec3) -> Vec3 {
        if CENTRAL {
            g * self.voxels.face_attenuation(p)
        } else {
            g
        }
    }
}

impl<const CENTRAL: bool> Field for PackedField<'_, CENTRAL> {
    type Cache = CellCache;
    #[inline(always)]
    fn value(&self, p: Vec3) -> f32 {
        self.voxels.sample_value(p)
    }
    #[inline(always)]
    fn gradient(&self, p: Vec3) -> Vec3 {
        self.at_faces(self.voxels.sample(p), p)
    }
    #[inline(always)]
    fn value_and_gradient(&self, p: Vec3) -> (f32, Vec3) {
        let lanes = self.voxels.sample_lanes(p);
        (
            GradientVolume::value_of(lanes),
            self.at_faces(self.voxels.gradient_of(lanes), p),
        )
    }
    #[inline(always)]
    fn value_cached(&self, p: Vec3, cache: &mut CellCache) -> f32 {
        GradientVolume::value_of(self.voxels.sample_lanes_cached(p, cache))
    }
    #[inline(always)]
    fn gradient_cached(&self, p: Vec3, cache: &mut CellCache) -> Vec3 {
        self.at_faces(self.voxels.gradient_of(self.voxels.sample_lanes_cached(p, cache)), p)
    }
    #[inline(always)]
    fn value_and_gradient_cached(&self, p: Vec3, cache: &mut CellCache) -> (f32, Vec3) {
        let lanes = self.voxels.sample_lanes_cached(p, cache);
        (
            GradientVolume::value_of(lanes),
            self.at_faces(self.voxels.gradient_of(lanes), p),
        )
    }
}

/// The scene's own [`Scene::gradient`] over the volume's voxels, as the refractive march reads them: a path that
/// bends amplifies any rounding, so it samples exactly what the GPU's refracting variants sample.
#[derive(Clone, Copy)]
pub(crate) struct SceneField<'a>(pub &'a Scene);

impl Field for SceneField<'_> {
    type Cache = ();
    #[inline(always)]
    fn value(&self, p: Vec3) -> f32 {
        self.0.volume.sample(p)
    }
    #[inline(always)]
    fn gradient(&self, p: Vec3) -> Vec3 {
        self.0.gradient(p)
    }
}

/// Evaluates `$body` with `$f` bound to `$scene`'s [`Field`] at its concrete type: the one match on the gradient
/// source and the voxel type per ray.
macro_rules! with_field {
    ($scene:expr, $f:ident => $body:expr) => {
        match &$scene.gradients {
            crate::render::scene::Gradients::Precomputed(g) => {
                let $f = crate::render::field::PackedField::<false> { voxels: g };
                $body
            }
            crate::render::scene::Gradients::CentralPacked(g) => {
                let $f = crate::render::field::PackedField::<true> { voxels: g };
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
