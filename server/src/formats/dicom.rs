//! DICOM CT/MR series, read with dicom-rs (`dicom-object`): one file per slice, or one multi-frame file.
//!
//! Transfer syntaxes: implicit VR little endian, explicit VR little endian and explicit VR big endian. Compressed
//! (encapsulated) and deflated ones are refused as [`FormatError::Unsupported`]. Pixels: one sample per pixel
//! (MONOCHROME1/2, stored values as they are, MONOCHROME1 is not inverted), 8, 16 or 32 bits allocated, signed or
//! unsigned; bits above `BitsStored` are masked off (unsigned) or sign-extended (signed).
//!
//! Slices are sorted by `ImagePositionPatient` projected on the slice normal (the cross product of the two
//! `ImageOrientationPatient` directions); the slice spacing is the distance between neighbouring positions, which
//! must be uniform (within 1 % and 0.01 mm), and two slices at one position are refused. Without positions the
//! slices are sorted by `InstanceNumber` and spaced by `SpacingBetweenSlices` or `SliceThickness` (else 1 mm); the
//! same holds for the frames of a multi-frame file, whose frames are taken in stored order (per-frame positions in
//! functional groups are not read). In-plane spacing is `PixelSpacing` (row spacing is y, column spacing x). Every
//! slice must share Rows, Columns, bits, pixel representation, orientation, pixel spacing, series UID and rescale.
//!
//! Orientation (see [`super::orientation`]): as read, x runs along a row (the row direction of
//! `ImageOrientationPatient`), y down the columns (its column direction) and z in increasing position along the
//! normal, all in DICOM's LPS+ patient frame. When the slices were sorted by position, or the series is one
//! single-frame slice, these three directions are converted to RAS+ and the voxels reordered to the nearest
//! axis-aligned RAS+ frame (a standard axial series is thereby flipped in x and y). Without
//! `ImageOrientationPatient`, for slices ordered by `InstanceNumber` and for multi-frame files (whose frames' slice
//! direction is not known here) the voxels stay in file order. In-plane shifts between slices (gantry tilt) are
//! ignored.
//!
//! `RescaleSlope`/`RescaleIntercept` are applied, so CT keeps Hounsfield units: the units are `RescaleType` where
//! it is given (and not `US`, unspecified), else `HU` for CT with a rescale.
//!
//! Untrusted input: dicom-object allocates each element's value from its declared length before reading it, so
//! before it parses a file every declared length (file meta group and data set, walked with dicom-parser's lazy
//! token reader) is checked against the bytes left in the file. Dims are checked against [`ReadLimits`] before the
//! volume is assembled, and the number of files is at most `max_dim`.

use super::orientation::{Orientation, PatientFrame};
use super::{check_dims, decode, FormatError, ReadLimits, VolumeFile};
use crate::formats::raw::{Endian, SourceDtype};
use dicom_core::value::{PrimitiveValue, Value};
use dicom_core::Tag;
use dicom_dictionary_std::tags;
use dicom_encoding::transfer_syntax::{Endianness, TransferSyntax, TransferSyntaxIndex};
use dicom_object::{FileMetaTable, InMemDicomObject};
use dicom_parser::dataset::lazy_read::LazyDataSetReader;
use dicom_parser::dataset::LazyDataToken;
use dicom_parser::stateful::decode::StatefulDecode;
use dicom_transfer_syntax_registry::TransferSyntaxRegistry;
use std::io::Read;

const F: &str = "dicom";
/// (FFFE,E000), the item tag.
const ITEM: Tag = Tag(0xFFFE, 0xE000);

const IMPLICIT_VR_LE: &str = "1.2.840.10008.1.2";
const EXPLICIT_VR_LE: &str = "1.2.840.10008.1.2.1";
const EXPLICIT_VR_BE: &str = "1.2.840.10008.1.2.2";

/// Tar archives (uploads) may hold a few entries besides the slices: directories, READMEs, DICOMDIR.
const TAR_EXTRA_ENTRIES: usize = 64;
/// Headers, sequences and padding on top of the pixel data, summed over a series.
pub(crate) const SERIES_SLACK: u64 = 16 << 20;

/// Where the DICM magic is: after the 128-byte preamble, or at the start (no preamble).
fn magic_offset(bytes: &[u8]) -> Option<usize> {
    if bytes.len() >= 132 && &bytes[128..132] == b"DICM" {
        Some(128)
    } else if bytes.starts_with(b"DICM") {
        Some(0)
    } else {
        None
    }
}

/// Whether the bytes start like a DICOM file (the DICM magic, with or without the preamble).
pub fn looks_like_dicom(bytes: &[u8]) -> bool {
    magic_offset(bytes).is_some()
}

