//! The render request the service takes (the API's JSON bodies), and the settings it reports, with their
//! dataset-independent validation. Validation answers a [`FieldError`] naming the field; `api::error` maps it to
//! HTTP.
//!
//! Enums that are "one of several shapes" (camera, background, material, index of refraction) serialize untagged
//! but deserialize by hand: they dispatch on the JSON shape first and then deserialize the chosen variant with
//! path tracking, so a bad `camera.distance` is reported as `camera.distance` instead of serde's generic
//! "data did not match any variant of untagged enum".

use crate::config::Limits;
use serde::de::{DeserializeOwned, Error as _};
use serde::{Deserialize, Deserializer, Serialize};
use serde_json::Value;
use std::fmt;

/// What is wrong with a field's value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldErrorKind {
    /// Well-formed but not a value the field allows.
    Invalid,
    /// Outside its allowed range.
    OutOfRange,
    /// NaN or infinite (JSON `1e400`, query `inf`).
    NotFinite,
}

/// A request field with a bad value: its JSON path (`camera.distance`) and why.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    pub kind: FieldErrorKind,
    pub field: String,
    pub message: String,
}

impl FieldError {
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        FieldError {
            kind: FieldErrorKind::Invalid,
            field: field.into(),
            message: message.into(),
        }
    }

    pub fn out_of_range(field: impl Into<String>, message: impl Into<String>) -> Self {
        FieldError {
            kind: FieldErrorKind::OutOfRange,
            field: field.into(),
            message: message.into(),
        }
    }

    pub fn not_finite(field: impl Into<String>) -> Self {
        let field = field.into();
        FieldError {
            kind: FieldErrorKind::NotFinite,
            message: format!("`{field}` must be a finite number"),
            field,
        }
    }
}

impl fmt::Display for FieldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} [field {}]", self.message, self.field)
    }
}

impl std::error::Error for FieldError {}

/// Marks a path inside an error message produced by a nested deserialization (see [`nested`]); the extractor
/// splits it out again to build the full field path. A control character cannot appear in a field name.
pub(crate) const NESTED_MARK: char = '\u{1}';

/// Joins a parent path with a child path as `serde_path_to_error` prints them (`a.b`, `a[3]`).
pub(crate) fn join_path(parent: &str, child: &str) -> String {
    match (parent, child) {
        ("" | ".", c) => c.to_string(),
        (p, "" | ".") => p.to_string(),
        (p, c) if c.starts_with('[') => format!("{p}{c}"),
        (p, c) => format!("{p}.{c}"),
    }
}

/// Splits a message of the form `MARK path MARK message` (possibly repeated) into `(path, message)`.
pub(crate) fn split_nested(message: &str) -> (String, String) {
    let mut path = String::new();
    let mut rest = message;
    while let Some(tail) = rest.strip_prefix(NESTED_MARK) {
        match tail.split_once(NESTED_MARK) {
            Some((p, m)) => {
                path = join_path(&path, p);
                rest = m;
            }
            None => break,
        }
    }
    (path, rest.to_string())
}

/// Deserializes an already-buffered JSON value with path tracking, carrying the inner path out in the message.
fn nested<T: DeserializeOwned, E: serde::de::Error>(value: Value) -> Result<T, E> {
    serde_path_to_error::deserialize(value).map_err(|e| {
        let outer = e.path().to_string();
        let (inner_path, message) = split_nested(&e.into_inner().to_string());
        let path = join_path(&outer, &inner_path);
        if path.is_empty() || path == "." {
            E::custom(message)
        } else {
            E::custom(format!("{NESTED_MARK}{path}{NESTED_MARK}{message}"))
        }
    })
}

