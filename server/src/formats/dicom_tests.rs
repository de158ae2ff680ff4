//! DICOM reader tests: series written here with dicom-object, bad files, the data directory, and proptest fuzzing.

use super::datadir::DataDir;
use super::dicom::{read_dicom, read_series, uids, write_dicom, SliceSpec};
use super::*;
use proptest::prelude::*;

fn limits() -> ReadLimits {
    ReadLimits {
        max_bytes: 1 << 20,
        max_voxels: 1 << 20,
        max_dim: 256,
    }
}

const W: u16 = 16;
const H: u16 = 12;
const N: usize = 8;

/// Slice `k` of a 16x12x8 CT: stored value 1024 + 100 k + x, so with intercept -1024 it is 100 k + x HU.
fn ct_slice(k: usize) -> SliceSpec {
    let px: Vec<i16> = (0..usize::from(W * H))
        .map(|i| 1024 + 100 * k as i16 + (i % usize::from(W)) as i16)
        .collect();
    SliceSpec {
        // Instance numbers run against the positions: the sort must use the positions.
        instance: Some(100 - k as i32),
        position: Some([-20.0, 30.0, 10.0 + 2.5 * k as f64]),
        pixel_spacing: Some([0.7, 0.5]),
        rescale: Some((1.0, -1024.0)),
        ..SliceSpec::ct(H, W, &px)
    }
}

/// The series' files, in shuffled order.
fn ct_series() -> Vec<(String, Vec<u8>)> {
    [5, 2, 7, 0, 3, 6, 1, 4]
        .iter()
        .map(|&k| (format!("IM{k:04}.dcm"), write_dicom(&ct_slice(k)).unwrap()))
        .collect()
}

fn tar_of(files: &[(String, Vec<u8>)]) -> Vec<u8> {
    let mut b = tar::Builder::new(Vec::new());
    let mut dir = tar::Header::new_ustar();
    dir.set_entry_type(tar::EntryType::Directory);
    dir.set_size(0);
    dir.set_mode(0o755);
    dir.set_cksum();
    b.append_data(&mut dir, "series/", &[][..]).unwrap();
    let mut add = |name: &str, data: &[u8]| {
        let mut h = tar::Header::new_ustar();
        h.set_size(data.len() as u64);
        h.set_mode(0o644);
        h.set_cksum();
        b.append_data(&mut h, format!("series/{name}"), data).unwrap();
    };
    add("README.txt", b"not a slice");
    for (name, data) in files {
        add(name, data);
    }
    b.into_inner().unwrap()
}

/// HU of voxel `i`, from the stored u16 and the value range.
fn hu(v: &VolumeFile, i: usize) -> f64 {
    let VoxelData::U16(s) = &v.voxels else {
        panic!("u16 expected")
    };
    let [lo, hi] = v.value_range;
    lo + f64::from(s[i]) / 65535.0 * (hi - lo)
}

pub(crate) fn check_ct(v: &VolumeFile) {
    assert_eq!(v.dims, [16, 12, 8]);
    assert_eq!(v.spacing, [0.5, 0.7, 2.5]);
    assert_eq!(v.dtype, SourceDtype::I16);
    assert_eq!(v.units.as_deref(), Some("HU"));
    assert_eq!(v.value_range, [0.0, 715.0]);
    // Axial LPS slices: rows run to the patient's left and columns to posterior, so in RAS+ both are reversed:
    // canonical x = W - 1 - column.
    assert_eq!(v.orientation.describe(), "RAS");
    let slice = usize::from(W * H);
    for k in 0..N {
        for x in [0usize, 5, 15] {
            let got = hu(v, k * slice + 3 * usize::from(W) + x);
            let column = usize::from(W) - 1 - x;
            assert!(
                (got - (100 * k + column) as f64).abs() < 0.02,
                "slice {k} x {x}: {got} HU"
            );
        }
    }
}

