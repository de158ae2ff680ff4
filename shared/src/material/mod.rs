//! Materials: spectral absorption `K(lambda)`, scattering `S(lambda)` and index of refraction `n(lambda)`, and a
//! library of named materials with their sources.
//!
//! **Units.** `K` and `S` are Kubelka-Munk coefficients per millimetre (1/mm), because a volume's voxel spacing is
//! given in mm: a ray step of `d` mm through a material is the layer `km::layer(K, S, d)`. Wavelengths are in nm,
//! except inside the Sellmeier and Cauchy formulas, which take micrometres as their coefficients do. Published
//! absorption coefficients in 1/m or 1/cm are converted where they are entered.
//!
//! Kubelka-Munk `K` and `S` are not the radiative-transfer `mu_a` and `mu_s`; for a diffuse field `K ~ 2 mu_a` and
//! `S ~ 3/4 mu_s'` are common approximations. The library takes published absorption coefficients as `K` directly
//! (a factor below 2 that only shifts the effective concentration) and documents each choice.
//!
//! A [`Material`] is a description (curves and formulas, serialisable); [`Material::on_grid`] turns it into
//! [`MaterialSamples`] on a [`WavelengthGrid`], which is what renderers and [`map::MaterialMap`] use.

pub mod from_rgba;
pub mod map;

use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

use crate::optics::km;
use crate::spectrum::cie::{self, RegularTable};
use crate::spectrum::{SampledSpectrum, WavelengthGrid};

/// The range over which an index of refraction is validated: the whole fine (1 nm) grid.
pub const IOR_CHECK_MIN_NM: f64 = cie::FINE_MIN_NM;
pub const IOR_CHECK_MAX_NM: f64 = cie::FINE_MAX_NM;

/// Scattering given to the ColorChecker pigments (1/mm). With S = 1/mm a layer a few mm thick already reflects
/// close to the chart's value (R_inf), so painted objects look like the chart while thin films stay translucent.
pub const COLORCHECKER_S_PER_MM: f64 = 1.0;

/// Errors validating a material. `field` names the offending part: `"k"`, `"s"`, `"ior"`, `"reflectance"`, ...
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MaterialError {
    #[error("{field}: value {value} at index {index} is not finite")]
    NotFinite {
        field: &'static str,
        index: usize,
        value: f64,
    },
    #[error("{field}: value {value} at index {index} is negative")]
    Negative {
        field: &'static str,
        index: usize,
        value: f64,
    },
    #[error("{field}: the table is empty")]
    Empty { field: &'static str },
    #[error("{field}: start {start_nm} nm and step {step_nm} nm must be finite and the step positive")]
    Step {
        field: &'static str,
        start_nm: f64,
        step_nm: f64,
    },
    #[error("{field}: wavelengths must be finite and strictly increasing (index {index})")]
    NotIncreasing { field: &'static str, index: usize },
    #[error("{field}: {wavelengths} wavelengths but {values} values")]
    LengthMismatch {
        field: &'static str,
        wavelengths: usize,
        values: usize,
    },
    #[error("ior: n = {n} at {nm} nm is outside [1, 4] or not finite")]
    IorOutOfRange { nm: f64, n: f64 },
    #[error("name: {0:?} is not lowercase kebab-case")]
    Name(String),
}

/// Index of refraction as a function of the vacuum wavelength.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IndexOfRefraction {
    /// The same `n` at every wavelength.
    Constant(f64),
    /// `n^2 = 1 + sum_i b_i L^2 / (L^2 - c_i)` with `L` in micrometres and `c_i` in um^2 (Schott's form).
    Sellmeier { b: [f64; 3], c_um2: [f64; 3] },
    /// `n = a + b / L^2 + c / L^4` with `L` in micrometres.
    Cauchy { a: f64, b_um2: f64, c_um4: f64 },
}

impl IndexOfRefraction {
    /// `n` at `nm` (vacuum wavelength in nm). Coefficients that put a Sellmeier pole in range give inf or NaN there;
    /// [`Self::validate`] rejects them.
    pub fn at(&self, nm: f64) -> f64 {
        let um = nm * 1e-3;
        let l2 = um * um;
        match self {
            Self::Constant(n) => *n,
            Self::Sellmeier { b, c_um2 } => {
                let n2 = 1.0 + b.iter().zip(c_um2).map(|(b, c)| b * l2 / (l2 - c)).sum::<f64>();
                n2.sqrt()
            }
            Self::Cauchy { a, b_um2, c_um4 } => a + b_um2 / l2 + c_um4 / (l2 * l2),
        }
    }

    /// Checks that `n` is finite and within [1, 4] at every nm of 360-830 nm (checking every nm also catches a
    /// Sellmeier pole inside the range, where `n` blows up).
    pub fn validate(&self) -> Result<(), MaterialError> {
        for i in 0..=((IOR_CHECK_MAX_NM - IOR_CHECK_MIN_NM) as usize) {
            let nm = IOR_CHECK_MIN_NM + i as f64;
            let n = self.at(nm);
            if !(n.is_finite() && (1.0..=4.0).contains(&n)) {
                return Err(MaterialError::IorOutOfRange { nm, n });
            }
        }
        Ok(())
    }

    /// True when `n` changes by more than 1e-6 over 360-830 nm.
    pub fn is_dispersive(&self) -> bool {
        if let Self::Constant(_) = self {
            return false;
        }
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for i in 0..=((IOR_CHECK_MAX_NM - IOR_CHECK_MIN_NM) as usize / 10) {
            let n = self.at(IOR_CHECK_MIN_NM + 10.0 * i as f64);
            lo = lo.min(n);
            hi = hi.max(n);
        }
        hi - lo > 1e-6
    }
}

/// A non-negative spectral quantity, `K(lambda)` or `S(lambda)` in 1/mm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SpectralCurve {
    /// The same value at every wavelength.
    Constant(f64),
    /// Values at `start_nm + i * step_nm`, linearly interpolated, end values held outside.
    Tabulated {
        start_nm: f64,
        step_nm: f64,
        values: Vec<f64>,
    },
    /// Values at arbitrary, strictly increasing wavelengths, linearly interpolated, end values held outside
    /// (for published data given at a few wavelengths).
    Points { nm: Vec<f64>, values: Vec<f64> },
}

