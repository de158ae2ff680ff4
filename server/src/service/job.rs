//! A [`RenderJob`]: a validated request with every default resolved, ready for a backend.

use crate::config::Limits;
use crate::service::datasets::DatasetMeta;
use crate::service::derived::{
    fill_from_transfer_function, materials_from_transfer_function, DeriveError, MaterialsSource,
};
use crate::service::materials::MaterialLibrary;
use crate::service::presets::{self, PresetError};
use crate::service::request::{
    Background, CameraSpec, FieldError, Filtering, GradientMethod, IorSpec, IsosurfaceSpec, KmComposition, KmSampling,
    LightingSpec, MaterialRef, MaterialsSpec, RenderMode, RenderRequest, RenderStyle, RendererChoice, TfPoint,
    TransferFunctionSpec, DEFAULT_BANDS, DEFAULT_MAX_REFLECTIONS, DEFAULT_STEP,
};
use std::fmt;

/// Rows of the frame finished so far, for a progress display (the `render` command). The CPU renderer counts rows
/// as they finish; the GPU renders in one dispatch and sets it once, at the end.
#[derive(Debug, Clone, Default)]
pub struct Progress(pub std::sync::Arc<std::sync::atomic::AtomicU32>);

impl Progress {
    pub fn set(&self, rows: u32) {
        self.0.fetch_max(rows, std::sync::atomic::Ordering::Relaxed);
    }
    pub fn rows(&self) -> u32 {
        self.0.load(std::sync::atomic::Ordering::Relaxed)
    }
}

/// Progress is an observer, not part of what is rendered.
impl PartialEq for Progress {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// What a backend renders. All values are validated: finite, in range, consistent with the dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderJob {
    pub dataset: String,
    pub width: u32,
    pub height: u32,
    /// As requested (validated); `fov_deg`/`orthographic` are resolved below.
    pub camera: CameraSpec,
    pub fov_deg: f32,
    pub orthographic: bool,
    pub mode: RenderMode,
    /// Ray step in units of the smallest voxel spacing ...
    pub step: f32,
    /// ... and the same in mm.
    pub step_mm: f32,
    pub bands: u32,
    pub renderer: RendererChoice,
    pub shading: bool,
    pub gradient: GradientMethod,
    pub precomputed_gradients: bool,
    /// Sorted by value, values in data units.
    pub transfer_function: TransferFunctionSpec,
    /// Sorted by value; library names exist in the library. In the spectral modes always set: the request's, the
    /// dataset's default, or derived from the transfer function (see [`MaterialsSource`]). `None` only in `rgba`
    /// mode when the dataset has no default materials.
    pub materials: Option<MaterialsSpec>,
    /// Spectral modes: where `materials` came from.
    pub materials_source: Option<MaterialsSource>,
    pub background: Background,
    pub max_reflections: u32,
    /// Voxels; see `SceneBuilder::dispersion_tolerance`.
    pub dispersion_tolerance: f32,
    pub km_sampling: KmSampling,
    pub km_composition: KmComposition,
    pub filtering: Filtering,
    pub style: RenderStyle,
    /// The surfaces of the `isosurface` and `mixed` styles (the request's, the dataset's default, or one where the
    /// transfer function turns visible); empty in the volume style. Material names exist in the library.
    pub isosurfaces: Vec<IsosurfaceSpec>,
    pub lighting: LightingSpec,
    /// Most steps along one ray (`--max-steps`): the request was checked against it, and the renderers stop a ray
    /// there.
    pub max_steps: u32,
    pub progress: Progress,
}

/// How much slower exact dispersion (`dispersion_tolerance` 0: every band samples on its own path) is counted than
/// the default tolerance, where neighbouring bands share samples (about ten times, docs/benchmarks.md).
pub const EXACT_DISPERSION_FACTOR: u64 = 10;

/// The estimated work of a render in band-samples, checked against `--max-render-cost` before a job is queued:
/// `pixels x steps x bands x paths x dispersion`. An upper bound of what the renderers do: every ray is counted
/// with the steps of the volume's diagonal, and in `spectral_refractive` every reflection as another traversal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RenderCost {
    /// `width x height`.
    pub pixels: u64,
    /// Steps across the volume's diagonal at the request's step.
    pub steps: u64,
    /// Spectral bands; 1 in `rgba`.
    pub bands: u64,
    /// `1 + max_reflections` in `spectral_refractive`, else 1.
    pub paths: u64,
    /// [`EXACT_DISPERSION_FACTOR`] in `spectral_refractive` with `dispersion_tolerance` 0, else 1.
    pub dispersion: u64,
}

