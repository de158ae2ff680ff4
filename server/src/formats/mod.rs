//! Volume file readers: raw, NRRD, NIfTI-1 and DICOM CT/MR series ([`dicom`], with dicom-rs). Nothing here knows
//! about HTTP or the dataset store; the upload route calls [`read`], the data directory [`datadir::DataDir::read`],
//! and the service turns a [`VolumeFile`] into a dataset.
//!
//! Every reader checks the header's dims against [`ReadLimits`] before it allocates anything for the voxels, reads
//! compressed data through a `take()` bounded by the byte count the header implies (a gzip bomb stops there), and
//! insists that the data holds exactly that many bytes. DICOM files are walked once to check every declared element
//! length against the file before dicom-object parses them (it allocates values by their declared length).
//!
//! Orientation ([`orientation`]): where a file says where its index axes point in patient space (NRRD `space
//! directions` with an anatomical `space`, NIfTI sform or else qform, DICOM `ImageOrientationPatient` with slices
//! sorted by position), the voxels, dims and spacing are reordered so that x, y, z of the volume run along +x, +y, +z
//! of RAS+ (+x towards the patient's right, +y anterior, +z superior), the NIfTI/MNI world frame; DICOM's LPS+ and
//! NRRD's LPS/LAS are converted first. Only axis permutations and flips are applied: each index axis goes to the
//! nearest world axis, so oblique acquisitions are approximated (up to the angle recorded in
//! [`VolumeFile::orientation`]), and shears and origins are ignored. Files without usable orientation (raw data,
//! NRRD without an anatomical `space`, NIfTI with both codes 0, DICOM ordered by `InstanceNumber` or multi-frame,
//! degenerate matrices) stay in file index order (x fastest). Identity orientation does not copy the voxels; any
//! other builds one output buffer of the same size in one pass.

pub mod datadir;
pub mod dicom;
pub mod nifti;
pub mod nrrd;
pub mod orientation;
pub mod raw;

#[cfg(test)]
mod dicom_tests;
#[cfg(test)]
mod tests;

use orientation::Orientation;
use raw::{decode_raw, quantize, DecodeError, Endian, SourceDtype};
use spectravol_shared::volume::VoxelData;
use std::io::Read;

/// Bounds on what a reader may allocate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReadLimits {
    /// Largest voxel payload in bytes, as stored in the file (after decompression).
    pub max_bytes: u64,
    /// Largest voxel count.
    pub max_voxels: u64,
    /// Largest size along one axis.
    pub max_dim: u32,
}

impl Default for ReadLimits {
    fn default() -> Self {
        ReadLimits {
            max_bytes: 1 << 30,
            max_voxels: 1 << 29,
            max_dim: 2048,
        }
    }
}

/// A volume as read from a file: voxels already mapped to the stored u8/u16 scale, `value_range` in data units.
#[derive(Debug, Clone, PartialEq)]
pub struct VolumeFile {
    pub dims: [u32; 3],
    /// mm.
    pub spacing: [f32; 3],
    /// Element type in the file.
    pub dtype: SourceDtype,
    /// Data units of stored 0 and the stored maximum (see `DatasetMeta::value_range`).
    pub value_range: [f64; 2],
    pub units: Option<String>,
    /// What was done about the file's orientation; `dims`, `spacing` and `voxels` are already in this order.
    pub orientation: Orientation,
    pub voxels: VoxelData,
}

impl VolumeFile {
    /// Reorders dims, spacing and voxels by `orientation` and records it.
    pub(crate) fn oriented(self, format: &'static str, orientation: Orientation) -> Result<VolumeFile, FormatError> {
        let (voxels, dims, spacing) = orientation
            .apply(self.voxels, self.dims, self.spacing)
            .ok_or_else(|| FormatError::header(format, "dims", "do not match the voxel count"))?;
        Ok(VolumeFile {
            dims,
            spacing,
            voxels,
            orientation,
            ..self
        })
    }
}