/// Whether the bytes are a POSIX/GNU tar archive (`ustar` magic of the first header).
pub fn looks_like_tar(bytes: &[u8]) -> bool {
    bytes.len() >= 512 && &bytes[257..262] == b"ustar"
}

fn tag_key(tag: Tag) -> String {
    format!("({:04X},{:04X})", tag.group(), tag.element())
}

/// Walks the file meta group (always explicit VR little endian) and checks each declared length.
fn check_meta_lengths(meta: &[u8]) -> Result<(), FormatError> {
    let mut pos = 0usize;
    while meta.len() - pos >= 8 {
        let h = &meta[pos..];
        let group = u16::from_le_bytes([h[0], h[1]]);
        if group != 0x0002 {
            break;
        }
        let element = u16::from_le_bytes([h[2], h[3]]);
        let key = tag_key(Tag(group, element));
        let (header, len) = match &h[4..6] {
            b"OB" | b"OW" | b"OF" | b"SQ" | b"UT" | b"UN" | b"UC" | b"UR" | b"OD" | b"OL" | b"OV" | b"SV" | b"UV" => {
                if h.len() < 12 {
                    return Err(FormatError::TruncatedHeader { format: F });
                }
                (12, u32::from_le_bytes([h[8], h[9], h[10], h[11]]))
            }
            _ => (8, u32::from(u16::from_le_bytes([h[6], h[7]]))),
        };
        if len == u32::MAX {
            return Err(FormatError::header(F, &key, "file meta elements need a defined length"));
        }
        let left = (meta.len() - pos - header) as u64;
        if u64::from(len) > left {
            return Err(FormatError::header(
                F,
                &key,
                format!("declares {len} bytes, the file has {left} left"),
            ));
        }
        pos += header + len as usize;
    }
    Ok(())
}

/// Walks the data set with dicom-parser's lazy reader (values are skipped, never allocated) and checks every
/// declared length against the bytes left, so that the full parse allocates at most what the file holds.
fn check_dataset_lengths(data: &[u8], ts: &TransferSyntax) -> Result<(), FormatError> {
    let total = data.len() as u64;
    let parse = |e: &dyn std::fmt::Display| FormatError::header(F, "data set", e.to_string());
    let mut reader = LazyDataSetReader::new_with_ts(std::io::Cursor::new(data), ts).map_err(|e| parse(&e))?;
    // Every token consumes at least 4 bytes, except the end tokens of defined-length items and sequences (one per
    // start token): this bounds the walk even if the reader misbehaves.
    let max_tokens = total / 2 + 64;
    let mut tokens = 0u64;
    while let Some(token) = reader.advance() {
        tokens += 1;
        if tokens > max_tokens {
            return Err(FormatError::header(
                F,
                "data set",
                "too many elements for the file size",
            ));
        }
        let token = token.map_err(|e| parse(&e))?;
        let (tag, len, position) = match &token {
            LazyDataToken::LazyValue { header, decoder } => (header.tag, header.len.get(), decoder.position()),
            LazyDataToken::LazyItemValue { len, decoder } => (ITEM, Some(*len), decoder.position()),
            LazyDataToken::SequenceStart { tag, len } => (*tag, len.get(), 0),
            LazyDataToken::ItemStart { len } => (ITEM, len.get(), 0),
            _ => continue,
        };
        if let Some(len) = len {
            let left = total.saturating_sub(position);
            if u64::from(len) > left {
                if tag == tags::PIXEL_DATA {
                    return Err(FormatError::Length {
                        format: F,
                        expected: u64::from(len),
                        actual: left,
                    });
                }
                return Err(FormatError::header(
                    F,
                    &tag_key(tag),
                    format!("declares {len} bytes, the file has {left} left"),
                ));
            }
        }
        token.skip().map_err(|e| parse(&e))?;
    }
    Ok(())
}

/// One file of a series: the attributes the volume needs and its pixel bytes (little endian after
/// [`Slice::normalise`]).
#[derive(Debug, Clone)]
struct Slice {
    rows: u32,
    cols: u32,
    frames: u32,
    bits_allocated: u32,
    signed: bool,
    pixel_spacing: Option<[f64; 2]>,
    position: Option<[f64; 3]>,
    orientation: Option<[f64; 6]>,
    instance: Option<i64>,
    between: Option<f64>,
    thickness: Option<f64>,
    /// (slope, intercept) when either is given.
    rescale: Option<(f64, f64)>,
    rescale_type: Option<String>,
    modality: Option<String>,
    series: Option<String>,
    pixels: Vec<u8>,
}

type Obj = InMemDicomObject;

fn present(obj: &Obj, tag: Tag) -> Option<&Value<InMemDicomObject>> {
    obj.get(tag).map(|e| e.value()).filter(|v| v.multiplicity() > 0)
}

