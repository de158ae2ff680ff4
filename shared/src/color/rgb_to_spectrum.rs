//! Reflectance spectra from linear sRGB ("spectral upsampling"), for the opaque background of the spectral renderer.
//!
//! The paper lights the background with D65 and converts the result with the CIE 1964 10-degree observer, so every
//! method here targets [`WavelengthGrid::reflectance_to_rgb`] on the grid it was built for: the spectrum of `rgb`,
//! lit by D65 on that grid, should give `rgb` back.
//!
//! * [`Glassner`] (Glassner 1989, the paper's method): a linear basis (constant, one period of sin and cos over the
//!   visible range 395-705 nm). The 3x3 system is solved exactly, so the round trip is exact, but the spectrum can go
//!   below 0 or above 1 ([`GlassnerSpectrum::is_physical`] reports it); [`Glassner::clamped`] clamps to [0, 1],
//!   which breaks the round trip for saturated colours.
//! * [`JakobHanika`] (Jakob & Hanika 2019, "A Low-Dimensional Function Space for Efficient Spectral Upsampling"):
//!   s(t) = S(c0 t^2 + c1 t + c2), S(x) = 1/2 + x / (2 sqrt(1 + x^2)), with t the wavelength normalised to the
//!   visible range. Bounded in [0, 1] and smooth; the coefficients are fitted per colour by Levenberg-Marquardt on
//!   the CIELAB residual, with a continuation from grey when a direct start fails.
//! * [`JakobHanikaTable`]: the fitted coefficients on a 3 x res^3 table (as in the paper: the largest channel picks
//!   the slab and the nonlinearly spaced z axis, the other two channels divided by it give x and y), trilinearly
//!   interpolated. Build once per grid with [`JakobHanikaTable::shared`]; per-pixel lookups are then cheap.
//!
//! Colours a bounded reflectance cannot reach (channels above 1, very saturated or out-of-gamut colours) get the
//! nearest colour the sigmoid basis reaches in CIELAB; NaN inputs count as 0. Nothing returns NaN.
//!
//! Measured round trips (RGB -> spectrum -> RGB under D65, CIEDE2000 in sRGB CIELAB; the tests assert bounds a
//! little above these). "sRGB 9^3" is every combination of the encoded levels 0, 1/8, ..., 1; "ColorChecker" is the
//! 24 Ohta spectra -> RGB -> upsample -> RGB.
//!
//! | method                   | grid     | sRGB 9^3 mean / max | ColorChecker mean / max |
//! |--------------------------|----------|---------------------|-------------------------|
//! | Glassner                 | 31 bands | 0 / 0 (exact)       | 0 / 0 (exact)           |
//! | Glassner, clamped        | 31 bands | 1.56 / 11.3         | 0.099 / 1.55            |
//! | Jakob-Hanika, direct fit | 31 bands | 0.0013 / 0.29       | < 1e-4 / < 1e-4         |
//! | Jakob-Hanika, table 64   | 31 bands | 0.026 / 0.62        | 0.14 / 2.73 (cyan)      |
//! | Glassner                 | 8 bands  | 0 / 0 (exact)       | 0 / 0 (exact)           |
//! | Glassner, clamped        | 8 bands  | 1.71 / 11.4         | 0.074 / 1.26            |
//! | Jakob-Hanika, direct fit | 8 bands  | 0.051 / 2.11        | < 1e-4 / < 1e-4         |
//! | Jakob-Hanika, table 64   | 8 bands  | 0.076 / 2.11        | 0.10 / 1.82 (cyan)      |
//!
//! Glassner's spectra leave [0, 1] for 481 of the 729 sRGB colours and 4 of the 24 patches on 31 bands (482 and 3
//! on 8 bands). The Jakob-Hanika worst cases are the sRGB primaries at full intensity (pure red on 31 bands; on 8
//! bands the sigmoid cannot get steep enough between band centres for the saturated greens). The table clips its
//! input to [0, 1]^3, so the ColorChecker cyan, whose red is slightly negative, loses 1.8-2.7; the direct fit
//! reaches it. Table and direct fit agree to 0.03 mean / 0.71 max on off-node colours. Building the 64^3 table
//! takes about a second per grid (optimised build, 2 cores).

use std::sync::{Arc, Mutex, OnceLock};

use rayon::prelude::*;

use super::lab::{ciede2000, lab_f_derivative, Lab};
use super::{mat_inverse, mat_vec, srgb_white, Rgb, Xyz, SRGB_TO_XYZ};
use crate::spectrum::{GridKind, SampledSpectrum, WavelengthGrid, VISIBLE_MAX_NM, VISIBLE_MIN_NM};

/// Anything that turns a linear sRGB colour into a reflectance spectrum on the grid it was built for.
pub trait RgbToSpectrum {
    /// Band count of the grid the upsampler was built for (the length of every spectrum it returns).
    fn bands(&self) -> usize;
    /// The reflectance whose colour under D65 is (as close as the method allows to) `rgb`.
    fn reflectance(&self, rgb: Rgb) -> SampledSpectrum;
}

