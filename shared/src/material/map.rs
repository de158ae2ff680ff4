//! The material transfer function: scalar data value -> mixture of materials.
//!
//! A [`MaterialMap`] holds materials (sampled on one grid) at strictly increasing data values. Between two points the
//! value is read as a concentration of the two neighbouring materials, and the mixture's K and S are the
//! concentration-weighted sums of theirs (Duncan's Kubelka-Munk mixing rule, linear in concentration). The index of
//! refraction is mixed linearly as well, a first-order approximation that is exact at the points. Outside the range
//! the end materials hold.

use super::{Material, MaterialSamples};
use crate::spectrum::{SampledSpectrum, WavelengthGrid};

/// A mixture on the bands of the map's grid: K and S in 1/mm, the index of refraction per band.
pub type Mixture = MaterialSamples;

/// One control point: `material` at data value `value`.
#[derive(Debug, Clone, PartialEq)]
pub struct MaterialPoint {
    /// Data units (e.g. Hounsfield units, or raw scalar values), not normalised.
    pub value: f64,
    pub material: MaterialSamples,
}

/// Errors building or evaluating a [`MaterialMap`]. Indices refer to the points as passed to [`MaterialMap::new`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MaterialMapError {
    #[error("points: a material map needs at least one point")]
    Empty,
    #[error("points[{index}].material: has no bands")]
    NoBands { index: usize },
    #[error("points[{index}].value: {value} is not finite")]
    NonFiniteValue { index: usize, value: f64 },
    #[error("points[{index}].value: {value} does not exceed the previous point's value {previous}")]
    NotIncreasing { index: usize, value: f64, previous: f64 },
    #[error("points[{index}].material.{field}: {got} bands, expected {expected}")]
    BandCount {
        index: usize,
        field: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("points[{index}].material.{field}[{band}]: {value} is not {expected}")]
    BadSample {
        index: usize,
        field: &'static str,
        band: usize,
        value: f64,
        expected: &'static str,
    },
    #[error("{field}: output buffer holds {got} bands, the map has {expected}")]
    BufferLength {
        field: &'static str,
        expected: usize,
        got: usize,
    },
}

/// Tolerance for "the index of refraction is the same": well below any visible bending of a ray.
const IOR_TOL: f64 = 1e-6;

/// A validated material transfer function (see the module documentation).
#[derive(Debug, Clone, PartialEq)]
pub struct MaterialMap {
    points: Vec<MaterialPoint>,
}

impl MaterialMap {
    /// Validates and builds a map. Rejects: no points; a value that is not finite or not strictly above the previous
    /// one; band counts that differ between points or between K, S and IOR; K or S negative or not finite; an IOR
    /// that is not finite or outside [1, 4].
    pub fn new(points: Vec<MaterialPoint>) -> Result<Self, MaterialMapError> {
        let first = points.first().ok_or(MaterialMapError::Empty)?;
        let bands = first.material.bands();
        if bands == 0 {
            return Err(MaterialMapError::NoBands { index: 0 });
        }
        for (index, p) in points.iter().enumerate() {
            if !p.value.is_finite() {
                return Err(MaterialMapError::NonFiniteValue { index, value: p.value });
            }
            if index > 0 {
                let previous = points[index - 1].value;
                if p.value <= previous {
                    return Err(MaterialMapError::NotIncreasing {
                        index,
                        value: p.value,
                        previous,
                    });
                }
            }
            let m = &p.material;
            for (field, spectrum, ok, expected) in [
                ("k", &m.k, is_coefficient as fn(f64) -> bool, "finite and non-negative"),
                ("s", &m.s, is_coefficient, "finite and non-negative"),
                ("ior", &m.ior, is_ior, "a finite index of refraction in [1, 4]"),
            ] {
                if spectrum.len() != bands {
                    return Err(MaterialMapError::BandCount {
                        index,
                        field,
                        expected: bands,
                        got: spectrum.len(),
                    });
                }
                if let Some((band, &value)) = spectrum.values().iter().enumerate().find(|(_, &v)| !ok(v)) {
                    return Err(MaterialMapError::BadSample {
                        index,
                        field,
                        band,
                        value,
                        expected,
                    });
                }
            }
        }
        Ok(Self { points })
    }