impl SpectralCurve {
    /// The curve times `factor` (a diluted absorber or scatterer: K and S scale with concentration).
    pub fn scaled(&self, factor: f64) -> Self {
        match self {
            Self::Constant(v) => Self::Constant(v * factor),
            Self::Tabulated {
                start_nm,
                step_nm,
                values,
            } => Self::Tabulated {
                start_nm: *start_nm,
                step_nm: *step_nm,
                values: values.iter().map(|v| v * factor).collect(),
            },
            Self::Points { nm, values } => Self::Points {
                nm: nm.clone(),
                values: values.iter().map(|v| v * factor).collect(),
            },
        }
    }

    /// The value at `nm`. Empty tables give 0 (validation rejects them).
    pub fn at(&self, nm: f64) -> f64 {
        match self {
            Self::Constant(v) => *v,
            Self::Tabulated {
                start_nm,
                step_nm,
                values,
            } => {
                let n = values.len();
                if n == 0 {
                    return 0.0;
                }
                let pos = ((nm - start_nm) / step_nm).clamp(0.0, (n - 1) as f64);
                if !pos.is_finite() {
                    return values[0];
                }
                let i = (pos.floor() as usize).min(n - 1);
                if i + 1 >= n {
                    return values[n - 1];
                }
                let f = pos - i as f64;
                values[i] * (1.0 - f) + values[i + 1] * f
            }
            Self::Points { nm: xs, values } => {
                let n = xs.len().min(values.len());
                if n == 0 {
                    return 0.0;
                }
                if nm.is_nan() || nm <= xs[0] {
                    return values[0];
                }
                if nm >= xs[n - 1] {
                    return values[n - 1];
                }
                // First index with xs[j] > nm; 1 <= j <= n - 1 by the checks above.
                let j = xs[..n].partition_point(|&x| x <= nm);
                let (x0, x1) = (xs[j - 1], xs[j]);
                let f = (nm - x0) / (x1 - x0);
                values[j - 1] * (1.0 - f) + values[j] * f
            }
        }
    }

    /// Checks that every value is finite and non-negative and that the wavelengths are well formed. Linear
    /// interpolation of such values is finite and non-negative everywhere.
    pub fn validate(&self, field: &'static str) -> Result<(), MaterialError> {
        let values: &[f64] = match self {
            Self::Constant(v) => std::slice::from_ref(v),
            Self::Tabulated {
                start_nm,
                step_nm,
                values,
            } => {
                if !(start_nm.is_finite() && step_nm.is_finite() && *step_nm > 0.0) {
                    return Err(MaterialError::Step {
                        field,
                        start_nm: *start_nm,
                        step_nm: *step_nm,
                    });
                }
                values
            }
            Self::Points { nm, values } => {
                if nm.len() != values.len() {
                    return Err(MaterialError::LengthMismatch {
                        field,
                        wavelengths: nm.len(),
                        values: values.len(),
                    });
                }
                if let Some(index) = nm.iter().position(|x| !x.is_finite()) {
                    return Err(MaterialError::NotIncreasing { field, index });
                }
                if let Some(index) = nm.windows(2).position(|w| w[1] <= w[0]) {
                    return Err(MaterialError::NotIncreasing {
                        field,
                        index: index + 1,
                    });
                }
                values
            }
        };
        if values.is_empty() {
            return Err(MaterialError::Empty { field });
        }
        for (index, &value) in values.iter().enumerate() {
            if !value.is_finite() {
                return Err(MaterialError::NotFinite { field, index, value });
            }
            if value < 0.0 {
                return Err(MaterialError::Negative { field, index, value });
            }
        }
        Ok(())
    }

    /// The absorption `K = S (1 - R)^2 / (2R)` of a pigment whose infinitely thick layer reflects `reflectance`
    /// (taken as R_inf, tabulated at `start_nm + i * step_nm`) when its scattering is `s_per_mm`. `R` is clamped to
    /// [1e-6, 1] (see [`km::k_over_s_from_r_infinity`]). Interpolation is linear in K, so the reflectance is
    /// reproduced exactly at the table's wavelengths and closely between them.
    pub fn absorption_from_reflectance(
        start_nm: f64,
        step_nm: f64,
        reflectance: &[f64],
        s_per_mm: f64,
    ) -> Result<Self, MaterialError> {
        SpectralCurve::Tabulated {
            start_nm,
            step_nm,
            values: reflectance.to_vec(),
        }
        .validate("reflectance")?;
        SpectralCurve::Constant(s_per_mm).validate("s")?;
        Ok(Self::Tabulated {
            start_nm,
            step_nm,
            values: reflectance
                .iter()
                .map(|&r| s_per_mm * km::k_over_s_from_r_infinity(r))
                .collect(),
        })
    }
}

