//! WGSL ray casters, specialised per scene.
//!
//! The sources are WGSL files with `//#if FLAG` / `//#else` / `//#endif` lines, assembled per [`ShaderVariant`]
//! by [`shader_source`]: a generated header (the constants the Rust side owns, band constants, the [`FrameParams`]
//! uniform, only the bindings the variant uses) followed by one file per concern. A variant without a flag contains
//! none of its code, so e.g. a scene without refraction carries no refraction code and specialised constants let
//! the compiler unroll the band loops. Every shader mirrors the CPU reference in `spectravol_shared::render` line by
//! line; the tables come from the `shared` crate unchanged (shaders only read them).
//!
//! Bindings (group [`BIND_GROUP`]): one table, [`Binding`], that both [`shader_source`] (the declarations) and the
//! renderer's dispatch (the bind group entries) read through [`bindings`]; see each variant for its resource.

use std::fmt::Write as _;

/// One WGSL file of the sources, named for error messages.
#[derive(Debug, Clone, Copy)]
struct WgslFile {
    name: &'static str,
    text: &'static str,
}

macro_rules! wgsl_file {
    ($name:literal) => {
        WgslFile {
            name: $name,
            text: include_str!($name),
        }
    };
}

const COMMON: WgslFile = wgsl_file!("common.wgsl");
const GRADIENT: WgslFile = wgsl_file!("gradient.wgsl");
const ESS: WgslFile = wgsl_file!("ess.wgsl");
const RGBA: WgslFile = wgsl_file!("rgba.wgsl");
const KM: WgslFile = wgsl_file!("km.wgsl");
const KM_MARCH: WgslFile = wgsl_file!("km_march.wgsl");
const SURFACE: WgslFile = wgsl_file!("surface.wgsl");
const REFRACT_MARCH: WgslFile = wgsl_file!("refract_march.wgsl");
const KM_SURFACE: WgslFile = wgsl_file!("km_surface.wgsl");

/// Compute shader entry point of every variant.
pub const ENTRY_POINT: &str = "main";
/// Workgroup size (x and y) of every variant; the header declares it as `WORKGROUP_SIZE`, which every entry point's
/// `@workgroup_size` names.
pub const WORKGROUP: u32 = 8;
/// Two indices closer than this are the same medium; directions closer than this (component-wise) are one path.
/// The CPU's own constants; declared in the header of refracting variants.
pub use spectravol_shared::render::refractive::{SAME_DIRECTION, SAME_INDEX};
/// The shaders' stand-in for `f32::INFINITY`, which WGSL cannot spell (`volume::intersect_box`,
/// `EmptySpaceGrid::brick_exit`). Declared in every header.
pub const BIG: f32 = 3.0e38;
/// `f32::MIN_POSITIVE`, the floor of the KM compositing denominators (`render::spectral::Stack`). Declared in the
/// header of spectral variants.
pub const MIN_POSITIVE: f32 = f32::MIN_POSITIVE;
/// A last segment within this fraction of a step is a whole step (`render::scene`); declared in every header.
pub use spectravol_shared::render::scene::PARTIAL_SEGMENT_TOLERANCE;
/// Isosurface constants (`render::surface`); declared in the header of variants with surfaces.
pub use spectravol_shared::render::surface::{
    BISECTION_STEPS, MAX_ISOSURFACES, MAX_SURFACE_HITS, PIECE_SUBLAYERS, SHADOW_OFFSET_VOXELS, SHADOW_OPAQUE,
    SHADOW_STEP_FACTOR,
};
/// Early termination of the KM marches (`render::KM_TERMINATION_INFLUENCE`); declared in spectral headers.
pub use spectravol_shared::render::KM_TERMINATION_INFLUENCE;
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
    /// Kubelka-Munk bands from the packed f16 R/T table, straight rays, one point-sampled layer per step.
    Km { bands: u32 },
    /// Kubelka-Munk bands, straight rays, each step a pre-integrated segment from the packed f16 segment table.
    KmSegments { bands: u32 },
    /// KM with refraction by a wavelength-independent index: one path for all bands, never splits.
    KmRefract { bands: u32 },
    /// KM with a per-band index: the bundle splits into per-band paths where the bands disagree.
    KmDispersive { bands: u32 },
}

