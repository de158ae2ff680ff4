//! Validated job -> `shared::render::Scene`: the one place where request parameters become the optical model. Both
//! render backends build their scenes here, so the GPU and the CPU reference always render the same scene.
//!
//! Per-dataset work (the `shared` volume, its min/max bricks, gradient volumes) is cached, keyed by the dataset id
//! and the identity of its voxel buffer, so it is built once per dataset and not per frame.

use std::collections::VecDeque;
use std::sync::Arc;

use glam::Vec3;
use spectravol_shared::camera::{Camera, Projection};
use spectravol_shared::color::Rgb;
use spectravol_shared::material::map::{MaterialMap, MaterialPoint as MapPoint};
use spectravol_shared::material::{IndexOfRefraction, MaterialSamples};
use spectravol_shared::render::background::{BackgroundImage, BackgroundPattern as SharedPattern};
use spectravol_shared::render::scene::{Gradients, BRICK_SIZE};
use spectravol_shared::render::shading::{LightDirection, Shading};
use spectravol_shared::render::surface::Isosurface;
use spectravol_shared::render::{Classification, Scene, SceneBuilder};
use spectravol_shared::spectrum::{SampledSpectrum, WavelengthGrid};
use spectravol_shared::transfer::{RgbaTransferFunction, TransferPoint};
use spectravol_shared::volume::gradient::{GradientOperator, GradientVolume, Smoothing};
use spectravol_shared::volume::{brick_min_max, MinMaxGrid, Volume};

use crate::service::backend::{RenderFailure, RenderFailureKind};
use crate::service::datasets::DatasetHandle;
use crate::service::job::RenderJob;
use crate::service::materials::OpticsLibrary;
use crate::service::request::{
    Background, BackgroundPattern, CameraSpec, GradientMethod, IorModel, IorSpec, LightSpace, LightingSpec,
    MaterialRef, RenderMode,
};

/// Datasets whose derived data is kept.
const CACHED_DATASETS: usize = 4;
/// Scenes (their tables) kept for reuse while only the camera or the image size changes.
const CACHED_SCENES: usize = 4;

struct DatasetEntry {
    id: String,
    /// Identity of the store's voxel buffer: a regenerated or replaced dataset gets a new one.
    voxels: usize,
    volume: Arc<Volume>,
    min_max: Arc<MinMaxGrid>,
    /// By operator and smoothing: the smoothed ones of `precomputed_gradients`, the unsmoothed central differences
    /// of [`SceneFactory::with_packed_central_differences`].
    gradients: Vec<((GradientOperator, Smoothing), Arc<GradientVolume>)>,
}

/// Builds scenes from jobs, caching per-dataset data. Owned by one backend on the render worker thread.
pub struct SceneFactory {
    library: Arc<OpticsLibrary>,
    datasets: VecDeque<DatasetEntry>,
    grids: Vec<Arc<WavelengthGrid>>,
    /// The last few scenes and what they were built from, apart from camera and size, most recent at the back:
    /// consecutive frames of an orbiting viewer differ only there and reuse the tables, also when a viewer's
    /// previews (twice the step) and full frames alternate.
    recent: VecDeque<(String, Scene)>,
    /// Bytes of precomputed gradient volumes (8 per voxel) kept at most, over every cached dataset: the memory
    /// budget (`--memory-budget-mib`), applied to this derived data on its own.
    derived_budget: u64,
    /// Whether on-the-fly central differences are read from packed per-voxel differences where the budget allows.
    pack_central_differences: bool,
}

/// Bytes of a precomputed gradient volume: four 16-bit lanes per voxel.
pub const GRADIENT_BYTES_PER_VOXEL: u64 = 8;

fn gradient_bytes(g: &GradientVolume) -> u64 {
    g.texels().len() as u64 * GRADIENT_BYTES_PER_VOXEL
}

fn invalid(message: impl Into<String>) -> RenderFailure {
    RenderFailure::new(RenderFailureKind::Unsupported, message)
}

impl SceneFactory {
    pub fn new(library: Arc<OpticsLibrary>) -> Self {
        Self {
            library,
            datasets: VecDeque::new(),
            grids: Vec::new(),
            recent: VecDeque::new(),
            derived_budget: u64::MAX,
            pack_central_differences: false,
        }
    }

