//! Gradients of the normalised scalar field, in units of normalised value per mm (world frame, anisotropic spacing
//! accounted for). They serve as surface normals for shading and as the interface normals of refraction.

use glam::{Vec3, Vec3A, Vec4};
use rayon::prelude::*;

use super::{trilinear, Texel, Volume};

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

/// Precomputed gradients on the voxel grid (same layout as the volume), sampled trilinearly like the scalar field,
/// each voxel packed with its scalar value.
///
/// One texel per voxel, four i16 lanes: the gradient's x, y and z as multiples of [`GradientVolume::unit`]
/// (rounded to nearest; `unit` is the largest component's magnitude / 32767, so the absolute error is at most
/// `unit / 2` per component, under 2^-16 of the largest gradient), and the voxel's value as a 16-bit count minus
/// 32768 (8-bit counts times 257: the same normalised value). One 8-byte load per corner then gives a sample's
/// value and its gradient together, and trilinear filtering runs on all four lanes at once. The GPU keeps the same
/// texels as an Rgba16Sint texture, so both sample the very same values.
#[derive(Debug, Clone, PartialEq)]
pub struct GradientVolume {
    dims: [u32; 3],
    /// Gradient (normalised value per mm) of one stored step.
    unit: f32,
    texels: Vec<[i16; 4]>,
}

/// Lane of [`GradientVolume`]'s texels that holds the value.
pub const VALUE_LANE: usize = 3;
/// Offset of the value lane: stored = count - 32768.
pub(crate) const VALUE_OFFSET: f32 = 32768.0;

impl GradientVolume {
    pub fn compute(volume: &Volume, op: GradientOperator, smoothing: Smoothing) -> GradientVolume {
        let dims = volume.dims();
        let spacing = volume.spacing();
        let gradients = match smoothing {
            Smoothing::None => gradient_field(volume, dims, spacing, op),
            Smoothing::Binomial => {
                let values = binomial_smooth(volume);
                gradient_field(&Dense { dims, values: &values }, dims, spacing, op)
            }
        };
        Self::pack(volume, &gradients)
    }

    /// One texel per voxel from `gradients` (per voxel, in voxel order) and the volume's values.
    fn pack(volume: &Volume, gradients: &[Vec3]) -> GradientVolume {
        let dims = volume.dims();
        let largest = gradients
            .par_iter()
            .map(|g| if g.is_finite() { g.abs().max_element() } else { 0.0 })
            .reduce(|| 0.0, f32::max);
        let unit = unit_for(largest);
        let count = |idx: usize| -> u16 {
            match volume.data() {
                super::VoxelData::U8(v) => u16::from(v[idx]) * 257,
                super::VoxelData::U16(v) => v[idx],
            }
        };
        let texels = gradients
            .par_iter()
            .enumerate()
            .map(|(idx, g)| texel(*g, count(idx), unit))
            .collect();
        GradientVolume { dims, unit, texels }
    }

    /// Each voxel's central difference of the unsmoothed field (index-clamped at the faces), packed with its value.
    /// Trilinearly filtered and multiplied by [`GradientVolume::face_attenuation`], this is the on-the-fly central
    /// difference of trilinear samples ([`gradient_at`]) up to the lanes' rounding: a difference is linear in the
    /// samples, so the difference of two samples one texel apart is the filter of the texels' differences wherever
    /// the taps do not clamp, and within half a texel of a face, where the on-the-fly stencil shortens, the
    /// attenuation gives its shortened difference exactly (see `render::field::PackedField`).
    pub fn central_differences(volume: &Volume) -> GradientVolume {
        match volume.data() {
            super::VoxelData::U8(v) => Self::central_differences_of(volume, v, |c| u16::from(c) * 257),
            super::VoxelData::U16(v) => Self::central_differences_of(volume, v, |c| c),
        }
    }