impl ShaderMode {
    pub fn bands(self) -> u32 {
        match self {
            ShaderMode::Rgba => 0,
            ShaderMode::Km { bands }
            | ShaderMode::KmSegments { bands }
            | ShaderMode::KmRefract { bands }
            | ShaderMode::KmDispersive { bands } => bands,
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
    /// The central differences of [`GradientMode::CentralDifference`] read from a texture of each voxel's central
    /// difference (`GradientVolume::central_differences`, uploaded once per dataset like precomputed gradients) and
    /// attenuated at the faces as the on-the-fly stencil is: 8 texel loads instead of 32, equal up to the
    /// texture's 16-bit rounding (`shared::render::scene::Gradients::CentralPacked`).
    CentralPacked,
}

/// What the ray caster composites; mirrors `shared::render::surface::RenderStyle`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum ShaderStyle {
    #[default]
    Volume,
    Isosurface,
    Mixed,
}

/// One specialisation of the ray caster; the pipeline cache key.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ShaderVariant {
    pub mode: ShaderMode,
    /// Isosurfaces, in every mode (along bent paths in the refracting ones).
    pub style: ShaderStyle,
    /// Shadow rays from surfaces toward the light (surface styles with shading only).
    pub shadows: bool,
    pub shading: bool,
    pub gradients: GradientMode,
    pub empty_space_skipping: bool,
    /// Scalar samples from the GPU's linear sampler (one fetch) instead of eight texel loads weighted in f32
    /// (`shared::render::scene::Filtering`).
    pub hardware_filtering: bool,
    /// The RGBA pre-integration table read through the same linear sampler (one fetch, the sampler's weights)
    /// instead of four texel loads weighted in f32; only with `hardware_filtering` in RGBA volume styles, and only
    /// where the adapter filters Rgba32Float textures (`wgpu::Features::FLOAT32_FILTERABLE`).
    pub filtered_table: bool,
}

impl ShaderVariant {
    /// Builds a variant; the gradient mode is dropped (set to the default) when nothing uses gradients, so equal
    /// shaders have equal keys.
    pub fn new(mode: ShaderMode, shading: bool, gradients: GradientMode, empty_space_skipping: bool) -> Self {
        let mut v = Self {
            mode,
            style: ShaderStyle::Volume,
            shadows: false,
            shading,
            gradients,
            empty_space_skipping,
            hardware_filtering: false,
            filtered_table: false,
        };
        if !v.needs_gradient() {
            v.gradients = GradientMode::default();
        }
        v
    }

    /// The same variant in `style`, with shadow rays where it has surfaces and shading.
    pub fn with_style(mut self, style: ShaderStyle, shadows: bool) -> Self {
        self.style = style;
        self.shadows = shadows && self.shading && self.style != ShaderStyle::Volume;
        self.filtered_table &= self.style != ShaderStyle::Isosurface;
        self
    }

    /// Whether the spectral variant reads the light table (the light's spectrum, the surfaces' reflectances).
    pub fn uses_light_table(&self) -> bool {
        self.mode != ShaderMode::Rgba && (self.shading || self.style != ShaderStyle::Volume)
    }

    /// The same variant with scalar samples from the linear sampler (`true`) or filtered by hand (`false`).
    /// Refracting variants always filter by hand: a sample a hair off moves an interface, and with it the rest of
    /// the path (tens of CIEDE2000 units on the glass sphere with the sampler).
    pub fn with_hardware_filtering(mut self, hardware: bool) -> Self {
        self.hardware_filtering = hardware && !self.mode.refracts();
        self.filtered_table &= self.hardware_filtering;
        self
    }

    /// The same variant reading its RGBA pre-integration table through the linear sampler (`true`), where it
    /// filters its samples in hardware and composites volume samples in RGBA; else with four loads (`false`).
    pub fn with_filtered_table(mut self, filtered: bool) -> Self {
        self.filtered_table = filtered
            && self.hardware_filtering
            && self.mode == ShaderMode::Rgba
            && self.style != ShaderStyle::Isosurface;
        self
    }

    pub fn needs_gradient(&self) -> bool {
        self.shading || self.mode.refracts()
    }

    pub fn uses_gradient_texture(&self) -> bool {
        self.needs_gradient() && matches!(self.gradients, GradientMode::Precomputed | GradientMode::CentralPacked)
    }

