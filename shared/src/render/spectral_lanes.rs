//! The spectral (Kubelka-Munk) volume march of sixteen neighbouring rays at once: `spectral::trace_in` over a packed
//! field ([`super::field::PackedField`]), bit for bit. The one-ray march spends most of its time on what it does
//! once per sample and ray, in scalar code: the trilinear fetch of value and gradient, the lighting (its Phong
//! power a polynomial chain) and the empty-space look-ups. Here those run for sixteen rays per AVX-512 instruction,
//! as the RGBA lanes run them (`rgba_lanes16`, the same IEEE operations as the one-ray code). What is per band stays
//! per ray, as before: each ray's layer is looked up in the KM tables, lit and put behind its own stack in
//! band-parallel registers, by the one-ray march's own fused passes ([`Stack::add_table_layer`],
//! [`Stack::add_table_segment`]); the partial last segment and the background too.
//!
//! Chosen at run time: [`SpectralLanes::of`] asks for AVX-512 once per frame ([`Level::detected`]) and takes 4x4
//! blocks of whole tiles (`render::render_until`); a CPU without it, a scene outside this march (surface styles,
//! gradients on the fly, more than [`BANDS`] bands) and the pixels outside whole blocks are traced one ray at a time.

use super::rgba_lanes::{jump_lanes, lane_voxels, RaySetup};
use super::rgba_lanes16::{
    add, div, is_nan, lit, load, load_i, look_up, max, min, mul, point, select, splat, store, store_i, sub, value,
    value_and_gradient, zero, F16, M16, V16,
};
use super::scene::{KmSampling, ModeTables, Scene, SpectralTables};
use super::segments::{first_midpoint_after, first_segment_after};
use super::shading::Lit;
use super::simd::Level;
use super::spectral::{light_side, over_background, partial_layer, Stack};
use super::KM_TERMINATION_INFLUENCE;
use crate::camera::Ray;
use crate::color::Rgb;
use crate::optics::km::KmComposition;
use crate::optics::km_segments::SegmentCorners;
use crate::optics::km_table::KmTable;
use crate::volume::gradient::GradientVolume;
use std::arch::x86_64::*;

/// Rays traced together.
pub(super) const LANES: usize = 16;

/// The bands each ray's stack holds: the paper's 31, and every grid up to 32 (a per-band result does not depend on
/// how many bands its registers hold, so fewer bands give the one-ray march's bits too).
pub(super) const BANDS: usize = 32;

/// How the volume is sampled: the branches of `spectral::trace_in`, decided once per frame.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Sampling {
    /// `KmSampling::Point`: a layer at each segment's midpoint, lit there.
    Point,
    /// `KmSampling::Preintegrated`, lit at the segment's midpoint.
    Segments,
    /// `KmSampling::Preintegrated`, lit at the segment's back end (`ShadeAt::SamplePoints`).
    SegmentsLitAtBack,
}

/// A spectral scene resolved for the lanes once per frame: its tables and packed voxels, checked to fit the lanes'
/// 32-bit integers and the stacks' bands, on a CPU with AVX-512. Only [`SpectralLanes::of`] makes one, so holding
/// one is the proof [`SpectralLanes::trace`] needs.
#[derive(Clone, Copy)]
pub(super) struct SpectralLanes<'a> {
    scene: &'a Scene,
    tables: &'a SpectralTables,
    voxels: &'a GradientVolume,
    central: bool,
    sampling: Sampling,
}

