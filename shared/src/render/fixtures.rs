//! Small deterministic scenes used by the tests (CPU references, GPU versus CPU) and the benchmarks, so that every
//! comparison in the project renders the same thing.
//!
//! - [`Fixture::BlueCube`]: the paper's Fig. 4, a homogeneous blue absorber in front of yellow and red squares.
//! - [`Fixture::GlassSphere`]: a dense-flint (SF11) sphere before a checkerboard: strong refraction, dispersion and
//!   total internal reflection.
//! - [`Fixture::Head`]: the built-in head phantom (Shepp-Logan in a scalp) at a small size.

use std::sync::Arc;

use glam::Vec3;

use super::background::{BackgroundImage, BackgroundPattern};
use super::scene::{Classification, Gradients, RenderMode, Scene, SceneBuilder, SceneError};
use super::shading::LightDirection;
use super::surface::{Isosurface, RenderStyle};
use crate::camera::{Camera, Projection};
use crate::color::Rgb;
use crate::material::by_name;
use crate::material::map::MaterialMap;
use crate::presets::Builtin;
use crate::spectrum::WavelengthGrid;
use crate::transfer::{RgbaTransferFunction, TransferPoint};
use crate::volume::gradient::{GradientOperator, GradientVolume, Smoothing};
use crate::volume::{phantom, Volume};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fixture {
    BlueCube,
    GlassSphere,
    Head,
}

impl Fixture {
    pub const ALL: [Fixture; 3] = [Fixture::BlueCube, Fixture::GlassSphere, Fixture::Head];