fn kind_of(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Render request

/// Body of `POST /api/v1/render` (and, field by field, the query of `GET /api/v1/render`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderRequest {
    /// Dataset id (see `GET /api/v1/datasets`).
    pub dataset: String,
    pub width: u32,
    pub height: u32,
    /// The camera; the dataset's default view when omitted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<CameraSpec>,
    #[serde(default)]
    pub mode: RenderMode,
    /// Ray step in units of the smallest voxel spacing.
    #[serde(default = "default_step")]
    pub step: f32,
    /// Number of spectral bands (spectral modes).
    #[serde(default = "default_bands")]
    pub bands: u32,
    #[serde(default)]
    pub renderer: RendererChoice,
    #[serde(default = "default_true")]
    pub shading: bool,
    #[serde(default)]
    pub gradient: GradientMethod,
    #[serde(default)]
    pub precomputed_gradients: bool,
    /// RGBA transfer function; the dataset's default when omitted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub transfer_function: Option<TransferFunctionSpec>,
    /// A preset from `GET /api/v1/presets` instead of `transfer_function` (and, where the preset has them, of the
    /// spectral modes' materials).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
    /// Material transfer function (spectral modes); the dataset's default when omitted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub materials: Option<MaterialsSpec>,
    /// The opaque background; the dataset's default when omitted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub background: Option<Background>,
    #[serde(default = "default_max_reflections")]
    pub max_reflections: u32,
    /// Refractive mode: how far (voxels) a dispersed band's own sample point may lie from the point where it is
    /// sampled; 0 samples every dispersed band on its own path (exact, slowest).
    #[serde(default = "default_dispersion_tolerance")]
    pub dispersion_tolerance: f32,
    /// Spectral mode: layers pre-integrated between the values at each step's ends (default), or point-sampled at
    /// its midpoint (the paper's; faster, but misses thin shells of material). The refractive mode samples points
    /// where a material bends light; where none does it renders as the spectral mode, with this sampling.
    #[serde(default)]
    pub km_sampling: KmSampling,
    /// Spectral modes: the exact two-sided composition of layers (default), or the paper's eq. (1), exact only for
    /// stacks of identical layers (to reproduce the paper's images).
    #[serde(default)]
    pub km_composition: KmComposition,
    /// GPU renderer: scalar samples filtered exactly by hand (`exact`, default) or by the GPU's linear sampler
    /// (`hardware`: one fetch instead of eight, within the project's image tolerance of exact; refracting scenes and
    /// the CPU renderer always filter exactly).
    #[serde(default)]
    pub filtering: Filtering,
    /// Encoding of the frame: `png` (default, lossless), `jpeg` (lossy, see `quality`) or `webp` (lossless).
    #[serde(default)]
    pub format: OutputFormat,
    /// JPEG quality, 1..=100 (default 85); only with `format: "jpeg"` (PNG and WebP are lossless).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quality: Option<u32>,
    /// What the frame shows: `volume` (direct volume rendering, default), `isosurface` (the isosurfaces alone) or
    /// `mixed` (the volume up to each isosurface, then the surface); the surface styles in `rgba` and `spectral`.
    #[serde(default)]
    pub style: RenderStyle,
    /// The isosurfaces of the `isosurface` and `mixed` styles (1 to 4); the dataset's default ones when omitted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub isosurfaces: Option<Vec<IsosurfaceSpec>>,
    /// Lighting of shaded samples and surfaces (with `shading`); VTK's defaults under a white headlight.
    #[serde(default)]
    pub lighting: LightingSpec,
}

pub use spectravol_shared::render::surface::{RenderStyle, MAX_ISOSURFACES};

/// One isosurface: where the data cross `value`, a surface of colour `rgb` (linear sRGB) and opacity `alpha`; in the
/// spectral modes it reflects `material`'s infinitely thick layer (`R_inf`), or the colour's reflectance spectrum.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IsosurfaceSpec {
    /// In data units, like transfer-function values.
    pub value: f32,
    #[serde(default = "default_surface_rgb")]
    pub rgb: [f32; 3],
    #[serde(default = "default_one")]
    pub alpha: f32,
    /// A library material (`GET /api/v1/materials`), spectral modes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub material: Option<String>,
}

fn default_surface_rgb() -> [f32; 3] {
    [0.9, 0.9, 0.9]
}
fn default_one() -> f32 {
    1.0
}

/// Lighting parameters (`shared::render::shading`): `f = ambient + diffuse |n.l|` scales what a sample reflects and
/// `specular |n.h|^shininess` adds a highlight, from one directional light.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightingSpec {
    #[serde(default = "default_ambient")]
    pub ambient: f32,
    #[serde(default = "default_diffuse")]
    pub diffuse: f32,
    #[serde(default = "default_specular")]
    pub specular: f32,
    #[serde(default = "default_shininess")]
    pub shininess: f32,
    /// Shadow rays from the isosurfaces toward the light (surface styles).
    #[serde(default)]
    pub shadows: bool,
    #[serde(default)]
    pub light: LightSpec,
    /// Where volume segments read the gradient they are lit with: `segment_midpoint` (default) or `sample_points`
    /// (a pre-integrated segment's back end, where the value is sampled: one fetch per segment on the CPU, the
    /// light moved by up to half a step). Not in `spectral_refractive`.
    #[serde(default)]
    pub shade_at: ShadeAt,
}

pub use spectravol_shared::render::shading::ShadeAt;

impl Default for LightingSpec {
    fn default() -> Self {
        let d = spectravol_shared::render::shading::Shading::default();
        LightingSpec {
            ambient: d.ambient,
            diffuse: d.diffuse,
            specular: d.specular,
            shininess: d.shininess,
            shadows: false,
            light: LightSpec::default(),
            shade_at: ShadeAt::default(),
        }
    }
}

fn default_ambient() -> f32 {
    LightingSpec::default().ambient
}
fn default_diffuse() -> f32 {
    LightingSpec::default().diffuse
}
fn default_specular() -> f32 {
    LightingSpec::default().specular
}
fn default_shininess() -> f32 {
    LightingSpec::default().shininess
}

