//! Reader tests: round trips of files written here, bad files, and proptest fuzzing of each parser.

use super::datadir::DataDir;
use super::nifti::{read_nifti, write_nifti};
use super::nrrd::{read_nrrd, write_nrrd};
use super::*;
use proptest::prelude::*;
use std::io::Write;

fn limits() -> ReadLimits {
    ReadLimits {
        max_bytes: 1 << 20,
        max_voxels: 1 << 20,
        max_dim: 256,
    }
}

fn le_i16(v: &[i16]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn gzip(data: &[u8]) -> Vec<u8> {
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    enc.write_all(data).unwrap();
    enc.finish().unwrap()
}

fn tmpdir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("spectravol-formats-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A gzip NRRD of 2x2x2 u8 voxels after `skip` zero bytes in the decompressed stream, with `byte skip: {skip}`.
fn nrrd_gzip_with_byte_skip(skip: usize) -> Vec<u8> {
    let mut stream = vec![0u8; skip];
    stream.extend(1..=8u8);
    let mut file = format!("NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: gzip\nbyte skip: {skip}\n\n")
        .into_bytes();
    file.extend(gzip(&stream));
    file
}

#[test]
fn nrrd_gzip_byte_skip_is_bounded() {
    // Within the limit (1 MiB of decompressed data here): skipped.
    let v = read_nrrd(&nrrd_gzip_with_byte_skip(1000), &limits(), None).unwrap();
    assert_eq!(v.voxels, VoxelData::U8((1..=8).collect()));
    // Past it: refused before inflating anything, even though the stream really holds that many bytes.
    let err = read_nrrd(&nrrd_gzip_with_byte_skip(2 << 20), &limits(), None).unwrap_err();
    assert!(
        matches!(&err, FormatError::Header { key, .. } if key == "byte skip"),
        "{err}"
    );
    assert!(err.to_string().contains("limit"), "{err}");
    // A skip of a billion gigabytes over a few bytes of gzip: refused, not inflated.
    let mut bomb =
        b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: gzip\nbyte skip: 1000000000000000000\n\n"
            .to_vec();
    bomb.extend(gzip(&[0u8; 64]));
    let err = read_nrrd(&bomb, &limits(), None).unwrap_err();
    assert!(
        matches!(&err, FormatError::Header { key, .. } if key == "byte skip"),
        "{err}"
    );
}

#[test]
fn raw_all_dtypes_and_endianness() {
    let p = |dtype, endian| RawParams {
        dims: [2, 1, 1],
        spacing: [1.0, 2.0, 3.0],
        dtype,
        endian,
    };
    let v = read_raw(vec![1, 0, 0, 1], p(SourceDtype::U16, Endian::Big), &limits()).unwrap();
    assert_eq!(v.voxels, VoxelData::U16(vec![256, 1]));
    let v = read_raw(le_i16(&[-1000, 1000]), p(SourceDtype::I16, Endian::Little), &limits()).unwrap();
    assert_eq!(v.value_range, [-32768.0, 32767.0]);
    let f: Vec<u8> = [-1.5f32, 2.5].iter().flat_map(|x| x.to_be_bytes()).collect();
    let v = read_raw(f, p(SourceDtype::F32, Endian::Big), &limits()).unwrap();
    assert_eq!((v.voxels, v.value_range), (VoxelData::U16(vec![0, 65535]), [-1.5, 2.5]));
    assert!(matches!(
        read_raw(vec![0; 3], p(SourceDtype::U16, Endian::Little), &limits()),
        Err(FormatError::Length {
            expected: 4,
            actual: 3,
            ..
        })
    ));
    let huge = RawParams {
        dims: [256, 256, 256],
        ..p(SourceDtype::U8, Endian::Little)
    };
    assert!(matches!(
        read_raw(vec![], huge, &limits()),
        Err(FormatError::Limit { .. })
    ));
}

#[test]
fn nrrd_raw_and_gzip_round_trip() {
    let data = le_i16(&[-1024, 0, 1000, 3071, 5, 6, 7, 8]);
    for gz in [false, true] {
        let file = write_nrrd("short", [2, 2, 2], [0.5, 0.5, 2.0], &data, gz);
        let v = read_nrrd(&file, &limits(), None).unwrap();
        assert_eq!(v.dims, [2, 2, 2]);
        assert_eq!(v.spacing, [0.5, 0.5, 2.0]);
        assert_eq!(v.dtype, SourceDtype::I16);
        let VoxelData::U16(s) = &v.voxels else {
            panic!("u16 expected")
        };
        assert_eq!(s[0], (-1024i32 + 32768) as u16);
    }
    // space directions give the spacing as vector lengths.
    let file = b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 1 1 2\nspace: left-posterior-superior\n\
        space directions: (0,-3,0) (0.6,0,0.8) (0,0,2.5)\nencoding: raw\n\n\x01\x02";
    let v = read_nrrd(file, &limits(), None).unwrap();
    // In RAS+ axis 0 runs anterior (y) and axis 1 nearest to -x (53° off, beyond 45: z is taken by axis 2).
    assert_eq!(v.spacing, [1.0, 3.0, 2.5]);
    assert_eq!(v.dims, [1, 1, 2]);
    assert_eq!(v.voxels, VoxelData::U8(vec![1, 2]));
    assert_eq!(v.orientation.describe(), "RAS (oblique, up to 53.1° approximated)");
}

#[test]
fn nrrd_bad_headers_name_the_field() {
    let ok = write_nrrd("uchar", [2, 1, 1], [1.0; 3], &[1, 2], false);
    let text = String::from_utf8(ok.clone()).unwrap();
    let cases = [
        (text.replace("type: uchar", "type: quaternion"), "`type`"),
        (text.replace("sizes: 2 1 1", "sizes: 2 1"), "`sizes`"),
        (
            text.replace("sizes: 2 1 1", "sizes: 99999999 99999999 99999999"),
            "outside",
        ),
        (text.replace("encoding: raw", "encoding: bzip2"), "encoding"),
        (text.replace("dimension: 3\n", ""), "`dimension`"),
        (
            text.replace("type: uchar", "type: short")
                .replace("endian: little\n", ""),
            "`endian`",
        ),
    ];
    for (file, needle) in cases {
        let e = read_nrrd(file.as_bytes(), &limits(), None).unwrap_err().to_string();
        assert!(e.contains(needle), "{e} should mention {needle}");
    }
    // Truncated and over-long data.
    assert!(matches!(
        read_nrrd(&ok[..ok.len() - 1], &limits(), None),
        Err(FormatError::Length { .. })
    ));
    let mut long = ok.clone();
    long.push(0);
    assert!(matches!(
        read_nrrd(&long, &limits(), None),
        Err(FormatError::Length { .. })
    ));
    // Detached headers are refused without a data directory.
    let det = text.replace("encoding: raw\n", "encoding: raw\ndata file: x.raw\n");
    let e = read_nrrd(det.as_bytes(), &limits(), None).unwrap_err().to_string();
    assert!(e.contains("data file"), "{e}");
}

#[test]
fn gzip_bomb_stops_at_the_header_size() {
    // 64 MiB of zeros compresses to ~64 KiB; the header promises 8 bytes.
    let zeros = vec![0u8; 64 << 20];
    let mut file = b"NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: gzip\n\n".to_vec();
    file.extend(gzip(&zeros));
    assert!(matches!(
        read_nrrd(&file, &limits(), None),
        Err(FormatError::TrailingData { expected: 8, .. })
    ));
    // The same for .nii.gz: the header says 8 voxels, the stream holds far more.
    let mut nii = write_nifti([2, 2, 2], [1.0; 3], 2, 8, 0.0, 0.0, &[]);
    nii.extend(&zeros);
    assert!(matches!(
        read_nifti(&gzip(&nii), &limits()),
        Err(FormatError::TrailingData { .. })
    ));
}

#[test]
fn nifti_types_scaling_and_gzip() {
    let data = le_i16(&[0, 100, 200, 300]);
    // CT-style scaling: HU = raw - 1024.
    let file = write_nifti([2, 2, 1], [0.7, 0.7, 3.0], 4, 16, 1.0, -1024.0, &data);
    for f in [file.clone(), gzip(&file)] {
        let v = read_nifti(&f, &limits()).unwrap();
        assert_eq!(v.dims, [2, 2, 1]);
        assert_eq!(v.spacing, [0.7, 0.7, 3.0]);
        assert_eq!(v.value_range, [-1024.0, -724.0]);
        assert_eq!(v.voxels, VoxelData::U16(vec![0, 21845, 43690, 65535]));
    }
    // No scaling (slope 0): i16 keeps the full-scale range.
    let v = read_nifti(&write_nifti([2, 2, 1], [1.0; 3], 4, 16, 0.0, 0.0, &data), &limits()).unwrap();
    assert_eq!(v.value_range, [-32768.0, 32767.0]);
    // f32 and u8 (scaled u8 becomes u16 in the dataset).
    let f: Vec<u8> = [0.5f32, 1.5].iter().flat_map(|x| x.to_le_bytes()).collect();
    let v = read_nifti(&write_nifti([2, 1, 1], [1.0; 3], 16, 32, 2.0, 0.0, &f), &limits()).unwrap();
    assert_eq!(v.value_range, [1.0, 3.0]);
    let v = read_nifti(&write_nifti([2, 1, 1], [1.0; 3], 2, 8, 0.0, 0.0, &[3, 4]), &limits()).unwrap();
    assert_eq!(v.voxels, VoxelData::U8(vec![3, 4]));
    let v = read_nifti(&write_nifti([2, 1, 1], [1.0; 3], 2, 8, 0.5, 0.0, &[3, 4]), &limits()).unwrap();
    assert_eq!(
        crate::service::datasets::NewDataset::from_file(v, "x".into()).dtype,
        SourceDtype::U16
    );
    let i: Vec<u8> = [-5i32, 70000].iter().flat_map(|x| x.to_le_bytes()).collect();
    let v = read_nifti(&write_nifti([2, 1, 1], [1.0; 3], 8, 32, 0.0, 0.0, &i), &limits()).unwrap();
    assert_eq!(v.value_range, [-5.0, 70000.0]);
}

#[test]
fn nifti_bad_headers() {
    let ok = write_nifti([2, 1, 1], [1.0; 3], 2, 8, 0.0, 0.0, &[3, 4]);
    let e = |f: &[u8]| read_nifti(f, &limits()).unwrap_err().to_string();
    assert!(e(&ok[..100]).contains("ends inside the header"));
    assert!(matches!(
        read_nifti(&ok[..353], &limits()),
        Err(FormatError::Length { .. })
    ));
    let mut bad = ok.clone();
    bad[70] = 128; // RGB
    assert!(e(&bad).contains("datatype 128"));
    let mut bad = ok.clone();
    bad[72] = 16;
    assert!(e(&bad).contains("`bitpix`"));
    let mut bad = ok.clone();
    bad[42..44].copy_from_slice(&(-3i16).to_le_bytes());
    assert!(e(&bad).contains("`dim[1]`"));
    let mut bad = ok.clone();
    bad[344..348].copy_from_slice(b"ni1\0");
    assert!(e(&bad).contains("header/image pair"));
    let mut bad = ok.clone();
    bad[108..112].copy_from_slice(&1e30f32.to_le_bytes());
    assert!(e(&bad).contains("`vox_offset`"));
    let mut bad = ok;
    bad[0] = 0;
    assert!(e(&bad).contains("`sizeof_hdr`"));
}

#[test]
fn nifti_big_endian() {
    let mut h = write_nifti([2, 1, 1], [1.0; 3], 512, 16, 0.0, 0.0, &[1, 0, 0, 2]);
    // Byte-swap every multi-byte header field used by the reader.
    let swap = |h: &mut Vec<u8>, o: usize, n: usize| h[o..o + n].reverse();
    swap(&mut h, 0, 4);
    for i in 0..8 {
        swap(&mut h, 40 + 2 * i, 2);
        swap(&mut h, 76 + 4 * i, 4);
    }
    for o in [70, 72] {
        swap(&mut h, o, 2);
    }
    for o in [108, 112, 116] {
        swap(&mut h, o, 4);
    }
    let v = read_nifti(&h, &limits()).unwrap();
    assert_eq!(v.voxels, VoxelData::U16(vec![256, 2]));
}

// ---------------------------------------------------------------------------------------------------------------
// Orientation: one physical volume (in RAS+ canonical order) stored under different orientations must read back
// identically: every voxel, the bright corner included, at its canonical position, with the spacing permuted along.

/// The canonical volume: 4 x 3 x 2 voxels at 0.5 x 1 x 2 mm, voxel (x, y, z) = 1 + x + 4 y + 12 z, except the
/// right-anterior-superior corner (3, 2, 1), which is 255.
pub(crate) const CANON_DIMS: [u32; 3] = [4, 3, 2];
pub(crate) const CANON_SPACING: [f32; 3] = [0.5, 1.0, 2.0];

pub(crate) fn canonical_voxels() -> Vec<u8> {
    let n = CANON_DIMS.iter().product::<u32>();
    (0..n).map(|i| if i == n - 1 { 255 } else { (i + 1) as u8 }).collect()
}

/// A file layout for index axes that run along RAS+ axis `perm[a]`, reversed when `flip[a]`: the file dims, the
/// file spacing, the voxels in file order and the RAS+ direction (times spacing) of each file axis.
pub(crate) fn file_layout(perm: [usize; 3], flip: [bool; 3]) -> ([u32; 3], [f32; 3], Vec<u8>, [[f64; 3]; 3]) {
    let canon = canonical_voxels();
    let dims: [u32; 3] = std::array::from_fn(|a| CANON_DIMS[perm[a]]);
    let spacing: [f32; 3] = std::array::from_fn(|a| CANON_SPACING[perm[a]]);
    let mut data = Vec::new();
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let idx = [i, j, k];
                let mut w = [0u32; 3];
                for a in 0..3 {
                    w[perm[a]] = if flip[a] { dims[a] - 1 - idx[a] } else { idx[a] };
                }
                data.push(canon[(w[0] + CANON_DIMS[0] * (w[1] + CANON_DIMS[1] * w[2])) as usize]);
            }
        }
    }
    let directions = std::array::from_fn(|a| {
        let mut d = [0.0; 3];
        d[perm[a]] = f64::from(spacing[a]) * if flip[a] { -1.0 } else { 1.0 };
        d
    });
    (dims, spacing, data, directions)
}