    /// Every distinct variant, for the band counts in [`REPRESENTATIVE_BANDS`].
    pub fn all() -> Vec<ShaderVariant> {
        let mut modes = vec![ShaderMode::Rgba];
        for bands in REPRESENTATIVE_BANDS {
            modes.push(ShaderMode::Km { bands });
            modes.push(ShaderMode::KmSegments { bands });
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
                    GradientMode::CentralPacked,
                ] {
                    for ess in [false, true] {
                        for (hardware, filtered_table) in [(false, false), (true, false), (true, true)] {
                            for (style, shadows) in [
                                (ShaderStyle::Volume, false),
                                (ShaderStyle::Isosurface, false),
                                (ShaderStyle::Isosurface, true),
                                (ShaderStyle::Mixed, false),
                                (ShaderStyle::Mixed, true),
                            ] {
                                let v = ShaderVariant::new(mode, shading, gradients, ess)
                                    .with_hardware_filtering(hardware)
                                    .with_style(style, shadows)
                                    .with_filtered_table(filtered_table);
                                if !out.contains(&v) {
                                    out.push(v);
                                }
                            }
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
            ShaderMode::KmSegments { bands } => format!("km{bands}-segments"),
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
                GradientMode::CentralPacked => "-gradpacked",
            }
        };
        let style = match self.style {
            ShaderStyle::Volume => "",
            ShaderStyle::Isosurface => "-iso",
            ShaderStyle::Mixed => "-mixed",
        };
        format!(
            "{mode}{style}{}{}{grad}{}{}{}",
            if self.shadows { "-shadows" } else { "" },
            if self.shading { "-shaded" } else { "" },
            if self.empty_space_skipping { "-ess" } else { "" },
            if self.hardware_filtering { "-hwfilter" } else { "" },
            if self.filtered_table { "-hwtable" } else { "" }
        )
    }

    fn flags(&self) -> Vec<Flag> {
        let mut f = Vec::new();
        if self.shading {
            f.push(Flag::Shading);
        }
        if self.needs_gradient() {
            f.push(match self.gradients {
                GradientMode::Precomputed | GradientMode::CentralPacked => Flag::GradTex,
                GradientMode::CentralDifference => Flag::GradCd,
                GradientMode::Sobel => Flag::GradSobel,
            });
            if self.gradients == GradientMode::CentralPacked {
                f.push(Flag::GradFaces);
            }
        }
        if self.empty_space_skipping {
            f.push(Flag::Ess);
        }
        if self.hardware_filtering {
            f.push(Flag::HwFilter);
        }
        if self.filtered_table {
            f.push(Flag::TableFilter);
        }
        if self.style != ShaderStyle::Volume {
            f.push(Flag::Iso);
        }
        if self.style == ShaderStyle::Mixed {
            f.push(Flag::Mixed);
        }
        if self.style != ShaderStyle::Isosurface {
            f.push(Flag::Volume);
        }
        if self.shadows {
            f.push(Flag::Shadows);
        }
        match self.mode {
            ShaderMode::KmDispersive { .. } => f.push(Flag::Dispersive),
            ShaderMode::KmSegments { .. } => f.push(Flag::Segments),
            _ => {}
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
    /// 1: exact two-sided KM composition; 0: the paper's eq. (1) (`optics::km::KmComposition`).
    pub km_exact: u32,
    /// Entries per axis of the pre-integrated segment table (segment variants).
    pub seg_entries: u32,
    /// First image row of this dispatch: frames are cast in chunks of rows (and columns), so that a frame nobody waits for can
    /// stop between bands.
    pub row_offset: u32,
    /// `shared::volume::gradient::GradientVolume::unit`: the gradient (mm^-1) of one stored step (variants with
    /// precomputed gradients; 0 otherwise).
    pub gradient_unit: f32,
    /// First image column of this dispatch: the first rows are cast in chunks of columns too, so that even a frame
    /// of minutes per row can stop soon.
    pub col_offset: u32,
    /// `shared::render::shading::Shading`.
    pub specular: f32,
    pub shininess: f32,
    /// Unit world direction toward the light (`Scene::light_dir`), when `headlight` is 0.
    pub light_dir: [f32; 3],
    /// 1: the light comes from the eye along every ray.
    pub headlight: u32,
    /// Linear sRGB of the light (RGBA variants).
    pub light_colour: [f32; 3],
    /// Number of isosurfaces (surface variants).
    pub iso_count: u32,
    /// Normalised iso values, opacities and linear sRGB colours (`Scene::surfaces`), up to [`MAX_ISOSURFACES`].
    pub iso_values: [f32; 4],
    pub iso_opacity: [f32; 4],
    pub iso_colour: [[f32; 4]; 4],
    /// Where volume segments are lit, as a fraction of their length (`Scene::shade_at_fraction`: 0.5 at the
    /// midpoint, 1 at the back end).
    pub shade_fraction: f32,
    /// `shared::volume::VoxelData::normalising_scale`: what normalises the raw values exact variants unpack from
    /// the volume's texel pairs (1/255 or 1/65535).
    pub value_scale: f32,
    /// The struct's size rounded to its 16-byte alignment, as WGSL rounds it.
    pub _pad: [f32; 2],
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
    km_exact: u32,
    seg_entries: u32,
    row_offset: u32,
    gradient_unit: f32,
    col_offset: u32,
    specular: f32,
    shininess: f32,
    light_dir: vec3<f32>,
    headlight: u32,
    light_colour: vec3<f32>,
    iso_count: u32,
    iso_values: vec4<f32>,
    iso_opacity: vec4<f32>,
    iso_colour: array<vec4<f32>, 4>,
    shade_fraction: f32,
    value_scale: f32,
}
";

/// Lanes of four bands a spectral variant uses (bands rounded up to a multiple of 4, divided by 4).
pub fn band_groups(bands: u32) -> u32 {
    bands.div_ceil(4)
}

/// The bind group of every variant's resources.
pub const BIND_GROUP: u32 = 0;

/// A resource of the ray caster at binding [`Binding::index`] of group [`BIND_GROUP`]. The one table of bindings:
/// [`shader_source`] declares and the renderer binds exactly [`bindings`] of a variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u32)]
pub enum Binding {
    /// [`FrameParams`] (uniform).
    Params = 0,
    /// The volume: a 3D texture of normalised values (R8Unorm for 8-bit data, R16Unorm for 16-bit data, R32Float
    /// where the adapter lacks 16-bit norm formats), read with unfiltered `textureLoad`.
    Volume = 1,
    /// Precomputed gradients: an Rgba16Sint 3D texture of the gradient in steps of `gradient_unit` (xyz) and the
    /// value (w), the very texels the CPU samples (`GradientVolume::texels`); only variants with
    /// [`GradientMode::Precomputed`] or [`GradientMode::CentralPacked`] gradients. With hardware filtering, the same
    /// steps as f16 in an Rgba16Float texture (`GradientVolume::filterable_f16_texels`), read through
    /// [`Binding::VolumeSampler`].
    GradientTexture = 2,
    /// The image: `texture_storage_2d<r32uint, write>`, packed RGBA8 sRGB.
    Output = 3,
    /// The mode's table: pre-integration RGBA (an `n` x `n` Rgba32Float texture, texel (front, back), read with
    /// `textureLoad`: llvmpipe loads a storage buffer one invocation and one word at a time), packed f16 KM
    /// (R, 1 - T) pairs, or (pre-integrated segments) packed f16 `(R front, 1 - T)` and `R back` per (front, back)
    /// pair (`KmSegmentTable::packed_f16`).
    ModeTable = 4,
    /// Background texels (linear RGB, or reflectance per band), their mean last.
    Background = 5,
    /// Band colour weights (spectral variants).
    Weights = 6,
    /// Index of refraction per table entry (refracting variants).
    Ior = 7,
    /// Empty-brick flags (variants with empty-space skipping).
    EmptyBricks = 8,
    /// K and S per table entry as vec4 lanes (spectral variants): the layer of a partial last segment.
    KsTable = 9,
    /// The volume's linear, clamp-to-edge sampler (variants with hardware filtering).
    VolumeSampler = 10,
    /// Spectral variants with shading or surfaces: the light's spectrum relative to D65 (BANDS4 lanes), then each
    /// surface's reflectance (BANDS4 lanes per surface), from `SpectralTables::light` and `Scene::surfaces`.
    LightTable = 11,
}

impl Binding {
    /// Every binding, in index order.
    pub const ALL: [Binding; 12] = [
        Binding::Params,
        Binding::Volume,
        Binding::GradientTexture,
        Binding::Output,
        Binding::ModeTable,
        Binding::Background,
        Binding::Weights,
        Binding::Ior,
        Binding::EmptyBricks,
        Binding::KsTable,
        Binding::VolumeSampler,
        Binding::LightTable,
    ];

    /// The binding number in group [`BIND_GROUP`].
    pub fn index(self) -> u32 {
        self as u32
    }

    /// The WGSL declaration (after `@group(..) @binding(..)`) of this binding in `v`; `None` where `v` does not use
    /// it.
    pub fn declaration(self, v: &ShaderVariant) -> Option<&'static str> {
        let rgba = v.mode == ShaderMode::Rgba;
        // The isosurface style reads no table of volume samples.
        let volume_tables = v.style != ShaderStyle::Isosurface;
        match self {
            Binding::Params => Some("var<uniform> P: Params;"),
            // Exact variants read storage textures: llvmpipe's loads from them skip the per-lane mip-level
            // look-ups that its sampled-texture loads make (docs/benchmarks.md, nineteenth session).
            Binding::Volume => Some(match v.hardware_filtering {
                true => "var volume_tex: texture_3d<f32>;",
                false => "var volume_tex: texture_storage_3d<r32uint, read>;",
            }),
            Binding::GradientTexture => v.uses_gradient_texture().then_some(match v.hardware_filtering {
                true => "var grad_tex: texture_3d<f32>;",
                false => "var grad_tex: texture_storage_3d<rgba16sint, read>;",
            }),
            Binding::Output => Some("var out_img: texture_storage_2d<r32uint, write>;"),
            Binding::ModeTable if !volume_tables => None,
            Binding::ModeTable if rgba => Some(match v.filtered_table {
                true => "var pre_table: texture_2d<f32>;",
                false => "var pre_table: texture_storage_2d<rgba32float, read>;",
            }),
            Binding::ModeTable if matches!(v.mode, ShaderMode::KmSegments { .. }) => {
                Some("var<storage, read> seg_table: array<vec4<u32>>;")
            }
            Binding::ModeTable => Some("var<storage, read> km_table: array<vec4<u32>>;"),
            Binding::Background if rgba => Some("var<storage, read> bg_rgb: array<vec4<f32>>;"),
            Binding::Background => Some("var<storage, read> bg_spec: array<vec4<f32>>;"),
            Binding::Weights => (!rgba).then_some("var<storage, read> weights: array<vec4<f32>>;"),
            Binding::Ior => v.mode.refracts().then_some("var<storage, read> ior: array<vec4<f32>>;"),
            Binding::KsTable => (!rgba && volume_tables).then_some("var<storage, read> ks_table: array<vec4<f32>>;"),
            Binding::EmptyBricks => v
                .empty_space_skipping
                .then_some("var<storage, read> empty_bricks: array<u32>;"),
            Binding::VolumeSampler => v.hardware_filtering.then_some("var volume_sampler: sampler;"),
            Binding::LightTable => v
                .uses_light_table()
                .then_some("var<storage, read> light_tab: array<vec4<f32>>;"),
        }
    }
}

/// The bindings `v` declares and the renderer binds, in index order.
pub fn bindings(v: &ShaderVariant) -> Vec<Binding> {
    Binding::ALL
        .into_iter()
        .filter(|b| b.declaration(v).is_some())
        .collect()
}

/// The f32 constants the header of `v` declares, from their Rust sources: only those its code uses.
pub fn f32_constants(v: &ShaderVariant) -> Vec<(&'static str, f32)> {
    let mut c = vec![("BIG", BIG)];
    c.push(("PARTIAL_SEGMENT_TOLERANCE", PARTIAL_SEGMENT_TOLERANCE));
    if v.mode != ShaderMode::Rgba {
        c.push(("MIN_POSITIVE", MIN_POSITIVE));
        c.push(("KM_TERMINATION_INFLUENCE", KM_TERMINATION_INFLUENCE));
    }
    if v.mode.refracts() {
        c.extend([("SAME_INDEX", SAME_INDEX), ("SAME_DIRECTION", SAME_DIRECTION)]);
    }
    if v.shadows {
        c.extend([
            ("SHADOW_OFFSET_VOXELS", SHADOW_OFFSET_VOXELS),
            ("SHADOW_OPAQUE", SHADOW_OPAQUE),
            ("SHADOW_STEP_FACTOR", SHADOW_STEP_FACTOR),
        ]);
    }
    c
}

/// The u32 constants the header of `v` declares.
pub fn u32_constants(v: &ShaderVariant) -> Vec<(&'static str, u32)> {
    if v.style == ShaderStyle::Volume {
        return Vec::new();
    }
    vec![
        ("BISECTION_STEPS", BISECTION_STEPS),
        ("MAX_SURFACE_HITS", MAX_SURFACE_HITS),
        ("PIECE_SUBLAYERS", PIECE_SUBLAYERS),
    ]
}

/// A WGSL f32 literal of exactly `x` (finite): Rust's shortest round-trip digits with the `f` suffix.
fn f32_literal(x: f32) -> String {
    debug_assert!(x.is_finite());
    format!("{x:e}f")
}

/// `shader_source` could not assemble a variant: a malformed `//#` directive in one of its files.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}: {error}")]
pub struct ShaderSourceError {
    pub file: &'static str,
    pub error: PreprocessError,
}

/// The complete WGSL source of a variant.
pub fn shader_source(v: &ShaderVariant) -> Result<String, ShaderSourceError> {
    let flags = v.flags();
    let mut s = String::with_capacity(16 * 1024);
    let _ = writeln!(s, "// spectravol ray caster, variant {}", v.label());
    let _ = writeln!(s, "const WORKGROUP_SIZE: u32 = {WORKGROUP}u;");
    for (name, value) in f32_constants(v) {
        let _ = writeln!(s, "const {name}: f32 = {};", f32_literal(value));
    }
    for (name, value) in u32_constants(v) {
        let _ = writeln!(s, "const {name}: u32 = {value}u;");
    }
    let bands = v.mode.bands();
    if bands > 0 {
        let _ = writeln!(s, "const BANDS: u32 = {bands}u;");
        let _ = writeln!(s, "const BANDS4: u32 = {}u;", band_groups(bands));
    }
    s.push_str(PARAMS_WGSL);
    for b in Binding::ALL {
        if let Some(decl) = b.declaration(v) {
            let _ = writeln!(s, "@group({BIND_GROUP}) @binding({}) {decl}", b.index());
        }
    }
    let mut parts = vec![COMMON];
    if v.needs_gradient() {
        parts.push(GRADIENT);
    }
    if v.empty_space_skipping {
        parts.push(ESS);
    }
    if v.style != ShaderStyle::Volume {
        parts.push(SURFACE);
    }
    match v.mode {
        ShaderMode::Rgba => parts.push(RGBA),
        _ => parts.push(KM),
    }
    if v.mode != ShaderMode::Rgba && v.style != ShaderStyle::Volume {
        parts.push(KM_SURFACE);
    }
    match v.mode {
        ShaderMode::Rgba => {}
        ShaderMode::Km { .. } | ShaderMode::KmSegments { .. } => parts.push(KM_MARCH),
        ShaderMode::KmRefract { .. } | ShaderMode::KmDispersive { .. } => parts.push(REFRACT_MARCH),
    }
    for p in parts {
        s.push('\n');
        preprocess(p.text, &flags, &mut s).map_err(|error| ShaderSourceError { file: p.name, error })?;
    }
    Ok(s)
}

/// A `//#if` flag: a feature of the variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Flag {
    Shading,
    GradTex,
    /// Texture gradients attenuated at the faces (packed central differences).
    GradFaces,
    GradCd,
    GradSobel,
    Ess,
    Dispersive,
    Segments,
    HwFilter,
    /// The RGBA pre-integration table through the linear sampler.
    TableFilter,
    Iso,
    Mixed,
    Shadows,
    /// The variant composites volume samples (every style but `isosurface`): it reads the mode's tables.
    Volume,
}

impl Flag {
    const ALL: [Flag; 14] = [
        Flag::Shading,
        Flag::GradTex,
        Flag::GradFaces,
        Flag::GradCd,
        Flag::GradSobel,
        Flag::Ess,
        Flag::Dispersive,
        Flag::Segments,
        Flag::HwFilter,
        Flag::TableFilter,
        Flag::Iso,
        Flag::Mixed,
        Flag::Shadows,
        Flag::Volume,
    ];

