//! Raw voxel bytes: the element types and byte orders files and uploads come in, and their decoding to the stored
//! u8/u16 scale with the value range in data units. Every reader ends here; so do raw uploads.

use serde::{Deserialize, Serialize};
use spectravol_shared::volume::VoxelData;
use std::fmt;

/// Element type of the data as supplied (upload query `dtype=`, a file header, or a generator). Raw uploads take
/// the first four; the others come from NRRD, NIfTI and DICOM files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceDtype {
    U8,
    U16,
    I16,
    F32,
    I8,
    I32,
    U32,
    F64,
}

impl SourceDtype {
    pub fn size(self) -> u64 {
        match self {
            SourceDtype::U8 | SourceDtype::I8 => 1,
            SourceDtype::U16 | SourceDtype::I16 => 2,
            SourceDtype::F32 | SourceDtype::I32 | SourceDtype::U32 => 4,
            SourceDtype::F64 => 8,
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "u8" => Some(SourceDtype::U8),
            "u16" => Some(SourceDtype::U16),
            "i16" => Some(SourceDtype::I16),
            "f32" => Some(SourceDtype::F32),
            _ => None,
        }
    }

    /// Bytes per stored voxel.
    pub fn storage_size(self) -> u64 {
        match self.storage() {
            StorageType::U8 => 1,
            StorageType::U16 => 2,
        }
    }