/// The light: a direction toward it (none: the headlight, from the eye along every ray), in view space (x right, y
/// up, z toward the viewer; it turns with the camera) or world space (mm axes of the volume), and its colour.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightSpec {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub direction: Option<[f32; 3]>,
    #[serde(default)]
    pub space: LightSpace,
    /// Linear sRGB, each in 0..=1 (default white); in the spectral modes its reflectance spectrum.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rgb: Option<[f32; 3]>,
    /// Spectral modes: the light's spectrum relative to D65, one value in 0..=1 per band (instead of `rgb`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spectrum: Option<Vec<f32>>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LightSpace {
    #[default]
    View,
    World,
}

/// Largest accepted `lighting.shininess`.
pub use spectravol_shared::render::shading::MAX_SHININESS;

impl IsosurfaceSpec {
    fn validate(&self, field: &str) -> Result<(), FieldError> {
        finite(&format!("{field}.value"), self.value)?;
        unit_range(&format!("{field}.alpha"), self.alpha)?;
        for c in self.rgb {
            unit_range(&format!("{field}.rgb"), c)?;
        }
        if let Some(m) = &self.material {
            if m.is_empty() || m.len() > 64 {
                return Err(FieldError::invalid(
                    format!("{field}.material"),
                    "`material` must be a library material name (see GET /api/v1/materials)",
                ));
            }
        }
        Ok(())
    }
}

impl LightingSpec {
    fn validate(&self, bands: u32, mode: RenderMode) -> Result<(), FieldError> {
        for (name, v) in [
            ("lighting.ambient", self.ambient),
            ("lighting.diffuse", self.diffuse),
            ("lighting.specular", self.specular),
        ] {
            unit_range(name, v)?;
        }
        if self.shade_at == ShadeAt::SamplePoints && mode == RenderMode::SpectralRefractive {
            return Err(FieldError::invalid(
                "lighting.shade_at",
                "`sample_points` lights straight segments (modes rgba and spectral); spectral_refractive lights its \
                 segments at their midpoints",
            ));
        }
        finite("lighting.shininess", self.shininess)?;
        if !(0.0..=MAX_SHININESS).contains(&self.shininess) {
            return Err(FieldError::out_of_range(
                "lighting.shininess",
                format!("`lighting.shininess` must be in 0..={MAX_SHININESS}"),
            ));
        }
        if let Some(d) = self.light.direction {
            for c in d {
                finite("lighting.light.direction", c)?;
            }
            if d.iter().map(|c| c * c).sum::<f32>() < 1e-12 {
                return Err(FieldError::invalid(
                    "lighting.light.direction",
                    "`lighting.light.direction` must not be zero",
                ));
            }
        }
        if let Some(rgb) = self.light.rgb {
            for c in rgb {
                unit_range("lighting.light.rgb", c)?;
            }
        }
        if let Some(sp) = &self.light.spectrum {
            if mode == RenderMode::Rgba {
                return Err(FieldError::invalid(
                    "lighting.light.spectrum",
                    "`lighting.light.spectrum` applies to the spectral modes; use `rgb` in rgba mode",
                ));
            }
            if self.light.rgb.is_some() {
                return Err(FieldError::invalid(
                    "lighting.light.spectrum",
                    "give `lighting.light.spectrum` or `rgb`, not both",
                ));
            }
            if sp.len() != bands as usize {
                return Err(FieldError::invalid(
                    "lighting.light.spectrum",
                    format!(
                        "`lighting.light.spectrum` needs one value per band ({bands}), got {}",
                        sp.len()
                    ),
                ));
            }
            for &v in sp {
                unit_range("lighting.light.spectrum", v)?;
            }
        }
        Ok(())
    }
}

fn unit_range(field: &str, v: f32) -> Result<(), FieldError> {
    finite(field, v)?;
    if !(0.0..=1.0).contains(&v) {
        return Err(FieldError::out_of_range(
            field,
            format!("`{field}` must be in 0..=1, got {v}"),
        ));
    }
    Ok(())
}

pub use spectravol_shared::optics::km::KmComposition;
pub use spectravol_shared::render::Filtering;
pub use spectravol_shared::render::KmSampling;

pub const DEFAULT_STEP: f32 = 0.5;
pub const DEFAULT_BANDS: u32 = 31;
pub const MAX_BANDS: u32 = 64;
pub const DEFAULT_MAX_REFLECTIONS: u32 = 5;
pub const MAX_REFLECTIONS: u32 = 32;
pub const MAX_STEP: f32 = 16.0;
/// Half a voxel: below the sub-voxel sensitivity of refracting scenes (docs/benchmarks.md), at about the cost of
/// one path until the bands spread.
pub const DEFAULT_DISPERSION_TOLERANCE: f32 = 0.5;
pub use spectravol_shared::render::MAX_DISPERSION_TOLERANCE;
pub const DEFAULT_FOV_DEG: f32 = 30.0;
/// JPEG quality when `format` is `jpeg` and `quality` is not given.
pub const DEFAULT_JPEG_QUALITY: u8 = 85;
/// The largest side a lossless WebP image may have (the VP8L header's 14-bit width and height).
pub const MAX_WEBP_SIDE: u32 = 16384;
/// The largest side of a baseline JPEG (16-bit width and height in the frame header).
pub const MAX_JPEG_SIDE: u32 = 65535;
pub const MAX_TF_POINTS: usize = 256;

