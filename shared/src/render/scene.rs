//! A validated scene: everything a renderer needs, with the tables of its mode baked once from the optical model.
//! Raw parameters become a [`Scene`] through [`SceneBuilder`]; no renderer ever sees unvalidated input. The GPU
//! renderer uploads exactly these tables, so the CPU and GPU images come from one source of truth.

use std::sync::Arc;

use glam::Vec3;

use super::background::{BackgroundImage, BackgroundPlane, SpectralBackground};
use super::empty_space::{entry_span, EmptySpaceGrid};
use super::shading::{ShadeAt, Shading, ShadingError};
use super::surface::{Isosurface, RenderStyle, Surfaces, MAX_ISOSURFACES};
use crate::camera::Camera;
use crate::color::Rgb;
use crate::material::map::MaterialMap;
use crate::optics::km::KmComposition;
use crate::optics::km_segments::{KmSegmentTable, SEGMENT_ENTRIES};
use crate::optics::km_table::{KmTable, KsTable};
use crate::spectrum::{WavelengthGrid, MAX_BANDS};
use crate::transfer::preintegration::PreIntegrationTable;
use crate::transfer::RgbaTransferFunction;
use crate::volume::gradient::{gradient_at, GradientOperator, GradientVolume};
use crate::volume::{brick_min_max, MinMaxGrid, Texel, Texels, Volume};

/// Entries of the pre-integration table per axis.
pub const PREINTEGRATION_ENTRIES: usize = 256;
/// Entries of the Kubelka-Munk and index tables for 8-bit and 16-bit volumes.
pub const KM_ENTRIES_U8: usize = 256;
pub const KM_ENTRIES_U16: usize = 1024;
/// Voxels per side of an empty-space brick.
pub const BRICK_SIZE: u32 = 8;
/// Default cap on the samples of one ray (all path segments together).
pub const DEFAULT_MAX_STEPS: u32 = 4096;

/// Where gradients come from.
#[derive(Debug, Clone)]
pub enum Gradients {
    /// Central differences of trilinear samples at each sample point.
    OnTheFly(GradientOperator),
    /// A precomputed gradient volume (Sobel or central differences, optionally smoothed), trilinearly sampled.
    Precomputed(Arc<GradientVolume>),
    /// `OnTheFly(CentralDifference)`, read from a volume of per-voxel central differences
    /// ([`GradientVolume::central_differences`]): the same gradients up to rounding, from one fetch of 8 texels
    /// instead of 32 (the CPU renderer's choice where memory allows; a GPU computes them on the fly).
    CentralPacked(Arc<GradientVolume>),
}

/// How a GPU renderer filters the volume's scalar samples. The CPU renderer always filters exactly: `Hardware` is a
/// speed choice of the GPU path, with its error against `Exact` measured in docs/benchmarks.md.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Filtering {
    /// Trilinear by hand: eight texel loads weighted in f32, the CPU reference's arithmetic.
    #[default]
    Exact,
    /// The GPU's linear sampler: one fetch, with weights at the hardware's sub-texel precision (8 bits on most
    /// GPUs and on lavapipe). Stored gradients (precomputed or packed) are filtered by it too, from their steps as
    /// f16 (`GradientVolume::filterable_f16_texels`); gradients on the fly are still computed from samples. In RGBA
    /// the pre-integration table is looked up through the sampler too (one fetch for four), where the adapter
    /// filters 32-bit float textures (lavapipe does, with f32 weights). Where a
    /// scene refracts, samples are filtered exactly anyway: a sample a hair off moves an interface, and with it the
    /// rest of the path.
    Hardware,
}

/// Tables of the RGBA mode.
#[derive(Debug, Clone)]
pub struct RgbaTables {
    pub preintegration: Arc<PreIntegrationTable>,
    pub background: Arc<BackgroundImage>,
}

/// How the Kubelka-Munk modes turn a ray segment into a layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KmSampling {
    /// The segment between the values at its two ends, integrated over the material map by sub-layers
    /// ([`KmSegmentTable`]): thin shells of material between samples are not missed, so no rings.
    #[default]
    Preintegrated,
    /// One homogeneous layer with the material at the segment's midpoint (the paper's).
    Point,
}

