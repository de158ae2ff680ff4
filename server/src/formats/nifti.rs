//! NIfTI-1 single files (`.nii`, and `.nii.gz` read through a bounded gzip stream), either byte order.
//!
//! Spacing comes from `pixdim[1..=3]` in the units `xyzt_units` names (converted to mm). `scl_slope`/`scl_inter`
//! are applied, so the value range is in the scaled units. Of 4-D (time series) files only the first volume is
//! read.
//!
//! Orientation (see [`super::orientation`]): the sform (`srow_x/y/z`, method 3 of nifti1.h) when `sform_code` > 0,
//! else the qform (quaternion `quatern_b/c/d` with `qfac` = `pixdim[0]`, -1 reversing the third axis; method 2)
//! when `qform_code` > 0, gives the index-to-world directions in NIfTI's RAS+ world; the voxels are reordered to
//! the nearest axis-aligned RAS+ frame. With both codes 0 (method 1, the ANALYZE convention) or a degenerate matrix
//! the voxels stay in file order. Spacing is `pixdim[1..=3]` in either case (permuted with the axes), not the sform's
//! column lengths; the offsets (`qoffset`, the sform's fourth column) are not used.

use super::orientation::{nifti_quaternion_columns, Orientation, PatientFrame};
use super::{check_dims, decode, read_exact_bounded, FormatError, ReadLimits, VolumeFile};
use crate::formats::raw::{Endian, SourceDtype};
use flate2::read::GzDecoder;
use std::io::Read;

const F: &str = "nifti";
const HEADER: usize = 348;
/// Largest `vox_offset` accepted (header extensions are usually a few kilobytes).
const MAX_VOX_OFFSET: u64 = 16 << 20;

/// Reads a `.nii` or `.nii.gz` (detected by the gzip magic) from memory.
pub fn read_nifti(bytes: &[u8], limits: &ReadLimits) -> Result<VolumeFile, FormatError> {
    if bytes.starts_with(&[0x1f, 0x8b]) {
        read_from(&mut GzDecoder::new(bytes), limits)
    } else {
        read_from(&mut &bytes[..], limits)
    }
}

fn gz_err(e: std::io::Error) -> FormatError {
    if e.kind() == std::io::ErrorKind::UnexpectedEof {
        FormatError::TruncatedHeader { format: F }
    } else {
        FormatError::Gzip {
            format: F,
            message: e.to_string(),
        }
    }
}

