//! Colour types and conversions: CIE XYZ, linear sRGB, encoded sRGB, and the conversion between them.
//!
//! Colours are never bare vectors: [`Xyz`] is CIE XYZ (Y = 1 for a perfect white under the scene light), [`Rgb`] is
//! *linear* sRGB (IEC 61966-2-1 primaries and white, no transfer curve), [`Srgb8`] is 8-bit encoded sRGB.

pub mod lab;
pub mod rgb_to_spectrum;

use std::ops::{Add, Mul};

/// CIE XYZ tristimulus values.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Xyz {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Xyz {
    pub const fn new(x: f64, y: f64, z: f64) -> Self {
        Self { x, y, z }
    }
    pub fn to_array(self) -> [f64; 3] {
        [self.x, self.y, self.z]
    }
}

impl Add for Xyz {
    type Output = Xyz;
    fn add(self, o: Xyz) -> Xyz {
        Xyz::new(self.x + o.x, self.y + o.y, self.z + o.z)
    }
}

impl Mul<f64> for Xyz {
    type Output = Xyz;
    fn mul(self, s: f64) -> Xyz {
        Xyz::new(self.x * s, self.y * s, self.z * s)
    }
}

/// Linear sRGB (IEC 61966-2-1 primaries, D65 2-degree white). Values outside [0, 1] are out of gamut.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Rgb {
    pub r: f64,
    pub g: f64,
    pub b: f64,
}

impl Rgb {
    pub const BLACK: Rgb = Rgb::new(0.0, 0.0, 0.0);
    pub const WHITE: Rgb = Rgb::new(1.0, 1.0, 1.0);

    pub const fn new(r: f64, g: f64, b: f64) -> Self {
        Self { r, g, b }
    }
    pub fn to_array(self) -> [f64; 3] {
        [self.r, self.g, self.b]
    }
    pub fn from_array(a: [f64; 3]) -> Self {
        Self::new(a[0], a[1], a[2])
    }
    /// Luminance Y of this linear sRGB colour.
    pub fn luminance(self) -> f64 {
        let m = &SRGB_TO_XYZ;
        m[1][0] * self.r + m[1][1] * self.g + m[1][2] * self.b
    }
    /// XYZ relative to the sRGB (2-degree D65) white.
    pub fn to_xyz(self) -> Xyz {
        Xyz::from_array3(mat_vec(&SRGB_TO_XYZ, self.to_array()))
    }
    pub fn is_finite(self) -> bool {
        self.r.is_finite() && self.g.is_finite() && self.b.is_finite()
    }

    /// Brings the colour into [0, 1]^3 without ever producing NaN (a NaN channel becomes 0).
    pub fn into_gamut(self, mapping: GamutMapping) -> Rgb {
        let sane = |v: f64| if v.is_nan() { 0.0 } else { v };
        let c = Rgb::new(sane(self.r), sane(self.g), sane(self.b));
        match mapping {
            GamutMapping::Clip => Rgb::new(clamp01(c.r), clamp01(c.g), clamp01(c.b)),
            GamutMapping::Desaturate => desaturate_into_gamut(c),
        }
    }

    /// Encodes to 8-bit sRGB after gamut mapping.
    pub fn to_srgb8(self, mapping: GamutMapping) -> Srgb8 {
        let c = self.into_gamut(mapping);
        Srgb8([encode8(c.r), encode8(c.g), encode8(c.b)])
    }
}

impl Xyz {
    fn from_array3(a: [f64; 3]) -> Self {
        Xyz::new(a[0], a[1], a[2])
    }
}

impl Add for Rgb {
    type Output = Rgb;
    fn add(self, o: Rgb) -> Rgb {
        Rgb::new(self.r + o.r, self.g + o.g, self.b + o.b)
    }
}

impl Mul<f64> for Rgb {
    type Output = Rgb;
    fn mul(self, s: f64) -> Rgb {
        Rgb::new(self.r * s, self.g * s, self.b * s)
    }
}

/// How out-of-gamut linear RGB is brought into [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GamutMapping {
    /// Clamp each channel: cheap, shifts hue of saturated colours.
    Clip,
    /// Keep luminance and hue: mix towards the grey of equal luminance until no channel is negative, then scale
    /// down if a channel exceeds 1. The default.
    #[default]
    Desaturate,
}

fn clamp01(v: f64) -> f64 {
    if v.is_nan() {
        0.0
    } else {
        v.clamp(0.0, 1.0)
    }
}

fn desaturate_into_gamut(c: Rgb) -> Rgb {
    let y = c.luminance().clamp(0.0, 1.0);
    let min = c.r.min(c.g).min(c.b);
    let mut out = c;
    if min < 0.0 {
        // Mix t towards grey (y, y, y): channel c + t (y - c) >= 0 for the smallest channel.
        let denom = y - min;
        let t = if denom > 0.0 {
            (-min / denom).clamp(0.0, 1.0)
        } else {
            1.0
        };
        out = Rgb::new(c.r + t * (y - c.r), c.g + t * (y - c.g), c.b + t * (y - c.b));
    }
    let max = out.r.max(out.g).max(out.b);
    if max > 1.0 {
        out = out * (1.0 / max);
    }
    Rgb::new(clamp01(out.r), clamp01(out.g), clamp01(out.b))
}