    /// Serves on-the-fly central differences (the default gradients) from a volume of each voxel's central
    /// difference packed with its value ([`Gradients::CentralPacked`]: the same gradients up to rounding, one fetch
    /// of 8 texels per sample instead of 32), built on a dataset's first such frame and kept under the derived
    /// budget; where it does not fit, the frame computes them on the fly. The CPU and GPU backends both serve
    /// them so (a GPU uploads them as its gradient texture: 8 texel loads instead of 32). Not where light refracts: a path that bends and reflects many times
    /// amplifies the last bit of its normals, so those frames keep the gradients their reference images were made
    /// with (their cost is the paths', not the gradients').
    pub fn with_packed_central_differences(mut self) -> Self {
        self.pack_central_differences = true;
        self
    }

    /// Keeps at most `bytes` of precomputed gradients; a dataset whose gradients alone take more is refused.
    pub fn with_derived_budget(mut self, bytes: u64) -> Self {
        self.derived_budget = bytes;
        self
    }

    /// Bytes of derived data held (precomputed gradient volumes).
    pub fn derived_bytes(&self) -> u64 {
        self.datasets
            .iter()
            .flat_map(|e| e.gradients.iter())
            .map(|(_, g)| gradient_bytes(g))
            .sum()
    }

    /// Makes room for `bytes` of gradients of the dataset at the back (the current one): drops other datasets'
    /// gradients, least recently used first, then this one's other operator. Scenes built with them keep theirs
    /// alive until they leave the scene cache, which is cleared of them too.
    fn make_room_for_gradients(&mut self, bytes: u64) -> Result<(), RenderFailure> {
        if bytes > self.derived_budget {
            return Err(invalid(format!(
                "precomputed gradients of this dataset take {bytes} bytes, more than the memory budget of {} bytes \
                 (--memory-budget-mib); render with precomputed_gradients false",
                self.derived_budget
            )));
        }
        let mut dropped = Vec::new();
        let last = self.datasets.len().saturating_sub(1);
        for i in 0..=last {
            while self.derived_bytes() + bytes > self.derived_budget {
                let Some(e) = self.datasets.get_mut(i) else { break };
                if e.gradients.pop().is_none() {
                    break;
                }
                dropped.push(e.id.clone());
            }
        }
        if !dropped.is_empty() {
            self.recent
                .retain(|(key, _)| !dropped.iter().any(|id| key.starts_with(&format!("{id}@"))));
        }
        Ok(())
    }

    /// `cached`, or the gradient volume `make` builds (`bytes` of it) for the dataset at the back under `key`, once
    /// [`SceneFactory::make_room_for_gradients`] has made room for it (its error where it alone is over the budget).
    fn derived_gradients(
        &mut self,
        cached: Option<Arc<GradientVolume>>,
        key: (GradientOperator, Smoothing),
        bytes: u64,
        make: impl FnOnce() -> GradientVolume,
    ) -> Result<Arc<GradientVolume>, RenderFailure> {
        if let Some(g) = cached {
            return Ok(g);
        }
        self.make_room_for_gradients(bytes)?;
        let g = Arc::new(make());
        if let Some(entry) = self.datasets.back_mut() {
            entry.gradients.push((key, g.clone()));
        }
        Ok(g)
    }

    /// Drops everything cached for the datasets `ids` (deleted or evicted from the store), so their voxels and
    /// derived data are freed now rather than when newer datasets push them out.
    pub fn forget(&mut self, ids: &[String]) {
        self.datasets.retain(|e| !ids.contains(&e.id));
        self.recent
            .retain(|(key, _)| !ids.iter().any(|id| key.starts_with(&format!("{id}@"))));
    }

    /// The `shared` volume of a dataset (cached).
    pub fn volume(&mut self, dataset: &DatasetHandle) -> Result<Arc<Volume>, RenderFailure> {
        Ok(self.entry(dataset)?.volume.clone())
    }

