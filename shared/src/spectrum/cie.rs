//! CIE tables embedded at compile time: the CIE 1964 10-degree observer (1 nm, 360-830 nm), the CIE standard
//! illuminant D65 (5 nm, 300-780 nm) and the Ohta ColorChecker reflectances (5 nm, 380-780 nm). The CSV files in
//! `shared/data/` carry their source in their first line; they are parsed once, on first use.

use std::sync::OnceLock;

const CMF_CSV: &str = include_str!("../../data/cie1964_10deg_cmf_1nm.csv");
const D65_CSV: &str = include_str!("../../data/cie_d65_5nm.csv");
const COLORCHECKER_CSV: &str = include_str!("../../data/colorchecker_ohta_reflectance_5nm.csv");

/// First and last wavelength of the fine (1 nm) reference grid, which is where the observer table is defined.
pub const FINE_MIN_NM: f64 = 360.0;
pub const FINE_MAX_NM: f64 = 830.0;

/// A table sampled at evenly spaced wavelengths, linearly interpolated and zero outside its range unless
/// `clamp_ends` is set (then the end values continue).
#[derive(Debug, Clone)]
pub struct RegularTable {
    pub start_nm: f64,
    pub step_nm: f64,
    pub values: Vec<f64>,
    pub clamp_ends: bool,
}

impl RegularTable {
    pub fn end_nm(&self) -> f64 {
        self.start_nm + self.step_nm * (self.values.len() as f64 - 1.0)
    }

    /// Linear interpolation at `nm`.
    pub fn at(&self, nm: f64) -> f64 {
        let n = self.values.len();
        if n == 0 || !nm.is_finite() {
            return 0.0;
        }
        let pos = (nm - self.start_nm) / self.step_nm;
        if pos < 0.0 {
            return if self.clamp_ends { self.values[0] } else { 0.0 };
        }
        if pos > (n - 1) as f64 {
            return if self.clamp_ends { self.values[n - 1] } else { 0.0 };
        }
        let i = (pos.floor() as usize).min(n - 1);
        if i + 1 >= n {
            return self.values[n - 1];
        }
        let f = pos - i as f64;
        self.values[i] * (1.0 - f) + self.values[i + 1] * f
    }
}

/// The three colour-matching functions of one observer.
#[derive(Debug, Clone)]
pub struct Observer {
    pub x_bar: RegularTable,
    pub y_bar: RegularTable,
    pub z_bar: RegularTable,
}

impl Observer {
    pub fn at(&self, nm: f64) -> [f64; 3] {
        [self.x_bar.at(nm), self.y_bar.at(nm), self.z_bar.at(nm)]
    }
}

/// One named reflectance spectrum of the ColorChecker chart.
#[derive(Debug, Clone)]
pub struct NamedReflectance {
    pub name: String,
    pub table: RegularTable,
}

/// Parses the CSV format of `shared/data/`: a `#` source line, a header, then rows of numbers with the wavelength
/// first. Returns the header names after the wavelength column, and one column of values each. The tables are
/// compiled in, so a malformed one is a build defect caught by the tests, not input from a user.
fn parse_csv(text: &str) -> (Vec<String>, Vec<f64>, Vec<Vec<f64>>) {
    let mut lines = text.lines().filter(|l| !l.trim().is_empty() && !l.starts_with('#'));
    let header: Vec<String> = lines
        .next()
        .map(|h| h.split(',').skip(1).map(|s| s.trim().to_string()).collect())
        .unwrap_or_default();
    let mut wavelengths = Vec::new();
    let mut columns = vec![Vec::new(); header.len()];
    for line in lines {
        let mut fields = line.split(',').map(|s| s.trim().parse::<f64>().unwrap_or(f64::NAN));
        wavelengths.push(fields.next().unwrap_or(f64::NAN));
        for col in columns.iter_mut() {
            col.push(fields.next().unwrap_or(f64::NAN));
        }
    }
    (header, wavelengths, columns)
}

fn regular(wavelengths: &[f64], values: Vec<f64>, clamp_ends: bool) -> RegularTable {
    let start_nm = wavelengths.first().copied().unwrap_or(0.0);
    let step_nm = if wavelengths.len() > 1 {
        wavelengths[1] - wavelengths[0]
    } else {
        1.0
    };
    RegularTable {
        start_nm,
        step_nm,
        values,
        clamp_ends,
    }
}

/// CIE 1964 10-degree standard observer, 360-830 nm at 1 nm.
pub fn cie1964_10deg() -> &'static Observer {
    static OBS: OnceLock<Observer> = OnceLock::new();
    OBS.get_or_init(|| {
        let (_, wl, mut cols) = parse_csv(CMF_CSV);
        let z = cols.pop().unwrap_or_default();
        let y = cols.pop().unwrap_or_default();
        let x = cols.pop().unwrap_or_default();
        Observer {
            x_bar: regular(&wl, x, false),
            y_bar: regular(&wl, y, false),
            z_bar: regular(&wl, z, false),
        }
    })
}

/// CIE standard illuminant D65 relative spectral power, 300-780 nm at 5 nm, linearly interpolated (CIE 15:2004
/// recommends linear interpolation of the 5 nm table). Beyond 780 nm the last value is held, which only matters for
/// the observer's negligible tail up to 830 nm.
pub fn d65() -> &'static RegularTable {
    static D65: OnceLock<RegularTable> = OnceLock::new();
    D65.get_or_init(|| {
        let (_, wl, mut cols) = parse_csv(D65_CSV);
        regular(&wl, cols.pop().unwrap_or_default(), true)
    })
}

/// The 24 ColorChecker patches measured by N. Ohta (380-780 nm, 5 nm), end values held outside that range.
pub fn colorchecker() -> &'static [NamedReflectance] {
    static CC: OnceLock<Vec<NamedReflectance>> = OnceLock::new();
    CC.get_or_init(|| {
        let (names, wl, cols) = parse_csv(COLORCHECKER_CSV);
        names
            .into_iter()
            .zip(cols)
            .map(|(name, values)| NamedReflectance {
                name,
                table: regular(&wl, values, true),
            })
            .collect()
    })
}

/// Finds a ColorChecker patch by its name in the table (case-insensitive).
pub fn colorchecker_patch(name: &str) -> Option<&'static NamedReflectance> {
    colorchecker().iter().find(|p| p.name.eq_ignore_ascii_case(name))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_parse_completely() {
        let obs = cie1964_10deg();
        assert_eq!(obs.y_bar.values.len(), 471);
        assert_eq!(obs.x_bar.start_nm, 360.0);
        assert!(obs.x_bar.values.iter().chain(&obs.z_bar.values).all(|v| v.is_finite()));
        // The 10-degree observer peaks near 1.0 (0.99 at 555-557 nm in CIE 15).
        let peak = obs.y_bar.values.iter().cloned().fold(0.0, f64::max);
        assert!((peak - 1.0).abs() < 0.01, "{peak}");
        let d65 = d65();
        assert_eq!(d65.values.len(), 97);
        assert!(
            (d65.at(560.0) - 100.0).abs() < 1e-9,
            "D65 is normalised to 100 at 560 nm"
        );
        assert!((d65.at(562.5) - 0.5 * (d65.at(560.0) + d65.at(565.0))).abs() < 1e-9);
        assert_eq!(colorchecker().len(), 24);
        assert!(colorchecker()
            .iter()
            .all(|p| p.table.values.iter().all(|v| (0.0..=1.0).contains(v))));
        assert!(colorchecker_patch("White 9.5 (.05 D)").is_some());
    }
}
