//! The built-in datasets of the service, reproducing the paper's scenes, with their default transfer functions,
//! material maps, backgrounds and cameras. Generated deterministically, so no files are needed.
//!
//! - `cube` (Fig. 4): a homogeneous, semi-transparent blue cube in front of yellow and red squares; through the
//!   cube yellow turns green and red loses its colour.
//! - `refractive-cube` (Fig. 5): a dense-flint glass cube in an open box with red, green, blue and white walls:
//!   refraction, total internal reflection, dispersion.
//! - `head`: a 3D Shepp-Logan head phantom of 256x256x225 voxels (u16) inside a scalp, its edges blurred over two
//!   voxels (`phantom::head_phantom`): translucent skin and skull over a faint brain with red tumours, skin over
//!   bone as isosurfaces (the paper's Fig. 1).
//! - `convection` (Fig. 7): a convection-like temperature field of 256x256x64 voxels, in kelvin.

use glam::Vec3;

use crate::camera::{Camera, Projection};
use crate::color::Rgb;
use crate::material::map::{MaterialMap, MaterialMapError};
use crate::material::{by_name, Material};
use crate::render::background::BackgroundPattern;
use crate::render::RenderMode;
use crate::spectrum::WavelengthGrid;
use crate::transfer::{RgbaTransferFunction, TransferPoint};
use crate::volume::phantom::{self, box_values};
use crate::volume::{Volume, VolumeError};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Builtin {
    Cube,
    RefractiveCube,
    Head,
    Convection,
}

fn library(name: &str) -> Material {
    // The names below are the library's own; a missing one is a defect caught by the tests.
    by_name(name).unwrap_or_else(|| panic!("library material {name} is missing"))
}

/// Materials the presets add to the library: dilutions of library pigments (K and S scale with concentration).
pub fn extra_materials() -> Vec<Material> {
    vec![
        library("blue-tint").diluted("faint-blue-tint", 0.05),
        library("cc-blue").diluted("cold-dye", 0.05),
        library("cc-blue").diluted("cool-dye", 0.005),
        library("cc-orange").diluted("warm-dye", 0.005),
        library("cc-red").diluted("hot-dye", 0.05),
        // The head's: skin over a translucent skull, so that what lies inside shows as in the paper's Fig. 1.
        library("soft-tissue").diluted("skin", 2.0),
        library("soft-tissue").diluted("faint-tissue", 0.05),
        library("bone").diluted("translucent-bone", 0.05),
        library("cc-red").diluted("tumour", 0.08),
    ]
}

/// A library or preset material by name.
pub fn material(name: &str) -> Material {
    by_name(name)
        .or_else(|| extra_materials().into_iter().find(|m| m.name == name))
        .unwrap_or_else(|| panic!("material {name} is missing"))
}