impl<'a> SpectralLanes<'a> {
    /// The lanes for `scene` where they apply: a spectral volume-style scene of at most [`BANDS`] bands over packed
    /// gradients whose texel indices fit the lanes' 32-bit integers, on a CPU with AVX-512 ([`Level::detected`]).
    pub fn of(scene: &'a Scene) -> Option<Self> {
        let ModeTables::Spectral(tables) = &scene.mode else {
            return None;
        };
        let (voxels, central) = lane_voxels(scene)?;
        let sampling = match (&tables.segments, tables.sampling) {
            (Some(_), KmSampling::Preintegrated) if scene.shades_at_sample_points() => Sampling::SegmentsLitAtBack,
            (Some(_), KmSampling::Preintegrated) => Sampling::Segments,
            _ => Sampling::Point,
        };
        let fits = tables.km.bands <= BANDS && tables.light.len() >= tables.km.bands;
        (fits && Level::detected() >= Level::Avx512).then_some(Self {
            scene,
            tables,
            voxels,
            central,
            sampling,
        })
    }

    /// The sixteen rays' pixels, as `spectral::trace` gives them one by one.
    pub fn trace(&self, rays: &[Ray; LANES]) -> [Rgb; LANES] {
        let Self {
            scene,
            tables,
            voxels,
            central,
            sampling,
        } = *self;
        // SAFETY: `SpectralLanes::of` found AVX-512 and checked that every texel index fits an i32.
        unsafe {
            match (central, sampling) {
                (true, Sampling::Point) => march::<true, false, false>(scene, tables, voxels, rays),
                (false, Sampling::Point) => march::<false, false, false>(scene, tables, voxels, rays),
                (true, Sampling::Segments) => march::<true, true, false>(scene, tables, voxels, rays),
                (false, Sampling::Segments) => march::<false, true, false>(scene, tables, voxels, rays),
                (true, Sampling::SegmentsLitAtBack) => march::<true, true, true>(scene, tables, voxels, rays),
                (false, Sampling::SegmentsLitAtBack) => march::<false, true, true>(scene, tables, voxels, rays),
            }
        }
    }
}

