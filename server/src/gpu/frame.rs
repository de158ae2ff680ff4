//! The renderer's input: plain data, no optics code. A later step fills it from the `shared` crate.
//!
//! # Conventions (the CPU reference must follow the same)
//! * Volume: `voxels[(z * dims[1] + y) * dims[0] + x]`; a box centred at the origin with extent `dims * spacing_mm`
//!   (mm). Texture coordinate `tc = (p - box_min) / extent`, voxel centres at `(i + 0.5) / dims`, trilinear
//!   filtering, clamp to edge. Scalars are normalised to [0, 1] (u8 / 255, u16 / 65535).
//! * Table position of a scalar `s` with `E` entries: `x = s * (E - 1)`, linear interpolation between entries
//!   `floor(x)` and `floor(x) + 1` (clamped). Entry `e` stands for the scalar `e / (E - 1)`.
//! * Rays: for pixel (px, py) of W x H, `u = 2 (px + 0.5) / W - 1`, `v = 2 (py + 0.5) / H - 1`; perspective:
//!   origin `eye`, direction `normalize(forward + u right - v up)`; orthographic: origin `eye + u right - v up`,
//!   direction `normalize(forward)`. `right` and `up` carry the image-plane half-extent as their length.
//! * RGBA mode: segment i spans `[t_enter + i step, t_enter + (i + 1) step]`, only whole segments inside the box;
//!   the pre-integrated entry for (front, back) scalars is `rgba[back * size + front]` (premultiplied, for a segment
//!   of length `step_mm`), bilinearly interpolated by hand in both scalars. Front-to-back:
//!   `acc += (1 - acc.a) * seg`; finally `rgb = acc.rgb + (1 - acc.a) * background`.
//! * Spectral mode: layer i has thickness `step_mm`, is centred at `t_enter + (i + 0.5) step` and takes every centre
//!   strictly inside the box (`ceil(len / step - 0.5)` layers); its R/T come from the scalar at the centre.
//!   KM composition front to back (`1 - R1 R2` computed as `(1 - R1) + R1 (1 - R2)`), then the opaque background
//!   (eq. 4), then `rgb = sum_b R_b * weights[b]`.
//! * Shading (one formula for both modes): `f = clamp(ambient + diffuse * |dot(n, l)|, 0, 1)` with `n` the unit
//!   gradient and `l` the unit light direction (towards the light; headlight = `-forward`); a gradient shorter than
//!   1e-6 (per mm of normalised scalar) counts as `|dot(n, l)| = 1`. RGBA: `seg.rgb *= f` (alpha unchanged), the
//!   gradient taken at the segment's back end. Spectral: `R_layer *= f` in every band (T unchanged), gradient at
//!   the layer centre. Gradients: central differences one voxel either side (on the fly) or precomputed at voxel
//!   centres (one-sided at the border) and filtered.
//! * Refraction: samples at `entry + (i + 0.5) step` along the current direction while inside the volume; at each
//!   sample the IOR (interpolated like the tables, starting from n = 1 outside) is compared with the previous one
//!   and the direction bent (eq. 8/9), then the layer (K, S, thickness step) is added; a ray leaving the volume
//!   sees the background of its pixel.
//! * Early termination: RGBA when `acc.a > 1 - eps`, spectral when `max_b T < eps`.
//! * Output: 8-bit sRGB (IEC 61966-2-1 curve) encoded in the shader; NaN -> 0, values clamped to [0, 1], alpha 255.

use super::shaders::{FrameParams, GradientMode, ShaderMode, ShaderVariant, MAX_BANDS};
use super::GpuError;