/// The file formats a dataset can come in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    Raw,
    Nrrd,
    Nifti,
    /// One DICOM file (a slice or multi-frame), or in an upload also a tar of a series' files.
    Dicom,
}

impl Format {
    /// The format a file name's extension implies; raw files have none (they need dims from elsewhere).
    pub fn from_file_name(name: &str) -> Option<Format> {
        let lower = name.to_ascii_lowercase();
        if lower.ends_with(".nrrd") || lower.ends_with(".nhdr") {
            Some(Format::Nrrd)
        } else if lower.ends_with(".nii") || lower.ends_with(".nii.gz") {
            Some(Format::Nifti)
        } else {
            None
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FormatError {
    #[error("{format}: header field `{key}`: {message}")]
    Header {
        format: &'static str,
        key: String,
        message: String,
    },
    #[error("{format}: the file ends inside the header")]
    TruncatedHeader { format: &'static str },
    #[error("{format}: the header needs {expected} bytes of voxel data, the file has {actual}")]
    Length {
        format: &'static str,
        expected: u64,
        actual: u64,
    },
    #[error("{format}: the voxel data is longer than the {expected} bytes the header gives")]
    TrailingData { format: &'static str, expected: u64 },
    #[error("{format}: {message}")]
    Limit { format: &'static str, message: String },
    #[error("{format}: gzip data is corrupt: {message}")]
    Gzip { format: &'static str, message: String },
    #[error("{format}: voxel {index} is NaN or infinite")]
    NonFinite { format: &'static str, index: usize },
    #[error("{format}: unsupported {what}")]
    Unsupported { format: &'static str, what: String },
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error("`{0}` is outside the data directory")]
    OutsideDataDir(String),
    /// An error in one file of a multi-file dataset (a DICOM series).
    #[error("{name}: {error}")]
    Member { name: String, error: Box<FormatError> },
}

impl FormatError {
    pub(crate) fn header(format: &'static str, key: &str, message: impl Into<String>) -> Self {
        FormatError::Header {
            format,
            key: key.to_string(),
            message: message.into(),
        }
    }

    /// The error itself, out of any [`FormatError::Member`] wrapping.
    pub fn root(&self) -> &FormatError {
        match self {
            FormatError::Member { error, .. } => error.root(),
            other => other,
        }
    }
}

/// Parameters a raw file does not carry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawParams {
    pub dims: [u32; 3],
    pub spacing: [f32; 3],
    pub dtype: SourceDtype,
    pub endian: Endian,
}

/// Reads raw voxels (x fastest), exactly dims x dtype size bytes.
pub fn read_raw(bytes: Vec<u8>, p: RawParams, limits: &ReadLimits) -> Result<VolumeFile, FormatError> {
    const F: &str = "raw";
    let (voxels, _) = check_dims(F, p.dims.map(u64::from), p.dtype, limits)?;
    if let Some(i) = p.spacing.iter().position(|s| !(s.is_finite() && *s > 0.0)) {
        return Err(FormatError::header(
            F,
            "spacing",
            format!("axis {i} must be finite and > 0"),
        ));
    }
    let (voxels, value_range) = decode(F, bytes, p.dtype, p.endian, voxels, 1.0, 0.0)?;
    Ok(VolumeFile {
        dims: p.dims,
        spacing: p.spacing,
        dtype: p.dtype,
        value_range,
        units: None,
        orientation: Orientation::FileOrder,
        voxels,
    })
}

/// Checks dims against the limits before anything is allocated; returns (voxels, bytes).
pub(crate) fn check_dims(
    format: &'static str,
    dims: [u64; 3],
    dtype: SourceDtype,
    limits: &ReadLimits,
) -> Result<(u64, u64), FormatError> {
    if let Some(i) = dims.iter().position(|d| *d == 0 || *d > u64::from(limits.max_dim)) {
        return Err(FormatError::Limit {
            format,
            message: format!("size {} of axis {i} is outside 1..={}", dims[i], limits.max_dim),
        });
    }
    // Each factor is at most max_dim (u32), so the product of three fits u128 and the check cannot overflow.
    let voxels = dims.iter().map(|d| u128::from(*d)).product::<u128>();
    let bytes = voxels * u128::from(dtype.size());
    if voxels > u128::from(limits.max_voxels) {
        return Err(FormatError::Limit {
            format,
            message: format!("{voxels} voxels exceed the limit of {}", limits.max_voxels),
        });
    }
    if bytes > u128::from(limits.max_bytes) {
        return Err(FormatError::Limit {
            format,
            message: format!("{bytes} bytes of voxels exceed the limit of {}", limits.max_bytes),
        });
    }
    Ok((voxels as u64, bytes as u64))
}

/// Decodes exactly `voxels` elements; identity-scaled u8/u16/i16 keep their full-scale ranges, everything else is
/// mapped linearly into u16 between its min and max (in data units after `slope`/`intercept`).
pub(crate) fn decode(
    format: &'static str,
    bytes: Vec<u8>,
    dtype: SourceDtype,
    endian: Endian,
    voxels: u64,
    slope: f64,
    intercept: f64,
) -> Result<(VoxelData, [f64; 2]), FormatError> {
    let map = |e: DecodeError| match e {
        DecodeError::Length { expected, actual } => FormatError::Length {
            format,
            expected,
            actual,
        },
        DecodeError::NonFinite { index } => FormatError::NonFinite { format, index },
    };
    let expected = voxels.saturating_mul(dtype.size());
    if bytes.len() as u64 != expected {
        return Err(FormatError::Length {
            format,
            expected,
            actual: bytes.len() as u64,
        });
    }
    let identity = slope == 1.0 && intercept == 0.0;
    if identity && matches!(dtype, SourceDtype::U8 | SourceDtype::U16 | SourceDtype::I16) {
        decode_raw(bytes, dtype, endian, voxels).map_err(map)
    } else {
        quantize(&bytes, dtype, endian, slope, intercept).map_err(map)
    }
}

/// Reads exactly `len` bytes from `r` (e.g. a gzip decoder), never buffering more than that: a stream that is
/// longer or shorter than the header says is an error.
pub(crate) fn read_exact_bounded(format: &'static str, r: &mut impl Read, len: u64) -> Result<Vec<u8>, FormatError> {
    let io = |e: std::io::Error| FormatError::Gzip {
        format,
        message: e.to_string(),
    };
    // Grow with the data rather than trusting the header for the initial allocation.
    let mut buf = Vec::with_capacity(len.min(16 << 20) as usize);
    r.by_ref().take(len).read_to_end(&mut buf).map_err(io)?;
    if (buf.len() as u64) < len {
        return Err(FormatError::Length {
            format,
            expected: len,
            actual: buf.len() as u64,
        });
    }
    let mut extra = [0u8; 1];
    if r.read(&mut extra).map_err(io)? > 0 {
        return Err(FormatError::TrailingData { format, expected: len });
    }
    Ok(buf)
}

/// Reads a file of the given format from memory. Detached NRRD headers need a data directory (see
/// [`datadir::DataDir::read`]); here they are refused.
pub fn read(
    format: Format,
    bytes: Vec<u8>,
    raw: Option<RawParams>,
    limits: &ReadLimits,
) -> Result<VolumeFile, FormatError> {
    match format {
        Format::Raw => {
            let p = raw.ok_or_else(|| FormatError::header("raw", "dims", "raw data needs dims and dtype"))?;
            read_raw(bytes, p, limits)
        }
        Format::Nrrd => nrrd::read_nrrd(&bytes, limits, None),
        Format::Nifti => nifti::read_nifti(&bytes, limits),
        Format::Dicom => dicom::read_dicom(bytes, limits),
    }
}
