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
    add, lit, load, load_i, look_up, mul, point, select, splat, store, store_i, value, value_and_gradient, zero, F16,
    M16, V16,
};
use super::scene::{KmSampling, ModeTables, Scene, SpectralTables};
use super::segments::{first_midpoint_after, first_segment_after};
use super::shading::Lit;
use super::simd::Level;
use super::spectral::{light_side, over_background, partial_layer, Stack};
use crate::camera::Ray;
use crate::color::Rgb;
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
    let mut stacks = [Stack::<BANDS>::clear(tables.composition); LANES];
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
            if partial & (1 << l) != 0 {
                // A partial last segment: a layer of its true length, the same from both sides.
                partial_layer(tables, sampled[l], lens[l], 0, bands, &mut r_l, &mut t_l);
                if let Some(lit) = &lit {
                    light_side(tables, lit, None, (0, bands), &mut r_l, &t_l);
                }
                stack.add_layer(0, bands, &r_l, &t_l);
            } else if let Some(p) = pre {
                stack.add_table_segment(p, fronts[l], backs[l], lit.as_ref().map(|lit| (lit, &light)));
            } else {
                stack.add_table_layer(&tables.km, sampled[l], lit.as_ref().map(|lit| (lit, &light)));
            }
            if stack.is_opaque(0, bands) {
                live &= !(1 << l);
            }
        }
        i = _mm512_mask_add_epi32(i, m, i, _mm512_set1_epi32(1));
        t_front = add(t0v, mul(_mm512_cvtepi32_ps(i), dtv));
        step = store_i(i);
    }
    std::array::from_fn(|l| over_background(tables, scene, rays[l], &stacks[l]))
}

#[cfg(test)]
mod tests {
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
        if Level::detected() < Level::Avx512 {
            eprintln!("this CPU has no AVX-512: the spectral lanes are never used here");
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

    #[test]
    fn the_lanes_take_only_the_scenes_they_march() {
        if Level::detected() < Level::Avx512 {
            eprintln!("this CPU has no AVX-512: the spectral lanes are never used here");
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
