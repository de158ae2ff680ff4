//! The RGBA lanes' march ([`super::rgba_lanes`]) for sixteen rays at once on a CPU with AVX2 but not AVX-512: each
//! quantity two AVX2 registers of eight rays, and every operation of the march issued for both in turn. The same
//! march (`lane_march!`), so the same IEEE operations in the same order and the same images bit for bit.
//!
//! Why two registers: a step of the eight-lane march is a long chain of dependent operations (the taps, the texel
//! loads and their transposes, the filter's lerps, the table look-up, the lighting), more than the CPU's
//! out-of-order window holds at once, so its latency shows. Two independent rays' chains side by side, operation by
//! operation, give the window two instructions to issue where it had one. [`super::rgba_lanes::Lanes::paired`]
//! offers it where AVX2 is the widest level (`Level::Avx2`); with AVX-512 the sixteen lanes of one register
//! (`rgba_lanes16`) serve instead. The spectral lanes (`spectral_lanes::paired`) march with these operations too.

use glam::Vec3;

use super::empty_space::EmptySpaceGrid;
use super::rgba_lanes::{self as eight, jump_lanes, lane_march, over_background, partial_lanes, RaySetup};
use super::scene::{RgbaTables, Scene};
use super::segments::first_segment_after;
use super::shading::{multiplied_exponent, Shading, EXP2_LOWEST, EXP2_SERIES, LOG2_SERIES, SURFACE_GRADIENT};
use super::RGBA_OPAQUE_ALPHA;
use crate::camera::Ray;
use crate::color::Rgb;
use crate::transfer::preintegration::PreIntegrationTable;
use crate::volume::gradient::{GradientVolume, VALUE_OFFSET};

/// Rays traced together: two registers of eight (four, 32 rays in 8x4 blocks, took 1.6x the time of two: the
/// march's temporaries no longer fit the sixteen registers; docs/benchmarks.md).
pub(super) const LANES: usize = 16;
/// Rays in one register.
const HALF: usize = eight::LANES;

/// Sixteen f32 lanes: rays 0..8 in the first register, 8..16 in the second.
pub(super) type F = [eight::F; 2];
/// Three coordinates of sixteen lanes.
pub(super) type V = [F; 3];
/// A lane mask: all ones where set, in the two registers' lanes.
pub(super) type M = F;
/// Sixteen i32 lanes.
pub(super) type I = [eight::I; 2];
/// Where a trilinear sample's rows of corners are read, per register.
type Rows = [eight::Rows; 2];

/// The operations of `lane_march!` on two AVX2 registers: each the eight-lane operation on both halves, the first
/// then the second.
macro_rules! avx2_pairs {
    ($($item:item)*) => {
        $(
            #[inline]
            #[target_feature(enable = "avx2,fma")]
            $item
        )*
    };
}

/// `eight::$op` of each half of every argument.
macro_rules! halves {
    ($op:ident($($arg:expr),*)) => {
        [eight::$op($($arg[0]),*), eight::$op($($arg[1]),*)]
    };
}

