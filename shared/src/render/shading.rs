//! Lighting, shared by every mode and style and by the GPU shaders (which mirror [`Lit::at`] line by line).
//!
//! One directional light: the headlight (from the viewer along each ray, the default) or a direction fixed in
//! view or world space ([`LightDirection`]). A sample's shading scales what it reflects (premultiplied colour in
//! RGBA mode, the layer reflectance R in the Kubelka-Munk modes) and adds a specular highlight; transmittance is
//! never changed, and in the KM modes the result is capped at `1 - T`, so `R + T <= 1` still holds:
//!
//! ```text
//! f_c    = ambient + S_c E_c ((1 - w)(1 - ambient) + w diffuse |n . l|)
//! spec_c = S_c E_c w specular |n . h|^shininess           h = (l + v) / |l + v|
//! RGBA:  c' = f_c c + spec_c alpha           KM: R' = min(f_c R + spec_c (1 - T), 1 - T)
//! ```
//!
//! `w = clamp(|g| min_spacing / SURFACE_GRADIENT, 0, 1)` fades shading in with the gradient magnitude `|g|`
//! (normalised value per mm), so homogeneous regions, whose gradient direction is noise, stay unshaded (`f = 1`
//! with the white light and no shadow), and a zero gradient gives no NaN. `E_c` is the light's colour per channel
//! (RGBA) or its spectrum relative to D65 per band (KM), `S_c` the fraction of the light that reaches the sample
//! past the volume's opacity and surfaces (1 without shadows). Lighting is two-sided (`|n . l|`, `|n . h|`): a
//! volume's samples have no inside. Isosurfaces are shaded with the same formula and `w = 1`.

use glam::Vec3;

use crate::camera::Camera;

/// Change of normalised value per voxel at which a sample counts as fully a surface (5% of the range per voxel).
pub const SURFACE_GRADIENT: f32 = 0.05;
/// Largest accepted shininess (a Phong exponent).
pub const MAX_SHININESS: f32 = 1000.0;

/// Where the light comes from: a unit vector pointing toward the light.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum LightDirection {
    /// From the eye along every ray (a light on the camera): `l = -ray direction`.
    #[default]
    Headlight,
    /// Fixed relative to the camera: x right, y up, z from the scene toward the viewer (`[0, 0, 1]` is a light
    /// behind the viewer, along the view axis). It turns with the camera.
    View(Vec3),
    /// Fixed in the volume's world space (mm axes): it stays put while the camera orbits.
    World(Vec3),
}

/// Where along a volume segment its lighting reads the gradient.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShadeAt {
    /// The segment's midpoint: the centre of the interval the pre-integrated colour stands for (the reference).
    #[default]
    SegmentMidpoint,
    /// The points the march samples the data at: a pre-integrated segment's back end (as VTK's ray casters shade
    /// their samples), which the CPU reads from the same texels as the value there, in place of a second fetch per
    /// segment. The light moves by up to half a step; its error against `SegmentMidpoint` is in docs/benchmarks.md.
    /// A point-sampled spectral segment samples its midpoint, so there this is the same as `SegmentMidpoint`.
    SamplePoints,
}

impl ShadeAt {
    /// Where a segment from `t` of length `len` is lit: `t + fraction len`.
    #[inline(always)]
    pub fn fraction(self) -> f32 {
        match self {
            ShadeAt::SegmentMidpoint => 0.5,
            ShadeAt::SamplePoints => 1.0,
        }
    }
}

/// Lighting parameters. `ambient + diffuse + specular <= 1` keeps reflectance from growing under white light.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shading {
    pub ambient: f32,
    pub diffuse: f32,
    pub specular: f32,
    pub shininess: f32,
    pub light: LightDirection,
    /// Linear sRGB of the light in RGBA mode (white: `[1, 1, 1]`); the KM modes take its spectrum from
    /// [`crate::render::scene::SpectralTables::light`].
    pub light_colour: [f32; 3],
    /// Cast shadow rays toward the light (see `render::shadow`).
    pub shadows: bool,
    /// Where volume segments read their gradient ([`ShadeAt`]); isosurfaces are lit at their crossings.
    pub at: ShadeAt,
}

