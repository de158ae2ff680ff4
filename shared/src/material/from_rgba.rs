//! Materials from an RGBA transfer function, so that the spectral modes render any dataset that has a transfer
//! function and no hand-written material map, and look like its RGBA rendering.
//!
//! **Colour.** Each transfer-function colour (linear sRGB, clamped to [0, 1]) becomes a reflectance spectrum by the
//! Jakob-Hanika direct fit on the render's grid ([`JakobHanika`], the same method the spectral renderer uses for
//! its backgrounds), which is bounded in [0, 1] by construction; it is then clamped to
//! [[`REFLECTANCE_MIN`], [`REFLECTANCE_MAX`]] so that the Kubelka-Munk inverse stays finite and positive (black
//! and white are reached to within 0.1 and 0.01 CIEDE2000). That spectrum is taken as the infinitely thick
//! layer's reflectance `R_inf`, so a thick homogeneous region shows the transfer function's colour, and per band
//!
//! ```text
//! K/S = q = (1 - R)^2 / (2R)        a = 1 + q = (1 + R^2) / (2R)        b = sqrt(q (q + 2)) = (1 - R^2) / (2R)
//! ```
//!
//! (`a` and `b` of the paper's eq. (2), here without a square root or a cancellation).
//!
//! **Opacity.** A transfer function's `alpha` is the opacity of a sample one unit step long (the smallest voxel
//! spacing, see [`crate::transfer`]): what lies behind it is seen attenuated by `1 - alpha`. In the Kubelka-Munk
//! model the viewer's light crosses a layer twice, in and back out: whatever lies behind a layer of transmittance
//! `T` (deeper layers, the background, eq. (4)'s `T^2 R_g`) is seen attenuated by `T^2`. So the layer one unit step
//! thick is given `T^2 = 1 - alpha` ([`LayerOpacity::RoundTrip`], the default): the spectral image hides what is
//! behind exactly as much as the RGBA image does. [`LayerOpacity::OneWay`] (`T = 1 - alpha`) is kept to measure
//! the choice: it makes every region look about twice as opaque (the test `rgba_and_spectral_look_alike` in the
//! service measures both).
//!
//! With `R_inf` and `T` at thickness `d` fixed, the layer's `S d` has a closed form. From eq. (2),
//! `1/T = cosh(x) + (a/b) sinh(x)` with `x = b S d`; with `a = cosh(phi)`, `b = sinh(phi)` this is
//! `b/T = sinh(x + phi)`, so `x = asinh(b/T) - asinh(b)`, and without the cancellation of that difference
//!
//! ```text
//! x = asinh(D),   D = b (1 - T^2) / (T (a + sqrt(T^2 + b^2))),   S = x / (b d),   K = q S
//! ```
//!
//! where `1 - T^2` is the opacity itself (round trip) or `alpha (2 - alpha)` (one way), never a difference of
//! nearly equal numbers. `S d = x / b` is computed as `(asinh(D) / D) (D / b)`, which stays exact as `R -> 1`
//! (`b -> 0`), where it tends to the pure scatterer's `(1 - T) / T`. Alpha 0 gives `K = S = 0` (clear); alpha is capped at
//! [`ALPHA_MAX`] so that K and S stay finite (a unit step then passes 1e-6 of the light behind it: opaque).
//!
//! **Between points.** A material map mixes K and S linearly between its points, a transfer function colour and
//! alpha; to follow the transfer function, every segment with some opacity is cut into [`SUBDIVISIONS`] parts
//! (at most [`MAX_DERIVED_POINTS`] points in all), each new point taking the transfer function's colour and
//! alpha there.

use super::map::{MaterialMap, MaterialMapError, MaterialPoint};
use super::MaterialSamples;
use crate::color::rgb_to_spectrum::JakobHanika;
use crate::color::Rgb;
use crate::spectrum::{SampledSpectrum, WavelengthGrid};
use crate::transfer::RgbaTransferFunction;

/// Smallest reflectance a derived material gets (black reads as this: L* 0.09).
pub const REFLECTANCE_MIN: f64 = 1e-4;
/// Largest reflectance a derived material gets (white reads as this; below 1 so that K/S > 0).
pub const REFLECTANCE_MAX: f64 = 1.0 - 1e-4;
/// Largest opacity per unit step a derived material gets: K and S stay finite.
pub const ALPHA_MAX: f64 = 1.0 - 1e-6;
/// Parts each transfer-function segment with some opacity is cut into.
pub const SUBDIVISIONS: usize = 4;
/// Most points of a derived material map (a transfer function has at most 256; fewer subdivisions beyond).
pub const MAX_DERIVED_POINTS: usize = 1024;

