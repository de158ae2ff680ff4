//! The RGBA volume march of eight neighbouring rays at once, one per lane of an AVX2 register: `rgba::trace_in` over
//! a packed field ([`PackedField`]), bit for bit. Each ray goes through the very IEEE operations of the one-ray march,
//! in the same order and without fused multiply-adds; only the reads change: each ray's texel pairs and
//! pre-integration entries are read with contiguous loads and transposed into lanes, so the arithmetic after them runs
//! for eight rays per instruction. The Phong exponent is `shading::phong`'s own multiplies or polynomials,
//! operation for operation, and the empty-space look-ups are `RaySkipper`'s in lanes, for the rays that reach a brick not looked up
//! yet. What stays per ray runs as scalar code between the lane steps: where an empty-space jump lands, the length
//! correction of a ray's last segment and the background.
//!
//! The march is written once ([`lane_march`]) and expanded here for eight lanes and in `rgba_lanes16` for sixteen
//! (AVX-512); each width gives only the operations whose instructions differ. The spectral lanes
//! (`spectral_lanes`) share its fetch, lighting, brick look-up and operations.
//!
//! Chosen at run time: [`Lanes::of`] asks for AVX2 once per frame ([`Level::detected`]); a CPU without it, or a
//! scene outside this march (spectral modes, surface styles, gradients on the fly, volumes too large for 32-bit lane
//! indices), is traced one ray at a time. A CPU with AVX-512 marches sixteen rays at once instead
//! ([`Lanes::wide`], `rgba_lanes16`): 4x4 blocks of the tiles, where four rows of a whole tile are left. Where AVX2
//! is the widest level, those blocks run in two registers of eight side by side ([`Lanes::paired`],
//! `rgba_lanes_pair`), which hides more of a step's latency than one register does.

use std::arch::x86_64::*;

use glam::Vec3;

use super::empty_space::EmptySpaceGrid;
use super::field::{Field, PackedField};
use super::rgba::{background_behind, partial_segment};
use super::scene::{Gradients, ModeTables, RgbaTables, Scene};
use super::segments::first_segment_after;
use super::shading::{multiplied_exponent, Shading, EXP2_LOWEST, EXP2_SERIES, LOG2_SERIES, SURFACE_GRADIENT};
use super::simd::Level;
use super::surface::RenderStyle;
use super::RGBA_OPAQUE_ALPHA;
use crate::camera::Ray;
use crate::color::Rgb;
use crate::transfer::preintegration::PreIntegrationTable;
use crate::volume::gradient::{GradientVolume, VALUE_OFFSET};
use crate::volume::intersect_box;

/// Rays traced together.
pub(super) const LANES: usize = 8;

/// A scene resolved for the lanes once per frame: its tables and packed gradients, checked to fit the lanes' 32-bit
/// integers on a CPU with AVX2. Only [`Lanes::of`] makes one, so holding one is the proof [`Lanes::trace`] needs.
#[derive(Clone, Copy)]
pub(super) struct Lanes<'a> {
    scene: &'a Scene,
    tables: &'a RgbaTables,
    voxels: &'a GradientVolume,
    central: bool,
    /// Lit at the segments' back ends (`ShadeAt::SamplePoints`), else at their midpoints.
    at_back: bool,
}

/// [`Lanes`] on a CPU with AVX-512: only [`Lanes::wide`] makes one, the proof [`WideLanes::trace`] needs.
#[derive(Clone, Copy)]
pub(super) struct WideLanes<'a>(Lanes<'a>);

/// `$march::<CENTRAL, AT_BACK>` for `$lanes`' flags, over its scene, tables and voxels and `$rays`.
macro_rules! march_with_flags {
    ($($march:ident)::+, $lanes:expr, $rays:expr) => {{
        let Lanes {
            scene,
            tables,
            voxels,
            central,
            at_back,
        } = $lanes;
        match (central, at_back) {
            (true, false) => $($march)::+::<true, false>(scene, tables, voxels, $rays),
            (false, false) => $($march)::+::<false, false>(scene, tables, voxels, $rays),
            (true, true) => $($march)::+::<true, true>(scene, tables, voxels, $rays),
            (false, true) => $($march)::+::<false, true>(scene, tables, voxels, $rays),
        }
    }};
}

impl<'a> Lanes<'a> {
    /// Rays traced together.
    pub const LANES: u32 = LANES as u32;

    /// The lanes for `scene` where they apply: an RGBA volume-style scene over packed gradients whose texel and
    /// table indices fit the lanes' 32-bit integers, on a CPU with AVX2 ([`Level::detected`]).
    pub fn of(scene: &'a Scene) -> Option<Self> {
        let ModeTables::Rgba(tables) = &scene.mode else {
            return None;
        };
        let (voxels, central) = lane_voxels(scene)?;
        let size = tables.preintegration.size;
        let fits = size.checked_mul(size).is_some_and(|n| n < (1 << 29));
        (fits && Level::detected() >= Level::Avx2).then_some(Self {
            scene,
            tables,
            voxels,
            central,
            at_back: scene.shades_at_sample_points(),
        })
    }

    /// The sixteen-lane march in two AVX2 registers (`rgba_lanes_pair`) of the same scene, where AVX2 is the
    /// widest level this CPU offers ([`Level::detected`]; with AVX-512, [`Lanes::wide`]).
    pub fn paired(self) -> Option<PairedLanes<'a>> {
        (Level::detected() == Level::Avx2).then_some(PairedLanes(self))
    }

    /// The sixteen-lane march (`rgba_lanes16`) of the same scene, on a CPU with AVX-512 ([`Level::detected`]).
    pub fn wide(self) -> Option<WideLanes<'a>> {
        (Level::detected() >= Level::Avx512).then_some(WideLanes(self))
    }

    /// The eight rays' pixels, as `rgba::trace` gives them one by one.
    pub fn trace(&self, rays: &[Ray; LANES]) -> [Rgb; LANES] {
        // SAFETY: `Lanes::of` checked that the CPU has AVX2, and that every texel and table index fits an i32.
        unsafe { march_with_flags!(march, *self, rays) }
    }
}

/// The packed voxels of a volume-style `scene` whose texel indices and step counts fit the lanes' 32-bit integers,
/// and whether they hold central differences: what every lane march reads (RGBA here and in `rgba_lanes16`, the
/// KM modes in `spectral_lanes`).
pub(super) fn lane_voxels(scene: &Scene) -> Option<(&GradientVolume, bool)> {
    let (voxels, central) = match &scene.gradients {
        Gradients::Precomputed(g) => (&**g, false),
        Gradients::CentralPacked(g) => (&**g, true),
        Gradients::OnTheFly(_) => return None,
    };
    let fits = scene.style == RenderStyle::Volume
        && voxels.texels().len() < (1 << 31)
        && voxels.dims()[0] >= 2
        && scene.max_steps < (1 << 30);
    fits.then_some((voxels, central))
}

/// [`Lanes`] where AVX2 is the widest level: only [`Lanes::paired`] makes one, the proof [`PairedLanes::trace`]
/// needs.
#[derive(Clone, Copy)]
pub(super) struct PairedLanes<'a>(Lanes<'a>);

impl PairedLanes<'_> {
    /// The sixteen rays' pixels, as `rgba::trace` gives them one by one.
    pub fn trace(&self, rays: &[Ray; super::rgba_lanes_pair::LANES]) -> [Rgb; super::rgba_lanes_pair::LANES] {
        // SAFETY: `Lanes::paired` found AVX2, and `Lanes::of` checked that every texel and table index fits an i32.
        unsafe { march_with_flags!(super::rgba_lanes_pair::march, self.0, rays) }
    }
}

impl WideLanes<'_> {
    /// The sixteen rays' pixels, as `rgba::trace` gives them one by one.
    pub fn trace(&self, rays: &[Ray; super::rgba_lanes16::LANES]) -> [Rgb; super::rgba_lanes16::LANES] {
        // SAFETY: `Lanes::wide` found AVX-512, and `Lanes::of` checked that every texel and table index fits an i32.
        unsafe { march_with_flags!(super::rgba_lanes16::march, self.0, rays) }
    }
}