/// A named material.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Material {
    /// Lowercase kebab-case identifier, e.g. `fused-silica`.
    pub name: String,
    /// Where the numbers come from (citation), and what was approximated.
    pub source: String,
    /// Absorption, 1/mm.
    pub k: SpectralCurve,
    /// Scattering, 1/mm.
    pub s: SpectralCurve,
    pub ior: IndexOfRefraction,
}

/// A material on the bands of a grid: K and S (1/mm) as band means, the index of refraction at the band centres.
#[derive(Debug, Clone, PartialEq)]
pub struct MaterialSamples {
    pub k: SampledSpectrum,
    pub s: SampledSpectrum,
    pub ior: SampledSpectrum,
}

impl MaterialSamples {
    /// The band count (that of `k`; a well-formed sample set has the same for all three).
    pub fn bands(&self) -> usize {
        self.k.len()
    }
}

impl Material {
    /// This material at `concentration` (K and S scaled, index unchanged), named `name`.
    pub fn diluted(&self, name: &str, concentration: f64) -> Material {
        Material {
            name: name.to_string(),
            source: format!(
                "{} diluted to concentration {concentration}: K and S scaled. {}",
                self.name, self.source
            ),
            k: self.k.scaled(concentration),
            s: self.s.scaled(concentration),
            ior: self.ior.clone(),
        }
    }

    /// A pigment from a measured opaque reflectance (see [`SpectralCurve::absorption_from_reflectance`]) with a
    /// constant scattering `s_per_mm`.
    pub fn from_reflectance(
        name: &str,
        source: &str,
        reflectance: &RegularTable,
        s_per_mm: f64,
        ior: IndexOfRefraction,
    ) -> Result<Self, MaterialError> {
        let m = Self {
            name: name.to_string(),
            source: source.to_string(),
            k: SpectralCurve::absorption_from_reflectance(
                reflectance.start_nm,
                reflectance.step_nm,
                &reflectance.values,
                s_per_mm,
            )?,
            s: SpectralCurve::Constant(s_per_mm),
            ior,
        };
        m.validate()?;
        Ok(m)
    }

    /// Checks the name (lowercase kebab-case), both curves and the index of refraction.
    pub fn validate(&self) -> Result<(), MaterialError> {
        if !is_kebab_case(&self.name) {
            return Err(MaterialError::Name(self.name.clone()));
        }
        self.k.validate("k")?;
        self.s.validate("s")?;
        self.ior.validate()
    }

    /// Samples the material on `grid`: K and S by [`WavelengthGrid::project`] (band means, which is what a band's
    /// layer sees), the index of refraction at the band centres ([`WavelengthGrid::sample_centers`], since a ray of a
    /// band follows one path).
    pub fn on_grid(&self, grid: &WavelengthGrid) -> MaterialSamples {
        MaterialSamples {
            k: grid.project(|nm| self.k.at(nm)),
            s: grid.project(|nm| self.s.at(nm)),
            ior: grid.sample_centers(|nm| self.ior.at(nm)),
        }
    }

    /// True when the index of refraction depends on the wavelength (rays of different bands part).
    pub fn is_dispersive(&self) -> bool {
        self.ior.is_dispersive()
    }
}

/// `^[a-z0-9]+(-[a-z0-9]+)*$`
fn is_kebab_case(name: &str) -> bool {
    !name.is_empty()
        && !name.starts_with('-')
        && !name.ends_with('-')
        && !name.contains("--")
        && name
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-')
}

/// The library name of a ColorChecker patch: `cc-` and the kebab-cased patch name without its density note;
/// the chart's white and black (`white 9.5 (.05 D)`, `black 2 (1.5 D)`) become `cc-white` and `cc-black`.
pub fn colorchecker_material_name(patch: &str) -> String {
    let base = patch.split('(').next().unwrap_or(patch).trim().to_ascii_lowercase();
    let base = if base.starts_with("white") {
        "white".to_string()
    } else if base.starts_with("black") {
        "black".to_string()
    } else {
        base
    };
    let mut kebab = String::new();
    for c in base.chars() {
        if c.is_ascii_alphanumeric() {
            kebab.push(c);
        } else if !kebab.is_empty() && !kebab.ends_with('-') {
            kebab.push('-');
        }
    }
    format!("cc-{}", kebab.trim_end_matches('-'))
}

/// Every material of the library, built once. Each entry's `source` cites its data.
pub fn library() -> &'static [Material] {
    static LIB: OnceLock<Vec<Material>> = OnceLock::new();
    LIB.get_or_init(build_library)
}

/// A library material by name (see [`library`]).
pub fn by_name(name: &str) -> Option<Material> {
    library().iter().find(|m| m.name == name).cloned()
}