fn default_step() -> f32 {
    DEFAULT_STEP
}
fn default_bands() -> u32 {
    DEFAULT_BANDS
}
fn default_true() -> bool {
    true
}
fn default_max_reflections() -> u32 {
    DEFAULT_MAX_REFLECTIONS
}
fn default_dispersion_tolerance() -> f32 {
    DEFAULT_DISPERSION_TOLERANCE
}

impl RenderRequest {
    /// A request with every optional field at its default.
    pub fn new(dataset: impl Into<String>, width: u32, height: u32) -> Self {
        RenderRequest {
            dataset: dataset.into(),
            width,
            height,
            camera: None,
            mode: RenderMode::default(),
            step: DEFAULT_STEP,
            bands: DEFAULT_BANDS,
            renderer: RendererChoice::default(),
            shading: true,
            gradient: GradientMethod::default(),
            precomputed_gradients: false,
            transfer_function: None,
            preset: None,
            materials: None,
            background: None,
            max_reflections: DEFAULT_MAX_REFLECTIONS,
            dispersion_tolerance: DEFAULT_DISPERSION_TOLERANCE,
            km_sampling: KmSampling::default(),
            km_composition: KmComposition::default(),
            filtering: Filtering::default(),
            format: OutputFormat::default(),
            quality: None,
            style: RenderStyle::default(),
            isosurfaces: None,
            lighting: LightingSpec::default(),
        }
    }

    /// The encoding this request asks for, defaults resolved (meaningful once [`Self::validate`] passed).
    pub fn encoding(&self) -> FrameEncoding {
        FrameEncoding {
            format: self.format,
            quality: match self.format {
                OutputFormat::Jpeg => Some(
                    self.quality
                        .and_then(|q| u8::try_from(q).ok())
                        .unwrap_or(DEFAULT_JPEG_QUALITY),
                ),
                OutputFormat::Png | OutputFormat::Webp => None,
            },
        }
    }

    /// Checks everything that does not depend on the dataset or the material library.
    pub fn validate(&self, limits: &Limits) -> Result<(), FieldError> {
        if self.dataset.is_empty() {
            return Err(FieldError::invalid("dataset", "`dataset` must not be empty"));
        }
        for (field, v, max) in [
            ("width", self.width, limits.max_width),
            ("height", self.height, limits.max_height),
        ] {
            if v == 0 || v > max {
                return Err(FieldError::out_of_range(
                    field,
                    format!("`{field}` must be in 1..={max}, got {v}"),
                ));
            }
        }
        let pixels = u64::from(self.width) * u64::from(self.height);
        if pixels > limits.max_pixels {
            return Err(FieldError::out_of_range(
                "width",
                format!(
                    "width x height = {pixels} pixels exceeds the limit of {}",
                    limits.max_pixels
                ),
            ));
        }
        if let Some(camera) = &self.camera {
            camera.validate("camera")?;
        }
        finite("step", self.step)?;
        if !(self.step > 0.0 && self.step <= MAX_STEP) {
            return Err(FieldError::out_of_range(
                "step",
                format!("`step` must be in (0, {MAX_STEP}]"),
            ));
        }
        if !(1..=MAX_BANDS).contains(&self.bands) {
            return Err(FieldError::out_of_range(
                "bands",
                format!("`bands` must be in 1..={MAX_BANDS}"),
            ));
        }
        if self.max_reflections > MAX_REFLECTIONS {
            return Err(FieldError::out_of_range(
                "max_reflections",
                format!("`max_reflections` must be in 0..={MAX_REFLECTIONS}"),
            ));
        }
        finite("dispersion_tolerance", self.dispersion_tolerance)?;
        if !(0.0..=MAX_DISPERSION_TOLERANCE).contains(&self.dispersion_tolerance) {
            return Err(FieldError::out_of_range(
                "dispersion_tolerance",
                format!("`dispersion_tolerance` must be in 0..={MAX_DISPERSION_TOLERANCE} (voxels)"),
            ));
        }
        if let Some(tf) = &self.transfer_function {
            tf.validate("transfer_function")?;
        }
        if let Some(p) = &self.preset {
            if p.is_empty() || p.len() > 64 {
                return Err(FieldError::invalid(
                    "preset",
                    "`preset` must be a preset name (see GET /api/v1/presets)",
                ));
            }
        }
        if let Some(m) = &self.materials {
            m.validate("materials", self.bands)?;
        }
        if let Some(bg) = &self.background {
            bg.validate("background")?;
        }
        if let Some(isos) = &self.isosurfaces {
            if isos.is_empty() || isos.len() > MAX_ISOSURFACES {
                return Err(FieldError::out_of_range(
                    "isosurfaces",
                    format!(
                        "`isosurfaces` must hold 1..={MAX_ISOSURFACES} surfaces, got {}",
                        isos.len()
                    ),
                ));
            }
            for (i, iso) in isos.iter().enumerate() {
                iso.validate(&format!("isosurfaces[{i}]"))?;
            }
        }
        self.lighting.validate(self.bands, self.mode)?;
        if self.lighting.shadows && self.style == RenderStyle::Volume {
            return Err(FieldError::invalid(
                "lighting.shadows",
                "shadows fall from isosurfaces: use `style` isosurface or mixed",
            ));
        }
        if self.lighting.shadows && !self.shading {
            return Err(FieldError::invalid("lighting.shadows", "shadows need `shading`"));
        }
        if let Some(q) = self.quality {
            if self.format != OutputFormat::Jpeg {
                return Err(FieldError::invalid(
                    "quality",
                    format!(
                        "`quality` applies to `format` jpeg only; {} is lossless",
                        self.format.name()
                    ),
                ));
            }
            if !(1..=100).contains(&q) {
                return Err(FieldError::out_of_range(
                    "quality",
                    format!("`quality` must be in 1..=100, got {q}"),
                ));
            }
        }
        let max_side = match self.format {
            OutputFormat::Png => None,
            OutputFormat::Jpeg => Some(MAX_JPEG_SIDE),
            OutputFormat::Webp => Some(MAX_WEBP_SIDE),
        };
        if let Some(max) = max_side {
            for (field, v) in [("width", self.width), ("height", self.height)] {
                if v > max {
                    return Err(FieldError::out_of_range(
                        field,
                        format!("`{field}` must be at most {max} for `format` {}", self.format.name()),
                    ));
                }
            }
        }
        Ok(())
    }
}