/// `spectral::trace_in` for sixteen rays over `voxels`: pre-integrated segments (`PRE`, lit at their back ends with
/// `AT_BACK`) or point samples at the segments' midpoints.
///
/// # Safety
/// The CPU has AVX-512 F, VL, BW and DQ, and every texel index fits an i32 ([`SpectralLanes::of`]).
#[target_feature(enable = "avx2,fma,avx512f,avx512vl,avx512bw,avx512dq")]
unsafe fn march<const CENTRAL: bool, const PRE: bool, const AT_BACK: bool>(
    scene: &Scene,
    tables: &SpectralTables,
    voxels: &GradientVolume,
    rays: &[Ray; LANES],
) -> [Rgb; LANES] {
    let dt = scene.step_mm;
    let bands = tables.km.bands;
    let pre = tables.segments.as_deref().filter(|_| PRE);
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
    // The light per band, padded with zeros for the fused passes' whole registers (as the one-ray march pads it).
    let mut light = [0f32; BANDS];
    light[..bands].copy_from_slice(&tables.light[..bands]);
    let exact = tables.composition == KmComposition::Exact;
    let light = [load_bands(&light, 0), load_bands(&light, 1)];
    let mut stacks = [LaneStack::clear(); LANES];
    let (mut r_l, mut t_l) = ([0f32; BANDS], [0f32; BANDS]);
    let mut step = [0i32; LANES];
    let (av, bv, dirv) = (a.map(|x| load(&x)), b.map(|x| load(&x)), dir.map(|x| load(&x)));
    let (t0v, last_len_v, countv) = (load(&t0), load(&last_len), load_i(&count));
    let (dtv, half) = (splat(dt), splat(0.5));
    let length = |i: __m512i| {
        let is_last = _mm512_cmpeq_epi32_mask(_mm512_add_epi32(i, _mm512_set1_epi32(1)), countv);
        select(is_last, last_len_v, dtv)
    };
    // Where each ray's last brick look-up ends (`RaySkipper::known_until`).
    let mut known = [f32::NEG_INFINITY; LANES];
    let mut i = load_i(&step);
    let mut t_front = add(t0v, mul(_mm512_cvtepi32_ps(i), dtv));
    loop {
        // Empty-space jumps, as `spectral::trace_in` probes: pre-integrated segments at their fronts, point samples
        // at their midpoints; the rays that land in a brick not looked up yet probe again.
        let mut probed = 0u32;
        loop {
            live &= u32::from(_mm512_cmpgt_epi32_mask(countv, i));
            let probe_t = if PRE {
                t_front
            } else {
                add(t_front, mul(half, length(i)))
            };
            let unknown = _mm512_cmp_ps_mask::<_CMP_NLT_UQ>(probe_t, load(&known));
            let probe = live & !probed & u32::from(unknown);
            if probe == 0 {
                break;
            }
            let (exit, empty) = look_up(&scene.empty_space, &av, &bv, probe_t, probe);
            known = store(select(probe as M16, exit, load(&known)));
            probed |= probe;
            let first = if PRE { first_segment_after } else { first_midpoint_after };
            let jumped = jump_lanes(probe & empty, &store(exit), (&t0, dt, &count), &mut step, first);
            if jumped == 0 {
                break;
            }
            probed &= !jumped;
            i = load_i(&step);
            t_front = add(t0v, mul(_mm512_cvtepi32_ps(i), dtv));
            if PRE {
                let landed = value(voxels, point(&av, &bv, t_front));
                s_front = store(select(jumped as M16, landed, load(&s_front)));
            }
        }
        if live == 0 {
            break;
        }
        let m = live as M16;
        let len = length(i);
        let partial = u32::from(m & _mm512_cmp_ps_mask::<_CMP_NEQ_UQ>(len, dtv));
        let mid = point(&av, &bv, add(t_front, mul(half, len)));
        let shading = scene.shading.as_ref();
        // Per lane: the value sampled (a point sample's, or a partial segment's at its midpoint), the segment's two
        // end values (pre-integrated) and the gradient it is lit by.
        let (sampled, ends, g): (F16, (F16, F16), V16) = if PRE {
            let back = point(&av, &bv, add(t_front, len));
            let (s_back, g_back) = if AT_BACK && shading.is_some() {
                value_and_gradient::<CENTRAL>(voxels, back)
            } else {
                (value(voxels, back), [zero(); 3])
            };
            let front = load(&s_front);
            s_front = store(select(m, s_back, front));
            let (v_mid, g) = match shading {
                Some(_) if !AT_BACK => value_and_gradient::<CENTRAL>(voxels, mid),
                _ if partial != 0 => (value(voxels, mid), g_back),
                _ => (zero(), g_back),
            };
            (v_mid, (front, s_back), g)
        } else if shading.is_some() {
            let (v, g) = value_and_gradient::<CENTRAL>(voxels, mid);
            (v, (zero(), zero()), g)
        } else {
            (value(voxels, mid), (zero(), zero()), [zero(); 3])
        };
        let lit_lanes = shading.map(|sh| {
            let (ambient, direct, specular) = lit(g, dirv, scene.light_dir, scene.volume.min_spacing(), sh);
            (store(ambient), store(direct), store(specular))
        });
        let (sampled, fronts, backs, lens) = (store(sampled), store(ends.0), store(ends.1), store(len));
        let mut lanes = live;
        while lanes != 0 {
            let l = lanes.trailing_zeros() as usize;
            lanes &= lanes - 1;
            let lit = lit_lanes.map(|(ambient, direct, specular)| Lit {
                ambient: ambient[l],
                direct: direct[l],
                specular: specular[l],
            });
            let stack = &mut stacks[l];
            let opaque = if partial & (1 << l) != 0 {
                // A partial last segment: a layer of its true length, the same from both sides, put behind the
                // stack by the one-ray march's code (once per ray at most).
                partial_layer(tables, sampled[l], lens[l], 0, bands, &mut r_l, &mut t_l);
                if let Some(lit) = &lit {
                    light_side(tables, lit, None, (0, bands), &mut r_l, &t_l);
                }
                let mut one_ray = stack.to_stack(tables.composition);
                one_ray.add_layer(0, bands, &r_l, &t_l);
                *stack = LaneStack::of(&one_ray);
                one_ray.is_opaque(0, bands)
            } else {
                let lit = lit.map(|lit| (lit, &light));
                match pre {
                    Some(p) => stack.add_segment(p.corners(fronts[l], backs[l]), lit, exact),
                    None => stack.add_layer(&tables.km, sampled[l], lit, exact),
                }
                stack.is_opaque(bands)
            };
            if opaque {
                live &= !(1 << l);
            }
        }
        i = _mm512_mask_add_epi32(i, m, i, _mm512_set1_epi32(1));
        t_front = add(t0v, mul(_mm512_cvtepi32_ps(i), dtv));
        step = store_i(i);
    }
    std::array::from_fn(|l| over_background(tables, scene, rays[l], &stacks[l].to_stack(tables.composition)))
}

