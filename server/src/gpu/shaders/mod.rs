//! WGSL ray casters, specialised per scene.
//!
//! The sources are WGSL files with `//#if FLAG` / `//#else` / `//#endif` lines, assembled per [`ShaderVariant`]
//! by [`shader_source`]: a generated header (band constants, the [`FrameParams`] uniform, only the bindings the
//! variant uses) followed by one file per concern. A variant without a flag contains none of its code, so e.g. a
//! scene without refraction carries no refraction code and specialised constants let the compiler unroll the band
//! loops. Every shader mirrors the CPU reference in `spectravol_shared::render` line by line; the tables come from
//! the `shared` crate unchanged (shaders only read them).
//!
//! Bindings (group 0): 0 params (uniform), 1 volume (normalised f32 per voxel, x fastest), 2 gradient texture
//! (Rgba32Float, precomputed gradients), 3 output (texture_storage_2d<r32uint, write>, packed RGBA8 sRGB), 4 mode
//! table (pre-integration RGBA or packed f16 KM pairs), 5 background texels (mean last), 6 band colour weights,
//! 7 index of refraction per entry, 8 empty bricks; see [`shader_source`] for which variant declares which.

use std::fmt::Write as _;

const COMMON: &str = include_str!("common.wgsl");
const GRADIENT: &str = include_str!("gradient.wgsl");
const ESS: &str = include_str!("ess.wgsl");
const RGBA: &str = include_str!("rgba.wgsl");
const KM: &str = include_str!("km.wgsl");
const KM_MARCH: &str = include_str!("km_march.wgsl");
const REFRACT_MARCH: &str = include_str!("refract_march.wgsl");

/// Compute shader entry point of every variant.
pub const ENTRY_POINT: &str = "main";
/// Workgroup size (x and y) of every variant.
pub const WORKGROUP: u32 = 8;
/// Band counts [`ShaderVariant::all`] enumerates; any count in 1..=64 compiles.
pub const REPRESENTATIVE_BANDS: [u32; 4] = [4, 8, 16, 31];
/// Largest supported band count.
pub const MAX_BANDS: u32 = spectravol_shared::spectrum::MAX_BANDS as u32;

/// naga capabilities the shaders need: `unpack2x16float` (wgpu enables it with the downlevel flag
/// `SHADER_F16_IN_F32`, present on Vulkan, Metal and DX12).
pub const REQUIRED_CAPABILITIES: naga::valid::Capabilities = naga::valid::Capabilities::SHADER_FLOAT16_IN_FLOAT32;

/// What a ray accumulates and how it travels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ShaderMode {
    /// Pre-integrated RGBA transfer function, straight rays.
    Rgba,
    /// Kubelka-Munk bands from the packed f16 R/T table, straight rays.
    Km { bands: u32 },
    /// KM with refraction by a wavelength-independent index: one path for all bands, never splits.
    KmRefract { bands: u32 },
    /// KM with a per-band index: the bundle splits into per-band paths where the bands disagree.
    KmDispersive { bands: u32 },
}

impl ShaderMode {
    pub fn bands(self) -> u32 {
        match self {
            ShaderMode::Rgba => 0,
            ShaderMode::Km { bands } | ShaderMode::KmRefract { bands } | ShaderMode::KmDispersive { bands } => bands,
        }
    }
    pub fn refracts(self) -> bool {
        matches!(self, ShaderMode::KmRefract { .. } | ShaderMode::KmDispersive { .. })
    }
}

/// Where gradients (for shading and refraction) come from; mirrors `shared::render::scene::Gradients`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum GradientMode {
    /// The scene's precomputed gradient volume, uploaded once per dataset, trilinearly filtered in the shader.
    Precomputed,
    /// Central differences of trilinear samples one voxel either side.
    #[default]
    CentralDifference,
    /// Sobel stencil of trilinear samples.
    Sobel,
}

/// One specialisation of the ray caster; the pipeline cache key.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ShaderVariant {
    pub mode: ShaderMode,
    pub shading: bool,
    pub gradients: GradientMode,
    pub empty_space_skipping: bool,
}

impl ShaderVariant {
    /// Builds a variant; the gradient mode is dropped (set to the default) when nothing uses gradients, so equal
    /// shaders have equal keys.
    pub fn new(mode: ShaderMode, shading: bool, gradients: GradientMode, empty_space_skipping: bool) -> Self {
        let mut v = Self {
            mode,
            shading,
            gradients,
            empty_space_skipping,
        };
        if !v.needs_gradient() {
            v.gradients = GradientMode::default();
        }
        v
    }