    /// [`GradientVolume::central_differences`] of voxels of type `T` (`count`: a voxel's 16-bit count): one pass
    /// over the voxels for the largest component (the unit), one for the texels, and no gradient buffer between.
    fn central_differences_of<T: Texel>(
        volume: &Volume,
        voxels: &[T],
        count: impl Fn(T) -> u16 + Sync,
    ) -> GradientVolume {
        let dims = volume.dims();
        let plane = dims[0] as usize * dims[1] as usize;
        let two_spacings = 2.0 * Vec3::from_array(volume.spacing());
        let largest = (0..dims[2] as usize)
            .into_par_iter()
            .map(|k| {
                let mut largest = 0f32;
                slice_differences(voxels, dims, two_spacings, k, |_, g| {
                    largest = largest.max(g.abs().max_element());
                });
                largest
            })
            .reduce(|| 0.0, f32::max);
        let unit = unit_for(largest);
        let mut texels = vec![[0i16; 4]; voxels.len()];
        texels.par_chunks_mut(plane).enumerate().for_each(|(k, out)| {
            slice_differences(voxels, dims, two_spacings, k, |idx, g| {
                out[idx] = texel(g, count(voxels[k * plane + idx]), unit);
            });
        });
        GradientVolume { dims, unit, texels }
    }

    /// Per axis, how much of a texel-wide central difference the on-the-fly stencil spans at texture coordinate `p`:
    /// 1 from half a texel inside the faces on, falling linearly to 1/2 at the faces (`1 + u` below texel 0's centre,
    /// `n - u` above the last one's, `u = t n - 1/2`), 0 from half a texel outside on. A NaN coordinate reads as
    /// `u = 0`, as sampling takes it.
    #[inline(always)]
    pub fn face_attenuation(&self, p: Vec3) -> Vec3 {
        let n = Vec3A::new(self.dims[0] as f32, self.dims[1] as f32, self.dims[2] as f32);
        let u = Vec3A::from(p) * n - 0.5;
        let u = Vec3A::select(u.is_nan_mask(), Vec3A::ZERO, u);
        Vec3::from((u + 1.0).min(n - u).clamp(Vec3A::ZERO, Vec3A::ONE))
    }

    /// The texels as the GPU's Rgba16Sint texture takes them (voxel order, x fastest).
    pub fn texels(&self) -> &[[i16; 4]] {
        &self.texels
    }