/// One ray's [`Stack`] of [`BANDS`] bands in AVX-512 registers, bands `16 k..16 k + 16` in register `k`: the
/// one-ray march's fused passes ([`Stack::add_table_layer`], [`Stack::add_table_segment`]) written out in
/// intrinsics, operation for operation, so the same bits. The compiler's own vectorisation of those band loops
/// cannot know that a stack and a table never overlap, and checks it at run time before every pass; here the
/// bands stay whole registers from one pass to the next.
#[derive(Clone, Copy)]
struct LaneStack {
    r: [F16; 2],
    rb: [F16; 2],
    t: [F16; 2],
}

/// Bands `16 k..16 k + 16` of `bands` (zero beyond its end).
#[inline]
#[target_feature(enable = "avx2,fma,avx512f,avx512vl,avx512bw,avx512dq")]
fn load_bands(bands: &[f32], k: usize) -> F16 {
    let present = bands.len().saturating_sub(16 * k).min(16);
    if present == 0 {
        return zero();
    }
    // SAFETY: the mask reads the `present` bands from 16 k on, all inside the slice; masked-off lanes are not read.
    unsafe { _mm512_maskz_loadu_ps(((1u32 << present) - 1) as u16, bands.as_ptr().add(16 * k)) }
}

/// `a.max(b)` as Rust's `f32::max` gives it for every input, NaN included (`_mm512_max_ps` alone gives `b` where
/// either is NaN; Rust gives the other one).
#[inline]
#[target_feature(enable = "avx2,fma,avx512f,avx512vl,avx512bw,avx512dq")]
fn rust_max(a: F16, b: F16) -> F16 {
    select(is_nan(b), a, max(a, b))
}

/// `shading::lit_reflectance` of bands under light `e` that all arrives (`s = 1`), for the sample lit by `lit`.
#[inline]
#[target_feature(enable = "avx2,fma,avx512f,avx512vl,avx512bw,avx512dq")]
fn lit_reflectance(lit: &Lit, r: F16, t: F16, e: F16) -> F16 {
    // `min(x, c)` and `max(x, c)` with a constant (or NaN-free) `c` are Rust's `f32::min` and `f32::max`: both give
    // `c` where `x` is NaN.
    let opacity = max(sub(splat(1.0), t), zero());
    let factor = add(splat(lit.ambient), mul(e, splat(lit.direct)));
    let highlight = mul(e, splat(lit.specular));
    max(min(add(mul(factor, r), mul(highlight, opacity)), opacity), zero())
}

impl LaneStack {
    #[inline]
    #[target_feature(enable = "avx2,fma,avx512f,avx512vl,avx512bw,avx512dq")]
    fn clear() -> Self {
        Self {
            r: [zero(); 2],
            rb: [zero(); 2],
            t: [splat(1.0); 2],
        }
    }