    /// How the data is stored: u8 stays u8, everything else becomes u16.
    pub fn storage(self) -> StorageType {
        match self {
            SourceDtype::U8 => StorageType::U8,
            _ => StorageType::U16,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StorageType {
    U8,
    U16,
}

impl StorageType {
    pub fn max_stored(self) -> u32 {
        match self {
            StorageType::U8 => u8::MAX as u32,
            StorageType::U16 => u16::MAX as u32,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Endian {
    Little,
    Big,
}

impl StorageType {
    /// How `voxels` are stored.
    pub fn of(voxels: &VoxelData) -> StorageType {
        match voxels {
            VoxelData::U8(_) => StorageType::U8,
            VoxelData::U16(_) => StorageType::U16,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum DecodeError {
    /// Byte count is not `voxels x dtype size`.
    Length { expected: u64, actual: u64 },
    /// A NaN or infinite f32 at this voxel index.
    NonFinite { index: usize },
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DecodeError::Length { expected, actual } => write!(f, "expected {expected} bytes, got {actual}"),
            DecodeError::NonFinite { index } => write!(f, "voxel {index} is NaN or infinite"),
        }
    }
}

/// Decodes raw voxel bytes to stored voxels and the value range in data units:
/// u8 and u16 are kept (ranges [0, 255] and [0, 65535]); i16 is offset by 32768 into u16 (range
/// [-32768, 32767]); f32 is scaled linearly into u16 between the data's min and max (NaN/inf rejected).
pub fn decode_raw(
    bytes: Vec<u8>,
    dtype: SourceDtype,
    endian: Endian,
    voxels: u64,
) -> Result<(VoxelData, [f64; 2]), DecodeError> {
    let expected = voxels.saturating_mul(dtype.size());
    if bytes.len() as u64 != expected {
        return Err(DecodeError::Length {
            expected,
            actual: bytes.len() as u64,
        });
    }
    Ok(match dtype {
        SourceDtype::U8 => (VoxelData::U8(bytes), [0.0, 255.0]),
        SourceDtype::U16 => (
            VoxelData::U16(bytes.chunks_exact(2).map(|b| read_u16(b, endian)).collect()),
            [0.0, 65535.0],
        ),
        SourceDtype::I16 => {
            // Two's complement i16 + 32768 is the same bit pattern with the top bit flipped.
            let v = bytes.chunks_exact(2).map(|b| read_u16(b, endian) ^ 0x8000).collect();
            (VoxelData::U16(v), [-32768.0, 32767.0])
        }
        other => quantize(&bytes, other, endian, 1.0, 0.0)?,
    })
}

fn read_u16(b: &[u8], endian: Endian) -> u16 {
    let a = [b[0], b[1]];
    match endian {
        Endian::Little => u16::from_le_bytes(a),
        Endian::Big => u16::from_be_bytes(a),
    }
}

/// Element `i` of `bytes` as f64. `bytes` holds whole elements of `dtype` (checked by the callers).
fn sample(bytes: &[u8], dtype: SourceDtype, endian: Endian, i: usize) -> f64 {
    let n = dtype.size() as usize;
    let mut a = [0u8; 8];
    a[..n].copy_from_slice(&bytes[i * n..(i + 1) * n]);
    if endian == Endian::Big {
        a[..n].reverse();
    }
    match dtype {
        SourceDtype::U8 => f64::from(a[0]),
        SourceDtype::I8 => f64::from(a[0] as i8),
        SourceDtype::U16 => f64::from(u16::from_le_bytes([a[0], a[1]])),
        SourceDtype::I16 => f64::from(i16::from_le_bytes([a[0], a[1]])),
        SourceDtype::U32 => f64::from(u32::from_le_bytes([a[0], a[1], a[2], a[3]])),
        SourceDtype::I32 => f64::from(i32::from_le_bytes([a[0], a[1], a[2], a[3]])),
        SourceDtype::F32 => f64::from(f32::from_le_bytes([a[0], a[1], a[2], a[3]])),
        SourceDtype::F64 => f64::from_le_bytes(a),
    }
}

/// Maps `value = raw x slope + intercept` linearly into u16 between the data's min and max; the returned range is
/// that min and max in data units. Two passes over the bytes so no f64 copy of the volume is ever made.
pub fn quantize(
    bytes: &[u8],
    dtype: SourceDtype,
    endian: Endian,
    slope: f64,
    intercept: f64,
) -> Result<(VoxelData, [f64; 2]), DecodeError> {
    let count = bytes.len() / dtype.size() as usize;
    let value = |i: usize| sample(bytes, dtype, endian, i) * slope + intercept;
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for i in 0..count {
        let v = value(i);
        if !v.is_finite() {
            return Err(DecodeError::NonFinite { index: i });
        }
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if count == 0 {
        (lo, hi) = (0.0, 0.0);
    }
    let scale = if hi > lo { 65535.0 / (hi - lo) } else { 0.0 };
    let v = (0..count)
        .map(|i| ((value(i) - lo) * scale).round().clamp(0.0, 65535.0) as u16)
        .collect();
    Ok((VoxelData::U16(v), [lo, hi]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decode_dtypes() {
        let (v, r) = decode_raw(vec![1, 0, 0, 1], SourceDtype::U16, Endian::Little, 2).unwrap();
        assert_eq!((v, r), (VoxelData::U16(vec![1, 256]), [0.0, 65535.0]));
        let (v, _) = decode_raw(vec![1, 0, 0, 1], SourceDtype::U16, Endian::Big, 2).unwrap();
        assert_eq!(v, VoxelData::U16(vec![256, 1]));
        let raw: Vec<u8> = [-32768i16, -1, 0, 32767].iter().flat_map(|x| x.to_le_bytes()).collect();
        let (v, r) = decode_raw(raw, SourceDtype::I16, Endian::Little, 4).unwrap();
        assert_eq!(v, VoxelData::U16(vec![0, 32767, 32768, 65535]));
        assert_eq!(r, [-32768.0, 32767.0]);
        let raw: Vec<u8> = [-2.0f32, 0.0, 2.0].iter().flat_map(|x| x.to_be_bytes()).collect();
        let (v, r) = decode_raw(raw, SourceDtype::F32, Endian::Big, 3).unwrap();
        assert_eq!(v, VoxelData::U16(vec![0, 32768, 65535]));
        assert_eq!(r, [-2.0, 2.0]);
        let raw: Vec<u8> = [1.0f32, f32::NAN].iter().flat_map(|x| x.to_le_bytes()).collect();
        assert_eq!(
            decode_raw(raw, SourceDtype::F32, Endian::Little, 2),
            Err(DecodeError::NonFinite { index: 1 })
        );
        assert_eq!(
            decode_raw(vec![0; 3], SourceDtype::U16, Endian::Little, 2),
            Err(DecodeError::Length { expected: 4, actual: 3 })
        );
    }

    #[test]
    fn constant_f32_is_fine() {
        let raw: Vec<u8> = [5.0f32; 4].iter().flat_map(|x| x.to_le_bytes()).collect();
        let (v, r) = decode_raw(raw, SourceDtype::F32, Endian::Little, 4).unwrap();
        assert_eq!((v, r), (VoxelData::U16(vec![0; 4]), [5.0, 5.0]));
    }
}