    /// The gradient lanes of [`Self::texels`] as f16 bits (x, y, z; the fourth lane 0), for the GPU's linearly
    /// filtered Rgba16Float texture under `Filtering::Hardware`: one filtered fetch in place of eight loads. Steps
    /// up to 2048 in magnitude are exact; larger ones round to 11 significant bits (relative error at most 2^-11,
    /// a direction change under 0.03 degrees).
    pub fn filterable_f16_texels(&self) -> Vec<[u16; 4]> {
        let h = |step: i16| half::f16::from_f32(f32::from(step)).to_bits();
        self.texels.iter().map(|&[x, y, z, _]| [h(x), h(y), h(z), 0]).collect()
    }
    /// Gradient (normalised value per mm) of one stored step: see the type's comment.
    pub fn unit(&self) -> f32 {
        self.unit
    }
    pub fn dims(&self) -> [u32; 3] {
        self.dims
    }
    /// Gradient at voxel `(i, j, k)`, clamped to the edge.
    pub fn at(&self, i: u32, j: u32, k: u32) -> Vec3 {
        let d = self.dims;
        let (i, j, k) = (
            i.min(d[0] - 1) as usize,
            j.min(d[1] - 1) as usize,
            k.min(d[2] - 1) as usize,
        );
        let t = self.texels[i + d[0] as usize * (j + d[1] as usize * k)];
        Vec3::new(f32::from(t[0]), f32::from(t[1]), f32::from(t[2])) * self.unit
    }
    /// Trilinear sample of the gradient at normalised texture coordinates, clamp-to-edge.
    #[inline(always)]
    pub fn sample(&self, p_texture: Vec3) -> Vec3 {
        self.sample_lanes(p_texture).truncate() * self.unit
    }
    /// Trilinear sample of the value at normalised texture coordinates, clamp-to-edge: [`Volume::sample`] up to
    /// rounding.
    #[inline(always)]
    pub fn sample_value(&self, p_texture: Vec3) -> f32 {
        Self::value_of(self.sample_lanes(p_texture))
    }
    /// The four lanes trilinearly filtered at once: gradient in `unit`s (xyz), value lane (w).
    #[inline(always)]
    pub fn sample_lanes(&self, p_texture: Vec3) -> Vec4 {
        debug_assert_eq!(super::voxel_count(self.dims), Some(self.texels.len()));
        trilinear(self.dims, p_texture, |i| {
            // SAFETY: trilinear taps clamp every axis index to `0..dims[a]`, so the linear index is below the
            // product of the dimensions, and `compute` made one texel per voxel.
            widen(*unsafe { self.texels.get_unchecked(i) })
        })
    }
    /// [`GradientVolume::sample_lanes`], bit for bit, reusing the eight widened texels of the cell `cache` holds
    /// when `p` lies in the same cell: a ray's consecutive samples, a quarter or half a voxel apart, mostly do, and
    /// then skip the index arithmetic, the loads and the conversions.
    #[inline(always)]
    pub fn sample_lanes_cached(&self, p_texture: Vec3, cache: &mut CellCache) -> Vec4 {
        debug_assert_eq!(super::voxel_count(self.dims), Some(self.texels.len()));
        let (f, w, last) = super::texel_floor3(self.dims, p_texture);
        // A NaN key (the empty cache) equals nothing.
        if !f.cmpeq(cache.key).all() {
            let (i0, i1) = (super::clamped_texels(f, last), super::clamped_texels(f + 1.0, last));
            let (nx, ny) = (self.dims[0] as usize, self.dims[1] as usize);
            let rows = [
                nx * (i0[1] + ny * i0[2]),
                nx * (i1[1] + ny * i0[2]),
                nx * (i0[1] + ny * i1[2]),
                nx * (i1[1] + ny * i1[2]),
            ];
            for (r, row) in rows.into_iter().enumerate() {
                // SAFETY: as in `sample_lanes`: the clamped taps index inside the volume, one texel per voxel.
                unsafe {
                    cache.corners[2 * r] = widen(*self.texels.get_unchecked(row + i0[0]));
                    cache.corners[2 * r + 1] = widen(*self.texels.get_unchecked(row + i1[0]));
                }
            }
            cache.key = f;
        }
        // `trilinear_taps`'s order: x, then y, then z.
        let c = &cache.corners;
        let lerp = |a: Vec4, b: Vec4, w: f32| a * (1.0 - w) + b * w;
        let (c00, c10) = (lerp(c[0], c[1], w.x), lerp(c[2], c[3], w.x));
        let (c01, c11) = (lerp(c[4], c[5], w.x), lerp(c[6], c[7], w.x));
        lerp(lerp(c00, c10, w.y), lerp(c01, c11, w.y), w.z)
    }
    /// The normalised value of filtered lanes.
    #[inline(always)]
    pub fn value_of(lanes: Vec4) -> f32 {
        (lanes.w + VALUE_OFFSET) * (1.0 / 65535.0)
    }
    /// The gradient (per mm) of filtered lanes.
    #[inline(always)]
    pub fn gradient_of(&self, lanes: Vec4) -> Vec3 {
        lanes.truncate() * self.unit
    }
}

/// The widened texels of the last cell a ray sampled in a [`GradientVolume`], keyed by the cell's floor
/// coordinates (see [`GradientVolume::sample_lanes_cached`]).
#[derive(Debug, Clone, Copy)]
pub struct CellCache {
    key: Vec3A,
    corners: [Vec4; 8],
}

impl Default for CellCache {
    fn default() -> Self {
        Self {
            key: Vec3A::NAN,
            corners: [Vec4::ZERO; 8],
        }
    }
}