#[test]
fn dicom_ct_series_sorted_by_position_in_hounsfield_units() {
    let v = read_series(ct_series(), &limits()).unwrap();
    check_ct(&v);
    // The same as a tar upload (with a directory entry and a README that are skipped).
    let v = read_dicom(tar_of(&ct_series()), &limits()).unwrap();
    check_ct(&v);
    // Reversed normal (column direction flipped): slices run the other way along z.
    let files: Vec<_> = (0..N)
        .map(|k| {
            let s = SliceSpec {
                orientation: Some([1.0, 0.0, 0.0, 0.0, -1.0, 0.0]),
                ..ct_slice(k)
            };
            (format!("{k}"), write_dicom(&s).unwrap())
        })
        .collect();
    let reversed = read_series(files, &limits()).unwrap();
    // In RAS+ both land the same way round: x from the right, z from the feet (the values do not depend on the
    // row, which is the one axis the two series run oppositely along in the patient).
    let standard = read_series(ct_series(), &limits()).unwrap();
    assert!((hu(&reversed, 0) - 15.0).abs() < 0.02, "{}", hu(&reversed, 0));
    assert_eq!(reversed.voxels, standard.voxels);
}

#[test]
fn dicom_instance_number_fallback_and_transfer_syntaxes() {
    // No positions: sorted by InstanceNumber, spaced by SpacingBetweenSlices; implicit VR little endian.
    let files: Vec<_> = (0..3)
        .rev()
        .map(|k| {
            let s = SliceSpec {
                transfer_syntax: uids::IMPLICIT_VR_LE,
                instance: Some(k),
                spacing_between_slices: Some(4.0),
                ..SliceSpec::ct(1, 2, &[k as i16, 7])
            };
            (format!("{k}"), write_dicom(&s).unwrap())
        })
        .collect();
    let v = read_series(files, &limits()).unwrap();
    assert_eq!((v.dims, v.spacing), ([2, 1, 3], [1.0, 1.0, 4.0]));
    // Unscaled i16 keeps the full-scale range, no units.
    assert_eq!((v.value_range, v.units.clone()), ([-32768.0, 32767.0], None));
    let VoxelData::U16(s) = &v.voxels else { panic!() };
    assert_eq!(
        s.iter().step_by(2).map(|x| *x as i32 - 32768).collect::<Vec<_>>(),
        [0, 1, 2]
    );

    // Explicit VR big endian, 12 of 16 bits stored, signed: the top bits are garbage and get sign-extended.
    let raw: Vec<i16> = vec![0x0FFF_u16 as i16 | 0x7000, 0x0005 | 0x5000, 0x0800 | 0x3000];
    let s = SliceSpec {
        transfer_syntax: uids::EXPLICIT_VR_BE,
        bits_stored: 12,
        ..SliceSpec::ct(1, 3, &raw)
    };
    let v = read_series(vec![("be".into(), write_dicom(&s).unwrap())], &limits()).unwrap();
    let VoxelData::U16(s) = &v.voxels else { panic!() };
    // One axial slice in LPS: the row (patient left) is reversed into RAS+.
    assert_eq!(s.iter().map(|x| *x as i32 - 32768).collect::<Vec<_>>(), [-2048, 5, -1]);

    // 8-bit unsigned MR slice, odd length (padded to even in the file).
    let s = SliceSpec {
        modality: "MR",
        bits_allocated: 8,
        bits_stored: 8,
        signed: false,
        pixels: vec![1, 2, 3],
        orientation: None,
        ..SliceSpec::ct(1, 3, &[])
    };
    let v = read_dicom(write_dicom(&s).unwrap(), &limits()).unwrap();
    assert_eq!((v.dims, v.voxels.clone()), ([3, 1, 1], VoxelData::U8(vec![1, 2, 3])));
}

/// One series per layout: slices with the given row/column directions (LPS), positioned along their normal.
fn oriented_series(r: [f64; 3], c: [f64; 3], perm: [usize; 3], flip: [bool; 3]) -> Vec<(String, Vec<u8>)> {
    use super::tests::file_layout;
    let (dims, spacing, data, _) = file_layout(perm, flip);
    let n = [
        r[1] * c[2] - r[2] * c[1],
        r[2] * c[0] - r[0] * c[2],
        r[0] * c[1] - r[1] * c[0],
    ];
    let slice = (dims[0] * dims[1]) as usize;
    (0..dims[2] as usize)
        .rev()
        .map(|k| {
            let dz = f64::from(spacing[2]) * k as f64;
            let s = SliceSpec {
                modality: "MR",
                bits_allocated: 8,
                bits_stored: 8,
                signed: false,
                pixels: data[k * slice..(k + 1) * slice].to_vec(),
                instance: Some(k as i32),
                position: Some([5.0 + dz * n[0], -3.0 + dz * n[1], 40.0 + dz * n[2]]),
                orientation: Some([r[0], r[1], r[2], c[0], c[1], c[2]]),
                pixel_spacing: Some([f64::from(spacing[1]), f64::from(spacing[0])]),
                ..SliceSpec::ct(dims[1] as u16, dims[0] as u16, &[])
            };
            (format!("{k}"), write_dicom(&s).unwrap())
        })
        .collect()
}