/// K (1/mm) from an internal transmittance `tau` over 10 mm, the form glass catalogues give: K = -ln(tau) / 10.
fn k_from_tau_10mm(tau: f64) -> f64 {
    -tau.ln() / 10.0
}

/// `Points` from (nm, value) pairs, mapping each value through `f` (unit conversions).
fn points(pairs: &[(f64, f64)], f: impl Fn(f64) -> f64) -> SpectralCurve {
    SpectralCurve::Points {
        nm: pairs.iter().map(|p| p.0).collect(),
        values: pairs.iter().map(|p| f(p.1)).collect(),
    }
}

// Schott N-BK7 Sellmeier coefficients (Schott optical glass data sheet N-BK7, 2014): n_d = 1.5168.
const BK7: IndexOfRefraction = IndexOfRefraction::Sellmeier {
    b: [1.039_612_12, 0.231_792_344, 1.010_469_45],
    c_um2: [0.006_000_698_67, 0.020_017_914_4, 103.560_653],
};

// Schott N-SF11 Sellmeier coefficients (Schott optical glass data sheet N-SF11): n_d = 1.78472.
const SF11: IndexOfRefraction = IndexOfRefraction::Sellmeier {
    b: [1.737_596_95, 0.313_747_346, 1.898_781_01],
    c_um2: [0.013_188_707, 0.062_306_814_2, 155.236_29],
};

// I. H. Malitson, "Interspecimen comparison of the refractive index of fused silica", JOSA 55, 1205 (1965):
// b = 0.6961663, 0.4079426, 0.8974794; c = (0.0684043 um)^2, (0.1162414 um)^2, (9.896161 um)^2. n_d = 1.4585.
const FUSED_SILICA: IndexOfRefraction = IndexOfRefraction::Sellmeier {
    b: [0.696_166_3, 0.407_942_6, 0.897_479_4],
    c_um2: [0.004_679_148_26, 0.013_512_063_1, 97.934_002_5],
};

// N. Sultanova, S. Kasarova, I. Nikolov, "Dispersion properties of optical polymers", Acta Physica Polonica A 116,
// 585 (2009): one-term Sellmeier for PMMA, n^2 - 1 = 1.1819 L^2 / (L^2 - 0.011313). n_d = 1.4906.
const PMMA: IndexOfRefraction = IndexOfRefraction::Sellmeier {
    b: [1.1819, 0.0, 0.0],
    c_um2: [0.011_313, 0.0, 0.0],
};

// Water: a least-squares Cauchy fit (1 nm steps over 360-830 nm) to the 4-term Sellmeier of M. Daimon and
// A. Masumura, "Measurement of the refractive index of distilled water from the near-infrared region to the
// ultraviolet region", Appl. Opt. 46, 3811 (2007), 21.5 degC coefficients as listed by refractiveindex.info.
// The fit stays within 3.4e-4 of the Sellmeier over that range; n(589.3 nm) = 1.33309 (Sellmeier: 1.33321).
const WATER: IndexOfRefraction = IndexOfRefraction::Cauchy {
    a: 1.323_129_369,
    b_um2: 3.632_031_966e-3,
    c_um4: -5.987_313_208e-5,
};

// Pure-water absorption (1/m), approximate values from R. M. Pope and E. S. Fry, "Absorption spectrum (380-700 nm)
// of pure water. II. Integrating cavity measurements", Appl. Opt. 36, 8710 (1997); held beyond 720 nm. The visible
// effect is the faint blue-green of deep water: 0.6/m at 700 nm against 0.005/m at 420 nm.
const WATER_ABSORPTION_PER_M: [(f64, f64); 18] = [
    (380.0, 0.0114),
    (400.0, 0.0066),
    (420.0, 0.0045),
    (440.0, 0.0064),
    (460.0, 0.0098),
    (480.0, 0.0150),
    (500.0, 0.0204),
    (520.0, 0.0410),
    (540.0, 0.0500),
    (560.0, 0.0619),
    (580.0, 0.0894),
    (600.0, 0.2224),
    (620.0, 0.2755),
    (640.0, 0.3170),
    (660.0, 0.4100),
    (680.0, 0.4550),
    (700.0, 0.6240),
    (720.0, 1.1690),
];

// Oxyhaemoglobin molar extinction coefficient (cm^-1 / M, decadic), approximate values read from S. Prahl's
// compilation "Optical absorption of hemoglobin" (OMLC, 1999, after W. B. Gratzer and N. Kollias).
const HBO2_EPSILON: [(f64, f64); 15] = [
    (400.0, 266_232.0),
    (414.0, 524_280.0),
    (420.0, 480_360.0),
    (430.0, 214_120.0),
    (440.0, 107_576.0),
    (450.0, 62_816.0),
    (500.0, 20_932.8),
    (520.0, 20_035.2),
    (542.0, 53_236.0),
    (560.0, 32_613.2),
    (576.0, 55_540.0),
    (600.0, 3_200.0),
    (650.0, 368.0),
    (700.0, 290.0),
    (750.0, 518.0),
];

/// Molar concentration of haemoglobin in whole blood: 150 g/L over 64 500 g/mol (Prahl's figures).
const BLOOD_HB_MOLAR: f64 = 150.0 / 64_500.0;