/// Tables of the Kubelka-Munk mode.
#[derive(Debug, Clone)]
pub struct SpectralTables {
    pub grid: Arc<WavelengthGrid>,
    /// R and T of one layer of the scene's step length, per scalar entry and band.
    pub km: Arc<KmTable>,
    /// Mixed K, S (1/mm) and index per scalar entry and band: partial segments at the volume's faces, and the
    /// index of refraction of the refractive mode.
    pub ks: Arc<KsTable>,
    /// Pre-integrated segments of the scene's step (spectral mode with [`KmSampling::Preintegrated`]).
    pub segments: Option<Arc<KmSegmentTable>>,
    /// What the straight-ray spectral march uses (the refractive march always samples points).
    pub sampling: KmSampling,
    pub composition: KmComposition,
    pub background: Arc<SpectralBackground>,
    /// Per band: linear sRGB of a unit reflectance in that band under D65 (white -> (1,1,1)).
    pub rgb_weights: Vec<Rgb>,
    /// Per band: the light's spectrum relative to D65, in [0, 1] (all 1: white light); it scales the direct
    /// light (`render::shading`).
    pub light: Vec<f32>,
}

impl SpectralTables {
    /// Linear sRGB of a reflectance spectrum given band by band.
    pub fn to_rgb(&self, reflectance: impl Iterator<Item = f32>) -> Rgb {
        self.rgb_weights
            .iter()
            .zip(reflectance)
            .fold(Rgb::BLACK, |acc, (w, r)| acc + *w * r as f64)
    }
}

/// Tables of the refractive mode: the spectral ones, whose [`SpectralTables::ks`] holds the index of refraction.
#[derive(Debug, Clone)]
pub struct RefractiveTables {
    pub spectral: SpectralTables,
}

/// The tables of the scene's mode.
#[derive(Debug, Clone)]
pub enum ModeTables {
    Rgba(RgbaTables),
    Spectral(SpectralTables),
    Refractive(RefractiveTables),
}

/// A scene ready to render.
#[derive(Debug, Clone)]
pub struct Scene {
    pub volume: Arc<Volume>,
    pub camera: Camera,
    pub width: u32,
    pub height: u32,
    /// Segment length in mm.
    pub step_mm: f32,
    pub max_steps: u32,
    pub max_reflections: u32,
    /// Dispersed bands share the samples of their group's middle band while every band's own sample point lies
    /// within this distance (mm) of it; see [`SceneBuilder::dispersion_tolerance`].
    pub share_radius_mm: f32,
    pub shading: Option<Shading>,
    /// Unit world-space direction toward the light for this camera; `None`: the headlight (each ray's own).
    pub light_dir: Option<Vec3>,
    pub style: RenderStyle,
    /// The isosurfaces (empty in the volume style).
    pub surfaces: Arc<Surfaces>,
    pub gradients: Gradients,
    /// GPU renderers only; see [`Filtering`].
    pub filtering: Filtering,
    pub empty_space: Arc<EmptySpaceGrid>,
    pub background_plane: BackgroundPlane,
    pub mode: ModeTables,
}

impl Scene {
    /// Where volume segments are lit, as the fraction of their length from the front end
    /// ([`crate::render::shading::ShadeAt`]; the midpoint without shading).
    #[inline]
    pub fn shade_at_fraction(&self) -> f32 {
        self.shading.map_or(0.5, |s| s.at.fraction())
    }

    /// Shaded, with volume segments lit at their sample points ([`ShadeAt::SamplePoints`]).
    #[inline]
    pub fn shades_at_sample_points(&self) -> bool {
        self.shading.is_some_and(|s| s.at == ShadeAt::SamplePoints)
    }