/// The RGBA lane march and everything it computes in lanes, written once: expanded here for eight lanes (AVX2), in
/// `rgba_lanes16` for sixteen (AVX-512) and in `rgba_lanes_pair` for sixteen in two AVX2 registers. Each expansion
/// site gives the vector types `F` (its lane mask `M`, 32-bit integers `I`, three coordinates `V`), [`LANES`], the
/// operations below whose instructions differ between the widths (arithmetic, compares and masks, integer and bit
/// operations), and the reads that differ in their loads and transposes: `corner_rows` and `corner_row` (a
/// trilinear sample's texels, a row of corners at a time) and `table_row` (pre-integration entries).
/// The spectral lanes (`spectral_lanes`) call the fetch, the lighting and the brick look-up of both expansions.
macro_rules! lane_march {
    ($features:literal) => {
        /// Per axis the two clamped texel indices of a trilinear sample and the second's weight: `volume::taps3` in
        /// lanes.
        pub(super) struct Taps {
            pub(super) i0: [I; 3],
            pub(super) i1: [I; 3],
            pub(super) w: V,
        }

        #[inline]
        #[target_feature(enable = $features)]
        fn taps(dims: [u32; 3], p: V) -> Taps {
            let mut taps = Taps {
                i0: [izero(); 3],
                i1: [izero(); 3],
                w: [zero(); 3],
            };
            for k in 0..3 {
                let n = splat(dims[k] as f32);
                let u = sub(mul(p[k], n), splat(0.5));
                // A NaN coordinate reads as texel 0's centre.
                let u = select(is_nan(u), zero(), u);
                let f = floor(u);
                let last = max(sub(n, splat(1.0)), zero());
                taps.w[k] = sub(u, f);
                // `f` clamped to -1 ..= last converts exactly; the taps' clamps to 0 ..= last then follow as integers.
                let first = to_int(min(max(f, splat(-1.0)), last));
                taps.i0[k] = imax(first, izero());
                taps.i1[k] = imin(iadd(first, isplat(1)), to_int(last));
            }
            taps
        }

        /// `a * (1 - w) + b * w`: the trilinear filter's lerp, as the one-ray sampler writes it.
        #[inline]
        #[target_feature(enable = $features)]
        fn lerp(a: F, b: F, w: F) -> F {
            add(mul(a, sub(splat(1.0), w)), mul(b, w))
        }

        /// `a + (b - a) w`: the table look-up's lerp.
        #[inline]
        #[target_feature(enable = $features)]
        fn lerp_table(a: F, b: F, w: F) -> F {
            add(a, mul(sub(b, a), w))
        }

        /// The texture-space points `a + b t` of the rays.
        #[inline]
        #[target_feature(enable = $features)]
        pub(super) fn point(a: &V, b: &V, t: F) -> V {
            [
                add(a[0], mul(b[0], t)),
                add(a[1], mul(b[1], t)),
                add(a[2], mul(b[2], t)),
            ]
        }

        /// `x . y` summed left to right, as glam's `Vec3::dot`.
        #[inline]
        #[target_feature(enable = $features)]
        fn dot(x: V, y: V) -> F {
            add(add(mul(x[0], y[0]), mul(x[1], y[1])), mul(x[2], y[2]))
        }

        /// The trilinear filter of `N` quantities of a sample's eight corners (`of(xy, zw)`: one corner's quantities
        /// from its two words, [`corner_row`]) with the taps' weights. Each row of corners is lerped along x as soon
        /// as it is read, rows 0 and 1 (and 2 and 3) along y once both are in, then the two along z: the one-ray
        /// filter's operations in its order, with a row's words live at a time instead of all eight corners'.
        #[inline]
        #[target_feature(enable = $features)]
        fn filtered<const N: usize>(voxels: &GradientVolume, t: &Taps, of: impl Fn(I, I) -> [F; N]) -> [F; N] {
            let rows = corner_rows(voxels, t);
            let mut along_y = [[zero(); N]; 2];
            for (z, along_y) in along_y.iter_mut().enumerate() {
                let mut along_x = [[zero(); N]; 2];
                for (y, along_x) in along_x.iter_mut().enumerate() {
                    let [xy0, zw0, xy1, zw1] = corner_row(voxels, &rows, 2 * z + y);
                    let (c0, c1) = (of(xy0, zw0), of(xy1, zw1));
                    for q in 0..N {
                        along_x[q] = lerp(c0[q], c1[q], t.w[0]);
                    }
                }
                for q in 0..N {
                    along_y[q] = lerp(along_x[0][q], along_x[1][q], t.w[1]);
                }
            }
            let mut out = [zero(); N];
            for q in 0..N {
                out[q] = lerp(along_y[0][q], along_y[1][q], t.w[2]);
            }
            out
        }

        /// The value lane of a corner's words.
        #[inline]
        #[target_feature(enable = $features)]
        fn value_lane(zw: I) -> F {
            high_half(zw)
        }

        /// The three gradient lanes of a corner's words.
        #[inline]
        #[target_feature(enable = $features)]
        fn gradient_lanes(xy: I, zw: I) -> V {
            [low_half(xy), high_half(xy), low_half(zw)]
        }

        /// The value from its filtered lane.
        #[inline]
        #[target_feature(enable = $features)]
        fn value_of(lane: F) -> F {
            mul(add(lane, splat(VALUE_OFFSET)), splat(1.0 / 65535.0))
        }

        /// `PackedField::value` at the rays' points.
        #[inline]
        #[target_feature(enable = $features)]
        pub(super) fn value(voxels: &GradientVolume, p: V) -> F {
            let t = taps(voxels.dims(), p);
            let [v] = filtered(voxels, &t, |_, zw| [value_lane(zw)]);
            value_of(v)
        }

        /// `PackedField::gradient` at the rays' points.
        #[inline]
        #[target_feature(enable = $features)]
        fn gradient<const CENTRAL: bool>(voxels: &GradientVolume, p: V) -> V {
            let t = taps(voxels.dims(), p);
            gradient_of::<CENTRAL>(voxels, p, filtered(voxels, &t, |xy, zw| gradient_lanes(xy, zw)))
        }

        /// `value` and `gradient` at the same points from one fetch of their corners.
        #[inline]
        #[target_feature(enable = $features)]
        pub(super) fn value_and_gradient<const CENTRAL: bool>(voxels: &GradientVolume, p: V) -> (F, V) {
            let t = taps(voxels.dims(), p);
            let [v, x, y, z] = filtered(voxels, &t, |xy, zw| {
                let [x, y, z] = gradient_lanes(xy, zw);
                [value_lane(zw), x, y, z]
            });
            (value_of(v), gradient_of::<CENTRAL>(voxels, p, [x, y, z]))
        }

        /// The gradient at points `p` from its filtered lanes `g`: times the unit (and for `CENTRAL` the faces'
        /// attenuation).
        #[inline]
        #[target_feature(enable = $features)]
        fn gradient_of<const CENTRAL: bool>(voxels: &GradientVolume, p: V, g: V) -> V {
            let dims = voxels.dims();
            let unit = splat(voxels.unit());
            let mut g = [mul(g[0], unit), mul(g[1], unit), mul(g[2], unit)];
            if CENTRAL {
                // `GradientVolume::face_attenuation`.
                for (k, g) in g.iter_mut().enumerate() {
                    let n = splat(dims[k] as f32);
                    let u = sub(mul(p[k], n), splat(0.5));
                    let u = select(is_nan(u), zero(), u);
                    let att = min(add(u, splat(1.0)), sub(n, u));
                    *g = mul(*g, min(max(att, zero()), splat(1.0)));
                }
            }
            g
        }

        /// What a segment needs at its back end `p`: the value, and lit there (`AT_BACK`, `ShadeAt::SamplePoints`)
        /// the gradient from the value's own texels (else zero).
        #[inline]
        #[target_feature(enable = $features)]
        fn back_end<const CENTRAL: bool, const AT_BACK: bool>(voxels: &GradientVolume, p: V) -> (F, V) {
            if AT_BACK {
                value_and_gradient::<CENTRAL>(voxels, p)
            } else {
                (value(voxels, p), [zero(); 3])
            }
        }

        /// `PreIntegrationTable::lookup` for the rays' segments: premultiplied r, g, b and alpha.
        #[inline]
        #[target_feature(enable = $features)]
        fn lookup(table: &PreIntegrationTable, front: F, back: F) -> [F; 4] {
            let top = splat((table.size - 1) as f32);
            let last = isplat(table.size as i32 - 2);
            let locate = |v: F| {
                // `max` first: NaN reads as 0, as in the one-ray look-up (maxps returns its second operand for a
                // NaN).
                let x = mul(min(max(v, zero()), splat(1.0)), top);
                let i = imin(to_int(x), last);
                (i, sub(x, to_float(i)))
            };
            let ((f0, wf), (b0, wb)) = (locate(front), locate(back));
            // Entry (f0, b0) and its neighbour (f0 + 1, b0) are adjacent in memory, and so are the next row's two:
            // each ray's four entries are two 32-byte loads, transposed into per-channel lanes (`table_row`; in
            // place of gathers of single floats). Each row is lerped along the front value as soon as it is in, so
            // that four channels' lanes stay live from the first row, not all sixteen of both rows (as the
            // trilinear filter takes its corners a row at a time).
            let entries = store_i(iadd(imul(b0, isplat(table.size as i32)), f0));
            let along_front = |offset: usize| {
                let [r0, g0, b0, a0, r1, g1, b1, a1] = table_row(table, &entries, offset);
                [
                    lerp_table(r0, r1, wf),
                    lerp_table(g0, g1, wf),
                    lerp_table(b0, b1, wf),
                    lerp_table(a0, a1, wf),
                ]
            };
            let lo = along_front(0);
            let hi = along_front(table.size);
            std::array::from_fn(|c| lerp_table(lo[c], hi[c], wb))
        }

        /// `shading::phong` in lanes: the same multiplies, or the same polynomials' operations, in the same order.
        #[inline]
        #[target_feature(enable = $features)]
        fn phong(x: F, p: f32) -> F {
            if let Some(n) = multiplied_exponent(p) {
                // `shading::power_by_squaring`.
                let (mut result, mut base, mut n) = (splat(1.0), x, n);
                loop {
                    if n & 1 == 1 {
                        result = mul(result, base);
                    }
                    n >>= 1;
                    if n == 0 {
                        break;
                    }
                    base = mul(base, base);
                }
                return select(gt(x, zero()), result, zero());
            }
            // `shading::log2_positive`.
            let subnormal = lt(x, splat(f32::MIN_POSITIVE));
            let xs = select(subnormal, mul(x, splat(8_388_608.0)), x);
            let bits = to_bits(xs);
            let offset = isub(bits, isplat(0x3f35_04f3));
            let e = sub(
                to_float(exponent_of(offset)),
                select(subnormal, splat(23.0), zero()),
            );
            let m = from_bits(isub(bits, iand(offset, isplat(!0x007f_ffff))));
            let s = div(sub(m, splat(1.0)), add(m, splat(1.0)));
            let s2 = mul(s, s);
            let c = LOG2_SERIES.map(|c| splat(c));
            let series = add(
                c[0],
                mul(
                    s2,
                    add(c[1], mul(s2, add(c[2], mul(s2, add(c[3], mul(s2, c[4])))))),
                ),
            );
            let y = mul(splat(p), add(e, mul(s, series)));
            // `shading::exp2_nonpositive`.
            let n = floor(add(y, splat(0.5)));
            let f = sub(y, n);
            let c = EXP2_SERIES.map(|c| splat(c));
            let mut series = c[7];
            for k in (0..7).rev() {
                series = add(c[k], mul(f, series));
            }
            let scale = exponent_bits(iadd(to_int(n), isplat(127)));
            let power = mul(series, from_bits(scale));
            let defined = and_m(gt(x, zero()), ge(y, splat(EXP2_LOWEST)));
            select(defined, power, zero())
        }

        /// `Lit::at` of the rays' volume samples (`surface` false) with gradients `g` on rays along `dir`, lit from
        /// `light` (`None`: the headlight). Returns ambient, direct and specular.
        #[inline]
        #[target_feature(enable = $features)]
        pub(super) fn lit(g: V, dir: V, light: Option<Vec3>, min_spacing_mm: f32, shading: &Shading) -> (F, F, F) {
            let one = splat(1.0);
            let len = sqrt(dot(g, g));
            // Zero, NaN and infinite gradients leave the sample unshaded (f = ambient + direct = 1).
            let shaded = and_m(lt(len, splat(f32::INFINITY)), gt(len, zero()));
            let w = div(mul(len, splat(min_spacing_mm)), splat(SURFACE_GRADIENT));
            let w = min(max(w, zero()), one);
            let n = [div(g[0], len), div(g[1], len), div(g[2], len)];
            let l = match light {
                Some(l) => [splat(l.x), splat(l.y), splat(l.z)],
                None => [negate(dir[0]), negate(dir[1]), negate(dir[2])],
            };
            let cos = min(abs(dot(n, l)), one);
            let cos_h = match light {
                None => cos,
                Some(_) => {
                    let h = [sub(l[0], dir[0]), sub(l[1], dir[1]), sub(l[2], dir[2])];
                    let hl = sqrt(dot(h, h));
                    let c = min(abs(div(dot(n, h), hl)), one);
                    select(gt(hl, splat(1e-6)), c, zero())
                }
            };
            let ambient = splat(shading.ambient);
            let direct = add(
                mul(sub(one, w), splat(1.0 - shading.ambient)),
                mul(mul(w, splat(shading.diffuse)), cos),
            );
            let specular = mul(mul(w, splat(shading.specular)), phong(cos_h, shading.shininess));
            (
                ambient,
                select(shaded, direct, splat(1.0 - shading.ambient)),
                select(shaded, specular, zero()),
            )
        }

        /// `RaySkipper::look_up` of the lanes in `probe` at ray parameters `t` (texture space `a + b t`): where each
        /// ray leaves the brick its point lies in, and (one bit per lane) which of those bricks are empty.
        /// `EmptySpaceGrid::brick_at` and `brick_exit` in lanes: the same operations in the same order.
        #[inline]
        #[target_feature(enable = $features)]
        pub(super) fn look_up(grid: &EmptySpaceGrid, a: &V, b: &V, t: F, probe: u32) -> (F, u32) {
            if grid.brick == u32::MAX {
                // Nothing is skipped: no brick ends.
                return (splat(f32::INFINITY), 0);
            }
            let p = point(a, b, t);
            let size = grid.brick as f32;
            let mut brick = [izero(); 3];
            let mut exit = [zero(); 3];
            for k in 0..3 {
                let dims = splat(grid.dims[k] as f32);
                // A NaN coordinate reads as voxel 0 (maxps returns its second operand).
                let voxel = max(floor(mul(p[k], dims)), zero());
                let bricks = if grid.brick.is_power_of_two() {
                    mul(voxel, splat(1.0 / size))
                } else {
                    div(voxel, splat(size))
                };
                // Clamped before the conversion, which is then exact: the saturating `as u32` and `min` of
                // `brick_at`.
                let last = splat((grid.bricks[k] - 1) as f32);
                brick[k] = to_int(min(bricks, last));
                let ahead = gt(b[k], zero());
                let behind = lt(b[k], zero());
                // `brick_exit`'s `lo` face, or `hi` where the ray runs ahead: the same operations on the brick's
                // index or the next, so only the face the ray leaves through is divided out.
                let face = div(mul(to_float(step_lanes(brick[k], ahead)), splat(size)), dims);
                let face = select(ahead, min(face, splat(1.0)), face);
                exit[k] = select(
                    or_m(ahead, behind),
                    div(sub(face, a[k]), b[k]),
                    splat(f32::INFINITY),
                );
            }
            // `Vec3A::min_element`'s order: min(min(x, z), min(y, z)).
            let exit = min(min(exit[0], exit[2]), min(exit[1], exit[2]));
            let [nx, ny, _] = grid.bricks.map(|n| isplat(n as i32));
            let indices = store_i(iadd(imul(iadd(imul(brick[2], ny), brick[1]), nx), brick[0]));
            let bytes = grid.empty_bytes();
            let mut empty = 0u32;
            let mut lanes = probe;
            while lanes != 0 {
                let l = lanes.trailing_zeros() as usize;
                lanes &= lanes - 1;
                if bytes.get(indices[l] as usize).is_some_and(|&e| e != 0) {
                    empty |= 1 << l;
                }
            }
            (exit, empty)
        }

        /// The march of `rgba::trace_in` for [`LANES`] rays over `voxels`; `AT_BACK`: lit at the segments' back
        /// ends (`ShadeAt::SamplePoints`), else at their midpoints.
        ///
        /// # Safety
        /// The CPU has the features this width is compiled for, and every texel and table index fits an i32
        /// (`Lanes::of`, `Lanes::wide`).
        #[target_feature(enable = $features)]
        pub(super) unsafe fn march<const CENTRAL: bool, const AT_BACK: bool>(
            scene: &Scene,
            tables: &RgbaTables,
            voxels: &GradientVolume,
            rays: &[Ray; LANES],
        ) -> [Rgb; LANES] {
            let volume = &scene.volume;
            let table = &*tables.preintegration;
            let dt = scene.step_mm;
            let RaySetup {
                t0,
                count,
                last_len,
                a,
                b,
                dir,
                mut s_front,
                // Lanes still marching, one bit each.
                mut live,
            } = RaySetup::<LANES>::new::<CENTRAL>(scene, voxels, rays);
            let mut step = [0i32; LANES];
            let (av, bv, dirv) = (a.map(|x| load(&x)), b.map(|x| load(&x)), dir.map(|x| load(&x)));
            let (t0v, last_len_v, countv) = (load(&t0), load(&last_len), load_i(&count));
            let dtv = splat(dt);
            let light_colour = scene.shading.map_or([1.0; 3], |s| s.light_colour);
            let mut colour = [zero(); 3];
            let mut alpha = zero();
            // Per lane where the brick it looked up last ends (no look-up before it).
            let mut known = [f32::NEG_INFINITY; LANES];
            let mut i = load_i(&step);
            let mut t_front = add(t0v, mul(to_float(i), dtv));
            loop {
                // Per ray: the end of the march and the empty-space jumps, exactly as `trace_in` takes them through
                // its `RaySkipper`: a ray past its last segment stops; one past the brick it knows (before that
                // brick's end a probe answers "sample here" and changes nothing) looks the brick up, in lanes, and if
                // that brick is empty jumps (then probes again from where it landed).
                let mut probed = 0u32;
                loop {
                    live &= before(countv, i);
                    let probe = live & !probed & not_less(t_front, load(&known));
                    if probe == 0 {
                        break;
                    }
                    let (exit, empty) = look_up(&scene.empty_space, &av, &bv, t_front, probe);
                    known = store(select(lanes_of(probe), exit, load(&known)));
                    probed |= probe;
                    let jumped = jump_lanes(
                        probe & empty,
                        &store(exit),
                        (&t0, dt, &count),
                        &mut step,
                        first_segment_after,
                    );
                    if jumped == 0 {
                        break;
                    }
                    // The landed rays probe again, from their new first values: one sample in lanes, whose cache
                    // misses overlap.
                    probed &= !jumped;
                    i = load_i(&step);
                    t_front = add(t0v, mul(to_float(i), dtv));
                    let landed = value(voxels, point(&av, &bv, t_front));
                    s_front = store(select(lanes_of(jumped), landed, load(&s_front)));
                }
                if live == 0 {
                    break;
                }
                // One segment of every marching ray.
                let m = lanes_of(live);
                let len = select(last_segment(i, countv), last_len_v, dtv);
                let t_back = add(t_front, len);
                let (s_back, g_back) = back_end::<CENTRAL, AT_BACK>(voxels, point(&av, &bv, t_back));
                let front = load(&s_front);
                let mut seg = lookup(table, front, s_back);
                let partial = live & differs(len, dtv);
                if partial != 0 {
                    let mut lanes = seg.map(|x| store(x));
                    partial_lanes(&mut lanes, &store(len), partial, dt);
                    seg = lanes.map(|x| load(&x));
                }
                let positive = |x: F| gt(x, zero());
                let visible = and_m(
                    m,
                    or_m(
                        or_m(positive(seg[3]), positive(seg[0])),
                        or_m(positive(seg[1]), positive(seg[2])),
                    ),
                );
                if bits(visible) != 0 {
                    let (ambient, direct, specular) = match &scene.shading {
                        Some(sh) => {
                            let g = if AT_BACK {
                                g_back
                            } else {
                                let t_mid = add(t_front, mul(splat(0.5), len));
                                gradient::<CENTRAL>(voxels, point(&av, &bv, t_mid))
                            };
                            lit(g, dirv, scene.light_dir, volume.min_spacing(), sh)
                        }
                        None => (splat(1.0), zero(), zero()),
                    };
                    let weight = sub(splat(1.0), alpha);
                    for c in 0..3 {
                        // `Lit::factor` and `Lit::highlight` with no shadow (s = 1).
                        let e = mul(splat(light_colour[c]), splat(1.0));
                        let factor = add(ambient, mul(e, direct));
                        let lit_c = add(mul(factor, seg[c]), mul(mul(e, specular), seg[3]));
                        colour[c] = select(visible, add(colour[c], mul(weight, lit_c)), colour[c]);
                    }
                    alpha = select(visible, add(alpha, mul(weight, seg[3])), alpha);
                    live &= !bits(and_m(visible, ge(alpha, splat(RGBA_OPAQUE_ALPHA))));
                }
                s_front = store(select(m, s_back, front));
                i = step_lanes(i, m);
                t_front = add(t0v, mul(to_float(i), dtv));
                step = store_i(i);
            }
            over_background(scene, tables, rays, colour.map(|x| store(x)), store(alpha))
        }
    };
}
pub(super) use lane_march;