avx2_pairs! {
    pub(super) fn splat(x: f32) -> F {
        [eight::splat(x); 2]
    }
    pub(super) fn zero() -> F {
        [eight::zero(); 2]
    }
    pub(super) fn add(a: F, b: F) -> F {
        halves!(add(a, b))
    }
    pub(super) fn sub(a: F, b: F) -> F {
        halves!(sub(a, b))
    }
    pub(super) fn mul(a: F, b: F) -> F {
        halves!(mul(a, b))
    }
    pub(super) fn div(a: F, b: F) -> F {
        halves!(div(a, b))
    }
    pub(super) fn min(a: F, b: F) -> F {
        halves!(min(a, b))
    }
    pub(super) fn max(a: F, b: F) -> F {
        halves!(max(a, b))
    }
    fn sqrt(a: F) -> F {
        halves!(sqrt(a))
    }
    fn floor(a: F) -> F {
        halves!(floor(a))
    }
    fn negate(a: F) -> F {
        halves!(negate(a))
    }
    fn abs(a: F) -> F {
        halves!(abs(a))
    }
    /// `a` where `mask`, else `b`.
    pub(super) fn select(mask: M, a: F, b: F) -> F {
        halves!(select(mask, a, b))
    }
    pub(super) fn is_nan(a: F) -> M {
        halves!(is_nan(a))
    }
    fn lt(a: F, b: F) -> M {
        halves!(lt(a, b))
    }
    pub(super) fn gt(a: F, b: F) -> M {
        halves!(gt(a, b))
    }
    fn ge(a: F, b: F) -> M {
        halves!(ge(a, b))
    }
    fn and_m(a: M, b: M) -> M {
        halves!(and_m(a, b))
    }
    fn or_m(a: M, b: M) -> M {
        halves!(or_m(a, b))
    }
    /// One bit per lane of `mask`.
    pub(super) fn bits(mask: M) -> u32 {
        eight::bits(mask[0]) | eight::bits(mask[1]) << HALF
    }
    /// The mask of the lanes whose bits are set.
    pub(super) fn lanes_of(bits: u32) -> M {
        [eight::lanes_of(bits & 0xff), eight::lanes_of(bits >> HALF)]
    }
    /// One bit per lane: not `a < b` (NaN included).
    pub(super) fn not_less(a: F, b: F) -> u32 {
        eight::not_less(a[0], b[0]) | eight::not_less(a[1], b[1]) << HALF
    }
    /// One bit per lane: `a != b` (NaN included).
    pub(super) fn differs(a: F, b: F) -> u32 {
        eight::differs(a[0], b[0]) | eight::differs(a[1], b[1]) << HALF
    }
    /// One bit per lane: `a <= b` (not NaN).
    pub(super) fn at_most(a: F, b: F) -> u32 {
        eight::at_most(a[0], b[0]) | eight::at_most(a[1], b[1]) << HALF
    }
    pub(super) fn load(x: &[f32; LANES]) -> F {
        let (lo, hi) = split(x);
        [eight::load(&lo), eight::load(&hi)]
    }
    pub(super) fn store(x: F) -> [f32; LANES] {
        join(eight::store(x[0]), eight::store(x[1]))
    }

    fn izero() -> I {
        [eight::izero(); 2]
    }
    pub(super) fn isplat(x: i32) -> I {
        [eight::isplat(x); 2]
    }
    fn iadd(a: I, b: I) -> I {
        halves!(iadd(a, b))
    }
    fn isub(a: I, b: I) -> I {
        halves!(isub(a, b))
    }
    fn iand(a: I, b: I) -> I {
        halves!(iand(a, b))
    }
    /// The low 32 bits of the products.
    fn imul(a: I, b: I) -> I {
        halves!(imul(a, b))
    }
    pub(super) fn imin(a: I, b: I) -> I {
        halves!(imin(a, b))
    }
    fn imax(a: I, b: I) -> I {
        halves!(imax(a, b))
    }
    /// Truncated towards zero.
    pub(super) fn to_int(a: F) -> I {
        halves!(to_int(a))
    }
    pub(super) fn to_float(a: I) -> F {
        halves!(to_float(a))
    }
    fn to_bits(a: F) -> I {
        halves!(to_bits(a))
    }
    fn from_bits(a: I) -> F {
        halves!(from_bits(a))
    }
    /// An f32's exponent field, shifted down (arithmetically).
    fn exponent_of(a: I) -> I {
        halves!(exponent_of(a))
    }
    /// `a` shifted into an f32's exponent field.
    fn exponent_bits(a: I) -> I {
        halves!(exponent_bits(a))
    }
    /// The high and the low i16 of each word, exactly as f32.
    fn high_half(w: I) -> F {
        halves!(high_half(w))
    }
    fn low_half(w: I) -> F {
        halves!(low_half(w))
    }
    pub(super) fn load_i(x: &[i32; LANES]) -> I {
        let (lo, hi) = split(x);
        [eight::load_i(&lo), eight::load_i(&hi)]
    }
    pub(super) fn store_i(x: I) -> [i32; LANES] {
        join(eight::store_i(x[0]), eight::store_i(x[1]))
    }
    /// One bit per lane: `count > i`.
    pub(super) fn before(count: I, i: I) -> u32 {
        eight::before(count[0], i[0]) | eight::before(count[1], i[1]) << HALF
    }
    /// The lanes whose segment `i` is the last of their `count`.
    pub(super) fn last_segment(i: I, count: I) -> M {
        halves!(last_segment(i, count))
    }
    /// `i + 1` in the lanes of `m`.
    pub(super) fn step_lanes(i: I, m: M) -> I {
        halves!(step_lanes(i, m))
    }

    /// Where each lane reads a trilinear sample's rows of corners: the eight-lane `corner_rows` of each half.
    fn corner_rows(voxels: &GradientVolume, t: &Taps) -> Rows {
        let half = |h: usize| eight::Taps {
            i0: [t.i0[0][h], t.i0[1][h], t.i0[2][h]],
            i1: [t.i1[0][h], t.i1[1][h], t.i1[2][h]],
            w: [t.w[0][h], t.w[1][h], t.w[2][h]],
        };
        [eight::corner_rows(voxels, &half(0)), eight::corner_rows(voxels, &half(1))]
    }

    /// Row `r` of a trilinear sample's corners per lane: the eight-lane `corner_row` of each half.
    fn corner_row(voxels: &GradientVolume, rows: &Rows, r: usize) -> [I; 4] {
        let (lo, hi) = (eight::corner_row(voxels, &rows[0], r), eight::corner_row(voxels, &rows[1], r));
        [[lo[0], hi[0]], [lo[1], hi[1]], [lo[2], hi[2]], [lo[3], hi[3]]]
    }

    /// Each ray's pre-integration entries `entries + offset` and the next: the eight-lane `table_row` of each half.
    fn table_row(table: &PreIntegrationTable, entries: &[i32; LANES], offset: usize) -> [F; 8] {
        let (lo, hi) = split(entries);
        let (lo, hi) = (eight::table_row(table, &lo, offset), eight::table_row(table, &hi, offset));
        std::array::from_fn(|k| [lo[k], hi[k]])
    }
}

/// The two registers' rays of sixteen lanes.
fn split<T: Copy>(x: &[T; LANES]) -> ([T; HALF], [T; HALF]) {
    (std::array::from_fn(|k| x[k]), std::array::from_fn(|k| x[k + HALF]))
}

/// Sixteen lanes from the two registers' eight.
fn join<T: Copy + Default>(lo: [T; HALF], hi: [T; HALF]) -> [T; LANES] {
    std::array::from_fn(|k| if k < HALF { lo[k] } else { hi[k - HALF] })
}

lane_march!("avx2,fma");

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::rgba_lanes::lane_operation_tests;
    use crate::render::simd::Level;

    lane_operation_tests!(
        Level::Avx2,
        phong_in_two_registers_is_the_one_ray_phong_bit_for_bit,
        the_brick_look_up_in_two_registers_is_the_skippers_bit_for_bit
    );
}