/// Absorption (1/mm) of oxygenated whole blood diluted to `blood_fraction`: ln(10) * epsilon * C, from 1/cm.
fn blood_k_per_mm(epsilon: f64, blood_fraction: f64) -> f64 {
    std::f64::consts::LN_10 * epsilon * BLOOD_HB_MOLAR * blood_fraction / 10.0
}

// Blue glass absorption (1/mm): illustrative, not measured. Shaped after the blue cube of Strengert et al., Fig. 4:
// blue passes (T ~ 0.75 over 50 mm), green is attenuated and red is removed (T < 1e-2 over 50 mm above 600 nm), so
// a yellow patch seen through it turns green and a red one turns dark. (A real cobalt glass also passes deep red.)
const BLUE_GLASS_K: [(f64, f64); 10] = [
    (380.0, 0.006),
    (400.0, 0.004),
    (440.0, 0.003),
    (480.0, 0.004),
    (510.0, 0.008),
    (540.0, 0.020),
    (570.0, 0.050),
    (600.0, 0.090),
    (650.0, 0.120),
    (700.0, 0.120),
];

// Ivory-white opaque reflectance used to colour bone (an appearance choice, not a measurement).
const BONE_REFLECTANCE: [(f64, f64); 7] = [
    (400.0, 0.55),
    (450.0, 0.65),
    (500.0, 0.72),
    (550.0, 0.77),
    (600.0, 0.80),
    (650.0, 0.82),
    (700.0, 0.84),
];