    /// The same scene seen by another camera at another size: tables, volume and caches are shared, so an
    /// orbiting viewer pays for table baking (and GPU uploads) once, not per frame.
    pub fn reframed(&self, camera: Camera, width: u32, height: u32) -> Result<Scene, SceneError> {
        if width == 0 || height == 0 || width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE {
            return Err(SceneError::Size {
                width,
                height,
                max: MAX_IMAGE_SIDE,
            });
        }
        let mut scene = self.clone();
        scene.background_plane = BackgroundPlane::new(&camera, width, height, self.volume.bounds());
        scene.light_dir = self.shading.and_then(|s| s.light_direction(&camera));
        scene.camera = camera;
        scene.width = width;
        scene.height = height;
        Ok(scene)
    }

    /// Number of segments between the box entry `t0` and exit `t1`.
    #[inline]
    pub fn segments(&self, t0: f32, t1: f32) -> u32 {
        self.segments_of(t0, t1, self.step_mm)
    }

    /// [`Scene::segments`] for segments of `dt` mm (shadow rays march coarser).
    #[inline]
    pub fn segments_of(&self, t0: f32, t1: f32, dt: f32) -> u32 {
        let n = ((t1 - t0) / dt).ceil();
        if n.is_finite() && n > 0.0 {
            (n as u32).min(self.max_steps)
        } else {
            0
        }
    }

    /// Length (mm) of the last of `segments` segments between `t0` and `t1`: what is left of the ray inside the
    /// box, in (0, step]; exactly `step_mm` when that is within 1e-4 of a step, or when `max_steps` cut the ray.
    #[inline]
    pub fn last_segment_mm(&self, t0: f32, t1: f32, segments: u32) -> f32 {
        self.last_segment_of(t0, t1, segments, self.step_mm)
    }

    /// [`Scene::last_segment_mm`] for segments of `dt` mm.
    #[inline]
    pub fn last_segment_of(&self, t0: f32, t1: f32, segments: u32, dt: f32) -> f32 {
        if segments == 0 {
            return dt;
        }
        let len = (t1 - t0) - (segments - 1) as f32 * dt;
        if !len.is_finite() || len >= dt * (1.0 - PARTIAL_SEGMENT_TOLERANCE) {
            dt
        } else {
            len.max(0.0)
        }
    }

    /// Gradient (normalised value per mm) at texture coordinate `p`.
    #[inline]
    pub fn gradient(&self, p: Vec3) -> Vec3 {
        match &self.gradients {
            Gradients::OnTheFly(op) => gradient_at(&self.volume, p, *op),
            Gradients::Precomputed(g) => g.sample(p),
            Gradients::CentralPacked(g) => g.sample(p) * g.face_attenuation(p),
        }
    }

    /// [`Scene::gradient`], reading the scalar field through `texels`, which must be this scene's volume's.
    #[inline(always)]
    pub fn gradient_in<T: Texel>(&self, texels: Texels<'_, T>, p: Vec3) -> Vec3 {
        match &self.gradients {
            // What `gradient_at` computes, without matching the voxel type again.
            Gradients::OnTheFly(GradientOperator::CentralDifference) => {
                Vec3::from_array(texels.central_differences(p)) / (2.0 * Vec3::from_array(self.volume.spacing()))
            }
            _ => self.gradient(p),
        }
    }

    pub fn grid(&self) -> Option<&WavelengthGrid> {
        self.spectral_tables().map(|t| &*t.grid)
    }

    /// The Kubelka-Munk tables of either spectral mode.
    /// Whether rays follow bent paths (a refractive scene whose materials bend light; one whose index is 1
    /// everywhere is built as the spectral mode's).
    pub fn is_refractive(&self) -> bool {
        matches!(self.mode, ModeTables::Refractive(_))
    }

    pub fn spectral_tables(&self) -> Option<&SpectralTables> {
        match &self.mode {
            ModeTables::Rgba(_) => None,
            ModeTables::Spectral(t) => Some(t),
            ModeTables::Refractive(t) => Some(&t.spectral),
        }
    }
}

/// The three modes of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RenderMode {
    /// RGBA with a pre-integrated transfer function.
    Rgba,
    /// Kubelka-Munk, all bands along one straight ray.
    Spectral,
    /// Kubelka-Munk with refraction, dispersion and total internal reflection.
    SpectralRefractive,
}