    pub fn name(self) -> &'static str {
        match self {
            Fixture::BlueCube => "blue-cube",
            Fixture::GlassSphere => "glass-sphere",
            Fixture::Head => "head",
        }
    }

    /// The volume at `n` voxels per side.
    pub fn volume(self, n: u32) -> Volume {
        let v = match self {
            Fixture::BlueCube => phantom::cube(n),
            Fixture::GlassSphere => phantom::sphere(n),
            Fixture::Head => phantom::head_phantom([n, n, n]),
        };
        v.unwrap_or_else(|e| panic!("fixture {} volume at n = {n}: {e}", self.name()))
    }

    /// The built-in dataset this fixture is a small copy of, if any (its defaults are used unchanged).
    pub fn preset(self) -> Option<Builtin> {
        match self {
            Fixture::BlueCube => Some(Builtin::Cube),
            Fixture::Head => Some(Builtin::Head),
            Fixture::GlassSphere => None,
        }
    }

    pub fn background(self) -> BackgroundImage {
        match self.preset() {
            Some(p) => BackgroundImage::from_pattern(p.background()),
            None => BackgroundImage::from_pattern(BackgroundPattern::Checker {
                a: Rgb::new(0.9, 0.9, 0.9),
                b: Rgb::new(0.05, 0.05, 0.3),
                cells: 8,
            }),
        }
    }

    pub fn camera(self, volume: &Volume) -> Camera {
        if let Some(p) = self.preset() {
            return p.camera(volume);
        }
        let size = volume.extent().max_element();
        Camera::orbit(
            0.0,
            0.0,
            2.2 * size,
            Vec3::ZERO,
            Projection::Perspective { fov_y_deg: 30.0 },
        )
        .unwrap_or_else(|e| panic!("fixture camera: {e}"))
    }

    /// The transfer function of the RGBA mode, in the volume's data units.
    pub fn transfer_function(self, volume: &Volume) -> RgbaTransferFunction {
        if let Some(p) = self.preset() {
            return p.transfer_function(volume);
        }
        let d = |v: f64| volume.to_data_units(v);
        let p = |v: f64, rgb: [f64; 3], alpha: f64| TransferPoint {
            value: d(v),
            rgb: Rgb::from_array(rgb),
            alpha,
        };
        let points = vec![
            p(0.0, [0.0, 0.0, 0.0], 0.0),
            p(0.3, [0.0, 0.0, 0.0], 0.0),
            p(0.5, [0.9, 0.9, 1.0], 0.03),
            p(1.0, [0.9, 0.9, 1.0], 0.03),
        ];
        RgbaTransferFunction::new(points).unwrap_or_else(|e| panic!("fixture transfer function: {e}"))
    }

    /// The material map of the spectral modes, in the volume's data units. `refractive` picks refracting materials
    /// where the fixture has them (the blue cube becomes blue glass).
    pub fn material_map(self, volume: &Volume, grid: &WavelengthGrid, refractive: bool) -> MaterialMap {
        let map = match self.preset() {
            Some(p) => p.material_map(volume, grid, refractive),
            None => {
                let (air, glass) = (by_name("air"), by_name("sf11"));
                let (Some(air), Some(glass)) = (air, glass) else {
                    panic!("library materials air and sf11")
                };
                let d = |v: f64| volume.to_data_units(v);
                MaterialMap::from_materials(grid, &[(d(0.0), &air), (d(0.35), &air), (d(0.45), &glass)])
            }
        };
        map.unwrap_or_else(|e| panic!("fixture material map: {e}"))
    }

    pub fn classification(self, mode: RenderMode, volume: &Volume, bands: usize) -> Classification {
        let grid = || Arc::new(WavelengthGrid::visible(bands).unwrap_or_else(|e| panic!("fixture bands: {e}")));
        match mode {
            RenderMode::Rgba => Classification::Rgba(self.transfer_function(volume)),
            RenderMode::Spectral => {
                let grid = grid();
                Classification::Spectral {
                    map: self.material_map(volume, &grid, false),
                    grid,
                }
            }
            RenderMode::SpectralRefractive => {
                let grid = grid();
                Classification::Refractive {
                    map: self.material_map(volume, &grid, true),
                    grid,
                }
            }
        }
    }

    /// The isosurfaces of the `isosurface` and `mixed` styles.
    pub fn isosurfaces(self, volume: &Volume) -> Vec<Isosurface> {
        match self.preset() {
            Some(p) => p.isosurfaces(volume),
            None => vec![Isosurface::coloured(volume.to_data_units(0.4), [0.8, 0.8, 0.9], 0.6)],
        }
    }

    /// [`Fixture::builder`] in `style` with the fixture's isosurfaces (and shadows on request, from a light above
    /// and to the left of the viewer so that they show).
    pub fn styled_builder(self, n: u32, size: u32, style: RenderStyle, shadows: bool) -> SceneBuilder {
        let mut b = self.builder(n, size);
        b.style = style;
        if style.has_surfaces() {
            b.isosurfaces = self.isosurfaces(&b.volume);
        }
        if let Some(sh) = &mut b.shading {
            sh.shadows = shadows;
            if shadows {
                sh.light = LightDirection::View(Vec3::new(-0.5, 0.6, 0.65));
            }
        }
        b
    }

    /// A builder for this fixture at `n`^3 voxels and `size` x `size` pixels with the fixture's camera and
    /// background; callers adjust step, shading and gradients before building.
    pub fn builder(self, n: u32, size: u32) -> SceneBuilder {
        let volume = Arc::new(self.volume(n));
        let camera = self.camera(&volume);
        let mut b = SceneBuilder::new(volume.clone(), camera, size, size);
        b.background = Arc::new(self.background());
        if self == Fixture::Head {
            // The phantom is piecewise constant: smoothed Sobel gradients avoid terraced shading on its shells.
            let g = GradientVolume::compute(&volume, GradientOperator::Sobel, Smoothing::Binomial);
            b.gradients = Gradients::Precomputed(Arc::new(g));
        }
        b
    }

    /// The fixture scene in `mode` with `bands` bands and a step of `step` voxel spacings.
    pub fn scene(self, mode: RenderMode, n: u32, size: u32, step: f32, bands: usize) -> Result<Scene, SceneError> {
        let mut b = self.builder(n, size);
        b.step = step;
        let classification = self.classification(mode, &b.volume, bands);
        b.build(&classification)
    }
}