/// What "the opacity of a layer one unit step thick" means in Kubelka-Munk terms (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LayerOpacity {
    /// `1 - T^2`: what lies behind the layer is seen attenuated by `T^2` (light in and back out), as the RGBA
    /// compositing attenuates it by `1 - alpha`.
    #[default]
    RoundTrip,
    /// `1 - T`: the layer's one-way transmittance.
    OneWay,
}

/// Errors deriving materials.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FromRgbaError {
    #[error("unit step: {0} mm must be finite and > 0")]
    UnitStep(f64),
    #[error("the grid has no bands")]
    NoBands,
    #[error(transparent)]
    Map(#[from] MaterialMapError),
}

/// K and S (1/mm) of a medium whose infinitely thick layer reflects `r_inf` and whose layer of thickness `d` mm has
/// opacity `alpha` in the sense of `opacity`. `r_inf` is clamped to [[`REFLECTANCE_MIN`], [`REFLECTANCE_MAX`]] and
/// `alpha` to [0, [`ALPHA_MAX`]] (NaN reads as 0 for alpha and as [`REFLECTANCE_MIN`] for `r_inf`); `d` must be
/// finite and positive, else the result is `(0, 0)`. Never NaN or infinite.
pub fn ks_for_layer(r_inf: f64, alpha: f64, d: f64, opacity: LayerOpacity) -> (f64, f64) {
    let alpha = if alpha.is_nan() {
        0.0
    } else {
        alpha.clamp(0.0, ALPHA_MAX)
    };
    if alpha == 0.0 || !(d.is_finite() && d > 0.0) {
        return (0.0, 0.0);
    }
    let r = if r_inf.is_nan() {
        REFLECTANCE_MIN
    } else {
        r_inf.clamp(REFLECTANCE_MIN, REFLECTANCE_MAX)
    };
    // T and 1 - T^2, each from alpha without cancellation.
    let (t, one_minus_t2) = match opacity {
        LayerOpacity::RoundTrip => ((1.0 - alpha).sqrt(), alpha),
        LayerOpacity::OneWay => (1.0 - alpha, alpha * (2.0 - alpha)),
    };
    let q = (1.0 - r) * (1.0 - r) / (2.0 * r);
    let a = (1.0 + r * r) / (2.0 * r);
    let b = (1.0 - r) * (1.0 + r) / (2.0 * r);
    let d_over_b = one_minus_t2 / (t * (a + (t * t + b * b).sqrt()));
    let big_d = b * d_over_b;
    // asinh(D) / D, 1 - D^2/6 below where the quotient loses precision.
    let ratio = if big_d < 1e-4 {
        1.0 - big_d * big_d / 6.0
    } else {
        big_d.asinh() / big_d
    };
    let s = ratio * d_over_b / d;
    (q * s, s)
}

/// Derives material maps from RGBA transfer functions on one wavelength grid.
#[derive(Debug, Clone)]
pub struct FromRgba {
    fitter: JakobHanika,
    bands: usize,
    unit_step_mm: f64,
    opacity: LayerOpacity,
}

impl FromRgba {
    /// For a volume whose unit step (its smallest voxel spacing) is `unit_step_mm`, on `grid`.
    pub fn new(grid: &WavelengthGrid, unit_step_mm: f64) -> Result<Self, FromRgbaError> {
        if !(unit_step_mm.is_finite() && unit_step_mm > 0.0) {
            return Err(FromRgbaError::UnitStep(unit_step_mm));
        }
        if grid.is_empty() {
            return Err(FromRgbaError::NoBands);
        }
        Ok(Self {
            fitter: JakobHanika::new(grid),
            bands: grid.len(),
            unit_step_mm,
            opacity: LayerOpacity::default(),
        })
    }

    /// The same with another meaning of opacity (for measurements; the default is [`LayerOpacity::RoundTrip`]).
    pub fn with_opacity(mut self, opacity: LayerOpacity) -> Self {
        self.opacity = opacity;
        self
    }

    /// The bounded reflectance spectrum of `rgb` (linear sRGB, clamped to [0, 1]; NaN reads as 0), in
    /// [[`REFLECTANCE_MIN`], [`REFLECTANCE_MAX`]].
    pub fn reflectance(&self, rgb: Rgb) -> SampledSpectrum {
        let c = |v: f64| if v.is_nan() { 0.0 } else { v.clamp(0.0, 1.0) };
        let rgb = Rgb::new(c(rgb.r), c(rgb.g), c(rgb.b));
        let fit = self.fitter.fit(rgb);
        self.fitter
            .spectrum(fit.coefficients)
            .map(|r| r.clamp(REFLECTANCE_MIN, REFLECTANCE_MAX))
    }

