//! The RGBA lanes' march ([`super::rgba_lanes`]) for sixteen rays at once, one per lane of an AVX-512 register: the
//! same march (`lane_march!`, written once for both widths), so the same IEEE operations in the same order and the
//! same images bit for bit. Sixteen lanes halve the march's vector instructions per ray where a CPU executes 512-bit
//! operations at full width; the per-ray reads (each ray's texel pairs and table entries) stay one load per ray.
//! [`super::rgba_lanes::Lanes::wide`] offers it on a CPU with AVX-512 (`Level::Avx512`). Here are the operations
//! whose instructions differ from AVX2's: compares give bit masks (`__mmask16`), and the reads fill four 128-bit
//! quarters of a register.

use std::arch::x86_64::*;

use glam::Vec3;

use super::empty_space::EmptySpaceGrid;
use super::rgba_lanes::{jump_lanes, lane_march, over_background, partial_lanes, transpose, RaySetup};
use super::scene::{RgbaTables, Scene};
use super::segments::first_segment_after;
use super::shading::{multiplied_exponent, Shading, EXP2_LOWEST, EXP2_SERIES, LOG2_SERIES, SURFACE_GRADIENT};
use super::RGBA_OPAQUE_ALPHA;
use crate::camera::Ray;
use crate::color::Rgb;
use crate::transfer::preintegration::PreIntegrationTable;
use crate::volume::gradient::{GradientVolume, VALUE_OFFSET};

/// Rays traced together.
pub(super) const LANES: usize = 16;

/// Sixteen f32 lanes.
pub(super) type F = __m512;
/// Three coordinates of sixteen lanes.
pub(super) type V = [F; 3];
/// One bit per lane.
pub(super) type M = __mmask16;
/// Sixteen i32 lanes.
pub(super) type I = __m512i;

/// Where a trilinear sample's rows of corners are read, per lane (`corner_rows`).
struct Rows {
    /// The pair of texels read in each row: its first texel's index.
    pairs: [I; 4],
    /// The lanes whose x0 corner is the pair's first texel.
    x0_is_first: M,
    /// The lanes whose x1 corner is the pair's second texel.
    x1_is_second: M,
}

/// The operations of `lane_march!` at AVX-512's width, each the one instruction it names.
macro_rules! avx512 {
    ($($item:item)*) => {
        $(
            #[inline]
            #[target_feature(enable = "avx2,fma,avx512f,avx512vl,avx512bw,avx512dq")]
            $item
        )*
    };
}

