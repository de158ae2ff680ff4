//! Gradients of the normalised scalar field, in units of normalised value per mm (world frame, anisotropic spacing
//! accounted for). They serve as surface normals for shading and as the interface normals of refraction.

use glam::Vec3;
use rayon::prelude::*;

use super::{trilinear, Volume};

/// Finite-difference stencil.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum GradientOperator {
    /// `(v[i+1] - v[i-1]) / (2 h)` per axis.
    #[default]
    CentralDifference,
    /// 3x3x3 Sobel: the central difference along the axis, smoothed by [1, 2, 1] / 4 along each of the other two.
    Sobel,
}

/// Pre-filtering of the scalar field before differentiation (for precomputed gradients).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum Smoothing {
    #[default]
    None,
    /// Separable 3x3x3 binomial filter, [1, 2, 1] / 4 per axis, clamp-to-edge.
    Binomial,
}

/// Unit vector, or exactly zero for zero, subnormal-tiny or non-finite input (never NaN).
pub fn normalize_or_zero(v: Vec3) -> Vec3 {
    if v.is_finite() {
        v.normalize_or_zero()
    } else {
        Vec3::ZERO
    }
}

/// A scalar grid with clamp-to-edge fetches: the volume itself or a smoothed copy.
trait Grid: Sync {
    fn at(&self, i: i64, j: i64, k: i64) -> f32;
}

impl Grid for Volume {
    #[inline]
    fn at(&self, i: i64, j: i64, k: i64) -> f32 {
        self.fetch_clamped(i, j, k)
    }
}

struct Dense<'a> {
    dims: [u32; 3],
    values: &'a [f32],
}

impl Grid for Dense<'_> {
    #[inline]
    fn at(&self, i: i64, j: i64, k: i64) -> f32 {
        let c = |v: i64, n: u32| v.clamp(0, i64::from(n) - 1) as usize;
        let (nx, ny) = (self.dims[0] as usize, self.dims[1] as usize);
        self.values[c(i, self.dims[0]) + nx * (c(j, self.dims[1]) + ny * c(k, self.dims[2]))]
    }
}

const AXES: [[i64; 3]; 3] = [[1, 0, 0], [0, 1, 0], [0, 0, 1]];

/// The stencil at voxel `(i, j, k)`. Neighbours clamp to the edge; the difference is divided by the distance between
/// the voxels actually read, so at the border it becomes a one-sided difference (exact for linear fields) and along a
/// one-voxel axis it is zero.
fn stencil(grid: &impl Grid, dims: [u32; 3], spacing: [f32; 3], p: [i64; 3], op: GradientOperator) -> Vec3 {
    let mut g = [0.0f32; 3];
    for a in 0..3 {
        let n = i64::from(dims[a]);
        let hi = (p[a] + 1).min(n - 1);
        let lo = (p[a] - 1).max(0);
        if hi == lo {
            continue;
        }
        let dist = (hi - lo) as f32 * spacing[a];
        let diff = |q: [i64; 3]| {
            let mut qh = q;
            let mut ql = q;
            qh[a] = hi;
            ql[a] = lo;
            grid.at(qh[0], qh[1], qh[2]) - grid.at(ql[0], ql[1], ql[2])
        };
        g[a] = match op {
            GradientOperator::CentralDifference => diff(p) / dist,
            GradientOperator::Sobel => {
                let (b, c) = ((a + 1) % 3, (a + 2) % 3);
                let mut acc = 0.0f32;
                for (db, wb) in [(-1i64, 1.0f32), (0, 2.0), (1, 1.0)] {
                    for (dc, wc) in [(-1i64, 1.0f32), (0, 2.0), (1, 1.0)] {
                        let mut q = p;
                        q[b] += db;
                        q[c] += dc;
                        acc += wb * wc * diff(q);
                    }
                }
                acc / (16.0 * dist)
            }
        };
    }
    Vec3::from_array(g)
}

