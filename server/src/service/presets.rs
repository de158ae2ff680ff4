//! Presets for datasets (`GET /api/v1/presets`, a request's `preset`, the default transfer function of uploads):
//! the shared crate's [`Preset`]s resolved against a dataset's metadata.

use spectravol_shared::transfer::presets::{DataKind, DataSummary, Histogram, Preset, PresetError as SharedError};
use spectravol_shared::transfer::RgbaTransferFunction;

use crate::service::datasets::DatasetMeta;
use crate::service::request::{MaterialPoint, MaterialRef, MaterialsSpec, TfPoint, TransferFunctionSpec};

/// Errors naming a preset. Become HTTP in the API layer (422 naming `preset`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PresetError {
    #[error("no preset `{0}` (see GET /api/v1/presets)")]
    Unknown(String),
    #[error("give `preset` or `transfer_function`, not both")]
    WithTransferFunction,
    #[error("preset `{name}` cannot be made for this dataset: {source}")]
    Build { name: &'static str, source: SharedError },
}

/// A preset resolved for one dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct ResolvedPreset {
    pub preset: Preset,
    pub transfer_function: TransferFunctionSpec,
    /// Library materials, for the presets that have them (the CT presets).
    pub materials: Option<MaterialsSpec>,
}

/// What kind of data `meta` holds (see [`DataKind::detect`]; datasets read from files carry an orientation).
pub fn data_kind(units: Option<&str>, data_range: [f64; 2], orientation: Option<&str>) -> DataKind {
    DataKind::detect(units, (data_range[0], data_range[1]), orientation.is_some())
}

/// The summary presets are made from: the histogram over the values present, the kind, the depth in unit steps.
pub fn summary(
    data_histogram: &[u64],
    data_range: [f64; 2],
    kind: DataKind,
    dims: [u32; 3],
    spacing: [f32; 3],
) -> Result<DataSummary, SharedError> {
    let min_spacing = spacing.iter().copied().fold(f32::INFINITY, f32::min);
    let largest = (0..3)
        .map(|i| f64::from(dims[i]) * f64::from(spacing[i]))
        .fold(0.0, f64::max);
    Ok(DataSummary {
        histogram: Histogram::new(data_histogram.to_vec(), data_range[0], data_range[1])?,
        kind,
        depth_steps: largest / f64::from(min_spacing),
    })
}

fn meta_summary(meta: &DatasetMeta) -> Result<DataSummary, SharedError> {
    summary(
        &meta.data_histogram,
        meta.data_range,
        meta.data_kind,
        meta.dims,
        meta.spacing,
    )
}

/// The request form of a shared transfer function.
pub fn tf_spec(tf: &RgbaTransferFunction) -> TransferFunctionSpec {
    TransferFunctionSpec {
        points: tf
            .points()
            .iter()
            .map(|p| TfPoint {
                value: p.value as f32,
                rgb: [p.rgb.r as f32, p.rgb.g as f32, p.rgb.b as f32],
                alpha: p.alpha as f32,
            })
            .collect(),
    }
}

/// `preset` for the dataset of `meta`.
pub fn resolve_preset(preset: Preset, meta: &DatasetMeta) -> Result<ResolvedPreset, PresetError> {
    let build = |source| PresetError::Build {
        name: preset.name(),
        source,
    };
    let data = meta_summary(meta).map_err(build)?;
    let tf = preset.transfer_function(&data).map_err(build)?;
    let materials = preset.material_points().map(|points| MaterialsSpec {
        points: points
            .into_iter()
            .map(|(value, name)| MaterialPoint {
                value: value as f32,
                material: MaterialRef::Library(name.to_string()),
            })
            .collect(),
    });
    Ok(ResolvedPreset {
        preset,
        transfer_function: tf_spec(&tf),
        materials,
    })
}

/// The preset named `name` for the dataset of `meta`.
pub fn resolve(name: &str, meta: &DatasetMeta) -> Result<ResolvedPreset, PresetError> {
    let preset = Preset::from_name(name).ok_or_else(|| PresetError::Unknown(name.to_string()))?;
    resolve_preset(preset, meta)
}
