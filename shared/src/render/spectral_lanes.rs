//! The spectral (Kubelka-Munk) volume march of sixteen neighbouring rays at once: `spectral::trace_in` over a packed
//! field ([`super::field::PackedField`]), bit for bit. The one-ray march spends most of its time on what it does
//! once per sample and ray, in scalar code: the trilinear fetch of value and gradient, the lighting (its Phong
//! power a chain of multiplies or polynomials) and the empty-space look-ups. Here those run for sixteen rays per
//! AVX-512 instruction (or per pair of AVX2 ones), as the RGBA lanes run them (`rgba_lanes16`, `rgba_lanes_pair`,
//! the same IEEE operations as the one-ray code). What is per band stays
//! per ray, as before: each ray's layer is looked up in the KM tables, lit and put behind its own stack in
//! band-parallel registers, by the one-ray march's own fused passes ([`Stack::add_table_layer`],
//! [`Stack::add_table_segment`]); the partial last segment and the background too.
//!
//! Chosen at run time: [`SpectralLanes::of`] asks for the CPU's SIMD level once per frame ([`Level::detected`]) and
//! takes 4x4 blocks of whole tiles (`render::render_until`): sixteen rays at once, in one register with AVX-512
//! ([`wide`]), in two registers of eight side by side with AVX2 ([`paired`]); the march is written once for both
//! (`km_lanes!`). A CPU with
//! neither, a scene outside this march (surface styles, gradients on the fly, more than [`BANDS`] bands) and the
//! pixels outside whole blocks are traced one ray at a time.

use super::rgba_lanes::{jump_lanes, lane_voxels, RaySetup};
use super::scene::{KmSampling, ModeTables, Scene, SpectralTables};
use super::segments::{first_midpoint_after, first_segment_after};
use super::shading::Lit;
use super::simd::Level;
use super::spectral::{light_side, over_background, partial_layer, Stack};
use super::KM_TERMINATION_INFLUENCE;
use crate::camera::Ray;
use crate::color::Rgb;
use crate::optics::km::KmComposition;
use crate::optics::km_segments::KmSegmentTable;
use crate::optics::km_table::KmTable;
use crate::volume::gradient::GradientVolume;

/// Rays of a block (4x4).
pub(super) const BLOCK: usize = 16;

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
/// 32-bit integers and the stacks' bands, on a CPU with AVX2 at least. Only [`SpectralLanes::of`] makes one, so
/// holding one is the proof [`SpectralLanes::trace`] needs.
#[derive(Clone, Copy)]
pub(super) struct SpectralLanes<'a> {
    scene: &'a Scene,
    tables: &'a SpectralTables,
    voxels: &'a GradientVolume,
    central: bool,
    sampling: Sampling,
    /// Sixteen lanes in one register (AVX-512), else in two (AVX2).
    wide: bool,
    /// The light per band, padded with zeros to [`BANDS`] for the stacks' whole registers (as the one-ray march
    /// pads it).
    light: [f32; BANDS],
}

impl<'a> SpectralLanes<'a> {
    /// The lanes for `scene` where they apply: a spectral volume-style scene of at most [`BANDS`] bands over packed
    /// gradients whose texel indices fit the lanes' 32-bit integers, on a CPU with AVX2, in sixteen lanes where it
    /// has AVX-512 ([`Level::detected`]).
    pub fn of(scene: &'a Scene) -> Option<Self> {
        Self::at(scene, Level::detected())
    }

    /// [`SpectralLanes::of`] at SIMD level `level` (at most the CPU's).
    fn at(scene: &'a Scene, level: Level) -> Option<Self> {
        let ModeTables::Spectral(tables) = &scene.mode else {
            return None;
        };
        let (voxels, central) = lane_voxels(scene)?;
        let sampling = match (&tables.segments, tables.sampling) {
            (Some(_), KmSampling::Preintegrated) if scene.shades_at_sample_points() => Sampling::SegmentsLitAtBack,
            (Some(_), KmSampling::Preintegrated) => Sampling::Segments,
            _ => Sampling::Point,
        };
        let bands = tables.km.bands;
        let fits = bands <= BANDS && tables.light.len() >= bands;
        let runs = level >= Level::Avx2 && level <= Level::detected();
        (fits && runs).then(|| Self {
            scene,
            tables,
            voxels,
            central,
            sampling,
            wide: level >= Level::Avx512,
            light: std::array::from_fn(|b| if b < bands { tables.light[b] } else { 0.0 }),
        })
    }