/// Gradient at voxel `(i, j, k)` (normalised value per mm). Indices beyond the volume clamp to the edge.
pub fn gradient_at_voxel(volume: &Volume, i: u32, j: u32, k: u32, op: GradientOperator) -> Vec3 {
    let d = volume.dims();
    let p = [i.min(d[0] - 1), j.min(d[1] - 1), k.min(d[2] - 1)].map(i64::from);
    stencil(volume, d, volume.spacing(), p, op)
}

/// On-the-fly gradient at normalised texture coordinates, for renderers without a precomputed gradient volume:
/// differences of trilinear samples one voxel away along each axis (Sobel adds the [1, 2, 1] weighted samples one
/// voxel away across). Within half a voxel of the border the clamp-to-edge samples shorten the stencil, so the
/// gradient there is attenuated (as on the GPU).
pub fn gradient_at(volume: &Volume, p_texture: Vec3, op: GradientOperator) -> Vec3 {
    let d = volume.dims();
    let s = volume.spacing();
    if op == GradientOperator::CentralDifference {
        let d = volume.central_differences(p_texture);
        return Vec3::new(d[0] / (2.0 * s[0]), d[1] / (2.0 * s[1]), d[2] / (2.0 * s[2]));
    }
    let h = Vec3::new(1.0 / d[0] as f32, 1.0 / d[1] as f32, 1.0 / d[2] as f32);
    let mut g = [0.0f32; 3];
    for a in 0..3 {
        let ea = Vec3::from_array(AXES[a].map(|v| v as f32)) * h;
        let diff = |q: Vec3| volume.sample(q + ea) - volume.sample(q - ea);
        g[a] = match op {
            GradientOperator::CentralDifference => diff(p_texture),
            GradientOperator::Sobel => {
                let (b, c) = ((a + 1) % 3, (a + 2) % 3);
                let eb = Vec3::from_array(AXES[b].map(|v| v as f32)) * h;
                let ec = Vec3::from_array(AXES[c].map(|v| v as f32)) * h;
                let mut acc = 0.0;
                for (db, wb) in [(-1.0f32, 1.0f32), (0.0, 2.0), (1.0, 1.0)] {
                    for (dc, wc) in [(-1.0f32, 1.0f32), (0.0, 2.0), (1.0, 1.0)] {
                        acc += wb * wc * diff(p_texture + eb * db + ec * dc);
                    }
                }
                acc / 16.0
            }
        } / (2.0 * s[a]);
    }
    Vec3::from_array(g)
}

/// Precomputed gradients on the voxel grid (same layout as the volume), sampled trilinearly like the scalar field.
///
/// Stored at f16 precision in units of the smallest spacing (gradient x `scale`, at most about 1 for normalised
/// data, so no overflow): the GPU keeps them as an RGBA16F texture, half the memory of f32, and the CPU samples the
/// very same values (each f16 texel as f32, divided by `scale`). The relative rounding error is at most 2^-11 (a
/// normal direction within 5e-4 rad).
#[derive(Debug, Clone, PartialEq)]
pub struct GradientVolume {
    dims: [u32; 3],
    /// The volume's smallest spacing (mm).
    scale: f32,
    data: Vec<Vec3>,
}

/// `g` rounded as the GPU stores it: f16 of `g * scale`, read back and divided by `scale`.
fn to_f16_precision(g: Vec3, scale: f32) -> Vec3 {
    let q = |x: f32| half::f16::from_f32(x * scale).to_f32() / scale;
    Vec3::new(q(g.x), q(g.y), q(g.z))
}