pub(crate) fn check_canonical(v: &VolumeFile, what: &str) {
    assert_eq!(v.dims, CANON_DIMS, "{what}: dims");
    assert_eq!(v.spacing, CANON_SPACING, "{what}: spacing");
    assert_eq!(v.voxels, VoxelData::U8(canonical_voxels()), "{what}: voxels");
    assert_eq!(v.orientation.describe(), "RAS", "{what}");
}

/// Layouts: as stored (RAS), x and y reversed (LPS-like), every axis reversed, and permutations with flips.
pub(crate) const LAYOUTS: [([usize; 3], [bool; 3]); 6] = [
    ([0, 1, 2], [false, false, false]),
    ([0, 1, 2], [true, true, false]),
    ([0, 1, 2], [true, true, true]),
    ([2, 0, 1], [false, true, false]),
    ([1, 2, 0], [true, false, true]),
    ([0, 2, 1], [false, true, true]),
];

fn lps(d: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    d.map(|v| [-v[0], -v[1], v[2]])
}

#[test]
fn nrrd_orientation_ras_lps_las_permuted_and_flipped() {
    for (perm, flip) in LAYOUTS {
        let (dims, _, data, ras) = file_layout(perm, flip);
        let las = ras.map(|v| [-v[0], v[1], v[2]]);
        for (space, dirs) in [
            ("right-anterior-superior", ras),
            ("RAS", ras),
            ("left-posterior-superior", lps(ras)),
            ("LPS", lps(ras)),
            ("left-anterior-superior", las),
        ] {
            for gz in [false, true] {
                let file = nrrd::write_nrrd_oriented("uchar", dims, space, dirs, &data, gz);
                let v = read_nrrd(&file, &limits(), None).unwrap();
                check_canonical(&v, &format!("{space} {perm:?} {flip:?}"));
            }
        }
    }
    // Without `space` (or with a non-anatomical one) the file order is kept; spacing still from the directions.
    let (dims, spacing, data, ras) = file_layout([2, 0, 1], [false, true, false]);
    let file = nrrd::write_nrrd_oriented("uchar", dims, "RAS", ras, &data, false);
    let text = String::from_utf8(file[..file.len() - data.len()].to_vec()).unwrap();
    for header in [
        text.replace("space: RAS\n", ""),
        text.replace("space: RAS", "space: scanner-xyz"),
    ] {
        let file = [header.as_bytes(), &data].concat();
        let v = read_nrrd(&file, &limits(), None).unwrap();
        assert_eq!((v.dims, v.spacing), (dims, spacing));
        assert_eq!(v.voxels, VoxelData::U8(data.clone()));
        assert_eq!(v.orientation.describe(), "file order");
    }
    // Degenerate directions: file order too.
    let flat = [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
    let v = read_nrrd(
        &nrrd::write_nrrd_oriented("uchar", dims, "LPS", flat, &data, false),
        &limits(),
        None,
    )
    .unwrap();
    assert_eq!((v.dims, v.orientation.describe()), (dims, "file order".to_string()));
    // A 2-D image: the third axis is the normal of the two (here a coronal image: i right-to-left, j downwards).
    let file = b"NRRD0004\ntype: uchar\ndimension: 2\nsizes: 2 3\nspace: RAS\n\
        space directions: (-1,0,0) (0,0,-2)\nencoding: raw\n\n\x01\x02\x03\x04\x05\x06";
    let v = read_nrrd(file, &limits(), None).unwrap();
    assert_eq!((v.dims, v.spacing), ([2, 1, 3], [1.0, 1.0, 2.0]));
    assert_eq!(v.voxels, VoxelData::U8(vec![6, 5, 4, 3, 2, 1]));
}

#[test]
fn nifti_orientation_sform_qform_and_none() {
    use super::nifti::{write_nifti_oriented, NiftiTransform};
    for (perm, flip) in LAYOUTS {
        let (dims, spacing, data, ras) = file_layout(perm, flip);
        let d16 = dims.map(|d| d as u16);
        // sform rows: srow_x = (x of column 0, 1, 2; offset).
        let rows: [[f32; 4]; 3] = std::array::from_fn(|r| [ras[0][r] as f32, ras[1][r] as f32, ras[2][r] as f32, 7.0]);
        let file = write_nifti_oriented(d16, spacing, 2, 8, 0.0, 0.0, NiftiTransform::Sform(rows), &data);
        for f in [file.clone(), gzip(&file)] {
            check_canonical(&read_nifti(&f, &limits()).unwrap(), &format!("sform {perm:?} {flip:?}"));
        }
    }
    // qform: 90° about z (i -> +y, j -> -x), and qfac -1 reverses k (-> -z).
    let (dims, spacing, data, _) = file_layout([1, 0, 2], [false, true, true]);
    let d16 = dims.map(|d| d as u16);
    let q = NiftiTransform::Qform([0.0, 0.0, std::f32::consts::FRAC_1_SQRT_2], -1.0);
    let file = write_nifti_oriented(d16, spacing, 2, 8, 0.0, 0.0, q, &data);
    check_canonical(&read_nifti(&file, &limits()).unwrap(), "qform");
    // The sform wins over the qform when both are set.
    let mut both = write_nifti_oriented(
        d16,
        spacing,
        2,
        8,
        0.0,
        0.0,
        NiftiTransform::Qform([0.0; 3], 1.0),
        &data,
    );
    let (_, _, _, ras) = file_layout([1, 0, 2], [false, true, true]);
    let rows: [[f32; 4]; 3] = std::array::from_fn(|r| [ras[0][r] as f32, ras[1][r] as f32, ras[2][r] as f32, 0.0]);
    let with_sform = write_nifti_oriented(d16, spacing, 2, 8, 0.0, 0.0, NiftiTransform::Sform(rows), &data);
    both[254..256].copy_from_slice(&with_sform[254..256]);
    both[280..328].copy_from_slice(&with_sform[280..328]);
    check_canonical(&read_nifti(&both, &limits()).unwrap(), "sform over qform");
    // No transform (both codes 0): file order, as stored.
    let v = read_nifti(&write_nifti(d16, spacing, 2, 8, 0.0, 0.0, &data), &limits()).unwrap();
    assert_eq!(
        (v.dims, v.spacing, v.voxels),
        (dims, spacing, VoxelData::U8(data.clone()))
    );
    assert_eq!(v.orientation.describe(), "file order");
    // A degenerate or non-finite sform: file order.
    for rows in [
        [[0.0f32; 4]; 3],
        [[f32::NAN, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]],
    ] {
        let f = write_nifti_oriented(d16, spacing, 2, 8, 0.0, 0.0, NiftiTransform::Sform(rows), &data);
        let v = read_nifti(&f, &limits()).unwrap();
        assert_eq!((v.dims, v.orientation.describe()), (dims, "file order".to_string()));
    }
    // An oblique sform (20° about x) is approximated by the nearest axes and says so.
    let (s, c) = 20f32.to_radians().sin_cos();
    let rows = [[0.5, 0.0, 0.0, 0.0], [0.0, c, -2.0 * s, 0.0], [0.0, s, 2.0 * c, 0.0]];
    let f = write_nifti_oriented(
        [4, 3, 2],
        CANON_SPACING,
        2,
        8,
        0.0,
        0.0,
        NiftiTransform::Sform(rows),
        &canonical_voxels(),
    );
    let v = read_nifti(&f, &limits()).unwrap();
    assert_eq!(v.voxels, VoxelData::U8(canonical_voxels()));
    assert_eq!(v.orientation.describe(), "RAS (oblique, up to 20.0° approximated)");
}

#[test]
fn data_dir_lists_reads_and_refuses_escapes() {
    let base = tmpdir("dd");
    let root = base.join("data");
    std::fs::create_dir_all(root.join("sub")).unwrap();
    std::fs::write(
        base.join("secret.nii"),
        write_nifti([1, 1, 1], [1.0; 3], 2, 8, 0.0, 0.0, &[9]),
    )
    .unwrap();
    std::fs::write(
        root.join("a.nrrd"),
        write_nrrd("uchar", [2, 1, 1], [1.0; 3], &[1, 2], false),
    )
    .unwrap();
    std::fs::write(
        root.join("sub/b.nii"),
        write_nifti([1, 1, 1], [1.0; 3], 2, 8, 0.0, 0.0, &[7]),
    )
    .unwrap();
    std::fs::write(root.join("notes.txt"), "x").unwrap();
    // Detached header with its data next to it, and one whose data file points outside.
    std::fs::write(root.join("sub/c.raw"), [5u8, 6]).unwrap();
    let nhdr = "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 1 1\nencoding: raw\ndata file: c.raw\n";
    std::fs::write(root.join("sub/c.nhdr"), nhdr).unwrap();
    std::fs::write(base.join("outside.raw"), [1u8, 1]).unwrap();
    std::fs::write(root.join("evil.nhdr"), nhdr.replace("c.raw", "../outside.raw")).unwrap();
    std::fs::write(root.join("abs.nhdr"), nhdr.replace("c.raw", "/etc/hostname")).unwrap();
    #[cfg(unix)]
    std::os::unix::fs::symlink(base.join("secret.nii"), root.join("link.nii")).unwrap();

    let dd = DataDir::open(&root).unwrap();
    assert_eq!(
        dd.list(),
        ["a.nrrd", "abs.nhdr", "evil.nhdr", "sub/b.nii", "sub/c.nhdr"]
    );
    assert_eq!(dd.read("a.nrrd", &limits()).unwrap().voxels, VoxelData::U8(vec![1, 2]));
    assert_eq!(dd.read("sub/b.nii", &limits()).unwrap().voxels, VoxelData::U8(vec![7]));
    assert_eq!(
        dd.read("sub/c.nhdr", &limits()).unwrap().voxels,
        VoxelData::U8(vec![5, 6])
    );
    for rel in [
        "../secret.nii",
        "sub/../../secret.nii",
        "link.nii",
        "evil.nhdr",
        "abs.nhdr",
    ] {
        assert!(
            matches!(dd.read(rel, &limits()), Err(FormatError::OutsideDataDir(_))),
            "{rel} must be refused"
        );
    }
    assert!(matches!(
        dd.resolve(base.join("secret.nii").to_str().unwrap()),
        Err(FormatError::OutsideDataDir(_))
    ));
    let _ = std::fs::remove_dir_all(&base);
}

// ---------------------------------------------------------------------------------------------------------------
// Fuzzing: mutated valid files (truncation, byte flips, inserted bytes) must give Ok or Err, never panic, and an Ok
// volume must agree with its dims. The small limits bound what any mutated header can make a reader allocate.

#[derive(Debug, Clone)]
enum Mutation {
    Truncate(usize),
    Flip(usize, u8),
    Insert(usize, u8),
    /// Overwrite 2 bytes with a large value (huge dims, offsets).
    Big(usize),
}

fn mutations() -> impl Strategy<Value = Vec<Mutation>> {
    prop::collection::vec(
        prop_oneof![
            any::<usize>().prop_map(Mutation::Truncate),
            (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Flip(i, b)),
            (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Insert(i, b)),
            any::<usize>().prop_map(Mutation::Big),
        ],
        1..4,
    )
}

fn mutate(mut f: Vec<u8>, ms: &[Mutation]) -> Vec<u8> {
    for m in ms {
        if f.is_empty() {
            break;
        }
        match *m {
            Mutation::Truncate(i) => f.truncate(i % f.len()),
            Mutation::Flip(i, b) => {
                let n = f.len();
                f[i % n] ^= b | 1;
            }
            Mutation::Insert(i, b) => f.insert(i % (f.len() + 1), b),
            Mutation::Big(i) => {
                let i = i % f.len();
                f[i] = 0xff;
                if i + 1 < f.len() {
                    f[i + 1] = 0x7f;
                }
            }
        }
    }
    f
}

fn consistent(r: Result<VolumeFile, FormatError>) -> Result<(), TestCaseError> {
    if let Ok(v) = r {
        let n: u64 = v.dims.iter().map(|d| u64::from(*d)).product();
        prop_assert_eq!(n, v.voxels.len() as u64);
        prop_assert!(n <= limits().max_voxels);
        prop_assert!(v.value_range[0] <= v.value_range[1]);
    }
    Ok(())
}

fn nrrd_seed(gz: bool) -> Vec<u8> {
    write_nrrd(
        "short",
        [4, 3, 2],
        [0.5, 1.0, 2.0],
        &le_i16(&(0..24).collect::<Vec<_>>()),
        gz,
    )
}

fn nifti_seed() -> Vec<u8> {
    let f: Vec<u8> = (0..24).flat_map(|i| (i as f32).to_le_bytes()).collect();
    write_nifti([4, 3, 2], [0.5, 1.0, 2.0], 16, 32, 1.0, -3.0, &f)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn fuzz_nrrd_raw(ms in mutations()) {
        consistent(read_nrrd(&mutate(nrrd_seed(false), &ms), &limits(), None))?;
    }

    #[test]
    fn fuzz_nrrd_gzip(ms in mutations()) {
        consistent(read_nrrd(&mutate(nrrd_seed(true), &ms), &limits(), None))?;
    }

    #[test]
    fn fuzz_nrrd_oriented(ms in mutations()) {
        let (dims, _, data, ras) = file_layout([2, 0, 1], [true, false, true]);
        let seed = nrrd::write_nrrd_oriented("uchar", dims, "left-posterior-superior", lps(ras), &data, false);
        consistent(read_nrrd(&mutate(seed, &ms), &limits(), None))?;
    }

    #[test]
    fn fuzz_nifti_oriented(ms in mutations()) {
        use super::nifti::{write_nifti_oriented, NiftiTransform};
        let (dims, spacing, data, _) = file_layout([1, 0, 2], [false, true, true]);
        let q = NiftiTransform::Qform([0.0, 0.0, std::f32::consts::FRAC_1_SQRT_2], -1.0);
        let seed = write_nifti_oriented(dims.map(|d| d as u16), spacing, 2, 8, 0.0, 0.0, q, &data);
        consistent(read_nifti(&mutate(seed, &ms), &limits()))?;
    }

    #[test]
    fn fuzz_nifti(ms in mutations()) {
        consistent(read_nifti(&mutate(nifti_seed(), &ms), &limits()))?;
    }

    #[test]
    fn fuzz_nifti_gz(ms in mutations()) {
        consistent(read_nifti(&mutate(gzip(&nifti_seed()), &ms), &limits()))?;
    }

    #[test]
    fn fuzz_raw(len in 0usize..64, dims in prop::array::uniform3(0u32..5000), dtype in 0usize..4, big: bool) {
        let dtype = [SourceDtype::U8, SourceDtype::U16, SourceDtype::I16, SourceDtype::F32][dtype];
        let endian = if big { Endian::Big } else { Endian::Little };
        let p = RawParams { dims, spacing: [1.0; 3], dtype, endian };
        consistent(read_raw(vec![7; len], p, &limits()))?;
    }

    #[test]
    fn fuzz_nrrd_header_text(s in "NRRD0004\n(type: (uchar|short|float|double)\n)?(dimension: [0-9]{1,3}\n)?(sizes: [0-9 ]{0,30}\n)?(spacings: [-0-9. a-z]{0,20}\n)?(space: (RAS|LPS|left-anterior-superior|scanner-xyz)\n)?(space directions: [-0-9(),. a-z]{0,40}\n)?(encoding: (raw|gzip|ascii)\n)?(endian: (little|big)\n)?(byte skip: -?[0-9]{1,12}\n)?(line skip: [0-9]{1,12}\n)?\n[\x00-\x7f]{0,64}") {
        consistent(read_nrrd(s.as_bytes(), &limits(), None))?;
    }
}
