//! Wavelength grids and sampled spectra.
//!
//! A [`WavelengthGrid`] is a set of bands, each with its centre, its nominal edges and its colorimetric weight: the
//! integral of (CIE 1964 10-degree CMF x D65) over the band, normalised so that a perfect white reflector has Y = 1.
//! Coarse grids use these band-integrated weights rather than point samples of the CMF, so a spectrum that is constant
//! within each band is converted to XYZ exactly. The outermost bands of a visible grid also collect the observer's
//! tails (360 nm up to the first band, the last band up to 830 nm), so a flat spectrum converts exactly on any grid.

pub mod cie;

use crate::color::{Rgb, Xyz, XyzToRgb};

/// Nominal range covered by the visible grids: the paper's 31 bands are centred at 400, 410, ..., 700 nm, so their
/// edges run from 395 to 705 nm.
pub const VISIBLE_MIN_NM: f64 = 395.0;
pub const VISIBLE_MAX_NM: f64 = 705.0;

/// The band count of the paper (400-700 nm in 10 nm steps).
pub const PAPER_BANDS: usize = 31;

/// The largest band count a visible grid may have. Renderers size fixed arrays with it.
pub const MAX_BANDS: usize = 64;

/// Bands of the fine reference grid (1 nm over 360-830 nm).
pub const FINE_BANDS: usize = 471;

/// Integration step (nm) used to bake band weights from the 1 nm observer and 5 nm illuminant tables.
const WEIGHT_INTEGRATION_STEP_NM: f64 = 0.05;

/// One wavelength band.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Band {
    /// Representative wavelength: where per-wavelength quantities (index of refraction, absorption) are evaluated.
    pub center_nm: f64,
    /// Nominal edges: a spectrum's value for the band is its mean over [lo_nm, hi_nm].
    pub lo_nm: f64,
    pub hi_nm: f64,
    /// Edges over which the colorimetric weight is integrated (wider than the nominal ones for the outer bands).
    pub weight_lo_nm: f64,
    pub weight_hi_nm: f64,
}

/// Which kind of grid, kept for display and serialisation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GridKind {
    /// `n` equal bands over 395-705 nm (31 gives the paper's 10 nm bands centred at 400..700 nm).
    Visible(usize),
    /// 1 nm bands over 360-830 nm: the reference for colorimetric accuracy.
    Fine,
}

/// Errors building a grid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GridError {
    #[error("band count must be between 1 and {MAX_BANDS}, got {0}")]
    BandCount(usize),
}

/// A set of wavelength bands with their colorimetric weights. Wavelengths and weights always travel together.
#[derive(Debug, Clone)]
pub struct WavelengthGrid {
    kind: GridKind,
    bands: Vec<Band>,
    /// Band weights: XYZ = sum_i value_i * weights[i].
    weights: Vec<Xyz>,
    /// Relative D65 power per band (mean over the nominal band, 1.0 at 560 nm): the light a renderer sends in.
    illuminant: Vec<f64>,
    /// XYZ of a perfect white reflector on this grid (Y = 1).
    white: Xyz,
    to_rgb: XyzToRgb,
}

impl PartialEq for WavelengthGrid {
    fn eq(&self, other: &Self) -> bool {
        self.kind == other.kind
    }
}

impl WavelengthGrid {
    /// The paper's grid: 31 bands of 10 nm centred at 400..700 nm.
    pub fn paper() -> Self {
        Self::visible(PAPER_BANDS).unwrap_or_else(|_| unreachable!("31 is a valid band count"))
    }