impl Classification {
    pub fn mode(&self) -> RenderMode {
        match self {
            Classification::Rgba(_) => RenderMode::Rgba,
            Classification::Spectral { .. } => RenderMode::Spectral,
            Classification::Refractive { .. } => RenderMode::SpectralRefractive,
        }
    }
}

/// What classifies the volume.
#[derive(Debug, Clone)]
pub enum Classification {
    Rgba(RgbaTransferFunction),
    Spectral {
        map: MaterialMap,
        grid: Arc<WavelengthGrid>,
    },
    Refractive {
        map: MaterialMap,
        grid: Arc<WavelengthGrid>,
    },
}

/// Errors turning parameters into a scene; each names the parameter.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SceneError {
    #[error("width and height must be between 1 and {max}, got {width}x{height}")]
    Size { width: u32, height: u32, max: u32 },
    #[error("step must be finite and > 0 (in units of the smallest voxel spacing), got {0}")]
    Step(f32),
    #[error("step is so small that a ray would need more than {max} steps; got step {step}")]
    TooManySteps { step: f32, max: u32 },
    #[error("bands: the material map has {map} bands but the wavelength grid has {grid}")]
    Bands { map: usize, grid: usize },
    #[error("dispersion_tolerance must be finite and in 0..={MAX_DISPERSION_TOLERANCE} (voxels), got {0}")]
    DispersionTolerance(f32),
    #[error("bands must be at most {MAX_BANDS}")]
    TooManyBands,
    #[error("materials: {0}")]
    Materials(String),
    #[error("transfer_function: {0}")]
    TransferFunction(String),
    #[error("volume: {0}")]
    Volume(String),
    #[error(transparent)]
    Shading(#[from] ShadingError),
    #[error("isosurfaces: {0}")]
    Isosurfaces(String),
    #[error("style: {0}")]
    Style(String),
}

/// A last segment within this fraction of a step counts as a full step.
pub const PARTIAL_SEGMENT_TOLERANCE: f32 = 1e-4;

/// Largest dispersion tolerance, in voxels: beyond a few voxels the colour fringes dispersion makes are gone anyway.
pub const MAX_DISPERSION_TOLERANCE: f32 = 16.0;

/// Largest image side accepted by the builder (the service sets its own, lower limit on pixels).
pub const MAX_IMAGE_SIDE: u32 = 8192;

/// Builds a [`Scene`] from validated parts; caches that belong to a dataset (min/max grid, gradient volume) can be
/// passed in so they are not rebuilt per frame.
#[derive(Debug, Clone)]
pub struct SceneBuilder {
    pub volume: Arc<Volume>,
    pub camera: Camera,
    pub width: u32,
    pub height: u32,
    /// In units of the smallest voxel spacing.
    pub step: f32,
    pub max_steps: u32,
    pub max_reflections: u32,
    /// How far, in voxels (of the smallest spacing), a dispersed band's sample point may lie from the point where it
    /// is sampled. Every band follows its own path (directions, reflections, background), but neighbouring bands
    /// share the volume samples of their middle band while their own points are within this radius of it, so a
    /// packet of bands costs about one path until it spreads. 0 (the default) is the exact model, where every band
    /// that disperses is sampled on its own path.
    pub dispersion_tolerance: f32,
    pub shading: Option<Shading>,
    pub gradients: Gradients,
    pub background: Arc<BackgroundImage>,
    pub empty_space_skipping: bool,
    pub min_max: Option<Arc<MinMaxGrid>>,
    /// Layers of the spectral mode: pre-integrated (default) or point-sampled.
    pub km_sampling: KmSampling,
    /// Exact two-sided composition (default) or the paper's eq. (1).
    pub km_composition: KmComposition,
    /// GPU renderers only: exact (default) or hardware filtering of scalar samples.
    pub filtering: Filtering,
    pub style: RenderStyle,
    /// The isosurfaces of the `isosurface` and `mixed` styles (at most [`MAX_ISOSURFACES`]).
    pub isosurfaces: Vec<Isosurface>,
    /// KM modes: the light's spectrum per band relative to D65, in [0, 1]; `None`: the light colour's reflectance
    /// spectrum (all 1 for white).
    pub light_spectrum: Option<Vec<f32>>,
}

