//! Materials derived from an RGBA transfer function for spectral requests that give none (the math is
//! `spectravol_shared::material::from_rgba`; this turns its map into the request types a job carries).

use std::sync::{Arc, Mutex, OnceLock};

use serde::{Deserialize, Serialize};
use spectravol_shared::color::Rgb;
use spectravol_shared::material::from_rgba::{FromRgba, FromRgbaError, LayerOpacity};
use spectravol_shared::spectrum::{GridError, WavelengthGrid};
use spectravol_shared::transfer::{RgbaTransferFunction, TransferError, TransferPoint};

use crate::service::request::{
    InlineMaterial, IorSpec, MaterialPoint, MaterialRef, MaterialsSpec, TransferFunctionSpec,
};

/// Where a spectral job's materials came from (reported in `X-Settings`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MaterialsSource {
    /// The request's `materials`.
    Request,
    /// The materials of the request's `preset`.
    Preset,
    /// The dataset's default materials.
    Dataset,
    /// Derived from the transfer function in use (the request's, the preset's or the dataset's).
    TransferFunction,
}

/// Why materials could not be derived. Becomes HTTP in the API layer (422 naming `field`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DeriveError {
    #[error("{field}: {source}")]
    TransferFunction { field: &'static str, source: TransferError },
    #[error("bands: {0}")]
    Bands(#[from] GridError),
    #[error("materials derived from `{field}`: {source}")]
    Derive { field: &'static str, source: FromRgbaError },
}

impl DeriveError {
    /// The request field the error is about.
    pub fn field(&self) -> &'static str {
        match self {
            DeriveError::TransferFunction { field, .. } | DeriveError::Derive { field, .. } => field,
            DeriveError::Bands(_) => "bands",
        }
    }
}

/// The shared crate's transfer function of a request's (colours clamped to [0, 1], as the colour space allows).
pub fn shared_transfer_function(
    tf: &TransferFunctionSpec,
    field: &'static str,
) -> Result<RgbaTransferFunction, DeriveError> {
    let points = tf
        .points
        .iter()
        .map(|p| TransferPoint {
            value: f64::from(p.value),
            rgb: Rgb::new(
                f64::from(p.rgb[0]).clamp(0.0, 1.0),
                f64::from(p.rgb[1]).clamp(0.0, 1.0),
                f64::from(p.rgb[2]).clamp(0.0, 1.0),
            ),
            alpha: f64::from(p.alpha),
        })
        .collect();
    RgbaTransferFunction::new(points).map_err(|source| DeriveError::TransferFunction { field, source })
}

/// Wavelength grids by band count, built once (their weights integrate the CIE tables at 1 nm).
fn grid(bands: u32) -> Result<Arc<WavelengthGrid>, GridError> {
    static GRIDS: OnceLock<Mutex<Vec<Arc<WavelengthGrid>>>> = OnceLock::new();
    let mut grids = GRIDS
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    if let Some(g) = grids.iter().find(|g| g.len() == bands as usize) {
        return Ok(g.clone());
    }
    let g = Arc::new(WavelengthGrid::visible(bands as usize)?);
    grids.push(g.clone());
    Ok(g)
}

/// Inline materials (one K and S per band, index of refraction 1) following `tf` on `bands` bands, for a volume
/// whose smallest voxel spacing (the transfer function's unit step) is `unit_step_mm`. `field` names the
/// transfer function in errors.
pub fn materials_from_transfer_function(
    tf: &TransferFunctionSpec,
    field: &'static str,
    bands: u32,
    unit_step_mm: f64,
) -> Result<MaterialsSpec, DeriveError> {
    materials_with_opacity(tf, field, bands, unit_step_mm, LayerOpacity::default())
}

/// [`materials_from_transfer_function`] with another meaning of a layer's opacity (for measurements).
pub fn materials_with_opacity(
    tf: &TransferFunctionSpec,
    field: &'static str,
    bands: u32,
    unit_step_mm: f64,
    opacity: LayerOpacity,
) -> Result<MaterialsSpec, DeriveError> {
    let tf = shared_transfer_function(&tf.sorted(), field)?;
    let grid = grid(bands)?;
    let map = FromRgba::new(&grid, unit_step_mm)
        .and_then(|f| f.with_opacity(opacity).map(&tf))
        .map_err(|source| DeriveError::Derive { field, source })?;
    let points = map
        .points()
        .iter()
        .map(|p| MaterialPoint {
            value: p.value as f32,
            material: MaterialRef::Inline(InlineMaterial {
                k: p.material.k.to_f32(),
                s: p.material.s.to_f32(),
                ior: IorSpec::Constant(1.0),
            }),
        })
        .collect::<Vec<_>>();
    // Values closer than f32 resolution collapse; the map needs them strictly increasing.
    let mut out: Vec<MaterialPoint> = Vec::with_capacity(points.len());
    for p in points {
        if out.last().is_none_or(|last| p.value > last.value) {
            out.push(p);
        }
    }
    Ok(MaterialsSpec { points: out })
}

/// `materials` (sorted by value) with every point that has no material ([`MaterialRef::FromTransferFunction`])
/// replaced by the materials derived from `tf`: a run of such points between two given materials becomes the derived
/// map over the run's values (its end points, and the derived points in between), so that a map of only such points
/// is the derived map itself and the materials on either side blend into it as between any two points.
pub fn fill_from_transfer_function(
    materials: &MaterialsSpec,
    tf: &TransferFunctionSpec,
    field: &'static str,
    bands: u32,
    unit_step_mm: f64,
) -> Result<MaterialsSpec, DeriveError> {
    let open = |p: &MaterialPoint| p.material.is_from_transfer_function();
    if !materials.points.iter().any(open) {
        return Ok(materials.clone());
    }
    let derived = materials_from_transfer_function(tf, field, bands, unit_step_mm)?;
    let mut out = Vec::with_capacity(materials.points.len() + derived.points.len());
    let mut rest = materials.points.as_slice();
    while let Some((first, tail)) = rest.split_first() {
        if !open(first) {
            out.push(first.clone());
            rest = tail;
            continue;
        }
        let run = rest.iter().take_while(|p| open(p)).count();
        let (from, to) = (first.value, rest[run - 1].value);
        out.push(derived_at(&derived, from));
        out.extend(
            derived
                .points
                .iter()
                .filter(|p| p.value > from && p.value < to)
                .cloned(),
        );
        if to > from {
            out.push(derived_at(&derived, to));
        }
        rest = &rest[run..];
    }
    Ok(MaterialsSpec { points: out })
}

/// The point at `value` of a derived map (inline materials, values strictly increasing, at least one point): K and S
/// interpolated linearly between its neighbours, as the renderers interpolate a material map, and the end
/// materials beyond its ends.
fn derived_at(map: &MaterialsSpec, value: f32) -> MaterialPoint {
    let upper = map.points.partition_point(|p| p.value <= value);
    let material = match (
        upper.checked_sub(1).and_then(|i| map.points.get(i)),
        map.points.get(upper),
    ) {
        (Some(lo), Some(hi)) => match (&lo.material, &hi.material) {
            (MaterialRef::Inline(a), MaterialRef::Inline(b)) if hi.value > lo.value => {
                let t = f64::from(value - lo.value) / f64::from(hi.value - lo.value);
                let mix = |x: &[f32], y: &[f32]| -> Vec<f32> {
                    x.iter()
                        .zip(y)
                        .map(|(&x, &y)| (f64::from(x) + t * (f64::from(y) - f64::from(x))) as f32)
                        .collect()
                };
                MaterialRef::Inline(InlineMaterial {
                    k: mix(&a.k, &b.k),
                    s: mix(&a.s, &b.s),
                    ior: IorSpec::Constant(1.0),
                })
            }
            _ => lo.material.clone(),
        },
        (Some(only), None) | (None, Some(only)) => only.material.clone(),
        // An empty map: nothing to derive from, and the material map check reports the unresolved point.
        (None, None) => MaterialRef::FromTransferFunction,
    };
    MaterialPoint { value, material }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::request::TfPoint;

    fn tf(points: &[(f32, [f32; 3], f32)]) -> TransferFunctionSpec {
        TransferFunctionSpec {
            points: points
                .iter()
                .map(|&(value, rgb, alpha)| TfPoint { value, rgb, alpha })
                .collect(),
        }
    }

    #[test]
    fn derives_inline_materials_on_the_requests_bands() {
        let spec = tf(&[
            (0.0, [0.0; 3], 0.0),
            (100.0, [0.9, 0.5, 0.4], 0.1),
            (200.0, [2.0, 1.0, 1.0], 1.0),
        ]);
        for bands in [1, 8, 31, 64] {
            let m = materials_from_transfer_function(&spec, "transfer_function", bands, 0.7).unwrap();
            m.validate("materials", bands).unwrap();
            assert!(m.points.len() > 3);
            assert!(m.points.windows(2).all(|w| w[0].value < w[1].value));
            let MaterialRef::Inline(first) = &m.points[0].material else {
                panic!("inline expected")
            };
            assert!(first.k.iter().chain(&first.s).all(|&v| v == 0.0));
        }
    }

    fn point(value: f32, material: MaterialRef) -> MaterialPoint {
        MaterialPoint { value, material }
    }

    #[test]
    fn points_without_a_material_take_the_derived_ones() {
        let spec = tf(&[
            (0.0, [0.0; 3], 0.0),
            (100.0, [0.9, 0.5, 0.4], 0.1),
            (200.0, [0.2, 0.3, 1.0], 0.6),
        ]);
        let derived = materials_from_transfer_function(&spec, "transfer_function", 8, 0.7).unwrap();
        let open = MaterialRef::FromTransferFunction;

        // Only points without a material, at the transfer function's points: the derived map itself.
        let all_open = MaterialsSpec {
            points: [0.0, 100.0, 200.0].map(|v| point(v, open.clone())).to_vec(),
        };
        let filled = fill_from_transfer_function(&all_open, &spec, "transfer_function", 8, 0.7).unwrap();
        assert_eq!(filled, derived);

        // A library material keeps its name; the run of open points after it is the derived map over the run.
        let mixed = MaterialsSpec {
            points: vec![
                point(0.0, MaterialRef::Library("air".into())),
                point(100.0, open.clone()),
                point(200.0, open.clone()),
            ],
        };
        let filled = fill_from_transfer_function(&mixed, &spec, "transfer_function", 8, 0.7).unwrap();
        assert_eq!(filled.points[0], mixed.points[0]);
        let from_100: Vec<&MaterialPoint> = derived.points.iter().filter(|p| p.value >= 100.0).collect();
        assert_eq!(filled.points.len(), 1 + from_100.len());
        assert!(filled.points[1..].iter().zip(&from_100).all(|(a, b)| a == *b));
        filled.validate("materials", 8).unwrap();

        // An open point between two derived points is interpolated, as the renderers interpolate a map; beyond the
        // ends it takes the end materials.
        let one = |v: f32| MaterialsSpec {
            points: vec![point(v, open.clone())],
        };
        let at = |v: f32| fill_from_transfer_function(&one(v), &spec, "transfer_function", 8, 0.7).unwrap();
        let (lo, hi) = derived
            .points
            .windows(2)
            .find(|w| w[0].value < 160.0 && w[1].value > 160.0)
            .map(|w| (w[0].clone(), w[1].clone()))
            .unwrap();
        let (MaterialRef::Inline(a), MaterialRef::Inline(b), MaterialRef::Inline(m)) =
            (&lo.material, &hi.material, &at(160.0).points[0].material)
        else {
            panic!("inline expected")
        };
        let t = (160.0 - lo.value) / (hi.value - lo.value);
        for band in 0..8 {
            assert!((m.k[band] - (a.k[band] + t * (b.k[band] - a.k[band]))).abs() < 1e-5);
            assert!((m.s[band] - (a.s[band] + t * (b.s[band] - a.s[band]))).abs() < 1e-5);
        }
        assert_eq!(at(-50.0).points[0].material, derived.points[0].material);
        assert_eq!(
            at(900.0).points[0].material,
            derived.points[derived.points.len() - 1].material
        );

        // Nothing to fill: unchanged, and no derivation (so no error from a transfer function that cannot make one).
        let named = MaterialsSpec {
            points: vec![point(0.0, MaterialRef::Library("bone".into()))],
        };
        let dup = tf(&[(1.0, [0.5; 3], 0.5), (1.0, [0.5; 3], 0.5)]);
        assert_eq!(
            fill_from_transfer_function(&named, &dup, "transfer_function", 8, 0.7).unwrap(),
            named
        );
        let e = fill_from_transfer_function(&one(1.0), &dup, "transfer_function", 8, 0.7).unwrap_err();
        assert_eq!(e.field(), "transfer_function");
    }

    #[test]
    fn errors_name_the_transfer_function_and_bands() {
        // Unsorted input is sorted first; equal values cannot make a derived map.
        let dup = tf(&[(1.0, [0.5; 3], 0.5), (1.0, [0.5; 3], 0.5)]);
        let e = materials_from_transfer_function(&dup, "transfer_function", 8, 1.0).unwrap_err();
        assert_eq!(e.field(), "transfer_function");
        let ok = tf(&[(1.0, [0.5; 3], 0.5)]);
        let e = materials_from_transfer_function(&ok, "transfer_function", 0, 1.0).unwrap_err();
        assert_eq!(e.field(), "bands");
        let e = materials_from_transfer_function(&ok, "preset", 8, 0.0).unwrap_err();
        assert_eq!(e.field(), "preset");
    }
}