fn get_str(obj: &Obj, tag: Tag) -> Option<String> {
    let v = present(obj, tag)?.to_str().ok()?;
    let s = v.trim_matches(|c: char| c.is_whitespace() || c == '\0');
    (!s.is_empty()).then(|| s.to_string())
}

fn get_uint(obj: &Obj, tag: Tag, key: &str) -> Result<Option<u32>, FormatError> {
    present(obj, tag)
        .map(|v| {
            v.to_int::<u32>()
                .map_err(|e| FormatError::header(F, key, format!("must be a non-negative integer: {e}")))
        })
        .transpose()
}

fn get_floats<const N: usize>(obj: &Obj, tag: Tag, key: &str) -> Result<Option<[f64; N]>, FormatError> {
    let Some(v) = present(obj, tag) else { return Ok(None) };
    let bad = |m: String| FormatError::header(F, key, m);
    let vals = v.to_multi_float64().map_err(|e| bad(format!("must be numbers: {e}")))?;
    let arr: [f64; N] = vals
        .as_slice()
        .try_into()
        .map_err(|_| bad(format!("needs {N} values, got {}", vals.len())))?;
    if arr.iter().any(|x| !x.is_finite() || x.abs() > 1e9) {
        return Err(bad("values must be finite".into()));
    }
    Ok(Some(arr))
}

fn get_float(obj: &Obj, tag: Tag, key: &str) -> Result<Option<f64>, FormatError> {
    Ok(get_floats::<1>(obj, tag, key)?.map(|[v]| v))
}

/// The first item of `seq` in the shared functional groups of an enhanced (multi-frame) object.
fn shared_group(obj: &Obj, seq: Tag) -> Option<&Obj> {
    let shared = obj
        .get(tags::SHARED_FUNCTIONAL_GROUPS_SEQUENCE)?
        .value()
        .items()?
        .first()?;
    shared.get(seq)?.value().items()?.first()
}