    fn entry(&mut self, dataset: &DatasetHandle) -> Result<&mut DatasetEntry, RenderFailure> {
        let key = Arc::as_ptr(&dataset.voxels) as usize;
        if let Some(pos) = self
            .datasets
            .iter()
            .position(|e| e.id == dataset.meta.id && e.voxels == key)
        {
            // Most recently used at the back.
            if let Some(e) = self.datasets.remove(pos) {
                self.datasets.push_back(e);
            }
        } else {
            self.datasets.retain(|e| e.id != dataset.meta.id);
            let data = dataset.voxels.clone();
            let [lo, hi] = dataset.meta.value_range;
            let volume = Volume::new(dataset.meta.dims, dataset.meta.spacing, data, (lo, hi))
                .map_err(|e| invalid(format!("dataset {}: {e}", dataset.meta.id)))?;
            let min_max = brick_min_max(&volume, BRICK_SIZE).map_err(|e| invalid(e.to_string()))?;
            if self.datasets.len() >= CACHED_DATASETS {
                self.datasets.pop_front();
            }
            self.datasets.push_back(DatasetEntry {
                id: dataset.meta.id.clone(),
                voxels: key,
                volume: Arc::new(volume),
                min_max: Arc::new(min_max),
                gradients: Vec::new(),
            });
        }
        self.datasets
            .back_mut()
            .ok_or_else(|| invalid("dataset cache is empty"))
    }

    fn grid(&mut self, bands: usize) -> Result<Arc<WavelengthGrid>, RenderFailure> {
        if let Some(g) = self.grids.iter().find(|g| g.len() == bands) {
            return Ok(g.clone());
        }
        let g = Arc::new(WavelengthGrid::visible(bands).map_err(|e| invalid(format!("bands: {e}")))?);
        self.grids.push(g.clone());
        Ok(g)
    }

    /// The scene of `job` on `dataset`.
    pub fn build(&mut self, job: &RenderJob, dataset: &DatasetHandle) -> Result<Scene, RenderFailure> {
        let key = format!(
            "{}@{:x} {:?} {} {} {} {:?} {} {:?} {:?} {:?} {} {} {:?} {:?} {} {:?} {:?} {:?}",
            dataset.meta.id,
            Arc::as_ptr(&dataset.voxels) as usize,
            job.mode,
            job.step,
            job.bands,
            job.shading,
            job.gradient,
            job.precomputed_gradients,
            job.transfer_function,
            job.materials,
            job.background,
            job.max_reflections,
            job.dispersion_tolerance,
            job.km_sampling,
            job.km_composition,
            job.max_steps,
            job.style,
            job.isosurfaces,
            job.lighting,
        );
        if let Some(pos) = self.recent.iter().position(|(k, _)| *k == key) {
            if let Some(hit) = self.recent.remove(pos) {
                let camera = camera(&job.camera, job.fov_deg, job.orthographic, &hit.1.volume)?;
                let scene = hit
                    .1
                    .reframed(camera, job.width, job.height)
                    .map(|mut s| {
                        // Not in the key: it changes no table, only how the GPU samples.
                        s.filtering = job.filtering;
                        s
                    })
                    .map_err(|e| invalid(e.to_string()));
                self.recent.push_back(hit);
                return scene;
            }
        }
        let scene = self.build_uncached(job, dataset)?;
        if self.recent.len() >= CACHED_SCENES {
            self.recent.pop_front();
        }
        self.recent.push_back((key, scene.clone()));
        Ok(scene)
    }