/// The bit-for-bit tests of a lane width's Phong exponent and brick look-up against the one-ray code
/// (`check_phong_lanes`, `check_look_up_lanes`), named `$phong` and `$look_up`, for a width that needs SIMD level
/// `$level`; expanded in the width's tests, with its `LANES`, `load`, `store`, `phong` and `look_up` in scope.
#[cfg(test)]
macro_rules! lane_operation_tests {
    ($level:expr, $phong:ident, $look_up:ident) => {
        #[test]
        fn $phong() {
            if !crate::render::simd::cpu_runs($level, "these lanes are") {
                return;
            }
            // SAFETY: this CPU runs the width's level (checked above).
            crate::render::rgba_lanes::tests::check_phong_lanes::<LANES>(|x, p| unsafe { store(phong(load(x), p)) });
        }

        #[test]
        fn $look_up() {
            if !crate::render::simd::cpu_runs($level, "these lanes are") {
                return;
            }
            crate::render::rgba_lanes::tests::check_look_up_lanes::<LANES>(|grid, a, b, t, probe| {
                // SAFETY: this CPU runs the width's level (checked above).
                unsafe {
                    let (av, bv) = (a.map(|x| load(&x)), b.map(|x| load(&x)));
                    let (exit, empty) = look_up(grid, &av, &bv, load(t), probe);
                    (store(exit), empty)
                }
            });
        }
    };
}
#[cfg(test)]
pub(super) use lane_operation_tests;