/// Parses one DICOM file (bounded: see the module docs).
fn read_slice(bytes: &[u8], limits: &ReadLimits) -> Result<Slice, FormatError> {
    let off = magic_offset(bytes).ok_or_else(|| FormatError::header(F, "DICM", "not a DICOM file (no DICM magic)"))?;
    check_meta_lengths(&bytes[off + 4..])?;
    let mut src = &bytes[off..];
    let meta =
        FileMetaTable::from_reader(&mut src).map_err(|e| FormatError::header(F, "file meta group", e.to_string()))?;
    let uid = meta.transfer_syntax().to_string();
    let ts = TransferSyntaxRegistry
        .get(&uid)
        .ok_or_else(|| FormatError::Unsupported {
            format: F,
            what: format!("transfer syntax `{uid}` (unknown)"),
        })?;
    if ![IMPLICIT_VR_LE, EXPLICIT_VR_LE, EXPLICIT_VR_BE].contains(&uid.as_str()) {
        return Err(FormatError::Unsupported {
            format: F,
            what: format!(
                "transfer syntax {} (`{uid}`); only uncompressed implicit/explicit VR little endian and explicit VR \
                 big endian are read",
                ts.name()
            ),
        });
    }
    let endian = match ts.endianness() {
        Endianness::Little => Endian::Little,
        Endianness::Big => Endian::Big,
    };
    check_dataset_lengths(src, ts)?;
    let mut obj = InMemDicomObject::read_dataset_with_ts(src, ts)
        .map_err(|e| FormatError::header(F, "data set", e.to_string()))?;

    let need = |tag: Tag, key: &str| -> Result<u32, FormatError> {
        get_uint(&obj, tag, key)?.ok_or_else(|| FormatError::header(F, key, "is missing"))
    };
    let rows = need(tags::ROWS, "Rows")?;
    let cols = need(tags::COLUMNS, "Columns")?;
    let bits_allocated = need(tags::BITS_ALLOCATED, "BitsAllocated")?;
    let bits_stored = get_uint(&obj, tags::BITS_STORED, "BitsStored")?.unwrap_or(bits_allocated);
    let high_bit = get_uint(&obj, tags::HIGH_BIT, "HighBit")?.unwrap_or(bits_stored.saturating_sub(1));
    let samples = get_uint(&obj, tags::SAMPLES_PER_PIXEL, "SamplesPerPixel")?.unwrap_or(1);
    let signed = match get_uint(&obj, tags::PIXEL_REPRESENTATION, "PixelRepresentation")?.unwrap_or(0) {
        0 => false,
        1 => true,
        v => {
            return Err(FormatError::header(
                F,
                "PixelRepresentation",
                format!("must be 0 or 1, got {v}"),
            ))
        }
    };
    let frames = get_uint(&obj, tags::NUMBER_OF_FRAMES, "NumberOfFrames")?.unwrap_or(1);
    if samples != 1 {
        return Err(FormatError::Unsupported {
            format: F,
            what: format!("SamplesPerPixel {samples} (one sample per pixel, grey scale, is read)"),
        });
    }
    if let Some(p) = get_str(&obj, tags::PHOTOMETRIC_INTERPRETATION) {
        if p != "MONOCHROME1" && p != "MONOCHROME2" {
            return Err(FormatError::Unsupported {
                format: F,
                what: format!("PhotometricInterpretation {p} (MONOCHROME1/2 are read)"),
            });
        }
    }
    if ![8, 16, 32].contains(&bits_allocated) {
        return Err(FormatError::Unsupported {
            format: F,
            what: format!("BitsAllocated {bits_allocated} (8, 16 and 32 are read)"),
        });
    }
    if bits_stored == 0 || bits_stored > bits_allocated {
        return Err(FormatError::header(
            F,
            "BitsStored",
            format!("must be in 1..={bits_allocated}, got {bits_stored}"),
        ));
    }
    if high_bit + 1 != bits_stored {
        return Err(FormatError::Unsupported {
            format: F,
            what: format!("HighBit {high_bit} with BitsStored {bits_stored} (HighBit = BitsStored - 1 is read)"),
        });
    }
    let dtype = dtype_of(bits_allocated, signed);
    // Limits first: the pixel data of this file is already in memory (bounded by the file size), but nothing more
    // is allocated for a volume the limits refuse.
    let (_, expected) = check_dims(F, [u64::from(cols), u64::from(rows), u64::from(frames)], dtype, limits)?;

    // Pixel measures of a classic object, else of an enhanced object's shared functional group.
    let measures = shared_group(&obj, tags::PIXEL_MEASURES_SEQUENCE);
    let measure = |tag: Tag, key: &str| -> Result<Option<f64>, FormatError> {
        match get_float(&obj, tag, key)? {
            Some(v) => Ok(Some(v)),
            None => Ok(measures.map(|g| get_float(g, tag, key)).transpose()?.flatten()),
        }
    };
    let pixel_spacing = match get_floats::<2>(&obj, tags::PIXEL_SPACING, "PixelSpacing")? {
        Some(p) => Some(p),
        None => measures
            .map(|g| get_floats::<2>(g, tags::PIXEL_SPACING, "PixelSpacing"))
            .transpose()?
            .flatten(),
    };
    let between = measure(tags::SPACING_BETWEEN_SLICES, "SpacingBetweenSlices")?;
    let thickness = measure(tags::SLICE_THICKNESS, "SliceThickness")?;
    let transform = shared_group(&obj, tags::PIXEL_VALUE_TRANSFORMATION_SEQUENCE).unwrap_or(&obj);
    let slope = get_float(transform, tags::RESCALE_SLOPE, "RescaleSlope")?;
    let intercept = get_float(transform, tags::RESCALE_INTERCEPT, "RescaleIntercept")?;
    let rescale = match (slope, intercept) {
        (None, None) => None,
        (s, i) => {
            let s = s.unwrap_or(1.0);
            if s == 0.0 {
                return Err(FormatError::header(F, "RescaleSlope", "must not be 0"));
            }
            Some((s, i.unwrap_or(0.0)))
        }
    };
    let rescale_type = get_str(transform, tags::RESCALE_TYPE);
    let instance = present(&obj, tags::INSTANCE_NUMBER).and_then(|v| v.to_int::<i64>().ok());
    let position = get_floats::<3>(&obj, tags::IMAGE_POSITION_PATIENT, "ImagePositionPatient")?;
    let orientation = get_floats::<6>(&obj, tags::IMAGE_ORIENTATION_PATIENT, "ImageOrientationPatient")?;
    let modality = get_str(&obj, tags::MODALITY);
    let series = get_str(&obj, tags::SERIES_INSTANCE_UID);

    let pixel = obj
        .take(tags::PIXEL_DATA)
        .ok_or_else(|| FormatError::header(F, "PixelData", "is missing"))?;
    // Rebuild the byte stream as stored: OW arrives as words already in native order.
    let mut pixels = match pixel.into_value() {
        Value::Primitive(PrimitiveValue::U8(b)) => b.into_vec(),
        Value::Primitive(PrimitiveValue::U16(w)) => w
            .iter()
            .flat_map(|w| match endian {
                Endian::Little => w.to_le_bytes(),
                Endian::Big => w.to_be_bytes(),
            })
            .collect(),
        Value::Primitive(PrimitiveValue::Empty) => Vec::new(),
        Value::PixelSequence(_) => {
            return Err(FormatError::Unsupported {
                format: F,
                what: "encapsulated (compressed) pixel data".into(),
            })
        }
        _ => return Err(FormatError::header(F, "PixelData", "must be OB or OW")),
    };
    // Odd-length 8-bit data is padded to an even length.
    if pixels.len() as u64 == expected + 1 && expected % 2 == 1 {
        pixels.pop();
    }
    if (pixels.len() as u64) < expected {
        return Err(FormatError::Length {
            format: F,
            expected,
            actual: pixels.len() as u64,
        });
    }
    if pixels.len() as u64 > expected {
        return Err(FormatError::TrailingData { format: F, expected });
    }
    normalise(&mut pixels, bits_allocated, bits_stored, signed, endian);
    Ok(Slice {
        rows,
        cols,
        frames,
        bits_allocated,
        signed,
        pixel_spacing,
        position,
        orientation,
        instance,
        between,
        thickness,
        rescale,
        rescale_type,
        modality,
        series,
        pixels,
    })
}