/// How a frame is encoded for the response.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputFormat {
    /// Lossless, with an `sRGB` chunk (the default).
    #[default]
    Png,
    /// Lossy baseline JPEG at `quality`.
    Jpeg,
    /// Lossless WebP (VP8L). The pure-Rust encoder has no lossy mode.
    Webp,
}

impl OutputFormat {
    pub fn name(self) -> &'static str {
        match self {
            OutputFormat::Png => "png",
            OutputFormat::Jpeg => "jpeg",
            OutputFormat::Webp => "webp",
        }
    }

    /// The response's `Content-Type`.
    pub fn content_type(self) -> &'static str {
        match self {
            OutputFormat::Png => "image/png",
            OutputFormat::Jpeg => "image/jpeg",
            OutputFormat::Webp => "image/webp",
        }
    }
}

/// A request's encoding with its defaults resolved: `quality` is set for JPEG only.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub struct FrameEncoding {
    pub format: OutputFormat,
    pub quality: Option<u8>,
}

impl Default for FrameEncoding {
    fn default() -> Self {
        FrameEncoding {
            format: OutputFormat::Png,
            quality: None,
        }
    }
}

pub(crate) fn finite(field: &str, v: f32) -> Result<(), FieldError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(FieldError::not_finite(field))
    }
}