/// Eight f32 lanes.
pub(super) type F = __m256;
/// Three coordinates of eight lanes.
pub(super) type V = [F; 3];
/// A lane mask: all ones where set.
pub(super) type M = F;
/// Eight i32 lanes.
pub(super) type I = __m256i;

/// Where a trilinear sample's rows of corners are read, per lane ([`corner_rows`]).
pub(super) struct Rows {
    /// The pair of texels read in each row: its first texel's index.
    pairs: [I; 4],
    /// The lanes whose x0 corner is the pair's first texel (else its second, at the far face).
    x0_is_first: I,
    /// The lanes whose x1 corner is the pair's second texel (else its first, at the near face).
    x1_is_second: I,
}

/// The operations of [`lane_march`] at AVX2's width, each the one instruction it names (FMA is never used: Rust does
/// not fuse a multiply and an add on its own, and these keep each operation apart).
macro_rules! avx2 {
    ($($item:item)*) => {
        $(
            #[inline]
            #[target_feature(enable = "avx2,fma")]
            $item
        )*
    };
}

avx2! {
    pub(super) fn splat(x: f32) -> F {
        _mm256_set1_ps(x)
    }
    pub(super) fn zero() -> F {
        _mm256_setzero_ps()
    }
    pub(super) fn add(a: F, b: F) -> F {
        _mm256_add_ps(a, b)
    }
    pub(super) fn sub(a: F, b: F) -> F {
        _mm256_sub_ps(a, b)
    }
    pub(super) fn mul(a: F, b: F) -> F {
        _mm256_mul_ps(a, b)
    }
    pub(super) fn div(a: F, b: F) -> F {
        _mm256_div_ps(a, b)
    }
    /// `b` where either is NaN (minps returns its second operand), as in every `min` below.
    pub(super) fn min(a: F, b: F) -> F {
        _mm256_min_ps(a, b)
    }
    pub(super) fn max(a: F, b: F) -> F {
        _mm256_max_ps(a, b)
    }
    pub(super) fn sqrt(a: F) -> F {
        _mm256_sqrt_ps(a)
    }
    pub(super) fn floor(a: F) -> F {
        _mm256_floor_ps(a)
    }
    pub(super) fn negate(a: F) -> F {
        _mm256_xor_ps(a, splat(-0.0))
    }
    pub(super) fn abs(a: F) -> F {
        _mm256_andnot_ps(splat(-0.0), a)
    }
    /// `a` where `mask`, else `b`.
    pub(super) fn select(mask: M, a: F, b: F) -> F {
        _mm256_blendv_ps(b, a, mask)
    }
    pub(super) fn is_nan(a: F) -> M {
        _mm256_cmp_ps::<_CMP_UNORD_Q>(a, a)
    }
    pub(super) fn lt(a: F, b: F) -> M {
        _mm256_cmp_ps::<_CMP_LT_OQ>(a, b)
    }
    pub(super) fn gt(a: F, b: F) -> M {
        _mm256_cmp_ps::<_CMP_GT_OQ>(a, b)
    }
    pub(super) fn ge(a: F, b: F) -> M {
        _mm256_cmp_ps::<_CMP_GE_OQ>(a, b)
    }
    pub(super) fn and_m(a: M, b: M) -> M {
        _mm256_and_ps(a, b)
    }
    pub(super) fn or_m(a: M, b: M) -> M {
        _mm256_or_ps(a, b)
    }
    /// One bit per lane of `mask`.
    pub(super) fn bits(mask: M) -> u32 {
        _mm256_movemask_ps(mask) as u32
    }
    /// The mask of the lanes whose bits are set.
    pub(super) fn lanes_of(bits: u32) -> M {
        let lane_bits = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
        let set = _mm256_and_si256(_mm256_set1_epi32(bits as i32), lane_bits);
        _mm256_castsi256_ps(_mm256_cmpeq_epi32(set, lane_bits))
    }
    /// One bit per lane: not `a < b` (NaN included).
    pub(super) fn not_less(a: F, b: F) -> u32 {
        bits(_mm256_cmp_ps::<_CMP_NLT_UQ>(a, b))
    }
    /// One bit per lane: `a != b` (NaN included).
    pub(super) fn differs(a: F, b: F) -> u32 {
        bits(_mm256_cmp_ps::<_CMP_NEQ_UQ>(a, b))
    }
    /// One bit per lane: `a <= b` (not NaN).
    pub(super) fn at_most(a: F, b: F) -> u32 {
        bits(_mm256_cmp_ps::<_CMP_LE_OQ>(a, b))
    }
    pub(super) fn load(x: &[f32; LANES]) -> F {
        // SAFETY: eight f32 are 32 bytes; the unaligned load reads exactly them.
        unsafe { _mm256_loadu_ps(x.as_ptr()) }
    }
    pub(super) fn store(x: F) -> [f32; LANES] {
        let mut out = [0.0; LANES];
        // SAFETY: as in `load`.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), x) };
        out
    }

    pub(super) fn izero() -> I {
        _mm256_setzero_si256()
    }
    pub(super) fn isplat(x: i32) -> I {
        _mm256_set1_epi32(x)
    }
    pub(super) fn iadd(a: I, b: I) -> I {
        _mm256_add_epi32(a, b)
    }
    pub(super) fn isub(a: I, b: I) -> I {
        _mm256_sub_epi32(a, b)
    }
    pub(super) fn iand(a: I, b: I) -> I {
        _mm256_and_si256(a, b)
    }
    /// The low 32 bits of the products.
    pub(super) fn imul(a: I, b: I) -> I {
        _mm256_mullo_epi32(a, b)
    }
    pub(super) fn imin(a: I, b: I) -> I {
        _mm256_min_epi32(a, b)
    }
    pub(super) fn imax(a: I, b: I) -> I {
        _mm256_max_epi32(a, b)
    }
    /// Truncated towards zero.
    pub(super) fn to_int(a: F) -> I {
        _mm256_cvttps_epi32(a)
    }
    pub(super) fn to_float(a: I) -> F {
        _mm256_cvtepi32_ps(a)
    }
    pub(super) fn to_bits(a: F) -> I {
        _mm256_castps_si256(a)
    }
    pub(super) fn from_bits(a: I) -> F {
        _mm256_castsi256_ps(a)
    }
    /// An f32's exponent field, shifted down (arithmetically).
    pub(super) fn exponent_of(a: I) -> I {
        _mm256_srai_epi32::<23>(a)
    }
    /// `a` shifted into an f32's exponent field.
    pub(super) fn exponent_bits(a: I) -> I {
        _mm256_slli_epi32::<23>(a)
    }
    /// The high and the low i16 of each word, exactly as f32.
    pub(super) fn high_half(w: I) -> F {
        _mm256_cvtepi32_ps(_mm256_srai_epi32::<16>(w))
    }
    pub(super) fn low_half(w: I) -> F {
        _mm256_cvtepi32_ps(_mm256_srai_epi32::<16>(_mm256_slli_epi32::<16>(w)))
    }
    pub(super) fn load_i(x: &[i32; LANES]) -> I {
        // SAFETY: as in `load`.
        unsafe { _mm256_loadu_si256(x.as_ptr().cast()) }
    }
    pub(super) fn store_i(x: I) -> [i32; LANES] {
        let mut out = [0; LANES];
        // SAFETY: as in `load`.
        unsafe { _mm256_storeu_si256(out.as_mut_ptr().cast(), x) };
        out
    }
    /// One bit per lane: `count > i`.
    pub(super) fn before(count: I, i: I) -> u32 {
        bits(_mm256_castsi256_ps(_mm256_cmpgt_epi32(count, i)))
    }
    /// The lanes whose segment `i` is the last of their `count`.
    pub(super) fn last_segment(i: I, count: I) -> M {
        _mm256_castsi256_ps(_mm256_cmpeq_epi32(_mm256_add_epi32(i, _mm256_set1_epi32(1)), count))
    }
    /// `i + 1` in the lanes of `m` (whose lanes are -1 as integers where set).
    pub(super) fn step_lanes(i: I, m: M) -> I {
        _mm256_sub_epi32(i, _mm256_castps_si256(m))
    }

    /// Where each lane reads the four rows of a trilinear sample's corners (rows (y0, z0), (y1, z0), (y0, z1),
    /// (y1, z1), in `GradientVolume::sample_lanes`'s order), and which texel of the pair it reads there is each x
    /// corner: what [`corner_row`] needs.
    ///
    /// A corner pair along x is two neighbouring texels, 16 bytes: each lane's pair in a row is one 16-byte load,
    /// transposed into per-corner lanes (on this project's CPUs faster than eight-lane gathers, which cost about as
    /// much as eight loads each; docs/benchmarks.md, sixth and twentieth sessions). At the faces, where the taps
    /// clamp both corners to one texel, the pair read is the one inside the volume and the blend takes the clamped
    /// texel for both.
    pub(super) fn corner_rows(voxels: &GradientVolume, t: &Taps) -> Rows {
        let [nx, ny, _] = voxels.dims().map(|n| n as i32);
        let first = _mm256_min_epi32(t.i0[0], _mm256_set1_epi32(nx - 2));
        // Row starts y nx + z nx ny: four products, not two per row (`Lanes::of`: every texel index fits an i32).
        let (row_y, slice_z) = (_mm256_set1_epi32(nx), _mm256_set1_epi32(nx * ny));
        let (y0, y1) = (_mm256_mullo_epi32(t.i0[1], row_y), _mm256_mullo_epi32(t.i1[1], row_y));
        let (z0, z1) = (_mm256_mullo_epi32(t.i0[2], slice_z), _mm256_mullo_epi32(t.i1[2], slice_z));
        let pair = |y: I, z: I| _mm256_add_epi32(_mm256_add_epi32(y, z), first);
        Rows {
            pairs: [pair(y0, z0), pair(y1, z0), pair(y0, z1), pair(y1, z1)],
            x0_is_first: _mm256_cmpeq_epi32(t.i0[0], first),
            x1_is_second: _mm256_cmpeq_epi32(t.i1[0], _mm256_add_epi32(first, _mm256_set1_epi32(1))),
        }
    }

    /// Row `r` of a trilinear sample's corners per lane ([`corner_rows`]) as 32-bit words, `xy` (lanes x and y)
    /// and `zw` (lane z and the value): `[xy, zw]` of the x0 corner, then of the x1 corner.
    pub(super) fn corner_row(voxels: &GradientVolume, rows: &Rows, r: usize) -> [I; 4] {
        let texels = voxels.texels().as_ptr();
        let pairs = rows.pairs[r];
        // SAFETY: the taps clamp y and z to the volume and `first` to 0..=nx - 2 (`Lanes::of`: nx >= 2), so texels
        // `pair` and `pair + 1` lie in one row of the volume: 16 bytes.
        // `pair` is non-negative: widened as a u32, which is free (an i32 would cost a sign extension per load).
        let load = |pair: i32| unsafe { _mm_loadu_si128(texels.add(pair as u32 as usize).cast()) };
        // Lane l's words [x0.xy, x0.zw, x1.xy, x1.zw] in the low half of register l for l < 4, the high half of
        // register l - 4 above.
        let both = |lo: i32, hi: i32| {
            _mm256_castsi256_ps(_mm256_inserti128_si256::<1>(_mm256_castsi128_si256(load(lo)), load(hi)))
        };
        let q = [
            both(_mm256_extract_epi32::<0>(pairs), _mm256_extract_epi32::<4>(pairs)),
            both(_mm256_extract_epi32::<1>(pairs), _mm256_extract_epi32::<5>(pairs)),
            both(_mm256_extract_epi32::<2>(pairs), _mm256_extract_epi32::<6>(pairs)),
            both(_mm256_extract_epi32::<3>(pairs), _mm256_extract_epi32::<7>(pairs)),
        ];
        let (t0, t1) = (_mm256_unpacklo_ps(q[0], q[1]), _mm256_unpackhi_ps(q[0], q[1]));
        let (t2, t3) = (_mm256_unpacklo_ps(q[2], q[3]), _mm256_unpackhi_ps(q[2], q[3]));
        let word = |x: F| _mm256_castps_si256(x);
        let (left_xy, left_zw) = (
            word(_mm256_shuffle_ps::<0x44>(t0, t2)),
            word(_mm256_shuffle_ps::<0xEE>(t0, t2)),
        );
        let (right_xy, right_zw) = (
            word(_mm256_shuffle_ps::<0x44>(t1, t3)),
            word(_mm256_shuffle_ps::<0xEE>(t1, t3)),
        );
        [
            _mm256_blendv_epi8(right_xy, left_xy, rows.x0_is_first),
            _mm256_blendv_epi8(right_zw, left_zw, rows.x0_is_first),
            _mm256_blendv_epi8(left_xy, right_xy, rows.x1_is_second),
            _mm256_blendv_epi8(left_zw, right_zw, rows.x1_is_second),
        ]
    }

    /// Each ray's pre-integration entries `entries + offset` and the next, as [r0, g0, b0, a0, r1, g1, b1, a1]
    /// lanes: one 32-byte load per ray, transposed.
    pub(super) fn table_row(table: &PreIntegrationTable, entries: &[i32; LANES], offset: usize) -> [F; 8] {
        let base = table.rgba.as_ptr().cast::<f32>();
        let mut pairs = [_mm256_setzero_ps(); LANES];
        for (pair, &e) in pairs.iter_mut().zip(entries) {
            // SAFETY: `lookup` clamps 0 <= f0, b0 <= size - 2, so entries e + offset and e + offset + 1 (offset 0 or
            // size: the same or the next row) lie inside the size x size table; eight floats are exactly those two
            // entries.
            *pair = unsafe { _mm256_loadu_ps(base.add(4 * (e as u32 as usize + offset))) };
        }
        transpose(pairs)
    }

    /// The 8 x 8 transpose: element k of lane l of the result is element l of `rows[k]`.
    pub(super) fn transpose(rows: [F; 8]) -> [F; 8] {
        let [r0, r1, r2, r3, r4, r5, r6, r7] = rows;
        let (t0, t1) = (_mm256_unpacklo_ps(r0, r1), _mm256_unpackhi_ps(r0, r1));
        let (t2, t3) = (_mm256_unpacklo_ps(r2, r3), _mm256_unpackhi_ps(r2, r3));
        let (t4, t5) = (_mm256_unpacklo_ps(r4, r5), _mm256_unpackhi_ps(r4, r5));
        let (t6, t7) = (_mm256_unpacklo_ps(r6, r7), _mm256_unpackhi_ps(r6, r7));
        let (u0, u1) = (_mm256_shuffle_ps::<0x44>(t0, t2), _mm256_shuffle_ps::<0xEE>(t0, t2));
        let (u2, u3) = (_mm256_shuffle_ps::<0x44>(t1, t3), _mm256_shuffle_ps::<0xEE>(t1, t3));
        let (u4, u5) = (_mm256_shuffle_ps::<0x44>(t4, t6), _mm256_shuffle_ps::<0xEE>(t4, t6));
        let (u6, u7) = (_mm256_shuffle_ps::<0x44>(t5, t7), _mm256_shuffle_ps::<0xEE>(t5, t7));
        [
            _mm256_permute2f128_ps::<0x20>(u0, u4),
            _mm256_permute2f128_ps::<0x20>(u1, u5),
            _mm256_permute2f128_ps::<0x20>(u2, u6),
            _mm256_permute2f128_ps::<0x20>(u3, u7),
            _mm256_permute2f128_ps::<0x31>(u0, u4),
            _mm256_permute2f128_ps::<0x31>(u1, u5),
            _mm256_permute2f128_ps::<0x31>(u2, u6),
            _mm256_permute2f128_ps::<0x31>(u3, u7),
        ]
    }
}