    /// `n` equal bands over 395-705 nm.
    pub fn visible(n: usize) -> Result<Self, GridError> {
        if n == 0 || n > MAX_BANDS {
            return Err(GridError::BandCount(n));
        }
        let width = (VISIBLE_MAX_NM - VISIBLE_MIN_NM) / n as f64;
        let bands = (0..n)
            .map(|i| {
                let lo = VISIBLE_MIN_NM + width * i as f64;
                let hi = lo + width;
                Band {
                    center_nm: lo + 0.5 * width,
                    lo_nm: lo,
                    hi_nm: hi,
                    weight_lo_nm: if i == 0 { cie::FINE_MIN_NM } else { lo },
                    weight_hi_nm: if i + 1 == n { cie::FINE_MAX_NM } else { hi },
                }
            })
            .collect();
        Ok(Self::from_bands(GridKind::Visible(n), bands))
    }

    /// 1 nm bands over 360-830 nm, the reference grid.
    pub fn fine() -> Self {
        let n = (cie::FINE_MAX_NM - cie::FINE_MIN_NM) as usize + 1;
        let bands = (0..n)
            .map(|i| {
                let c = cie::FINE_MIN_NM + i as f64;
                Band {
                    center_nm: c,
                    lo_nm: c - 0.5,
                    hi_nm: c + 0.5,
                    weight_lo_nm: c - 0.5,
                    weight_hi_nm: c + 0.5,
                }
            })
            .collect();
        Self::from_bands(GridKind::Fine, bands)
    }

    fn from_bands(kind: GridKind, bands: Vec<Band>) -> Self {
        let obs = cie::cie1964_10deg();
        let d65 = cie::d65();
        let raw: Vec<[f64; 3]> = bands
            .iter()
            .map(|b| {
                // Midpoint rule on a fine step; the integrand is piecewise linear between table samples.
                let lo = b.weight_lo_nm.max(cie::FINE_MIN_NM - 0.5);
                let hi = b.weight_hi_nm.min(cie::FINE_MAX_NM + 0.5);
                let steps = ((hi - lo) / WEIGHT_INTEGRATION_STEP_NM).ceil().max(1.0) as usize;
                let h = (hi - lo) / steps as f64;
                let mut acc = [0.0f64; 3];
                for k in 0..steps {
                    let nm = lo + (k as f64 + 0.5) * h;
                    let e = d65.at(nm);
                    let c = obs.at(nm);
                    for j in 0..3 {
                        acc[j] += c[j] * e * h;
                    }
                }
                acc
            })
            .collect();
        let y_total: f64 = raw.iter().map(|w| w[1]).sum();
        let weights: Vec<Xyz> = raw
            .iter()
            .map(|w| Xyz::new(w[0] / y_total, w[1] / y_total, w[2] / y_total))
            .collect();
        let white = weights.iter().fold(Xyz::new(0.0, 0.0, 0.0), |a, w| a + *w);
        let d65_560 = d65.at(560.0);
        let illuminant = bands.iter().map(|b| band_mean(b, |nm| d65.at(nm)) / d65_560).collect();
        Self {
            kind,
            bands,
            weights,
            illuminant,
            white,
            to_rgb: XyzToRgb::adapting_from(white),
        }
    }

