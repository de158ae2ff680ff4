//! Axis-aligned orientation: every reader that knows where its index axes point in patient space (NRRD
//! `space directions` with an anatomical `space`, NIfTI sform/qform, DICOM `ImageOrientationPatient` plus the slice
//! order) reorders its voxels so that the stored axes run along +x, +y, +z of one canonical frame, **RAS+**:
//!
//! - +x towards the patient's Right (from left to right),
//! - +y towards Anterior (from back to front),
//! - +z towards Superior (from feet to head).
//!
//! RAS+ is the NIfTI-1 / MNI / Talairach world frame and right-handed, so the common NIfTI files (stored RAS, such as
//! MNI templates) keep their voxels as stored and are not copied at all. DICOM patient coordinates are LPS+ (+x to the
//! patient's left, +y posterior, +z head): their x and y components change sign on the way in, as do those of NRRD's
//! `left-posterior-superior` and `left-anterior-superior` (x only) spaces.
//!
//! Only signed permutations are applied (axis swaps and flips, 48 of them), never a resampling: the one nearest the
//! direction matrix, i.e. among the six permutations the one whose direction cosines (absolute values, of unit
//! columns) sum highest, ties going to the earlier permutation in the order of [`PERMUTATIONS`] (identity first),
//! with each axis flipped where its cosine is negative. An oblique acquisition is thereby approximated by the nearest
//! axis-aligned frame; [`AxisMap::oblique_deg`] is the largest angle between an index axis and the world axis it was
//! mapped to (0 for an axis-aligned file; 30 for a 30° or a 60° rotation about one axis, at most 45 for any rotation
//! about one axis). Shears and the origin (translation) are not applied. A matrix with a non-finite entry, a column
//! of zero (or overflowing) length, or (nearly) linearly dependent columns (|det| of the unit columns below
//! [`MIN_ABS_DET`]) is refused ([`AxisMap::from_directions`] gives `None`) and the reader keeps file order, as it
//! does for files without orientation.
//!
//! The renderer places volume x, y, z along its world x, y, z, so after this a camera's world directions are RAS+
//! directions for every oriented file.

use spectravol_shared::volume::VoxelData;

/// Smallest |determinant| of the matrix of unit direction columns accepted; below it the columns are taken as
/// linearly dependent (a volume of 0.001 means the axes are within about 0.06° of a common plane).
pub const MIN_ABS_DET: f64 = 1e-3;

/// The six permutations of the world axes, identity first: `p[i]` is the world axis of index axis `i`.
pub const PERMUTATIONS: [[usize; 3]; 6] = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];

/// A frame a file states its directions in, as the sign of each axis relative to RAS+ (no file frame permutes).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PatientFrame {
    /// +x right, +y anterior, +z superior (NIfTI, NRRD `right-anterior-superior`).
    Ras,
    /// +x left, +y posterior, +z superior (DICOM, NRRD `left-posterior-superior`).
    Lps,
    /// +x left, +y anterior, +z superior (NRRD `left-anterior-superior`).
    Las,
}

impl PatientFrame {
    /// Signs that take a vector in this frame to RAS+.
    fn to_ras(self) -> [f64; 3] {
        match self {
            PatientFrame::Ras => [1.0, 1.0, 1.0],
            PatientFrame::Lps => [-1.0, -1.0, 1.0],
            PatientFrame::Las => [-1.0, 1.0, 1.0],
        }
    }

    /// `columns` (world direction of +i, +j, +k in this frame) expressed in RAS+.
    pub fn columns_to_ras(self, columns: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
        let s = self.to_ras();
        columns.map(|c| [c[0] * s[0], c[1] * s[1], c[2] * s[2]])
    }
}

/// How the index axes of a file map onto RAS+: index axis `i` runs along world axis `perm[i]`, reversed when
/// `flip[i]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisMap {
    pub perm: [usize; 3],
    pub flip: [bool; 3],
    /// Largest angle in degrees between an index axis's true direction and the world axis it is mapped to.
    pub oblique_deg: f64,
}