#[test]
fn dicom_orientation_axial_coronal_sagittal_to_ras() {
    use super::tests::check_canonical;
    // (row direction, column direction) in LPS and where file axes (row, column, slice) land in RAS+.
    let cases = [
        // Axial: left, posterior, head -> x and y reversed.
        ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0, 1, 2], [true, true, false]),
        // Axial, stored right-to-left and anterior-to-posterior: already RAS in-plane (the normal is still the head).
        ([-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0, 1, 2], [false, false, false]),
        // Coronal: rows to the left, columns to the feet, slices (normal) posterior.
        ([1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0, 2, 1], [true, true, true]),
        // Sagittal: rows posterior, columns to the feet, slices (normal) to the right.
        ([0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [1, 2, 0], [true, true, false]),
    ];
    for (r, c, perm, flip) in cases {
        let v = read_series(oriented_series(r, c, perm, flip), &limits()).unwrap();
        check_canonical(&v, &format!("{r:?} {c:?}"));
    }
    // Ordered by InstanceNumber alone (no positions): file order.
    let files: Vec<_> = (0..2)
        .map(|k| {
            let s = SliceSpec {
                position: None,
                instance: Some(k),
                ..SliceSpec::ct(1, 2, &[k as i16, 7])
            };
            (format!("{k}"), write_dicom(&s).unwrap())
        })
        .collect();
    assert_eq!(
        read_series(files, &limits()).unwrap().orientation.describe(),
        "file order"
    );
}

#[test]
fn dicom_multi_frame() {
    let px: Vec<i16> = (0..4 * 3 * 5).collect();
    let s = SliceSpec {
        frames: Some(5),
        signed: false,
        spacing_between_slices: Some(3.0),
        pixel_spacing: Some([0.25, 0.5]),
        modality: "MR",
        ..SliceSpec::ct(3, 4, &px)
    };
    let v = read_dicom(write_dicom(&s).unwrap(), &limits()).unwrap();
    assert_eq!((v.dims, v.spacing), ([4, 3, 5], [0.5, 0.25, 3.0]));
    assert_eq!(v.dtype, SourceDtype::U16);
    assert_eq!(v.voxels, VoxelData::U16((0..60).collect()));
    // Multi-frame files in a series are refused.
    let f = write_dicom(&s).unwrap();
    let e = read_series(vec![("a".into(), f.clone()), ("b".into(), f)], &limits()).unwrap_err();
    assert!(matches!(e.root(), FormatError::Unsupported { .. }), "{e}");
}

#[test]
fn dicom_inconsistent_series_are_refused() {
    let mut files = ct_series();
    let px = vec![0i16; usize::from(W * (H + 1))];
    files[3].1 = write_dicom(&SliceSpec {
        position: Some([-20.0, 30.0, 100.0]),
        ..SliceSpec::ct(H + 1, W, &px)
    })
    .unwrap();
    let e = read_series(files, &limits()).unwrap_err();
    assert!(matches!(e, FormatError::Member { .. }), "{e:?}");
    assert!(
        e.to_string().contains("IM0000.dcm") && e.to_string().contains("`Rows`"),
        "{e}"
    );

    // A missing slice: non-uniform spacing.
    let mut files = ct_series();
    files.remove(1); // slice 2 of 0..8
    let e = read_series(files, &limits()).unwrap_err();
    assert!(e.to_string().contains("non-uniform slice spacing"), "{e}");
    // Two slices at one position.
    let mut files = ct_series();
    files[0] = files[1].clone();
    let e = read_series(files, &limits()).unwrap_err();
    assert!(e.to_string().contains("same position"), "{e}");
    // Another series.
    let mut files = ct_series();
    files[0].1 = write_dicom(&SliceSpec {
        series: "1.2.3".into(),
        ..ct_slice(5)
    })
    .unwrap();
    assert!(read_series(files, &limits())
        .unwrap_err()
        .to_string()
        .contains("`SeriesInstanceUID`"));
    // Neither positions nor instance numbers.
    let s = |v| ("x".to_string(), write_dicom(&SliceSpec::ct(1, 1, &[v])).unwrap());
    let e = read_series(vec![s(1), s(2)], &limits()).unwrap_err();
    assert!(e.to_string().contains("to be ordered"), "{e}");
}