    #[inline]
    #[target_feature(enable = "avx2,fma,avx512f,avx512vl,avx512bw,avx512dq")]
    fn of(stack: &Stack<BANDS>) -> Self {
        let bands = |x: &[f32; BANDS]| [load_bands(x, 0), load_bands(x, 1)];
        Self {
            r: bands(&stack.r),
            rb: bands(&stack.rb),
            t: bands(&stack.t),
        }
    }

    #[inline]
    #[target_feature(enable = "avx2,fma,avx512f,avx512vl,avx512bw,avx512dq")]
    fn to_stack(self, composition: KmComposition) -> Stack<BANDS> {
        let mut stack = Stack::<BANDS>::clear(composition);
        let bands = |x: [F16; 2], out: &mut [f32; BANDS]| {
            let (lo, hi) = (store(x[0]), store(x[1]));
            out[..16].copy_from_slice(&lo);
            out[16..].copy_from_slice(&hi);
        };
        bands(self.r, &mut stack.r);
        bands(self.rb, &mut stack.rb);
        bands(self.t, &mut stack.t);
        stack
    }

    /// [`Stack::is_opaque`] of bands `0..bands`.
    #[inline]
    #[target_feature(enable = "avx2,fma,avx512f,avx512vl,avx512bw,avx512dq")]
    fn is_opaque(&self, bands: usize) -> bool {
        (0..2).all(|k| {
            let present = bands.saturating_sub(16 * k).min(16);
            let wanted = ((1u32 << present) - 1) as u16;
            let (t, rb) = (self.t[k], self.rb[k]);
            let influence = mul(splat(KM_TERMINATION_INFLUENCE), sub(splat(1.0), rb));
            let opaque = _mm512_cmp_ps_mask::<_CMP_LE_OQ>(mul(t, t), influence);
            opaque & wanted == wanted
        })
    }

    /// The composition of one band register `k` with a layer seen as `rf_l` from the front, `rb_l` from behind (the
    /// exact composition only) and transmitting `t_l`: `Stack::table_layer`'s and `Stack::table_segment`'s
    /// arithmetic after their look-ups.
    #[inline]
    #[target_feature(enable = "avx2,fma,avx512f,avx512vl,avx512bw,avx512dq")]
    fn compose(&mut self, k: usize, rf_l: F16, rb_l: Option<F16>, t_l: F16) {
        let one = splat(1.0);
        let (r, rb, t) = (self.r[k], self.rb[k], self.t[k]);
        // `spectral::layer_inverse`.
        let den = add(sub(one, rb), mul(rb, sub(one, rf_l)));
        let den = max(rust_max(den, rust_max(t, t_l)), splat(f32::MIN_POSITIVE));
        let inv = div(one, den);
        self.r[k] = min(add(r, mul(mul(mul(t, t), rf_l), inv)), one);
        self.rb[k] = match rb_l {
            Some(rb_l) => min(add(rb_l, mul(mul(mul(t_l, t_l), rb), inv)), one),
            None => self.r[k],
        };
        self.t[k] = mul(mul(t, t_l), inv);
    }

    /// [`Stack::add_table_layer`] with the light per band in registers: the point sample of `km` at `v`, lit by
    /// `lit` where given, in the exact composition or the paper's.
    #[inline]
    #[target_feature(enable = "avx2,fma,avx512f,avx512vl,avx512bw,avx512dq")]
    fn add_layer(&mut self, km: &KmTable, v: f32, lit: Option<(Lit, &[F16; 2])>, exact: bool) {
        let ((r0, r1), (t0, t1), w) = km.rows(v, BANDS);
        let w = splat(w);
        for k in (0..2).take_while(|k| 16 * k < r0.len()) {
            let (r0, r1, t0, t1) = (
                load_bands(r0, k),
                load_bands(r1, k),
                load_bands(t0, k),
                load_bands(t1, k),
            );
            let t_l = add(t0, mul(sub(t1, t0), w));
            let mut r_l = add(r0, mul(sub(r1, r0), w));
            if let Some((lit, light)) = &lit {
                r_l = lit_reflectance(lit, r_l, t_l, light[k]);
            }
            self.compose(k, r_l, exact.then_some(r_l), t_l);
        }
    }