fn dtype_of(bits: u32, signed: bool) -> SourceDtype {
    match (bits, signed) {
        (8, false) => SourceDtype::U8,
        (8, true) => SourceDtype::I8,
        (16, false) => SourceDtype::U16,
        (16, true) => SourceDtype::I16,
        (_, false) => SourceDtype::U32,
        (_, true) => SourceDtype::I32,
    }
}

/// Masks (unsigned) or sign-extends (signed) each sample to its `bits_stored` low bits and writes it back little
/// endian.
fn normalise(bytes: &mut [u8], bits_allocated: u32, bits_stored: u32, signed: bool, endian: Endian) {
    let n = (bits_allocated / 8) as usize;
    if bits_stored == bits_allocated && endian == Endian::Little {
        return;
    }
    let shift = 32 - bits_stored;
    for chunk in bytes.chunks_exact_mut(n) {
        let mut a = [0u8; 4];
        match endian {
            Endian::Little => a[..n].copy_from_slice(chunk),
            Endian::Big => {
                for (i, b) in chunk.iter().rev().enumerate() {
                    a[i] = *b;
                }
            }
        }
        let w = u32::from_le_bytes(a);
        let w = if signed {
            (((w << shift) as i32) >> shift) as u32
        } else {
            (w << shift) >> shift
        };
        chunk.copy_from_slice(&w.to_le_bytes()[..n]);
    }
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// The unit slice normal of an `ImageOrientationPatient`, checked to be two orthonormal directions.
fn normal(o: [f64; 6]) -> Result<[f64; 3], FormatError> {
    let (r, c) = ([o[0], o[1], o[2]], [o[3], o[4], o[5]]);
    let unit = |v: [f64; 3]| (dot(v, v).sqrt() - 1.0).abs() < 1e-3;
    if !(unit(r) && unit(c) && dot(r, c).abs() < 1e-3) {
        return Err(FormatError::header(
            F,
            "ImageOrientationPatient",
            "must be two orthogonal unit vectors",
        ));
    }
    let n = cross(r, c);
    let len = dot(n, n).sqrt();
    Ok(n.map(|x| x / len))
}

fn positive_spacing(key: &str, v: f64) -> Result<f32, FormatError> {
    if v.is_finite() && v > 0.0 && v <= 1e6 {
        Ok(v as f32)
    } else {
        Err(FormatError::header(F, key, format!("must be in (0, 1e6] mm, got {v}")))
    }
}

/// Sorts the slices along the normal (or by instance number) and returns the slice spacing and, when sorted by
/// position, the slice normal (the direction of increasing slice index).
fn order(slices: &mut [Slice]) -> Result<(f32, Option<[f64; 3]>), FormatError> {
    let fallback = |s: &Slice| -> Result<f32, FormatError> {
        match (s.between, s.thickness) {
            (Some(b), _) if b > 0.0 => positive_spacing("SpacingBetweenSlices", b),
            (_, Some(t)) if t > 0.0 => positive_spacing("SliceThickness", t),
            _ => Ok(1.0),
        }
    };
    if slices.len() == 1 {
        return Ok((fallback(&slices[0])?, None));
    }
    let first_orientation = slices[0].orientation;
    let with_position = slices.iter().all(|s| s.position.is_some() && s.orientation.is_some());
    if let (true, Some(o)) = (with_position, first_orientation) {
        if slices.iter().any(|s| {
            s.orientation
                .is_some_and(|p| p.iter().zip(o).any(|(a, b)| (a - b).abs() > 1e-3))
        }) {
            return Err(FormatError::header(
                F,
                "ImageOrientationPatient",
                "differs between slices",
            ));
        }
        let n = normal(o)?;
        let depth = |s: &Slice| s.position.map_or(0.0, |p| dot(p, n));
        slices.sort_by(|a, b| depth(a).total_cmp(&depth(b)));
        let d: Vec<f64> = slices.iter().map(depth).collect();
        let gaps: Vec<f64> = d.windows(2).map(|w| w[1] - w[0]).collect();
        let mean = (d[d.len() - 1] - d[0]) / gaps.len() as f64;
        if let Some(g) = gaps.iter().find(|g| **g < 1e-4) {
            return Err(FormatError::header(
                F,
                "ImagePositionPatient",
                format!("two slices are at the same position (gap {g:.6} mm)"),
            ));
        }
        let (lo, hi) = gaps.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), g| {
            (lo.min(*g), hi.max(*g))
        });
        if hi - lo > 0.01 * mean + 0.01 {
            return Err(FormatError::Unsupported {
                format: F,
                what: format!(
                    "non-uniform slice spacing (gaps from {lo:.3} to {hi:.3} mm along the normal; missing slices?)"
                ),
            });
        }
        return Ok((positive_spacing("ImagePositionPatient", mean)?, Some(n)));
    }
    if slices.iter().all(|s| s.instance.is_some()) {
        slices.sort_by_key(|s| s.instance);
        if slices.windows(2).any(|w| w[0].instance == w[1].instance) {
            return Err(FormatError::header(
                F,
                "InstanceNumber",
                "two slices have the same number",
            ));
        }
        return Ok((fallback(&slices[0])?, None));
    }
    Err(FormatError::header(
        F,
        "ImagePositionPatient",
        "slices need ImagePositionPatient and ImageOrientationPatient, or InstanceNumber, to be ordered",
    ))
}