lane_march!("avx2,fma");

/// Per ray of a lanes march, as `trace_in` sets it up: the box's entry, segment count and last length, the
/// texture-space ray a + b t, its direction and its first value.
pub(super) struct RaySetup<const N: usize> {
    pub t0: [f32; N],
    pub count: [i32; N],
    pub last_len: [f32; N],
    pub a: [[f32; N]; 3],
    pub b: [[f32; N]; 3],
    pub dir: [[f32; N]; 3],
    pub s_front: [f32; N],
    /// The rays that meet the volume, one bit each.
    pub live: u32,
}

impl<const N: usize> RaySetup<N> {
    #[inline(always)]
    pub(super) fn new<const CENTRAL: bool>(scene: &Scene, voxels: &GradientVolume, rays: &[Ray; N]) -> Self {
        let volume = &scene.volume;
        let field = PackedField::<CENTRAL> { voxels };
        let mut s = RaySetup {
            t0: [0.0; N],
            count: [0; N],
            last_len: [scene.step_mm; N],
            a: [[0.0; N]; 3],
            b: [[0.0; N]; 3],
            dir: [[0.0; N]; 3],
            s_front: [0.0; N],
            live: 0,
        };
        for (l, ray) in rays.iter().enumerate() {
            for (axis, d) in s.dir.iter_mut().zip(ray.dir.to_array()) {
                axis[l] = d;
            }
            let Some((e0, e1)) = intersect_box(ray, volume.bounds()) else {
                continue;
            };
            let segments = scene.segments(e0, e1);
            let ta = volume.world_to_texture(ray.origin);
            let tb = volume.world_to_texture(ray.origin + ray.dir) - ta;
            for (k, (a, b)) in s.a.iter_mut().zip(&mut s.b).enumerate() {
                (a[l], b[l]) = (ta[k], tb[k]);
            }
            s.t0[l] = e0;
            s.count[l] = segments as i32;
            s.last_len[l] = scene.last_segment_mm(e0, e1, segments);
            s.s_front[l] = field.value(ta + tb * e0);
            s.live |= 1 << l;
        }
        s
    }
}