    /// [`Stack::add_table_segment`] with the light per band in registers: the pre-integrated segment at `c`, lit by
    /// `lit` where given on both sides, in the exact composition or the paper's (which never reads the back
    /// reflectance).
    #[inline]
    #[target_feature(enable = "avx2,fma,avx512f,avx512vl,avx512bw,avx512dq")]
    fn add_segment(&mut self, c: SegmentCorners<'_>, lit: Option<(Lit, &[F16; 2])>, exact: bool) {
        let n = c.stride.min(BANDS);
        let (wf, wb) = (splat(c.wf), splat(c.wb));
        let lerp2 = |[p00, p01, p10, p11]: [&[f32]; 4], k: usize| {
            let (p00, p01, p10, p11) = (
                load_bands(p00, k),
                load_bands(p01, k),
                load_bands(p10, k),
                load_bands(p11, k),
            );
            let lo = add(p00, mul(sub(p01, p00), wf));
            let hi = add(p10, mul(sub(p11, p10), wf));
            add(lo, mul(sub(hi, lo), wb))
        };
        for k in (0..2).take_while(|k| 16 * k < n) {
            let t_l = lerp2(c.plane(2, n), k);
            let mut rf_l = lerp2(c.plane(0, n), k);
            if let Some((lit, light)) = &lit {
                rf_l = lit_reflectance(lit, rf_l, t_l, light[k]);
            }
            let rb_l = exact.then(|| {
                let rb_l = lerp2(c.plane(1, n), k);
                match &lit {
                    Some((lit, light)) => lit_reflectance(lit, rb_l, t_l, light[k]),
                    None => rb_l,
                }
            });
            self.compose(k, rf_l, rb_l, t_l);
        }
    }
}

#[cfg(test)]
mod tests {
    use crate::render::simd::cpu_runs;
    use std::sync::Arc;

    use glam::Vec3;

    use super::*;
    use crate::optics::km::KmComposition;
    use crate::render::fixtures::Fixture;
    use crate::render::scene::Gradients;
    use crate::render::shading::{LightDirection, ShadeAt, Shading};
    use crate::render::{render, render_pixel, sanitize, RenderMode};
    use crate::volume::gradient::{GradientOperator, Smoothing};