/// A file of a series by name, for errors.
fn in_file(name: &str, count: usize, e: FormatError) -> FormatError {
    if count == 1 {
        e
    } else {
        FormatError::Member {
            name: name.to_string(),
            error: Box::new(e),
        }
    }
}

/// Reads a series from its files (name, bytes), in any order. A single file may be multi-frame.
pub fn read_series(files: Vec<(String, Vec<u8>)>, limits: &ReadLimits) -> Result<VolumeFile, FormatError> {
    if files.is_empty() {
        return Err(FormatError::header(F, "files", "no DICOM files"));
    }
    if files.len() > limits.max_dim as usize {
        return Err(FormatError::Limit {
            format: F,
            message: format!("{} files exceed the limit of {} slices", files.len(), limits.max_dim),
        });
    }
    let count = files.len();
    let mut slices = Vec::with_capacity(count);
    for (name, bytes) in files {
        let s = read_slice(&bytes, limits).map_err(|e| in_file(&name, count, e))?;
        drop(bytes);
        if count > 1 && s.frames != 1 {
            return Err(FormatError::Unsupported {
                format: F,
                what: format!("`{name}` has {} frames; a series of multi-frame files", s.frames),
            });
        }
        if let Some(first) = slices.first() {
            let first: &Slice = first;
            let same = |what: &str, ok: bool| {
                if ok {
                    Ok(())
                } else {
                    Err(in_file(
                        &name,
                        count,
                        FormatError::header(F, what, "differs from the first slice of the series"),
                    ))
                }
            };
            same("Rows", s.rows == first.rows)?;
            same("Columns", s.cols == first.cols)?;
            same("BitsAllocated", s.bits_allocated == first.bits_allocated)?;
            same("PixelRepresentation", s.signed == first.signed)?;
            same("SeriesInstanceUID", s.series == first.series)?;
            same("RescaleSlope", s.rescale == first.rescale)?;
            same(
                "PixelSpacing",
                match (s.pixel_spacing, first.pixel_spacing) {
                    (Some(a), Some(b)) => (a[0] - b[0]).abs() < 1e-4 && (a[1] - b[1]).abs() < 1e-4,
                    (a, b) => a.is_none() && b.is_none(),
                },
            )?;
        }
        slices.push(s);
    }
    let (dz, sorted_normal) = order(&mut slices)?;
    let first = &slices[0];
    let (rows, cols, frames) = (first.rows, first.cols, first.frames);
    // The slice direction: the normal the slices were sorted along, or any normal for a single slice.
    let slice_direction = match (sorted_normal, count == 1 && frames == 1) {
        (Some(n), _) => Some(n),
        (None, true) => first.orientation.and_then(|o| normal(o).ok()),
        (None, false) => None,
    };
    let orientation = match (first.orientation, slice_direction) {
        (Some(o), Some(n)) => Orientation::from_frame(PatientFrame::Lps, [[o[0], o[1], o[2]], [o[3], o[4], o[5]], n]),
        _ => Orientation::FileOrder,
    };
    let dtype = dtype_of(first.bits_allocated, first.signed);
    let spacing = match first.pixel_spacing {
        Some([row, col]) => [
            positive_spacing("PixelSpacing", col)?,
            positive_spacing("PixelSpacing", row)?,
            dz,
        ],
        None => [1.0, 1.0, dz],
    };
    let (slope, intercept) = first.rescale.unwrap_or((1.0, 0.0));
    let units = match (&first.rescale_type, first.modality.as_deref(), first.rescale) {
        (Some(t), _, _) if t != "US" => Some(t.clone()),
        (_, Some("CT"), Some(_)) => Some("HU".to_string()),
        _ => None,
    };
    let nz = if count == 1 { frames } else { count as u32 };
    let (voxels, nbytes) = check_dims(F, [u64::from(cols), u64::from(rows), u64::from(nz)], dtype, limits)?;
    let mut data = Vec::with_capacity(nbytes as usize);
    for s in slices {
        data.extend_from_slice(&s.pixels);
    }
    let (voxels, value_range) = decode(F, data, dtype, Endian::Little, voxels, slope, intercept)?;
    VolumeFile {
        dims: [cols, rows, nz],
        spacing,
        dtype,
        value_range,
        units,
        orientation: Orientation::FileOrder,
        voxels,
    }
    .oriented(F, orientation)
}