    /// The block's pixels, as `spectral::trace` gives them one by one.
    pub fn trace(&self, rays: &[Ray; BLOCK]) -> [Rgb; BLOCK] {
        if self.wide {
            // SAFETY: `SpectralLanes::at` found AVX-512 and checked that every texel index fits an i32.
            unsafe { wide::trace(self, rays) }
        } else {
            // SAFETY: `SpectralLanes::at` found AVX2 and checked that every texel index fits an i32.
            unsafe { paired::trace(self, rays) }
        }
    }
}

/// The lane march and its register stack at one width, written once: expanded in [`wide`] (AVX-512, sixteen lanes)
/// and [`paired`] (AVX2, two registers of eight), each of which takes from the RGBA lanes of its width
/// (`rgba_lanes16`, `rgba_lanes_pair`) the vector types `F` (integers `I`, three coordinates `V`), [`LANES`], the fetch, lighting and
/// brick look-up, and the operations whose instructions differ between the widths, and gives `masked_load`.
macro_rules! km_lanes {
    ($features:literal, $level:expr) => {
        /// [`SpectralLanes::trace`] of [`LANES`] rays at this width.
        ///
        /// # Safety
        /// The CPU has the features this width is compiled for, and every texel index fits an i32
        /// ([`SpectralLanes::of`]).
        #[target_feature(enable = $features)]
        pub(super) unsafe fn trace(lanes: &SpectralLanes<'_>, rays: &[Ray; LANES]) -> [Rgb; LANES] {
            let SpectralLanes {
                scene,
                tables,
                voxels,
                central,
                sampling,
                ref light,
                ..
            } = *lanes;
            // SAFETY: as this function's.
            unsafe {
                match (central, sampling) {
                    (true, Sampling::Point) => march::<true, false, false>(scene, tables, voxels, light, rays),
                    (false, Sampling::Point) => march::<false, false, false>(scene, tables, voxels, light, rays),
                    (true, Sampling::Segments) => march::<true, true, false>(scene, tables, voxels, light, rays),
                    (false, Sampling::Segments) => march::<false, true, false>(scene, tables, voxels, light, rays),
                    (true, Sampling::SegmentsLitAtBack) => {
                        march::<true, true, true>(scene, tables, voxels, light, rays)
                    }
                    (false, Sampling::SegmentsLitAtBack) => {
                        march::<false, true, true>(scene, tables, voxels, light, rays)
                    }
                }
            }
        }

        /// `spectral::trace_in` for [`LANES`] rays over `voxels`: pre-integrated segments (`PRE`, lit at their back ends with
        /// `AT_BACK`) or point samples at the segments' midpoints.
        ///
        /// # Safety
        /// The CPU has the features this march is compiled for, and every texel index fits an i32
        /// ([`SpectralLanes::of`]).
        #[target_feature(enable = $features)]
        pub(super) unsafe fn march<const CENTRAL: bool, const PRE: bool, const AT_BACK: bool>(
            scene: &Scene,
            tables: &SpectralTables,
            voxels: &GradientVolume,
            light: &[f32; BANDS],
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
            let exact = tables.composition == KmComposition::Exact;
            let light: [F; CHUNKS] = std::array::from_fn(|k| load_bands(light, k));
            let mut stacks = [LaneStack::clear(); LANES];
            let (mut r_l, mut t_l) = ([0f32; BANDS], [0f32; BANDS]);
            let mut step = [0i32; LANES];
            let (av, bv, dirv) = (a.map(|x| load(&x)), b.map(|x| load(&x)), dir.map(|x| load(&x)));
            let (t0v, last_len_v, countv) = (load(&t0), load(&last_len), load_i(&count));
            let (dtv, half) = (splat(dt), splat(0.5));
            let length = |i: I| {
                let is_last = last_segment(i, countv);
                select(is_last, last_len_v, dtv)
            };
            // Where each ray's last brick look-up ends (`RaySkipper::known_until`).
            let mut known = [f32::NEG_INFINITY; LANES];
            let mut i = load_i(&step);
            let mut t_front = add(t0v, mul(to_float(i), dtv));
            loop {
                // Empty-space jumps, as `spectral::trace_in` probes: pre-integrated segments at their fronts, point samples
                // at their midpoints; the rays that land in a brick not looked up yet probe again.
                let mut probed = 0u32;
                loop {
                    live &= before(countv, i);
                    let probe_t = if PRE {
                        t_front
                    } else {
                        add(t_front, mul(half, length(i)))
                    };
                    let probe = live & !probed & not_less(probe_t, load(&known));
                    if probe == 0 {
                        break;
                    }
                    let (exit, empty) = look_up(&scene.empty_space, &av, &bv, probe_t, probe);
                    known = store(select(lanes_of(probe), exit, load(&known)));
                    probed |= probe;
                    let first = if PRE {
                        first_segment_after
                    } else {
                        first_midpoint_after
                    };
                    let jumped = jump_lanes(probe & empty, &store(exit), (&t0, dt, &count), &mut step, first);
                    if jumped == 0 {
                        break;
                    }
                    probed &= !jumped;
                    i = load_i(&step);
                    t_front = add(t0v, mul(to_float(i), dtv));
                    if PRE {
                        let landed = value(voxels, point(&av, &bv, t_front));
                        s_front = store(select(lanes_of(jumped), landed, load(&s_front)));
                    }
                }
                if live == 0 {
                    break;
                }
                let m = lanes_of(live);
                let len = length(i);
                let partial = live & differs(len, dtv);
                let mid = point(&av, &bv, add(t_front, mul(half, len)));
                let shading = scene.shading.as_ref();
                // Per lane: the value sampled (a point sample's, or a partial segment's at its midpoint), the segment's two
                // end values (pre-integrated) and the gradient it is lit by.
                let (sampled, ends, g): (F, (F, F), V) = if PRE {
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
                // Every ray's look-up located at once: its segment in the pre-integrated table
                // (`KmSegmentTable::corners`), or its point sample in the KM table (`KmTable::rows`).
                let located = match pre {
                    Some(p) => {
                        let ((f0, wf), (b0, wb)) = (locate_lanes(ends.0, p.entries), locate_lanes(ends.1, p.entries));
                        Located::Segments(p, store_i(f0), store(wf), store_i(b0), store(wb))
                    }
                    None => {
                        let (entry, weight) = locate_lanes(sampled, tables.km.entries);
                        Located::Points(store_i(entry), store(weight))
                    }
                };
                let (sampled, lens) = (store(sampled), store(len));
                let mut lanes = live;
                while lanes != 0 {
                    let l = lanes.trailing_zeros() as usize;
                    lanes &= lanes - 1;
                    let lit = lit_lanes.as_ref().map(|(ambient, direct, specular)| Lit {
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
                        let composed = match &located {
                            Located::Segments(p, f0, wf, b0, wb) => {
                                let c = p.corners_at((f0[l] as usize, wf[l]), (b0[l] as usize, wb[l]));
                                // A clear segment would leave the stack as it is (`Stack::add_table_segment`).
                                if !c.clear {
                                    stack.add_segment(&c.rows, c.stride, (c.wf, c.wb), lit, exact);
                                }
                                !c.clear
                            }
                            Located::Points(entry, weight) => {
                                stack.add_layer(&tables.km, (entry[l] as usize, weight[l]), lit, exact)
                            }
                        };
                        // A clear layer or segment left the stack as it was, and a marching ray's is not opaque.
                        composed && stack.is_opaque(bands)
                    };
                    if opaque {
                        live &= !(1 << l);
                    }
                }
                i = step_lanes(i, m);
                t_front = add(t0v, mul(to_float(i), dtv));
                step = store_i(i);
            }
            std::array::from_fn(|l| over_background(tables, scene, rays[l], &stacks[l].to_stack(tables.composition)))
        }

        /// A step's look-ups, located for every lane ([`locate_lanes`]): pre-integrated segments (the table, and
        /// per lane the lower front entry and its weight, then the lower back entry and its weight) or point samples
        /// (per lane the lower entry and its weight).
        enum Located<'t> {
            Segments(
                &'t KmSegmentTable,
                [i32; LANES],
                [f32; LANES],
                [i32; LANES],
                [f32; LANES],
            ),
            Points([i32; LANES], [f32; LANES]),
        }

        /// `km_table::locate` in lanes: for normalised values `v` (clamped to [0, 1]; NaN reads as 0) in a table of
        /// `entries` entries, the lower entry (at most `entries - 2`) and the weight of the upper one, bit for bit.
        #[inline]
        #[target_feature(enable = $features)]
        pub(super) fn locate_lanes(v: F, entries: usize) -> (I, F) {
            let last = splat((entries - 1) as f32);
            // `min(v, 1)` where v > 0 (so not NaN) is Rust's `v.min(1.0)`.
            let pos = select(gt(v, zero()), mul(min(v, splat(1.0)), last), zero());
            // pos >= 0: truncation is the floor.
            let i = imin(to_int(pos), isplat(entries as i32 - 2));
            (i, min(max(sub(pos, to_float(i)), zero()), splat(1.0)))
        }

        /// One ray's [`Stack`] of [`BANDS`] bands in [`CHUNKS`] registers, bands `LANES k..LANES (k + 1)` in register `k`: the
        /// one-ray march's fused passes ([`Stack::add_table_layer`], [`Stack::add_table_segment`]) written out in
        /// intrinsics, operation for operation, so the same bits. The compiler's own vectorisation of those band loops
        /// cannot know that a stack and a table never overlap, and checks it at run time before every pass; here the
        /// bands stay whole registers from one pass to the next.
        #[derive(Clone, Copy)]
        pub(super) struct LaneStack {
            r: [F; CHUNKS],
            rb: [F; CHUNKS],
            t: [F; CHUNKS],
        }

        /// Bands `LANES k..LANES (k + 1)` of `bands` (zero beyond its end).
        #[inline]
        #[target_feature(enable = $features)]
        pub(super) fn load_bands(bands: &[f32], k: usize) -> F {
            let present = bands.len().saturating_sub(LANES * k).min(LANES);
            if present == 0 {
                return zero();
            }
            masked_load(bands, LANES * k, present)
        }

        /// `shading::lit_reflectance` of bands under light `e` that all arrives (`s = 1`), for the sample lit by `lit`.
        #[inline]
        #[target_feature(enable = $features)]
        fn lit_reflectance(lit: &Lit, r: F, t: F, e: F) -> F {
            // `min(x, c)` and `max(x, c)` with a constant (or NaN-free) `c` are Rust's `f32::min` and `f32::max`: both give
            // `c` where `x` is NaN.
            let opacity = max(sub(splat(1.0), t), zero());
            let factor = add(splat(lit.ambient), mul(e, splat(lit.direct)));
            let highlight = mul(e, splat(lit.specular));
            max(min(add(mul(factor, r), mul(highlight, opacity)), opacity), zero())
        }

        impl LaneStack {
            #[inline]
            #[target_feature(enable = $features)]
            pub(super) fn clear() -> Self {
                Self {
                    r: [zero(); CHUNKS],
                    rb: [zero(); CHUNKS],
                    t: [splat(1.0); CHUNKS],
                }
            }

            #[inline]
            #[target_feature(enable = $features)]
            pub(super) fn of(stack: &Stack<BANDS>) -> Self {
                let bands = |x: &[f32; BANDS]| std::array::from_fn(|k| load_bands(x, k));
                Self {
                    r: bands(&stack.r),
                    rb: bands(&stack.rb),
                    t: bands(&stack.t),
                }
            }

            #[inline]
            #[target_feature(enable = $features)]
            pub(super) fn to_stack(self, composition: KmComposition) -> Stack<BANDS> {
                let mut stack = Stack::<BANDS>::clear(composition);
                let bands = |x: [F; CHUNKS], out: &mut [f32; BANDS]| {
                    for (k, x) in x.iter().enumerate() {
                        out[LANES * k..][..LANES].copy_from_slice(&store(*x));
                    }
                };
                bands(self.r, &mut stack.r);
                bands(self.rb, &mut stack.rb);
                bands(self.t, &mut stack.t);
                stack
            }

            /// [`Stack::is_opaque`] of bands `0..bands`.
            #[inline]
            #[target_feature(enable = $features)]
            pub(super) fn is_opaque(&self, bands: usize) -> bool {
                (0..CHUNKS).all(|k| {
                    let present = bands.saturating_sub(LANES * k).min(LANES);
                    let wanted = (1u32 << present) - 1;
                    let (t, rb) = (self.t[k], self.rb[k]);
                    let influence = mul(splat(KM_TERMINATION_INFLUENCE), sub(splat(1.0), rb));
                    at_most(mul(t, t), influence) & wanted == wanted
                })
            }

            /// The composition of one band register `k` with a layer seen as `rf_l` from the front, `rb_l` from behind (the
            /// exact composition only) and transmitting `t_l`: `Stack::table_layer`'s and `Stack::table_segment`'s
            /// arithmetic after their look-ups.
            #[inline]
            #[target_feature(enable = $features)]
            fn compose(&mut self, k: usize, rf_l: F, rb_l: Option<F>, t_l: F) {
                let one = splat(1.0);
                let (r, rb, t) = (self.r[k], self.rb[k], self.t[k]);
                // `spectral::layer_inverse`. Its maxima are Rust's `f32::max` because no operand `b` of
                // `max_ps(a, b)` here is NaN (the instruction gives `b` where either is; Rust the other one): the KM
                // tables hold R and T in [0, 1] (`km::layer` clamps; both tables' builders assert it in debug
                // builds), a lerp of such values with weights in [0, 1] stays finite, and so does `max_ps` of a
                // finite `b`.
                let den = add(sub(one, rb), mul(rb, sub(one, rf_l)));
                let den = max(max(den, max(t, t_l)), splat(f32::MIN_POSITIVE));
                let inv = div(one, den);
                self.r[k] = min(add(r, mul(mul(mul(t, t), rf_l), inv)), one);
                self.rb[k] = match rb_l {
                    Some(rb_l) => min(add(rb_l, mul(mul(mul(t_l, t_l), rb), inv)), one),
                    None => self.r[k],
                };
                self.t[k] = mul(mul(t, t_l), inv);
            }

            /// [`Stack::add_table_layer`] with the light per band in registers: the point sample of `km` at a value
            /// `located` already (`km_table::locate`), lit by `lit` where given, in the exact composition or the
            /// paper's. Returns false, composing nothing, for a clear layer (R = 0, T = 1 in every band), which would
            /// leave every band as it is.
            #[inline]
            #[target_feature(enable = $features)]
            pub(super) fn add_layer(
                &mut self,
                km: &KmTable,
                located: (usize, f32),
                lit: Option<(Lit, &[F; CHUNKS])>,
                exact: bool,
            ) -> bool {
                let ((r0, r1), (t0, t1), w, clear) = km.rows_at(located, BANDS);
                if clear {
                    return false;
                }
                let w = splat(w);
                for k in (0..CHUNKS).take_while(|k| LANES * k < r0.len()) {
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
                true
            }

            /// [`Stack::add_table_segment`] with the light per band in registers: the pre-integrated segment
            /// between the corner `rows` of a look-up (`SegmentCorners`, `stride` bands per plane) with the front
            /// and back `weights`, lit by `lit` where given on both sides, in the exact composition or the paper's
            /// (which never reads the back reflectance). The weights come as values, not in the corners: the caller
            /// stores them as two floats, and a load of both at once from memory waits for those stores to retire
            /// (store-to-load forwarding fails): 18% of the pre-integrated frame.
            #[inline]
            #[target_feature(enable = $features)]
            pub(super) fn add_segment(
                &mut self,
                rows: &[&[f32]; 4],
                stride: usize,
                weights: (f32, f32),
                lit: Option<(Lit, &[F; CHUNKS])>,
                exact: bool,
            ) {
                let n = stride.min(BANDS);
                // The 31-band grid's stride of 32 fills every register: plain loads, with no masks and no slice
                // bounds per load (the corners' rows are checked once here). Other strides take masked loads.
                let whole = n == stride && n % LANES == 0 && rows.iter().all(|row| row.len() >= 3 * n);
                // The branches on the lighting and the composition, taken once here rather than per register.
                let unlit = [zero(); CHUNKS];
                let (l, light) = lit.unwrap_or((Lit::UNLIT, &unlit));
                match (whole, lit.is_some(), exact) {
                    (true, true, true) => self.segment::<true, true, true>(rows, stride, weights, &l, light),
                    (true, true, false) => self.segment::<true, true, false>(rows, stride, weights, &l, light),
                    (true, false, true) => self.segment::<true, false, true>(rows, stride, weights, &l, light),
                    (true, false, false) => self.segment::<true, false, false>(rows, stride, weights, &l, light),
                    (false, true, true) => self.segment::<false, true, true>(rows, stride, weights, &l, light),
                    (false, true, false) => self.segment::<false, true, false>(rows, stride, weights, &l, light),
                    (false, false, true) => self.segment::<false, false, true>(rows, stride, weights, &l, light),
                    (false, false, false) => self.segment::<false, false, false>(rows, stride, weights, &l, light),
                }
            }

            /// [`LaneStack::add_segment`]; `WHOLE`: the stride is a whole number of registers and every corner
            /// row holds its three planes.
            #[inline]
            #[target_feature(enable = $features)]
            fn segment<const WHOLE: bool, const LIT: bool, const EXACT: bool>(
                &mut self,
                rows: &[&[f32]; 4],
                stride: usize,
                (wf, wb): (f32, f32),
                lit: &Lit,
                light: &[F; CHUNKS],
            ) {
                let n = stride.min(BANDS);
                let (wf, wb) = (splat(wf), splat(wb));
                // Bands `LANES k..` of plane `q` of `row`.
                let bands = |row: &[f32], q: usize, k: usize| {
                    if WHOLE {
                        // SAFETY: `add_segment` checked that the row holds 3 n floats and that n is a whole number
                        // of registers, so for q < 3 and LANES k < n these LANES floats lie inside it.
                        load(unsafe { &*row.as_ptr().add(q * n + LANES * k).cast::<[f32; LANES]>() })
                    } else {
                        load_bands(&row[q * stride..][..n], k)
                    }
                };
                let [c00, c01, c10, c11] = *rows;
                let lerp2 = |q: usize, k: usize| {
                    let (p00, p01, p10, p11) = (
                        bands(c00, q, k),
                        bands(c01, q, k),
                        bands(c10, q, k),
                        bands(c11, q, k),
                    );
                    let lo = add(p00, mul(sub(p01, p00), wf));
                    let hi = add(p10, mul(sub(p11, p10), wf));
                    add(lo, mul(sub(hi, lo), wb))
                };
                for k in (0..CHUNKS).take_while(|k| LANES * k < n) {
                    let t_l = lerp2(2, k);
                    let mut rf_l = lerp2(0, k);
                    if LIT {
                        rf_l = lit_reflectance(lit, rf_l, t_l, light[k]);
                    }
                    let rb_l = EXACT.then(|| {
                        let rb_l = lerp2(1, k);
                        if LIT {
                            lit_reflectance(lit, rb_l, t_l, light[k])
                        } else {
                            rb_l
                        }
                    });
                    self.compose(k, rf_l, rb_l, t_l);
                }
            }
        }

        #[cfg(test)]
        mod tests {
            use super::*;
            use crate::optics::km_table::locate;
            use crate::render::simd::cpu_runs;

            /// The lanes locate every value as the KM tables do, bit for bit: at entries and between them, at and
            /// beyond the ends, signed zeros, NaN and infinities, on tables from 2 to 1024 entries.
            #[test]
            fn values_are_located_in_lanes_as_the_tables_locate_them() {
                if !cpu_runs($level, "these spectral lanes are") {
                    return;
                }
                let hard = [
                    f32::NAN,
                    -0.0,
                    0.0,
                    -1.0,
                    1.0,
                    1.5,
                    f32::INFINITY,
                    f32::NEG_INFINITY,
                    f32::MIN_POSITIVE,
                    1.0 - f32::EPSILON / 2.0,
                    0.5,
                ];
                for entries in [2usize, 3, 64, 256, 1024] {
                    let at_entries = (0..entries).map(|e| e as f32 / (entries - 1) as f32);
                    let between = (0..200).map(|k| (k as f32 * 0.618_034).fract());
                    let values: Vec<f32> = hard.into_iter().chain(at_entries).chain(between).collect();
                    for chunk in values.chunks(LANES) {
                        let mut v = [0f32; LANES];
                        v[..chunk.len()].copy_from_slice(chunk);
                        // SAFETY: this CPU has the lanes' features (checked above).
                        let (i, w) = unsafe {
                            let (i, w) = locate_lanes(load(&v), entries);
                            (store_i(i), store(w))
                        };
                        for l in 0..LANES {
                            let (want_i, want_w) = locate(v[l], entries);
                            assert_eq!(
                                (i[l] as usize, w[l].to_bits()),
                                (want_i, want_w.to_bits()),
                                "v = {} in {entries} entries",
                                v[l]
                            );
                        }
                    }
                }
            }

            /// The register stack's passes against the one-ray stack's fused passes, bit for bit in every band: both
            /// compositions, lit and unlit, over grids whose padded strides are 8, 16, 24 and 32 bands, at values that hit
            /// entries, fall between them, clamp and are NaN, with a light spectrum per band.
            #[test]
            fn the_register_stack_is_the_one_ray_stack_bit_for_bit() {
                if !cpu_runs($level, "these spectral lanes are") {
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
                            // SAFETY: this CPU has the lanes' features (checked above), as for every call below.
                            let (mut one_ray, mut lanes) =
                                (Stack::<BANDS>::clear(composition), unsafe { LaneStack::clear() });
                            for (i, &v) in values.iter().enumerate() {
                                let back = values[(i + 3) % values.len()];
                                let case = format!(
                                    "{bands} bands {composition:?} lit {} at {v}, {back}",
                                    lit.is_some()
                                );
                                // SAFETY: as above.
                                unsafe {
                                    let light_lanes: [F; CHUNKS] = std::array::from_fn(|k| load_bands(&light, k));
                                    let lit_lanes = lit.map(|lit| (lit, &light_lanes));
                                    if i % 2 == 0 {
                                        one_ray.add_table_layer(&km, v, lit.as_ref().map(|lit| (lit, &light)));
                                        lanes.add_layer(&km, locate(v, km.entries), lit_lanes, exact);
                                    } else {
                                        one_ray.add_table_segment(
                                            &segments,
                                            v,
                                            back,
                                            lit.as_ref().map(|lit| (lit, &light)),
                                        );
                                        let c = segments.corners(v, back);
                                        if !c.clear {
                                            lanes.add_segment(&c.rows, c.stride, (c.wf, c.wb), lit_lanes, exact);
                                        }
                                    }
                                    let got = lanes.to_stack(composition);
                                    for (x, y) in [(&got.r, &one_ray.r), (&got.rb, &one_ray.rb), (&got.t, &one_ray.t)] {
                                        let bits =
                                            |x: &[f32]| x[..bands].iter().map(|v| v.to_bits()).collect::<Vec<_>>();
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
        }
    };
}

/// The lanes at AVX-512's width: sixteen rays per register.
pub(super) mod wide {
    use super::*;
    pub(super) use crate::render::rgba_lanes16::LANES;
    use crate::render::rgba_lanes16::{
        add, at_most, before, differs, div, gt, imin, isplat, lanes_of, last_segment, lit, load, load_i, look_up, max,
        min, mul, not_less, point, select, splat, step_lanes, store, store_i, sub, to_float, to_int, value,
        value_and_gradient, zero, F, I, V,
    };
    use std::arch::x86_64::*;

    /// Registers per quantity of a stack.
    const CHUNKS: usize = BANDS / LANES;

    /// `n` (at most [`LANES`]) values of `x` from `from`, zeros after them.
    #[inline]
    #[target_feature(enable = "avx2,fma,avx512f,avx512vl,avx512bw,avx512dq")]
    fn masked_load(x: &[f32], from: usize, n: usize) -> F {
        let n = n.min(x.len().saturating_sub(from)).min(LANES);
        // SAFETY: the mask reads the `n` values from `from` on, all inside the slice; masked-off lanes are not read.
        unsafe { _mm512_maskz_loadu_ps(((1u32 << n) - 1) as u16, x.as_ptr().wrapping_add(from)) }
    }

    km_lanes!("avx2,fma,avx512f,avx512vl,avx512bw,avx512dq", Level::Avx512);
}

/// The lanes at AVX2's width, two registers side by side: sixteen rays, eight per register, every operation issued
/// for both (`rgba_lanes_pair`), which hides more of a step's dependent latency than one register of eight.
pub(super) mod paired {
    use super::*;
    pub(super) use crate::render::rgba_lanes_pair::LANES;
    use crate::render::rgba_lanes_pair::{
        add, at_most, before, differs, div, gt, imin, isplat, lanes_of, last_segment, lit, load, load_i, look_up, max,
        min, mul, not_less, point, select, splat, step_lanes, store, store_i, sub, to_float, to_int, value,
        value_and_gradient, zero, F, I, V,
    };
    use std::arch::x86_64::*;

    /// Registers (pairs) per quantity of a stack.
    const CHUNKS: usize = BANDS / LANES;

    /// `n` (at most [`LANES`]) values of `x` from `from`, zeros after them: the first eight in the first register,
    /// the rest in the second.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn masked_load(x: &[f32], from: usize, n: usize) -> F {
        let n = n.min(x.len().saturating_sub(from)).min(LANES);
        let half = |at: usize, n: usize| {
            let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32(n as i32), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
            // SAFETY: the mask reads the `n` (at most eight) values from `at` on, all inside the slice (`at + n` is
            // at most `from` plus the `n` above); masked-off lanes are not read.
            unsafe { _mm256_maskload_ps(x.as_ptr().wrapping_add(at), mask) }
        };
        let low = n.min(LANES / 2);
        [half(from, low), half(from + low, n - low)]
    }

    km_lanes!("avx2,fma", Level::Avx2);
}

#[cfg(test)]
mod tests {
    use crate::render::simd::cpu_runs;
    use std::sync::Arc;

    use super::*;
    use crate::optics::km::KmComposition;
    use crate::render::fixtures::Fixture;
    use crate::render::rgba_lanes::tests::{lane_builder, lane_shadings, one_ray_at_a_time, LANE_CASES};
    use crate::render::scene::Gradients;
    use crate::render::{render, render_pixel, sanitize, RenderMode};

    /// `render` (4x4 blocks of whole tiles in the lanes, the rest one ray at a time) against every pixel traced
    /// one ray at a time, bit for bit, in every branch of the march: both samplings and compositions, both shading
    /// points, headlight and a light of its own, unshaded, both packings of the gradients, partial last segments
    /// (a step that does not divide the rays), with and without empty-space skipping, and a grid of fewer bands.
    /// Where this CPU has AVX-512, every 4x4 block is also traced at AVX2's width (two registers of eight lanes), which
    /// `render` would use on a CPU without it.
    #[test]
    fn spectral_rays_in_lanes_are_the_one_ray_march_bit_for_bit() {
        if !cpu_runs(Level::Avx2, "the spectral lanes are") {
            return;
        }
        for fixture in Fixture::ALL {
            for sampling in [KmSampling::Point, KmSampling::Preintegrated] {
                // Each case of the RGBA lanes' tests, with a composition and a band count of its own.
                for ((gradients, step, skipping), (composition, bands)) in LANE_CASES.into_iter().zip([
                    (KmComposition::Exact, 31),
                    (KmComposition::Paper, 31),
                    (KmComposition::Exact, 8),
                ]) {
                    for shading in lane_shadings() {
                        let mut b = lane_builder(fixture, (gradients, step, skipping), shading);
                        b.km_sampling = sampling;
                        b.km_composition = composition;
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
                        let expected = one_ray_at_a_time(&scene);
                        let mut seen = 0;
                        for (i, (got, want)) in lanes.iter().zip(&expected).enumerate() {
                            let (x, y) = (i as u32 % scene.width, i as u32 / scene.width);
                            let bits = |c: &Rgb| [c.r.to_bits(), c.g.to_bits(), c.b.to_bits()];
                            assert_eq!(bits(got), bits(want), "{case}: pixel ({x}, {y})");
                            let ray = scene.camera.ray(x as f32, y as f32, scene.width, scene.height);
                            let clear = Stack::<BANDS>::clear(composition);
                            seen += usize::from(bits(want) != bits(&over_background(tables, &scene, ray, &clear)));
                        }
                        assert!(seen > 0, "{case}: a frame of the background alone tests nothing");
                        if Level::detected() >= Level::Avx512 {
                            let Some(paired) = SpectralLanes::at(&scene, Level::Avx2) else {
                                panic!("{case}: no AVX2 lanes");
                            };
                            assert!(!paired.wide);
                            for (x0, y0) in (0..scene.height / 4)
                                .flat_map(|by| (0..scene.width / 4).map(move |bx| (bx * 4, by * 4)))
                            {
                                let at = |k: usize| (x0 + (k % 4) as u32, y0 + (k / 4) as u32);
                                let rays = std::array::from_fn(|k| {
                                    let (x, y) = at(k);
                                    scene.camera.ray(x as f32, y as f32, scene.width, scene.height)
                                });
                                for (k, got) in paired.trace(&rays).iter().enumerate() {
                                    let (x, y) = at(k);
                                    let want = sanitize(render_pixel(&scene, x, y));
                                    let bits = |c: &Rgb| [c.r.to_bits(), c.g.to_bits(), c.b.to_bits()];
                                    assert_eq!(
                                        bits(&sanitize(*got)),
                                        bits(&want),
                                        "{case}: two registers of eight lanes, pixel ({x}, {y})"
                                    );
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn the_lanes_take_only_the_scenes_they_march() {
        if !cpu_runs(Level::Avx2, "the spectral lanes are") {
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
        let spectral = scene(b.clone(), RenderMode::Spectral, 31);
        assert!(SpectralLanes::of(&spectral).is_some());
        assert!(SpectralLanes::at(&spectral, Level::Baseline).is_none(), "no SIMD level");
        let on_the_fly = fixture.builder(8, 8);
        assert!(
            SpectralLanes::of(&scene(on_the_fly, RenderMode::Spectral, 31)).is_none(),
            "gradients on the fly"
        );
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