impl AxisMap {
    pub const IDENTITY: AxisMap = AxisMap {
        perm: [0, 1, 2],
        flip: [false; 3],
        oblique_deg: 0.0,
    };

    /// The nearest signed permutation to an index-to-world direction matrix given as its columns (`columns[i]` is the
    /// world direction of +i, in RAS+; any length). `None` when the matrix is degenerate or not finite (see the
    /// module docs).
    pub fn from_directions(columns: [[f64; 3]; 3]) -> Option<AxisMap> {
        if columns.iter().flatten().any(|v| !v.is_finite()) {
            return None;
        }
        let mut unit = [[0.0; 3]; 3];
        for (u, c) in unit.iter_mut().zip(&columns) {
            let len = c.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !(len.is_finite() && len > 0.0) {
                return None;
            }
            *u = c.map(|v| v / len);
        }
        let det = unit[0][0] * (unit[1][1] * unit[2][2] - unit[1][2] * unit[2][1])
            - unit[1][0] * (unit[0][1] * unit[2][2] - unit[0][2] * unit[2][1])
            + unit[2][0] * (unit[0][1] * unit[1][2] - unit[0][2] * unit[1][1]);
        if det.is_nan() || det.abs() < MIN_ABS_DET {
            return None;
        }
        let score = |p: &[usize; 3]| (0..3).map(|i| unit[i][p[i]].abs()).sum::<f64>();
        let mut best = PERMUTATIONS[0];
        for p in &PERMUTATIONS[1..] {
            if score(p) > score(&best) {
                best = *p;
            }
        }
        let cosine = (0..3)
            .map(|i| unit[i][best[i]].abs())
            .fold(1.0f64, f64::min)
            .clamp(0.0, 1.0);
        Some(AxisMap {
            perm: best,
            flip: std::array::from_fn(|i| unit[i][best[i]] < 0.0),
            oblique_deg: cosine.acos().to_degrees(),
        })
    }

    pub fn is_identity(&self) -> bool {
        self.perm == [0, 1, 2] && self.flip == [false; 3]
    }

    /// Dims (or spacing) in world axis order: `out[perm[i]] = v[i]`.
    pub fn permute<T: Copy>(&self, v: [T; 3]) -> [T; 3] {
        let mut out = v;
        for i in 0..3 {
            out[self.perm[i]] = v[i];
        }
        out
    }

    /// Reorders `voxels` (file index order, x fastest, `dims` in file order) into world axis order. The identity
    /// returns the voxels untouched; anything else builds one output buffer of the same size in one pass (the input
    /// is dropped afterwards). `None` when `dims` do not match the voxel count.
    pub fn reorder(&self, voxels: VoxelData, dims: [u32; 3]) -> Option<VoxelData> {
        let n = dims
            .iter()
            .try_fold(1usize, |a, d| a.checked_mul(usize::try_from(*d).ok()?))?;
        if n != voxels.len() {
            return None;
        }
        if self.is_identity() {
            return Some(voxels);
        }
        Some(match voxels {
            VoxelData::U8(v) => VoxelData::U8(self.gather(&v, dims)),
            VoxelData::U16(v) => VoxelData::U16(self.gather(&v, dims)),
        })
    }

