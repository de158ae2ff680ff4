//! NRRD (teem's "nearly raw raster data"): attached (`.nrrd`) and detached (`.nhdr` + `data file:`) headers, raw and
//! gzip encodings, 3-D scalar data (a 2-D image is read as one slice).
//!
//! Orientation (see [`super::orientation`]): with an anatomical `space` (`right-anterior-superior`/`RAS`,
//! `left-anterior-superior`/`LAS`, `left-posterior-superior`/`LPS`) and `space directions` of three 3-vectors, the
//! voxels are reordered to the nearest axis-aligned RAS+ frame (a 2-D image's third direction is the normal of its
//! two). Without `space`, with another space (`scanner-xyz`, `3D-right-handed`, `3D-left-handed`, the `-time`
//! spaces), without `space directions` or with a degenerate matrix they stay in file order. Spacing is the length of
//! each direction (else `spacings`), permuted with the axes; `space origin` is not used.

use super::orientation::{normal_of, Orientation, PatientFrame};
use super::{check_dims, decode, read_exact_bounded, FormatError, ReadLimits, VolumeFile};
use crate::formats::raw::{Endian, SourceDtype};
use flate2::read::GzDecoder;
use std::io::Read;

const F: &str = "nrrd";
/// Longest header accepted; real headers are a few hundred bytes.
const MAX_HEADER: usize = 64 << 10;

/// Loads the bytes of a detached data file named in the header, reading at most the given number of bytes.
pub type DataFileLoader<'a> = &'a dyn Fn(&str, u64) -> Result<Vec<u8>, FormatError>;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Raw,
    Gzip,
}

fn parse_type(s: &str) -> Option<SourceDtype> {
    Some(match s {
        "signed char" | "int8" | "int8_t" => SourceDtype::I8,
        "uchar" | "unsigned char" | "uint8" | "uint8_t" => SourceDtype::U8,
        "short" | "short int" | "signed short" | "signed short int" | "int16" | "int16_t" => SourceDtype::I16,
        "ushort" | "unsigned short" | "unsigned short int" | "uint16" | "uint16_t" => SourceDtype::U16,
        "int" | "signed int" | "int32" | "int32_t" => SourceDtype::I32,
        "uint" | "unsigned int" | "uint32" | "uint32_t" => SourceDtype::U32,
        "float" => SourceDtype::F32,
        "double" => SourceDtype::F64,
        _ => return None,
    })
}

/// A `space directions` entry such as `(0.5,0,0)`; `none` marks a non-spatial axis.
fn direction(s: &str) -> Result<Option<Vec<f64>>, FormatError> {
    if s == "none" {
        return Ok(None);
    }
    let inner = s
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| FormatError::header(F, "space directions", format!("`{s}` is not a (x,y,z) vector")))?;
    inner
        .split(',')
        .map(|c| {
            c.trim()
                .parse::<f64>()
                .map_err(|_| FormatError::header(F, "space directions", format!("`{c}` is not a number")))
        })
        .collect::<Result<Vec<_>, _>>()
        .map(Some)
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// The patient frame of an anatomical `space`; other spaces have none.
fn patient_frame(space: &str) -> Option<PatientFrame> {
    match space.to_ascii_lowercase().as_str() {
        "right-anterior-superior" | "ras" => Some(PatientFrame::Ras),
        "left-anterior-superior" | "las" => Some(PatientFrame::Las),
        "left-posterior-superior" | "lps" => Some(PatientFrame::Lps),
        _ => None,
    }
}

/// The orientation `space` and `space directions` give (see the module docs).
fn orientation(space: Option<&str>, directions: Option<&[Option<Vec<f64>>]>) -> Orientation {
    let (Some(frame), Some(dirs)) = (space.and_then(patient_frame), directions) else {
        return Orientation::FileOrder;
    };
    let vec3 = |d: Option<&Option<Vec<f64>>>| -> Option<[f64; 3]> { d?.as_deref()?.try_into().ok() };
    let columns = match dirs.len() {
        3 => [vec3(dirs.first()), vec3(dirs.get(1)), vec3(dirs.get(2))],
        2 => {
            let (a, b) = (vec3(dirs.first()), vec3(dirs.get(1)));
            [a, b, a.zip(b).map(|(a, b)| normal_of(a, b))]
        }
        _ => return Orientation::FileOrder,
    };
    match columns {
        [Some(i), Some(j), Some(k)] => Orientation::from_frame(frame, [i, j, k]),
        _ => Orientation::FileOrder,
    }
}