/// 8-bit encoded sRGB.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Srgb8(pub [u8; 3]);

impl Srgb8 {
    /// Decodes to linear sRGB.
    pub fn to_linear(self) -> Rgb {
        Rgb::new(
            srgb_decode(self.0[0] as f64 / 255.0),
            srgb_decode(self.0[1] as f64 / 255.0),
            srgb_decode(self.0[2] as f64 / 255.0),
        )
    }
}

/// The sRGB transfer curve (IEC 61966-2-1), linear -> encoded, for v in [0, 1].
pub fn srgb_encode(v: f64) -> f64 {
    if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

/// Inverse of [`srgb_encode`].
pub fn srgb_decode(e: f64) -> f64 {
    if e <= 0.040_45 {
        e / 12.92
    } else {
        ((e + 0.055) / 1.055).powf(2.4)
    }
}

/// The 8-bit code of linear `v`: the code of [`encode8_by_curve`] for every f64, from a search over the linear values
/// where the code steps up instead of a `powf` per channel (a frame encodes 0.8 M channels at 512x512).
fn encode8(v: f64) -> u8 {
    let steps = srgb8_steps();
    // NaN compares false everywhere and gets code 0, as `clamp01` gives it.
    let mut code = 0usize;
    for half in [128, 64, 32, 16, 8, 4, 2, 1] {
        if v >= steps[code + half] {
            code += half;
        }
    }
    code as u8
}

/// The encode by the curve itself, which [`encode8`] reproduces.
fn encode8_by_curve(v: f64) -> u8 {
    (srgb_encode(clamp01(v)) * 255.0 + 0.5).floor().clamp(0.0, 255.0) as u8
}

/// Entry k (1..=255): the least f64 whose code by the curve is at least k; entry 0 is minus infinity (every number
/// above it has code 0 or more). The curve's code never decreases as v grows, and non-negative f64 are ordered as
/// their bits, so a bisection over the bits finds each entry exactly.
fn srgb8_steps() -> &'static [f64; 256] {
    static STEPS: std::sync::OnceLock<[f64; 256]> = std::sync::OnceLock::new();
    STEPS.get_or_init(|| {
        let mut steps = [f64::NEG_INFINITY; 256];
        for (code, step) in steps.iter_mut().enumerate().skip(1) {
            // Invariant: code(lo) < code <= code(hi).
            let (mut lo, mut hi) = (0.0f64.to_bits(), 1.0f64.to_bits());
            while hi - lo > 1 {
                let mid = lo + (hi - lo) / 2;
                if usize::from(encode8_by_curve(f64::from_bits(mid))) >= code {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            *step = f64::from_bits(hi);
        }
        steps
    })
}

/// Linear sRGB -> XYZ (IEC 61966-2-1). Its row sums give the sRGB white (0.9505, 1, 1.089).
pub const SRGB_TO_XYZ: [[f64; 3]; 3] = [
    [0.4124, 0.3576, 0.1805],
    [0.2126, 0.7152, 0.0722],
    [0.0193, 0.1192, 0.9505],
];

/// The sRGB reference white (D65, 2-degree observer) implied by [`SRGB_TO_XYZ`].
pub fn srgb_white() -> Xyz {
    Rgb::WHITE.to_xyz()
}

/// Bradford cone-response matrix.
const BRADFORD: [[f64; 3]; 3] = [
    [0.8951, 0.2664, -0.1614],
    [-0.7502, 1.7135, 0.0367],
    [0.0389, -0.0685, 1.0296],
];

/// XYZ (relative to some source white) -> linear sRGB: a Bradford adaptation from the source white to the sRGB white,
/// then the inverse sRGB matrix. Built once per wavelength grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct XyzToRgb {
    pub matrix: [[f64; 3]; 3],
}

impl XyzToRgb {
    /// Conversion for XYZ whose white is `source_white`, so that `source_white` maps to RGB (1, 1, 1).
    pub fn adapting_from(source_white: Xyz) -> Self {
        let to_rgb = mat_inverse(&SRGB_TO_XYZ);
        let adapt = bradford(source_white, srgb_white());
        Self {
            matrix: mat_mul(&to_rgb, &adapt),
        }
    }

    pub fn convert(&self, xyz: Xyz) -> Rgb {
        Rgb::from_array(mat_vec(&self.matrix, xyz.to_array()))
    }

    /// The inverse: linear sRGB -> XYZ relative to the source white.
    pub fn inverse(&self) -> [[f64; 3]; 3] {
        mat_inverse(&self.matrix)
    }
}

/// Bradford chromatic adaptation matrix from white `src` to white `dst`.
pub fn bradford(src: Xyz, dst: Xyz) -> [[f64; 3]; 3] {
    let s = mat_vec(&BRADFORD, src.to_array());
    let d = mat_vec(&BRADFORD, dst.to_array());
    let scale = [
        [d[0] / s[0], 0.0, 0.0],
        [0.0, d[1] / s[1], 0.0],
        [0.0, 0.0, d[2] / s[2]],
    ];
    mat_mul(&mat_inverse(&BRADFORD), &mat_mul(&scale, &BRADFORD))
}

pub(crate) fn mat_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

pub(crate) fn mat_mul(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut out = [[0.0; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, cell) in row.iter_mut().enumerate() {
            *cell = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    out
}

pub(crate) fn mat_inverse(m: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let [[a, b, c], [d, e, f], [g, h, i]] = *m;
    let co = [
        [e * i - f * h, c * h - b * i, b * f - c * e],
        [f * g - d * i, a * i - c * g, c * d - a * f],
        [d * h - e * g, b * g - a * h, a * e - b * d],
    ];
    let det = a * co[0][0] + b * co[1][0] + c * co[2][0];
    let mut out = [[0.0; 3]; 3];
    for (r, row) in out.iter_mut().enumerate() {
        for (col, cell) in row.iter_mut().enumerate() {
            *cell = co[r][col] / det;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_rng::XorShift;

    #[test]
    fn the_8_bit_encode_by_its_steps_is_the_curves_for_every_value() {
        let steps = srgb8_steps();
        for (code, &step) in steps.iter().enumerate().skip(1) {
            let below = f64::from_bits(step.to_bits() - 1);
            assert_eq!(usize::from(encode8_by_curve(step)), code, "the step to {code}");
            assert_eq!(
                usize::from(encode8_by_curve(below)),
                code - 1,
                "just below the step to {code}"
            );
            for ulps in 0..64 {
                for v in [
                    f64::from_bits(step.to_bits() - ulps),
                    f64::from_bits(step.to_bits() + ulps),
                ] {
                    assert_eq!(
                        encode8(v),
                        encode8_by_curve(v),
                        "{v:e}, {ulps} ulps from the step to {code}"
                    );
                }
            }
        }
        let mut rng = XorShift(0x2545_f491_4f6c_dd1d);
        for _ in 0..200_000 {
            let v = 1.2 * rng.next_f64() - 0.1;
            assert_eq!(encode8(v), encode8_by_curve(v), "{v:e}");
            let tiny = rng.log_uniform(-320.0, 0.0);
            assert_eq!(encode8(tiny), encode8_by_curve(tiny), "{tiny:e}");
        }
        let odd = [
            0.0,
            -0.0,
            1.0,
            f64::MIN_POSITIVE,
            5e-324,
            -5e-324,
            0.003_130_8,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MAX,
            -f64::MAX,
        ];
        for v in odd {
            assert_eq!(encode8(v), encode8_by_curve(v), "{v:e}");
        }
    }

    #[test]
    fn srgb_white_maps_to_one() {
        let conv = XyzToRgb::adapting_from(srgb_white());
        let rgb = conv.convert(srgb_white());
        for c in rgb.to_array() {
            assert!((c - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn transfer_curve_round_trips_and_is_continuous() {
        for i in 0..=1000 {
            let v = i as f64 / 1000.0;
            assert!((srgb_decode(srgb_encode(v)) - v).abs() < 1e-12);
        }
        // The two pieces meet at the break point.
        let below = 12.92 * 0.003_130_8;
        let above = 1.055 * 0.003_130_8f64.powf(1.0 / 2.4) - 0.055;
        assert!((below - above).abs() < 1e-4);
    }

    #[test]
    fn gamut_mapping_never_produces_nan_and_stays_in_range() {
        let cases = [
            Rgb::new(f64::NAN, 0.5, 0.5),
            Rgb::new(-1.0, 0.2, 3.0),
            Rgb::new(f64::INFINITY, 0.0, 0.0),
            Rgb::new(f64::NEG_INFINITY, -5.0, 0.0),
            Rgb::new(-0.1, -0.1, -0.1),
            Rgb::new(2.0, 2.0, 2.0),
        ];
        for c in cases {
            for m in [GamutMapping::Clip, GamutMapping::Desaturate] {
                let o = c.into_gamut(m);
                for v in o.to_array() {
                    assert!(v.is_finite() && (0.0..=1.0).contains(&v), "{c:?} {m:?} -> {o:?}");
                }
                let _ = c.to_srgb8(m);
            }
        }
        // In-gamut colours are untouched.
        let c = Rgb::new(0.2, 0.5, 0.9);
        assert_eq!(c.into_gamut(GamutMapping::Desaturate), c);
    }

    #[test]
    fn desaturation_keeps_luminance_of_negative_colours() {
        let c = Rgb::new(-0.05, 0.4, 0.1);
        let o = c.into_gamut(GamutMapping::Desaturate);
        assert!((o.luminance() - c.luminance()).abs() < 1e-9);
        assert!(o.r >= 0.0);
    }

    #[test]
    fn srgb8_round_trip() {
        for v in 0..=255u8 {
            let lin = Srgb8([v, v, v]).to_linear();
            assert_eq!(lin.to_srgb8(GamutMapping::Clip).0, [v, v, v]);
        }
    }
}