/// Voxel values, x fastest.
#[derive(Debug, Clone, Copy)]
pub enum Voxels<'a> {
    U8(&'a [u8]),
    U16(&'a [u16]),
}

impl Voxels<'_> {
    pub fn len(&self) -> usize {
        match self {
            Voxels::U8(v) => v.len(),
            Voxels::U16(v) => v.len(),
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Normalised value of voxel `i`.
    pub fn normalised(&self, i: usize) -> f32 {
        match self {
            Voxels::U8(v) => v[i] as f32 / 255.0,
            Voxels::U16(v) => v[i] as f32 / 65535.0,
        }
    }
}

/// A dataset. Volumes stay resident on the GPU keyed by `dataset_id`: the same id must mean the same voxels.
#[derive(Debug, Clone, Copy)]
pub struct VolumeDesc<'a> {
    pub dataset_id: u64,
    pub dims: [u32; 3],
    pub spacing_mm: [f32; 3],
    pub voxels: Voxels<'a>,
}

impl VolumeDesc<'_> {
    pub fn extent_mm(&self) -> [f32; 3] {
        [0, 1, 2].map(|i| self.dims[i] as f32 * self.spacing_mm[i])
    }
    pub fn box_min(&self) -> [f32; 3] {
        self.extent_mm().map(|e| -0.5 * e)
    }
    pub fn voxel_count(&self) -> usize {
        self.dims.iter().map(|&d| d as usize).product()
    }
}

/// Camera as a basis; see the module docs for the ray formula.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraBasis {
    pub eye: [f32; 3],
    pub forward: [f32; 3],
    /// Right vector scaled to the half-width of the image plane (at distance 1 along `forward` for perspective).
    pub right: [f32; 3],
    /// Up vector scaled to the half-height of the image plane.
    pub up: [f32; 3],
    pub orthographic: bool,
}

/// Diffuse shading with a directional light.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shading {
    pub ambient: f32,
    pub diffuse: f32,
    /// Towards the light; `None` = headlight (`-forward`).
    pub light_dir: Option<[f32; 3]>,
    pub gradients: GradientMode,
}

#[derive(Debug, Clone, Copy)]
pub enum RgbBackground<'a> {
    /// Linear sRGB.
    Color([f32; 3]),
    /// Linear sRGB per pixel, row-major, exactly width x height.
    Image(&'a [[f32; 3]]),
}

#[derive(Debug, Clone, Copy)]
pub enum SpectralBackground<'a> {
    /// Reflectance per band (`bands` values).
    Constant(&'a [f32]),
    /// Reflectance per pixel and band: `[(py * width + px) * bands + b]`.
    Image(&'a [f32]),
}

/// Pre-integrated premultiplied RGBA for segments of the scene's step: `rgba[back * size + front]`.
#[derive(Debug, Clone, Copy)]
pub struct PreIntegrationTable<'a> {
    pub size: u32,
    pub rgba: &'a [[f32; 4]],
}

/// KM reflectance and transmittance of a layer of exactly the scene's step, `[entry * bands + band]`.
#[derive(Debug, Clone, Copy)]
pub struct KmTable<'a> {
    pub entries: u32,
    pub r: &'a [f32],
    pub t: &'a [f32],
}

/// Refractive material per scalar entry, `[entry * bands + band]`; K and S in 1/mm.
#[derive(Debug, Clone, Copy)]
pub struct RefractiveMaterial<'a> {
    pub entries: u32,
    pub ior: &'a [f32],
    pub k: &'a [f32],
    pub s: &'a [f32],
    /// Total internal reflections per ray (per band path when dispersive); afterwards rays go straight.
    pub max_reflections: u32,
}

impl RefractiveMaterial<'_> {
    pub const DEFAULT_MAX_REFLECTIONS: u32 = 5;

    /// True when some entry's IOR differs between bands: every band then needs its own path.
    pub fn is_dispersive(&self, bands: u32) -> bool {
        let b = bands as usize;
        b > 0
            && self
                .ior
                .chunks(b)
                .any(|c| c.iter().any(|&n| (n - c[0]).abs() > 1e-7 || n.is_nan()))
    }
}

#[derive(Debug, Clone, Copy)]
pub enum SpectralMaterial<'a> {
    /// Straight rays, packed R/T table.
    Km(KmTable<'a>),
    /// Refraction (and dispersion when the IOR varies per band), layers evaluated in-shader.
    Refractive(RefractiveMaterial<'a>),
}

#[derive(Debug, Clone, Copy)]
pub enum Optics<'a> {
    Rgba {
        table: PreIntegrationTable<'a>,
        background: RgbBackground<'a>,
    },
    Spectral {
        bands: u32,
        material: SpectralMaterial<'a>,
        /// Linear sRGB per band, `rgb = sum_b R_b * weights[b]`, adapted so a perfect white gives (1, 1, 1).
        weights: &'a [[f32; 3]],
        background: SpectralBackground<'a>,
    },
}