    pub fn needs_gradient(&self) -> bool {
        self.shading || self.mode.refracts()
    }

    pub fn uses_gradient_texture(&self) -> bool {
        self.needs_gradient() && self.gradients == GradientMode::Precomputed
    }

    /// Every distinct variant, for the band counts in [`REPRESENTATIVE_BANDS`].
    pub fn all() -> Vec<ShaderVariant> {
        let mut modes = vec![ShaderMode::Rgba];
        for bands in REPRESENTATIVE_BANDS {
            modes.push(ShaderMode::Km { bands });
            modes.push(ShaderMode::KmRefract { bands });
            modes.push(ShaderMode::KmDispersive { bands });
        }
        let mut out = Vec::new();
        for mode in modes {
            for shading in [false, true] {
                for gradients in [
                    GradientMode::Precomputed,
                    GradientMode::CentralDifference,
                    GradientMode::Sobel,
                ] {
                    for ess in [false, true] {
                        let v = ShaderVariant::new(mode, shading, gradients, ess);
                        if !out.contains(&v) {
                            out.push(v);
                        }
                    }
                }
            }
        }
        out
    }

    /// Short name for labels and logs.
    pub fn label(&self) -> String {
        let mode = match self.mode {
            ShaderMode::Rgba => "rgba".to_string(),
            ShaderMode::Km { bands } => format!("km{bands}"),
            ShaderMode::KmRefract { bands } => format!("km{bands}-refract"),
            ShaderMode::KmDispersive { bands } => format!("km{bands}-dispersive"),
        };
        let grad = if !self.needs_gradient() {
            ""
        } else {
            match self.gradients {
                GradientMode::Precomputed => "-gradtex",
                GradientMode::CentralDifference => "-gradcd",
                GradientMode::Sobel => "-gradsobel",
            }
        };
        format!(
            "{mode}{}{grad}{}",
            if self.shading { "-shaded" } else { "" },
            if self.empty_space_skipping { "-ess" } else { "" }
        )
    }

    fn flags(&self) -> Vec<&'static str> {
        let mut f = Vec::new();
        if self.shading {
            f.push("SHADING");
        }
        if self.needs_gradient() {
            f.push(match self.gradients {
                GradientMode::Precomputed => "GRAD_TEX",
                GradientMode::CentralDifference => "GRAD_CD",
                GradientMode::Sobel => "GRAD_SOBEL",
            });
        }
        if self.empty_space_skipping {
            f.push("ESS");
        }
        if let ShaderMode::KmDispersive { .. } = self.mode {
            f.push("DISPERSIVE");
        }
        f
    }
}

/// Per-frame uniform, mirrored by `struct Params` in WGSL (each vec3 shares its 16-byte row with the scalar after
/// it). Checked against naga's layout by a test. Every value comes from the `shared` scene and its constants.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct FrameParams {
    /// `shared::camera::CameraBasis` (eye, forward unit, right / up scaled to the half image plane).
    pub eye: [f32; 3],
    pub ortho: u32,
    pub forward: [f32; 3],
    pub step_mm: f32,
    pub right: [f32; 3],
    pub max_steps: u32,
    pub up: [f32; 3],
    pub width: u32,
    /// Volume extent in mm (the box is centred at the origin).
    pub extent: [f32; 3],
    pub height: u32,
    pub spacing: [f32; 3],
    /// Entries of the mode's table (RGBA: the pre-integration table's side).
    pub entries: u32,
    /// `shared::render::background::BackgroundPlane`.
    pub bg_eye: [f32; 3],
    pub bg_distance: f32,
    pub bg_forward: [f32; 3],
    /// Background texels per row and rows.
    pub bg_width: u32,
    pub bg_right_half: [f32; 3],
    pub bg_height: u32,
    pub bg_up_half: [f32; 3],
    pub max_reflections: u32,
    pub dims: [u32; 3],
    /// Voxels per empty-space brick side.
    pub brick_size: u32,
    pub bricks: [u32; 3],
    /// `shared::render::Scene::share_radius_mm`.
    pub share_radius_mm: f32,
    pub ambient: f32,
    pub diffuse: f32,
    pub min_spacing: f32,
    /// `shared::render::shading::SURFACE_GRADIENT`.
    pub surface_gradient: f32,
    /// `shared::render::RGBA_OPAQUE_ALPHA`.
    pub opaque_alpha: f32,
    /// `shared::render::KM_MIN_TRANSMITTANCE`.
    pub min_transmittance: f32,
    pub _pad1: [u32; 2],
}