#[test]
fn dicom_bad_files() {
    let good = write_dicom(&ct_slice(0)).unwrap();
    let one = |b: Vec<u8>| read_dicom(b, &limits());
    // Truncated pixel data: the declared length runs past the end of the file.
    let e = one(good[..good.len() - 10].to_vec()).unwrap_err();
    assert!(
        matches!(e, FormatError::Length { actual, .. } if actual + 10 == (W * H * 2) as u64),
        "{e:?}"
    );
    // Pixel data of the wrong size for Rows x Columns.
    let s = SliceSpec::ct(4, 4, &[0; 15]);
    let e = one(write_dicom(&s).unwrap()).unwrap_err();
    assert!(
        matches!(
            e,
            FormatError::Length {
                expected: 32,
                actual: 30,
                ..
            }
        ),
        "{e:?}"
    );
    // Absurd dims: a limit error before anything is assembled.
    let s = SliceSpec {
        frames: Some(65535),
        ..SliceSpec::ct(65535, 65535, &[0; 4])
    };
    assert!(matches!(one(write_dicom(&s).unwrap()), Err(FormatError::Limit { .. })));
    let s = SliceSpec::ct(200, 200, &[0; 4]);
    let big = ReadLimits {
        max_voxels: 1000,
        ..limits()
    };
    assert!(matches!(
        read_dicom(write_dicom(&s).unwrap(), &big),
        Err(FormatError::Limit { .. })
    ));
    // Too many files.
    let f = write_dicom(&ct_slice(0)).unwrap();
    let many = (0..300).map(|i| (format!("{i}"), f.clone())).collect();
    assert!(matches!(read_series(many, &limits()), Err(FormatError::Limit { .. })));
    // Not DICOM at all, and an empty tar.
    assert!(one(b"hello".to_vec())
        .unwrap_err()
        .to_string()
        .contains("neither a DICOM file"));
    assert!(one(tar_of(&[])).unwrap_err().to_string().contains("no DICOM files"));
}

/// Replaces the 20-byte (padded) explicit VR little endian UID in the meta group with another of the same length.
fn with_transfer_syntax(file: &[u8], uid: &[u8; 20]) -> Vec<u8> {
    let from = b"1.2.840.10008.1.2.1\0";
    let at = file.windows(20).position(|w| w == from).unwrap();
    let mut f = file.to_vec();
    f[at..at + 20].copy_from_slice(uid);
    f
}

#[test]
fn dicom_compressed_and_unknown_transfer_syntaxes_are_unsupported() {
    let good = write_dicom(&ct_slice(0)).unwrap();
    // RLE lossless, and JPEG 2000 (written by dicom-object with a native data set; refused before it is read).
    let rle = with_transfer_syntax(&good, b"1.2.840.10008.1.2.5\0");
    let e = read_dicom(rle, &limits()).unwrap_err();
    assert!(matches!(e, FormatError::Unsupported { .. }), "{e:?}");
    assert!(e.to_string().contains("RLE"), "{e}");
    let j2k = write_dicom(&SliceSpec {
        transfer_syntax: "1.2.840.10008.1.2.4.90",
        ..ct_slice(0)
    });
    if let Ok(j2k) = j2k {
        let e = read_dicom(j2k, &limits()).unwrap_err();
        assert!(matches!(e, FormatError::Unsupported { .. }), "{e:?}");
    }
    let odd = with_transfer_syntax(&good, b"1.2.3.4.5.6.7.8.9.10");
    let e = read_dicom(odd, &limits()).unwrap_err();
    assert!(e.to_string().contains("unknown"), "{e}");
}