    /// Output in world order, read from `src` through signed strides (the caller checked the length).
    fn gather<T: Copy>(&self, src: &[T], dims: [u32; 3]) -> Vec<T> {
        let d = dims.map(|v| v as usize);
        let in_stride = [1, d[0], d[0] * d[1]];
        // For each world axis: the file axis that runs along it, its signed input stride and where it starts.
        let mut inv = [0usize; 3];
        for i in 0..3 {
            inv[self.perm[i]] = i;
        }
        let out_dims = inv.map(|i| d[i]);
        let mut start = 0usize;
        let mut forward = [true; 3];
        for (w, &i) in inv.iter().enumerate() {
            if self.flip[i] {
                start += (d[i] - 1) * in_stride[i];
                forward[w] = false;
            }
        }
        let stride = inv.map(|i| in_stride[i]);
        let step = |pos: usize, w: usize, k: usize| {
            if forward[w] {
                pos + k * stride[w]
            } else {
                pos - k * stride[w]
            }
        };
        let mut out = Vec::with_capacity(src.len());
        for z in 0..out_dims[2] {
            let pz = step(start, 2, z);
            for y in 0..out_dims[1] {
                let row = step(pz, 1, y);
                if stride[0] == 1 {
                    // File x runs along world x: a contiguous run, forwards or backwards.
                    if forward[0] {
                        out.extend_from_slice(&src[row..row + out_dims[0]]);
                    } else {
                        out.extend(src[row + 1 - out_dims[0]..=row].iter().rev());
                    }
                } else {
                    out.extend((0..out_dims[0]).map(|x| src[step(row, 0, x)]));
                }
            }
        }
        out
    }

    /// Reorders voxels, dims and spacing together (see [`AxisMap::reorder`]).
    pub fn apply(
        &self,
        voxels: VoxelData,
        dims: [u32; 3],
        spacing: [f32; 3],
    ) -> Option<(VoxelData, [u32; 3], [f32; 3])> {
        let voxels = self.reorder(voxels, dims)?;
        Some((voxels, self.permute(dims), self.permute(spacing)))
    }
}

/// What a reader did about orientation, for the dataset's metadata.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Orientation {
    /// The file gives no usable orientation (raw data, NRRD without an anatomical `space`, NIfTI with qform_code and
    /// sform_code 0, DICOM without `ImageOrientationPatient` or slice positions, a degenerate matrix): file order.
    FileOrder,
    /// Reordered to RAS+ by this map.
    Ras(AxisMap),
}

impl Orientation {
    /// Orientation from directions in a patient frame: RAS+ when the matrix is usable, else file order.
    pub fn from_frame(frame: PatientFrame, columns: [[f64; 3]; 3]) -> Orientation {
        AxisMap::from_directions(frame.columns_to_ras(columns)).map_or(Orientation::FileOrder, Orientation::Ras)
    }

    /// A short description for the API: `RAS`, `RAS (oblique, up to 12.3° approximated)` or `file order`.
    pub fn describe(&self) -> String {
        match self {
            Orientation::FileOrder => "file order".to_string(),
            // Below 0.01° the file is axis-aligned up to float noise in the header.
            Orientation::Ras(m) if m.oblique_deg < 0.01 => "RAS".to_string(),
            Orientation::Ras(m) => format!("RAS (oblique, up to {:.1}° approximated)", m.oblique_deg),
        }
    }

    /// Reorders voxels, dims and spacing to this orientation (file order leaves them as they are). `None` when the
    /// dims do not match the voxel count.
    pub fn apply(
        &self,
        voxels: VoxelData,
        dims: [u32; 3],
        spacing: [f32; 3],
    ) -> Option<(VoxelData, [u32; 3], [f32; 3])> {
        match self {
            Orientation::FileOrder => Some((voxels, dims, spacing)),
            Orientation::Ras(m) => m.apply(voxels, dims, spacing),
        }
    }
}

/// The third direction of a 2-D image: the right-handed normal of the first two (unit length), or zero when they
/// are parallel or not finite.
pub fn normal_of(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    let n = [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ];
    let len = n.iter().map(|v| v * v).sum::<f64>().sqrt();
    if len.is_finite() && len > 0.0 {
        n.map(|v| v / len)
    } else {
        [0.0; 3]
    }
}