impl RenderCost {
    /// The cost of `req` with `steps` steps per ray (already checked against `--max-steps`).
    pub fn of(req: &RenderRequest, steps: f64) -> RenderCost {
        let refractive = req.mode == RenderMode::SpectralRefractive;
        RenderCost {
            pixels: u64::from(req.width) * u64::from(req.height),
            steps: steps.ceil().max(1.0) as u64,
            bands: if req.mode == RenderMode::Rgba {
                1
            } else {
                u64::from(req.bands)
            },
            paths: if refractive {
                1 + u64::from(req.max_reflections)
            } else if req.lighting.shadows {
                // A shadow ray per surface a ray composites.
                1 + u64::from(spectravol_shared::render::surface::MAX_SURFACE_HITS)
            } else {
                1
            },
            dispersion: if refractive && req.dispersion_tolerance == 0.0 {
                EXACT_DISPERSION_FACTOR
            } else {
                1
            },
        }
    }

    /// The product, saturating.
    pub fn total(&self) -> u64 {
        [self.steps, self.bands, self.paths, self.dispersion]
            .iter()
            .fold(self.pixels, |acc, f| acc.saturating_mul(*f))
    }

    /// The request field that drives the cost most, against the defaults (a 512x512 frame at step 0.5 with 31
    /// bands and 5 reflections; exact dispersion counts 10): what a client should lower first.
    pub fn driver(&self, req: &RenderRequest) -> &'static str {
        let pixels = self.pixels as f64 / f64::from(512u32 * 512);
        let pixel_field = if req.height > req.width { "height" } else { "width" };
        let mut candidates = vec![(pixel_field, pixels), ("step", f64::from(DEFAULT_STEP / req.step))];
        if self.bands > 1 {
            candidates.push(("bands", self.bands as f64 / f64::from(DEFAULT_BANDS)));
        }
        if self.paths > 1 && req.lighting.shadows {
            candidates.push(("lighting.shadows", self.paths as f64));
        } else if self.paths > 1 {
            candidates.push((
                "max_reflections",
                self.paths as f64 / f64::from(1 + DEFAULT_MAX_REFLECTIONS),
            ));
        }
        if self.dispersion > 1 {
            candidates.push(("dispersion_tolerance", self.dispersion as f64));
        }
        // Only a factor above its default is named; with every factor at or below its default (a small budget), the
        // pixels are what is left to lower.
        candidates
            .into_iter()
            .fold((pixel_field, 1.0), |best, c| if c.1 > best.1 { c } else { best })
            .0
    }

    /// The refusal of a request over `max` band-samples.
    fn refusal(&self, req: &RenderRequest, max: u64) -> JobError {
        JobError::TooExpensive {
            field: self.driver(req),
            message: format!(
                "the render is estimated at {} band-samples, over the limit of {max} (--max-render-cost): {} pixels \
                 (`width` x `height`) x {} steps across the volume (`step`) x {} bands (`bands`) x {} paths \
                 (1 + `max_reflections`, or 1 + a shadow ray per surface with `lighting.shadows`) x {} (`dispersion_tolerance` 0 counts {EXACT_DISPERSION_FACTOR}x); lower \
                 `{}` first",
                self.total(),
                self.pixels,
                self.steps,
                self.bands,
                self.paths,
                self.dispersion,
                self.driver(req),
            ),
        }
    }
}