    fn build_uncached(&mut self, job: &RenderJob, dataset: &DatasetHandle) -> Result<Scene, RenderFailure> {
        let op = match job.gradient {
            GradientMethod::Central => GradientOperator::CentralDifference,
            GradientMethod::Sobel => GradientOperator::Sobel,
        };
        let precomputed = job.precomputed_gradients;
        let entry = self.entry(dataset)?;
        let volume = entry.volume.clone();
        let min_max = entry.min_max.clone();
        // Smoothed, as the paper suggests for precomputed gradients of noisy data.
        let smoothing = if precomputed {
            Smoothing::Binomial
        } else {
            Smoothing::None
        };
        let cached = entry
            .gradients
            .iter()
            .find(|(k, _)| *k == (op, smoothing))
            .map(|(_, g)| g.clone());
        let key = (op, smoothing);
        let bytes = dataset.meta.voxel_count().saturating_mul(GRADIENT_BYTES_PER_VOXEL);
        let gradients = if precomputed {
            let make = || GradientVolume::compute(&volume, op, smoothing);
            Gradients::Precomputed(self.derived_gradients(cached, key, bytes, make)?)
        } else if self.pack_central_differences
            && op == GradientOperator::CentralDifference
            && job.mode != RenderMode::SpectralRefractive
        {
            // Where they do not fit, the frame computes them on the fly rather than failing.
            match self.derived_gradients(cached, key, bytes, || GradientVolume::central_differences(&volume)) {
                Ok(g) => Gradients::CentralPacked(g),
                Err(_) => Gradients::OnTheFly(op),
            }
        } else {
            Gradients::OnTheFly(op)
        };
        let camera = camera(&job.camera, job.fov_deg, job.orthographic, &volume)?;
        let mut b = SceneBuilder::new(volume.clone(), camera, job.width, job.height);
        b.step = job.step;
        // The service's limit (`--max-steps`), not the builder's default: the request was validated against it.
        b.max_steps = job.max_steps;
        b.max_reflections = job.max_reflections;
        b.dispersion_tolerance = job.dispersion_tolerance;
        b.km_sampling = job.km_sampling;
        b.km_composition = job.km_composition;
        b.filtering = job.filtering;
        b.shading = job.shading.then(|| shading(&job.lighting));
        b.style = job.style;
        b.isosurfaces = self.isosurfaces(job)?;
        b.light_spectrum = job.lighting.light.spectrum.clone();
        b.gradients = gradients;
        b.background = Arc::new(background(&job.background));
        b.min_max = Some(min_max);
        let classification = match job.mode {
            RenderMode::Rgba => Classification::Rgba(transfer_function(job)?),
            RenderMode::Spectral | RenderMode::SpectralRefractive => {
                let grid = self.grid(job.bands as usize)?;
                let map = self.material_map(job, &grid)?;
                if job.mode == RenderMode::Spectral {
                    Classification::Spectral { map, grid }
                } else {
                    Classification::Refractive { map, grid }
                }
            }
        };
        b.build(&classification).map_err(|e| invalid(e.to_string()))
    }

    /// The job's isosurfaces with their library materials.
    fn isosurfaces(&self, job: &RenderJob) -> Result<Vec<Isosurface>, RenderFailure> {
        job.isosurfaces
            .iter()
            .enumerate()
            .map(|(i, iso)| {
                let material = match &iso.material {
                    Some(name) => Some(
                        self.library
                            .get(name)
                            .ok_or_else(|| invalid(format!("isosurfaces[{i}].material: unknown material {name}")))?
                            .clone(),
                    ),
                    None => None,
                };
                Ok(Isosurface {
                    value: f64::from(iso.value),
                    colour: Rgb::new(iso.rgb[0].into(), iso.rgb[1].into(), iso.rgb[2].into()),
                    opacity: iso.alpha,
                    material,
                })
            })
            .collect()
    }

    fn material_map(&self, job: &RenderJob, grid: &WavelengthGrid) -> Result<MaterialMap, RenderFailure> {
        let spec = job
            .materials
            .as_ref()
            .ok_or_else(|| invalid("materials: required for the spectral modes"))?;
        let mut points = Vec::with_capacity(spec.points.len());
        for (i, p) in spec.points.iter().enumerate() {
            let samples = match &p.material {
                MaterialRef::Library(name) => self
                    .library
                    .get(name)
                    .ok_or_else(|| invalid(format!("materials.points[{i}].material: unknown material {name}")))?
                    .on_grid(grid),
                // RenderJob::prepare fills these in; one left here is a bug, reported rather than rendered wrongly.
                MaterialRef::FromTransferFunction => {
                    return Err(invalid(format!(
                        "materials.points[{i}].material: not derived from the transfer function"
                    )))
                }
                MaterialRef::Inline(m) => {
                    let ior = index_of_refraction(&m.ior);
                    ior.validate()
                        .map_err(|e| invalid(format!("materials.points[{i}].material.ior: {e}")))?;
                    let spectrum = |v: &[f32]| SampledSpectrum::from_vec(v.iter().map(|&x| x as f64).collect());
                    MaterialSamples {
                        k: spectrum(&m.k),
                        s: spectrum(&m.s),
                        ior: grid.sample_centers(|nm| ior.at(nm)),
                    }
                }
            };
            points.push(MapPoint {
                value: p.value as f64,
                material: samples,
            });
        }
        MaterialMap::new(points).map_err(|e| invalid(format!("materials: {e}")))
    }
}