/// The unit of stored gradient steps for a field whose largest component's magnitude is `largest`: it is stored as
/// +-32767. An all-zero field stores zeros under any unit.
fn unit_for(largest: f32) -> f32 {
    if largest > 0.0 {
        largest / 32767.0
    } else {
        1.0
    }
}

/// The texel of gradient `g` (rounded to `unit` steps; a non-finite one as zero) and a voxel's 16-bit count.
#[inline]
fn texel(g: Vec3, count: u16, unit: f32) -> [i16; 4] {
    let g = if g.is_finite() { g } else { Vec3::ZERO };
    // Clamped before rounding, which gives what rounding first gave: beyond +-32767 it rounds at least as far.
    let quantise = |x: f32| super::round_half_away((x / unit).clamp(-32767.0, 32767.0)) as i16;
    let value = (i32::from(count) - VALUE_OFFSET as i32) as i16;
    [quantise(g.x), quantise(g.y), quantise(g.z), value]
}

/// Calls `f` with the index within slice `k` and the central difference of every voxel of that slice:
/// `(v[i+1] - v[i-1]) / (2 h)` per axis, indices clamped to the volume and always over two spacings (not the
/// one-sided border stencil of `compute`), which is what the on-the-fly stencil's clamped taps filter.
#[inline]
fn slice_differences<T: Texel>(
    voxels: &[T],
    dims: [u32; 3],
    two_spacings: Vec3,
    k: usize,
    mut f: impl FnMut(usize, Vec3),
) {
    let [nx, ny, nz] = dims.map(|n| n as usize);
    let plane = nx * ny;
    let at = |idx: usize| voxels[idx].normalised();
    let (below, above) = (k.saturating_sub(1) * plane, (k + 1).min(nz - 1) * plane);
    for j in 0..ny {
        let (front, back) = (j.saturating_sub(1) * nx, (j + 1).min(ny - 1) * nx);
        let row = j * nx;
        for i in 0..nx {
            let (left, right) = (i.saturating_sub(1), (i + 1).min(nx - 1));
            let d = Vec3::new(
                at(k * plane + row + right) - at(k * plane + row + left),
                at(k * plane + back + i) - at(k * plane + front + i),
                at(above + row + i) - at(below + row + i),
            );
            f(row + i, d / two_spacings);
        }
    }
}