    /// A map from library-style materials sampled on `grid`, at the given data values.
    pub fn from_materials(grid: &WavelengthGrid, points: &[(f64, &Material)]) -> Result<Self, MaterialMapError> {
        Self::new(
            points
                .iter()
                .map(|&(value, m)| MaterialPoint {
                    value,
                    material: m.on_grid(grid),
                })
                .collect(),
        )
    }

    pub fn points(&self) -> &[MaterialPoint] {
        &self.points
    }

    /// The band count shared by every point.
    pub fn bands(&self) -> usize {
        self.points[0].material.bands()
    }

    /// The data values of the first and last point.
    pub fn value_range(&self) -> (f64, f64) {
        (self.points[0].value, self.points[self.points.len() - 1].value)
    }

    /// The two neighbouring points and the weight of the upper one. NaN reads as the first point.
    fn locate(&self, value: f64) -> (usize, usize, f64) {
        let n = self.points.len();
        if value.is_nan() || value <= self.points[0].value {
            return (0, 0, 0.0);
        }
        if value >= self.points[n - 1].value {
            return (n - 1, n - 1, 0.0);
        }
        // First point strictly above `value`: 1 <= j <= n - 1 by the checks above.
        let j = self.points.partition_point(|p| p.value <= value);
        let (a, b) = (self.points[j - 1].value, self.points[j].value);
        (j - 1, j, (value - a) / (b - a))
    }

    /// The mixture at `value` (data units), allocating its spectra.
    pub fn eval(&self, value: f64) -> Mixture {
        let n = self.bands();
        let (mut k, mut s, mut ior) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        self.mix(value, |band, kv, sv, nv| {
            k[band] = kv;
            s[band] = sv;
            ior[band] = nv;
        });
        MaterialSamples {
            k: SampledSpectrum::from_vec(k),
            s: SampledSpectrum::from_vec(s),
            ior: SampledSpectrum::from_vec(ior),
        }
    }

    /// The mixture at `value` written into caller buffers (the hot path: no allocation). Each buffer must hold
    /// exactly [`Self::bands`] values.
    pub fn eval_into(&self, value: f64, k: &mut [f32], s: &mut [f32], ior: &mut [f32]) -> Result<(), MaterialMapError> {
        self.check_buffers(k.len(), s.len(), ior.len())?;
        self.mix(value, |band, kv, sv, nv| {
            k[band] = kv as f32;
            s[band] = sv as f32;
            ior[band] = nv as f32;
        });
        Ok(())
    }

    /// [`Self::eval_into`] in f64 (for building tables at full precision).
    pub fn eval_into_f64(
        &self,
        value: f64,
        k: &mut [f64],
        s: &mut [f64],
        ior: &mut [f64],
    ) -> Result<(), MaterialMapError> {
        self.check_buffers(k.len(), s.len(), ior.len())?;
        self.mix(value, |band, kv, sv, nv| {
            k[band] = kv;
            s[band] = sv;
            ior[band] = nv;
        });
        Ok(())
    }

    fn check_buffers(&self, k: usize, s: usize, ior: usize) -> Result<(), MaterialMapError> {
        let expected = self.bands();
        for (field, got) in [("k", k), ("s", s), ("ior", ior)] {
            if got != expected {
                return Err(MaterialMapError::BufferLength { field, expected, got });
            }
        }
        Ok(())
    }