impl GradientVolume {
    pub fn compute(volume: &Volume, op: GradientOperator, smoothing: Smoothing) -> GradientVolume {
        let dims = volume.dims();
        let spacing = volume.spacing();
        let scale = volume.min_spacing();
        let mut data = match smoothing {
            Smoothing::None => gradient_field(volume, dims, spacing, op),
            Smoothing::Binomial => {
                let values = binomial_smooth(volume);
                gradient_field(&Dense { dims, values: &values }, dims, spacing, op)
            }
        };
        data.par_iter_mut().for_each(|g| *g = to_f16_precision(*g, scale));
        GradientVolume { dims, scale, data }
    }
    /// The gradients as RGBA16F texels for the GPU (f16 bits of gradient x `scale`, w = 0), voxel order; the
    /// shader divides by the volume's smallest spacing, which is `scale`.
    pub fn f16_texels(&self) -> Vec<u16> {
        let bits = |x: f32| half::f16::from_f32(x * self.scale).to_bits();
        self.data
            .iter()
            .flat_map(|g| [bits(g.x), bits(g.y), bits(g.z), 0])
            .collect()
    }
    /// mm: see the type's comment.
    pub fn scale(&self) -> f32 {
        self.scale
    }
    pub fn dims(&self) -> [u32; 3] {
        self.dims
    }
    /// Gradients in voxel order (x fastest); `Vec3` is `Pod`, so this casts to `&[f32]` for upload.
    pub fn as_slice(&self) -> &[Vec3] {
        &self.data
    }
    /// Gradient at voxel `(i, j, k)`, clamped to the edge.
    pub fn at(&self, i: u32, j: u32, k: u32) -> Vec3 {
        let d = self.dims;
        let (i, j, k) = (
            i.min(d[0] - 1) as usize,
            j.min(d[1] - 1) as usize,
            k.min(d[2] - 1) as usize,
        );
        self.data[i + d[0] as usize * (j + d[1] as usize * k)]
    }
    /// Trilinear sample at normalised texture coordinates, clamp-to-edge.
    pub fn sample(&self, p_texture: Vec3) -> Vec3 {
        trilinear(self.dims, p_texture, |i| self.data[i])
    }
}

fn gradient_field(grid: &impl Grid, dims: [u32; 3], spacing: [f32; 3], op: GradientOperator) -> Vec<Vec3> {
    let (nx, ny) = (dims[0] as usize, dims[1] as usize);
    let mut out = vec![Vec3::ZERO; nx * ny * dims[2] as usize];
    out.par_chunks_mut(nx * ny).enumerate().for_each(|(k, slice)| {
        for (idx, g) in slice.iter_mut().enumerate() {
            let p = [(idx % nx) as i64, (idx / nx) as i64, k as i64];
            *g = stencil(grid, dims, spacing, p, op);
        }
    });
    out
}

/// Separable [1, 2, 1] / 4 filter along x, then y, then z, clamp-to-edge.
fn binomial_smooth(volume: &Volume) -> Vec<f32> {
    let dims = volume.dims();
    let (nx, ny, nz) = (dims[0] as usize, dims[1] as usize, dims[2] as usize);
    let slab = nx * ny;
    let mut a: Vec<f32> = (0..volume.voxel_count()).map(|i| volume.data().normalised(i)).collect();
    let mut b = vec![0.0f32; a.len()];
    for (axis, stride, n) in [(0usize, 1usize, nx), (1, nx, ny), (2, slab, nz)] {
        let src = &a;
        b.par_chunks_mut(slab).enumerate().for_each(|(k, out)| {
            for (local, o) in out.iter_mut().enumerate() {
                let idx = k * slab + local;
                let pos = match axis {
                    0 => local % nx,
                    1 => local / nx,
                    _ => k,
                };
                let lo = if pos > 0 { idx - stride } else { idx };
                let hi = if pos + 1 < n { idx + stride } else { idx };
                *o = 0.25 * (src[lo] + 2.0 * src[idx] + src[hi]);
            }
        });
        std::mem::swap(&mut a, &mut b);
    }
    a
}

#[cfg(test)]
mod fused_tests {
    use super::*;