impl SceneBuilder {
    pub fn new(volume: Arc<Volume>, camera: Camera, width: u32, height: u32) -> Self {
        Self {
            volume,
            camera,
            width,
            height,
            step: 0.5,
            max_steps: DEFAULT_MAX_STEPS,
            max_reflections: crate::optics::refraction::DEFAULT_MAX_REFLECTIONS,
            dispersion_tolerance: 0.0,
            shading: Some(Shading::default()),
            gradients: Gradients::OnTheFly(GradientOperator::CentralDifference),
            background: Arc::new(BackgroundImage::solid(Rgb::WHITE)),
            empty_space_skipping: true,
            min_max: None,
            km_sampling: KmSampling::default(),
            km_composition: KmComposition::default(),
            filtering: Filtering::default(),
            style: RenderStyle::default(),
            isosurfaces: Vec::new(),
            light_spectrum: None,
        }
    }

    pub fn build(self, classification: &Classification) -> Result<Scene, SceneError> {
        if self.width == 0 || self.height == 0 || self.width > MAX_IMAGE_SIDE || self.height > MAX_IMAGE_SIDE {
            return Err(SceneError::Size {
                width: self.width,
                height: self.height,
                max: MAX_IMAGE_SIDE,
            });
        }
        if !(self.step.is_finite() && self.step > 0.0) {
            return Err(SceneError::Step(self.step));
        }
        if !(self.dispersion_tolerance.is_finite()
            && (0.0..=MAX_DISPERSION_TOLERANCE).contains(&self.dispersion_tolerance))
        {
            return Err(SceneError::DispersionTolerance(self.dispersion_tolerance));
        }
        // A refractive scene whose materials all have the air's index bends no ray: it is the spectral mode's
        // straight march with its sampling (pre-integrated by default, no sampling rings), not point samples along
        // paths that stay straight.
        let straight;
        let classification = match classification {
            Classification::Refractive { map, grid } if !map.bends_light() => {
                straight = Classification::Spectral {
                    map: map.clone(),
                    grid: grid.clone(),
                };
                &straight
            }
            c => c,
        };
        let shading = self.shading.map(Shading::validated).transpose()?;
        let refracts = matches!(classification, Classification::Refractive { .. });
        if refracts && shading.is_some_and(|s| s.at == ShadeAt::SamplePoints) {
            return Err(SceneError::Shading(ShadingError::ShadeAtRefracted));
        }
        let volume = self.volume;
        let surfaces = bake_surfaces(&self.isosurfaces, self.style, &volume, classification)?;
        if shading.is_some_and(|s| s.shadows) && !self.style.has_surfaces() {
            return Err(SceneError::Style(
                "shadows need the isosurface or mixed style (shadow rays start at surfaces)".into(),
            ));
        }
        let has_volume = self.style.has_volume();
        let step_mm = self.step * volume.min_spacing();
        let (lo, hi) = volume.bounds();
        let diagonal = (hi - lo).length();
        let share_radius_mm = self.dispersion_tolerance * volume.min_spacing();
        if diagonal / step_mm > self.max_steps as f32 {
            return Err(SceneError::TooManySteps {
                step: self.step,
                max: self.max_steps,
            });
        }
        let entries = match volume.data() {
            crate::volume::VoxelData::U8(_) => KM_ENTRIES_U8,
            crate::volume::VoxelData::U16(_) => KM_ENTRIES_U16,
        };
        let to_data = |v: f64| volume.to_data_units(v);
        let min_max = match (&self.min_max, self.empty_space_skipping) {
            (Some(m), true) => Some(m.clone()),
            (None, true) => Some(Arc::new(
                brick_min_max(&volume, BRICK_SIZE).map_err(|e| SceneError::Volume(e.to_string()))?,
            )),
            (_, false) => None,
        };
        let (mode, empty_space) = match classification {
            Classification::Rgba(tf) => {
                let table = PreIntegrationTable::build(tf, to_data, PREINTEGRATION_ENTRIES, self.step as f64)
                    .map_err(|e| SceneError::TransferFunction(e.to_string()))?;
                let empty = match &min_max {
                    Some(m) => EmptySpaceGrid::classify(m, volume.dims(), |lo, hi| {
                        let (a, b) = entry_span(lo, hi, table.size);
                        (!has_volume || table.is_transparent(a, b)) && !surfaces.any_in(lo, hi)
                    }),
                    None => EmptySpaceGrid::none(&volume),
                };
                let tables = RgbaTables {
                    preintegration: Arc::new(table),
                    background: self.background.clone(),
                };
                (ModeTables::Rgba(tables), empty)
            }
            Classification::Spectral { map, grid } | Classification::Refractive { map, grid } => {
                if map.bands() != grid.len() {
                    return Err(SceneError::Bands {
                        map: map.bands(),
                        grid: grid.len(),
                    });
                }
                let km = KmTable::build(map, to_data, entries, step_mm as f64)
                    .map_err(|e| SceneError::Materials(e.to_string()))?;
                let ks = KsTable::build(map, to_data, entries).map_err(|e| SceneError::Materials(e.to_string()))?;
                let refractive = matches!(classification, Classification::Refractive { .. });
                let sampling = if refractive {
                    KmSampling::Point
                } else {
                    self.km_sampling
                };
                let segments = match sampling {
                    KmSampling::Preintegrated => Some(Arc::new(
                        KmSegmentTable::build(map, to_data, SEGMENT_ENTRIES, step_mm as f64)
                            .map_err(|e| SceneError::Materials(e.to_string()))?,
                    )),
                    KmSampling::Point => None,
                };
                // A brick is empty when every sample in it is exactly clear in the tables the march reads: the
                // layer (or segment) table, and K and S for a partial segment at a face; in the refractive mode its
                // index must be that of air too, since clear but refracting media must not be skipped.
                let clear = |lo: f32, hi: f32| {
                    let (a, b) = entry_span(lo, hi, entries);
                    let layers_clear = match &segments {
                        Some(seg) => {
                            let (sa, sb) = entry_span(lo, hi, seg.entries);
                            seg.is_transparent(sa, sb)
                        }
                        None => km.is_transparent(a, b),
                    };
                    // A refracting medium bends paths in every style, so its bricks are never empty.
                    let volume_clear = layers_clear && ks.is_clear(a, b);
                    let bends_nothing = !refractive || ks.is_air_index(a, b);
                    (!has_volume || volume_clear) && bends_nothing && !surfaces.any_in(lo, hi)
                };
                let empty = match &min_max {
                    Some(m) => EmptySpaceGrid::classify(m, volume.dims(), clear),
                    None => EmptySpaceGrid::none(&volume),
                };
                let spectral = SpectralTables {
                    grid: grid.clone(),
                    background: Arc::new(self.background.to_spectral(grid)),
                    rgb_weights: grid.rgb_weights(),
                    light: light_spectrum(self.light_spectrum.as_deref(), shading.as_ref(), grid)?,
                    km: Arc::new(km),
                    ks: Arc::new(ks),
                    segments,
                    sampling,
                    composition: self.km_composition,
                };
                if refractive {
                    (ModeTables::Refractive(RefractiveTables { spectral }), empty)
                } else {
                    (ModeTables::Spectral(spectral), empty)
                }
            }
        };
        let background_plane = BackgroundPlane::new(&self.camera, self.width, self.height, volume.bounds());
        Ok(Scene {
            volume,
            camera: self.camera,
            width: self.width,
            height: self.height,
            step_mm,
            max_steps: self.max_steps,
            max_reflections: self.max_reflections,
            share_radius_mm,
            shading,
            light_dir: shading.and_then(|s| s.light_direction(&self.camera)),
            style: self.style,
            surfaces: Arc::new(surfaces),
            gradients: self.gradients,
            filtering: self.filtering,
            empty_space: Arc::new(empty_space),
            background_plane,
            mode,
        })
    }
}