fn finite3(field: &str, v: [f32; 3]) -> Result<(), FieldError> {
    for (i, x) in v.iter().enumerate() {
        finite(&format!("{field}[{i}]"), *x)?;
    }
    Ok(())
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RenderMode {
    #[default]
    Rgba,
    Spectral,
    SpectralRefractive,
}

impl RenderMode {
    /// The name in requests.
    pub fn name(self) -> &'static str {
        match self {
            RenderMode::Rgba => "rgba",
            RenderMode::Spectral => "spectral",
            RenderMode::SpectralRefractive => "spectral_refractive",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RendererChoice {
    #[default]
    Auto,
    Gpu,
    Cpu,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GradientMethod {
    #[default]
    Central,
    Sobel,
}

// ---------------------------------------------------------------------------------------------------------------
// Camera

/// Either an orbit around a target (`azimuth_deg`, `elevation_deg`, `distance`) or an explicit look-at
/// (`eye`, `target`, `up`). Lengths are in the renderer's world units (the shared crate's camera convention).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum CameraSpec {
    Orbit(OrbitCamera),
    LookAt(LookAtCamera),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OrbitCamera {
    pub azimuth_deg: f32,
    pub elevation_deg: f32,
    pub distance: f32,
    /// Orbit centre; the volume centre when omitted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<[f32; 3]>,
    /// Vertical field of view (perspective) in degrees; default 30.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fov_deg: Option<f32>,
    #[serde(default)]
    pub orthographic: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LookAtCamera {
    pub eye: [f32; 3],
    pub target: [f32; 3],
    pub up: [f32; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fov_deg: Option<f32>,
    #[serde(default)]
    pub orthographic: bool,
}

impl Default for CameraSpec {
    fn default() -> Self {
        CameraSpec::Orbit(OrbitCamera {
            azimuth_deg: 30.0,
            elevation_deg: 20.0,
            distance: 2.5,
            target: None,
            fov_deg: None,
            orthographic: false,
        })
    }
}

impl<'de> Deserialize<'de> for CameraSpec {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = Value::deserialize(d)?;
        match &v {
            // The presence of `eye` picks the look-at form; everything else is checked by that form's fields.
            Value::Object(m) if m.contains_key("eye") => nested(v).map(CameraSpec::LookAt),
            Value::Object(_) => nested(v).map(CameraSpec::Orbit),
            other => Err(D::Error::custom(format!(
                "expected an object {{azimuth_deg, elevation_deg, distance, ...}} or {{eye, target, up, ...}}, got {}",
                kind_of(other)
            ))),
        }
    }
}

impl CameraSpec {
    pub fn fov_deg(&self) -> f32 {
        match self {
            CameraSpec::Orbit(c) => c.fov_deg,
            CameraSpec::LookAt(c) => c.fov_deg,
        }
        .unwrap_or(DEFAULT_FOV_DEG)
    }

    pub fn orthographic(&self) -> bool {
        match self {
            CameraSpec::Orbit(c) => c.orthographic,
            CameraSpec::LookAt(c) => c.orthographic,
        }
    }

    pub fn validate(&self, prefix: &str) -> Result<(), FieldError> {
        let f = |name: &str| format!("{prefix}.{name}");
        let fov = match self {
            CameraSpec::Orbit(c) => {
                finite(&f("azimuth_deg"), c.azimuth_deg)?;
                finite(&f("elevation_deg"), c.elevation_deg)?;
                finite(&f("distance"), c.distance)?;
                // The poles are excluded: the view direction would be parallel to the up axis.
                if !(c.elevation_deg > -90.0 && c.elevation_deg < 90.0) {
                    return Err(FieldError::out_of_range(
                        f("elevation_deg"),
                        "`elevation_deg` must be in (-90, 90)",
                    ));
                }
                if !(c.distance > 0.0 && c.distance <= 1e4) {
                    return Err(FieldError::out_of_range(
                        f("distance"),
                        "`distance` must be in (0, 10000]",
                    ));
                }
                if let Some(t) = c.target {
                    finite3(&f("target"), t)?;
                }
                c.fov_deg
            }
            CameraSpec::LookAt(c) => {
                finite3(&f("eye"), c.eye)?;
                finite3(&f("target"), c.target)?;
                finite3(&f("up"), c.up)?;
                let dir = [c.target[0] - c.eye[0], c.target[1] - c.eye[1], c.target[2] - c.eye[2]];
                let dir_len2 = dot(dir, dir);
                if dir_len2 <= 1e-12 || !dir_len2.is_finite() {
                    return Err(FieldError::invalid(f("target"), "`eye` and `target` must differ"));
                }
                let up_len2 = dot(c.up, c.up);
                if up_len2 <= 1e-12 || !up_len2.is_finite() {
                    return Err(FieldError::invalid(f("up"), "`up` must be a non-zero vector"));
                }
                let cross = [
                    dir[1] * c.up[2] - dir[2] * c.up[1],
                    dir[2] * c.up[0] - dir[0] * c.up[2],
                    dir[0] * c.up[1] - dir[1] * c.up[0],
                ];
                // sin^2 of the angle between view direction and up; too small means no usable camera frame.
                if dot(cross, cross) <= 1e-8 * dir_len2 * up_len2 {
                    return Err(FieldError::invalid(
                        f("up"),
                        "`up` must not be parallel to the view direction",
                    ));
                }
                c.fov_deg
            }
        };
        if let Some(fov) = fov {
            finite(&f("fov_deg"), fov)?;
            if !(fov > 0.0 && fov < 180.0) {
                return Err(FieldError::out_of_range(f("fov_deg"), "`fov_deg` must be in (0, 180)"));
            }
        }
        Ok(())
    }
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

// ---------------------------------------------------------------------------------------------------------------
// Transfer functions

/// RGBA transfer function: control points in data units, linear RGB, opacity in [0, 1].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransferFunctionSpec {
    pub points: Vec<TfPoint>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TfPoint {
    pub value: f32,
    pub rgb: [f32; 3],
    pub alpha: f32,
}

fn check_point_count(field: &str, n: usize) -> Result<(), FieldError> {
    if n == 0 || n > MAX_TF_POINTS {
        return Err(FieldError::out_of_range(
            field,
            format!("needs 1..={MAX_TF_POINTS} points, got {n}"),
        ));
    }
    Ok(())
}

impl TransferFunctionSpec {
    pub fn validate(&self, prefix: &str) -> Result<(), FieldError> {
        check_point_count(&format!("{prefix}.points"), self.points.len())?;
        for (i, p) in self.points.iter().enumerate() {
            let base = format!("{prefix}.points[{i}]");
            finite(&format!("{base}.value"), p.value)?;
            finite3(&format!("{base}.rgb"), p.rgb)?;
            finite(&format!("{base}.alpha"), p.alpha)?;
            if p.rgb.iter().any(|c| *c < 0.0) {
                return Err(FieldError::out_of_range(
                    format!("{base}.rgb"),
                    "colour components must be >= 0",
                ));
            }
            if !(0.0..=1.0).contains(&p.alpha) {
                return Err(FieldError::out_of_range(
                    format!("{base}.alpha"),
                    "`alpha` must be in [0, 1]",
                ));
            }
        }
        Ok(())
    }

    /// The points sorted by value (stable, so equal values keep their order and may form a step).
    pub fn sorted(&self) -> TransferFunctionSpec {
        let mut points = self.points.clone();
        points.sort_by(|a, b| a.value.total_cmp(&b.value));
        TransferFunctionSpec { points }
    }
}

/// Material transfer function: data value -> material (library name or inline spectra).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialsSpec {
    pub points: Vec<MaterialPoint>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialPoint {
    pub value: f32,
    /// Omitted (or null): the material derived from the transfer function at `value`.
    #[serde(
        default = "MaterialRef::from_transfer_function",
        skip_serializing_if = "MaterialRef::is_from_transfer_function"
    )]
    pub material: MaterialRef,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum MaterialRef {
    /// A name from `GET /api/v1/materials`.
    Library(String),
    Inline(InlineMaterial),
    /// The material derived from the request's transfer function at the point's value, as for a spectral request
    /// without materials (a point given without a material). Replaced by inline materials when the job is
    /// prepared, so renderers never see it.
    FromTransferFunction,
}

impl MaterialRef {
    /// The reference a point without a material has.
    pub fn from_transfer_function() -> Self {
        MaterialRef::FromTransferFunction
    }

    pub fn is_from_transfer_function(&self) -> bool {
        matches!(self, MaterialRef::FromTransferFunction)
    }
}

impl<'de> Deserialize<'de> for MaterialRef {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = Value::deserialize(d)?;
        match v {
            Value::String(s) => Ok(MaterialRef::Library(s)),
            v @ Value::Object(_) => nested(v).map(MaterialRef::Inline),
            Value::Null => Ok(MaterialRef::FromTransferFunction),
            other => Err(D::Error::custom(format!(
                "expected a material name, an object {{k, s, ior}} or null (derived from the transfer function), got {}",
                kind_of(&other)
            ))),
        }
    }
}

/// Kubelka-Munk absorption `k` and scattering `s` in 1/mm, one value per band of the request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InlineMaterial {
    pub k: Vec<f32>,
    pub s: Vec<f32>,
    /// Index of refraction; 1 (no refraction) when omitted.
    #[serde(default)]
    pub ior: IorSpec,
}

/// Index of refraction: a constant or a dispersion model (wavelength in micrometres).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum IorSpec {
    Constant(f32),
    Model(IorModel),
}

impl Default for IorSpec {
    fn default() -> Self {
        IorSpec::Constant(1.0)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum IorModel {
    /// n^2 = 1 + sum_i b_i l^2 / (l^2 - c_i), l in um, c_i in um^2.
    Sellmeier { b: [f32; 3], c: [f32; 3] },
    /// n = a + b / l^2 + c / l^4, l in um.
    Cauchy {
        a: f32,
        b: f32,
        #[serde(default)]
        c: f32,
    },
}

impl<'de> Deserialize<'de> for IorSpec {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = Value::deserialize(d)?;
        match &v {
            Value::Number(_) => nested(v).map(IorSpec::Constant),
            Value::Object(_) => nested(v).map(IorSpec::Model),
            other => Err(D::Error::custom(format!(
                "expected a number or {{\"sellmeier\": {{b, c}}}} or {{\"cauchy\": {{a, b, c}}}}, got {}",
                kind_of(other)
            ))),
        }
    }
}

impl IorSpec {
    fn validate(&self, field: &str) -> Result<(), FieldError> {
        match self {
            IorSpec::Constant(n) => {
                finite(field, *n)?;
                if !(1.0..=4.0).contains(n) {
                    return Err(FieldError::out_of_range(field, "index of refraction must be in [1, 4]"));
                }
            }
            IorSpec::Model(IorModel::Sellmeier { b, c }) => {
                finite3(&format!("{field}.sellmeier.b"), *b)?;
                finite3(&format!("{field}.sellmeier.c"), *c)?;
            }
            IorSpec::Model(IorModel::Cauchy { a, b, c }) => {
                finite(&format!("{field}.cauchy.a"), *a)?;
                finite(&format!("{field}.cauchy.b"), *b)?;
                finite(&format!("{field}.cauchy.c"), *c)?;
                if !(1.0..=4.0).contains(a) {
                    return Err(FieldError::out_of_range(
                        format!("{field}.cauchy.a"),
                        "`a` must be in [1, 4]",
                    ));
                }
            }
        }
        Ok(())
    }
}

impl MaterialsSpec {
    pub fn validate(&self, prefix: &str, bands: u32) -> Result<(), FieldError> {
        check_point_count(&format!("{prefix}.points"), self.points.len())?;
        for (i, p) in self.points.iter().enumerate() {
            let base = format!("{prefix}.points[{i}]");
            finite(&format!("{base}.value"), p.value)?;
            match &p.material {
                MaterialRef::Library(name) => {
                    if name.is_empty() {
                        return Err(FieldError::invalid(
                            format!("{base}.material"),
                            "material name is empty",
                        ));
                    }
                }
                MaterialRef::Inline(m) => {
                    for (name, v) in [("k", &m.k), ("s", &m.s)] {
                        let field = format!("{base}.material.{name}");
                        if v.len() != bands as usize {
                            return Err(FieldError::invalid(
                                field,
                                format!("`{name}` needs one value per band ({bands}), got {}", v.len()),
                            ));
                        }
                        for (j, x) in v.iter().enumerate() {
                            finite(&format!("{field}[{j}]"), *x)?;
                            if *x < 0.0 {
                                return Err(FieldError::out_of_range(format!("{field}[{j}]"), "must be >= 0 (1/mm)"));
                            }
                        }
                    }
                    m.ior.validate(&format!("{base}.material.ior"))?;
                }
                MaterialRef::FromTransferFunction => {}
            }
        }
        Ok(())
    }

    pub fn sorted(&self) -> MaterialsSpec {
        let mut points = self.points.clone();
        points.sort_by(|a, b| a.value.total_cmp(&b.value));
        MaterialsSpec { points }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Background

/// Linear RGB colour or a named pattern.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Background {
    Color([f32; 3]),
    Pattern(BackgroundPattern),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackgroundPattern {
    Squares,
    Checker,
    White,
    Black,
}

impl Default for Background {
    fn default() -> Self {
        Background::Pattern(BackgroundPattern::Black)
    }
}

impl<'de> Deserialize<'de> for Background {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = Value::deserialize(d)?;
        match &v {
            Value::String(_) => nested(v).map(Background::Pattern),
            Value::Array(_) => nested(v).map(Background::Color),
            other => Err(D::Error::custom(format!(
                "expected [r, g, b] or one of \"squares\", \"checker\", \"white\", \"black\", got {}",
                kind_of(other)
            ))),
        }
    }
}

impl Background {
    fn validate(&self, field: &str) -> Result<(), FieldError> {
        if let Background::Color(c) = self {
            finite3(field, *c)?;
            if c.iter().any(|x| *x < 0.0) {
                return Err(FieldError::out_of_range(field, "colour components must be >= 0"));
            }
        }
        Ok(())
    }

    /// Parses the query-string form: a pattern name or `r,g,b`.
    pub fn parse(s: &str) -> Option<Background> {
        if let Ok(p) = serde_json::from_value::<BackgroundPattern>(Value::String(s.to_string())) {
            return Some(Background::Pattern(p));
        }
        let parts: Vec<f32> = s
            .split(',')
            .map(|p| p.trim().parse::<f32>())
            .collect::<Result<_, _>>()
            .ok()?;
        <[f32; 3]>::try_from(parts).ok().map(Background::Color)
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Responses

/// Compact summary of the settings a render actually used (the `X-Settings` header).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RenderSettings {
    pub mode: RenderMode,
    pub bands: u32,
    pub step: f32,
    /// The backend that ran: `gpu` or `cpu`.
    pub renderer: String,
    pub width: u32,
    pub height: u32,
    /// Voxels; only in the `spectral_refractive` mode.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dispersion_tolerance: Option<f32>,
    /// Spectral modes: how layers were sampled (`point` in the refractive mode where a material bends light,
    /// whatever was asked).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub km_sampling: Option<KmSampling>,
    /// Spectral modes: how layers were composed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub km_composition: Option<KmComposition>,
    /// The encoding of the body.
    #[serde(default)]
    pub format: OutputFormat,
    /// JPEG only: the quality it was encoded at.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quality: Option<u8>,
    /// Spectral modes: where the materials came from (`request`, `preset`, `dataset` or `transfer_function`,
    /// derived from the transfer function in use).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub materials: Option<crate::service::derived::MaterialsSource>,
    /// What the frame shows.
    #[serde(default)]
    pub style: RenderStyle,
    /// Surface styles: how many isosurfaces were drawn (the request's or the dataset's defaults).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub isosurfaces: Option<usize>,
}