fn build_library() -> Vec<Material> {
    let clear = |name: &str, source: &str, k: SpectralCurve, ior: IndexOfRefraction| Material {
        name: name.into(),
        source: source.into(),
        k,
        s: SpectralCurve::Constant(0.0),
        ior,
    };
    let mut lib = vec![
        clear(
            "air",
            "Treated as n = 1 and lossless: the renderer works with relative indices and air's 1.0003 changes \
             nothing visible.",
            SpectralCurve::Constant(0.0),
            IndexOfRefraction::Constant(1.0),
        ),
        clear(
            "vacuum",
            "n = 1, K = S = 0 by definition.",
            SpectralCurve::Constant(0.0),
            IndexOfRefraction::Constant(1.0),
        ),
        // Schott N-BK7 internal transmittance tau_i(10 mm): ~0.993 at 380 nm, 0.997 at 400, 0.999 from ~460 nm on.
        clear(
            "bk7",
            "Schott N-BK7 data sheet: Sellmeier B = (1.03961212, 0.231792344, 1.01046945), C = (0.00600069867, \
             0.0200179144, 103.560653) um^2; K from the approximate internal transmittance tau_i(10 mm).",
            points(
                &[
                    (380.0, 0.993),
                    (400.0, 0.997),
                    (420.0, 0.998),
                    (460.0, 0.999),
                    (700.0, 0.999),
                ],
                k_from_tau_10mm,
            ),
            BK7,
        ),
        // Schott N-SF11 is yellowish: tau_i(10 mm) ~0.91 at 400 nm, rising to ~0.998 in the red.
        clear(
            "sf11",
            "Schott N-SF11 data sheet: Sellmeier B = (1.73759695, 0.313747346, 1.89878101), C = (0.013188707, \
             0.0623068142, 155.23629) um^2; K from the approximate internal transmittance tau_i(10 mm).",
            points(
                &[
                    (380.0, 0.70),
                    (400.0, 0.91),
                    (420.0, 0.962),
                    (440.0, 0.982),
                    (460.0, 0.990),
                    (500.0, 0.995),
                    (600.0, 0.998),
                    (700.0, 0.998),
                ],
                k_from_tau_10mm,
            ),
            SF11,
        ),
        // High-purity fused silica transmits > 99.9 % per 10 mm internally across the visible.
        clear(
            "fused-silica",
            "I. H. Malitson, JOSA 55, 1205 (1965), Sellmeier B = (0.6961663, 0.4079426, 0.8974794), \
             C = (0.0684043, 0.1162414, 9.896161)^2 um^2; K = 1e-5 /mm (internal transmittance > 99.9 % per 10 mm).",
            SpectralCurve::Constant(1e-5),
            FUSED_SILICA,
        ),
        // Cast PMMA loses ~8 % over 3 mm, nearly all of it to Fresnel reflection; the bulk loss is ~1e-4 /mm.
        clear(
            "pmma",
            "N. Sultanova et al., Acta Phys. Pol. A 116, 585 (2009): n^2 - 1 = 1.1819 L^2/(L^2 - 0.011313); \
             K = 1e-4 /mm (order of magnitude for optical-grade cast sheet).",
            SpectralCurve::Constant(1e-4),
            PMMA,
        ),
        clear(
            "water",
            "n: Cauchy fit (a = 1.3231294, b = 3.632032e-3 um^2, c = -5.987313e-5 um^4, within 3.4e-4 over \
             360-830 nm) to M. Daimon and A. Masumura, Appl. Opt. 46, 3811 (2007), 21.5 degC. K: pure-water \
             absorption from R. M. Pope and E. S. Fry, Appl. Opt. 36, 8710 (1997), approximate, held above 720 nm.",
            points(&WATER_ABSORPTION_PER_M, |per_m| per_m * 1e-3),
            WATER,
        ),
        clear(
            "blue-glass",
            "Illustrative blue glass shaped after Strengert et al. Fig. 4 (absorbs red, attenuates green); \
             n of Schott N-BK7.",
            points(&BLUE_GLASS_K, |k| k),
            BK7,
        ),
        clear(
            "blue-tint",
            "The absorption of blue-glass with n = 1: a blue filter medium that does not refract.",
            points(&BLUE_GLASS_K, |k| k),
            IndexOfRefraction::Constant(1.0),
        ),
        // 1 % whole blood: the Soret band (414 nm) reaches 2.8 /mm, the Q bands (542, 576 nm) 0.3 /mm and the red
        // only ~2e-3 /mm, so a volume tens of mm across is clearly red.
        clear(
            "haemoglobin",
            "Oxygenated whole blood (150 g/L haemoglobin, 64500 g/mol) diluted to 1 %: K = ln(10) epsilon C with \
             epsilon from S. Prahl, 'Optical absorption of hemoglobin' (OMLC 1999, after Gratzer and Kollias), \
             approximate values at 15 wavelengths. n = 1 so that it does not refract.",
            points(&HBO2_EPSILON, |eps| blood_k_per_mm(eps, 0.01)),
            IndexOfRefraction::Constant(1.0),
        ),
    ];
    // Bone: reduced scattering of bone is ~1-3 /mm in the visible (S. L. Jacques, "Optical properties of biological
    // tissues: a review", Phys. Med. Biol. 58, R37, 2013); S = 1.5 /mm makes 10 mm of bone practically opaque, and
    // K follows from an ivory reflectance through the Kubelka-Munk inverse.
    let bone_s = 1.5;
    lib.push(Material {
        name: "bone".into(),
        source: "Approximation: S = 1.5 /mm (bone's reduced scattering is ~1-3 /mm, S. L. Jacques, Phys. Med. Biol. \
                 58, R37, 2013); K = S (1 - R)^2 / (2R) for an ivory reflectance R rising from 0.55 (400 nm) to \
                 0.84 (700 nm), an appearance choice. n = 1 (real bone ~1.55) so that anatomy renders without \
                 refraction."
            .into(),
        k: points(&BONE_REFLECTANCE, |r| bone_s * km::k_over_s_from_r_infinity(r)),
        s: SpectralCurve::Constant(bone_s),
        ior: IndexOfRefraction::Constant(1.0),
    });
    // Soft tissue: real tissue (mu_s' ~ 1-2 /mm) is opaque over a few mm, which would hide everything inside a
    // volume; this one is scaled down ~100x so that a 100 mm volume stays translucent, pinkish from 0.05 % blood.
    let tissue_s = 0.02;
    lib.push(Material {
        name: "soft-tissue".into(),
        source: "Illustrative: S = 0.02 /mm (about 1/100 of real tissue's reduced scattering, S. L. Jacques, Phys. \
                 Med. Biol. 58, R37, 2013, so that volumes stay translucent); K = 2e-4 /mm plus 0.05 % \
                 oxygenated blood (Prahl's haemoglobin data). n = 1 (real ~1.38) so that it does not refract."
            .into(),
        k: points(&HBO2_EPSILON, |eps| 2e-4 + blood_k_per_mm(eps, 5e-4)),
        s: SpectralCurve::Constant(tissue_s),
        ior: IndexOfRefraction::Constant(1.0),
    });
    // ColorChecker pigments: K = S (1 - R)^2 / (2R) from Ohta's measured reflectance taken as R_inf.
    for patch in cie::colorchecker() {
        let name = colorchecker_material_name(&patch.name);
        let source = format!(
            "ColorChecker patch '{}' (reflectance measured by N. Ohta, 380-780 nm at 5 nm) taken as R_inf: \
             K = S (1 - R)^2 / (2R) with S = {COLORCHECKER_S_PER_MM} /mm; n = 1.",
            patch.name
        );
        let table = &patch.table;
        lib.push(Material {
            name,
            source,
            k: SpectralCurve::Tabulated {
                start_nm: table.start_nm,
                step_nm: table.step_nm,
                values: table
                    .values
                    .iter()
                    .map(|&r| COLORCHECKER_S_PER_MM * km::k_over_s_from_r_infinity(r))
                    .collect(),
            },
            s: SpectralCurve::Constant(COLORCHECKER_S_PER_MM),
            ior: IndexOfRefraction::Constant(1.0),
        });
    }
    lib
}

#[cfg(test)]
mod tests {
    use super::*;

    fn n_of(name: &str, nm: f64) -> f64 {
        by_name(name).unwrap().ior.at(nm)
    }