    pub fn kind(&self) -> GridKind {
        self.kind
    }
    pub fn len(&self) -> usize {
        self.bands.len()
    }
    pub fn is_empty(&self) -> bool {
        self.bands.is_empty()
    }
    pub fn bands(&self) -> &[Band] {
        &self.bands
    }
    pub fn weights(&self) -> &[Xyz] {
        &self.weights
    }
    pub fn illuminant(&self) -> &[f64] {
        &self.illuminant
    }
    /// XYZ of a perfect white reflector (Y = 1) under D65 on this grid.
    pub fn white(&self) -> Xyz {
        self.white
    }
    /// The XYZ -> linear sRGB conversion for this grid, adapted (Bradford) from this grid's D65 10-degree white to
    /// the sRGB white, so that a perfect white maps to RGB (1, 1, 1).
    pub fn xyz_to_rgb(&self) -> &XyzToRgb {
        &self.to_rgb
    }
    /// Band centres in nm.
    pub fn centers(&self) -> impl Iterator<Item = f64> + '_ {
        self.bands.iter().map(|b| b.center_nm)
    }

    /// Samples a function of wavelength: each band gets its mean over the band's weight interval, weighted by the
    /// band's colorimetric sensitivity (x + y + z CMF times D65). For inner bands this is close to the plain mean;
    /// for the outer bands it lets the observer's tails (360-395 nm, 705-830 nm) see the function where it is
    /// seen, which keeps 31-band XYZ within 1e-3 of a 1 nm integration.
    pub fn project(&self, f: impl Fn(f64) -> f64) -> SampledSpectrum {
        SampledSpectrum::from_vec(self.bands.iter().map(|b| sensitivity_weighted_mean(b, &f)).collect())
    }

    /// Samples a function at the band centres (for quantities such as an index of refraction, where a mean over the
    /// band has no meaning for the path of a ray).
    pub fn sample_centers(&self, f: impl Fn(f64) -> f64) -> SampledSpectrum {
        SampledSpectrum::from_vec(self.centers().map(f).collect())
    }

    /// XYZ of a reflectance spectrum lit by D65. Panics if the spectrum belongs to a grid of another size.
    pub fn reflectance_to_xyz(&self, reflectance: &SampledSpectrum) -> Xyz {
        assert_eq!(reflectance.len(), self.len(), "spectrum and grid sizes differ");
        self.weights
            .iter()
            .zip(reflectance.values())
            .fold(Xyz::new(0.0, 0.0, 0.0), |acc, (w, r)| acc + *w * *r)
    }

    /// Linear sRGB of a reflectance spectrum lit by D65 (white -> (1,1,1)); may be out of gamut.
    pub fn reflectance_to_rgb(&self, reflectance: &SampledSpectrum) -> Rgb {
        self.to_rgb.convert(self.reflectance_to_xyz(reflectance))
    }

    /// Per-band weights that map a band vector straight to linear sRGB: rgb = sum_i value_i * rgb_weights[i].
    /// This folds the XYZ weights and the adapted matrix into one table (what the GPU reads).
    pub fn rgb_weights(&self) -> Vec<Rgb> {
        self.weights.iter().map(|w| self.to_rgb.convert(*w)).collect()
    }
}

fn sensitivity_weighted_mean(b: &Band, f: impl Fn(f64) -> f64) -> f64 {
    let obs = cie::cie1964_10deg();
    let d65 = cie::d65();
    let (lo, hi) = (b.weight_lo_nm, b.weight_hi_nm);
    let steps = ((hi - lo) / 0.5).ceil().max(1.0) as usize;
    let h = (hi - lo) / steps as f64;
    let (mut num, mut den) = (0.0, 0.0);
    for k in 0..steps {
        let nm = lo + (k as f64 + 0.5) * h;
        let c = obs.at(nm);
        let w = (c[0] + c[1] + c[2]) * d65.at(nm);
        num += w * f(nm);
        den += w;
    }
    if den > 0.0 {
        num / den
    } else {
        band_mean(b, f)
    }
}

fn band_mean(b: &Band, f: impl Fn(f64) -> f64) -> f64 {
    let steps = ((b.hi_nm - b.lo_nm) / 0.5).ceil().max(1.0) as usize;
    let h = (b.hi_nm - b.lo_nm) / steps as f64;
    (0..steps).map(|k| f(b.lo_nm + (k as f64 + 0.5) * h)).sum::<f64>() / steps as f64
}

/// Values of a spectral quantity (reflectance, K, S, index of refraction...) on the bands of a grid.
#[derive(Debug, Clone, PartialEq)]
pub struct SampledSpectrum {
    values: Vec<f64>,
}