impl Default for Shading {
    /// VTK's defaults (ambient 0.1, diffuse 0.7, specular 0.2, specular power 10), which users of its ray casters
    /// know, under a white headlight, without shadows.
    fn default() -> Self {
        Self {
            ambient: 0.1,
            diffuse: 0.7,
            specular: 0.2,
            shininess: 10.0,
            light: LightDirection::Headlight,
            light_colour: [1.0; 3],
            shadows: false,
            at: ShadeAt::SegmentMidpoint,
        }
    }
}

/// Errors validating [`Shading`]; each names its parameter.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShadingError {
    #[error("{0} must be finite and in 0..=1, got {1}")]
    Coefficient(&'static str, f32),
    #[error("shininess must be finite and in 0..={MAX_SHININESS}, got {0}")]
    Shininess(f32),
    #[error("light.direction must be a finite, non-zero vector, got {0:?}")]
    Direction([f32; 3]),
    #[error("light.color must be finite and in 0..=1 per channel, got {0:?}")]
    Colour([f32; 3]),
    #[error("light.spectrum {0}")]
    Spectrum(String),
    #[error("shade_at: sample_points lights straight segments (rgba and spectral modes); refracted paths are lit at their segments' midpoints")]
    ShadeAtRefracted,
}

impl Shading {
    /// Checks every parameter and normalises the light direction.
    pub fn validated(mut self) -> Result<Shading, ShadingError> {
        for (name, v) in [
            ("ambient", self.ambient),
            ("diffuse", self.diffuse),
            ("specular", self.specular),
        ] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(ShadingError::Coefficient(name, v));
            }
        }
        if !(self.shininess.is_finite() && (0.0..=MAX_SHININESS).contains(&self.shininess)) {
            return Err(ShadingError::Shininess(self.shininess));
        }
        self.light = match self.light {
            LightDirection::Headlight => LightDirection::Headlight,
            LightDirection::View(d) => LightDirection::View(unit_direction(d)?),
            LightDirection::World(d) => LightDirection::World(unit_direction(d)?),
        };
        if !self
            .light_colour
            .iter()
            .all(|c| c.is_finite() && (0.0..=1.0).contains(c))
        {
            return Err(ShadingError::Colour(self.light_colour));
        }
        Ok(self)
    }

    /// The unit world-space direction toward the light seen by `camera`; `None` for the headlight, whose
    /// direction is each ray's own.
    pub fn light_direction(&self, camera: &Camera) -> Option<Vec3> {
        match self.light {
            LightDirection::Headlight => None,
            LightDirection::View(d) => {
                let v = camera.right() * d.x + camera.up() * d.y - camera.forward() * d.z;
                Some(v.normalize_or(-camera.forward()))
            }
            LightDirection::World(d) => Some(d),
        }
    }
}

fn unit_direction(d: Vec3) -> Result<Vec3, ShadingError> {
    let len = d.length();
    if d.is_finite() && len.is_finite() && len > 1e-12 {
        Ok(d / len)
    } else {
        Err(ShadingError::Direction(d.to_array()))
    }
}

/// The lighting of one sample, before the light's colour and shadow: `f = ambient + E S direct`,
/// `spec = E S specular`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lit {
    pub ambient: f32,
    pub direct: f32,
    pub specular: f32,
}

impl Lit {
    /// No lighting: the sample reflects what it is (`f = 1`, no highlight).
    pub const UNLIT: Lit = Lit {
        ambient: 1.0,
        direct: 0.0,
        specular: 0.0,
    };