/// Why a request cannot become a job. Every variant names the request field to change; `api::error` maps them to
/// HTTP (404 for the dataset, else 422).
#[derive(Debug, Clone, PartialEq)]
pub enum JobError {
    /// A field's value is invalid on its own or for this dataset.
    Field(FieldError),
    /// No dataset with this id.
    DatasetNotFound(String),
    /// The estimated cost is over `--max-render-cost`; `field` is the factor to lower first.
    TooExpensive { field: &'static str, message: String },
    /// The requested renderer is not on this server.
    RendererUnavailable(RendererChoice),
    /// A material name the library does not have, at `field`.
    UnknownMaterial { field: String, name: String },
    /// The preset is unknown, given with a transfer function, or cannot be made for the dataset.
    Preset(PresetError),
    /// Materials cannot be derived from the transfer function.
    Derive(DeriveError),
}

impl JobError {
    /// The request field (JSON path) the error is about.
    pub fn field(&self) -> String {
        match self {
            JobError::Field(f) => f.field.clone(),
            JobError::DatasetNotFound(_) => "dataset".into(),
            JobError::TooExpensive { field, .. } => (*field).into(),
            JobError::RendererUnavailable(_) => "renderer".into(),
            JobError::UnknownMaterial { field, .. } => field.clone(),
            JobError::Preset(_) => "preset".into(),
            JobError::Derive(d) => d.field().to_string(),
        }
    }
}

impl fmt::Display for JobError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            JobError::Field(e) => write!(f, "{}", e.message),
            JobError::DatasetNotFound(id) => write!(f, "no dataset `{id}`"),
            JobError::TooExpensive { message, .. } => write!(f, "{message}"),
            JobError::RendererUnavailable(r) => {
                write!(
                    f,
                    "{}",
                    format!("renderer `{r:?}` is not available on this server").to_lowercase()
                )
            }
            JobError::UnknownMaterial { name, .. } => {
                write!(f, "no material `{name}` in the library (see GET /api/v1/materials)")
            }
            JobError::Preset(e) => write!(f, "{e}"),
            JobError::Derive(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for JobError {}

impl From<FieldError> for JobError {
    fn from(e: FieldError) -> Self {
        JobError::Field(e)
    }
}

impl From<PresetError> for JobError {
    fn from(e: PresetError) -> Self {
        JobError::Preset(e)
    }
}

impl From<DeriveError> for JobError {
    fn from(e: DeriveError) -> Self {
        JobError::Derive(e)
    }
}

/// Which backends the worker has, for choosing `renderer` before queueing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Availability {
    pub gpu: bool,
    pub cpu: bool,
}

/// A grey ramp over the value range: the transfer function used when neither request nor dataset gives one.
pub fn fallback_transfer_function(meta: &DatasetMeta) -> TransferFunctionSpec {
    let [lo, hi] = meta.value_range;
    TransferFunctionSpec {
        points: vec![
            TfPoint {
                value: lo as f32,
                rgb: [0.0; 3],
                alpha: 0.0,
            },
            TfPoint {
                value: hi as f32,
                rgb: [1.0; 3],
                alpha: 1.0,
            },
        ],
    }
}

impl RenderJob {
    /// Validates `req` against the limits, the dataset and the library, and resolves defaults.
    pub fn prepare(
        req: RenderRequest,
        meta: &DatasetMeta,
        library: &dyn MaterialLibrary,
        limits: &Limits,
        available: Availability,
    ) -> Result<RenderJob, JobError> {
        req.validate(limits)?;

        let min_spacing = meta.spacing.iter().copied().fold(f32::INFINITY, f32::min);
        let step_mm = req.step * min_spacing;
        let [ex, ey, ez] = meta.extent();
        let diagonal = (ex * ex + ey * ey + ez * ez).sqrt();
        let steps = diagonal / f64::from(step_mm);
        if steps.is_nan() || steps > f64::from(limits.max_steps_per_ray) {
            return Err(JobError::Field(FieldError::out_of_range(
                "step",
                format!(
                    "step {} gives {:.0} steps across the volume, more than the limit of {}",
                    req.step, steps, limits.max_steps_per_ray
                ),
            )));
        }
        let gradient_bytes = meta
            .voxel_count()
            .saturating_mul(crate::service::scene::GRADIENT_BYTES_PER_VOXEL);
        if req.precomputed_gradients && gradient_bytes > limits.memory_budget_bytes {
            return Err(JobError::Field(FieldError::out_of_range(
                "precomputed_gradients",
                format!(
                    "precomputed gradients of this dataset take {gradient_bytes} bytes (8 per voxel), more than the \
                     memory budget of {} bytes (--memory-budget-mib)",
                    limits.memory_budget_bytes
                ),
            )));
        }
        let cost = RenderCost::of(&req, steps);
        if cost.total() > limits.max_render_cost {
            return Err(cost.refusal(&req, limits.max_render_cost));
        }

        let usable = match req.renderer {
            RendererChoice::Auto => available.gpu || available.cpu,
            RendererChoice::Gpu => available.gpu,
            RendererChoice::Cpu => available.cpu,
        };
        if !usable {
            return Err(JobError::RendererUnavailable(req.renderer));
        }

        // A preset stands for the transfer function (and, where it has them, the materials).
        let preset = match &req.preset {
            Some(_) if req.transfer_function.is_some() => return Err(PresetError::WithTransferFunction.into()),
            Some(name) => Some(presets::resolve(name, meta)?),
            None => None,
        };
        let tf_field = if preset.is_some() {
            "preset"
        } else {
            "transfer_function"
        };
        let request_tf = req.transfer_function.is_some() || preset.is_some();
        let (preset_tf, preset_materials) = match preset {
            Some(p) => (Some(p.transfer_function), p.materials),
            None => (None, None),
        };
        let transfer_function = req
            .transfer_function
            .or(preset_tf)
            .or_else(|| meta.default_transfer_function.clone())
            .unwrap_or_else(|| fallback_transfer_function(meta))
            .sorted();

        // Spectral requests without materials take the preset's, else derive them from the transfer function when
        // the request gives one (or a preset without materials), else take the dataset's default materials, else
        // derive them from the dataset's transfer function.
        let spectral = req.mode != RenderMode::Rgba;
        let chosen = match (req.materials, preset_materials) {
            (Some(m), _) => Some((m, MaterialsSource::Request)),
            (None, Some(m)) => Some((m, MaterialsSource::Preset)),
            (None, None) if spectral && request_tf => None,
            (None, None) => meta.default_materials.clone().map(|m| (m, MaterialsSource::Dataset)),
        };
        let (materials, materials_source) = match chosen {
            Some((m, source)) => {
                // Dataset defaults are checked too: their inline spectra must match this request's band count.
                m.validate("materials", req.bands)?;
                for (i, p) in m.points.iter().enumerate() {
                    if let MaterialRef::Library(name) = &p.material {
                        if !library.contains(name) {
                            return Err(JobError::UnknownMaterial {
                                field: format!("materials.points[{i}].material"),
                                name: name.clone(),
                            });
                        }
                    }
                }
                // Points without a material take the ones derived from the transfer function in use.
                let m = if spectral {
                    fill_from_transfer_function(
                        &m.sorted(),
                        &transfer_function,
                        tf_field,
                        req.bands,
                        f64::from(min_spacing),
                    )?
                } else {
                    m.sorted()
                };
                (Some(m), spectral.then_some(source))
            }
            None if spectral => {
                let derived =
                    materials_from_transfer_function(&transfer_function, tf_field, req.bands, f64::from(min_spacing))?;
                (Some(derived), Some(MaterialsSource::TransferFunction))
            }
            None => (None, None),
        };

        let isosurfaces = match req.style {
            RenderStyle::Volume => Vec::new(),
            _ => req
                .isosurfaces
                .clone()
                .unwrap_or_else(|| default_isosurfaces(meta, &transfer_function)),
        };
        for (i, iso) in isosurfaces.iter().enumerate() {
            if let Some(name) = &iso.material {
                if !library.contains(name) {
                    return Err(JobError::UnknownMaterial {
                        field: format!("isosurfaces[{i}].material"),
                        name: name.clone(),
                    });
                }
            }
        }

        // The refractive march samples points; a refractive scene where no material bends light renders as the
        // spectral mode, with its sampling (`render::scene`).
        let bends_light = req.mode == RenderMode::SpectralRefractive
            && materials.as_ref().is_some_and(|m| {
                m.points.iter().any(|p| match &p.material {
                    MaterialRef::Library(name) => !library.has_air_index(name),
                    MaterialRef::Inline(inline) => {
                        !matches!(inline.ior, IorSpec::Constant(n) if (n - 1.0).abs() <= 1e-6)
                    }
                    MaterialRef::FromTransferFunction => false,
                })
            });
        let camera = req.camera.or_else(|| meta.default_camera.clone()).unwrap_or_default();
        Ok(RenderJob {
            dataset: req.dataset,
            width: req.width,
            height: req.height,
            fov_deg: camera.fov_deg(),
            orthographic: camera.orthographic(),
            camera,
            mode: req.mode,
            step: req.step,
            step_mm,
            bands: req.bands,
            renderer: req.renderer,
            shading: req.shading,
            gradient: req.gradient,
            precomputed_gradients: req.precomputed_gradients,
            transfer_function,
            materials,
            materials_source,
            background: req.background.or(meta.default_background).unwrap_or_default(),
            max_reflections: req.max_reflections,
            dispersion_tolerance: req.dispersion_tolerance,
            km_sampling: if bends_light {
                KmSampling::Point
            } else {
                req.km_sampling
            },
            km_composition: req.km_composition,
            filtering: req.filtering,
            style: req.style,
            isosurfaces,
            lighting: req.lighting,
            max_steps: limits.max_steps_per_ray,
            progress: Progress::default(),
        })
    }
}

/// The isosurfaces a surface style shows when the request names none: a built-in's own, else one opaque surface
/// where the transfer function first turns visible (its colour there), else one at the middle of the data.
pub fn default_isosurfaces(meta: &DatasetMeta, tf: &TransferFunctionSpec) -> Vec<IsosurfaceSpec> {
    if meta.builtin {
        if let Some(b) = spectravol_shared::presets::Builtin::from_name(&meta.id) {
            let [lo, hi] = meta.value_range;
            return b
                .isosurfaces_in(&|v| lo + v * (hi - lo))
                .into_iter()
                .map(|iso| IsosurfaceSpec {
                    value: iso.value as f32,
                    rgb: iso.colour.to_array().map(|c| c as f32),
                    alpha: iso.opacity,
                    material: iso.material.map(|m| m.name),
                })
                .collect();
        }
    }
    let visible = tf.points.iter().find(|p| p.alpha > 0.0);
    let [lo, hi] = meta.data_range;
    vec![IsosurfaceSpec {
        value: visible.map_or(((lo + hi) / 2.0) as f32, |p| p.value),
        rgb: visible.map_or([0.9; 3], |p| p.rgb),
        alpha: 1.0,
        material: None,
    }]
}