fn read_from(r: &mut impl Read, limits: &ReadLimits) -> Result<VolumeFile, FormatError> {
    let mut h = [0u8; HEADER];
    r.read_exact(&mut h).map_err(gz_err)?;
    let endian = match (
        i32::from_le_bytes([h[0], h[1], h[2], h[3]]),
        i32::from_be_bytes([h[0], h[1], h[2], h[3]]),
    ) {
        (348, _) => Endian::Little,
        (_, 348) => Endian::Big,
        (v, _) => {
            if h.starts_with(&540i32.to_le_bytes()) || h.starts_with(&540i32.to_be_bytes()) {
                return Err(FormatError::Unsupported {
                    format: F,
                    what: "NIfTI-2 header (NIfTI-1 is read)".into(),
                });
            }
            return Err(FormatError::header(F, "sizeof_hdr", format!("must be 348, got {v}")));
        }
    };
    let i16_at = |o: usize| {
        let a = [h[o], h[o + 1]];
        match endian {
            Endian::Little => i16::from_le_bytes(a),
            Endian::Big => i16::from_be_bytes(a),
        }
    };
    let f32_at = |o: usize| {
        let a = [h[o], h[o + 1], h[o + 2], h[o + 3]];
        match endian {
            Endian::Little => f32::from_le_bytes(a),
            Endian::Big => f32::from_be_bytes(a),
        }
    };
    match &h[344..348] {
        b"n+1\0" => {}
        b"ni1\0" => {
            return Err(FormatError::Unsupported {
                format: F,
                what: "header/image pair (.hdr/.img); convert to a single .nii".into(),
            })
        }
        m => return Err(FormatError::header(F, "magic", format!("must be `n+1`, got {m:?}"))),
    }
    let dim: [i16; 8] = std::array::from_fn(|i| i16_at(40 + 2 * i));
    if !(1..=7).contains(&dim[0]) {
        return Err(FormatError::header(
            F,
            "dim[0]",
            format!("must be 1..=7, got {}", dim[0]),
        ));
    }
    let rank = dim[0] as usize;
    let size = |i: usize| -> Result<u64, FormatError> {
        if i > rank {
            return Ok(1);
        }
        u64::try_from(dim[i])
            .ok()
            .filter(|d| *d > 0)
            .ok_or_else(|| FormatError::header(F, &format!("dim[{i}]"), format!("must be > 0, got {}", dim[i])))
    };
    let dims = [size(1)?, size(2)?, size(3)?];
    for i in 4..=rank {
        size(i)?; // validated; only the first 3-D volume is read
    }
    let datatype = i16_at(70);
    let dtype = match datatype {
        2 => SourceDtype::U8,
        4 => SourceDtype::I16,
        8 => SourceDtype::I32,
        16 => SourceDtype::F32,
        64 => SourceDtype::F64,
        256 => SourceDtype::I8,
        512 => SourceDtype::U16,
        768 => SourceDtype::U32,
        other => {
            return Err(FormatError::Unsupported {
                format: F,
                what: format!("datatype {other} (u8, i8, i16, u16, i32, u32, f32, f64 are read)"),
            })
        }
    };
    let bitpix = i16_at(72);
    if i64::from(bitpix) != dtype.size() as i64 * 8 {
        return Err(FormatError::header(
            F,
            "bitpix",
            format!("{bitpix} does not match datatype {datatype}"),
        ));
    }
    let (voxels, nbytes) = check_dims(F, dims, dtype, limits)?;

    // xyzt_units bits 0..2: 1 metre, 2 mm, 3 micron; 0 (unknown) is taken as mm.
    let unit_mm = match h[123] & 0x07 {
        1 => 1000.0,
        3 => 0.001,
        _ => 1.0,
    };
    let spacing: [f32; 3] = std::array::from_fn(|i| {
        let p = f64::from(f32_at(76 + 4 * (i + 1))).abs() * unit_mm;
        if p.is_finite() && p > 0.0 && p <= 1e6 {
            p as f32
        } else {
            1.0
        }
    });

    let vox_offset = f32_at(108);
    if !(vox_offset.is_finite() && vox_offset >= HEADER as f32 && f64::from(vox_offset) <= MAX_VOX_OFFSET as f64) {
        return Err(FormatError::header(
            F,
            "vox_offset",
            format!("must be in 348..={MAX_VOX_OFFSET}, got {vox_offset}"),
        ));
    }
    let skip = vox_offset as u64 - HEADER as u64;
    let skipped = std::io::copy(&mut r.take(skip), &mut std::io::sink()).map_err(gz_err)?;
    if skipped < skip {
        return Err(FormatError::Length {
            format: F,
            expected: nbytes,
            actual: 0,
        });
    }
    // A 4-D file has more volumes after the first: read just the first and ignore the rest.
    let rest_volumes = rank > 3;
    let raw = if rest_volumes {
        let mut buf = Vec::with_capacity(nbytes.min(16 << 20) as usize);
        r.take(nbytes).read_to_end(&mut buf).map_err(gz_err)?;
        buf
    } else {
        read_exact_bounded(F, r, nbytes)?
    };

    // scl_slope 0 means "no scaling" in the standard; non-finite values are treated the same.
    let slope = f64::from(f32_at(112));
    let inter = f64::from(f32_at(116));
    let (slope, inter) = if slope.is_finite() && slope != 0.0 {
        (slope, if inter.is_finite() { inter } else { 0.0 })
    } else {
        (1.0, 0.0)
    };
    let (voxels, value_range) = decode(F, raw, dtype, endian, voxels, slope, inter)?;
    let orientation = match orientation_columns(i16_at(252), i16_at(254), &|o| f64::from(f32_at(o))) {
        Some(columns) => Orientation::from_frame(PatientFrame::Ras, columns),
        None => Orientation::FileOrder,
    };
    VolumeFile {
        dims: dims.map(|d| d as u32),
        spacing,
        dtype,
        value_range,
        units: None,
        orientation: Orientation::FileOrder,
        voxels,
    }
    .oriented(F, orientation)
}