const PARAMS_WGSL: &str = "struct Params {
    eye: vec3<f32>,
    ortho: u32,
    forward: vec3<f32>,
    step_mm: f32,
    right: vec3<f32>,
    max_steps: u32,
    up: vec3<f32>,
    width: u32,
    extent: vec3<f32>,
    height: u32,
    spacing: vec3<f32>,
    entries: u32,
    bg_eye: vec3<f32>,
    bg_distance: f32,
    bg_forward: vec3<f32>,
    bg_width: u32,
    bg_right_half: vec3<f32>,
    bg_height: u32,
    bg_up_half: vec3<f32>,
    max_reflections: u32,
    dims: vec3<u32>,
    brick_size: u32,
    bricks: vec3<u32>,
    share_radius_mm: f32,
    ambient: f32,
    diffuse: f32,
    min_spacing: f32,
    surface_gradient: f32,
    opaque_alpha: f32,
    min_transmittance: f32,
    _pad1: vec2<u32>,
}
";

/// Lanes of four bands a spectral variant uses (bands rounded up to a multiple of 4, divided by 4).
pub fn band_groups(bands: u32) -> u32 {
    bands.div_ceil(4)
}

/// The complete WGSL source of a variant.
pub fn shader_source(v: &ShaderVariant) -> String {
    let flags = v.flags();
    let mut s = String::with_capacity(16 * 1024);
    let _ = writeln!(s, "// spectravol ray caster, variant {}", v.label());
    let bands = v.mode.bands();
    if bands > 0 {
        let _ = writeln!(s, "const BANDS: u32 = {bands}u;");
        let _ = writeln!(s, "const BANDS4: u32 = {}u;", band_groups(bands));
    }
    s.push_str(PARAMS_WGSL);
    s.push_str("@group(0) @binding(0) var<uniform> P: Params;\n");
    s.push_str("@group(0) @binding(1) var volume_tex: texture_3d<f32>;\n");
    if v.uses_gradient_texture() {
        s.push_str("@group(0) @binding(2) var grad_tex: texture_3d<f32>;\n");
    }
    s.push_str("@group(0) @binding(3) var out_img: texture_storage_2d<r32uint, write>;\n");
    if v.mode == ShaderMode::Rgba {
        s.push_str("@group(0) @binding(4) var<storage, read> pre_table: array<vec4<f32>>;\n");
        s.push_str("@group(0) @binding(5) var<storage, read> bg_rgb: array<vec4<f32>>;\n");
    } else {
        s.push_str("@group(0) @binding(4) var<storage, read> km_table: array<vec4<u32>>;\n");
        s.push_str("@group(0) @binding(5) var<storage, read> bg_spec: array<vec4<f32>>;\n");
        s.push_str("@group(0) @binding(6) var<storage, read> weights: array<vec4<f32>>;\n");
    }
    if v.mode.refracts() {
        s.push_str("@group(0) @binding(7) var<storage, read> ior: array<vec4<f32>>;\n");
    }
    if v.empty_space_skipping {
        s.push_str("@group(0) @binding(8) var<storage, read> empty_bricks: array<u32>;\n");
    }
    let mut parts = vec![COMMON];
    if v.needs_gradient() {
        parts.push(GRADIENT);
    }
    if v.empty_space_skipping {
        parts.push(ESS);
    }
    match v.mode {
        ShaderMode::Rgba => parts.push(RGBA),
        ShaderMode::Km { .. } => parts.extend([KM, KM_MARCH]),
        ShaderMode::KmRefract { .. } | ShaderMode::KmDispersive { .. } => parts.extend([KM, REFRACT_MARCH]),
    }
    for p in parts {
        s.push('\n');
        preprocess(p, &flags, &mut s);
    }
    s
}

/// Keeps the lines whose enclosing `//#if FLAG` blocks are all active (nesting allowed).
fn preprocess(src: &str, flags: &[&str], out: &mut String) {
    // Each open block: (condition of this branch, whether we are in its else branch).
    let mut stack: Vec<(bool, bool)> = Vec::new();
    for line in src.lines() {
        let t = line.trim();
        if let Some(flag) = t.strip_prefix("//#if ") {
            stack.push((flags.contains(&flag.trim()), false));
            continue;
        }
        if t == "//#else" {
            if let Some(top) = stack.last_mut() {
                top.1 = true;
            }
            continue;
        }
        if t == "//#endif" {
            stack.pop();
            continue;
        }
        if stack.iter().all(|&(cond, in_else)| cond != in_else) {
            out.push_str(line);
            out.push('\n');
        }
    }
}

#[cfg(test)]
mod tests;