impl SampledSpectrum {
    pub fn from_vec(values: Vec<f64>) -> Self {
        Self { values }
    }
    pub fn constant(n: usize, value: f64) -> Self {
        Self { values: vec![value; n] }
    }
    pub fn len(&self) -> usize {
        self.values.len()
    }
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }
    pub fn values(&self) -> &[f64] {
        &self.values
    }
    pub fn values_mut(&mut self) -> &mut [f64] {
        &mut self.values
    }
    pub fn into_vec(self) -> Vec<f64> {
        self.values
    }
    pub fn to_f32(&self) -> Vec<f32> {
        self.values.iter().map(|&v| v as f32).collect()
    }
    pub fn map(&self, f: impl Fn(f64) -> f64) -> Self {
        Self {
            values: self.values.iter().map(|&v| f(v)).collect(),
        }
    }
    /// True when every band holds the same value (within `tol`): e.g. an index of refraction that does not disperse.
    pub fn is_constant(&self, tol: f64) -> bool {
        match self.values.first() {
            None => true,
            Some(&v0) => self.values.iter().all(|&v| (v - v0).abs() <= tol),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_grid_has_10nm_bands_at_400_to_700() {
        let g = WavelengthGrid::paper();
        assert_eq!(g.len(), 31);
        for (i, c) in g.centers().enumerate() {
            assert!((c - (400.0 + 10.0 * i as f64)).abs() < 1e-9);
        }
        assert_eq!(g.bands()[0].weight_lo_nm, 360.0);
        assert_eq!(g.bands()[30].weight_hi_nm, 830.0);
    }

    #[test]
    fn perfect_white_has_y_one_and_rgb_one_on_every_grid() {
        for g in [4, 8, 16, 31, 64]
            .map(|n| WavelengthGrid::visible(n).unwrap())
            .into_iter()
            .chain([WavelengthGrid::fine()])
        {
            let white = SampledSpectrum::constant(g.len(), 1.0);
            let xyz = g.reflectance_to_xyz(&white);
            assert!((xyz.y - 1.0).abs() < 1e-12, "{:?}: Y = {}", g.kind(), xyz.y);
            let rgb = g.reflectance_to_rgb(&white);
            for c in [rgb.r, rgb.g, rgb.b] {
                assert!((c - 1.0).abs() < 1e-9, "{:?}: {rgb:?}", g.kind());
            }
        }
    }

    #[test]
    fn d65_10deg_white_point_matches_cie_and_the_notes() {
        // CIE's published 10-degree D65 white is (94.811, 100, 107.304).
        let fine = WavelengthGrid::fine().white();
        assert!((fine.x * 100.0 - 94.811).abs() < 0.05, "{fine:?}");
        assert!((fine.z * 100.0 - 107.304).abs() < 0.05, "{fine:?}");
        let paper = WavelengthGrid::paper().white();
        assert!((paper.x * 100.0 - 94.811).abs() < 0.05, "{paper:?}");
        assert!((paper.z * 100.0 - 107.304).abs() < 0.05, "{paper:?}");
    }

    #[test]
    fn colorchecker_31_bands_match_1nm_within_1e3() {
        let fine = WavelengthGrid::fine();
        let paper = WavelengthGrid::paper();
        for patch in cie::colorchecker() {
            let a = fine.reflectance_to_xyz(&fine.project(|nm| patch.table.at(nm)));
            let b = paper.reflectance_to_xyz(&paper.project(|nm| patch.table.at(nm)));
            let d = (a.x - b.x).abs().max((a.y - b.y).abs()).max((a.z - b.z).abs());
            assert!(d < 1e-3, "{}: {a:?} vs {b:?} ({d})", patch.name);
        }
    }

    #[test]
    fn illuminant_is_relative_to_560nm() {
        let g = WavelengthGrid::paper();
        let i560 = g.illuminant()[16];
        assert!((i560 - 1.0).abs() < 0.01, "{i560}");
    }

    #[test]
    fn band_counts_are_validated() {
        assert_eq!(WavelengthGrid::visible(0).unwrap_err(), GridError::BandCount(0));
        assert!(WavelengthGrid::visible(MAX_BANDS + 1).is_err());
    }
}