    /// Lighting of a sample with gradient `gradient` (per mm) on a ray travelling along unit `dir`, lit from unit
    /// `light` (toward the light; `None`: the headlight, `-dir`). `surface` forces `w = 1` (isosurfaces).
    /// Always inlined: the marches compiled for AVX2 and AVX-512 take it into their own code.
    #[inline(always)]
    pub fn at(
        gradient: Vec3,
        dir: Vec3,
        light: Option<Vec3>,
        min_spacing_mm: f32,
        shading: &Shading,
        surface: bool,
    ) -> Lit {
        let len = gradient.length();
        // Zero, NaN and infinite gradients leave the sample unshaded (f = ambient + direct = 1).
        if !len.is_finite() || len <= 0.0 {
            return Lit {
                ambient: shading.ambient,
                direct: 1.0 - shading.ambient,
                specular: 0.0,
            };
        }
        let w = if surface {
            1.0
        } else {
            (len * min_spacing_mm / SURFACE_GRADIENT).clamp(0.0, 1.0)
        };
        let n = gradient / len;
        let l = light.unwrap_or(-dir);
        let cos = n.dot(l).abs().min(1.0);
        // Half vector between the light and the viewer (-dir); the headlight's is the light itself.
        let cos_h = match light {
            None => cos,
            Some(l) => {
                let h = l - dir;
                let hl = h.length();
                if hl > 1e-6 {
                    (n.dot(h) / hl).abs().min(1.0)
                } else {
                    0.0
                }
            }
        };
        Lit {
            ambient: shading.ambient,
            direct: (1.0 - w) * (1.0 - shading.ambient) + w * shading.diffuse * cos,
            specular: w * shading.specular * phong(cos_h, shading.shininess),
        }
    }

    /// The factor on reflected light of a channel whose light is `e` (colour or spectrum) and reaches the sample
    /// with fraction `s`.
    #[inline(always)]
    pub fn factor(&self, e: f32, s: f32) -> f32 {
        self.ambient + e * s * self.direct
    }

    /// The specular highlight of that channel, per unit opacity.
    #[inline(always)]
    pub fn highlight(&self, e: f32, s: f32) -> f32 {
        e * s * self.specular
    }
}

/// `x^p` for `x` in [0, 1] and `p >= 0`, 0 at `x = 0` whatever `p` (WGSL's `pow` is undefined there).
///
/// A whole `p` up to [`MULTIPLIED_EXPONENT_MAX`] (the default 10 among them) is raised by multiplication
/// ([`power_by_squaring`]): within `(p - 1) / 2` ulp, at most 7.5 ulp (1e-6 relative), and in SIMD lanes four
/// multiplies for `p = 10` where the polynomials below take about 35 operations and a division. Any other `p` is
/// `exp2(p log2 x)` with this module's polynomials ([`log2_positive`], [`exp2_nonpositive`]), not libm's: within 2
/// ulp of libm's (tested), and `x^p` within libm's own `exp2(p log2 x)` rounding. Both are plain multiplies and adds
/// that the CPU renderer's SIMD lanes repeat operation for operation, so rays shaded in lanes get the one-ray
/// march's bits.
#[inline(always)]
pub fn phong(x: f32, p: f32) -> f32 {
    if x > 0.0 {
        match multiplied_exponent(p) {
            Some(n) => power_by_squaring(x, n),
            None => exp2_nonpositive(p * log2_positive(x)),
        }
    } else {
        0.0
    }
}

/// The largest whole Phong exponent [`phong`] raises by multiplication: the error bound `(p - 1) / 2` ulp stays
/// below 1e-6 relative up to it.
pub const MULTIPLIED_EXPONENT_MAX: u32 = 16;

/// `p` as a whole exponent that [`phong`] raises by multiplication, if it is one (0 ..= [`MULTIPLIED_EXPONENT_MAX`]).
#[inline(always)]
pub fn multiplied_exponent(p: f32) -> Option<u32> {
    (p >= 0.0 && p <= MULTIPLIED_EXPONENT_MAX as f32 && p.fract() == 0.0).then_some(p as u32)
}