    /// The fused central difference gives the six separate samples' result up to float rounding, also within a
    /// texel of the faces and outside the box, where taps clamp. The separate samples' positions `p +- 1/n` round
    /// (by up to an ulp of p, i.e. `2^-23 n` texels on n texels, times a value difference of at most 1), while the
    /// fused one is exactly a texel either side, hence the tolerance.
    #[test]
    fn central_differences_equal_the_separate_samples() {
        let v = crate::volume::phantom::shepp_logan_3d([23, 19, 17]).unwrap();
        let d = v.dims();
        let s = v.spacing();
        let h = Vec3::new(1.0 / d[0] as f32, 1.0 / d[1] as f32, 1.0 / d[2] as f32);
        let mut x = 0x9e37_79b9u32;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            (x as f32 / u32::MAX as f32) * 1.2 - 0.1
        };
        for _ in 0..5000 {
            let p = Vec3::new(next(), next(), next());
            let mut want = [0.0f32; 3];
            for (a, w) in want.iter_mut().enumerate() {
                let ea = Vec3::from_array(AXES[a].map(|v| v as f32)) * h;
                *w = (v.sample(p + ea) - v.sample(p - ea)) / (2.0 * s[a]);
            }
            let got = gradient_at(&v, p, GradientOperator::CentralDifference);
            for a in 0..3 {
                let tolerance = 4.0 * f32::EPSILON * d[a] as f32 / (2.0 * s[a]);
                assert!((got[a] - want[a]).abs() <= tolerance, "{p} axis {a}: {got} vs {want:?}");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::VoxelData;

    const OPS: [GradientOperator; 2] = [GradientOperator::CentralDifference, GradientOperator::Sobel];

    /// f = a*i + b*j + c*k (u16 counts), exactly representable.
    fn ramp(dims: [u32; 3], spacing: [f32; 3], coef: [u32; 3]) -> Volume {
        let (nx, ny) = (dims[0] as usize, dims[1] as usize);
        let n = nx * ny * dims[2] as usize;
        let data = (0..n)
            .map(|idx| {
                let (i, j, k) = (idx % nx, (idx / nx) % ny, idx / (nx * ny));
                (coef[0] as usize * i + coef[1] as usize * j + coef[2] as usize * k) as u16
            })
            .collect();
        Volume::new(dims, spacing, VoxelData::U16(data), (0.0, 1.0)).unwrap()
    }

    fn expected(spacing: [f32; 3], coef: [u32; 3]) -> Vec3 {
        Vec3::from_array([0, 1, 2].map(|a| coef[a] as f32 / 65535.0 / spacing[a]))
    }

    fn close(a: Vec3, b: Vec3) -> bool {
        (a - b).abs().max_element() <= 1e-4 * b.abs().max_element().max(1e-6)
    }

    /// Within the f16 storage's rounding (2^-11 relative, plus the subnormal step of f16 / scale).
    fn close_f16(a: Vec3, b: Vec3) -> bool {
        (a - b).abs().max_element() <= 1e-3 * b.abs().max_element() + 1e-6
    }

    #[test]
    fn the_gpu_texels_hold_exactly_the_values_the_cpu_samples() {
        let v = ramp([6, 5, 4], [0.3, 0.7, 1.9], [123, 456, 789]);
        for smoothing in [Smoothing::None, Smoothing::Binomial] {
            let gv = GradientVolume::compute(&v, GradientOperator::Sobel, smoothing);
            let texels = gv.f16_texels();
            assert_eq!(texels.len(), gv.as_slice().len() * 4);
            for (g, t) in gv.as_slice().iter().zip(texels.chunks(4)) {
                let back = |bits: u16| half::f16::from_bits(bits).to_f32() / gv.scale();
                assert_eq!(Vec3::new(back(t[0]), back(t[1]), back(t[2])), *g);
                assert_eq!(t[3], 0);
            }
        }
    }

    #[test]
    fn linear_ramp_gives_constant_gradient_everywhere() {
        let (dims, spacing, coef) = ([7, 6, 5], [0.5, 1.25, 3.0], [300, 500, 900]);
        let v = ramp(dims, spacing, coef);
        let want = expected(spacing, coef);
        for op in OPS {
            let gv = GradientVolume::compute(&v, op, Smoothing::None);
            for k in 0..dims[2] {
                for j in 0..dims[1] {
                    for i in 0..dims[0] {
                        let g = gradient_at_voxel(&v, i, j, k, op);
                        assert!(close(g, want), "{op:?} ({i},{j},{k}): {g} vs {want}");
                        assert_eq!(to_f16_precision(g, v.min_spacing()), gv.at(i, j, k));
                        assert!(close_f16(gv.at(i, j, k), want));
                    }
                }
            }
            assert!(close_f16(gv.sample(Vec3::new(0.3, 0.61, 0.47)), want));
            // On the fly, away from the half-voxel border.
            let g = gradient_at(&v, Vec3::new(0.4, 0.55, 0.5), op);
            assert!(close(g, want), "{op:?} on the fly: {g}");
        }
    }

    #[test]
    fn sobel_equals_central_difference_on_linear_fields() {
        let v = ramp([9, 8, 7], [1.0, 0.7, 2.2], [100, 40, 777]);
        for (i, j, k) in [(0, 0, 0), (4, 4, 3), (8, 7, 6), (2, 6, 1)] {
            let a = gradient_at_voxel(&v, i, j, k, GradientOperator::CentralDifference);
            let b = gradient_at_voxel(&v, i, j, k, GradientOperator::Sobel);
            assert!(close(a, b));
        }
    }

    #[test]
    fn constant_volume_has_exactly_zero_gradient() {
        let v = Volume::new([5, 4, 3], [1.0, 2.0, 3.0], VoxelData::U8(vec![77; 60]), (0.0, 1.0)).unwrap();
        for op in OPS {
            for smoothing in [Smoothing::None, Smoothing::Binomial] {
                let gv = GradientVolume::compute(&v, op, smoothing);
                assert!(gv.as_slice().iter().all(|g| *g == Vec3::ZERO));
                assert_eq!(normalize_or_zero(gv.sample(Vec3::splat(0.5))), Vec3::ZERO);
            }
            assert_eq!(gradient_at(&v, Vec3::splat(0.3), op), Vec3::ZERO);
        }
        assert_eq!(normalize_or_zero(Vec3::NAN), Vec3::ZERO);
        assert_eq!(normalize_or_zero(Vec3::new(f32::INFINITY, 0.0, 0.0)), Vec3::ZERO);
        assert_eq!(normalize_or_zero(Vec3::new(0.0, 3.0, 4.0)), Vec3::new(0.0, 0.6, 0.8));
    }

    #[test]
    fn smoothing_keeps_ramp_gradient_away_from_edges() {
        let (dims, spacing, coef) = ([8, 9, 7], [1.0, 0.5, 2.0], [200, 300, 400]);
        let v = ramp(dims, spacing, coef);
        let want = expected(spacing, coef);
        for op in OPS {
            let gv = GradientVolume::compute(&v, op, Smoothing::Binomial);
            for k in 2..dims[2] - 2 {
                for j in 2..dims[1] - 2 {
                    for i in 2..dims[0] - 2 {
                        assert!(close_f16(gv.at(i, j, k), want), "{op:?} ({i},{j},{k})");
                    }
                }
            }
        }
    }

    #[test]
    fn on_the_fly_matches_voxel_stencil_at_centres() {
        let v = crate::volume::phantom::sphere(12).unwrap();
        let d = v.dims().map(|n| n as f32);
        for (i, j, k) in [(3, 4, 5), (6, 6, 6), (2, 9, 4)] {
            let p = (Vec3::new(i as f32, j as f32, k as f32) + 0.5) / Vec3::from_array(d);
            for op in OPS {
                let a = gradient_at_voxel(&v, i, j, k, op);
                let b = gradient_at(&v, p, op);
                assert!((a - b).abs().max_element() < 1e-5, "{op:?} {a} {b}");
            }
        }
    }

    #[test]
    fn single_voxel_axis_is_flat() {
        let v = ramp([4, 1, 3], [1.0; 3], [10, 10, 10]);
        let g = gradient_at_voxel(&v, 1, 0, 1, GradientOperator::Sobel);
        assert_eq!(g.y, 0.0);
        assert!(g.x > 0.0 && g.z > 0.0);
    }
}