    /// The material of colour `rgb` and opacity `alpha` per unit step (index of refraction 1).
    pub fn material(&self, rgb: Rgb, alpha: f64) -> MaterialSamples {
        let n = self.bands;
        if alpha.is_nan() || alpha <= 0.0 {
            return clear(n);
        }
        let r = self.reflectance(rgb);
        let (mut k, mut s) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for &rb in r.values() {
            let (kb, sb) = ks_for_layer(rb, alpha, self.unit_step_mm, self.opacity);
            k.push(kb);
            s.push(sb);
        }
        MaterialSamples {
            k: SampledSpectrum::from_vec(k),
            s: SampledSpectrum::from_vec(s),
            ior: SampledSpectrum::constant(n, 1.0),
        }
    }

    /// The data values (data units) at which [`Self::map`] places materials: the transfer function's points, and
    /// between two of them where either has some opacity, [`SUBDIVISIONS`] - 1 more, evenly spaced (fewer when the
    /// total would pass [`MAX_DERIVED_POINTS`]).
    pub fn sample_values(tf: &RgbaTransferFunction) -> Vec<f64> {
        let pts = tf.points();
        let segments = pts.len().saturating_sub(1).max(1);
        let parts = ((MAX_DERIVED_POINTS - 1) / segments).clamp(1, SUBDIVISIONS);
        let mut values = Vec::with_capacity(pts.len() * parts);
        for (i, p) in pts.iter().enumerate() {
            values.push(p.value);
            if let Some(next) = pts.get(i + 1) {
                if p.alpha > 0.0 || next.alpha > 0.0 {
                    for j in 1..parts {
                        values.push(p.value + (next.value - p.value) * j as f64 / parts as f64);
                    }
                }
            }
        }
        // Strictly increasing for the map (sub-points of a very narrow segment may round onto its ends).
        values.dedup_by(|b, a| *b <= *a);
        values
    }

    /// The material map of `tf`: at each of [`Self::sample_values`], the material of the transfer function's colour
    /// and alpha there.
    pub fn map(&self, tf: &RgbaTransferFunction) -> Result<MaterialMap, FromRgbaError> {
        let points = Self::sample_values(tf)
            .into_iter()
            .map(|value| {
                let (rgb, alpha) = tf.eval(value);
                MaterialPoint {
                    value,
                    material: self.material(rgb, alpha),
                }
            })
            .collect();
        Ok(MaterialMap::new(points)?)
    }
}