/// The light's spectrum per band relative to D65: the one given (checked), or the light colour's reflectance
/// spectrum (exactly 1 in every band for white light).
fn light_spectrum(
    given: Option<&[f32]>,
    shading: Option<&Shading>,
    grid: &WavelengthGrid,
) -> Result<Vec<f32>, SceneError> {
    if let Some(l) = given {
        if l.len() != grid.len() {
            return Err(SceneError::Shading(ShadingError::Spectrum(format!(
                "has {} values but the wavelength grid has {} bands",
                l.len(),
                grid.len()
            ))));
        }
        if let Some(bad) = l.iter().find(|v| !(v.is_finite() && (0.0..=1.0).contains(*v))) {
            return Err(SceneError::Shading(ShadingError::Spectrum(format!(
                "values must be finite and in 0..=1, got {bad}"
            ))));
        }
        return Ok(l.to_vec());
    }
    let colour = shading.map_or([1.0; 3], |s| s.light_colour);
    if colour == [1.0; 3] {
        return Ok(vec![1.0; grid.len()]);
    }
    Ok(reflectance_of(
        Rgb::new(colour[0] as f64, colour[1] as f64, colour[2] as f64),
        grid,
    ))
}

/// A bounded reflectance spectrum of a linear sRGB colour on `grid` (Jakob-Hanika, as backgrounds and derived
/// materials use).
fn reflectance_of(colour: Rgb, grid: &WavelengthGrid) -> Vec<f32> {
    use crate::color::rgb_to_spectrum::{JakobHanika, RgbToSpectrum};
    let spectrum = JakobHanika::new(grid).reflectance(Rgb::new(
        colour.r.clamp(0.0, 1.0),
        colour.g.clamp(0.0, 1.0),
        colour.b.clamp(0.0, 1.0),
    ));
    spectrum.values().iter().map(|&v| v.clamp(0.0, 1.0) as f32).collect()
}