/// `x^n` by binary powering: the set bits of `n` from the lowest, squaring between them. Each of the at most `n - 1`
/// multiplies rounds once, so the result is within `(n - 1) / 2` ulp of `x^n`. The SIMD lanes repeat it operation
/// for operation (the leading `1 * x` is exact).
#[inline(always)]
pub fn power_by_squaring(x: f32, n: u32) -> f32 {
    let (mut result, mut base, mut n) = (1.0f32, x, n);
    loop {
        if n & 1 == 1 {
            result *= base;
        }
        n >>= 1;
        if n == 0 {
            return result;
        }
        base *= base;
    }
}

/// `2 / ((2k + 1) ln 2)`: `log2 m = (2 / ln 2) atanh(s)` with `s = (m - 1) / (m + 1)`, whose odd series these are.
pub const LOG2_SERIES: [f32; 5] = [2.885_39, 0.961_796_7, 0.577_078, 0.412_198_6, 0.320_598_9];
/// `ln(2)^k / k!`: the Taylor series of `2^f`.
pub const EXP2_SERIES: [f32; 8] = [
    1.0,
    std::f32::consts::LN_2,
    0.240_226_5,
    0.055_504_11,
    0.009_618_129,
    0.001_333_355_8,
    0.000_154_035_3,
    0.000_015_252_734,
];
/// `exp2_nonpositive` answers 0 below this: `2^y` is no longer a normal f32 there.
pub const EXP2_LOWEST: f32 = -126.0;

/// `log2 x` of a positive finite `x` (subnormals included), to 2 ulp: `x = 2^e m` with `m` in
/// [sqrt(1/2), sqrt(2)), and `log2 m` by five terms of the atanh series (`|s| <= 0.172`; the next term is below
/// 1e-9).
#[inline(always)]
pub fn log2_positive(x: f32) -> f32 {
    // Subnormals are scaled into the normal range first, so the exponent bits mean what they say.
    let subnormal = x < f32::MIN_POSITIVE;
    let x = if subnormal { x * 8_388_608.0 } else { x };
    let bits = x.to_bits() as i32;
    // The exponent that brings x to [sqrt(1/2), sqrt(2)): offset from sqrt(1/2)'s bits.
    let offset = bits.wrapping_sub(0x3f35_04f3);
    let e = (offset >> 23) as f32 - if subnormal { 23.0 } else { 0.0 };
    let m = f32::from_bits((bits - (offset & !0x007f_ffff)) as u32);
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let c = LOG2_SERIES;
    let series = c[0] + s2 * (c[1] + s2 * (c[2] + s2 * (c[3] + s2 * c[4])));
    e + s * series
}

/// `2^y` for `y <= 0` to 2 ulp, 0 below [`EXP2_LOWEST`]: `y = n + f` with `n` the nearest integer,
/// `2^f` by eight Taylor terms (`|f| <= 0.5`; the next term is below 1e-8), scaled by `2^n` in the exponent bits.
#[inline(always)]
pub fn exp2_nonpositive(y: f32) -> f32 {
    if y.is_nan() || y < EXP2_LOWEST {
        return 0.0;
    }
    let n = (y + 0.5).floor();
    let f = y - n;
    let c = EXP2_SERIES;
    let series = c[0] + f * (c[1] + f * (c[2] + f * (c[3] + f * (c[4] + f * (c[5] + f * (c[6] + f * c[7]))))));
    series * f32::from_bits(((n as i32 + 127) << 23) as u32)
}

/// The shading factor with white light and no shadow: `f = ambient + direct` (no highlight).
#[inline]
pub fn shading_factor(gradient: Vec3, dir: Vec3, min_spacing_mm: f32, shading: Shading) -> f32 {
    let lit = Lit::at(gradient, dir, None, min_spacing_mm, &shading, false);
    lit.factor(1.0, 1.0)
}