/// Splits an attached file into header text and data; a detached header is all header.
fn split_header(bytes: &[u8]) -> Result<(&str, &[u8]), FormatError> {
    if !bytes.starts_with(b"NRRD000") {
        return Err(FormatError::header(F, "magic", "file does not start with NRRD000x"));
    }
    let search = &bytes[..bytes.len().min(MAX_HEADER)];
    let (end, data_start) = match search.windows(2).position(|w| w == b"\n\n") {
        Some(p) => (p, p + 2),
        None => match search.windows(4).position(|w| w == b"\r\n\r\n") {
            Some(p) => (p, p + 4),
            None if bytes.len() <= MAX_HEADER => (bytes.len(), bytes.len()),
            None => {
                return Err(FormatError::Limit {
                    format: F,
                    message: format!("no end of header in the first {MAX_HEADER} bytes"),
                })
            }
        },
    };
    let text = std::str::from_utf8(&bytes[..end]).map_err(|_| FormatError::header(F, "header", "not UTF-8 text"))?;
    Ok((text, &bytes[data_start..]))
}

/// Reads an NRRD file from memory. `load` resolves a detached `data file:`; without one detached headers are refused.
pub fn read_nrrd(
    bytes: &[u8],
    limits: &ReadLimits,
    load: Option<DataFileLoader<'_>>,
) -> Result<VolumeFile, FormatError> {
    let (text, attached) = split_header(bytes)?;
    let mut dtype = None;
    let mut dimension = None;
    let mut sizes: Option<Vec<u64>> = None;
    let mut spacings: Option<Vec<f64>> = None;
    let mut directions: Option<Vec<Option<Vec<f64>>>> = None;
    let mut space = None;
    let mut encoding = None;
    let mut endian = None;
    let mut data_file = None;
    let mut byte_skip: i64 = 0;
    let mut line_skip: u64 = 0;
    for line in text.lines().skip(1) {
        let line = line.trim_end_matches('\r');
        if line.is_empty() || line.starts_with('#') || line.contains(":=") {
            continue; // comments and key/value pairs carry nothing we use
        }
        let Some((key, value)) = line.split_once(": ") else {
            return Err(FormatError::header(F, line, "expected `field: value`"));
        };
        let value = value.trim();
        let bad = |m: &str| FormatError::header(F, key, format!("{m}, got `{value}`"));
        match key {
            "type" => dtype = Some(parse_type(value).ok_or_else(|| bad("unsupported type"))?),
            "dimension" => dimension = Some(value.parse::<u32>().map_err(|_| bad("not an integer"))?),
            "sizes" => {
                sizes = Some(
                    value
                        .split_whitespace()
                        .map(|v| v.parse::<u64>())
                        .collect::<Result<_, _>>()
                        .map_err(|_| bad("not a list of integers"))?,
                )
            }
            "spacings" => {
                spacings = Some(
                    value
                        .split_whitespace()
                        .map(|v| {
                            if v.eq_ignore_ascii_case("nan") {
                                Ok(f64::NAN)
                            } else {
                                v.parse::<f64>()
                            }
                        })
                        .collect::<Result<_, _>>()
                        .map_err(|_| bad("not a list of numbers"))?,
                )
            }
            "space directions" => {
                directions = Some(value.split_whitespace().map(direction).collect::<Result<_, _>>()?);
            }
            "space" => space = Some(value.to_string()),
            "encoding" => {
                encoding = Some(match value {
                    "raw" => Encoding::Raw,
                    "gzip" | "gz" => Encoding::Gzip,
                    other => {
                        return Err(FormatError::Unsupported {
                            format: F,
                            what: format!("encoding `{other}` (raw and gzip are read)"),
                        })
                    }
                })
            }
            "endian" => {
                endian = Some(match value {
                    "little" => Endian::Little,
                    "big" => Endian::Big,
                    _ => return Err(bad("must be little or big")),
                })
            }
            "data file" | "datafile" => data_file = Some(value.to_string()),
            "byte skip" => byte_skip = value.parse().map_err(|_| bad("not an integer"))?,
            "line skip" => line_skip = value.parse().map_err(|_| bad("not a non-negative integer"))?,
            // Informational fields (`space origin`, `kinds`, `content`, ...): unused.
            _ => {}
        }
    }
    let dtype = dtype.ok_or_else(|| FormatError::header(F, "type", "missing"))?;
    let dimension = dimension.ok_or_else(|| FormatError::header(F, "dimension", "missing"))?;
    let sizes = sizes.ok_or_else(|| FormatError::header(F, "sizes", "missing"))?;
    let encoding = encoding.ok_or_else(|| FormatError::header(F, "encoding", "missing"))?;
    if !(dimension == 2 || dimension == 3) {
        return Err(FormatError::Unsupported {
            format: F,
            what: format!("dimension {dimension} (2 and 3 are read)"),
        });
    }
    if sizes.len() != dimension as usize {
        return Err(FormatError::header(
            F,
            "sizes",
            format!("{} values for dimension {dimension}", sizes.len()),
        ));
    }
    let endian = match (endian, dtype.size()) {
        (Some(e), _) => e,
        (None, 1) => Endian::Little,
        (None, _) => {
            return Err(FormatError::header(
                F,
                "endian",
                "missing (required for multi-byte types)",
            ))
        }
    };
    let dims = [sizes[0], sizes[1], sizes.get(2).copied().unwrap_or(1)];
    let (voxels, nbytes) = check_dims(F, dims, dtype, limits)?;

    // Spacing from `space directions` (vector lengths) or `spacings`; unknown or invalid axes get 1 mm.
    let per_axis: Vec<Option<f64>> = match (&directions, &spacings) {
        (Some(d), _) => d.iter().map(|v| v.as_deref().map(norm)).collect(),
        (None, Some(s)) => s.iter().map(|v| Some(v.abs())).collect(),
        (None, None) => vec![None; dimension as usize],
    };
    if per_axis.len() != dimension as usize {
        let key = if directions.is_some() {
            "space directions"
        } else {
            "spacings"
        };
        return Err(FormatError::header(
            F,
            key,
            format!("{} values for dimension {dimension}", per_axis.len()),
        ));
    }
    let spacing: [f32; 3] = std::array::from_fn(|i| {
        per_axis
            .get(i)
            .copied()
            .flatten()
            .filter(|v| v.is_finite() && *v > 0.0 && *v <= 1e6)
            .map_or(1.0, |v| v as f32)
    });

    let detached;
    let data: &[u8] = match &data_file {
        None => attached,
        Some(name) => {
            if name == "LIST" || name.contains('%') || name.contains(' ') {
                return Err(FormatError::Unsupported {
                    format: F,
                    what: format!("multi-file `data file: {name}`"),
                });
            }
            let load = load.ok_or_else(|| {
                FormatError::header(F, "data file", "detached data is only read from the data directory")
            })?;
            // Enough for the payload plus generous skips; the loader refuses anything larger.
            detached = load(name, nbytes.saturating_add(MAX_HEADER as u64).saturating_mul(2))?;
            &detached
        }
    };
    let data = skip_lines(data, line_skip)?;
    let raw = match encoding {
        Encoding::Raw => {
            let start = if byte_skip == -1 {
                data.len().checked_sub(nbytes as usize).ok_or(FormatError::Length {
                    format: F,
                    expected: nbytes,
                    actual: data.len() as u64,
                })?
            } else {
                usize::try_from(byte_skip)
                    .ok()
                    .filter(|s| *s <= data.len())
                    .ok_or_else(|| FormatError::header(F, "byte skip", format!("{byte_skip} is outside the data")))?
            };
            let payload = &data[start..];
            if payload.len() as u64 != nbytes {
                return Err(FormatError::Length {
                    format: F,
                    expected: nbytes,
                    actual: payload.len() as u64,
                });
            }
            payload.to_vec()
        }
        Encoding::Gzip => {
            let skip = u64::try_from(byte_skip)
                .map_err(|_| FormatError::header(F, "byte skip", "-1 is only valid with raw encoding"))?;
            // The skip is inside the decompressed stream: skip and payload together are bounded like the payload,
            // so a huge skip over a gzip bomb cannot keep the reader inflating.
            if skip.saturating_add(nbytes) > limits.max_bytes {
                return Err(FormatError::header(
                    F,
                    "byte skip",
                    format!(
                        "{skip} bytes to skip before {nbytes} bytes of voxels exceed the limit of {} decompressed bytes",
                        limits.max_bytes
                    ),
                ));
            }
            let mut gz = GzDecoder::new(data);
            if skip > 0 {
                let skipped =
                    std::io::copy(&mut (&mut gz).take(skip), &mut std::io::sink()).map_err(|e| FormatError::Gzip {
                        format: F,
                        message: e.to_string(),
                    })?;
                if skipped < skip {
                    return Err(FormatError::header(
                        F,
                        "byte skip",
                        format!("{skip} is beyond the data"),
                    ));
                }
            }
            read_exact_bounded(F, &mut gz, nbytes)?
        }
    };
    let (voxels, value_range) = decode(F, raw, dtype, endian, voxels, 1.0, 0.0)?;
    let orientation = orientation(space.as_deref(), directions.as_deref());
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

fn skip_lines(data: &[u8], lines: u64) -> Result<&[u8], FormatError> {
    let mut rest = data;
    for _ in 0..lines {
        let p = rest
            .iter()
            .position(|b| *b == b'\n')
            .ok_or_else(|| FormatError::header(F, "line skip", format!("fewer than {lines} lines in the data")))?;
        rest = &rest[p + 1..];
    }
    Ok(rest)
}

/// Writes an attached NRRD (tests and tools): `type`, dims, spacings, gzip or raw, little endian.
pub fn write_nrrd(type_name: &str, dims: [u32; 3], spacing: [f32; 3], data: &[u8], gzip: bool) -> Vec<u8> {
    let geometry = format!("spacings: {} {} {}\n", spacing[0], spacing[1], spacing[2]);
    write_nrrd_with(type_name, dims, &geometry, data, gzip)
}

/// [`write_nrrd`] with `space: {space}` and `space directions` (the world vector of each index axis) instead of
/// `spacings`.
pub fn write_nrrd_oriented(
    type_name: &str,
    dims: [u32; 3],
    space: &str,
    directions: [[f64; 3]; 3],
    data: &[u8],
    gzip: bool,
) -> Vec<u8> {
    let d = directions.map(|v| format!("({},{},{})", v[0], v[1], v[2]));
    let geometry = format!("space: {space}\nspace directions: {} {} {}\n", d[0], d[1], d[2]);
    write_nrrd_with(type_name, dims, &geometry, data, gzip)
}

fn write_nrrd_with(type_name: &str, dims: [u32; 3], geometry: &str, data: &[u8], gzip: bool) -> Vec<u8> {
    use std::io::Write;
    let mut out = format!(
        "NRRD0004\n# written by spectravol\ntype: {type_name}\ndimension: 3\nsizes: {} {} {}\n{geometry}\
         encoding: {}\nendian: little\n\n",
        dims[0],
        dims[1],
        dims[2],
        if gzip { "gzip" } else { "raw" }
    )
    .into_bytes();
    if gzip {
        let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        // Writing to a Vec cannot fail.
        let _ = enc.write_all(data);
        out.extend(enc.finish().unwrap_or_default());
    } else {
        out.extend_from_slice(data);
    }
    out
}