    #[test]
    fn glass_and_water_indices_match_their_catalogues() {
        assert!((n_of("bk7", 587.56) - 1.5168).abs() < 1e-4);
        assert!((n_of("fused-silica", 587.56) - 1.4585).abs() < 1e-4);
        assert!((n_of("sf11", 587.56) - 1.78472).abs() < 1e-3);
        assert!((n_of("pmma", 587.56) - 1.4906).abs() < 1e-3);
        assert!((n_of("water", 589.3) - 1.333).abs() < 1e-3);
        for name in ["bk7", "sf11", "fused-silica", "pmma", "water", "blue-glass"] {
            assert!(n_of(name, 400.0) > n_of(name, 700.0), "{name}");
            assert!(by_name(name).unwrap().is_dispersive(), "{name}");
        }
        for name in ["air", "vacuum", "cc-red", "bone", "blue-tint"] {
            assert!(!by_name(name).unwrap().is_dispersive(), "{name}");
        }
        // Flint disperses much more than crown: Abbe numbers ~25.7 and ~64.2.
        let abbe = |name: &str| (n_of(name, 587.56) - 1.0) / (n_of(name, 486.13) - n_of(name, 656.27));
        assert!((abbe("bk7") - 64.17).abs() < 0.2, "{}", abbe("bk7"));
        assert!((abbe("sf11") - 25.68).abs() < 0.2, "{}", abbe("sf11"));
    }

    #[test]
    fn colorchecker_pigments_reproduce_their_reflectance() {
        let mut count = 0;
        for patch in cie::colorchecker() {
            let m = by_name(&colorchecker_material_name(&patch.name)).unwrap();
            for i in 0..patch.table.values.len() {
                let nm = patch.table.start_nm + patch.table.step_nm * i as f64;
                let r = patch.table.at(nm);
                if (1e-3..=1.0).contains(&r) {
                    let back = km::r_infinity(m.k.at(nm), m.s.at(nm));
                    assert!((back - r).abs() < 1e-6, "{} at {nm}: {back} vs {r}", m.name);
                }
            }
            count += 1;
        }
        assert_eq!(count, 24);
        for name in [
            "cc-red",
            "cc-yellow",
            "cc-blue",
            "cc-green",
            "cc-white",
            "cc-black",
            "cc-cyan",
            "cc-magenta",
        ] {
            assert!(by_name(name).is_some(), "{name}");
        }
        assert!(by_name("cc-neutral-6-5").is_some());
        assert!(by_name("cc-dark-skin").is_some());
    }