    /// `render` (4x4 blocks of whole tiles in the lanes, the rest one ray at a time) against every pixel traced
    /// one ray at a time, bit for bit, in every branch of the march: both samplings and compositions, both shading
    /// points, headlight and a light of its own, unshaded, both packings of the gradients, partial last segments
    /// (a step that does not divide the rays), with and without empty-space skipping, and a grid of fewer bands.
    #[test]
    fn sixteen_spectral_rays_in_lanes_are_the_one_ray_march_bit_for_bit() {
        if !cpu_runs(Level::Avx512, "the spectral lanes are") {
            return;
        }
        let light = LightDirection::View(Vec3::new(-0.5, 0.6, 0.65));
        let (headlight, midpoint, back) = (
            LightDirection::Headlight,
            ShadeAt::SegmentMidpoint,
            ShadeAt::SamplePoints,
        );
        for fixture in Fixture::ALL {
            for sampling in [KmSampling::Point, KmSampling::Preintegrated] {
                for (composition, gradients, step, skipping, bands) in [
                    (KmComposition::Exact, "central", 0.5, true, 31),
                    (KmComposition::Paper, "precomputed", 0.37, true, 31),
                    (KmComposition::Exact, "central", 1.3, false, 8),
                ] {
                    for shading in [
                        Some((headlight, midpoint)),
                        Some((light, midpoint)),
                        Some((headlight, back)),
                        Some((light, back)),
                        None,
                    ] {
                        // 21 rows of 24 pixels: whole 4x4 blocks and the one-ray march's rest.
                        let mut b = fixture.builder(24, 21);
                        b.step = step;
                        b.km_sampling = sampling;
                        b.km_composition = composition;
                        b.empty_space_skipping = skipping;
                        b.gradients = if gradients == "central" {
                            Gradients::CentralPacked(Arc::new(GradientVolume::central_differences(&b.volume)))
                        } else {
                            let g = GradientVolume::compute(&b.volume, GradientOperator::Sobel, Smoothing::None);
                            Gradients::Precomputed(Arc::new(g))
                        };
                        b.shading = shading.map(|(light, at)| Shading {
                            light,
                            at,
                            light_colour: [1.0, 0.8, 0.6],
                            ..Shading::default()
                        });
                        let c = fixture.classification(RenderMode::Spectral, &b.volume, bands);
                        let scene = b.build(&c).unwrap();
                        assert!(SpectralLanes::of(&scene).is_some());
                        let case = format!(
                            "{fixture:?} {sampling:?} {composition:?} {gradients} step {step} skipping {skipping} \
                             {bands} bands {shading:?}"
                        );
                        let ModeTables::Spectral(tables) = &scene.mode else {
                            panic!("{case}: not a spectral scene");
                        };
                        let lanes = render(&scene).linear;
                        let mut seen = 0;
                        for (i, got) in lanes.iter().enumerate() {
                            let (x, y) = (i as u32 % scene.width, i as u32 / scene.width);
                            let want = sanitize(render_pixel(&scene, x, y));
                            let bits = |c: &Rgb| [c.r.to_bits(), c.g.to_bits(), c.b.to_bits()];
                            assert_eq!(bits(got), bits(&want), "{case}: pixel ({x}, {y})");
                            let ray = scene.camera.ray(x as f32, y as f32, scene.width, scene.height);
                            let clear = Stack::<BANDS>::clear(composition);
                            seen += usize::from(bits(&want) != bits(&over_background(tables, &scene, ray, &clear)));
                        }
                        assert!(seen > 0, "{case}: a frame of the background alone tests nothing");
                    }
                }
            }
        }
    }

    /// The register stack's passes against the one-ray stack's fused passes, bit for bit in every band: both
    /// compositions, lit and unlit, over grids whose padded strides are 8, 16, 24 and 32 bands, at values that hit
    /// entries, fall between them, clamp and are NaN, with a light spectrum per band.
    #[test]
    fn the_register_stack_is_the_one_ray_stack_bit_for_bit() {
        if !cpu_runs(Level::Avx512, "the spectral lanes are") {
            return;
        }
        use crate::optics::km_segments::KmSegmentTable;
        use crate::render::spectral::tests::fused_pass_setup_on;
        use crate::spectrum::WavelengthGrid;
        let values = [0.3f32, 0.0, 1.0, 0.55, 0.4, -2.0, 7.0, 0.123_456, f32::NAN, 0.9];
        for bands in [5, 16, 20, 31] {
            let (map, light, lit) = fused_pass_setup_on(&WavelengthGrid::visible(bands).unwrap());
            let km = KmTable::build(&map, |v| v, 64, 0.7).unwrap();
            let segments = KmSegmentTable::build(&map, |v| v, 48, 0.7).unwrap();
            for composition in [KmComposition::Exact, KmComposition::Paper] {
                let exact = composition == KmComposition::Exact;
                for lit in [None, Some(lit)] {
                    // SAFETY: this CPU has AVX-512 (checked above), as for every call below.
                    let (mut one_ray, mut lanes) = (Stack::<BANDS>::clear(composition), unsafe { LaneStack::clear() });
                    for (i, &v) in values.iter().enumerate() {
                        let back = values[(i + 3) % values.len()];
                        let case = format!("{bands} bands {composition:?} lit {} at {v}, {back}", lit.is_some());
                        // SAFETY: as above.
                        unsafe {
                            let light_lanes = [load_bands(&light, 0), load_bands(&light, 1)];
                            let lit_lanes = lit.map(|lit| (lit, &light_lanes));
                            if i % 2 == 0 {
                                one_ray.add_table_layer(&km, v, lit.as_ref().map(|lit| (lit, &light)));
                                lanes.add_layer(&km, v, lit_lanes, exact);
                            } else {
                                one_ray.add_table_segment(&segments, v, back, lit.as_ref().map(|lit| (lit, &light)));
                                lanes.add_segment(segments.corners(v, back), lit_lanes, exact);
                            }
                            let got = lanes.to_stack(composition);
                            for (x, y) in [(&got.r, &one_ray.r), (&got.rb, &one_ray.rb), (&got.t, &one_ray.t)] {
                                let bits = |x: &[f32]| x[..bands].iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                                assert_eq!(bits(x), bits(y), "{case}");
                            }
                            assert_eq!(lanes.is_opaque(bands), one_ray.is_opaque(0, bands), "{case}");
                        }
                    }
                    assert!(
                        one_ray.t[0] < 1.0 && one_ray.r.iter().any(|&r| r > 0.0),
                        "the layers did something"
                    );
                }
            }
        }
    }