    /// The name `//#if` lines use.
    fn name(self) -> &'static str {
        match self {
            Flag::Shading => "SHADING",
            Flag::GradTex => "GRAD_TEX",
            Flag::GradFaces => "GRAD_FACES",
            Flag::GradCd => "GRAD_CD",
            Flag::GradSobel => "GRAD_SOBEL",
            Flag::Ess => "ESS",
            Flag::Dispersive => "DISPERSIVE",
            Flag::Segments => "SEGMENTS",
            Flag::HwFilter => "HW_FILTER",
            Flag::TableFilter => "TABLE_FILTER",
            Flag::Iso => "ISO",
            Flag::Mixed => "MIXED",
            Flag::Shadows => "SHADOWS",
            Flag::Volume => "VOLUME",
        }
    }

    fn from_name(name: &str) -> Option<Flag> {
        Flag::ALL.into_iter().find(|f| f.name() == name)
    }
}

/// A malformed `//#` directive; lines count from 1.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PreprocessError {
    #[error("line {line}: //#else without an open //#if")]
    ElseWithoutIf { line: usize },
    #[error("line {line}: //#endif without an open //#if")]
    EndifWithoutIf { line: usize },
    #[error("line {line}: second //#else for the //#if of line {opened}")]
    SecondElse { line: usize, opened: usize },
    #[error("line {line}: //#if never closed by an //#endif")]
    Unclosed { line: usize },
    #[error("line {line}: //#if without a flag name")]
    MissingFlag { line: usize },
    #[error("line {line}: unknown flag {flag:?} (known: {})", Flag::ALL.map(Flag::name).join(", "))]
    UnknownFlag { line: usize, flag: String },
    #[error("line {line}: unknown directive {directive:?} (known: //#if FLAG, //#else, //#endif)")]
    UnknownDirective { line: usize, directive: String },
}