    #[test]
    fn library_materials_validate_and_sample_finite_non_negative() {
        let lib = library();
        assert!(lib.len() >= 36);
        let mut names: Vec<&str> = lib.iter().map(|m| m.name.as_str()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), lib.len(), "duplicate names");
        for grid in [WavelengthGrid::paper(), WavelengthGrid::fine()] {
            for m in lib {
                m.validate().unwrap_or_else(|e| panic!("{}: {e}", m.name));
                assert!(!m.source.is_empty());
                let s = m.on_grid(&grid);
                assert_eq!(s.bands(), grid.len());
                assert_eq!(s.s.len(), grid.len());
                assert_eq!(s.ior.len(), grid.len());
                for v in s.k.values().iter().chain(s.s.values()) {
                    assert!(v.is_finite() && *v >= 0.0, "{}: {v}", m.name);
                }
                assert!(s.ior.values().iter().all(|n| (1.0..=4.0).contains(n)), "{}", m.name);
            }
        }
    }

    #[test]
    fn semi_transparent_materials_behave_as_described() {
        let grid = WavelengthGrid::paper();
        let band = |nm: f64| grid.centers().position(|c| (c - nm).abs() < 1e-9).unwrap();
        // Blue glass: over 50 mm blue passes, red does not.
        let blue = by_name("blue-glass").unwrap().on_grid(&grid);
        let t = |i: usize| km::layer(blue.k.values()[i], blue.s.values()[i], 50.0).t;
        assert!(t(band(450.0)) > 0.7 && t(band(650.0)) < 0.01);
        // Haemoglobin: red passes 50 mm, the Q bands do not.
        let hb = by_name("haemoglobin").unwrap().on_grid(&grid);
        let t = |i: usize| km::layer(hb.k.values()[i], hb.s.values()[i], 50.0).t;
        assert!(t(band(680.0)) > 0.8 && t(band(570.0)) < 1e-3);
        // Water: 1 m of it absorbs clearly more red than blue.
        let w = by_name("water").unwrap();
        assert!(w.k.at(700.0) > 50.0 * w.k.at(420.0));
        // Soft tissue stays translucent over 100 mm; bone is opaque over 20 mm.
        let st = by_name("soft-tissue").unwrap().on_grid(&grid);
        let l = km::layer(st.k.values()[band(650.0)], st.s.values()[band(650.0)], 100.0);
        assert!(l.t > 0.2, "{l:?}");
        let b = by_name("bone").unwrap().on_grid(&grid);
        let l = km::layer(b.k.values()[band(600.0)], b.s.values()[band(600.0)], 20.0);
        assert!(l.t < 0.05 && l.r > 0.7, "{l:?}");
    }

    #[test]
    fn curves_interpolate_and_hold_ends() {
        let tab = SpectralCurve::Tabulated {
            start_nm: 400.0,
            step_nm: 10.0,
            values: vec![1.0, 3.0, 2.0],
        };
        assert_eq!(tab.at(390.0), 1.0);
        assert_eq!(tab.at(405.0), 2.0);
        assert_eq!(tab.at(420.0), 2.0);
        assert_eq!(tab.at(999.0), 2.0);
        assert_eq!(tab.at(f64::NAN), 1.0);
        let pts = SpectralCurve::Points {
            nm: vec![400.0, 500.0, 700.0],
            values: vec![0.0, 1.0, 3.0],
        };
        assert_eq!(pts.at(300.0), 0.0);
        assert_eq!(pts.at(450.0), 0.5);
        assert_eq!(pts.at(500.0), 1.0);
        assert_eq!(pts.at(600.0), 2.0);
        assert_eq!(pts.at(800.0), 3.0);
        assert_eq!(SpectralCurve::Constant(0.25).at(555.0), 0.25);
    }

    #[test]
    fn validation_names_the_field() {
        let bad = SpectralCurve::Tabulated {
            start_nm: 400.0,
            step_nm: 0.0,
            values: vec![1.0],
        };
        assert!(matches!(bad.validate("k"), Err(MaterialError::Step { field: "k", .. })));
        let bad = SpectralCurve::Points {
            nm: vec![500.0, 400.0],
            values: vec![1.0, 1.0],
        };
        assert!(matches!(
            bad.validate("s"),
            Err(MaterialError::NotIncreasing { field: "s", index: 1 })
        ));
        let bad = SpectralCurve::Points {
            nm: vec![400.0],
            values: vec![1.0, 1.0],
        };
        assert!(matches!(bad.validate("s"), Err(MaterialError::LengthMismatch { .. })));
        assert!(matches!(
            SpectralCurve::Constant(-1.0).validate("k"),
            Err(MaterialError::Negative { field: "k", .. })
        ));
        assert!(matches!(
            SpectralCurve::Constant(f64::NAN).validate("k"),
            Err(MaterialError::NotFinite { field: "k", .. })
        ));
        let empty = SpectralCurve::Tabulated {
            start_nm: 400.0,
            step_nm: 5.0,
            values: vec![],
        };
        assert!(matches!(empty.validate("k"), Err(MaterialError::Empty { field: "k" })));
        // A Sellmeier pole at 500 nm, and an index below 1.
        let pole = IndexOfRefraction::Sellmeier {
            b: [1.0, 0.0, 0.0],
            c_um2: [0.25, 0.0, 0.0],
        };
        assert!(matches!(pole.validate(), Err(MaterialError::IorOutOfRange { .. })));
        assert!(IndexOfRefraction::Constant(0.5).validate().is_err());
        assert!(IndexOfRefraction::Constant(f64::NAN).validate().is_err());
        let mut m = by_name("bk7").unwrap();
        m.name = "BK 7".into();
        assert_eq!(m.validate(), Err(MaterialError::Name("BK 7".into())));
        assert!(SpectralCurve::absorption_from_reflectance(400.0, 10.0, &[0.5, f64::NAN], 1.0).is_err());
        assert!(SpectralCurve::absorption_from_reflectance(400.0, 10.0, &[0.5], -1.0).is_err());
    }

    #[test]
    fn colorchecker_names_are_kebab_case() {
        assert_eq!(colorchecker_material_name("dark skin"), "cc-dark-skin");
        assert_eq!(colorchecker_material_name("white 9.5 (.05 D)"), "cc-white");
        assert_eq!(colorchecker_material_name("black 2 (1.5 D)"), "cc-black");
        assert_eq!(colorchecker_material_name("neutral 6.5 (.44 D)"), "cc-neutral-6-5");
        for p in cie::colorchecker() {
            assert!(is_kebab_case(&colorchecker_material_name(&p.name)), "{}", p.name);
        }
    }

    #[test]
    fn from_reflectance_builds_a_valid_pigment() {
        let patch = cie::colorchecker_patch("red").unwrap();
        let m =
            Material::from_reflectance("my-red", "test", &patch.table, 2.0, IndexOfRefraction::Constant(1.0)).unwrap();
        let r = km::r_infinity(m.k.at(620.0), m.s.at(620.0));
        assert!((r - patch.table.at(620.0)).abs() < 1e-9);
        assert!(
            Material::from_reflectance("Bad Name", "", &patch.table, 2.0, IndexOfRefraction::Constant(1.0)).is_err()
        );
    }

    #[test]
    fn serde_round_trip() {
        for name in ["water", "bk7", "cc-red", "air"] {
            let m = by_name(name).unwrap();
            let json = serde_json::to_string(&m).unwrap();
            let back: Material = serde_json::from_str(&json).unwrap();
            // serde_json's default float parsing may differ from the written value in the last bit.
            assert_eq!((&back.name, &back.source), (&m.name, &m.source));
            for nm in [380.0, 455.5, 589.3, 700.0, 830.0] {
                assert!(
                    (back.k.at(nm) - m.k.at(nm)).abs() <= 1e-15 * (1.0 + m.k.at(nm)),
                    "{name} {nm}"
                );
                assert!(
                    (back.s.at(nm) - m.s.at(nm)).abs() <= 1e-15 * (1.0 + m.s.at(nm)),
                    "{name} {nm}"
                );
                assert!((back.ior.at(nm) - m.ior.at(nm)).abs() <= 1e-14, "{name} {nm}");
            }
        }
        let ior: IndexOfRefraction = serde_json::from_str(r#"{"constant": 1.5}"#).unwrap();
        assert_eq!(ior, IndexOfRefraction::Constant(1.5));
        let c: SpectralCurve =
            serde_json::from_str(r#"{"tabulated": {"start_nm": 400, "step_nm": 10, "values": [1, 2]}}"#).unwrap();
        assert_eq!(c.at(405.0), 1.5);
    }
}