/// Four i16 lanes as f32 (exact).
#[inline(always)]
fn widen(t: [i16; 4]) -> Vec4 {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_cvtepi32_ps, _mm_cvtsi64_si128, _mm_srai_epi32, _mm_unpacklo_epi16};
        // SAFETY: SSE2 is part of the x86-64 baseline. Each i16 lands in the top half of a 32-bit lane, and the
        // arithmetic shift sign-extends it: four conversions in one instruction instead of four scalar ones.
        unsafe {
            let v = _mm_cvtsi64_si128(bytemuck::cast::<[i16; 4], i64>(t));
            Vec4::from(_mm_cvtepi32_ps(_mm_srai_epi32::<16>(_mm_unpacklo_epi16(v, v))))
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    Vec4::new(f32::from(t[0]), f32::from(t[1]), f32::from(t[2]), f32::from(t[3]))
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

    #[test]
    fn filterable_f16_texels_are_the_steps_within_f16_rounding() {
        use crate::volume::VoxelData;
        // Steps of every size: the largest component is 32767 steps, the others a few.
        let v = Volume::new([3, 1, 1], [1.0; 3], VoxelData::U16(vec![0, 1, 65535]), (0.0, 1.0)).unwrap();
        let g = GradientVolume::central_differences(&v);
        let f = g.filterable_f16_texels();
        assert_eq!(f.len(), g.texels().len());
        for (t, h) in g.texels().iter().zip(&f) {
            for k in 0..3 {
                let (step, got) = (f32::from(t[k]), half::f16::from_bits(h[k]).to_f32());
                assert!((got - step).abs() <= step.abs() * 2f32.powi(-11), "{step} -> {got}");
                if step.abs() <= 2048.0 {
                    assert_eq!(got, step);
                }
            }
            assert_eq!(h[3], 0);
        }
        // Every i16 step, the extremes included, stays finite and within the bound.
        for step in [i16::MIN, -32767, -2049, -2048, -1, 0, 1, 2047, 2049, 32767] {
            let got = half::f16::from_f32(f32::from(step)).to_f32();
            assert!(got.is_finite() && (got - f32::from(step)).abs() <= f32::from(step).abs() * 2f32.powi(-11));
        }
    }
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

    /// Within the i16 storage's rounding: half a step of the largest component / 32767, per component.
    fn close_stored(a: Vec3, b: Vec3, largest: f32) -> bool {
        (a - b).abs().max_element() <= 0.5 * largest / 32767.0 * 1.001 + 1e-4 * b.abs().max_element()
    }

    #[test]
    fn texels_hold_the_quantised_gradient_and_the_exact_value() {
        let v = ramp([6, 5, 4], [0.3, 0.7, 1.9], [123, 456, 789]);
        for smoothing in [Smoothing::None, Smoothing::Binomial] {
            let gv = GradientVolume::compute(&v, GradientOperator::Sobel, smoothing);
            assert_eq!(gv.texels().len(), v.voxel_count());
            // The largest component is stored as +-32767 exactly.
            let top = gv
                .texels()
                .iter()
                .flat_map(|t| t[..3].iter())
                .map(|c| c.unsigned_abs())
                .max();
            assert_eq!(top, Some(32767));
            for (idx, t) in gv.texels().iter().enumerate() {
                let value = GradientVolume::value_of(Vec4::new(0.0, 0.0, 0.0, f32::from(t[VALUE_LANE])));
                assert_eq!(value, v.data().normalised(idx), "{idx}");
            }
        }
        // 8-bit counts land on the same normalised values.
        let v8 = Volume::new(
            [3, 2, 2],
            [1.0; 3],
            VoxelData::U8(vec![0, 1, 2, 127, 128, 254, 255, 9, 8, 7, 6, 5]),
            (0.0, 1.0),
        )
        .unwrap();
        let gv = GradientVolume::compute(&v8, GradientOperator::CentralDifference, Smoothing::None);
        for (idx, t) in gv.texels().iter().enumerate() {
            let value = GradientVolume::value_of(Vec4::new(0.0, 0.0, 0.0, f32::from(t[VALUE_LANE])));
            assert!((value - v8.data().normalised(idx)).abs() < 1e-7, "{idx}");
        }
    }

    #[test]
    fn the_value_lane_samples_like_the_volume() {
        let v = crate::volume::phantom::sphere(12).unwrap();
        let gv = GradientVolume::compute(&v, GradientOperator::CentralDifference, Smoothing::Binomial);
        for p in [
            Vec3::new(0.31, 0.52, 0.47),
            Vec3::splat(0.0),
            Vec3::splat(1.0),
            Vec3::new(-0.2, 0.5, 1.3),
        ] {
            assert!((gv.sample_value(p) - v.sample(p)).abs() < 1e-6, "{p}");
        }
    }

    #[test]
    fn cached_samples_are_the_uncached_ones_bit_for_bit() {
        // A ray's walk through cells and across the faces (where taps clamp), with jumps, repeats, points far
        // outside and NaN, through one cache: each sample equals a fresh one in every lane's bits.
        let v = crate::volume::phantom::sphere(9).unwrap();
        let gv = GradientVolume::central_differences(&v);
        let mut cache = CellCache::default();
        let mut points: Vec<Vec3> = (0..400)
            .map(|i| Vec3::new(-0.1, 0.05, 1.1) + Vec3::new(0.6, 0.45, -0.7) * (i as f32 / 300.0))
            .collect();
        points.extend([
            Vec3::splat(0.5),
            Vec3::splat(0.5),
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(1.0, 1.0, 1.0),
            Vec3::new(1e9, -1e9, 0.5),
            Vec3::new(f32::INFINITY, 0.5, f32::NEG_INFINITY),
            Vec3::new(f32::NAN, 0.5, 0.5),
            Vec3::new(0.0, 0.5, 0.5),
            Vec3::splat(f32::NAN),
        ]);
        let mut hits = 0;
        for p in points {
            let before = cache.key;
            let got = gv.sample_lanes_cached(p, &mut cache);
            hits += usize::from(before.cmpeq(cache.key).all());
            let want = gv.sample_lanes(p);
            assert_eq!(
                got.to_array().map(f32::to_bits),
                want.to_array().map(f32::to_bits),
                "{p}"
            );
        }
        // The walk reuses cells (the point of the cache), and leaves them too.
        assert!(hits > 100 && hits < 400, "{hits} of 409 samples reused the cell");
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
                        assert!(close_stored(gv.at(i, j, k), want, want.abs().max_element()));
                    }
                }
            }
            assert!(close_stored(
                gv.sample(Vec3::new(0.3, 0.61, 0.47)),
                want,
                want.abs().max_element()
            ));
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
                assert!(gv.texels().iter().all(|t| t[..3] == [0, 0, 0]));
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
                        assert!(
                            close_stored(gv.at(i, j, k), want, gv.unit() * 32767.0),
                            "{op:?} ({i},{j},{k})"
                        );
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

    /// Packed per-voxel central differences, filtered and attenuated at the faces, are the on-the-fly central
    /// differences up to the lanes' rounding: everywhere in and around the box (faces, half a texel outside and
    /// beyond, NaN), on axes of 1, 2 and 3 texels, anisotropic spacing, 8- and 16-bit voxels.
    #[test]
    fn packed_central_differences_equal_the_on_the_fly_ones() {
        let mut x = 0x2545_f491u32;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x
        };
        let mut volumes = vec![crate::volume::phantom::shepp_logan_3d([23, 19, 17]).unwrap()];
        for dims in [[1, 5, 4], [2, 3, 7], [3, 1, 2], [6, 5, 4]] {
            let n = (dims[0] * dims[1] * dims[2]) as usize;
            let spacing = [0.4, 1.3, 2.5];
            let words = (0..n).map(|_| next() as u16).collect();
            volumes.push(Volume::new(dims, spacing, VoxelData::U16(words), (0.0, 1.0)).unwrap());
            let bytes = (0..n).map(|_| next() as u8).collect();
            volumes.push(Volume::new(dims, spacing, VoxelData::U8(bytes), (0.0, 1.0)).unwrap());
        }
        for v in &volumes {
            let packed = GradientVolume::central_differences(v);
            // Every difference is at most the field's range (1) over two spacings.
            let largest = 1.0 / (2.0 * v.spacing().into_iter().fold(f32::INFINITY, f32::min));
            let mut points: Vec<Vec3> = (0..4000)
                .map(|_| Vec3::from_array([0; 3].map(|_| (next() as f32 / u32::MAX as f32) * 1.6 - 0.3)))
                .collect();
            points.extend([Vec3::ZERO, Vec3::ONE, Vec3::splat(0.5), Vec3::new(f32::NAN, 0.5, 0.5)]);
            for p in points {
                let want = gradient_at(v, p, GradientOperator::CentralDifference);
                let got = packed.sample(p) * packed.face_attenuation(p);
                assert!(got.is_finite(), "{p}");
                // The lanes' rounding, and that of the on-the-fly samples' weights.
                let tolerance = 0.5 * largest / 32767.0 * 1.001 + 1e-5 * largest;
                assert!(
                    (got - want).abs().max_element() <= tolerance,
                    "{:?} at {p}: {got} vs {want}",
                    v.dims()
                );
                assert!((packed.sample_value(p) - v.sample(p)).abs() <= 1e-6, "{p}");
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