/// Everything one frame needs.
#[derive(Debug, Clone, Copy)]
pub struct GpuScene<'a> {
    pub volume: VolumeDesc<'a>,
    pub camera: CameraBasis,
    pub step_mm: f32,
    pub max_steps: u32,
    pub termination_epsilon: f32,
    pub shading: Option<Shading>,
    /// Per table entry: true if the material at that scalar is fully transparent (RGBA: opacity 0; KM: R = 0 and
    /// T = 1; refractive: additionally IOR 1). Enables brick-based empty-space skipping.
    pub transparent_entries: Option<&'a [bool]>,
    pub optics: Optics<'a>,
}

impl GpuScene<'_> {
    pub const DEFAULT_TERMINATION_EPSILON: f32 = 1e-3;
    /// Voxels per brick edge of the empty-space grid.
    pub const BRICK_SIZE: u32 = 8;

    /// Entries of the active table (RGBA: its side).
    pub fn entries(&self) -> u32 {
        match &self.optics {
            Optics::Rgba { table, .. } => table.size,
            Optics::Spectral { material, .. } => match material {
                SpectralMaterial::Km(t) => t.entries,
                SpectralMaterial::Refractive(m) => m.entries,
            },
        }
    }

    pub fn bands(&self) -> u32 {
        match &self.optics {
            Optics::Rgba { .. } => 0,
            Optics::Spectral { bands, .. } => *bands,
        }
    }

    /// The shader specialisation this scene needs.
    pub fn variant(&self) -> ShaderVariant {
        let mode = match &self.optics {
            Optics::Rgba { .. } => ShaderMode::Rgba,
            Optics::Spectral { bands, material, .. } => match material {
                SpectralMaterial::Km(_) => ShaderMode::Km { bands: *bands },
                SpectralMaterial::Refractive(m) if m.is_dispersive(*bands) => {
                    ShaderMode::KmDispersive { bands: *bands }
                }
                SpectralMaterial::Refractive(_) => ShaderMode::KmRefract { bands: *bands },
            },
        };
        let gradients = self.shading.map(|s| s.gradients).unwrap_or_default();
        ShaderVariant::new(
            mode,
            self.shading.is_some(),
            gradients,
            self.transparent_entries.is_some(),
        )
    }

    /// Checks sizes and values a request could get wrong, before anything touches the GPU.
    pub fn validate(&self, width: u32, height: u32) -> Result<(), GpuError> {
        let bad = |m: String| Err(GpuError::InvalidScene(m));
        if width == 0 || height == 0 {
            return bad(format!("image size {width}x{height}"));
        }
        let v = &self.volume;
        if v.dims.contains(&0) {
            return bad(format!("volume dims {:?}", v.dims));
        }
        if v.voxels.len() != v.voxel_count() {
            return bad(format!("{} voxels for dims {:?}", v.voxels.len(), v.dims));
        }
        if v.spacing_mm.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return bad(format!("voxel spacing {:?}", v.spacing_mm));
        }
        if !(self.step_mm.is_finite() && self.step_mm > 0.0) {
            return bad(format!("step {}", self.step_mm));
        }
        if self.max_steps == 0 {
            return bad("max_steps 0".into());
        }
        if !self.termination_epsilon.is_finite() {
            return bad("termination epsilon".into());
        }
        let c = &self.camera;
        if [c.eye, c.forward, c.right, c.up]
            .iter()
            .flatten()
            .any(|x| !x.is_finite())
        {
            return bad("non-finite camera".into());
        }
        if c.forward.iter().all(|&x| x == 0.0) {
            return bad("zero camera forward".into());
        }
        if let Some(s) = &self.shading {
            if !(s.ambient.is_finite() && s.diffuse.is_finite()) {
                return bad("shading coefficients".into());
            }
            if let Some(l) = s.light_dir {
                if l.iter().any(|x| !x.is_finite()) || l.iter().all(|&x| x == 0.0) {
                    return bad("light direction".into());
                }
            }
        }
        let entries = self.entries() as usize;
        if entries == 0 {
            return bad("table with 0 entries".into());
        }
        if let Some(t) = self.transparent_entries {
            if t.len() != entries {
                return bad(format!("{} transparency flags for {entries} entries", t.len()));
            }
        }
        let pixels = width as usize * height as usize;
        match &self.optics {
            Optics::Rgba { table, background } => {
                if table.rgba.len() != entries * entries {
                    return bad(format!("pre-integration table {} != {entries}^2", table.rgba.len()));
                }
                if let RgbBackground::Image(img) = background {
                    if img.len() != pixels {
                        return bad(format!("background image {} != {pixels} pixels", img.len()));
                    }
                }
            }
            Optics::Spectral {
                bands,
                material,
                weights,
                background,
            } => {
                let b = *bands as usize;
                if *bands == 0 || *bands > MAX_BANDS {
                    return bad(format!("band count {bands}"));
                }
                if weights.len() != b {
                    return bad(format!("{} colour weights for {b} bands", weights.len()));
                }
                let want = match background {
                    SpectralBackground::Constant(_) => b,
                    SpectralBackground::Image(_) => b * pixels,
                };
                let have = match background {
                    SpectralBackground::Constant(v) | SpectralBackground::Image(v) => v.len(),
                };
                if have != want {
                    return bad(format!("background has {have} values, needs {want}"));
                }
                let n = entries * b;
                match material {
                    SpectralMaterial::Km(t) => {
                        if t.r.len() != n || t.t.len() != n {
                            return bad(format!("KM table needs {n} values per quantity"));
                        }
                    }
                    SpectralMaterial::Refractive(m) => {
                        if m.ior.len() != n || m.k.len() != n || m.s.len() != n {
                            return bad(format!("refractive tables need {n} values per quantity"));
                        }
                        if m.ior.iter().any(|x| !(x.is_finite() && *x > 0.0)) {
                            return bad("IOR must be finite and positive".into());
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// The uniform block for this frame (`bricks` from the empty-space grid when skipping).
    pub fn params(&self, width: u32, height: u32, bricks: [u32; 3]) -> FrameParams {
        let v = &self.volume;
        let fwd = normalize(self.camera.forward);
        let (ambient, diffuse, light) = match &self.shading {
            Some(s) => (
                s.ambient,
                s.diffuse,
                s.light_dir.map(normalize).unwrap_or([-fwd[0], -fwd[1], -fwd[2]]),
            ),
            None => (1.0, 0.0, [-fwd[0], -fwd[1], -fwd[2]]),
        };
        let max_reflections = match &self.optics {
            Optics::Spectral {
                material: SpectralMaterial::Refractive(m),
                ..
            } => m.max_reflections,
            _ => 0,
        };
        FrameParams {
            eye: self.camera.eye,
            ortho: self.camera.orthographic as u32,
            forward: self.camera.forward,
            step_mm: self.step_mm,
            right: self.camera.right,
            max_steps: self.max_steps,
            up: self.camera.up,
            term_eps: self.termination_epsilon,
            box_min: v.box_min(),
            entries: self.entries(),
            box_extent: v.extent_mm(),
            max_reflections,
            light_dir: light,
            ambient,
            voxel_mm: v.spacing_mm,
            diffuse,
            dims: v.dims,
            brick_size: Self::BRICK_SIZE,
            bricks,
            bg_is_image: match &self.optics {
                Optics::Rgba { background, .. } => matches!(background, RgbBackground::Image(_)) as u32,
                Optics::Spectral { background, .. } => matches!(background, SpectralBackground::Image(_)) as u32,
            },
            width,
            height,
            _pad: [0; 2],
        }
    }
}

fn normalize(v: [f32; 3]) -> [f32; 3] {
    let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if l > 0.0 && l.is_finite() {
        v.map(|x| x / l)
    } else {
        [0.0, 0.0, 1.0]
    }
}