fn clear(n: usize) -> MaterialSamples {
    MaterialSamples {
        k: SampledSpectrum::constant(n, 0.0),
        s: SampledSpectrum::constant(n, 0.0),
        ior: SampledSpectrum::constant(n, 1.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::color::lab::{ciede2000, Lab};
    use crate::optics::km;
    use crate::transfer::TransferPoint;

    fn transmittance_for(opacity: LayerOpacity, alpha: f64) -> f64 {
        match opacity {
            LayerOpacity::RoundTrip => (1.0 - alpha).sqrt(),
            LayerOpacity::OneWay => 1.0 - alpha,
        }
    }

    /// The layer of the derived K and S has the asked R_inf and transmittance, over reflectances from near black to
    /// near white, opacities from 1e-9 to ALPHA_MAX and thicknesses from 1e-3 to 10 mm.
    #[test]
    fn layers_have_the_asked_reflectance_and_opacity() {
        let rs = [1e-4, 1e-3, 0.01, 0.05, 0.2, 0.5, 0.8, 0.95, 0.99, 0.999, 1.0 - 1e-4];
        let alphas = [1e-9, 1e-6, 1e-3, 0.02, 0.1, 0.5, 0.9, 0.999, 1.0 - 1e-6];
        for opacity in [LayerOpacity::RoundTrip, LayerOpacity::OneWay] {
            for &r in &rs {
                for &alpha in &alphas {
                    for d in [1e-3, 0.5, 1.0, 10.0] {
                        let (k, s) = ks_for_layer(r, alpha, d, opacity);
                        assert!(
                            k.is_finite() && s.is_finite() && k >= 0.0 && s > 0.0,
                            "{r} {alpha} {d}: {k} {s}"
                        );
                        let back = km::r_infinity(k, s);
                        assert!((back - r).abs() <= 1e-9 * (1.0 + r / (1.0 - r)), "R {r}: {back}");
                        let t = km::layer(k, s, d).t;
                        let want = transmittance_for(opacity, alpha);
                        // The layer formula is accurate to ~1e-15 relative; 1 - T is what carries alpha.
                        assert!(
                            (t - want).abs() <= 1e-12 * (1.0 - want).max(1e-3),
                            "{opacity:?} R {r} alpha {alpha} d {d}: T {t}, want {want}"
                        );
                        // The same with thickness scaled: S d and K d are what matter.
                        let (k2, s2) = ks_for_layer(r, alpha, 2.0 * d, opacity);
                        assert!((k2 * 2.0 - k).abs() <= 1e-12 * k && (s2 * 2.0 - s).abs() <= 1e-12 * s);
                    }
                }
            }
        }
    }

    /// Closed forms at the limits: a white scatterer (K -> 0) has T = 1/(1 + Sd); a black absorber (S -> 0) has
    /// T = e^-Kd; alpha 0 is clear; alpha 1, R 0 and R 1 are clamped to finite values; NaN inputs do not leak.
    #[test]
    fn limits_match_closed_forms() {
        // Near white: T = 1/(1 + Sd) to first order in b.
        let (k, s) = ks_for_layer(REFLECTANCE_MAX, 0.19, 1.0, LayerOpacity::RoundTrip);
        let t = 0.9;
        assert!((s - (1.0 / t - 1.0)).abs() < 1e-3 * s, "{s}");
        assert!(k < 1e-7 * s, "{k}");
        // Near black: S small, T = e^-Kd.
        let (k, s) = ks_for_layer(REFLECTANCE_MIN, 0.19, 1.0, LayerOpacity::RoundTrip);
        assert!(((-k).exp() - t).abs() < 1e-3, "{k}");
        assert!(s < 1e-3 * k);
        // Clear, and invalid thickness.
        assert_eq!(ks_for_layer(0.5, 0.0, 1.0, LayerOpacity::RoundTrip), (0.0, 0.0));
        assert_eq!(ks_for_layer(0.5, -1.0, 1.0, LayerOpacity::RoundTrip), (0.0, 0.0));
        assert_eq!(ks_for_layer(0.5, f64::NAN, 1.0, LayerOpacity::RoundTrip), (0.0, 0.0));
        assert_eq!(ks_for_layer(0.5, 0.5, 0.0, LayerOpacity::RoundTrip), (0.0, 0.0));
        assert_eq!(ks_for_layer(0.5, 0.5, f64::NAN, LayerOpacity::RoundTrip), (0.0, 0.0));
        // Out-of-range reflectance and opacity are clamped, never infinite.
        for r in [0.0, -1.0, 1.0, 2.0, f64::NAN, f64::INFINITY] {
            for alpha in [1.0, 2.0, f64::INFINITY] {
                let (k, s) = ks_for_layer(r, alpha, 0.3, LayerOpacity::RoundTrip);
                assert!(k.is_finite() && s.is_finite() && s > 0.0, "{r} {alpha}: {k} {s}");
                let l = km::layer(k, s, 0.3);
                assert!(l.t * l.t <= 1.001e-6, "{r} {alpha}: {l:?}");
            }
        }
        // An opaque white layer reflects nearly everything; an opaque black one nearly nothing.
        let (k, s) = ks_for_layer(1.0, 1.0, 1.0, LayerOpacity::RoundTrip);
        assert!(km::layer(k, s, 1.0).r > 0.99);
        let (k, s) = ks_for_layer(0.0, 1.0, 1.0, LayerOpacity::RoundTrip);
        assert!(km::layer(k, s, 1.0).r < 1e-3);
        // Round trip is the weaker of the two meanings: the same alpha needs less material.
        let (_, s_rt) = ks_for_layer(0.5, 0.3, 1.0, LayerOpacity::RoundTrip);
        let (_, s_ow) = ks_for_layer(0.5, 0.3, 1.0, LayerOpacity::OneWay);
        assert!(s_rt < s_ow);
    }

    /// n unit layers composed have the opacity (1 - alpha)^n of n RGBA samples, for a homogeneous region: the
    /// transmittance of n stacked layers equals that of one layer n times as thick (Kubelka-Munk is exact there),
    /// which is T_n; what matters for the RGBA comparison is T_n^2 against (1 - alpha)^n.
    #[test]
    fn stacks_attenuate_like_rgba_for_thin_layers() {
        for r in [0.05, 0.5, 0.95] {
            let alpha = 0.01;
            let (k, s) = ks_for_layer(r, alpha, 1.0, LayerOpacity::RoundTrip);
            let n = 50.0;
            let thick = km::layer(k, s, n);
            let rgba = (1.0 - alpha).powf(n);
            // Multiple scattering inside the stack lets a little more light through than n independent layers.
            assert!(
                (thick.t * thick.t - rgba).abs() < 0.15 * rgba,
                "R {r}: {} vs {rgba}",
                thick.t * thick.t
            );
            // A thick region shows R_inf.
            let very = km::layer(k, s, 1e5);
            assert!((very.r - r).abs() < 1e-6, "{r}: {}", very.r);
        }
    }

    fn tf(points: &[(f64, [f64; 3], f64)]) -> RgbaTransferFunction {
        RgbaTransferFunction::new(
            points
                .iter()
                .map(|&(value, rgb, alpha)| TransferPoint {
                    value,
                    rgb: Rgb::from_array(rgb),
                    alpha,
                })
                .collect(),
        )
        .unwrap()
    }

    #[test]
    fn reflectance_is_bounded_and_keeps_the_colour() {
        let grid = WavelengthGrid::paper();
        let from = FromRgba::new(&grid, 1.0).unwrap();
        let colours = [
            [0.0, 0.0, 0.0],
            [1.0, 1.0, 1.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.9, 0.6, 0.5],
            [0.02, 0.02, 0.02],
            [0.98, 0.98, 0.98],
            [2.0, -1.0, f64::NAN],
        ];
        for c in colours {
            let rgb = Rgb::from_array(c);
            let r = from.reflectance(rgb);
            assert_eq!(r.len(), grid.len());
            assert!(
                r.values()
                    .iter()
                    .all(|v| (REFLECTANCE_MIN..=REFLECTANCE_MAX).contains(v)),
                "{c:?}"
            );
            let clamped = Rgb::from_array(c.map(|v| if v.is_nan() { 0.0 } else { v.clamp(0.0, 1.0) }));
            let back = grid.reflectance_to_rgb(&r);
            let de = ciede2000(Lab::from_linear_rgb(clamped), Lab::from_linear_rgb(back));
            // Saturated primaries are the sigmoid basis's worst cases (about 0.3 for pure red on 31 bands).
            assert!(de < 0.5, "{c:?}: {de}");
        }
    }

    #[test]
    fn maps_follow_the_transfer_function() {
        let grid = WavelengthGrid::visible(16).unwrap();
        let from = FromRgba::new(&grid, 0.5).unwrap();
        let f = tf(&[
            (0.0, [0.0; 3], 0.0),
            (10.0, [0.0; 3], 0.0),
            (20.0, [0.9, 0.4, 0.3], 0.05),
            (40.0, [1.0, 1.0, 0.9], 0.9),
        ]);
        // The clear segment is not cut; the two others are.
        let values = FromRgba::sample_values(&f);
        assert_eq!(values.len(), 2 + 2 * SUBDIVISIONS - 1 + 1);
        assert_eq!(values[..3], [0.0, 10.0, 12.5]);
        let map = from.map(&f).unwrap();
        assert_eq!(map.points().len(), values.len());
        assert_eq!(map.bands(), 16);
        // Clear below 10, and a unit step (0.5 mm) of the material at 20 lets 1 - 0.05 through both ways.
        let air = map.eval(5.0);
        assert!(air.k.values().iter().chain(air.s.values()).all(|&v| v == 0.0));
        let m = map.eval(20.0);
        for b in 0..16 {
            let l = km::layer(m.k.values()[b], m.s.values()[b], 0.5);
            assert!((l.t * l.t - 0.95).abs() < 1e-9, "{l:?}");
        }
        assert!(!map.has_refraction());
        // A single point, and a transfer function with as many points as allowed.
        assert_eq!(from.map(&tf(&[(3.0, [0.5; 3], 0.2)])).unwrap().points().len(), 1);
        let many: Vec<_> = (0..256).map(|i| (i as f64, [0.5; 3], 0.1)).collect();
        let values = FromRgba::sample_values(&tf(&many));
        assert!(
            values.len() <= MAX_DERIVED_POINTS && values.len() > 256,
            "{}",
            values.len()
        );
        // Very narrow segments do not produce repeated values.
        let narrow = tf(&[(1.0, [0.5; 3], 0.2), (1.0 + 1e-15, [0.5; 3], 0.3)]);
        assert!(from.map(&narrow).is_ok());
    }

    #[test]
    fn rejects_bad_unit_steps() {
        let grid = WavelengthGrid::visible(4).unwrap();
        for d in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(FromRgba::new(&grid, d), Err(FromRgbaError::UnitStep(_))));
        }
    }
}