/// Checks the isosurfaces against the style and bakes them for the volume and the classification's mode.
fn bake_surfaces(
    isosurfaces: &[Isosurface],
    style: RenderStyle,
    volume: &Volume,
    classification: &Classification,
) -> Result<Surfaces, SceneError> {
    if !style.has_surfaces() {
        return Ok(Surfaces::default());
    }
    if isosurfaces.is_empty() {
        return Err(SceneError::Isosurfaces(format!(
            "the {} style needs at least one isosurface",
            if style == RenderStyle::Mixed {
                "mixed"
            } else {
                "isosurface"
            }
        )));
    }
    if isosurfaces.len() > MAX_ISOSURFACES {
        return Err(SceneError::Isosurfaces(format!(
            "at most {MAX_ISOSURFACES}, got {}",
            isosurfaces.len()
        )));
    }
    let grid = match classification {
        Classification::Rgba(_) => None,
        Classification::Spectral { grid, .. } | Classification::Refractive { grid, .. } => Some(grid),
    };
    let mut out = Surfaces::default();
    for (i, iso) in isosurfaces.iter().enumerate() {
        if !iso.value.is_finite() {
            return Err(SceneError::Isosurfaces(format!("[{i}].value must be finite")));
        }
        if !(iso.opacity.is_finite() && (0.0..=1.0).contains(&iso.opacity)) {
            return Err(SceneError::Isosurfaces(format!(
                "[{i}].opacity must be finite and in 0..=1, got {}",
                iso.opacity
            )));
        }
        let c = iso.colour;
        if ![c.r, c.g, c.b].iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v)) {
            return Err(SceneError::Isosurfaces(format!(
                "[{i}].color must be finite and in 0..=1 per channel"
            )));
        }
        out.values.push(volume.to_normalised(iso.value) as f32);
        out.opacity.push(iso.opacity);
        out.colour.push([c.r as f32, c.g as f32, c.b as f32]);
        if let Some(grid) = grid {
            let r = match &iso.material {
                Some(m) => {
                    let samples = m.on_grid(grid);
                    samples
                        .k
                        .values()
                        .iter()
                        .zip(samples.s.values())
                        .map(|(&k, &s)| crate::optics::km::r_infinity(k, s) as f32)
                        .collect()
                }
                None => reflectance_of(c, grid),
            };
            out.reflectance.push(r);
        }
    }
    Ok(out)
}