    /// Calls `out(band, k, s, ior)` for every band of the mixture at `value`.
    fn mix(&self, value: f64, mut out: impl FnMut(usize, f64, f64, f64)) {
        let (i, j, w) = self.locate(value);
        let (a, b) = (&self.points[i].material, &self.points[j].material);
        let lerp = |x: f64, y: f64| x + (y - x) * w;
        for band in 0..self.bands() {
            out(
                band,
                lerp(a.k.values()[band], b.k.values()[band]),
                lerp(a.s.values()[band], b.s.values()[band]),
                lerp(a.ior.values()[band], b.ior.values()[band]),
            );
        }
    }

    /// True when some point's index of refraction varies across the bands (by more than 1e-6): its rays disperse.
    pub fn is_dispersive(&self) -> bool {
        self.points.iter().any(|p| !p.material.ior.is_constant(IOR_TOL))
    }

    /// True when some ray bends: inside the volume ([`MaterialMap::has_refraction`]) or at its faces, where the
    /// air outside has index 1.
    pub fn bends_light(&self) -> bool {
        self.has_refraction() || (self.points[0].material.ior.values()[0] - 1.0).abs() > IOR_TOL
    }

    /// True when the index of refraction is not one constant over every point and band, so that rays bend somewhere.
    pub fn has_refraction(&self) -> bool {
        let n0 = self.points[0].material.ior.values()[0];
        self.points
            .iter()
            .any(|p| p.material.ior.values().iter().any(|&n| (n - n0).abs() > IOR_TOL))
    }
}

fn is_coefficient(v: f64) -> bool {
    v.is_finite() && v >= 0.0
}