fn index_of_refraction(spec: &IorSpec) -> IndexOfRefraction {
    match spec {
        IorSpec::Constant(n) => IndexOfRefraction::Constant(*n as f64),
        IorSpec::Model(IorModel::Sellmeier { b, c }) => IndexOfRefraction::Sellmeier {
            b: b.map(f64::from),
            c_um2: c.map(f64::from),
        },
        IorSpec::Model(IorModel::Cauchy { a, b, c }) => IndexOfRefraction::Cauchy {
            a: *a as f64,
            b_um2: *b as f64,
            c_um4: *c as f64,
        },
    }
}

fn transfer_function(job: &RenderJob) -> Result<RgbaTransferFunction, RenderFailure> {
    let points = job
        .transfer_function
        .points
        .iter()
        .map(|p| TransferPoint {
            value: p.value as f64,
            rgb: Rgb::new(p.rgb[0] as f64, p.rgb[1] as f64, p.rgb[2] as f64),
            alpha: p.alpha as f64,
        })
        .collect();
    RgbaTransferFunction::new(points).map_err(|e| invalid(format!("transfer_function: {e}")))
}

/// Orbit distances are in multiples of the volume's largest side (so 2 frames any dataset); targets, eyes and
/// look-at positions are in mm, with the volume centred at the origin.
fn camera(spec: &CameraSpec, fov_deg: f32, orthographic: bool, volume: &Volume) -> Result<Camera, RenderFailure> {
    let size = volume.extent().max_element();
    let projection_at = |distance_mm: f32| {
        if orthographic {
            Projection::Orthographic {
                height: 2.0 * distance_mm * (0.5 * fov_deg.to_radians()).tan(),
            }
        } else {
            Projection::Perspective { fov_y_deg: fov_deg }
        }
    };
    let cam = match spec {
        CameraSpec::Orbit(o) => {
            let target = o.target.map(Vec3::from).unwrap_or(Vec3::ZERO);
            let distance = o.distance * size;
            Camera::orbit(
                o.azimuth_deg,
                o.elevation_deg,
                distance,
                target,
                projection_at(distance),
            )
        }
        CameraSpec::LookAt(l) => {
            let (eye, target) = (Vec3::from(l.eye), Vec3::from(l.target));
            Camera::look_at(eye, target, Vec3::from(l.up), projection_at(eye.distance(target)))
        }
    };
    cam.map_err(|e| invalid(format!("camera: {e}")))
}

fn background(bg: &Background) -> BackgroundImage {
    let pattern = match bg {
        Background::Color(c) => SharedPattern::Solid(Rgb::new(c[0] as f64, c[1] as f64, c[2] as f64)),
        Background::Pattern(BackgroundPattern::Squares) => SharedPattern::Squares,
        Background::Pattern(BackgroundPattern::Checker) => SharedPattern::Checker {
            a: Rgb::new(0.8, 0.8, 0.8),
            b: Rgb::new(0.1, 0.1, 0.1),
            cells: 8,
        },
        Background::Pattern(BackgroundPattern::White) => SharedPattern::Solid(Rgb::WHITE),
        Background::Pattern(BackgroundPattern::Black) => SharedPattern::Solid(Rgb::BLACK),
    };
    BackgroundImage::from_pattern(pattern)
}