/// A data set element whose declared length is far beyond the file: refused by the length walk before dicom-object
/// would allocate (and zero) the declared size. Measured: dicom-object 0.10.1 alone on the first file below peaks at
/// about 2 GiB resident before it fails; through `read_dicom` the test process stays under 10 MiB.
#[test]
fn dicom_lying_lengths_are_refused_without_allocating() {
    let good = write_dicom(&ct_slice(0)).unwrap();
    // A UT element (0040,A160) before the pixel data, declaring 0x7FFF0000 bytes.
    let pixel_at = good.windows(4).rposition(|w| w == [0xE0, 0x7F, 0x10, 0x00]).unwrap();
    let mut lie = good[..pixel_at].to_vec();
    lie.extend_from_slice(&[0x40, 0x00, 0x60, 0xA1, b'U', b'T', 0, 0, 0x00, 0x00, 0xFF, 0x7F]);
    lie.extend_from_slice(b"abcd");
    let e = read_dicom(lie, &limits()).unwrap_err();
    assert!(
        e.to_string().contains("(0040,A160)") && e.to_string().contains("declares"),
        "{e}"
    );
    // A lying length in the file meta group (the transfer syntax UID's 2-byte length).
    let at = good.windows(20).position(|w| w == b"1.2.840.10008.1.2.1\0").unwrap();
    let mut lie = good[..at].to_vec();
    lie[at - 2..at].copy_from_slice(&0xFFF0u16.to_le_bytes());
    let e = read_dicom(lie, &limits()).unwrap_err();
    assert!(e.to_string().contains("(0002,0010)"), "{e}");
    // Pixel data declared longer than the file: a length error naming both sizes.
    let mut lie = good.clone();
    let n = lie.len();
    lie[n - 384 - 4..n - 384].copy_from_slice(&0x7FFF_0000u32.to_le_bytes());
    assert!(matches!(
        read_dicom(lie, &limits()),
        Err(FormatError::Length {
            expected: 0x7FFF_0000,
            ..
        })
    ));
}