/// Reads an upload: one DICOM file (a slice or multi-frame), or an uncompressed tar of a series' files.
pub fn read_dicom(bytes: Vec<u8>, limits: &ReadLimits) -> Result<VolumeFile, FormatError> {
    if looks_like_dicom(&bytes) {
        return read_series(vec![("upload".to_string(), bytes)], limits);
    }
    if looks_like_tar(&bytes) {
        return read_series(read_tar(&bytes, limits)?, limits);
    }
    Err(FormatError::header(
        F,
        "DICM",
        "the body is neither a DICOM file (DICM magic) nor a tar archive of DICOM files",
    ))
}

/// The regular files of a tar archive that look like DICOM (others, e.g. a README, a DICOMDIR or macOS `._`
/// files, are skipped), bounded: at most `max_dim` files, `max_dim + 64` entries and `max_bytes` plus slack in total.
fn read_tar(bytes: &[u8], limits: &ReadLimits) -> Result<Vec<(String, Vec<u8>)>, FormatError> {
    const T: &str = "tar";
    let err = |e: std::io::Error| FormatError::header(T, "archive", e.to_string());
    let max_total = limits.max_bytes.saturating_add(SERIES_SLACK);
    let max_entries = limits.max_dim as usize + TAR_EXTRA_ENTRIES;
    let mut archive = tar::Archive::new(bytes);
    let mut out = Vec::new();
    let mut total = 0u64;
    for (i, entry) in archive.entries().map_err(err)?.enumerate() {
        if i >= max_entries {
            return Err(FormatError::Limit {
                format: T,
                message: format!("more than {max_entries} entries"),
            });
        }
        let entry = entry.map_err(err)?;
        if !entry.header().entry_type().is_file() {
            continue;
        }
        let name = entry
            .path()
            .map(|p| p.to_string_lossy().into_owned())
            .unwrap_or_else(|_| format!("entry {i}"));
        let size = entry.size();
        total = total.saturating_add(size);
        if total > max_total {
            return Err(FormatError::Limit {
                format: T,
                message: format!("the files hold more than {max_total} bytes"),
            });
        }
        // The size is bounded by the archive in memory, and the read by `take`.
        let mut buf = Vec::with_capacity(size.min(bytes.len() as u64) as usize);
        entry.take(size).read_to_end(&mut buf).map_err(err)?;
        let base = name.rsplit('/').next().unwrap_or(&name);
        if base.starts_with("._") || base.eq_ignore_ascii_case("DICOMDIR") || !looks_like_dicom(&buf) {
            continue;
        }
        if out.len() >= limits.max_dim as usize {
            return Err(FormatError::Limit {
                format: T,
                message: format!("more than {} DICOM files", limits.max_dim),
            });
        }
        out.push((name, buf));
    }
    if out.is_empty() {
        return Err(FormatError::header(T, "archive", "holds no DICOM files"));
    }
    Ok(out)
}

/// One slice (or multi-frame file) for [`write_dicom`] (tests and tools).
#[derive(Debug, Clone)]
pub struct SliceSpec {
    pub transfer_syntax: &'static str,
    pub rows: u16,
    pub cols: u16,
    pub frames: Option<u32>,
    pub bits_allocated: u16,
    pub bits_stored: u16,
    pub signed: bool,
    /// Samples, stored little endian, `bits_allocated / 8` bytes each.
    pub pixels: Vec<u8>,
    pub modality: &'static str,
    pub series: String,
    pub instance: Option<i32>,
    pub position: Option<[f64; 3]>,
    pub orientation: Option<[f64; 6]>,
    /// Row spacing (y), column spacing (x).
    pub pixel_spacing: Option<[f64; 2]>,
    pub spacing_between_slices: Option<f64>,
    pub rescale: Option<(f64, f64)>,
}