/// The scene's lighting from the job's (validated) parameters.
fn shading(l: &LightingSpec) -> Shading {
    let direction = match (l.light.direction, l.light.space) {
        (None, _) => LightDirection::Headlight,
        (Some(d), LightSpace::View) => LightDirection::View(Vec3::from_array(d)),
        (Some(d), LightSpace::World) => LightDirection::World(Vec3::from_array(d)),
    };
    Shading {
        ambient: l.ambient,
        diffuse: l.diffuse,
        specular: l.specular,
        shininess: l.shininess,
        light: direction,
        light_colour: l.light.rgb.unwrap_or([1.0; 3]),
        shadows: l.shadows,
        at: l.shade_at,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::datasets::{DatasetHandle, DatasetStore, NewDataset, SourceDtype, VoxelData};

    /// A 16^3 u8 ramp dataset with `spacing`, as the store hands it to a backend.
    fn ramp(spacing: [f32; 3]) -> DatasetHandle {
        let store = DatasetStore::new(1 << 30);
        let n = 16u32;
        let meta = store
            .insert(NewDataset {
                name: "ramp".into(),
                dims: [n, n, n],
                spacing,
                dtype: SourceDtype::U8,
                value_range: [0.0, 255.0],
                voxels: VoxelData::U8((0..n * n * n).map(|i| (i % 251) as u8).collect()),
                default_transfer_function: None,
                default_materials: None,
                default_background: None,
                default_camera: None,
                orientation: None,
                units: None,
            })
            .unwrap();
        store.get(&meta.id).unwrap()
    }

    /// Precomputed gradients (8 B/voxel) are kept under the derived-data budget: another operator's or another
    /// dataset's make room, and a dataset whose gradients alone are over it is refused.
    #[test]
    fn precomputed_gradients_stay_under_the_derived_budget() {
        use crate::config::Limits;
        use crate::service::request::{GradientMethod, RenderRequest};
        let a = ramp([1.0; 3]);
        let mut b = ramp([1.0, 1.0, 2.0]);
        b.meta = Arc::new(crate::service::datasets::DatasetMeta {
            id: "other".into(),
            ..(*b.meta).clone()
        });
        let one = 16 * 16 * 16 * GRADIENT_BYTES_PER_VOXEL;
        let library = Arc::new(OpticsLibrary::default());
        let available = crate::service::job::Availability { gpu: false, cpu: true };
        let job = |h: &DatasetHandle, gradient: GradientMethod| {
            let mut req = RenderRequest::new(h.meta.id.clone(), 4, 4);
            req.precomputed_gradients = true;
            req.gradient = gradient;
            RenderJob::prepare(req, &h.meta, library.as_ref(), &Limits::default(), available).unwrap()
        };
        let mut factory = SceneFactory::new(library.clone()).with_derived_budget(one + one / 2);
        factory.build(&job(&a, GradientMethod::Central), &a).unwrap();
        assert_eq!(factory.derived_bytes(), one);
        factory.build(&job(&a, GradientMethod::Sobel), &a).unwrap();
        assert_eq!(factory.derived_bytes(), one, "the other operator's gradients made room");
        factory.build(&job(&b, GradientMethod::Central), &b).unwrap();
        assert_eq!(factory.derived_bytes(), one, "the other dataset's gradients made room");
        let mut small = SceneFactory::new(library.clone()).with_derived_budget(one - 1);
        let err = small.build(&job(&a, GradientMethod::Central), &a).unwrap_err();
        assert!(err.message.contains("precomputed_gradients"), "{}", err.message);
        assert_eq!(small.derived_bytes(), 0);
        // Without the cap (the default) both operators stay.
        let mut open = SceneFactory::new(library.clone());
        open.build(&job(&a, GradientMethod::Central), &a).unwrap();
        open.build(&job(&a, GradientMethod::Sobel), &a).unwrap();
        assert_eq!(open.derived_bytes(), 2 * one);
    }

    /// The CPU renderer's factory serves on-the-fly central differences from packed ones while they fit the derived
    /// budget (made once per dataset, counted, and not for Sobel or precomputed requests), and computes them on the
    /// fly where they do not fit, rather than refusing the frame.
    #[test]
    fn packed_central_differences_fit_the_derived_budget_or_are_computed_on_the_fly() {
        use crate::config::Limits;
        use crate::service::request::RenderRequest;
        let a = ramp([1.0; 3]);
        let one = 16 * 16 * 16 * GRADIENT_BYTES_PER_VOXEL;
        let library = Arc::new(OpticsLibrary::default());
        let available = crate::service::job::Availability { gpu: false, cpu: true };
        let job = |gradient: GradientMethod| {
            let mut req = RenderRequest::new(a.meta.id.clone(), 4, 4);
            req.gradient = gradient;
            RenderJob::prepare(req, &a.meta, library.as_ref(), &Limits::default(), available).unwrap()
        };
        let mut factory = SceneFactory::new(library.clone())
            .with_derived_budget(one)
            .with_packed_central_differences();
        let scene = factory.build(&job(GradientMethod::Central), &a).unwrap();
        let Gradients::CentralPacked(packed) = &scene.gradients else {
            panic!("not packed: {:?}", scene.gradients);
        };
        assert_eq!(factory.derived_bytes(), one);
        let again = factory.build(&job(GradientMethod::Central), &a).unwrap();
        assert!(matches!(&again.gradients, Gradients::CentralPacked(g) if Arc::ptr_eq(g, packed)));
        assert_eq!(factory.derived_bytes(), one, "made once");
        let sobel = factory.build(&job(GradientMethod::Sobel), &a).unwrap();
        assert!(matches!(sobel.gradients, Gradients::OnTheFly(GradientOperator::Sobel)));
        let mut small = SceneFactory::new(library.clone())
            .with_derived_budget(one - 1)
            .with_packed_central_differences();
        let scene = small.build(&job(GradientMethod::Central), &a).unwrap();
        assert!(matches!(
            scene.gradients,
            Gradients::OnTheFly(GradientOperator::CentralDifference)
        ));
        assert_eq!(small.derived_bytes(), 0);
        // Nor for the refractive mode, nor in a GPU's factory.
        let mut refractive = RenderRequest::new(a.meta.id.clone(), 4, 4);
        refractive.mode = RenderMode::SpectralRefractive;
        let refractive = RenderJob::prepare(refractive, &a.meta, library.as_ref(), &Limits::default(), available);
        let scene = factory.build(&refractive.unwrap(), &a).unwrap();
        assert!(matches!(
            scene.gradients,
            Gradients::OnTheFly(GradientOperator::CentralDifference)
        ));
        let mut gpu = SceneFactory::new(library.clone());
        let scene = gpu.build(&job(GradientMethod::Central), &a).unwrap();
        assert!(matches!(
            scene.gradients,
            Gradients::OnTheFly(GradientOperator::CentralDifference)
        ));
    }

    /// A forgotten dataset's voxels are no longer held by the factory: neither its volume nor its scenes.
    #[test]
    fn forgetting_a_dataset_frees_its_voxels() {
        use crate::config::Limits;
        use crate::service::request::RenderRequest;
        let handle = ramp([1.0; 3]);
        let library = Arc::new(OpticsLibrary::default());
        let mut factory = SceneFactory::new(library.clone());
        let available = crate::service::job::Availability { gpu: false, cpu: true };
        let req = RenderRequest::new(handle.meta.id.clone(), 4, 4);
        let job = RenderJob::prepare(req, &handle.meta, library.as_ref(), &Limits::default(), available).unwrap();
        let scene = factory.build(&job, &handle).unwrap();
        drop(scene);
        let (voxels, id) = (handle.voxels.clone(), handle.meta.id.clone());
        drop(handle);
        assert!(Arc::strong_count(&voxels) > 1, "the factory holds the voxels");
        factory.forget(&["someone-else".to_string()]);
        assert!(Arc::strong_count(&voxels) > 1);
        factory.forget(&[id]);
        assert_eq!(Arc::strong_count(&voxels), 1, "the factory still holds the voxels");
    }

    #[test]
    fn the_renderers_volume_shares_the_stores_voxels() {
        let handle = ramp([1.0, 1.0, 2.0]);
        let mut factory = SceneFactory::new(Arc::new(OpticsLibrary::default()));
        let volume = factory.volume(&handle).unwrap();
        assert!(
            Arc::ptr_eq(volume.shared_data(), &handle.voxels),
            "the voxels were copied"
        );
        assert!(
            Arc::ptr_eq(&factory.volume(&handle).unwrap(), &volume),
            "the volume is cached"
        );
    }

    /// `--max-steps` reaches the scene: a ray of more steps than the builder's default (4096) renders when the
    /// service allows it, and a request over a small limit is refused naming `step`, before it reaches a renderer.
    #[test]
    fn the_scene_gets_the_services_step_limit() {
        use crate::config::Limits;
        use crate::service::request::RenderRequest;
        let handle = ramp([1.0; 3]);
        let library = Arc::new(OpticsLibrary::default());
        let available = crate::service::job::Availability { gpu: false, cpu: true };
        let prepare = |step: f32, max_steps: u32| {
            let mut req = RenderRequest::new(handle.meta.id.clone(), 4, 4);
            req.step = step;
            let limits = Limits {
                max_steps_per_ray: max_steps,
                ..Limits::default()
            };
            RenderJob::prepare(req, &handle.meta, library.as_ref(), &limits, available)
        };
        // The 16^3 ramp's diagonal is 27.7 voxels: 5543 steps of 0.005.
        let job = prepare(0.005, 8000).unwrap();
        let mut factory = SceneFactory::new(library.clone());
        let scene = factory.build(&job, &handle).unwrap();
        assert_eq!(scene.max_steps, 8000);
        let small = prepare(0.5, 100).unwrap();
        assert_eq!(factory.build(&small, &handle).unwrap().max_steps, 100);
        let err = prepare(0.25, 100).unwrap_err();
        assert_eq!(err.field(), "step", "{err}");
        assert!(matches!(err, crate::service::job::JobError::Field(_)), "{err:?}");
    }

    /// A spectral request's points without a material take the materials derived from its transfer function: all
    /// of them so is the same job as no materials at all; next to a library material they build a scene.
    #[test]
    fn points_without_a_material_are_derived_before_the_scene_is_built() {
        use crate::service::request::{MaterialPoint, MaterialsSpec, RenderRequest, TfPoint, TransferFunctionSpec};
        let handle = ramp([0.5; 3]);
        let library = Arc::new(OpticsLibrary::default());
        let available = crate::service::job::Availability { gpu: false, cpu: true };
        let tf = TransferFunctionSpec {
            points: [
                (0.0, [0.0; 3], 0.0),
                (120.0, [0.9, 0.4, 0.3], 0.2),
                (255.0, [0.3, 0.5, 1.0], 0.7),
            ]
            .map(|(value, rgb, alpha)| TfPoint { value, rgb, alpha })
            .to_vec(),
        };
        let request = |materials: Option<Vec<(f32, MaterialRef)>>| {
            let mut req = RenderRequest::new(handle.meta.id.clone(), 8, 8);
            req.mode = RenderMode::Spectral;
            req.bands = 8;
            req.transfer_function = Some(tf.clone());
            req.materials = materials.map(|points| MaterialsSpec {
                points: points
                    .into_iter()
                    .map(|(value, material)| MaterialPoint { value, material })
                    .collect(),
            });
            RenderJob::prepare(
                req,
                &handle.meta,
                library.as_ref(),
                &crate::config::Limits::default(),
                available,
            )
            .unwrap()
        };
        let derived = request(None);
        let open = request(Some(
            tf.points
                .iter()
                .map(|p| (p.value, MaterialRef::FromTransferFunction))
                .collect(),
        ));
        assert_eq!(open.materials, derived.materials);
        let mixed = request(Some(vec![
            (0.0, MaterialRef::FromTransferFunction),
            (120.0, MaterialRef::FromTransferFunction),
            (255.0, MaterialRef::Library("bone".into())),
        ]));
        let points = &mixed.materials.as_ref().unwrap().points;
        assert_eq!(points.last().unwrap().material, MaterialRef::Library("bone".into()));
        assert!(points.iter().all(|p| !p.material.is_from_transfer_function()));
        let mut factory = SceneFactory::new(library.clone());
        factory.build(&mixed, &handle).unwrap();
    }

    /// A viewer's previews (twice the step) and full frames alternate: both scenes' tables are kept and reused.
    #[test]
    fn alternating_previews_and_full_frames_reuse_their_tables() {
        use crate::service::request::{CameraSpec, OrbitCamera, RenderRequest};
        let handle = ramp([1.0; 3]);
        let meta = &handle.meta;
        let library = Arc::new(OpticsLibrary::default());
        let mut factory = SceneFactory::new(library.clone());
        let job = |step: f32, azimuth: f32| {
            let mut req = RenderRequest::new(meta.id.clone(), 8, 8);
            req.step = step;
            req.camera = Some(CameraSpec::Orbit(OrbitCamera {
                azimuth_deg: azimuth,
                elevation_deg: 20.0,
                distance: 2.5,
                target: None,
                fov_deg: None,
                orthographic: false,
            }));
            let available = crate::service::job::Availability { gpu: false, cpu: true };
            RenderJob::prepare(
                req,
                &handle.meta,
                library.as_ref(),
                &crate::config::Limits::default(),
                available,
            )
            .unwrap()
        };
        let table = |s: &Scene| match &s.mode {
            spectravol_shared::render::ModeTables::Rgba(t) => Arc::as_ptr(&t.preintegration),
            _ => unreachable!("an RGBA job"),
        };
        let full = factory.build(&job(0.5, 10.0), &handle).unwrap();
        let preview = factory.build(&job(1.0, 20.0), &handle).unwrap();
        assert_ne!(table(&full), table(&preview));
        let full_again = factory.build(&job(0.5, 30.0), &handle).unwrap();
        let preview_again = factory.build(&job(1.0, 40.0), &handle).unwrap();
        assert_eq!(table(&full), table(&full_again), "the full frame's tables were rebuilt");
        assert_eq!(
            table(&preview),
            table(&preview_again),
            "the preview's tables were rebuilt"
        );
    }
}