/// Index-to-world direction columns from the sform (preferred) or the qform; `None` when both codes are 0 or the
/// chosen one is not finite. `f` reads the header's f32 at a byte offset.
fn orientation_columns(qform_code: i16, sform_code: i16, f: &dyn Fn(usize) -> f64) -> Option<[[f64; 3]; 3]> {
    if sform_code > 0 {
        // srow_x at 280, srow_y at 296, srow_z at 312: world x = srow_x[0] i + srow_x[1] j + srow_x[2] k + srow_x[3].
        Some(std::array::from_fn(|col| {
            std::array::from_fn(|row| f(280 + 16 * row + 4 * col))
        }))
    } else if qform_code > 0 {
        nifti_quaternion_columns(f(256), f(260), f(264), f(76))
    } else {
        None
    }
}

/// The orientation part of a header for [`write_nifti_oriented`] (tests and tools).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum NiftiTransform {
    /// qform_code = sform_code = 0.
    None,
    /// sform_code 2 (aligned) with these rows (srow_x, srow_y, srow_z).
    Sform([[f32; 4]; 3]),
    /// qform_code 1 (scanner) with quaternion (b, c, d) and qfac (`pixdim[0]`).
    Qform([f32; 3], f32),
}

/// Writes a little-endian single-file NIfTI-1 (tests and tools).
#[allow(clippy::too_many_arguments)]
pub fn write_nifti(
    dims: [u16; 3],
    pixdim: [f32; 3],
    datatype: i16,
    bitpix: i16,
    slope: f32,
    inter: f32,
    data: &[u8],
) -> Vec<u8> {
    write_nifti_oriented(dims, pixdim, datatype, bitpix, slope, inter, NiftiTransform::None, data)
}

/// [`write_nifti`] with an sform or qform.
#[allow(clippy::too_many_arguments)]
pub fn write_nifti_oriented(
    dims: [u16; 3],
    pixdim: [f32; 3],
    datatype: i16,
    bitpix: i16,
    slope: f32,
    inter: f32,
    transform: NiftiTransform,
    data: &[u8],
) -> Vec<u8> {
    let mut h = vec![0u8; 352];
    h[0..4].copy_from_slice(&348i32.to_le_bytes());
    let dim: [i16; 8] = [3, dims[0] as i16, dims[1] as i16, dims[2] as i16, 1, 1, 1, 1];
    for (i, d) in dim.iter().enumerate() {
        h[40 + 2 * i..42 + 2 * i].copy_from_slice(&d.to_le_bytes());
    }
    h[70..72].copy_from_slice(&datatype.to_le_bytes());
    h[72..74].copy_from_slice(&bitpix.to_le_bytes());
    let pd = [1.0, pixdim[0], pixdim[1], pixdim[2], 1.0, 1.0, 1.0, 1.0f32];
    for (i, p) in pd.iter().enumerate() {
        h[76 + 4 * i..80 + 4 * i].copy_from_slice(&p.to_le_bytes());
    }
    h[108..112].copy_from_slice(&352f32.to_le_bytes());
    h[112..116].copy_from_slice(&slope.to_le_bytes());
    h[116..120].copy_from_slice(&inter.to_le_bytes());
    h[123] = 2; // mm
    match transform {
        NiftiTransform::None => {}
        NiftiTransform::Sform(rows) => {
            h[254..256].copy_from_slice(&2i16.to_le_bytes());
            for (r, row) in rows.iter().enumerate() {
                for (c, v) in row.iter().enumerate() {
                    h[280 + 16 * r + 4 * c..284 + 16 * r + 4 * c].copy_from_slice(&v.to_le_bytes());
                }
            }
        }
        NiftiTransform::Qform(q, qfac) => {
            h[252..254].copy_from_slice(&1i16.to_le_bytes());
            for (i, v) in q.iter().enumerate() {
                h[256 + 4 * i..260 + 4 * i].copy_from_slice(&v.to_le_bytes());
            }
            h[76..80].copy_from_slice(&qfac.to_le_bytes());
        }
    }
    h[344..348].copy_from_slice(b"n+1\0");
    h.extend_from_slice(data);
    h
}