/// Keeps the lines whose enclosing `//#if FLAG` blocks are all active (nesting allowed); a line whose trimmed text
/// starts with `//#` is a directive and must be `//#if FLAG`, `//#else` or `//#endif`.
fn preprocess(src: &str, flags: &[Flag], out: &mut String) -> Result<(), PreprocessError> {
    struct Block {
        /// Whether the block's flag is set.
        cond: bool,
        /// Whether we are past its `//#else`.
        in_else: bool,
        /// Line of its `//#if`.
        line: usize,
    }
    let mut stack: Vec<Block> = Vec::new();
    for (i, text) in src.lines().enumerate() {
        let line = i + 1;
        let t = text.trim();
        let Some(directive) = t.strip_prefix("//#") else {
            if stack.iter().all(|b| b.cond != b.in_else) {
                out.push_str(text);
                out.push('\n');
            }
            continue;
        };
        let (keyword, arg) = match directive.split_once(char::is_whitespace) {
            Some((k, a)) => (k, a.trim()),
            None => (directive, ""),
        };
        match (keyword, arg) {
            ("if", "") => return Err(PreprocessError::MissingFlag { line }),
            ("if", name) => {
                let flag = Flag::from_name(name).ok_or_else(|| PreprocessError::UnknownFlag {
                    line,
                    flag: name.to_string(),
                })?;
                stack.push(Block {
                    cond: flags.contains(&flag),
                    in_else: false,
                    line,
                });
            }
            ("else", "") => match stack.last_mut() {
                None => return Err(PreprocessError::ElseWithoutIf { line }),
                Some(b) if b.in_else => return Err(PreprocessError::SecondElse { line, opened: b.line }),
                Some(b) => b.in_else = true,
            },
            ("endif", "") => {
                if stack.pop().is_none() {
                    return Err(PreprocessError::EndifWithoutIf { line });
                }
            }
            _ => {
                return Err(PreprocessError::UnknownDirective {
                    line,
                    directive: t.to_string(),
                })
            }
        }
    }
    match stack.last() {
        Some(b) => Err(PreprocessError::Unclosed { line: b.line }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests;