/// The lanes in `empty` (one bit each) jump to the first segment after their empty brick, which ends at `exits`
/// (rays from `t0` in steps of `dt`, `count` segments), where that is ahead of their `step`: the first whose back
/// end leaves the brick (`first_segment_after`, pre-integrated segments) or whose midpoint lies beyond it
/// (`first_midpoint_after`, point samples), as `first` says. Returns which lanes jumped.
#[inline(always)]
pub(super) fn jump_lanes<const N: usize>(
    empty: u32,
    exits: &[f32; N],
    (t0, dt, count): (&[f32; N], f32, &[i32; N]),
    step: &mut [i32; N],
    first: impl Fn(f32, f32, f32, u32) -> u32,
) -> u32 {
    let mut jumped = 0u32;
    let mut jump = empty;
    while jump != 0 {
        let l = jump.trailing_zeros() as usize;
        jump &= jump - 1;
        let next = first(exits[l], t0[l], dt, count[l] as u32);
        if next > step[l] as u32 {
            step[l] = next as i32;
            jumped |= 1 << l;
        }
    }
    jumped
}

/// `partial_segment` of the lanes in `partial` (one bit each), whose segments are `lens` long: per ray, between
/// the lane steps.
#[inline(always)]
pub(super) fn partial_lanes<const N: usize>(seg: &mut [[f32; N]; 4], lens: &[f32; N], partial: u32, dt: f32) {
    for l in (0..N).filter(|l| partial & (1 << l) != 0) {
        let mut s = [seg[0][l], seg[1][l], seg[2][l], seg[3][l]];
        partial_segment(&mut s, lens[l] / dt);
        for c in 0..4 {
            seg[c][l] = s[c];
        }
    }
}