/// Wavelength normalised to the visible range: 0 at 395 nm, 1 at 705 nm (it keeps the quadratic's coefficients of
/// similar magnitude, so the fit is well conditioned).
pub fn normalized_wavelength(nm: f64) -> f64 {
    (nm - VISIBLE_MIN_NM) / (VISIBLE_MAX_NM - VISIBLE_MIN_NM)
}

/// RGB -> spectrum -> RGB error in CIEDE2000 (sRGB CIELAB) of `method` on `grid` under D65.
pub fn round_trip_delta_e(method: &dyn RgbToSpectrum, grid: &WavelengthGrid, rgb: Rgb) -> f64 {
    let back = grid.reflectance_to_rgb(&method.reflectance(rgb));
    ciede2000(Lab::from_linear_rgb(rgb), Lab::from_linear_rgb(back))
}

/// NaN -> 0 and infinities -> finite, so that no solver or table lookup ever sees a non-finite colour.
fn sanitize(rgb: Rgb) -> Rgb {
    let f = |v: f64| if v.is_nan() { 0.0 } else { v.clamp(-1e6, 1e6) };
    Rgb::new(f(rgb.r), f(rgb.g), f(rgb.b))
}

// ---------------------------------------------------------------------------------------------------------------
// Glassner 1989

/// Glassner's linear basis on one grid.
#[derive(Debug, Clone)]
pub struct Glassner {
    /// The three basis functions, projected on the grid's bands.
    basis: [Vec<f64>; 3],
    /// Inverse of the matrix whose column k is the colour of basis function k under D65.
    inverse: [[f64; 3]; 3],
    clamp: bool,
}

/// A Glassner spectrum with its range, so that callers can see when it is not a physical reflectance.
#[derive(Debug, Clone, PartialEq)]
pub struct GlassnerSpectrum {
    pub spectrum: SampledSpectrum,
    /// Smallest and largest band value before any clamping.
    pub min: f64,
    pub max: f64,
}

impl GlassnerSpectrum {
    /// True when every band lies in [0, 1] (a reflectance a surface can have).
    pub fn is_physical(&self) -> bool {
        self.min >= 0.0 && self.max <= 1.0
    }
}

impl Glassner {
    /// The basis on `grid`, unclamped (exact round trip, possibly negative or above 1).
    pub fn new(grid: &WavelengthGrid) -> Self {
        let phase = |nm: f64| std::f64::consts::TAU * normalized_wavelength(nm.clamp(VISIBLE_MIN_NM, VISIBLE_MAX_NM));
        // Beyond the visible range the functions are held at their end values (sin 0 and cos 0 at both ends, so the
        // extension is continuous): the fine grid's outer bands see no extra oscillation.
        let basis = [
            grid.project(|_| 1.0).into_vec(),
            grid.project(|nm| phase(nm).sin()).into_vec(),
            grid.project(|nm| phase(nm).cos()).into_vec(),
        ];
        let mut m = [[0.0; 3]; 3];
        for (k, f) in basis.iter().enumerate() {
            let c = grid
                .reflectance_to_rgb(&SampledSpectrum::from_vec(f.clone()))
                .to_array();
            for (row, v) in m.iter_mut().zip(c) {
                row[k] = v;
            }
        }
        Self {
            basis,
            inverse: mat_inverse(&m),
            clamp: false,
        }
    }

    /// The same basis, with every spectrum clamped to [0, 1] (physical, but no longer an exact round trip).
    pub fn clamped(mut self) -> Self {
        self.clamp = true;
        self
    }

    /// Coefficients of the three basis functions for `rgb`.
    pub fn coefficients(&self, rgb: Rgb) -> [f64; 3] {
        mat_vec(&self.inverse, sanitize(rgb).to_array())
    }

    /// The unclamped spectrum with its range.
    pub fn upsample(&self, rgb: Rgb) -> GlassnerSpectrum {
        let c = self.coefficients(rgb);
        let values: Vec<f64> = (0..self.basis[0].len())
            .map(|i| c[0] * self.basis[0][i] + c[1] * self.basis[1][i] + c[2] * self.basis[2][i])
            .collect();
        let min = values.iter().copied().fold(f64::INFINITY, f64::min);
        let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        GlassnerSpectrum {
            spectrum: SampledSpectrum::from_vec(values),
            min,
            max,
        }
    }
}