    #[test]
    fn rust_max_in_lanes_is_f32_max_for_nan_too() {
        if !cpu_runs(Level::Avx512, "the spectral lanes are") {
            return;
        }
        // The stack's layers never hold a NaN (the tables clamp every value), so the passes above cannot reach
        // this; it is what keeps their maxima Rust's if one ever did.
        let xs = [f32::NAN, 0.5, -1.0, f32::INFINITY, 2.0, 0.0];
        let mut a = [0f32; LANES];
        let mut b = [0f32; LANES];
        for (l, (a, b)) in a.iter_mut().zip(&mut b).enumerate() {
            (*a, *b) = (xs[l % xs.len()], xs[(l / xs.len() + l) % xs.len()]);
        }
        // SAFETY: this CPU has AVX-512 (checked above).
        let got = unsafe { store(rust_max(load(&a), load(&b))) };
        for l in 0..LANES {
            assert_eq!(got[l].to_bits(), a[l].max(b[l]).to_bits(), "max({}, {})", a[l], b[l]);
        }
        assert!(
            (0..LANES).any(|l| b[l].is_nan() && !a[l].is_nan()),
            "the case plain max_ps gets wrong"
        );
    }

    #[test]
    fn the_lanes_take_only_the_scenes_they_march() {
        if !cpu_runs(Level::Avx512, "the spectral lanes are") {
            return;
        }
        let fixture = Fixture::ALL[0];
        let packed = |b: &mut crate::render::SceneBuilder| {
            b.gradients = Gradients::CentralPacked(Arc::new(GradientVolume::central_differences(&b.volume)));
        };
        let scene = |b: crate::render::SceneBuilder, mode, bands| {
            let c = fixture.classification(mode, &b.volume, bands);
            b.build(&c).unwrap()
        };
        let mut b = fixture.builder(8, 8);
        packed(&mut b);
        assert!(SpectralLanes::of(&scene(b.clone(), RenderMode::Spectral, 31)).is_some());
        assert!(
            SpectralLanes::of(&scene(b.clone(), RenderMode::Spectral, 40)).is_none(),
            "more bands"
        );
        assert!(
            SpectralLanes::of(&scene(b.clone(), RenderMode::Rgba, 31)).is_none(),
            "RGBA"
        );
        assert!(SpectralLanes::of(&scene(b.clone(), RenderMode::SpectralRefractive, 31)).is_none());
        let mut iso = fixture.styled_builder(8, 8, crate::render::surface::RenderStyle::Isosurface, false);
        packed(&mut iso);
        assert!(
            SpectralLanes::of(&scene(iso, RenderMode::Spectral, 31)).is_none(),
            "surfaces"
        );
    }
}