/// The rays' composited colours and opacities over the background each sees.
#[inline(always)]
pub(super) fn over_background<const N: usize>(
    scene: &Scene,
    tables: &RgbaTables,
    rays: &[Ray; N],
    colour: [[f32; N]; 3],
    alpha: [f32; N],
) -> [Rgb; N] {
    std::array::from_fn(|l| {
        let c = Vec3::new(colour[0][l], colour[1][l], colour[2][l]);
        background_behind(scene, tables, rays[l], c, alpha[l])
    })
}

#[cfg(test)]
pub(super) mod tests {
    use crate::render::simd::cpu_runs;
    use std::sync::Arc;

    use super::*;
    use crate::render::fixtures::Fixture;
    use crate::render::shading::{LightDirection, ShadeAt};
    use crate::render::{render, render_pixel, RenderMode};

    /// The lane marches' test cases beside shading: the gradients they read (packed central differences or
    /// precomputed Sobel ones), the step (0.37 and 1.3 leave partial last segments) and empty-space skipping.
    pub(in crate::render) const LANE_CASES: [(&str, f32, bool); 3] = [
        ("central", 0.5, true),
        ("precomputed", 0.37, true),
        ("central", 1.3, false),
    ];

    /// The lane marches' shading cases: a headlight or a light of its own, lit at the midpoints or the sample
    /// points, and unshaded; a whole Phong exponent with the headlight, a fractional one with the light.
    pub(in crate::render) fn lane_shadings() -> [Option<Shading>; 5] {
        let light = LightDirection::View(Vec3::new(-0.5, 0.6, 0.65));
        let (headlight, midpoint, back) = (
            LightDirection::Headlight,
            ShadeAt::SegmentMidpoint,
            ShadeAt::SamplePoints,
        );
        [
            Some((headlight, midpoint)),
            Some((light, midpoint)),
            Some((headlight, back)),
            Some((light, back)),
            None,
        ]
        .map(|shading| {
            shading.map(|(light, at)| Shading {
                light,
                at,
                light_colour: [1.0, 0.8, 0.6],
                // The headlight's cases raise the default whole exponent by multiplication, the light's a
                // fractional one by the polynomials (`shading::phong`'s two ways).
                shininess: if light == headlight { 10.0 } else { 7.5 },
                ..Shading::default()
            })
        })
    }

    /// A 21x21 frame of `fixture` for a lane test (whole tiles in lanes, the rest one ray at a time) in the case
    /// `(gradients, step, skipping)` of [`LANE_CASES`], shaded by `shading`.
    pub(in crate::render) fn lane_builder(
        fixture: Fixture,
        (gradients, step, skipping): (&str, f32, bool),
        shading: Option<Shading>,
    ) -> crate::render::SceneBuilder {
        let mut b = fixture.builder(24, 21);
        b.step = step;
        b.empty_space_skipping = skipping;
        b.gradients = if gradients == "central" {
            Gradients::CentralPacked(Arc::new(GradientVolume::central_differences(&b.volume)))
        } else {
            let op = crate::volume::gradient::GradientOperator::Sobel;
            let g = GradientVolume::compute(&b.volume, op, crate::volume::gradient::Smoothing::None);
            Gradients::Precomputed(Arc::new(g))
        };
        b.shading = shading;
        b
    }

    /// Every pixel of `scene`, one ray at a time, as `render` makes it.
    pub(in crate::render) fn one_ray_at_a_time(scene: &Scene) -> Vec<Rgb> {
        let mut out = Vec::new();
        for y in 0..scene.height {
            for x in 0..scene.width {
                out.push(super::super::sanitize(render_pixel(scene, x, y)));
            }
        }
        out
    }

    /// On a CPU with AVX-512 `render` marches 4x4 blocks of whole tiles in sixteen lanes and the rest in eight, so
    /// the test below covers both there; this one compares the two directly, on the same rays.
    #[test]
    fn sixteen_rays_in_lanes_are_two_runs_of_eight_bit_for_bit() {
        if !cpu_runs(Level::Avx512, "the sixteen lanes are") {
            return;
        }
        check_sixteen_lanes(|lanes, rays| lanes.wide().unwrap().trace(rays));
    }

    /// Where AVX2 is the widest level `render` marches those blocks in two registers of eight; this compares them
    /// with two runs of eight on any CPU with AVX2, AVX-512 included (where `render` would not take them).
    #[test]
    fn sixteen_rays_in_two_registers_are_two_runs_of_eight_bit_for_bit() {
        if !cpu_runs(Level::Avx2, "the lanes are") {
            return;
        }
        check_sixteen_lanes(|lanes, rays| PairedLanes(lanes).trace(rays));
    }