#[test]
fn data_dir_dicom_series_and_escapes() {
    let base = std::env::temp_dir().join(format!("spectravol-dicom-dd-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let root = base.join("data");
    std::fs::create_dir_all(root.join("ct/sub")).unwrap();
    std::fs::create_dir_all(root.join("evil")).unwrap();
    std::fs::create_dir_all(base.join("outside")).unwrap();
    for (name, bytes) in ct_series() {
        // Some slices without the .dcm extension: found by the DICM magic.
        let name = if name.contains('3') {
            name.replace(".dcm", "")
        } else {
            name
        };
        std::fs::write(root.join("ct").join(name), bytes).unwrap();
    }
    std::fs::write(root.join("ct/notes.txt"), "x").unwrap();
    std::fs::write(root.join("ct/DICOMDIR"), write_dicom(&ct_slice(0)).unwrap()).unwrap();
    std::fs::write(base.join("outside/s.dcm"), write_dicom(&ct_slice(0)).unwrap()).unwrap();
    std::fs::write(root.join("evil/a.dcm"), write_dicom(&ct_slice(1)).unwrap()).unwrap();
    #[cfg(unix)]
    {
        std::os::unix::fs::symlink(base.join("outside/s.dcm"), root.join("evil/b.dcm")).unwrap();
        std::os::unix::fs::symlink(base.join("outside"), root.join("linked")).unwrap();
    }
    let dd = DataDir::open(&root).unwrap();
    let listed = dd.list();
    assert!(listed.contains(&"ct".to_string()), "{listed:?}");
    assert!(
        !listed.iter().any(|l| l.contains("linked") || l.contains(".dcm")),
        "{listed:?}"
    );
    check_ct(&dd.read("ct", &limits()).unwrap());
    #[cfg(unix)]
    {
        assert!(listed.contains(&"evil".to_string()), "{listed:?}");
        assert!(matches!(
            dd.read("evil", &limits()),
            Err(FormatError::OutsideDataDir(_))
        ));
        assert!(matches!(
            dd.read("linked", &limits()),
            Err(FormatError::OutsideDataDir(_))
        ));
    }
    assert!(matches!(
        dd.read("../outside", &limits()),
        Err(FormatError::OutsideDataDir(_))
    ));
    // The number of files is checked before any is read.
    let few = ReadLimits { max_dim: 4, ..limits() };
    assert!(matches!(dd.read("ct", &few), Err(FormatError::Limit { .. })));
    let _ = std::fs::remove_dir_all(&base);
}

// ---------------------------------------------------------------------------------------------------------------
// Fuzzing: mutated valid files must give Ok or Err, never panic; an Ok volume must agree with its dims.

fn consistent(r: Result<VolumeFile, FormatError>) -> Result<(), TestCaseError> {
    if let Ok(v) = r {
        let n: u64 = v.dims.iter().map(|d| u64::from(*d)).product();
        prop_assert_eq!(n, v.voxels.len() as u64);
        prop_assert!(n <= limits().max_voxels);
        prop_assert!(v.value_range[0] <= v.value_range[1]);
    }
    Ok(())
}

fn small(ts: &'static str) -> Vec<u8> {
    let s = SliceSpec {
        transfer_syntax: ts,
        frames: Some(2),
        pixel_spacing: Some([0.7, 0.5]),
        rescale: Some((1.0, -1024.0)),
        position: Some([0.0, 0.0, 1.0]),
        instance: Some(1),
        ..SliceSpec::ct(3, 4, &(0..24).collect::<Vec<_>>())
    };
    write_dicom(&s).unwrap()
}

#[derive(Debug, Clone)]
enum Mutation {
    Truncate(usize),
    Flip(usize, u8),
    Insert(usize, u8),
    /// Overwrite 4 bytes with a large value (huge lengths, dims).
    Big(usize, u8),
}

fn mutations() -> impl Strategy<Value = Vec<Mutation>> {
    prop::collection::vec(
        prop_oneof![
            any::<usize>().prop_map(Mutation::Truncate),
            (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Flip(i, b)),
            (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Insert(i, b)),
            (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Big(i, b)),
        ],
        1..5,
    )
}

fn mutate(mut f: Vec<u8>, ms: &[Mutation]) -> Vec<u8> {
    for m in ms {
        if f.is_empty() {
            break;
        }
        let n = f.len();
        match *m {
            Mutation::Truncate(i) => f.truncate(i % n),
            Mutation::Flip(i, b) => f[i % n] ^= b | 1,
            Mutation::Insert(i, b) => f.insert(i % (n + 1), b),
            Mutation::Big(i, b) => {
                let i = i % n;
                for (j, v) in [b, 0xff, 0xff, 0x7f].iter().enumerate() {
                    if i + j < n {
                        f[i + j] = *v;
                    }
                }
            }
        }
    }
    f
}

#[test]
fn dicom_fuzz_seeds_are_valid() {
    for ts in [uids::EXPLICIT_VR_LE, uids::IMPLICIT_VR_LE, uids::EXPLICIT_VR_BE] {
        let v = read_dicom(small(ts), &limits()).unwrap();
        assert_eq!(v.dims, [4, 3, 2]);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn fuzz_dicom_explicit_le(ms in mutations()) {
        consistent(read_dicom(mutate(small(uids::EXPLICIT_VR_LE), &ms), &limits()))?;
    }

    #[test]
    fn fuzz_dicom_implicit_le(ms in mutations()) {
        consistent(read_dicom(mutate(small(uids::IMPLICIT_VR_LE), &ms), &limits()))?;
    }

    #[test]
    fn fuzz_dicom_explicit_be(ms in mutations()) {
        consistent(read_dicom(mutate(small(uids::EXPLICIT_VR_BE), &ms), &limits()))?;
    }

    #[test]
    fn fuzz_dicom_tar(ms in mutations()) {
        let files: Vec<_> = (0..2).map(|k| (format!("{k}"), write_dicom(&ct_slice(k)).unwrap())).collect();
        consistent(read_dicom(mutate(tar_of(&files), &ms), &limits()))?;
    }

    #[test]
    fn fuzz_dicom_random_bytes(body in prop::collection::vec(any::<u8>(), 0..600), preamble: bool) {
        let mut f = if preamble { vec![0u8; 128] } else { Vec::new() };
        f.extend_from_slice(b"DICM");
        f.extend(body);
        consistent(read_dicom(f, &limits()))?;
    }
}