impl Builtin {
    pub const ALL: [Builtin; 4] = [
        Builtin::Cube,
        Builtin::RefractiveCube,
        Builtin::Head,
        Builtin::Convection,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Builtin::Cube => "cube",
            Builtin::RefractiveCube => "refractive-cube",
            Builtin::Head => "head",
            Builtin::Convection => "convection",
        }
    }

    pub fn from_name(name: &str) -> Option<Builtin> {
        Self::ALL.into_iter().find(|b| b.name() == name)
    }

    pub fn description(self) -> &'static str {
        match self {
            Builtin::Cube => "Fig. 4: a semi-transparent blue cube before yellow and red squares",
            Builtin::RefractiveCube => "Fig. 5: a dense-flint glass cube in a box with coloured walls",
            Builtin::Head => "3D Shepp-Logan head phantom in a scalp, 256x256x225, u16",
            Builtin::Convection => "Fig. 7: convection-like temperature field in kelvin, 256x256x64",
        }
    }

    /// The mode that shows the scene's point.
    pub fn default_mode(self) -> RenderMode {
        match self {
            Builtin::Cube | Builtin::Convection => RenderMode::Spectral,
            Builtin::RefractiveCube => RenderMode::SpectralRefractive,
            Builtin::Head => RenderMode::Rgba,
        }
    }

    /// The dataset at its full size.
    pub fn generate(self) -> Result<Volume, VolumeError> {
        match self {
            Builtin::Cube => phantom::cube(128),
            Builtin::RefractiveCube => phantom::refractive_box(128),
            Builtin::Head => phantom::head_phantom([256, 256, 225]),
            Builtin::Convection => phantom::convection([256, 256, 64]),
        }
    }

    /// The same dataset at about `n` voxels per side (for tests).
    pub fn generate_small(self, n: u32) -> Result<Volume, VolumeError> {
        match self {
            Builtin::Cube => phantom::cube(n),
            Builtin::RefractiveCube => phantom::refractive_box(n),
            Builtin::Head => phantom::head_phantom([n, n, n * 225 / 256]),
            Builtin::Convection => phantom::convection([n, n, (n / 4).max(2)]),
        }
    }

    pub fn background(self) -> BackgroundPattern {
        match self {
            Builtin::Cube => BackgroundPattern::Squares,
            Builtin::RefractiveCube => BackgroundPattern::Solid(Rgb::new(0.8, 0.8, 0.8)),
            Builtin::Head | Builtin::Convection => BackgroundPattern::Solid(Rgb::new(0.02, 0.02, 0.02)),
        }
    }

    /// The isosurfaces the `isosurface` and `mixed` styles show by default (values in data units, colours linear
    /// sRGB, materials from the library for the KM modes).
    pub fn isosurfaces(self, volume: &Volume) -> Vec<crate::render::surface::Isosurface> {
        self.isosurfaces_in(&|v| volume.to_data_units(v))
    }

    /// [`Builtin::isosurfaces`] for a volume whose normalised values map to data units by `d`.
    pub fn isosurfaces_in(self, d: &dyn Fn(f64) -> f64) -> Vec<crate::render::surface::Isosurface> {
        use crate::render::surface::Isosurface;
        let with = |mut iso: Isosurface, name: &str| {
            iso.material = Some(material(name));
            iso
        };
        match self {
            Builtin::Cube => vec![Isosurface::coloured(d(0.5), [0.2, 0.35, 0.9], 1.0)],
            Builtin::RefractiveCube => vec![Isosurface::coloured(d(0.5), [0.85, 0.85, 0.9], 0.6)],
            // As in the paper's Fig. 1: translucent skin (air to scalp, below the brain's value so that the skull's
            // inner face does not cross it) over opaque bone (scalp to skull).
            Builtin::Head => vec![
                with(Isosurface::coloured(d(0.1), [0.95, 0.75, 0.65], 0.4), "skin"),
                with(Isosurface::coloured(d(0.7), [1.0, 0.95, 0.85], 1.0), "bone"),
            ],
            Builtin::Convection => vec![
                Isosurface::coloured(d(0.75), [0.9, 0.3, 0.1], 1.0),
                Isosurface::coloured(d(0.3), [0.2, 0.4, 0.9], 0.5),
            ],
        }
    }

    /// Orbit parameters (azimuth, elevation in degrees, distance in multiples of the volume's largest extent).
    pub fn default_orbit(self) -> (f32, f32, f32) {
        match self {
            Builtin::Cube => (25.0, 15.0, 2.2),
            Builtin::RefractiveCube => (0.0, 15.0, 2.0),
            Builtin::Head => (35.0, 20.0, 2.2),
            Builtin::Convection => (30.0, 25.0, 2.0),
        }
    }

    pub fn camera(self, volume: &Volume) -> Camera {
        let (az, el, d) = self.default_orbit();
        let size = volume.extent().max_element();
        Camera::orbit(
            az,
            el,
            d * size,
            Vec3::ZERO,
            Projection::Perspective { fov_y_deg: 30.0 },
        )
        .unwrap_or_else(|e| panic!("preset camera: {e}"))
    }

    /// The default transfer function of the RGBA mode, in the volume's data units.
    pub fn transfer_function(self, volume: &Volume) -> RgbaTransferFunction {
        let d = |v: f64| volume.to_data_units(v);
        let p = |v: f64, rgb: [f64; 3], alpha: f64| TransferPoint {
            value: d(v),
            rgb: Rgb::from_array(rgb),
            alpha,
        };
        let clear = [0.0, 0.0, 0.0];
        let points = match self {
            Builtin::Cube => vec![
                p(0.0, clear, 0.0),
                p(0.4, clear, 0.0),
                p(0.45, [0.1, 0.25, 0.9], 0.06),
                p(1.0, [0.1, 0.25, 0.9], 0.06),
            ],
            Builtin::RefractiveCube => {
                // Narrow plateaus with clear gaps, so that the fringe a surface crosses is mostly clear.
                let mut points = vec![p(0.0, clear, 0.0), p(0.12, clear, 0.0)];
                let glass = box_values::GLASS as f64;
                points.extend([
                    p(glass - 0.04, [0.9, 0.95, 1.0], 0.02),
                    p(glass + 0.04, [0.9, 0.95, 1.0], 0.02),
                ]);
                for (v, rgb) in [
                    (box_values::BACK_WALL, [0.1, 0.2, 0.7]),
                    (box_values::FLOOR, [0.85, 0.85, 0.85]),
                    (box_values::LEFT_WALL, [0.7, 0.1, 0.1]),
                    (box_values::RIGHT_WALL, [0.1, 0.6, 0.15]),
                ] {
                    let v = v as f64;
                    points.extend([
                        p(v - 0.06, clear, 0.0),
                        p(v - 0.03, rgb, 0.8),
                        p(v + 0.03, rgb, 0.8),
                        p(v + 0.06, clear, 0.0),
                    ]);
                }
                points
            }
            // Air and ventricles (0) clear, the brain (0.2) a faint haze, the tumours (0.3) red, the scalp (0.45)
            // translucent skin, the skull (1) translucent ivory: every structure shows through the ones before it.
            Builtin::Head => vec![
                p(0.0, clear, 0.0),
                p(0.12, clear, 0.0),
                p(0.2, [0.8, 0.55, 0.5], 0.002),
                p(0.25, [0.8, 0.55, 0.5], 0.002),
                p(0.3, [0.85, 0.2, 0.15], 0.3),
                p(0.35, [0.8, 0.55, 0.5], 0.002),
                p(0.4, [0.95, 0.7, 0.6], 0.01),
                p(0.45, [0.95, 0.7, 0.6], 0.06),
                p(0.55, [0.95, 0.7, 0.6], 0.02),
                p(0.85, [1.0, 0.95, 0.85], 0.1),
                p(1.0, [1.0, 0.95, 0.85], 0.1),
            ],
            // A cold-to-hot map with the mean temperature clear, as usual for plumes.
            Builtin::Convection => vec![
                p(0.0, [0.05, 0.2, 0.8], 0.05),
                p(0.35, [0.2, 0.5, 0.9], 0.01),
                p(0.5, clear, 0.0),
                p(0.65, [0.9, 0.6, 0.1], 0.01),
                p(0.9, [0.9, 0.6, 0.1], 0.02),
                p(1.0, [0.9, 0.15, 0.05], 0.08),
            ],
        };
        RgbaTransferFunction::new(points).unwrap_or_else(|e| panic!("preset transfer function: {e}"))
    }

    /// The default material map points (data units, material) for the spectral modes; `refractive` picks
    /// refracting materials where the scene has them.
    pub fn material_points(self, volume: &Volume, refractive: bool) -> Vec<(f64, Material)> {
        let d = |v: f64| volume.to_data_units(v);
        let m = material;
        match self {
            Builtin::Cube => {
                let blue = if refractive { m("blue-glass") } else { m("blue-tint") };
                vec![(d(0.0), m("air")), (d(0.4), m("air")), (d(0.45), blue)]
            }
            Builtin::RefractiveCube => {
                let glass = if refractive {
                    m("sf11")
                } else {
                    m("blue-tint").diluted("faint-tint", 0.05)
                };
                let g = box_values::GLASS as f64;
                let mut points = vec![(d(0.0), m("air")), (d(0.12), m("air")), (d(g - 0.01), glass.clone())];
                points.push((d(g + 0.01), glass));
                for (v, name) in [
                    (box_values::BACK_WALL, "cc-blue"),
                    (box_values::FLOOR, "cc-white"),
                    (box_values::LEFT_WALL, "cc-red"),
                    (box_values::RIGHT_WALL, "cc-green"),
                ] {
                    let v = v as f64;
                    points.extend([
                        (d(v - 0.006), m("air")),
                        (d(v - 0.004), m(name)),
                        (d(v + 0.004), m(name)),
                        (d(v + 0.006), m("air")),
                    ]);
                }
                points
            }
            // As the transfer function: clear air, a faint brain, blood-red tumours, skin, a translucent skull.
            Builtin::Head => vec![
                (d(0.0), m("air")),
                (d(0.12), m("air")),
                (d(0.2), m("faint-tissue")),
                (d(0.25), m("faint-tissue")),
                (d(0.3), m("tumour")),
                (d(0.35), m("faint-tissue")),
                (d(0.45), m("skin")),
                (d(0.55), m("skin")),
                (d(0.85), m("translucent-bone")),
                (d(1.0), m("translucent-bone")),
            ],
            // Cold water blue, hot water orange-red, the mean clear; dilute pigments keep the volume translucent.
            Builtin::Convection => vec![
                (d(0.0), m("cold-dye")),
                (d(0.4), m("cool-dye")),
                (d(0.5), m("air")),
                (d(0.6), m("warm-dye")),
                (d(0.9), m("warm-dye")),
                (d(1.0), m("hot-dye")),
            ],
        }
    }

    pub fn material_map(
        self,
        volume: &Volume,
        grid: &WavelengthGrid,
        refractive: bool,
    ) -> Result<MaterialMap, MaterialMapError> {
        let points = self.material_points(volume, refractive);
        let refs: Vec<(f64, &Material)> = points.iter().map(|(v, m)| (*v, m)).collect();
        MaterialMap::from_materials(grid, &refs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn extra_materials_validate_and_do_not_shadow_the_library() {
        for m in extra_materials() {
            m.validate().unwrap();
            assert!(by_name(&m.name).is_none(), "{} shadows a library material", m.name);
        }
    }

    #[test]
    fn every_preset_builds_at_small_size() {
        let grid = WavelengthGrid::visible(8).unwrap();
        for b in Builtin::ALL {
            let v = b.generate_small(24).unwrap();
            let _ = b.transfer_function(&v);
            for refractive in [false, true] {
                b.material_map(&v, &grid, refractive).unwrap();
            }
            let _ = b.camera(&v);
            assert_eq!(Builtin::from_name(b.name()), Some(b));
        }
    }

    #[test]
    fn refractive_cube_has_every_part() {
        let v = phantom::refractive_box(64).unwrap();
        let crate::volume::VoxelData::U16(data) = v.data() else {
            panic!("u16 expected")
        };
        let parts = [
            box_values::GLASS,
            box_values::BACK_WALL,
            box_values::FLOOR,
            box_values::LEFT_WALL,
            box_values::RIGHT_WALL,
        ];
        for value in parts {
            let code = (value * 65535.0).round() as u16;
            assert!(
                data.iter().filter(|&&x| x == code).count() > 100,
                "value {value} is missing"
            );
        }
    }
}
