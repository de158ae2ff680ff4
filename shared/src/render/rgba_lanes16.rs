//! The RGBA lanes' march ([`super::rgba_lanes`]) for sixteen rays at once, one per lane of an AVX-512 register: the
//! same IEEE operations in the same order, so the same images bit for bit. Sixteen lanes halve the march's vector
//! instructions per ray where a CPU executes 512-bit operations at full width; the per-ray reads (each ray's texel
//! pairs and table entries) stay one load per ray. [`super::rgba_lanes::Lanes::wide`] offers it on a CPU with
//! AVX-512 (`Level::Avx512`); the comments of the eight-lane march explain each step, which this one follows line
//! by line.

use std::arch::x86_64::*;

use glam::Vec3;

use super::empty_space::EmptySpaceGrid;
use super::rgba_lanes::{jump_lanes, over_background, partial_lanes, transpose, RaySetup};
use super::scene::{RgbaTables, Scene};
use super::segments::first_segment_after;
use super::shading::{Shading, EXP2_LOWEST, EXP2_SERIES, LOG2_SERIES, SURFACE_GRADIENT};
use super::RGBA_OPAQUE_ALPHA;
use crate::camera::Ray;
use crate::color::Rgb;
use crate::transfer::preintegration::PreIntegrationTable;
use crate::volume::gradient::{GradientVolume, VALUE_OFFSET};

/// Rays traced together.
pub(super) const LANES: usize = 16;

pub(super) type F16 = __m512;
pub(super) type V16 = [F16; 3];
/// One bit per lane.
pub(super) type M16 = __mmask16;

macro_rules! wide {
    ($($item:item)*) => {
        $(
            #[inline]
            #[target_feature(enable = "avx2,fma,avx512f,avx512vl,avx512bw,avx512dq")]
            $item
        )*
    };
}

wide! {
    pub(super) fn splat(x: f32) -> F16 {
        _mm512_set1_ps(x)
    }
    pub(super) fn zero() -> F16 {
        _mm512_setzero_ps()
    }
    pub(super) fn add(a: F16, b: F16) -> F16 {
        _mm512_add_ps(a, b)
    }
    pub(super) fn sub(a: F16, b: F16) -> F16 {
        _mm512_sub_ps(a, b)
    }
    pub(super) fn mul(a: F16, b: F16) -> F16 {
        _mm512_mul_ps(a, b)
    }
    pub(super) fn div(a: F16, b: F16) -> F16 {
        _mm512_div_ps(a, b)
    }
    pub(super) fn min(a: F16, b: F16) -> F16 {
        _mm512_min_ps(a, b)
    }
    pub(super) fn max(a: F16, b: F16) -> F16 {
        _mm512_max_ps(a, b)
    }
    fn floor(a: F16) -> F16 {
        _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(a)
    }
    /// `a` where `mask`, else `b`.
    pub(super) fn select(mask: M16, a: F16, b: F16) -> F16 {
        _mm512_mask_blend_ps(mask, b, a)
    }
    pub(super) fn is_nan(a: F16) -> M16 {
        _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(a, a)
    }
    fn lt(a: F16, b: F16) -> M16 {
        _mm512_cmp_ps_mask::<_CMP_LT_OQ>(a, b)
    }
    fn gt(a: F16, b: F16) -> M16 {
        _mm512_cmp_ps_mask::<_CMP_GT_OQ>(a, b)
    }
    fn ge(a: F16, b: F16) -> M16 {
        _mm512_cmp_ps_mask::<_CMP_GE_OQ>(a, b)
    }
    fn lerp(a: F16, b: F16, w: F16) -> F16 {
        add(mul(a, sub(splat(1.0), w)), mul(b, w))
    }
    fn lerp_table(a: F16, b: F16, w: F16) -> F16 {
        add(a, mul(sub(b, a), w))
    }
    pub(super) fn point(a: &V16, b: &V16, t: F16) -> V16 {
        [add(a[0], mul(b[0], t)), add(a[1], mul(b[1], t)), add(a[2], mul(b[2], t))]
    }
    fn dot(x: V16, y: V16) -> F16 {
        add(add(mul(x[0], y[0]), mul(x[1], y[1])), mul(x[2], y[2]))
    }
    pub(super) fn load(x: &[f32; LANES]) -> F16 {
        // SAFETY: sixteen f32 are 64 bytes; the unaligned load reads exactly them.
        unsafe { _mm512_loadu_ps(x.as_ptr()) }
    }
    pub(super) fn store(x: F16) -> [f32; LANES] {
        let mut out = [0.0; LANES];
        // SAFETY: as in `load`.
        unsafe { _mm512_storeu_ps(out.as_mut_ptr(), x) };
        out
    }
    pub(super) fn load_i(x: &[i32; LANES]) -> __m512i {
        // SAFETY: as in `load`.
        unsafe { _mm512_loadu_si512(x.as_ptr().cast()) }
    }
    pub(super) fn store_i(x: __m512i) -> [i32; LANES] {
        let mut out = [0; LANES];
        // SAFETY: as in `load`.
        unsafe { _mm512_storeu_si512(out.as_mut_ptr().cast(), x) };
        out
    }
    fn high_half(w: __m512i) -> F16 {
        _mm512_cvtepi32_ps(_mm512_srai_epi32::<16>(w))
    }
    fn low_half(w: __m512i) -> F16 {
        _mm512_cvtepi32_ps(_mm512_srai_epi32::<16>(_mm512_slli_epi32::<16>(w)))
    }
}