impl RgbToSpectrum for Glassner {
    fn bands(&self) -> usize {
        self.basis[0].len()
    }
    fn reflectance(&self, rgb: Rgb) -> SampledSpectrum {
        let s = self.upsample(rgb).spectrum;
        if self.clamp {
            s.map(|v| v.clamp(0.0, 1.0))
        } else {
            s
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Jakob & Hanika 2019

/// The bounded sigmoid of Jakob & Hanika: 1/2 + x / (2 sqrt(1 + x^2)), in [0, 1] for every x (0 or 1 at infinity).
pub fn sigmoid(x: f64) -> f64 {
    if x.is_infinite() {
        return if x > 0.0 { 1.0 } else { 0.0 };
    }
    if x.is_nan() {
        return 0.5;
    }
    (0.5 + x / (2.0 * (1.0 + x * x).sqrt())).clamp(0.0, 1.0)
}

/// d sigmoid / dx.
fn sigmoid_derivative(x: f64) -> f64 {
    let q = 1.0 + x * x;
    0.5 / (q * q.sqrt())
}

/// The sigmoid-polynomial reflectance at normalised wavelength `t` (see [`normalized_wavelength`]).
pub fn sigmoid_polynomial(c: [f64; 3], t: f64) -> f64 {
    sigmoid((c[0] * t + c[1]) * t + c[2])
}

/// A fitted Jakob-Hanika colour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JakobHanikaFit {
    /// c0, c1, c2 of c0 t^2 + c1 t + c2.
    pub coefficients: [f64; 3],
    /// CIE 1976 Delta E between the fitted colour and the target (0 when the target is reachable).
    pub residual: f64,
}

/// Levenberg-Marquardt stops below this CIELAB residual: far below what anyone can see, and what the table needs
/// to interpolate smoothly.
const FIT_TOLERANCE: f64 = 1e-5;
const FIT_MAX_ITERATIONS: usize = 60;
/// Bound on each coefficient. Colours at the edge of what the basis reaches (pure sRGB red, black) otherwise drive
/// the coefficients towards infinity, and a table node there would spoil the interpolation of its neighbours. At
/// 300 black still fits to 0.002 Delta E76 and pure red to 0.6, and the 64^3 table's worst sRGB error drops from 2.1
/// to 0.6 CIEDE2000 (measured on 31 bands).
const MAX_COEFFICIENT: f64 = 300.0;
/// Steps of the continuation from grey to the target when the direct start fails.
const CONTINUATION_STEPS: usize = 16;

/// The Jakob-Hanika basis on one grid, and its per-colour solver.
#[derive(Debug, Clone)]
pub struct JakobHanika {
    /// Normalised wavelength of each band centre.
    t: Vec<f64>,
    /// Per-band XYZ weights relative to the sRGB white: XYZ(s) = sum_i s_i w_i is the sRGB XYZ of the spectrum's
    /// D65 colour, so the CIELAB the solver fits is the one the round-trip error is measured in.
    weights: Vec<[f64; 3]>,
    white: [f64; 3],
}

impl JakobHanika {
    pub fn new(grid: &WavelengthGrid) -> Self {
        let weights = grid
            .rgb_weights()
            .into_iter()
            .map(|w| mat_vec(&SRGB_TO_XYZ, w.to_array()))
            .collect();
        Self {
            t: grid.centers().map(normalized_wavelength).collect(),
            weights,
            white: srgb_white().to_array(),
        }
    }

    /// The spectrum of a coefficient triple on this grid (every value in [0, 1]).
    pub fn spectrum(&self, c: [f64; 3]) -> SampledSpectrum {
        SampledSpectrum::from_vec(self.t.iter().map(|&t| sigmoid_polynomial(c, t)).collect())
    }

    /// Fits the coefficients for `rgb`: Levenberg-Marquardt from constant grey, and if that does not reach the
    /// target, a continuation along the line from the grey of equal luminance, warm-starting each step.
    pub fn fit(&self, rgb: Rgb) -> JakobHanikaFit {
        let target = self.target_lab(rgb);
        let direct = self.refine([0.0; 3], target);
        if direct.residual <= FIT_TOLERANCE {
            return direct;
        }
        let rgb = sanitize(rgb);
        // A grey of the target's luminance is reachable (c0 = c1 = 0); keep it away from 0 and 1, where c2 diverges.
        let y = rgb.luminance().clamp(0.02, 0.98);
        let grey = Rgb::new(y, y, y);
        let mut c = [0.0, 0.0, grey_c2(y)];
        for k in 1..=CONTINUATION_STEPS {
            let f = k as f64 / CONTINUATION_STEPS as f64;
            let step = grey * (1.0 - f) + rgb * f;
            c = self.refine(c, self.target_lab(step)).coefficients;
        }
        let continued = self.refine(c, target);
        if continued.residual < direct.residual {
            continued
        } else {
            direct
        }
    }

    /// Levenberg-Marquardt from `start` towards `target` (CIELAB).
    pub fn fit_from(&self, start: [f64; 3], rgb: Rgb) -> JakobHanikaFit {
        self.refine(start, self.target_lab(rgb))
    }

    fn target_lab(&self, rgb: Rgb) -> [f64; 3] {
        let xyz = mat_vec(&SRGB_TO_XYZ, sanitize(rgb).to_array());
        let lab = Lab::from_xyz(Xyz::new(xyz[0], xyz[1], xyz[2]), srgb_white());
        [lab.l, lab.a, lab.b]
    }

    /// CIELAB of coefficients `c` and its Jacobian d Lab / d c.
    fn lab_and_jacobian(&self, c: [f64; 3]) -> ([f64; 3], [[f64; 3]; 3]) {
        let mut xyz = [0.0; 3];
        let mut dxyz = [[0.0; 3]; 3]; // dxyz[j][k] = d XYZ_j / d c_k
        for (&t, w) in self.t.iter().zip(&self.weights) {
            let x = (c[0] * t + c[1]) * t + c[2];
            let s = sigmoid(x);
            let ds = sigmoid_derivative(x);
            let dx = [t * t, t, 1.0];
            for j in 0..3 {
                xyz[j] += w[j] * s;
                for k in 0..3 {
                    dxyz[j][k] += w[j] * ds * dx[k];
                }
            }
        }
        let n: [f64; 3] = std::array::from_fn(|j| xyz[j] / self.white[j]);
        let lab = Lab::from_xyz(
            Xyz::new(xyz[0], xyz[1], xyz[2]),
            Xyz::new(self.white[0], self.white[1], self.white[2]),
        );
        // d f(X/Xn) / d c_k, then L = 116 fy - 16, a = 500 (fx - fy), b = 200 (fy - fz).
        let df: [[f64; 3]; 3] =
            std::array::from_fn(|j| std::array::from_fn(|k| lab_f_derivative(n[j]) * dxyz[j][k] / self.white[j]));
        let jac = [
            std::array::from_fn(|k| 116.0 * df[1][k]),
            std::array::from_fn(|k| 500.0 * (df[0][k] - df[1][k])),
            std::array::from_fn(|k| 200.0 * (df[1][k] - df[2][k])),
        ];
        ([lab.l, lab.a, lab.b], jac)
    }

    fn refine(&self, start: [f64; 3], target: [f64; 3]) -> JakobHanikaFit {
        let residual_of = |lab: [f64; 3]| -> [f64; 3] { std::array::from_fn(|i| lab[i] - target[i]) };
        let norm = |r: [f64; 3]| (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
        let mut c = if start.iter().all(|v| v.is_finite()) {
            start
        } else {
            [0.0; 3]
        };
        let (lab, mut jac) = self.lab_and_jacobian(c);
        let mut r = residual_of(lab);
        let mut cost = norm(r);
        let mut mu = 1e-3;
        for _ in 0..FIT_MAX_ITERATIONS {
            if cost <= FIT_TOLERANCE {
                break;
            }
            // Normal equations (J^T J + mu diag(J^T J)) dc = -J^T r.
            let mut a = [[0.0; 3]; 3];
            let mut g = [0.0; 3];
            for i in 0..3 {
                for k in 0..3 {
                    a[i][k] = (0..3).map(|j| jac[j][i] * jac[j][k]).sum();
                }
                g[i] = -(0..3).map(|j| jac[j][i] * r[j]).sum::<f64>();
            }
            let mut improved = false;
            for _ in 0..12 {
                let mut damped = a;
                for (i, row) in damped.iter_mut().enumerate() {
                    row[i] += mu * a[i][i].max(1e-12);
                }
                let dc = mat_vec(&mat_inverse(&damped), g);
                let trial: [f64; 3] = std::array::from_fn(|i| (c[i] + dc[i]).clamp(-MAX_COEFFICIENT, MAX_COEFFICIENT));
                if trial.iter().all(|v| v.is_finite()) {
                    let (tl, tj) = self.lab_and_jacobian(trial);
                    let tr = residual_of(tl);
                    let tcost = norm(tr);
                    if tcost.is_finite() && tcost < cost {
                        (c, jac, r, cost) = (trial, tj, tr, tcost);
                        mu = (mu / 3.0).max(1e-9);
                        improved = true;
                        break;
                    }
                }
                mu *= 4.0;
            }
            if !improved {
                // No step lowers the residual: the target is out of reach and this is the closest point.
                break;
            }
        }
        JakobHanikaFit {
            coefficients: c,
            residual: cost,
        }
    }
}

/// c2 of the constant spectrum of value y (the sigmoid's inverse).
fn grey_c2(y: f64) -> f64 {
    let u = 2.0 * y - 1.0;
    u / (1.0 - u * u).max(1e-12).sqrt()
}

impl RgbToSpectrum for JakobHanika {
    fn bands(&self) -> usize {
        self.t.len()
    }
    fn reflectance(&self, rgb: Rgb) -> SampledSpectrum {
        self.spectrum(self.fit(rgb).coefficients)
    }
}

/// Errors building a coefficient table.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TableError {
    #[error("table resolution must be between 2 and {max}, got {got}", max = JakobHanikaTable::MAX_RESOLUTION)]
    Resolution { got: usize },
}

/// Jakob-Hanika coefficients precomputed over [0, 1]^3 linear sRGB, trilinearly interpolated.
///
/// Layout (as in the paper's `rgb2spec`): `coefficients[((l * res + zi) * res + yi) * res + xi]`, where `l` is the
/// index of the largest channel, `z = rgb[l]` is sampled at [`JakobHanikaTable::z_nodes`] (smoothstep of smoothstep,
/// dense near 0 and 1 where the coefficients change fastest), and x = rgb[(l + 1) % 3] / z, y = rgb[(l + 2) % 3] / z
/// on an even grid.
#[derive(Debug, Clone)]
pub struct JakobHanikaTable {
    resolution: usize,
    z_nodes: Vec<f64>,
    coefficients: Vec<[f64; 3]>,
    basis: JakobHanika,
}

impl JakobHanikaTable {
    /// Resolution used by [`JakobHanikaTable::shared`].
    pub const DEFAULT_RESOLUTION: usize = 64;
    pub const MAX_RESOLUTION: usize = 256;

    /// Fits every node of a `resolution`^3 x 3 table on `grid`: in each (slab, x, y) column it fits one z node
    /// directly (with continuation) and walks up and down z from there, warm-starting each node from its neighbour.
    pub fn build(grid: &WavelengthGrid, resolution: usize) -> Result<Self, TableError> {
        if !(2..=Self::MAX_RESOLUTION).contains(&resolution) {
            return Err(TableError::Resolution { got: resolution });
        }
        let res = resolution;
        let basis = JakobHanika::new(grid);
        let z_nodes: Vec<f64> = (0..res)
            .map(|k| smoothstep(smoothstep(k as f64 / (res - 1) as f64)))
            .collect();
        let start = res / 5;
        let columns: Vec<(usize, usize, usize)> = (0..3)
            .flat_map(|l| (0..res).flat_map(move |yi| (0..res).map(move |xi| (l, yi, xi))))
            .collect();
        let fitted: Vec<Vec<[f64; 3]>> = columns
            .par_iter()
            .map(|&(l, yi, xi)| {
                let x = xi as f64 / (res - 1) as f64;
                let y = yi as f64 / (res - 1) as f64;
                let colour = |z: f64| {
                    let mut v = [0.0; 3];
                    v[l] = z;
                    v[(l + 1) % 3] = x * z;
                    v[(l + 2) % 3] = y * z;
                    Rgb::from_array(v)
                };
                let mut col = vec![[0.0; 3]; res];
                let seed = basis.fit(colour(z_nodes[start])).coefficients;
                col[start] = seed;
                let mut c = seed;
                for zi in start + 1..res {
                    c = basis.fit_from(c, colour(z_nodes[zi])).coefficients;
                    col[zi] = c;
                }
                c = seed;
                for zi in (0..start).rev() {
                    c = basis.fit_from(c, colour(z_nodes[zi])).coefficients;
                    col[zi] = c;
                }
                col
            })
            .collect();
        // Reorder columns (l, y, x)[z] into the (l, z, y, x) layout.
        let mut coefficients = vec![[0.0; 3]; 3 * res * res * res];
        for (&(l, yi, xi), col) in columns.iter().zip(&fitted) {
            for (zi, c) in col.iter().enumerate() {
                coefficients[((l * res + zi) * res + yi) * res + xi] = *c;
            }
        }
        Ok(Self {
            resolution,
            z_nodes,
            coefficients,
            basis,
        })
    }

    /// The table for `grid` at [`Self::DEFAULT_RESOLUTION`], built on first use and shared afterwards (one per grid).
    pub fn shared(grid: &WavelengthGrid) -> Arc<Self> {
        type Slot = Arc<OnceLock<Arc<JakobHanikaTable>>>;
        static TABLES: OnceLock<Mutex<Vec<(GridKind, Slot)>>> = OnceLock::new();
        let slot: Slot = {
            // A poisoned lock only means another thread panicked while pushing; the list itself is still valid.
            let mut list = TABLES
                .get_or_init(Default::default)
                .lock()
                .unwrap_or_else(|e| e.into_inner());
            match list.iter().find(|(k, _)| *k == grid.kind()) {
                Some((_, s)) => s.clone(),
                None => {
                    let s: Slot = Arc::default();
                    list.push((grid.kind(), s.clone()));
                    s
                }
            }
        };
        // Built outside the list lock, so tables for other grids are not held up.
        slot.get_or_init(|| {
            Arc::new(
                Self::build(grid, Self::DEFAULT_RESOLUTION)
                    .unwrap_or_else(|_| unreachable!("the default resolution is valid")),
            )
        })
        .clone()
    }

    pub fn resolution(&self) -> usize {
        self.resolution
    }
    /// The z-axis sample positions (values of the largest channel).
    pub fn z_nodes(&self) -> &[f64] {
        &self.z_nodes
    }
    /// The raw coefficient table, in the layout described on the type (what a GPU would upload).
    pub fn raw_coefficients(&self) -> &[[f64; 3]] {
        &self.coefficients
    }
    /// The basis (and solver) of the table's grid.
    pub fn basis(&self) -> &JakobHanika {
        &self.basis
    }

    /// Interpolated coefficients for `rgb`, clipped to [0, 1]^3 first (the table's domain).
    pub fn coefficients(&self, rgb: Rgb) -> [f64; 3] {
        let rgb = sanitize(rgb).to_array().map(|v| v.clamp(0.0, 1.0));
        let res = self.resolution;
        let l = if rgb[0] >= rgb[1] && rgb[0] >= rgb[2] {
            0
        } else if rgb[1] >= rgb[2] {
            1
        } else {
            2
        };
        let z = rgb[l];
        // For black the ratios are undefined; any x, y gives the same z = 0 node row.
        let (x, y) = if z > 0.0 {
            (rgb[(l + 1) % 3] / z, rgb[(l + 2) % 3] / z)
        } else {
            (0.0, 0.0)
        };
        let scale = (res - 1) as f64;
        let (xi, xf) = split(x * scale, res);
        let (yi, yf) = split(y * scale, res);
        // z nodes are monotone: find the cell by binary search.
        let zi = self.z_nodes.partition_point(|&n| n <= z).saturating_sub(1).min(res - 2);
        let (z0, z1) = (self.z_nodes[zi], self.z_nodes[zi + 1]);
        let zf = if z1 > z0 {
            ((z - z0) / (z1 - z0)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let at =
            |dz: usize, dy: usize, dx: usize| self.coefficients[((l * res + zi + dz) * res + yi + dy) * res + xi + dx];
        let mut out = [0.0; 3];
        for (dz, wz) in [(0, 1.0 - zf), (1, zf)] {
            for (dy, wy) in [(0, 1.0 - yf), (1, yf)] {
                for (dx, wx) in [(0, 1.0 - xf), (1, xf)] {
                    let w = wz * wy * wx;
                    if w != 0.0 {
                        let c = at(dz, dy, dx);
                        for i in 0..3 {
                            out[i] += w * c[i];
                        }
                    }
                }
            }
        }
        out
    }
}

/// Cell index and fraction of a position in [0, res - 1].
fn split(pos: f64, res: usize) -> (usize, f64) {
    let pos = pos.clamp(0.0, (res - 1) as f64);
    let i = (pos.floor() as usize).min(res - 2);
    (i, pos - i as f64)
}

fn smoothstep(x: f64) -> f64 {
    x * x * (3.0 - 2.0 * x)
}

impl RgbToSpectrum for JakobHanikaTable {
    fn bands(&self) -> usize {
        self.basis.bands()
    }
    fn reflectance(&self, rgb: Rgb) -> SampledSpectrum {
        self.basis.spectrum(self.coefficients(rgb))
    }
}

impl RgbToSpectrum for Arc<JakobHanikaTable> {
    fn bands(&self) -> usize {
        self.as_ref().bands()
    }
    fn reflectance(&self, rgb: Rgb) -> SampledSpectrum {
        self.as_ref().reflectance(rgb)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::color::srgb_decode;
    use crate::spectrum::cie;

    /// Every combination of the encoded sRGB levels 0, 1/(n-1), ..., 1, as linear RGB.
    fn srgb_cube(n: usize) -> Vec<Rgb> {
        let level = |i: usize| srgb_decode(i as f64 / (n - 1) as f64);
        let mut out = Vec::new();
        for r in 0..n {
            for g in 0..n {
                for b in 0..n {
                    out.push(Rgb::new(level(r), level(g), level(b)));
                }
            }
        }
        out
    }

    /// The 24 ColorChecker patches' colours under D65 on `grid` (a few are slightly outside sRGB).
    fn colorchecker_rgb(grid: &WavelengthGrid) -> Vec<Rgb> {
        cie::colorchecker()
            .iter()
            .map(|p| grid.reflectance_to_rgb(&grid.project(|nm| p.table.at(nm))))
            .collect()
    }

    /// (mean, max) CIEDE2000 round-trip error over `colours`.
    fn stats(method: &dyn RgbToSpectrum, grid: &WavelengthGrid, colours: &[Rgb]) -> (f64, f64) {
        let errs: Vec<f64> = colours.iter().map(|&c| round_trip_delta_e(method, grid, c)).collect();
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        (mean, errs.iter().copied().fold(0.0, f64::max))
    }

    fn paper_and_8() -> [WavelengthGrid; 2] {
        [WavelengthGrid::paper(), WavelengthGrid::visible(8).unwrap()]
    }

    fn check(label: &str, got: (f64, f64), bound: (f64, f64)) {
        eprintln!("{label}: mean {:.4}, max {:.4}", got.0, got.1);
        assert!(
            got.0 <= bound.0 && got.1 <= bound.1,
            "{label}: {got:?} exceeds {bound:?}"
        );
    }

    #[test]
    fn glassner_round_trip_is_exact_and_negativity_is_reported() {
        for grid in paper_and_8() {
            let g = Glassner::new(&grid);
            let cube = srgb_cube(9);
            let cc = colorchecker_rgb(&grid);
            assert!(stats(&g, &grid, &cube).1 < 1e-9);
            assert!(stats(&g, &grid, &cc).1 < 1e-9);
            let bad_cube = cube.iter().filter(|&&c| !g.upsample(c).is_physical()).count();
            let bad_cc = cc.iter().filter(|&&c| !g.upsample(c).is_physical()).count();
            eprintln!(
                "{} bands: Glassner unphysical for {bad_cube}/729 sRGB, {bad_cc}/24 ColorChecker",
                grid.len()
            );
            assert!(bad_cube > 300 && bad_cc >= 3, "{bad_cube} {bad_cc}");
            // Saturated blue needs a negative lobe; white is the constant 1 and physical.
            let blue = g.upsample(Rgb::new(0.0, 0.0, 1.0));
            assert!(blue.min < 0.0 && !blue.is_physical(), "{blue:?}");
            let white = g.upsample(Rgb::WHITE);
            assert!(white.is_physical() || (white.max - 1.0).abs() < 1e-9);
            assert!(white.spectrum.is_constant(1e-9));
        }
    }

    #[test]
    fn glassner_clamped_is_physical_but_loses_the_round_trip() {
        let bounds = [((1.7, 11.5), (0.15, 1.7)), ((1.8, 11.6), (0.12, 1.4))];
        for (grid, (b_cube, b_cc)) in paper_and_8().into_iter().zip(bounds) {
            let g = Glassner::new(&grid).clamped();
            let n = grid.len();
            for c in srgb_cube(5) {
                assert!(g.reflectance(c).values().iter().all(|v| (0.0..=1.0).contains(v)));
            }
            let cube = stats(&g, &grid, &srgb_cube(9));
            check(&format!("{n} bands, Glassner clamped, sRGB 9^3"), cube, b_cube);
            check(
                &format!("{n} bands, Glassner clamped, ColorChecker"),
                stats(&g, &grid, &colorchecker_rgb(&grid)),
                b_cc,
            );
            // Clamping measurably breaks saturated colours.
            assert!(cube.1 > 5.0);
        }
    }

    #[test]
    fn jakob_hanika_direct_fit_is_bounded_and_round_trips() {
        // 8 bands cannot make the sigmoid steep enough for the most saturated greens: about 2 CIEDE2000 there.
        let bounds = [((0.002, 0.35), (1e-4, 1e-4)), ((0.06, 2.3), (1e-4, 1e-4))];
        for (grid, (b_cube, b_cc)) in paper_and_8().into_iter().zip(bounds) {
            let jh = JakobHanika::new(&grid);
            let n = grid.len();
            let cube = srgb_cube(9);
            for &c in &cube {
                let s = jh.reflectance(c);
                assert_eq!(s.len(), n);
                assert!(s.values().iter().all(|v| (0.0..=1.0).contains(v)), "{c:?}");
            }
            check(
                &format!("{n} bands, JH direct, sRGB 9^3"),
                stats(&jh, &grid, &cube),
                b_cube,
            );
            check(
                &format!("{n} bands, JH direct, ColorChecker"),
                stats(&jh, &grid, &colorchecker_rgb(&grid)),
                b_cc,
            );
        }
    }

    #[test]
    fn jakob_hanika_table_matches_the_direct_fit() {
        // The table clips its input to [0, 1]^3, so the ColorChecker cyan (red slightly negative) costs ~2.7.
        let bounds = [((0.03, 0.65), (0.2, 2.8)), ((0.08, 2.3), (0.2, 1.9))];
        for (grid, (b_cube, b_cc)) in paper_and_8().into_iter().zip(bounds) {
            let table = JakobHanikaTable::shared(&grid);
            let n = grid.len();
            assert_eq!(table.resolution(), JakobHanikaTable::DEFAULT_RESOLUTION);
            assert_eq!(table.bands(), n);
            check(
                &format!("{n} bands, JH table, sRGB 9^3"),
                stats(&table, &grid, &srgb_cube(9)),
                b_cube,
            );
            check(
                &format!("{n} bands, JH table, ColorChecker"),
                stats(&table, &grid, &colorchecker_rgb(&grid)),
                b_cc,
            );
            // Off-node colours: table and direct fit give nearly the same colour.
            let jh = table.basis();
            let mut worst: f64 = 0.0;
            let mut total = 0.0;
            let cube = srgb_cube(7);
            for &c in &cube {
                let c = Rgb::new(c.r * 0.97 + 0.011, c.g * 0.93 + 0.007, c.b * 0.95 + 0.013);
                let from_table = grid.reflectance_to_rgb(&table.reflectance(c));
                let direct = grid.reflectance_to_rgb(&jh.reflectance(c));
                let d = ciede2000(Lab::from_linear_rgb(from_table), Lab::from_linear_rgb(direct));
                worst = worst.max(d);
                total += d;
            }
            let mean = total / cube.len() as f64;
            eprintln!("{n} bands: table vs direct, off-node: mean {mean:.4}, max {worst:.4}");
            assert!(mean < 0.05 && worst < 0.8, "{mean} {worst}");
        }
    }

    #[test]
    fn shared_table_is_built_once_per_grid() {
        let a = JakobHanikaTable::shared(&WavelengthGrid::paper());
        let b = JakobHanikaTable::shared(&WavelengthGrid::paper());
        assert!(Arc::ptr_eq(&a, &b));
        let c = JakobHanikaTable::shared(&WavelengthGrid::visible(8).unwrap());
        assert!(!Arc::ptr_eq(&a, &c));
        assert_eq!(a.raw_coefficients().len(), 3 * 64 * 64 * 64);
        assert!(a.raw_coefficients().iter().flatten().all(|v| v.is_finite()));
    }

    #[test]
    fn table_resolution_is_validated() {
        let grid = WavelengthGrid::visible(4).unwrap();
        assert_eq!(
            JakobHanikaTable::build(&grid, 1).unwrap_err(),
            TableError::Resolution { got: 1 }
        );
        assert!(JakobHanikaTable::build(&grid, JakobHanikaTable::MAX_RESOLUTION + 1).is_err());
        let small = JakobHanikaTable::build(&grid, 2).unwrap();
        assert!(small
            .reflectance(Rgb::new(0.3, 0.5, 0.2))
            .values()
            .iter()
            .all(|v| v.is_finite()));
    }

    #[test]
    fn unreachable_and_invalid_colours_never_give_nan() {
        let grid = WavelengthGrid::visible(16).unwrap();
        let table = JakobHanikaTable::build(&grid, 8).unwrap();
        let methods: [&dyn RgbToSpectrum; 4] = [
            &Glassner::new(&grid),
            &Glassner::new(&grid).clamped(),
            &JakobHanika::new(&grid),
            &table,
        ];
        let inputs = [
            Rgb::new(f64::NAN, 0.5, 0.5),
            Rgb::new(f64::INFINITY, 0.0, 0.0),
            Rgb::new(f64::NEG_INFINITY, 1.0, f64::NAN),
            Rgb::new(2.0, 2.0, 2.0),
            Rgb::new(-1.0, 0.5, 0.5),
            Rgb::new(0.0, 1.0, -0.5),
            Rgb::BLACK,
            Rgb::WHITE,
        ];
        for (k, m) in methods.iter().enumerate() {
            for c in inputs {
                let s = m.reflectance(c);
                assert_eq!(s.len(), grid.len());
                assert!(s.values().iter().all(|v| v.is_finite()), "method {k}, {c:?}: {s:?}");
                if k > 0 {
                    assert!(s.values().iter().all(|v| (0.0..=1.0).contains(v)), "method {k}, {c:?}");
                }
            }
        }
        // Out of reach: the fit lands on the nearest reachable colour, here a white.
        let jh = JakobHanika::new(&grid);
        let s = jh.reflectance(Rgb::new(2.0, 2.0, 2.0));
        assert!(s.values().iter().all(|&v| v > 0.99), "{s:?}");
    }

    #[test]
    fn methods_follow_the_grid_band_count() {
        for grid in [WavelengthGrid::visible(3).unwrap(), WavelengthGrid::fine()] {
            let c = Rgb::new(0.2, 0.4, 0.1);
            let g = Glassner::new(&grid);
            let jh = JakobHanika::new(&grid);
            assert_eq!(g.reflectance(c).len(), grid.len());
            assert_eq!(jh.reflectance(c).len(), grid.len());
            assert!(round_trip_delta_e(&g, &grid, c) < 1e-9);
            assert!(round_trip_delta_e(&jh, &grid, c) < 0.01, "{:?}", grid.kind());
        }
    }

    #[test]
    fn sigmoid_is_bounded() {
        for x in [
            -1e300,
            -1e6,
            -1.0,
            0.0,
            1.0,
            1e6,
            1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ] {
            let s = sigmoid(x);
            assert!((0.0..=1.0).contains(&s), "{x}: {s}");
        }
        assert_eq!(sigmoid(0.0), 0.5);
        assert!((sigmoid(grey_c2(0.3)) - 0.3).abs() < 1e-12);
    }
}