/// The rotation matrix columns of a NIfTI-1 quaternion (b, c, d; a computed), the third column times `qfac`
/// (`pixdim[0]`, -1 or else 1), as in nifti1.h's method 2. `None` for non-finite input.
pub fn nifti_quaternion_columns(b: f64, c: f64, d: f64, qfac: f64) -> Option<[[f64; 3]; 3]> {
    if ![b, c, d].iter().all(|v| v.is_finite()) {
        return None;
    }
    let (mut b, mut c, mut d) = (b, c, d);
    let rest = 1.0 - (b * b + c * c + d * d);
    let a = if rest < 1e-7 {
        // nifti1_io: a 180° rotation, with (b, c, d) renormalised.
        let len = (b * b + c * c + d * d).sqrt();
        if !len.is_finite() || len <= 0.0 {
            return None;
        }
        (b, c, d) = (b / len, c / len, d / len);
        0.0
    } else {
        rest.sqrt()
    };
    let q = if qfac < 0.0 { -1.0 } else { 1.0 };
    // Rows of R as in nifti1.h; columns are what we return.
    let r = [
        [
            a * a + b * b - c * c - d * d,
            2.0 * (b * c - a * d),
            2.0 * (b * d + a * c),
        ],
        [
            2.0 * (b * c + a * d),
            a * a + c * c - b * b - d * d,
            2.0 * (c * d - a * b),
        ],
        [
            2.0 * (b * d - a * c),
            2.0 * (c * d + a * b),
            a * a + d * d - c * c - b * b,
        ],
    ];
    Some([
        [r[0][0], r[1][0], r[2][0]],
        [r[0][1], r[1][1], r[2][1]],
        [r[0][2] * q, r[1][2] * q, r[2][2] * q],
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    const I: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    fn rot_z(deg: f64) -> [[f64; 3]; 3] {
        let (s, c) = deg.to_radians().sin_cos();
        [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]
    }

    #[test]
    fn identity_and_scaled_identity() {
        let m = AxisMap::from_directions(I).unwrap();
        assert!(m.is_identity());
        assert_eq!(m.oblique_deg, 0.0);
        let m = AxisMap::from_directions([[0.5, 0.0, 0.0], [0.0, 0.7, 0.0], [0.0, 0.0, 3.0]]).unwrap();
        assert_eq!(m, AxisMap::IDENTITY);
    }

    #[test]
    fn flips_and_permutations() {
        let m = AxisMap::from_directions([[-1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, -3.0]]).unwrap();
        assert_eq!((m.perm, m.flip), ([0, 1, 2], [true, false, true]));
        // i along -z, j along +x, k along -y (e.g. a sagittal-ish stack).
        let m = AxisMap::from_directions([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]).unwrap();
        assert_eq!((m.perm, m.flip), ([2, 0, 1], [true, false, true]));
        assert_eq!(m.permute([10u32, 20, 30]), [20, 30, 10]);
        // Every one of the 48 signed permutations is recovered exactly.
        for p in PERMUTATIONS {
            for signs in 0..8u8 {
                let flip = [signs & 1 != 0, signs & 2 != 0, signs & 4 != 0];
                let columns: [[f64; 3]; 3] = std::array::from_fn(|i| {
                    let mut c = [0.0; 3];
                    c[p[i]] = if flip[i] { -2.0 } else { 2.0 };
                    c
                });
                let m = AxisMap::from_directions(columns).unwrap();
                assert_eq!((m.perm, m.flip, m.oblique_deg), (p, flip, 0.0), "{columns:?}");
            }
        }
    }

    #[test]
    fn oblique_within_and_beyond_45_degrees() {
        let m = AxisMap::from_directions(rot_z(30.0)).unwrap();
        assert!(m.is_identity());
        assert!((m.oblique_deg - 30.0).abs() < 1e-9, "{}", m.oblique_deg);
        // 60°: i is nearer +y, j nearer -x.
        let m = AxisMap::from_directions(rot_z(60.0)).unwrap();
        assert_eq!((m.perm, m.flip), ([1, 0, 2], [false, true, false]));
        assert!((m.oblique_deg - 30.0).abs() < 1e-9, "{}", m.oblique_deg);
        // -30° flips nothing; 150° maps i to -x and j to -y.
        assert!(AxisMap::from_directions(rot_z(-30.0)).unwrap().is_identity());
        let m = AxisMap::from_directions(rot_z(150.0)).unwrap();
        assert_eq!((m.perm, m.flip), ([0, 1, 2], [true, true, false]));
        // Exactly 45°: a tie, resolved towards the earlier permutation (identity).
        let m = AxisMap::from_directions(rot_z(45.0)).unwrap();
        assert!(m.is_identity());
        assert!((m.oblique_deg - 45.0).abs() < 1e-6);
        // A small tilt (1°) about x still maps to identity and reports its angle.
        let (s, c) = 1f64.to_radians().sin_cos();
        let m = AxisMap::from_directions([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]]).unwrap();
        assert!(m.is_identity() && (m.oblique_deg - 1.0).abs() < 1e-9);
        assert_eq!(Orientation::Ras(m).describe(), "RAS (oblique, up to 1.0° approximated)");
        assert_eq!(Orientation::Ras(AxisMap::IDENTITY).describe(), "RAS");
        assert_eq!(Orientation::FileOrder.describe(), "file order");
    }

    #[test]
    fn degenerate_matrices_are_refused() {
        let zero_col = [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
        let parallel = [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
        let coplanar = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]];
        let nan = [[f64::NAN, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let inf = [[f64::INFINITY, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let huge = [[1e300, 0.0, 0.0], [0.0, 1e300, 0.0], [0.0, 0.0, 1e300]];
        for m in [zero_col, parallel, coplanar, nan, inf] {
            assert_eq!(AxisMap::from_directions(m), None, "{m:?}");
            assert_eq!(Orientation::from_frame(PatientFrame::Lps, m), Orientation::FileOrder);
        }
        // Lengths that overflow when squared are refused as well.
        assert_eq!(AxisMap::from_directions(huge), None);
    }

    #[test]
    fn lps_and_las_convert_to_ras() {
        // DICOM axial: rows along +x (patient left), columns along +y (posterior), slices towards the head.
        let o = Orientation::from_frame(PatientFrame::Lps, I);
        let Orientation::Ras(m) = o else { panic!("{o:?}") };
        assert_eq!((m.perm, m.flip), ([0, 1, 2], [true, true, false]));
        let Orientation::Ras(m) = Orientation::from_frame(PatientFrame::Las, I) else {
            panic!()
        };
        assert_eq!((m.perm, m.flip), ([0, 1, 2], [true, false, false]));
        assert!(Orientation::from_frame(PatientFrame::Ras, I) == Orientation::Ras(AxisMap::IDENTITY));
    }

    /// Voxel value = its file index; returns the file index at each output position.
    fn reordered(m: &AxisMap, dims: [u32; 3]) -> Vec<u16> {
        let n = dims.iter().product::<u32>() as u16;
        let VoxelData::U16(v) = m.reorder(VoxelData::U16((0..n).collect()), dims).unwrap() else {
            panic!()
        };
        v
    }

    #[test]
    fn reorder_moves_each_voxel_to_its_world_position() {
        let dims = [2u32, 3, 4];
        let file_index = |i: [u32; 3]| i[0] + dims[0] * (i[1] + dims[1] * i[2]);
        for p in PERMUTATIONS {
            for signs in 0..8u8 {
                let m = AxisMap {
                    perm: p,
                    flip: [signs & 1 != 0, signs & 2 != 0, signs & 4 != 0],
                    oblique_deg: 0.0,
                };
                let out = reordered(&m, dims);
                let od = m.permute(dims);
                for (k, j, i) in itertools(dims) {
                    // World position of file voxel (i, j, k).
                    let idx = [i, j, k];
                    let mut w = [0u32; 3];
                    for a in 0..3 {
                        w[p[a]] = if m.flip[a] { dims[a] - 1 - idx[a] } else { idx[a] };
                    }
                    let o = (w[0] + od[0] * (w[1] + od[1] * w[2])) as usize;
                    assert_eq!(u32::from(out[o]), file_index(idx), "{m:?} at {idx:?}");
                }
            }
        }
        // u8 the same way; the identity hands the buffer back without copying.
        let m = AxisMap {
            perm: [0, 1, 2],
            flip: [true, false, false],
            oblique_deg: 0.0,
        };
        assert_eq!(
            m.reorder(VoxelData::U8(vec![1, 2, 3, 4]), [2, 2, 1]),
            Some(VoxelData::U8(vec![2, 1, 4, 3]))
        );
        let v = vec![5u8; 8];
        let ptr = v.as_ptr();
        let Some(VoxelData::U8(same)) = AxisMap::IDENTITY.reorder(VoxelData::U8(v), [2, 2, 2]) else {
            panic!()
        };
        assert_eq!(same.as_ptr(), ptr);
        // Dims that disagree with the voxel count are refused.
        assert_eq!(m.reorder(VoxelData::U8(vec![1, 2, 3]), [2, 2, 1]), None);
        assert_eq!(AxisMap::IDENTITY.reorder(VoxelData::U8(vec![1]), [u32::MAX; 3]), None);
        // Spacing follows its axis.
        let m = AxisMap::from_directions([[0.0, 0.0, 2.5], [0.5, 0.0, 0.0], [0.0, -0.7, 0.0]]).unwrap();
        let (_, d, s) = m.apply(VoxelData::U8(vec![0; 24]), [2, 3, 4], [2.5, 0.5, 0.7]).unwrap();
        assert_eq!((d, s), ([3, 4, 2], [0.5, 0.7, 2.5]));
    }

    fn itertools(d: [u32; 3]) -> impl Iterator<Item = (u32, u32, u32)> {
        (0..d[2]).flat_map(move |k| (0..d[1]).flat_map(move |j| (0..d[0]).map(move |i| (k, j, i))))
    }

    #[test]
    fn nifti_quaternions() {
        // Zero quaternion: identity; qfac -1 reverses k.
        assert_eq!(nifti_quaternion_columns(0.0, 0.0, 0.0, 1.0), Some(I));
        assert_eq!(
            nifti_quaternion_columns(0.0, 0.0, 0.0, -1.0),
            Some([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]])
        );
        // qfac 0 counts as 1.
        assert_eq!(nifti_quaternion_columns(0.0, 0.0, 0.0, 0.0), Some(I));
        // 180° about z (d = 1, a = 0): i -> -x, j -> -y.
        let c = nifti_quaternion_columns(0.0, 0.0, 1.0, 1.0).unwrap();
        assert_eq!(c, [[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]);
        // 90° about z (a = d = 1/sqrt 2): i -> +y, j -> -x.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let c = nifti_quaternion_columns(0.0, 0.0, h, 1.0).unwrap();
        let m = AxisMap::from_directions(c).unwrap();
        assert_eq!((m.perm, m.flip), ([1, 0, 2], [false, true, false]));
        // Over-long (b, c, d) is renormalised; non-finite is refused.
        assert!(nifti_quaternion_columns(0.0, 0.0, 2.0, 1.0).is_some());
        assert_eq!(nifti_quaternion_columns(f64::NAN, 0.0, 0.0, 1.0), None);
    }

    #[test]
    fn normal_of_two_directions() {
        assert_eq!(normal_of([2.0, 0.0, 0.0], [0.0, 3.0, 0.0]), [0.0, 0.0, 1.0]);
        assert_eq!(normal_of([1.0, 0.0, 0.0], [1.0, 0.0, 0.0]), [0.0; 3]);
    }
}