struct Taps16 {
    i0: [__m512i; 3],
    i1: [__m512i; 3],
    w: V16,
}

wide! {
    fn taps(dims: [u32; 3], p: V16) -> Taps16 {
        let mut taps = Taps16 {
            i0: [_mm512_setzero_si512(); 3],
            i1: [_mm512_setzero_si512(); 3],
            w: [zero(); 3],
        };
        for k in 0..3 {
            let n = splat(dims[k] as f32);
            let u = sub(mul(p[k], n), splat(0.5));
            let u = select(is_nan(u), zero(), u);
            let f = floor(u);
            let last = max(sub(n, splat(1.0)), zero());
            taps.w[k] = sub(u, f);
            taps.i0[k] = _mm512_cvttps_epi32(min(max(f, zero()), last));
            taps.i1[k] = _mm512_cvttps_epi32(min(max(add(f, splat(1.0)), zero()), last));
        }
        taps
    }

    fn filter(c: [F16; 8], w: &V16) -> F16 {
        let (c00, c10) = (lerp(c[0], c[1], w[0]), lerp(c[2], c[3], w[0]));
        let (c01, c11) = (lerp(c[4], c[5], w[0]), lerp(c[6], c[7], w[0]));
        lerp(lerp(c00, c10, w[1]), lerp(c01, c11, w[1]), w[2])
    }

    /// The eight corners' words per lane, as `rgba_lanes::corner_words` reads them: each lane's four texel pairs are
    /// four 16-byte loads, four lanes to a register (lanes k, k + 4, k + 8, k + 12 in register k), transposed in
    /// each 128-bit quarter.
    fn corner_words(voxels: &GradientVolume, t: &Taps16) -> ([__m512i; 8], [__m512i; 8]) {
        let [nx, ny, _] = voxels.dims().map(|n| n as i32);
        let first = _mm512_min_epi32(t.i0[0], _mm512_set1_epi32(nx - 2));
        let x0_is_first = _mm512_cmpeq_epi32_mask(t.i0[0], first);
        let x1_is_second = _mm512_cmpeq_epi32_mask(t.i1[0], _mm512_add_epi32(first, _mm512_set1_epi32(1)));
        let (row_y, slice_z) = (_mm512_set1_epi32(nx), _mm512_set1_epi32(nx * ny));
        let (y0, y1) = (_mm512_mullo_epi32(t.i0[1], row_y), _mm512_mullo_epi32(t.i1[1], row_y));
        let (z0, z1) = (_mm512_mullo_epi32(t.i0[2], slice_z), _mm512_mullo_epi32(t.i1[2], slice_z));
        let rows = [
            _mm512_add_epi32(y0, z0),
            _mm512_add_epi32(y1, z0),
            _mm512_add_epi32(y0, z1),
            _mm512_add_epi32(y1, z1),
        ];
        let texels = voxels.texels().as_ptr();
        let (mut xy, mut zw) = ([_mm512_setzero_si512(); 8], [_mm512_setzero_si512(); 8]);
        for (r, row) in rows.into_iter().enumerate() {
            let pairs = store_i(_mm512_add_epi32(row, first));
            // SAFETY: as in `rgba_lanes::corner_words`: texels `pair` and `pair + 1` lie in one row of the volume.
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
            let word = |x: F16| _mm512_castps_si512(x);
            let (left_xy, left_zw) = (
                word(_mm512_shuffle_ps::<0x44>(t0, t2)),
                word(_mm512_shuffle_ps::<0xEE>(t0, t2)),
            );
            let (right_xy, right_zw) = (
                word(_mm512_shuffle_ps::<0x44>(t1, t3)),
                word(_mm512_shuffle_ps::<0xEE>(t1, t3)),
            );
            // `_mm512_mask_blend_epi32(k, a, b)` is b where k.
            xy[2 * r] = _mm512_mask_blend_epi32(x0_is_first, right_xy, left_xy);
            zw[2 * r] = _mm512_mask_blend_epi32(x0_is_first, right_zw, left_zw);
            xy[2 * r + 1] = _mm512_mask_blend_epi32(x1_is_second, left_xy, right_xy);
            zw[2 * r + 1] = _mm512_mask_blend_epi32(x1_is_second, left_zw, right_zw);
        }
        (xy, zw)
    }

    fn value_of(t: &Taps16, zw: &[__m512i; 8]) -> F16 {
        let mut c = [zero(); 8];
        for (c, &zw) in c.iter_mut().zip(zw) {
            *c = high_half(zw);
        }
        mul(add(filter(c, &t.w), splat(VALUE_OFFSET)), splat(1.0 / 65535.0))
    }

    pub(super) fn value(voxels: &GradientVolume, p: V16) -> F16 {
        let t = taps(voxels.dims(), p);
        let (_, zw) = corner_words(voxels, &t);
        value_of(&t, &zw)
    }

    fn gradient_of<const CENTRAL: bool>(
        voxels: &GradientVolume,
        p: V16,
        t: &Taps16,
        xy: &[__m512i; 8],
        zw: &[__m512i; 8],
    ) -> V16 {
        let dims = voxels.dims();
        let (mut x, mut y, mut z) = ([zero(); 8], [zero(); 8], [zero(); 8]);
        for c in 0..8 {
            (x[c], y[c], z[c]) = (low_half(xy[c]), high_half(xy[c]), low_half(zw[c]));
        }
        let unit = splat(voxels.unit());
        let mut g = [mul(filter(x, &t.w), unit), mul(filter(y, &t.w), unit), mul(filter(z, &t.w), unit)];
        if CENTRAL {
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

    fn gradient<const CENTRAL: bool>(voxels: &GradientVolume, p: V16) -> V16 {
        let t = taps(voxels.dims(), p);
        let (xy, zw) = corner_words(voxels, &t);
        gradient_of::<CENTRAL>(voxels, p, &t, &xy, &zw)
    }

    pub(super) fn value_and_gradient<const CENTRAL: bool>(voxels: &GradientVolume, p: V16) -> (F16, V16) {
        let t = taps(voxels.dims(), p);
        let (xy, zw) = corner_words(voxels, &t);
        (value_of(&t, &zw), gradient_of::<CENTRAL>(voxels, p, &t, &xy, &zw))
    }

    /// `PreIntegrationTable::lookup` for sixteen segments, each ray's four entries two 32-byte loads, transposed as
    /// two groups of eight.
    fn lookup(table: &PreIntegrationTable, front: F16, back: F16) -> [F16; 4] {
        let top = splat((table.size - 1) as f32);
        let last = _mm512_set1_epi32(table.size as i32 - 2);
        let locate = |v: F16| {
            let x = mul(min(max(v, zero()), splat(1.0)), top);
            let i = _mm512_min_epi32(_mm512_cvttps_epi32(x), last);
            (i, sub(x, _mm512_cvtepi32_ps(i)))
        };
        let ((f0, wf), (b0, wb)) = (locate(front), locate(back));
        let entries = store_i(_mm512_add_epi32(_mm512_mullo_epi32(b0, _mm512_set1_epi32(table.size as i32)), f0));
        let base = table.rgba.as_ptr().cast::<f32>();
        let row = |offset: usize| {
            let group = |lanes: &[i32]| {
                let mut pairs = [_mm256_setzero_ps(); 8];
                for (pair, &e) in pairs.iter_mut().zip(lanes) {
                    // SAFETY: as in `rgba_lanes::lookup`: entries e + offset and e + offset + 1 lie in the table.
                    *pair = unsafe { _mm256_loadu_ps(base.add(4 * (e as u32 as usize + offset))) };
                }
                transpose(pairs)
            };
            let (lo, hi) = (group(&entries[..8]), group(&entries[8..]));
            let both = |k: usize| _mm512_insertf32x8::<1>(_mm512_castps256_ps512(lo[k]), hi[k]);
            [both(0), both(1), both(2), both(3), both(4), both(5), both(6), both(7)]
        };
        let [r0, g0, b0, a0, r1, g1, b1, a1] = row(0);
        let [r2, g2, b2, a2, r3, g3, b3, a3] = row(table.size);
        let mut out = [zero(); 4];
        for (out, (a00, a10, a01, a11)) in
            out.iter_mut()
                .zip([(r0, r1, r2, r3), (g0, g1, g2, g3), (b0, b1, b2, b3), (a0, a1, a2, a3)])
        {
            let lo = lerp_table(a00, a10, wf);
            let hi = lerp_table(a01, a11, wf);
            *out = lerp_table(lo, hi, wb);
        }
        out
    }

    /// `shading::phong` in lanes.
    fn phong(x: F16, p: f32) -> F16 {
        let subnormal = lt(x, splat(f32::MIN_POSITIVE));
        let xs = select(subnormal, mul(x, splat(8_388_608.0)), x);
        let bits = _mm512_castps_si512(xs);
        let offset = _mm512_sub_epi32(bits, _mm512_set1_epi32(0x3f35_04f3));
        let e = sub(
            _mm512_cvtepi32_ps(_mm512_srai_epi32::<23>(offset)),
            select(subnormal, splat(23.0), zero()),
        );
        let m = _mm512_castsi512_ps(_mm512_sub_epi32(
            bits,
            _mm512_and_si512(offset, _mm512_set1_epi32(!0x007f_ffff)),
        ));
        let s = div(sub(m, splat(1.0)), add(m, splat(1.0)));
        let s2 = mul(s, s);
        let c = LOG2_SERIES.map(|c| splat(c));
        let series = add(
            c[0],
            mul(s2, add(c[1], mul(s2, add(c[2], mul(s2, add(c[3], mul(s2, c[4]))))))),
        );
        let y = mul(splat(p), add(e, mul(s, series)));
        let n = floor(add(y, splat(0.5)));
        let f = sub(y, n);
        let c = EXP2_SERIES.map(|c| splat(c));
        let mut series = c[7];
        for k in (0..7).rev() {
            series = add(c[k], mul(f, series));
        }
        let scale = _mm512_slli_epi32::<23>(_mm512_add_epi32(_mm512_cvttps_epi32(n), _mm512_set1_epi32(127)));
        let power = mul(series, _mm512_castsi512_ps(scale));
        let defined = gt(x, zero()) & ge(y, splat(EXP2_LOWEST));
        select(defined, power, zero())
    }

    /// `Lit::at` of sixteen volume samples: ambient, direct and specular.
    pub(super) fn lit(g: V16, dir: V16, light: Option<Vec3>, min_spacing_mm: f32, shading: &Shading) -> (F16, F16, F16) {
        let one = splat(1.0);
        let len = _mm512_sqrt_ps(dot(g, g));
        let shaded = lt(len, splat(f32::INFINITY)) & gt(len, zero());
        let w = div(mul(len, splat(min_spacing_mm)), splat(SURFACE_GRADIENT));
        let w = min(max(w, zero()), one);
        let n = [div(g[0], len), div(g[1], len), div(g[2], len)];
        let negate = |x: F16| _mm512_xor_ps(x, splat(-0.0));
        let l = match light {
            Some(l) => [splat(l.x), splat(l.y), splat(l.z)],
            None => [negate(dir[0]), negate(dir[1]), negate(dir[2])],
        };
        let abs = |x: F16| _mm512_andnot_ps(splat(-0.0), x);
        let cos = min(abs(dot(n, l)), one);
        let cos_h = match light {
            None => cos,
            Some(_) => {
                let h = [sub(l[0], dir[0]), sub(l[1], dir[1]), sub(l[2], dir[2])];
                let hl = _mm512_sqrt_ps(dot(h, h));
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

    /// `RaySkipper::look_up` of the lanes in `probe`: where each ray leaves the brick its point lies in, and which
    /// of those bricks are empty.
    pub(super) fn look_up(grid: &EmptySpaceGrid, a: &V16, b: &V16, t: F16, probe: u32) -> (F16, u32) {
        if grid.brick == u32::MAX {
            return (splat(f32::INFINITY), 0);
        }
        let p = point(a, b, t);
        let size = grid.brick as f32;
        let mut brick = [_mm512_setzero_si512(); 3];
        let mut exit = [zero(); 3];
        for k in 0..3 {
            let dims = splat(grid.dims[k] as f32);
            let voxel = max(floor(mul(p[k], dims)), zero());
            let bricks = if grid.brick.is_power_of_two() {
                mul(voxel, splat(1.0 / size))
            } else {
                div(voxel, splat(size))
            };
            let last = splat((grid.bricks[k] - 1) as f32);
            brick[k] = _mm512_cvttps_epi32(min(bricks, last));
            let lo = div(mul(_mm512_cvtepi32_ps(brick[k]), splat(size)), dims);
            let next = _mm512_cvtepi32_ps(_mm512_add_epi32(brick[k], _mm512_set1_epi32(1)));
            let hi = min(div(mul(next, splat(size)), dims), splat(1.0));
            let ahead = gt(b[k], zero());
            let behind = lt(b[k], zero());
            let face = select(ahead, hi, lo);
            exit[k] = select(ahead | behind, div(sub(face, a[k]), b[k]), splat(f32::INFINITY));
        }
        let exit = min(min(exit[0], exit[2]), min(exit[1], exit[2]));
        let [nx, ny, _] = grid.bricks.map(|n| _mm512_set1_epi32(n as i32));
        let index = _mm512_add_epi32(
            _mm512_mullo_epi32(_mm512_add_epi32(_mm512_mullo_epi32(brick[2], ny), brick[1]), nx),
            brick[0],
        );
        let indices = store_i(index);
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
}

/// `rgba_lanes::march` for sixteen rays.
///
/// # Safety
/// The CPU has AVX-512 F, VL, BW and DQ, and every texel and table index fits an i32
/// ([`super::rgba_lanes::Lanes::of`], [`super::rgba_lanes::Lanes::wide`]).
#[target_feature(enable = "avx2,fma,avx512f,avx512vl,avx512bw,avx512dq")]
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
        mut live,
    } = RaySetup::<LANES>::new::<CENTRAL>(scene, voxels, rays);
    let mut step = [0i32; LANES];
    let (av, bv, dirv) = (a.map(|x| load(&x)), b.map(|x| load(&x)), dir.map(|x| load(&x)));
    let (t0v, last_len_v, countv) = (load(&t0), load(&last_len), load_i(&count));
    let dtv = splat(dt);
    let light_colour = scene.shading.map_or([1.0; 3], |s| s.light_colour);
    let mut colour = [zero(); 3];
    let mut alpha = zero();
    let mut known = [f32::NEG_INFINITY; LANES];
    let mut i = load_i(&step);
    let mut t_front = add(t0v, mul(_mm512_cvtepi32_ps(i), dtv));
    loop {
        let mut probed = 0u32;
        loop {
            let short = _mm512_cmpgt_epi32_mask(countv, i);
            live &= u32::from(short);
            let unknown = _mm512_cmp_ps_mask::<_CMP_NLT_UQ>(t_front, load(&known));
            let probe = live & !probed & u32::from(unknown);
            if probe == 0 {
                break;
            }
            let (exit, empty) = look_up(&scene.empty_space, &av, &bv, t_front, probe);
            known = store(select(probe as M16, exit, load(&known)));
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
            probed &= !jumped;
            i = load_i(&step);
            t_front = add(t0v, mul(_mm512_cvtepi32_ps(i), dtv));
            let landed = value(voxels, point(&av, &bv, t_front));
            s_front = store(select(jumped as M16, landed, load(&s_front)));
        }
        if live == 0 {
            break;
        }
        let m = live as M16;
        let is_last = _mm512_cmpeq_epi32_mask(_mm512_add_epi32(i, _mm512_set1_epi32(1)), countv);
        let len = select(is_last, last_len_v, dtv);
        let t_back = add(t_front, len);
        let (s_back, g_back) = if AT_BACK {
            value_and_gradient::<CENTRAL>(voxels, point(&av, &bv, t_back))
        } else {
            (value(voxels, point(&av, &bv, t_back)), [zero(); 3])
        };
        let front = load(&s_front);
        let mut seg = lookup(table, front, s_back);
        let partial = m & _mm512_cmp_ps_mask::<_CMP_NEQ_UQ>(len, dtv);
        if partial != 0 {
            let mut lanes = seg.map(|x| store(x));
            partial_lanes(&mut lanes, &store(len), u32::from(partial), dt);
            seg = lanes.map(|x| load(&x));
        }
        let visible = m & ((gt(seg[3], zero()) | gt(seg[0], zero())) | (gt(seg[1], zero()) | gt(seg[2], zero())));
        if visible != 0 {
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
                let e = mul(splat(light_colour[c]), splat(1.0));
                let factor = add(ambient, mul(e, direct));
                let lit_c = add(mul(factor, seg[c]), mul(mul(e, specular), seg[3]));
                colour[c] = select(visible, add(colour[c], mul(weight, lit_c)), colour[c]);
            }
            alpha = select(visible, add(alpha, mul(weight, seg[3])), alpha);
            let opaque = visible & ge(alpha, splat(RGBA_OPAQUE_ALPHA));
            live &= !u32::from(opaque);
        }
        s_front = store(select(m, s_back, front));
        i = _mm512_mask_add_epi32(i, m, i, _mm512_set1_epi32(1));
        t_front = add(t0v, mul(_mm512_cvtepi32_ps(i), dtv));
        step = store_i(i);
    }
    over_background(scene, tables, rays, colour.map(|x| store(x)), store(alpha))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::rgba_lanes::tests::check_look_up_lanes;
    use crate::render::simd::cpu_runs;
    use crate::render::simd::Level;

    #[test]
    fn the_brick_look_up_in_sixteen_lanes_is_the_skippers_bit_for_bit() {
        if !cpu_runs(Level::Avx512, "the sixteen lanes are") {
            return;
        }
        check_look_up_lanes::<LANES>(|grid, a, b, t, probe| {
            // SAFETY: this CPU has AVX-512 (checked above).
            unsafe {
                let (av, bv) = (a.map(|x| load(&x)), b.map(|x| load(&x)));
                let (exit, empty) = look_up(grid, &av, &bv, load(t), probe);
                (store(exit), empty)
            }
        });
    }
}