/// A KM layer's reflectance `r` (with transmittance `t`) lit by `lit` in a band of light `e` reaching it with
/// fraction `s`: `min(f r + spec (1 - t), 1 - t)`, never below 0.
#[inline(always)]
pub fn lit_reflectance(lit: &Lit, r: f32, t: f32, e: f32, s: f32) -> f32 {
    let opacity = (1.0 - t).max(0.0);
    (lit.factor(e, s) * r + lit.highlight(e, s) * opacity)
        .min(opacity)
        .max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn matte() -> Shading {
        Shading {
            ambient: 0.3,
            diffuse: 0.7,
            specular: 0.0,
            ..Shading::default()
        }
    }

    #[test]
    fn zero_and_non_finite_gradients_do_not_shade() {
        let s = Shading::default();
        for g in [Vec3::ZERO, Vec3::splat(f32::NAN), Vec3::splat(f32::INFINITY)] {
            let lit = Lit::at(g, Vec3::Z, None, 1.0, &s, false);
            assert_eq!(lit.factor(1.0, 1.0), 1.0);
            assert_eq!(lit.highlight(1.0, 1.0), 0.0);
        }
    }

    #[test]
    fn strong_surfaces_get_lambert_shading() {
        let s = matte();
        let facing = shading_factor(Vec3::new(0.0, 0.0, -10.0), Vec3::Z, 1.0, s);
        assert!((facing - 1.0).abs() < 1e-6);
        let edge_on = shading_factor(Vec3::new(10.0, 0.0, 0.0), Vec3::Z, 1.0, s);
        assert!((edge_on - s.ambient).abs() < 1e-6);
        // Weak gradients fade towards unshaded.
        let weak = shading_factor(Vec3::new(0.01, 0.0, 0.0), Vec3::Z, 1.0, s);
        assert!(weak > 0.85 && weak < 1.0, "{weak}");
    }

    #[test]
    fn the_headlight_highlight_peaks_facing_the_viewer() {
        let s = Shading::default();
        let facing = Lit::at(Vec3::new(0.0, 0.0, -10.0), Vec3::Z, None, 1.0, &s, false);
        assert!((facing.specular - s.specular).abs() < 1e-6);
        let tilted = Lit::at(Vec3::new(5.0, 0.0, -10.0), Vec3::Z, None, 1.0, &s, false);
        let cos: f32 = 10.0 / 125f32.sqrt();
        assert!((tilted.specular - s.specular * cos.powf(s.shininess)).abs() < 1e-6);
    }

    #[test]
    fn a_directional_light_uses_its_own_direction_and_half_vector() {
        let s = Shading::default();
        // Light from +x, viewer along -z (ray along +z): the half vector is (1, 0, -1) / sqrt 2.
        let l = Vec3::X;
        let lit_x = Lit::at(Vec3::new(10.0, 0.0, 0.0), Vec3::Z, Some(l), 1.0, &s, true);
        assert!((lit_x.direct - s.diffuse).abs() < 1e-6);
        let h = Vec3::new(1.0, 0.0, -1.0).normalize();
        let lit_h = Lit::at(h * 10.0, Vec3::Z, Some(l), 1.0, &s, true);
        assert!((lit_h.specular - s.specular).abs() < 1e-5, "{lit_h:?}");
        // A light straight behind the volume, seen against: no half vector, no highlight.
        let behind = Lit::at(Vec3::Z, Vec3::Z, Some(Vec3::Z), 1.0, &s, true);
        assert_eq!(behind.specular, 0.0);
    }

    #[test]
    fn shadow_and_light_colour_scale_only_the_direct_light() {
        let s = Shading::default();
        let lit = Lit::at(Vec3::new(0.0, 0.0, -10.0), Vec3::Z, None, 1.0, &s, false);
        assert!((lit.factor(1.0, 0.0) - s.ambient).abs() < 1e-6);
        assert_eq!(lit.highlight(1.0, 0.0), 0.0);
        assert!((lit.factor(0.5, 1.0) - (s.ambient + 0.5 * s.diffuse)).abs() < 1e-6);
        // Homogeneous regions (w = 0) in full shadow keep only the ambient part too.
        let flat = Lit::at(Vec3::new(1e-6, 0.0, 0.0), Vec3::Z, None, 1.0, &s, false);
        assert!((flat.factor(1.0, 0.0) - s.ambient).abs() < 1e-4);
        assert!((flat.factor(1.0, 1.0) - 1.0).abs() < 1e-4);
    }

    #[test]
    fn lit_km_reflectance_never_exceeds_the_layers_opacity() {
        let s = Shading {
            ambient: 1.0,
            diffuse: 1.0,
            specular: 1.0,
            ..Shading::default()
        };
        let lit = Lit::at(Vec3::new(0.0, 0.0, -10.0), Vec3::Z, None, 1.0, &s, true);
        for (r, t) in [(0.0, 1.0), (0.5, 0.5), (0.999, 0.0), (0.0, 0.0), (1.0, 0.0)] {
            let lr = lit_reflectance(&lit, r, t, 1.0, 1.0);
            assert!(lr >= 0.0 && lr + t <= 1.0 + 1e-6, "{r} {t}: {lr}");
        }
        // A clear layer stays clear whatever the light.
        assert_eq!(lit_reflectance(&lit, 0.0, 1.0, 1.0, 1.0), 0.0);
        // Default coefficients sum to 1: a facing white scatterer keeps its reflectance.
        let d = Shading::default();
        let lit = Lit::at(Vec3::new(0.0, 0.0, -10.0), Vec3::Z, None, 1.0, &d, true);
        assert!((lit_reflectance(&lit, 0.6, 0.4, 1.0, 1.0) - 0.6).abs() < 1e-6);
    }

    #[test]
    fn phong_is_zero_at_zero_and_one_at_one() {
        assert_eq!(phong(0.0, 0.0), 0.0);
        assert_eq!(phong(0.0, 10.0), 0.0);
        assert_eq!(phong(1.0, 1000.0), 1.0);
        assert_eq!(phong(1.0, 0.0), 1.0);
        assert_eq!(phong(f32::from_bits(1), 0.0), 1.0);
        assert_eq!(phong(0.5, 2.0), 0.25);
        assert_eq!(phong(0.5, 1000.0), 0.0);
    }

    /// Ulps between two positive finite floats.
    fn ulps(a: f32, b: f32) -> u32 {
        a.to_bits().abs_diff(b.to_bits())
    }

    #[test]
    fn the_log2_and_exp2_polynomials_are_within_two_ulp_of_libm() {
        // log2 over every binade from the smallest subnormal to 1, 64 mantissas each, and around 1.
        let mut worst_log = 0.0f64;
        for bits in (1u32..=0x3f80_0000).step_by(0x2_0000).chain(0x3f7f_ff00..=0x3f80_0000) {
            let x = f32::from_bits(bits);
            let (ours, exact) = (log2_positive(x) as f64, (x as f64).log2());
            // Relative error in units of f32's epsilon (x = 1 gives exactly 0).
            let scale = exact.abs().max(1e-30) * f32::EPSILON as f64;
            worst_log = worst_log.max((ours - exact).abs() / scale);
        }
        assert!(worst_log < 2.0, "log2: {worst_log} ulp");
        // exp2 over [-126, 0] (below it ours is 0, libm's a subnormal).
        let mut worst_exp = 0;
        for i in 0..=126_000 {
            let y = (-(i as f32) * 1e-3).max(EXP2_LOWEST);
            let (ours, libm) = (exp2_nonpositive(y), y.exp2());
            worst_exp = worst_exp.max(ulps(ours, libm));
        }
        assert!(worst_exp <= 2, "exp2: {worst_exp} ulp");
        assert_eq!(exp2_nonpositive(0.0), 1.0);
        assert_eq!(exp2_nonpositive(-0.0), 1.0);
        assert_eq!(exp2_nonpositive(-1.0), 0.5);
        assert_eq!(exp2_nonpositive(-126.5), 0.0);
        assert_eq!(exp2_nonpositive(f32::NEG_INFINITY), 0.0);
        assert_eq!(exp2_nonpositive(f32::NAN), 0.0);
    }

    #[test]
    fn phong_is_libms_power_to_within_its_rounding() {
        // p log2 x carries log2's relative error into the exponent, so the tolerance grows with |p log2 x| as
        // libm's own exp2(p log2 x) does.
        for p in [0.5f32, 1.0, 3.0, 10.0, 128.0, 1000.0] {
            for i in 1..=2000 {
                let x = i as f32 / 2000.0;
                let y = p * x.log2();
                let (ours, libm) = (phong(x, p), y.exp2());
                let tolerance = 1e-6 * (1.0 + y.abs()) * libm + 1e-37;
                assert!(
                    (ours - libm).abs() <= tolerance,
                    "phong({x}, {p}) = {ours}, libm {libm}"
                );
            }
        }
    }

    #[test]
    fn whole_exponents_are_multiplied_within_their_error_bound() {
        assert_eq!(multiplied_exponent(10.0), Some(10));
        assert_eq!(multiplied_exponent(0.0), Some(0));
        assert_eq!(multiplied_exponent(16.0), Some(16));
        for p in [17.0, 10.5, -1.0, f32::NAN, f32::INFINITY, 1e9] {
            assert_eq!(multiplied_exponent(p), None, "{p}");
        }
        for n in 0..=MULTIPLIED_EXPONENT_MAX {
            // (n - 1) / 2 ulp of the result, relative; the squares' chain rounds at most n - 1 times.
            let bound = (n.max(1) - 1) as f64 / 2.0 * f32::EPSILON as f64;
            let mut worst = 0.0f64;
            for i in 1..=20_000 {
                let x = i as f32 / 20_000.0;
                let exact = (x as f64).powi(n as i32);
                if exact < f32::MIN_POSITIVE as f64 {
                    // Subnormal results carry absolute, not relative, rounding.
                    assert!((power_by_squaring(x, n) as f64 - exact).abs() < 1e-44 * n as f64);
                    continue;
                }
                let ours = power_by_squaring(x, n) as f64;
                worst = worst.max((ours - exact).abs() / exact);
                assert_eq!(phong(x, n as f32), ours as f32, "phong({x}, {n}) multiplies");
            }
            assert!(worst <= bound, "x^{n}: {worst:e} relative, bound {bound:e}");
        }
        assert_eq!(power_by_squaring(0.5, 10), 1.0 / 1024.0);
        assert_eq!(power_by_squaring(1.0, 16), 1.0);
        assert_eq!(phong(0.0, 10.0), 0.0);
        assert_eq!(phong(f32::NAN, 10.0), 0.0);
    }

    #[test]
    fn validation_names_the_parameter_and_normalises_the_direction() {
        let bad = Shading {
            specular: f32::NAN,
            ..Shading::default()
        };
        assert!(matches!(bad.validated(), Err(ShadingError::Coefficient("specular", _))));
        let s = Shading {
            light: LightDirection::World(Vec3::new(0.0, 3.0, 4.0)),
            ..Shading::default()
        }
        .validated()
        .unwrap();
        assert_eq!(s.light, LightDirection::World(Vec3::new(0.0, 0.6, 0.8)));
        let zero = Shading {
            light: LightDirection::View(Vec3::ZERO),
            ..Shading::default()
        };
        assert!(matches!(zero.validated(), Err(ShadingError::Direction(_))));
        let shiny = Shading {
            shininess: 1e9,
            ..Shading::default()
        };
        assert!(matches!(shiny.validated(), Err(ShadingError::Shininess(_))));
    }
}