    /// `sixteen(lanes, rays)`, a march of sixteen rays at once, against two runs of eight lanes on the same rays, bit
    /// for bit, on every fixture lit at the midpoints and at the sample points, with and without skipping.
    fn check_sixteen_lanes(sixteen: impl Fn(Lanes<'_>, &[Ray; 16]) -> [Rgb; 16]) {
        let light = LightDirection::View(Vec3::new(-0.5, 0.6, 0.65));
        for fixture in Fixture::ALL {
            for (at, light, skipping) in [
                (ShadeAt::SegmentMidpoint, LightDirection::Headlight, true),
                (ShadeAt::SamplePoints, light, true),
                (ShadeAt::SegmentMidpoint, light, false),
            ] {
                let mut b = fixture.builder(24, 16);
                b.step = 0.45;
                b.empty_space_skipping = skipping;
                b.gradients = Gradients::CentralPacked(Arc::new(GradientVolume::central_differences(&b.volume)));
                b.shading = Some(Shading {
                    light,
                    at,
                    light_colour: [1.0, 0.8, 0.6],
                    ..Shading::default()
                });
                let c = fixture.classification(RenderMode::Rgba, &b.volume, 8);
                let scene = b.build(&c).unwrap();
                let lanes = Lanes::of(&scene).unwrap();
                let mut lit = 0;
                for y in (0..16).step_by(2) {
                    for x0 in [0, 8] {
                        let rays: [Ray; 16] = std::array::from_fn(|k| {
                            let (x, y) = (x0 + (k % 8) as u32, y + (k / 8) as u32);
                            scene.camera.ray(x as f32, y as f32, scene.width, scene.height)
                        });
                        let wide = sixteen(lanes, &rays);
                        for h in 0..2 {
                            let eight = lanes.trace(&std::array::from_fn(|k| rays[8 * h + k]));
                            for (k, want) in eight.iter().enumerate() {
                                let got = wide[8 * h + k];
                                let bits = |c: &Rgb| [c.r.to_bits(), c.g.to_bits(), c.b.to_bits()];
                                assert_eq!(
                                    bits(&got),
                                    bits(want),
                                    "{fixture:?} {at:?} ({x0}, {y}) lane {}",
                                    8 * h + k
                                );
                                lit += usize::from(want.r > 0.0);
                            }
                        }
                    }
                }
                assert!(lit > 0, "{fixture:?}: a black frame tests nothing");
            }
        }
    }

    #[test]
    fn eight_rays_in_lanes_are_the_one_ray_march_bit_for_bit() {
        if !cpu_runs(Level::Avx2, "the lanes are") {
            return;
        }
        for fixture in Fixture::ALL {
            for (gradients, step, skipping) in LANE_CASES {
                for shading in lane_shadings() {
                    let b = lane_builder(fixture, (gradients, step, skipping), shading);
                    let c = fixture.classification(RenderMode::Rgba, &b.volume, 8);
                    let scene = b.build(&c).unwrap();
                    assert!(Lanes::of(&scene).is_some());
                    let case = format!("{fixture:?} {gradients} step {step} skipping {skipping} {shading:?}");
                    let lanes = render(&scene).linear;
                    let expected = one_ray_at_a_time(&scene);
                    assert!(
                        expected.iter().any(|c| c.r > 0.0),
                        "{case}: a black frame tests nothing"
                    );
                    for (i, (got, want)) in lanes.iter().zip(&expected).enumerate() {
                        let bits = |c: &Rgb| [c.r.to_bits(), c.g.to_bits(), c.b.to_bits()];
                        assert_eq!(bits(got), bits(want), "{case}: pixel {i}: {got:?} against {want:?}");
                    }
                }
            }
        }
    }

    lane_operation_tests!(
        Level::Avx2,
        phong_in_lanes_is_the_one_ray_phong_bit_for_bit,
        the_brick_look_up_in_lanes_is_the_skippers_bit_for_bit
    );

    /// `phong` in `N` lanes against `shading::phong`, bit for bit: both of its ways (whole exponents multiplied,
    /// others by the polynomials), over [0, 1] with its ends, subnormals, -0 and NaN.
    pub(in crate::render) fn check_phong_lanes<const N: usize>(phong: impl Fn(&[f32; N], f32) -> [f32; N]) {
        let mut xs: Vec<f32> = (0..=4096).map(|i| i as f32 / 4096.0).collect();
        xs.extend([
            f32::from_bits(1),
            1e-39,
            f32::MIN_POSITIVE,
            1e-20,
            f32::NAN,
            -0.0,
            0.999_999_9,
        ]);
        xs.resize(xs.len().next_multiple_of(N), 0.5);
        for p in [0.0f32, 1.0, 2.0, 3.0, 7.5, 10.0, 16.0, 17.0, 128.0, 1000.0] {
            for x in xs.chunks_exact(N) {
                let x: [f32; N] = x.try_into().unwrap();
                let lanes = phong(&x, p);
                for (l, &x) in x.iter().enumerate() {
                    let want = crate::render::shading::phong(x, p);
                    assert_eq!(
                        lanes[l].to_bits(),
                        want.to_bits(),
                        "phong({x:e}, {p}): {} against {want}",
                        lanes[l]
                    );
                }
            }
        }
    }

    /// `look_up` in `N` lanes (`a`, `b`, `t` per lane, the lanes in `probe`) against the skipper's brick look-up,
    /// bit for bit: a power-of-two brick (multiplied by its reciprocal) and one that is not (divided), over volumes
    /// whose last bricks are partial, every third brick empty; some axes parallel to the faces, some directions NaN,
    /// some points far outside; and a grid that skips nothing.
    pub(in crate::render) fn check_look_up_lanes<const N: usize>(
        look_up: impl Fn(&EmptySpaceGrid, &[[f32; N]; 3], &[[f32; N]; 3], &[f32; N], u32) -> ([f32; N], u32),
    ) {
        for (brick, bricks, dims) in [(8, [3, 2, 5], [20, 16, 37]), (6, [4, 3, 2], [20, 16, 12])] {
            let n = bricks.iter().product::<u32>();
            let grid = EmptySpaceGrid::new(brick, bricks, (0..n).map(|i| u32::from(i % 3 == 0)).collect(), dims);
            let mut rng = crate::test_rng::XorShift(0x2545_f491_4f6c_dd1d);
            let mut next = || rng.next_f32();
            for round in 0..500 {
                let mut a = [[0.0f32; N]; 3];
                let mut b = [[0.0f32; N]; 3];
                let mut t = [0.0f32; N];
                for l in 0..N {
                    for k in 0..3 {
                        a[k][l] = next() * 1.4 - 0.2;
                        b[k][l] = match (round + l + k) % 11 {
                            0 => 0.0,
                            1 => -0.0,
                            2 if round % 5 == 0 => f32::NAN,
                            _ => (next() - 0.5) * 0.1,
                        };
                    }
                    t[l] = if round % 7 == 0 { next() * 1e4 } else { next() * 10.0 };
                }
                let probe = ((round as u32 * 2971) & ((1 << N) - 1)) | 1;
                let (exit, empty) = look_up(&grid, &a, &b, &t, probe);
                for l in (0..N).filter(|l| probe & (1 << l) != 0) {
                    let (al, bl) = (
                        Vec3::new(a[0][l], a[1][l], a[2][l]),
                        Vec3::new(b[0][l], b[1][l], b[2][l]),
                    );
                    let (cell, is_empty) = grid.brick_at(al + bl * t[l]).unwrap();
                    let want = grid.brick_exit(cell, al, bl);
                    assert_eq!(
                        exit[l].to_bits(),
                        want.to_bits(),
                        "round {round} lane {l}: {} against {want}",
                        exit[l]
                    );
                    assert_eq!(empty & (1 << l) != 0, is_empty, "round {round} lane {l}");
                }
                assert_eq!(empty & !probe, 0, "round {round}: only probed lanes answer");
            }
        }
        // Nothing skipped: no brick ends, none is empty.
        let none = EmptySpaceGrid::new(u32::MAX, [1, 1, 1], vec![0], [4, 4, 4]);
        let zero = [[0.0; N]; 3];
        let all = ((1u64 << N) - 1) as u32;
        assert_eq!(look_up(&none, &zero, &zero, &[0.0; N], all), ([f32::INFINITY; N], 0));
    }

    #[test]
    fn other_scenes_are_traced_one_ray_at_a_time() {
        let spectral = Fixture::BlueCube.scene(RenderMode::Spectral, 16, 8, 1.0, 4).unwrap();
        assert!(Lanes::of(&spectral).is_none());
        let mut b = Fixture::BlueCube.builder(16, 8);
        b.gradients = Gradients::OnTheFly(crate::volume::gradient::GradientOperator::CentralDifference);
        let c = Fixture::BlueCube.classification(RenderMode::Rgba, &b.volume, 4);
        let on_the_fly = b.clone().build(&c).unwrap();
        assert!(Lanes::of(&on_the_fly).is_none());
        b.style = RenderStyle::Isosurface;
        b.isosurfaces = Fixture::BlueCube.isosurfaces(&b.volume);
        b.gradients = Gradients::CentralPacked(Arc::new(GradientVolume::central_differences(&b.volume)));
        assert!(Lanes::of(&b.build(&c).unwrap()).is_none());
    }
}