avx512! {
    pub(super) fn splat(x: f32) -> F {
        _mm512_set1_ps(x)
    }
    pub(super) fn zero() -> F {
        _mm512_setzero_ps()
    }
    pub(super) fn add(a: F, b: F) -> F {
        _mm512_add_ps(a, b)
    }
    pub(super) fn sub(a: F, b: F) -> F {
        _mm512_sub_ps(a, b)
    }
    pub(super) fn mul(a: F, b: F) -> F {
        _mm512_mul_ps(a, b)
    }
    pub(super) fn div(a: F, b: F) -> F {
        _mm512_div_ps(a, b)
    }
    /// `b` where either is NaN (vminps returns its second operand), as in every `min` below.
    pub(super) fn min(a: F, b: F) -> F {
        _mm512_min_ps(a, b)
    }
    pub(super) fn max(a: F, b: F) -> F {
        _mm512_max_ps(a, b)
    }
    fn sqrt(a: F) -> F {
        _mm512_sqrt_ps(a)
    }
    fn floor(a: F) -> F {
        _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(a)
    }
    fn negate(a: F) -> F {
        _mm512_xor_ps(a, splat(-0.0))
    }
    fn abs(a: F) -> F {
        _mm512_andnot_ps(splat(-0.0), a)
    }
    /// `a` where `mask`, else `b`.
    pub(super) fn select(mask: M, a: F, b: F) -> F {
        _mm512_mask_blend_ps(mask, b, a)
    }
    pub(super) fn is_nan(a: F) -> M {
        _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(a, a)
    }
    fn lt(a: F, b: F) -> M {
        _mm512_cmp_ps_mask::<_CMP_LT_OQ>(a, b)
    }
    pub(super) fn gt(a: F, b: F) -> M {
        _mm512_cmp_ps_mask::<_CMP_GT_OQ>(a, b)
    }
    fn ge(a: F, b: F) -> M {
        _mm512_cmp_ps_mask::<_CMP_GE_OQ>(a, b)
    }
    fn and_m(a: M, b: M) -> M {
        a & b
    }
    fn or_m(a: M, b: M) -> M {
        a | b
    }
    /// One bit per lane of `mask`.
    pub(super) fn bits(mask: M) -> u32 {
        u32::from(mask)
    }
    /// The mask of the lanes whose bits are set.
    pub(super) fn lanes_of(bits: u32) -> M {
        bits as M
    }
    /// One bit per lane: not `a < b` (NaN included).
    pub(super) fn not_less(a: F, b: F) -> u32 {
        bits(_mm512_cmp_ps_mask::<_CMP_NLT_UQ>(a, b))
    }
    /// One bit per lane: `a != b` (NaN included).
    pub(super) fn differs(a: F, b: F) -> u32 {
        bits(_mm512_cmp_ps_mask::<_CMP_NEQ_UQ>(a, b))
    }
    /// One bit per lane: `a <= b` (not NaN).
    pub(super) fn at_most(a: F, b: F) -> u32 {
        bits(_mm512_cmp_ps_mask::<_CMP_LE_OQ>(a, b))
    }
    pub(super) fn load(x: &[f32; LANES]) -> F {
        // SAFETY: sixteen f32 are 64 bytes; the unaligned load reads exactly them.
        unsafe { _mm512_loadu_ps(x.as_ptr()) }
    }
    pub(super) fn store(x: F) -> [f32; LANES] {
        let mut out = [0.0; LANES];
        // SAFETY: as in `load`.
        unsafe { _mm512_storeu_ps(out.as_mut_ptr(), x) };
        out
    }

    fn izero() -> I {
        _mm512_setzero_si512()
    }
    pub(super) fn isplat(x: i32) -> I {
        _mm512_set1_epi32(x)
    }
    fn iadd(a: I, b: I) -> I {
        _mm512_add_epi32(a, b)
    }
    fn isub(a: I, b: I) -> I {
        _mm512_sub_epi32(a, b)
    }
    fn iand(a: I, b: I) -> I {
        _mm512_and_si512(a, b)
    }
    /// The low 32 bits of the products.
    fn imul(a: I, b: I) -> I {
        _mm512_mullo_epi32(a, b)
    }
    pub(super) fn imin(a: I, b: I) -> I {
        _mm512_min_epi32(a, b)
    }
    fn imax(a: I, b: I) -> I {
        _mm512_max_epi32(a, b)
    }
    /// Truncated towards zero.
    pub(super) fn to_int(a: F) -> I {
        _mm512_cvttps_epi32(a)
    }
    pub(super) fn to_float(a: I) -> F {
        _mm512_cvtepi32_ps(a)
    }
    fn to_bits(a: F) -> I {
        _mm512_castps_si512(a)
    }
    fn from_bits(a: I) -> F {
        _mm512_castsi512_ps(a)
    }
    /// An f32's exponent field, shifted down (arithmetically).
    fn exponent_of(a: I) -> I {
        _mm512_srai_epi32::<23>(a)
    }
    /// `a` shifted into an f32's exponent field.
    fn exponent_bits(a: I) -> I {
        _mm512_slli_epi32::<23>(a)
    }
    /// The high and the low i16 of each word, exactly as f32.
    fn high_half(w: I) -> F {
        _mm512_cvtepi32_ps(_mm512_srai_epi32::<16>(w))
    }
    fn low_half(w: I) -> F {
        _mm512_cvtepi32_ps(_mm512_srai_epi32::<16>(_mm512_slli_epi32::<16>(w)))
    }
    pub(super) fn load_i(x: &[i32; LANES]) -> I {
        // SAFETY: as in `load`.
        unsafe { _mm512_loadu_si512(x.as_ptr().cast()) }
    }
    pub(super) fn store_i(x: I) -> [i32; LANES] {
        let mut out = [0; LANES];
        // SAFETY: as in `load`.
        unsafe { _mm512_storeu_si512(out.as_mut_ptr().cast(), x) };
        out
    }
    /// One bit per lane: `count > i`.
    pub(super) fn before(count: I, i: I) -> u32 {
        bits(_mm512_cmpgt_epi32_mask(count, i))
    }
    /// The lanes whose segment `i` is the last of their `count`.
    pub(super) fn last_segment(i: I, count: I) -> M {
        _mm512_cmpeq_epi32_mask(_mm512_add_epi32(i, _mm512_set1_epi32(1)), count)
    }
    /// `i + 1` in the lanes of `m`.
    pub(super) fn step_lanes(i: I, m: M) -> I {
        _mm512_mask_add_epi32(i, m, i, _mm512_set1_epi32(1))
    }

    /// Where each lane reads a trilinear sample's rows of corners, as the eight-lane `corner_rows` finds them.
    fn corner_rows(voxels: &GradientVolume, t: &Taps) -> Rows {
        let [nx, ny, _] = voxels.dims().map(|n| n as i32);
        let first = _mm512_min_epi32(t.i0[0], _mm512_set1_epi32(nx - 2));
        let (row_y, slice_z) = (_mm512_set1_epi32(nx), _mm512_set1_epi32(nx * ny));
        let (y0, y1) = (_mm512_mullo_epi32(t.i0[1], row_y), _mm512_mullo_epi32(t.i1[1], row_y));
        let (z0, z1) = (_mm512_mullo_epi32(t.i0[2], slice_z), _mm512_mullo_epi32(t.i1[2], slice_z));
        let pair = |y: I, z: I| _mm512_add_epi32(_mm512_add_epi32(y, z), first);
        Rows {
            pairs: [pair(y0, z0), pair(y1, z0), pair(y0, z1), pair(y1, z1)],
            x0_is_first: _mm512_cmpeq_epi32_mask(t.i0[0], first),
            x1_is_second: _mm512_cmpeq_epi32_mask(t.i1[0], _mm512_add_epi32(first, _mm512_set1_epi32(1))),
        }
    }

    /// Row `r` of a trilinear sample's corners per lane, as the eight-lane `corner_row` reads it: each lane's texel
    /// pair is one 16-byte load, four lanes to a register (lanes k, k + 4, k + 8, k + 12 in register k), transposed
    /// in each 128-bit quarter.
    fn corner_row(voxels: &GradientVolume, rows: &Rows, r: usize) -> [I; 4] {
        let texels = voxels.texels().as_ptr();
        let pairs = store_i(rows.pairs[r]);
        // SAFETY: as in the eight-lane `corner_row`: texels `pair` and `pair + 1` lie in one row of the volume.
        let load = |pair: i32| unsafe { _mm_loadu_si128(texels.add(pair as u32 as usize).cast()) };
        let quad = |k: usize| {
            let q = _mm512_castsi128_si512(load(pairs[k]));
            let q = _mm512_inserti32x4::<1>(q, load(pairs[k + 4]));
            let q = _mm512_inserti32x4::<2>(q, load(pairs[k + 8]));
            _mm512_castsi512_ps(_mm512_inserti32x4::<3>(q, load(pairs[k + 12])))
        };
        let q = [quad(0), quad(1), quad(2), quad(3)];
        let (t0, t1) = (_mm512_unpacklo_ps(q[0], q[1]), _mm512_unpackhi_ps(q[0], q[1]));
        let (t2, t3) = (_mm512_unpacklo_ps(q[2], q[3]), _mm512_unpackhi_ps(q[2], q[3]));
        let word = |x: F| _mm512_castps_si512(x);
        let (left_xy, left_zw) = (
            word(_mm512_shuffle_ps::<0x44>(t0, t2)),
            word(_mm512_shuffle_ps::<0xEE>(t0, t2)),
        );
        let (right_xy, right_zw) = (
            word(_mm512_shuffle_ps::<0x44>(t1, t3)),
            word(_mm512_shuffle_ps::<0xEE>(t1, t3)),
        );
        // `_mm512_mask_blend_epi32(k, a, b)` is b where k.
        [
            _mm512_mask_blend_epi32(rows.x0_is_first, right_xy, left_xy),
            _mm512_mask_blend_epi32(rows.x0_is_first, right_zw, left_zw),
            _mm512_mask_blend_epi32(rows.x1_is_second, left_xy, right_xy),
            _mm512_mask_blend_epi32(rows.x1_is_second, left_zw, right_zw),
        ]
    }

    /// Each ray's pre-integration entries `entries + offset` and the next, as [r0, g0, b0, a0, r1, g1, b1, a1]
    /// lanes: one 32-byte load per ray, transposed as two groups of eight.
    fn table_row(table: &PreIntegrationTable, entries: &[i32; LANES], offset: usize) -> [F; 8] {
        let base = table.rgba.as_ptr().cast::<f32>();
        let group = |lanes: &[i32]| {
            let mut pairs = [_mm256_setzero_ps(); 8];
            for (pair, &e) in pairs.iter_mut().zip(lanes) {
                // SAFETY: as in the eight-lane `table_row`: entries e + offset and e + offset + 1 lie in the table.
                *pair = unsafe { _mm256_loadu_ps(base.add(4 * (e as u32 as usize + offset))) };
            }
            transpose(pairs)
        };
        let (lo, hi) = (group(&entries[..8]), group(&entries[8..]));
        let both = |k: usize| _mm512_insertf32x8::<1>(_mm512_castps256_ps512(lo[k]), hi[k]);
        [both(0), both(1), both(2), both(3), both(4), both(5), both(6), both(7)]
    }
}

lane_march!("avx2,fma,avx512f,avx512vl,avx512bw,avx512dq");

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::rgba_lanes::lane_operation_tests;
    use crate::render::simd::Level;

    lane_operation_tests!(
        Level::Avx512,
        phong_in_sixteen_lanes_is_the_one_ray_phong_bit_for_bit,
        the_brick_look_up_in_sixteen_lanes_is_the_skippers_bit_for_bit
    );
}