fn is_ior(v: f64) -> bool {
    v.is_finite() && (1.0..=4.0).contains(&v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::material::by_name;

    fn flat(n: usize, k: f64, s: f64, ior: f64) -> MaterialSamples {
        MaterialSamples {
            k: SampledSpectrum::constant(n, k),
            s: SampledSpectrum::constant(n, s),
            ior: SampledSpectrum::constant(n, ior),
        }
    }

    fn point(value: f64, m: MaterialSamples) -> MaterialPoint {
        MaterialPoint { value, material: m }
    }

    #[test]
    fn rejects_bad_points() {
        assert_eq!(MaterialMap::new(vec![]), Err(MaterialMapError::Empty));
        assert!(matches!(
            MaterialMap::new(vec![point(0.0, flat(0, 0.0, 0.0, 1.0))]),
            Err(MaterialMapError::NoBands { index: 0 })
        ));
        assert!(matches!(
            MaterialMap::new(vec![point(f64::NAN, flat(3, 0.0, 0.0, 1.0))]),
            Err(MaterialMapError::NonFiniteValue { index: 0, .. })
        ));
        assert!(matches!(
            MaterialMap::new(vec![
                point(1.0, flat(3, 0.0, 0.0, 1.0)),
                point(1.0, flat(3, 0.0, 0.0, 1.0))
            ]),
            Err(MaterialMapError::NotIncreasing { index: 1, .. })
        ));
        assert!(matches!(
            MaterialMap::new(vec![
                point(2.0, flat(3, 0.0, 0.0, 1.0)),
                point(1.0, flat(3, 0.0, 0.0, 1.0))
            ]),
            Err(MaterialMapError::NotIncreasing { index: 1, .. })
        ));
        assert!(matches!(
            MaterialMap::new(vec![
                point(0.0, flat(3, 0.0, 0.0, 1.0)),
                point(1.0, flat(4, 0.0, 0.0, 1.0))
            ]),
            Err(MaterialMapError::BandCount {
                index: 1,
                field: "k",
                expected: 3,
                got: 4
            })
        ));
        let mut m = flat(3, 0.0, 0.0, 1.0);
        m.ior = SampledSpectrum::constant(2, 1.0);
        assert!(matches!(
            MaterialMap::new(vec![point(0.0, m)]),
            Err(MaterialMapError::BandCount { field: "ior", .. })
        ));
        let mut m = flat(3, 0.0, 0.0, 1.0);
        m.s.values_mut()[2] = -1.0;
        assert!(matches!(
            MaterialMap::new(vec![point(0.0, m)]),
            Err(MaterialMapError::BadSample {
                field: "s",
                band: 2,
                ..
            })
        ));
        assert!(MaterialMap::new(vec![point(0.0, flat(3, f64::INFINITY, 0.0, 1.0))]).is_err());
        assert!(MaterialMap::new(vec![point(0.0, flat(3, 0.0, 0.0, 0.5))]).is_err());
    }

    #[test]
    fn mixes_linearly_and_clamps_outside() {
        let map = MaterialMap::new(vec![
            point(-1.0, flat(2, 1.0, 0.0, 1.0)),
            point(1.0, flat(2, 3.0, 2.0, 1.5)),
            point(2.0, flat(2, 0.0, 4.0, 1.5)),
        ])
        .unwrap();
        let m = map.eval(0.0);
        assert_eq!(m.k.values(), &[2.0, 2.0]);
        assert_eq!(m.s.values(), &[1.0, 1.0]);
        assert_eq!(m.ior.values(), &[1.25, 1.25]);
        assert_eq!(map.eval(-5.0), flat(2, 1.0, 0.0, 1.0));
        assert_eq!(map.eval(f64::NAN), flat(2, 1.0, 0.0, 1.0));
        assert_eq!(map.eval(9.0), flat(2, 0.0, 4.0, 1.5));
        assert_eq!(map.eval(1.0), flat(2, 3.0, 2.0, 1.5));
        assert_eq!(map.eval(1.5).k.values(), &[1.5, 1.5]);
        let (mut k, mut s, mut n) = ([0f32; 2], [0f32; 2], [0f32; 2]);
        map.eval_into(0.0, &mut k, &mut s, &mut n).unwrap();
        assert_eq!((k, s, n), ([2.0; 2], [1.0; 2], [1.25; 2]));
        assert!(matches!(
            map.eval_into(0.0, &mut k, &mut [0f32; 3], &mut n),
            Err(MaterialMapError::BufferLength {
                field: "s",
                expected: 2,
                got: 3
            })
        ));
        let (mut k, mut s, mut n) = ([0f64; 2], [0f64; 2], [0f64; 2]);
        map.eval_into_f64(1.5, &mut k, &mut s, &mut n).unwrap();
        assert_eq!((k, s, n), ([1.5; 2], [3.0; 2], [1.5; 2]));
        assert_eq!(map.value_range(), (-1.0, 2.0));
        assert!(!map.is_dispersive());
        assert!(map.has_refraction());
        // A single point is a constant map.
        let one = MaterialMap::new(vec![point(0.0, flat(2, 1.0, 1.0, 1.0))]).unwrap();
        assert_eq!(one.eval(-1.0), one.eval(1.0));
        assert!(!one.has_refraction());
    }

    #[test]
    fn dispersion_and_refraction_flags() {
        let grid = WavelengthGrid::paper();
        let air = by_name("air").unwrap();
        let red = by_name("cc-red").unwrap();
        let bk7 = by_name("bk7").unwrap();
        let tint = by_name("blue-tint").unwrap();
        let plain = MaterialMap::from_materials(&grid, &[(0.0, &air), (1.0, &red), (2.0, &tint)]).unwrap();
        assert!(!plain.is_dispersive() && !plain.has_refraction());
        assert!(!plain.bends_light());
        let glass = MaterialMap::from_materials(&grid, &[(0.0, &air), (1.0, &bk7)]).unwrap();
        assert!(glass.is_dispersive() && glass.has_refraction());
        let constant = by_name("air")
            .map(|mut m| {
                m.ior = crate::material::IndexOfRefraction::Constant(1.5);
                m
            })
            .unwrap();
        let bend = MaterialMap::from_materials(&grid, &[(0.0, &air), (1.0, &constant)]).unwrap();
        assert!(!bend.is_dispersive() && bend.has_refraction());
    }
}