impl SliceSpec {
    /// A 16-bit signed CT slice with standard orientation, no position and no rescale.
    pub fn ct(rows: u16, cols: u16, pixels: &[i16]) -> Self {
        SliceSpec {
            transfer_syntax: EXPLICIT_VR_LE,
            rows,
            cols,
            frames: None,
            bits_allocated: 16,
            bits_stored: 16,
            signed: true,
            pixels: pixels.iter().flat_map(|v| v.to_le_bytes()).collect(),
            modality: "CT",
            series: "1.2.826.0.1.3680043.2.1143.1".into(),
            instance: None,
            position: None,
            orientation: Some([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]),
            pixel_spacing: None,
            spacing_between_slices: None,
            rescale: None,
        }
    }
}

/// The transfer syntax UIDs [`SliceSpec::transfer_syntax`] can name for a readable file.
pub mod uids {
    pub const IMPLICIT_VR_LE: &str = super::IMPLICIT_VR_LE;
    pub const EXPLICIT_VR_LE: &str = super::EXPLICIT_VR_LE;
    pub const EXPLICIT_VR_BE: &str = super::EXPLICIT_VR_BE;
}

/// Writes a DICOM file (preamble, meta group, data set) with dicom-object (tests and tools).
pub fn write_dicom(s: &SliceSpec) -> Result<Vec<u8>, String> {
    use dicom_core::{DataElement, VR};
    use dicom_object::FileMetaTableBuilder;
    let ds = |v: &[f64]| PrimitiveValue::Strs(v.iter().map(|x| format!("{x}")).collect());
    let text = |v: &str| PrimitiveValue::from(v.to_string());
    let us = |v: u16| PrimitiveValue::from(v);
    let instance_uid = format!("{}.{}", s.series, s.instance.unwrap_or(0).unsigned_abs());
    let mut obj = InMemDicomObject::new_empty();
    let mut put = |tag: Tag, vr: VR, v: PrimitiveValue| {
        obj.put(DataElement::new(tag, vr, v));
    };
    put(tags::SOP_CLASS_UID, VR::UI, text("1.2.840.10008.5.1.4.1.1.2"));
    put(tags::SOP_INSTANCE_UID, VR::UI, text(&instance_uid));
    put(tags::MODALITY, VR::CS, text(s.modality));
    put(tags::SERIES_INSTANCE_UID, VR::UI, text(&s.series));
    if let Some(i) = s.instance {
        put(tags::INSTANCE_NUMBER, VR::IS, text(&i.to_string()));
    }
    if let Some(p) = s.position {
        put(tags::IMAGE_POSITION_PATIENT, VR::DS, ds(&p));
    }
    if let Some(o) = s.orientation {
        put(tags::IMAGE_ORIENTATION_PATIENT, VR::DS, ds(&o));
    }
    if let Some(p) = s.pixel_spacing {
        put(tags::PIXEL_SPACING, VR::DS, ds(&p));
    }
    if let Some(b) = s.spacing_between_slices {
        put(tags::SPACING_BETWEEN_SLICES, VR::DS, ds(&[b]));
    }
    if let Some(f) = s.frames {
        put(tags::NUMBER_OF_FRAMES, VR::IS, text(&f.to_string()));
    }
    if let Some((slope, intercept)) = s.rescale {
        put(tags::RESCALE_SLOPE, VR::DS, ds(&[slope]));
        put(tags::RESCALE_INTERCEPT, VR::DS, ds(&[intercept]));
    }
    put(tags::SAMPLES_PER_PIXEL, VR::US, us(1));
    put(tags::PHOTOMETRIC_INTERPRETATION, VR::CS, text("MONOCHROME2"));
    put(tags::ROWS, VR::US, us(s.rows));
    put(tags::COLUMNS, VR::US, us(s.cols));
    put(tags::BITS_ALLOCATED, VR::US, us(s.bits_allocated));
    put(tags::BITS_STORED, VR::US, us(s.bits_stored));
    put(tags::HIGH_BIT, VR::US, us(s.bits_stored.saturating_sub(1)));
    put(tags::PIXEL_REPRESENTATION, VR::US, us(u16::from(s.signed)));
    let pixel = if s.bits_allocated == 8 {
        (VR::OB, PrimitiveValue::U8(s.pixels.iter().copied().collect()))
    } else {
        let words = s.pixels.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]]));
        (VR::OW, PrimitiveValue::U16(words.collect()))
    };
    put(tags::PIXEL_DATA, pixel.0, pixel.1);
    let file = obj
        .with_meta(FileMetaTableBuilder::new().transfer_syntax(s.transfer_syntax))
        .map_err(|e| e.to_string())?;
    let mut out = Vec::new();
    file.write_all(&mut out).map_err(|e| e.to_string())?;
    Ok(out)
}
