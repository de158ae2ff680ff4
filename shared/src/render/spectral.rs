//! Spectral compositing with the Kubelka-Munk two-flux model (the paper's second mode): every segment of the ray is
//! a layer (point-sampled at its midpoint, or pre-integrated between its two end values), layers are composed front
//! to back in all bands at once with the exact two-sided composition (or the paper's eq. (1) on request), and the
//! stack is put over the opaque background (eq. 4). The last segment, cut short by the volume's far face, is a
//! layer of its own true length.

use glam::Vec3;

use super::empty_space::RaySkipper;
use super::field::Field;
use super::scene::{KmSampling, Scene, SpectralTables};
use super::segments::{first_midpoint_after, first_segment_after, Segments};
use super::shading::{lit_reflectance, Lit};
use super::surface::{
    first_crossing, march_shadow, Occlusion, RenderStyle, MAX_SURFACE_HITS, PIECE_SUBLAYERS, SHADOW_OPAQUE,
};
use super::KM_TERMINATION_INFLUENCE;
use crate::camera::Ray;
use crate::color::Rgb;
use crate::optics::km::{self, KmComposition};
use crate::optics::km_segments::{KmSegmentTable, SegmentCorners};
use crate::optics::km_table::KmTable;
use crate::volume::intersect_box;

/// The layers composed so far, per band: reflectance seen from the front (`r`) and from behind (`rb`), and
/// transmittance (see [`km::Stack`]; this is its band-parallel f32 form, operation for operation).
#[derive(Clone, Copy)]
pub(super) struct Stack<const N: usize> {
    pub r: [f32; N],
    pub rb: [f32; N],
    pub t: [f32; N],
    pub composition: KmComposition,
}

impl<const N: usize> Stack<N> {
    pub fn clear(composition: KmComposition) -> Self {
        Self {
            r: [0.0; N],
            rb: [0.0; N],
            t: [1.0; N],
            composition,
        }
    }

    /// Puts a homogeneous layer (reflectance `r_l` from both sides, transmittance `t_l`) behind the stack for bands
    /// `lo..hi`.
    #[inline]
    pub fn add_layer(&mut self, lo: usize, hi: usize, r_l: &[f32], t_l: &[f32]) {
        self.add_segment(lo, hi, r_l, r_l, t_l);
    }

    /// Puts a segment seen from the front as `rf_l`, from behind as `rb_l`, with transmittance `t_l`, behind the
    /// stack for bands `lo..hi` ([`km::Stack::then`], with `1 - Rb Rf_l` from complements, floored likewise).
    #[inline]
    pub fn add_segment(&mut self, lo: usize, hi: usize, rf_l: &[f32], rb_l: &[f32], t_l: &[f32]) {
        // Equal-length band slices and the composition decided once, outside the loop: the compiler then runs the
        // bands in SIMD lanes (the same operations per band, so the same bits).
        let (r, rb, t) = (&mut self.r[lo..hi], &mut self.rb[lo..hi], &mut self.t[lo..hi]);
        let (rf_l, rb_l, t_l) = (&rf_l[lo..hi], &rb_l[lo..hi], &t_l[lo..hi]);
        if self.composition == KmComposition::Exact {
            for b in 0..r
                .len()
                .min(rb.len())
                .min(t.len())
                .min(rf_l.len())
                .min(rb_l.len())
                .min(t_l.len())
            {
                let inv = layer_inverse(rb[b], rf_l[b], t[b], t_l[b]);
                r[b] = (r[b] + t[b] * t[b] * rf_l[b] * inv).min(1.0);
                rb[b] = (rb_l[b] + t_l[b] * t_l[b] * rb[b] * inv).min(1.0);
                t[b] = t[b] * t_l[b] * inv;
            }
        } else {
            for b in 0..r.len().min(rb.len()).min(t.len()).min(rf_l.len()).min(t_l.len()) {
                let inv = layer_inverse(rb[b], rf_l[b], t[b], t_l[b]);
                r[b] = (r[b] + t[b] * t[b] * rf_l[b] * inv).min(1.0);
                rb[b] = r[b];
                t[b] = t[b] * t_l[b] * inv;
            }
        }
    }

    /// The point sample of `km` at normalised value `v` ([`KmTable::lookup`]), lit by `lit` under the light's
    /// spectrum per band ([`light_side`], no shadow), put behind the stack as a homogeneous layer
    /// ([`Stack::add_layer`]) in the table's bands: the three in one pass over the bands, operation for operation,
    /// without storing the layer in between.
    ///
    /// The pass runs over the table's padded stride (up to `N`), whole SIMD registers with no scalar tail: the
    /// padding bands are clear layers, and a clear layer leaves a stack band that is clear (R = 0, T = 1, as
    /// [`Stack::clear`] starts every band) exactly clear, whatever light `light` gives them.
    #[inline(always)]
    pub fn add_table_layer(&mut self, km: &KmTable, v: f32, lit: Option<(&Lit, &[f32; N])>) {
        let exact = self.composition == KmComposition::Exact;
        match (lit, exact) {
            (None, true) => self.table_layer::<false, true>(km, v, &Lit::UNLIT, &[0.0; N]),
            (None, false) => self.table_layer::<false, false>(km, v, &Lit::UNLIT, &[0.0; N]),
            (Some((lit, light)), true) => self.table_layer::<true, true>(km, v, lit, light),
            (Some((lit, light)), false) => self.table_layer::<true, false>(km, v, lit, light),
        }
    }

    #[inline(always)]
    fn table_layer<const LIT: bool, const EXACT: bool>(&mut self, km: &KmTable, v: f32, lit: &Lit, light: &[f32; N]) {
        let ((r0, r1), (t0, t1), w, clear) = km.rows(v, N);
        if clear {
            // A clear layer gives every band back bit for bit, as a clear segment does (`table_segment`).
            return;
        }
        let n = r0.len().min(r1.len()).min(t0.len()).min(t1.len());
        let (r, rb, t) = (&mut self.r[..n], &mut self.rb[..n], &mut self.t[..n]);
        let light = &light[..n];
        for b in 0..r.len().min(rb.len()).min(t.len()) {
            let t_l = t0[b] + (t1[b] - t0[b]) * w;
            let mut r_l = r0[b] + (r1[b] - r0[b]) * w;
            if LIT {
                r_l = lit_reflectance(lit, r_l, t_l, light[b], 1.0);
            }
            let inv = layer_inverse(rb[b], r_l, t[b], t_l);
            r[b] = (r[b] + t[b] * t[b] * r_l * inv).min(1.0);
            rb[b] = if EXACT {
                (r_l + t_l * t_l * rb[b] * inv).min(1.0)
            } else {
                r[b]
            };
            t[b] = t[b] * t_l * inv;
        }
    }

    /// The pre-integrated segment of `table` from normalised value `front` to `back` ([`KmSegmentTable::lookup_into`]),
    /// lit by `lit` under the light's spectrum per band on both sides ([`light_layer`], no shadow), put behind the
    /// stack ([`Stack::add_segment`]) in the table's bands: the three in one pass over the bands, operation for
    /// operation, without storing the segment in between. The paper's composition never reads the back
    /// reflectance, so it is neither looked up nor lit there.
    ///
    /// The pass runs over the table's padded stride (up to `N`), whole SIMD registers with no scalar tail: the
    /// padding bands are clear layers, and a clear layer leaves a stack band that is clear (R = 0, T = 1, as
    /// [`Stack::clear`] starts every band) exactly clear, whatever light `light` gives them.
    #[inline(always)]
    pub fn add_table_segment(&mut self, table: &KmSegmentTable, front: f32, back: f32, lit: Option<(&Lit, &[f32; N])>) {
        let exact = self.composition == KmComposition::Exact;
        match (lit, exact) {
            (None, true) => self.table_segment::<false, true>(table, front, back, &Lit::UNLIT, &[0.0; N]),
            (None, false) => self.table_segment::<false, false>(table, front, back, &Lit::UNLIT, &[0.0; N]),
            (Some((lit, light)), true) => self.table_segment::<true, true>(table, front, back, lit, light),
            (Some((lit, light)), false) => self.table_segment::<true, false>(table, front, back, lit, light),
        }
    }

    #[inline(always)]
    fn table_segment<const LIT: bool, const EXACT: bool>(
        &mut self,
        table: &KmSegmentTable,
        front: f32,
        back: f32,
        lit: &Lit,
        light: &[f32; N],
    ) {
        let c = table.corners(front, back);
        if c.clear {
            // R = 0 both ways and T = 1 in every band: the composition gives every band back bit for bit
            // (`(1 - Rb) + Rb` is exactly 1 for every f32 Rb in [0, 1], and T never exceeds 1), so skip it.
            return;
        }
        let n = c.stride.min(N);
        let ([f00, f01, f10, f11], [b00, b01, b10, b11], [t00, t01, t10, t11]) =
            (c.plane(0, n), c.plane(1, n), c.plane(2, n));
        // The bands in locals: the compiler then knows they alias no table entry, and vectorises without the
        // run-time overlap checks it would put before every pass (pre-integrated frames traced one ray at a time
        // 8-9% faster; the point samples' `table_layer` is faster without the copies).
        let (mut r_all, mut rb_all, mut t_all) = (self.r, self.rb, self.t);
        let (r, rb, t) = (&mut r_all[..n], &mut rb_all[..n], &mut t_all[..n]);
        let light = &light[..n];
        let lerp2 = |p00: &[f32], p01: &[f32], p10: &[f32], p11: &[f32], b: usize| {
            SegmentCorners::lerp2(p00[b], p01[b], p10[b], p11[b], c.wf, c.wb)
        };
        for b in 0..r.len().min(rb.len()).min(t.len()) {
            let t_l = lerp2(t00, t01, t10, t11, b);
            let mut rf_l = lerp2(f00, f01, f10, f11, b);
            if LIT {
                rf_l = lit_reflectance(lit, rf_l, t_l, light[b], 1.0);
            }
            let inv = layer_inverse(rb[b], rf_l, t[b], t_l);
            r[b] = (r[b] + t[b] * t[b] * rf_l * inv).min(1.0);
            rb[b] = if EXACT {
                let mut rb_l = lerp2(b00, b01, b10, b11, b);
                if LIT {
                    rb_l = lit_reflectance(lit, rb_l, t_l, light[b], 1.0);
                }
                (rb_l + t_l * t_l * rb[b] * inv).min(1.0)
            } else {
                r[b]
            };
            t[b] = t[b] * t_l * inv;
        }
        (self.r, self.rb, self.t) = (r_all, rb_all, t_all);
    }

    /// True when nothing behind can change any band's reflectance by more than [`KM_TERMINATION_INFLUENCE`]
    /// ([`km::Stack::remaining_influence`]: `T^2 <= eps (1 - Rb)`).
    #[inline]
    pub fn is_opaque(&self, lo: usize, hi: usize) -> bool {
        (lo..hi).all(|b| self.t[b] * self.t[b] <= KM_TERMINATION_INFLUENCE * (1.0 - self.rb[b]))
    }

    /// Reflectance of the stack over an opaque background of reflectance `r_g` (eq. 4) for band `b`.
    #[inline]
    pub fn over_background(&self, b: usize, r_g: f32) -> f32 {
        let (r, rb, t) = (self.r[b], self.rb[b], self.t[b]);
        let r_g = r_g.clamp(0.0, 1.0);
        let den = ((1.0 - rb) + rb * (1.0 - r_g)).max(t).max(f32::MIN_POSITIVE);
        (r + t * t * r_g / den).clamp(0.0, 1.0)
    }
}

/// `1 / (1 - Rb Rf_l)` of a stack (`rb`, `t`) and a layer (`rf_l`, `t_l`), from complements and floored at
/// `max(T, T_l)` as in km::Stack::then (energy conservation guarantees it; rounding may not).
#[inline(always)]
fn layer_inverse(rb: f32, rf_l: f32, t: f32, t_l: f32) -> f32 {
    1.0 / ((1.0 - rb) + rb * (1.0 - rf_l)).max(t.max(t_l)).max(f32::MIN_POSITIVE)
}

/// The layer of a partial segment of `len_mm` at normalised value `v`, from the scene's K and S table (every
/// band in `lo..hi`).
#[inline(always)]
pub(super) fn partial_layer<const N: usize>(
    tables: &SpectralTables,
    v: f32,
    len_mm: f32,
    lo: usize,
    hi: usize,
    r_l: &mut [f32; N],
    t_l: &mut [f32; N],
) {
    let (mut k, mut s) = ([0f32; N], [0f32; N]);
    tables.ks.lookup_ks_bands(v, lo..hi, &mut k, &mut s);
    for b in lo..hi {
        let l = km::layer(k[b], s[b], len_mm);
        r_l[b] = l.r;
        t_l[b] = l.t;
    }
}

/// A piece of a segment, `len_mm` long from value `s.0` to `s.1`, as [`PIECE_SUBLAYERS`] layers of the values
/// between them (`render::surface`), composed front to back as the stack composes: front reflectance, back
/// reflectance and transmittance per band of `lo..hi` into `out`.
#[inline(always)]
fn piece_layer<const N: usize>(
    tables: &SpectralTables,
    s: (f32, f32),
    len_mm: f32,
    (lo, hi): (usize, usize),
    out: (&mut [f32; N], &mut [f32; N], &mut [f32; N]),
) {
    let n = PIECE_SUBLAYERS as f32;
    let mut piece = Stack::<N>::clear(tables.composition);
    let (mut r_l, mut t_l) = ([0f32; N], [0f32; N]);
    for m in 0..PIECE_SUBLAYERS {
        let v = s.0 + (s.1 - s.0) * ((m as f32 + 0.5) / n);
        partial_layer(tables, v, len_mm / n, lo, hi, &mut r_l, &mut t_l);
        piece.add_segment(lo, hi, &r_l, &r_l, &t_l);
    }
    out.0[lo..hi].copy_from_slice(&piece.r[lo..hi]);
    out.1[lo..hi].copy_from_slice(&piece.rb[lo..hi]);
    out.2[lo..hi].copy_from_slice(&piece.t[lo..hi]);
}

/// One ray's pixel. The march of every style is compiled three times, for x86-64's baseline, AVX2 and AVX-512
/// ([`super::simd::Level`]), and runs as the best this CPU has: the band loops then take 8 or 16 bands per
/// instruction in place of 4 (shadow rays and the surfaces' root search stay calls to baseline code). The IEEE
/// operations and their order are the same in every build (Rust never fuses a multiply and an add on its own), so
/// the images are the same bit for bit.
pub(super) fn trace<const N: usize>(scene: &Scene, tables: &SpectralTables, ray: Ray) -> Rgb {
    #[cfg(target_arch = "x86_64")]
    {
        use super::simd::Level;
        // SAFETY: `Level::detected` checked that the CPU has each level's features.
        match Level::detected() {
            Level::Avx512 => return unsafe { trace_avx512::<N>(scene, tables, ray) },
            Level::Avx2 => return unsafe { trace_avx2::<N>(scene, tables, ray) },
            Level::Baseline => {}
        }
    }
    trace_any::<N>(scene, tables, ray)
}

/// [`trace_any`] for a CPU with AVX2 and FMA.
///
/// # Safety
/// The CPU has them.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn trace_avx2<const N: usize>(scene: &Scene, tables: &SpectralTables, ray: Ray) -> Rgb {
    trace_any::<N>(scene, tables, ray)
}

/// [`trace_any`] for a CPU with AVX-512 (F, VL, BW, DQ) as well.
///
/// # Safety
/// The CPU has them.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,avx512f,avx512vl,avx512bw,avx512dq")]
unsafe fn trace_avx512<const N: usize>(scene: &Scene, tables: &SpectralTables, ray: Ray) -> Rgb {
    trace_any::<N>(scene, tables, ray)
}

/// [`trace`] with whatever features its caller was compiled for: always inlined, as the marches of the styles and
/// the band loops they call are, so that they compile for the caller's features.
#[inline(always)]
fn trace_any<const N: usize>(scene: &Scene, tables: &SpectralTables, ray: Ray) -> Rgb {
    match scene.style {
        RenderStyle::Volume => with_field!(scene, field => trace_in::<N, _>(scene, tables, ray, field)),
        RenderStyle::Isosurface | RenderStyle::Mixed => {
            with_field!(scene, field => trace_surfaces_in::<N>(scene, tables, ray, field))
        }
    }
}

/// Lights a layer (`r_l` seen from the front, `rb_l` from behind, transmittance `t_l`) in bands `lo..hi` under
/// `lit`, with the light's spectrum and the fraction `shadow` of it that reaches the layer (`render::shading`).
#[inline(always)]
pub(super) fn light_layer<const N: usize>(
    tables: &SpectralTables,
    lit: &Lit,
    shadow: Option<&[f32; N]>,
    bands: (usize, usize),
    r_l: &mut [f32; N],
    rb_l: &mut [f32; N],
    t_l: &[f32; N],
) {
    // Slices of one length (no shadow: all light arrives): the bands run in SIMD lanes.
    let (lo, hi) = bands;
    let full = [1.0f32; N];
    let shadow = &shadow.unwrap_or(&full)[lo..hi];
    let (r_l, rb_l, t_l, light) = (&mut r_l[lo..hi], &mut rb_l[lo..hi], &t_l[lo..hi], &tables.light[lo..hi]);
    for b in 0..r_l
        .len()
        .min(rb_l.len())
        .min(t_l.len())
        .min(light.len())
        .min(shadow.len())
    {
        r_l[b] = lit_reflectance(lit, r_l[b], t_l[b], light[b], shadow[b]);
        rb_l[b] = lit_reflectance(lit, rb_l[b], t_l[b], light[b], shadow[b]);
    }
}

/// [`light_layer`] for one side's reflectance `r`: enough for a layer that looks the same from both sides (a point
/// sample, a partial segment).
#[inline(always)]
pub(super) fn light_side<const N: usize>(
    tables: &SpectralTables,
    lit: &Lit,
    shadow: Option<&[f32; N]>,
    (lo, hi): (usize, usize),
    r: &mut [f32; N],
    t_l: &[f32; N],
) {
    let full = [1.0f32; N];
    let shadow = &shadow.unwrap_or(&full)[lo..hi];
    let (r, t_l, light) = (&mut r[lo..hi], &t_l[lo..hi], &tables.light[lo..hi]);
    for b in 0..r.len().min(t_l.len()).min(light.len()).min(shadow.len()) {
        r[b] = lit_reflectance(lit, r[b], t_l[b], light[b], shadow[b]);
    }
}

/// The volume between ray parameters `t_lo` (value `s_lo`) and `t_hi` (`s_hi`) of the ray `a + b t` (texture
/// space) as one unlit layer in bands `lo..hi` (`render::surface`): a whole segment of `step_mm` as the volume
/// style looks it up (pre-integrated between its ends, or the layer of its midpoint value), a piece as
/// [`PIECE_SUBLAYERS`] layers of the values between its ends. Returns where it is lit: its midpoint, or with
/// `ShadeAt::SamplePoints` the back end of a pre-integrated one (a whole step's point sample is lit at its midpoint,
/// where it is sampled).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn volume_piece<const N: usize>(
    tables: &SpectralTables,
    field: &impl Field,
    (a, b): (Vec3, Vec3),
    (t_lo, s_lo): (f32, f32),
    (t_hi, s_hi): (f32, f32),
    (step_mm, lit_at): (f32, f32),
    (lo, hi): (usize, usize),
    (r_l, rb_l, t_l): (&mut [f32; N], &mut [f32; N], &mut [f32; N]),
) -> Vec3 {
    let piece = t_hi - t_lo;
    let mid = a + b * (t_lo + 0.5 * piece);
    let lit = a + b * (t_lo + lit_at * piece);
    let bands = tables.km.bands;
    if piece == step_mm {
        match (&tables.segments, tables.sampling) {
            (Some(p), KmSampling::Preintegrated) => {
                p.lookup_into(s_lo, s_hi, &mut r_l[..bands], &mut rb_l[..bands], &mut t_l[..bands]);
                lit
            }
            _ => {
                tables.km.lookup_bands(field.value(mid), lo..hi, r_l, t_l);
                rb_l[lo..hi].copy_from_slice(&r_l[lo..hi]);
                mid
            }
        }
    } else {
        piece_layer(tables, (s_lo, s_hi), piece, (lo, hi), (r_l, rb_l, t_l));
        lit
    }
}

/// Surface `k`, crossed at texture point `p` (world point `at`) by a ray along `dir`, as a layer in bands `lo..hi`
/// (`render::surface`): it reflects `opacity R` (its material's `R_inf` or its colour's spectrum) and transmits
/// `1 - opacity`, lit from `light` (`None`: the headlight along `dir`) and, with shadows, by what of the light a
/// shadow ray brings to it.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn surface_layer<const N: usize>(
    scene: &Scene,
    tables: &SpectralTables,
    field: &impl Field,
    k: usize,
    (p, at): (Vec3, Vec3),
    dir: Vec3,
    light: Option<Vec3>,
    (lo, hi): (usize, usize),
    (r_l, rb_l, t_l): (&mut [f32; N], &mut [f32; N], &mut [f32; N]),
) {
    let surfaces = &*scene.surfaces;
    let opacity = surfaces.opacity[k];
    for band in lo..hi {
        r_l[band] = opacity * surfaces.reflectance[k][band];
        t_l[band] = 1.0 - opacity;
    }
    rb_l[lo..hi].copy_from_slice(&r_l[lo..hi]);
    let Some(sh) = &scene.shading else {
        return;
    };
    let lit = Lit::at(field.gradient(p), dir, light, scene.volume.min_spacing(), sh, true);
    let mut shadow = ShadowKm::<N> {
        tables,
        passed: [1.0; N],
        bands: (lo, hi),
    };
    if sh.shadows {
        let mixed = scene.style == RenderStyle::Mixed;
        march_shadow(scene, field, surfaces, mixed, at, light.unwrap_or(-dir), &mut shadow);
    }
    light_layer(tables, &lit, Some(&shadow.passed), (lo, hi), r_l, rb_l, t_l);
}

#[inline(always)]
fn trace_in<const N: usize, F: Field>(scene: &Scene, tables: &SpectralTables, ray: Ray, field: F) -> Rgb {
    let volume = &scene.volume;
    let bands = tables.km.bands;
    let mut stack = Stack::<N>::clear(tables.composition);
    if let Some((t0, t1)) = intersect_box(&ray, volume.bounds()) {
        let dt = scene.step_mm;
        let segments = scene.segments(t0, t1);
        let last_len = scene.last_segment_mm(t0, t1, segments);
        let a = volume.world_to_texture(ray.origin);
        let b = volume.world_to_texture(ray.origin + ray.dir) - a;
        let (mut r_l, mut t_l) = ([0f32; N], [0f32; N]);
        let pre = match (&tables.segments, tables.sampling) {
            (Some(p), KmSampling::Preintegrated) => Some(p),
            _ => None,
        };
        // The light per band, padded with zeros to N for the fused passes' whole registers.
        let mut light_lanes = [0f32; N];
        light_lanes[..bands].copy_from_slice(&tables.light[..bands]);
        let mut i = 0u32;
        // The value at the current segment's front end (pre-integrated sampling only).
        let mut cache = F::Cache::default();
        let mut s_front = if pre.is_some() {
            field.value_cached(a + b * t0, &mut cache)
        } else {
            0.0
        };
        let mut skipper = RaySkipper::new(&scene.empty_space, a, b);
        let lit_at_back = scene.shades_at_sample_points();
        while i < segments {
            let t_front = t0 + i as f32 * dt;
            let len = if i + 1 == segments { last_len } else { dt };
            // Pre-integrated segments test the brick at their front (as RGBA does), point samples at the midpoint.
            let probe = if pre.is_some() { t_front } else { t_front + 0.5 * len };
            if let Some(exit) = skipper.empty_until(probe) {
                let next = if pre.is_some() {
                    first_segment_after(exit, t0, dt, segments)
                } else {
                    first_midpoint_after(exit, t0, dt, segments)
                };
                if next > i {
                    i = next;
                    if pre.is_some() && i < segments {
                        s_front = field.value_cached(a + b * (t0 + i as f32 * dt), &mut cache);
                    }
                    continue;
                }
            }
            let mid = a + b * (t_front + 0.5 * len);
            // A point sample reads its value and the gradient at one point: one fetch from packed voxels. So does
            // a pre-integrated segment lit at its back end (`ShadeAt::SamplePoints`).
            let mut g_lit = None;
            // A full pre-integrated segment's two end values.
            let mut ends = (0.0, 0.0);
            let s_mid = match pre {
                Some(_) => {
                    let back = a + b * (t_front + len);
                    let s_back = if lit_at_back {
                        let (v, g) = field.value_and_gradient_cached(back, &mut cache);
                        g_lit = Some(g);
                        v
                    } else {
                        field.value_cached(back, &mut cache)
                    };
                    ends = (s_front, s_back);
                    s_front = s_back;
                    (len != dt).then(|| field.value_cached(mid, &mut cache))
                }
                None if scene.shading.is_some() => {
                    let (v, g) = field.value_and_gradient_cached(mid, &mut cache);
                    g_lit = Some(g);
                    Some(v)
                }
                None => Some(field.value_cached(mid, &mut cache)),
            };
            // Written out rather than as closures: a closure would be compiled apart from this march, for the
            // baseline, and called (`trace` compiles the march for the CPU's SIMD level).
            let lit = match &scene.shading {
                Some(sh) => {
                    let g = match g_lit {
                        Some(g) => g,
                        None => field.gradient_cached(mid, &mut cache),
                    };
                    Some(Lit::at(g, ray.dir, scene.light_dir, volume.min_spacing(), sh, false))
                }
                None => None,
            };
            match s_mid {
                // A full step's point sample: looked up, lit and composited in one pass over the bands.
                Some(v) if len == dt => {
                    stack.add_table_layer(&tables.km, v, lit.as_ref().map(|l| (l, &light_lanes)));
                }
                // A partial last segment: a layer of its true length, the same from both sides (`r_l` serves
                // as `rb_l` too, lit once).
                Some(v) => {
                    partial_layer(tables, v, len, 0, bands, &mut r_l, &mut t_l);
                    if let Some(lit) = &lit {
                        light_side(tables, lit, None, (0, bands), &mut r_l, &t_l);
                    }
                    stack.add_layer(0, bands, &r_l, &t_l);
                }
                // A full step's pre-integrated segment, with its own back reflectance: looked up, lit and
                // composited in one pass over the bands.
                None => {
                    if let Some(p) = pre {
                        stack.add_table_segment(p, ends.0, ends.1, lit.as_ref().map(|l| (l, &light_lanes)));
                    }
                }
            }
            if stack.is_opaque(0, bands) {
                break;
            }
            i += 1;
        }
    }
    over_background(tables, scene, ray, &stack)
}

/// The colour of `stack` over the opaque background the ray sees (eq. 4).
#[inline(always)]
pub(super) fn over_background<const N: usize>(
    tables: &SpectralTables,
    scene: &Scene,
    ray: Ray,
    stack: &Stack<N>,
) -> Rgb {
    let bands = tables.km.bands;
    let mut r_g = [0f32; N];
    match scene.background_plane.hit(ray.origin, ray.dir) {
        Some((u, v)) => tables.background.sample_into(u, v, &mut r_g[..bands]),
        None => r_g[..bands].copy_from_slice(&tables.background.mean),
    }
    tables.to_rgb((0..bands).map(|b| stack.over_background(b, r_g[b])))
}

/// The isosurface and mixed styles in the KM modes (`render::surface`): segments as in [`trace_in`], each
/// composited by [`surface_segment`].
#[inline(always)]
fn trace_surfaces_in<const N: usize>(scene: &Scene, tables: &SpectralTables, ray: Ray, field: impl Field) -> Rgb {
    let volume = &scene.volume;
    let bands = tables.km.bands;
    let mut stack = Stack::<N>::clear(tables.composition);
    if let Some((t0, t1)) = intersect_box(&ray, volume.bounds()) {
        let a = volume.world_to_texture(ray.origin);
        let b = volume.world_to_texture(ray.origin + ray.dir) - a;
        let mut hits = 0u32;
        let piece = StraightPiece {
            tex: (a, b),
            world: (ray.origin, ray.dir),
            light: scene.light_dir,
        };
        for seg in Segments::new(scene, field, (a, b), (t0, t1), scene.step_mm) {
            let (front, back) = ((seg.t_front, seg.s_front), (seg.t_front + seg.len, seg.s_back));
            if surface_segment(
                scene,
                tables,
                &field,
                &piece,
                front,
                back,
                (0, bands),
                &mut stack,
                &mut hits,
            ) {
                break;
            }
        }
    }
    over_background(tables, scene, ray, &stack)
}

/// A straight piece of a light path: `a + b t` in texture space, `origin + dir t` in the world (unit `dir`), lit
/// from `light` (`None`: the headlight along `dir`).
pub(super) struct StraightPiece {
    pub tex: (Vec3, Vec3),
    pub world: (Vec3, Vec3),
    pub light: Option<Vec3>,
}

/// One segment of a straight piece, from `t_front` (field value `s_front`) to `t_back` (`s_back`), in the surface
/// styles, composited onto `stack` in bands `lo..hi`: every surface it crosses (up to [`MAX_SURFACE_HITS`] along
/// the whole path, counted in `hits`) is a layer reflecting `opacity R` (its material's `R_inf` or its colour's
/// spectrum) and transmitting `1 - opacity`; in `mixed` the volume before, between and after them is a piece of its
/// true length (a whole segment looked up as in the volume style). Returns true once the stack is opaque.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn surface_segment<const N: usize>(
    scene: &Scene,
    tables: &SpectralTables,
    field: &impl Field,
    piece: &StraightPiece,
    (t_front, s_front): (f32, f32),
    (t_back, s_back): (f32, f32),
    (lo, hi): (usize, usize),
    stack: &mut Stack<N>,
    hits: &mut u32,
) -> bool {
    let surfaces = &*scene.surfaces;
    let mixed = scene.style == RenderStyle::Mixed;
    let ((a, b), (origin, dir)) = (piece.tex, piece.world);
    let (mut r_l, mut rb_l, mut t_l) = ([0f32; N], [0f32; N], [0f32; N]);
    let (mut t_lo, mut s_lo) = (t_front, s_front);
    loop {
        let crossing = if *hits < MAX_SURFACE_HITS {
            first_crossing(field, a, b, &surfaces.values, (t_lo, s_lo), (t_back, s_back))
        } else {
            None
        };
        let (t_hi, s_hi) = match crossing {
            Some((t, k)) => (t, surfaces.values[k]),
            None => (t_back, s_back),
        };
        if mixed && t_hi > t_lo {
            let out = (&mut r_l, &mut rb_l, &mut t_l);
            let lit_point = volume_piece(
                tables,
                field,
                (a, b),
                (t_lo, s_lo),
                (t_hi, s_hi),
                (scene.step_mm, scene.shade_at_fraction()),
                (lo, hi),
                out,
            );
            if let Some(sh) = &scene.shading {
                let lit = Lit::at(
                    field.gradient(lit_point),
                    dir,
                    piece.light,
                    scene.volume.min_spacing(),
                    sh,
                    false,
                );
                light_layer(tables, &lit, None, (lo, hi), &mut r_l, &mut rb_l, &t_l);
            }
            stack.add_segment(lo, hi, &r_l, &rb_l, &t_l);
            if stack.is_opaque(lo, hi) {
                return true;
            }
        }
        let Some((t_hit, k)) = crossing else {
            return false;
        };
        *hits += 1;
        let at = (a + b * t_hit, origin + dir * t_hit);
        let out = (&mut r_l, &mut rb_l, &mut t_l);
        surface_layer(scene, tables, field, k, at, dir, piece.light, (lo, hi), out);
        stack.add_segment(lo, hi, &r_l, &rb_l, &t_l);
        if stack.is_opaque(lo, hi) {
            return true;
        }
        (t_lo, s_lo) = (t_hit, surfaces.values[k]);
    }
}

/// A shadow ray's light per band in the KM modes: the light crosses each layer once on its way in, so it keeps `T`
/// of the layer of the value halfway between each segment's ends (from K and S, at the segment's true length).
struct ShadowKm<'a, const N: usize> {
    tables: &'a SpectralTables,
    passed: [f32; N],
    /// The bands `lo..hi` the shadow is for.
    bands: (usize, usize),
}

impl<const N: usize> Occlusion for ShadowKm<'_, N> {
    #[inline]
    fn volume(&mut self, s_front: f32, s_back: f32, fraction: f32) {
        let (mut r, mut t) = ([0f32; N], [0f32; N]);
        let v = 0.5 * (s_front + s_back);
        // From K and S at the true length, whole segments too: the GPU's segment variants carry no R/T table.
        let len = fraction * self.tables.km.step_mm as f32;
        let (lo, hi) = self.bands;
        partial_layer(self.tables, v, len, lo, hi, &mut r, &mut t);
        for (p, t) in self.passed[lo..hi].iter_mut().zip(&t[lo..hi]) {
            *p *= t;
        }
    }
    #[inline]
    fn surface(&mut self, opacity: f32) {
        for p in &mut self.passed[self.bands.0..self.bands.1] {
            *p *= 1.0 - opacity;
        }
    }
    #[inline]
    fn is_dark(&self) -> bool {
        self.passed[self.bands.0..self.bands.1]
            .iter()
            .all(|&p| p <= SHADOW_OPAQUE)
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::material::by_name;
    use crate::material::map::MaterialMap;
    use crate::render::shading::{ShadeAt, Shading};
    use crate::render::simd::Level;
    use crate::render::SceneBuilder;
    use crate::spectrum::WavelengthGrid;

    /// Every pixel of `scene` from `trace` compiled for `level`.
    fn frame_compiled_for(scene: &Scene, level: Level) -> Vec<[u64; 3]> {
        let crate::render::ModeTables::Spectral(tables) = &scene.mode else {
            panic!("not a spectral scene");
        };
        let mut out = Vec::new();
        for y in 0..scene.height {
            for x in 0..scene.width {
                let ray = scene.camera.ray(x as f32, y as f32, scene.width, scene.height);
                // SAFETY: the caller asks only for the levels this CPU has.
                let c = match level {
                    Level::Baseline => trace_any::<32>(scene, tables, ray),
                    #[cfg(target_arch = "x86_64")]
                    Level::Avx2 => unsafe { trace_avx2::<32>(scene, tables, ray) },
                    #[cfg(target_arch = "x86_64")]
                    Level::Avx512 => unsafe { trace_avx512::<32>(scene, tables, ray) },
                    #[cfg(not(target_arch = "x86_64"))]
                    _ => unreachable!("only x86-64 has levels above the baseline"),
                };
                out.push([c.r.to_bits(), c.g.to_bits(), c.b.to_bits()]);
            }
        }
        out
    }

    #[test]
    fn the_march_compiled_for_each_simd_level_gives_the_same_bits() {
        use crate::render::fixtures::Fixture;
        use crate::render::RenderMode;
        use crate::volume::gradient::GradientVolume;
        let builds: Vec<Level> = [Level::Avx2, Level::Avx512]
            .into_iter()
            .filter(|&level| level <= Level::detected())
            .collect();
        if builds.is_empty() {
            eprintln!("this CPU has neither AVX2 nor AVX-512: only the baseline build runs here");
            return;
        }
        let check = |case: &str, b: SceneBuilder, fixture: Fixture| {
            let c = fixture.classification(RenderMode::Spectral, &b.volume, 31);
            let scene = b.build(&c).unwrap();
            let baseline = frame_compiled_for(&scene, Level::Baseline);
            let black = [0f64.to_bits(); 3];
            assert!(
                baseline.iter().any(|c| *c != black),
                "{case}: a black frame tests nothing"
            );
            for &level in &builds {
                let frame = frame_compiled_for(&scene, level);
                for (i, (got, want)) in frame.iter().zip(&baseline).enumerate() {
                    assert_eq!(got, want, "{case} {level:?}: pixel {i}");
                }
            }
        };
        let shading = || Shading {
            light_colour: [1.0, 0.8, 0.6],
            ..Shading::default()
        };
        let packed = |b: &mut SceneBuilder| {
            b.gradients = crate::render::scene::Gradients::CentralPacked(std::sync::Arc::new(
                GradientVolume::central_differences(&b.volume),
            ));
        };
        for fixture in Fixture::ALL {
            // The volume style in every combination its march branches on.
            for sampling in [KmSampling::Point, KmSampling::Preintegrated] {
                for composition in [KmComposition::Exact, KmComposition::Paper] {
                    let (mid, back) = (ShadeAt::SegmentMidpoint, ShadeAt::SamplePoints);
                    for (shaded, pack, at) in [
                        (true, true, mid),
                        (true, false, mid),
                        (false, true, mid),
                        (true, true, back),
                    ] {
                        let mut b = fixture.builder(24, 13);
                        b.km_sampling = sampling;
                        b.km_composition = composition;
                        if pack {
                            packed(&mut b);
                        }
                        b.shading = shaded.then(|| Shading { at, ..shading() });
                        let case =
                            format!("{fixture:?} {sampling:?} {composition:?} shaded {shaded} packed {pack} {at:?}");
                        check(&case, b, fixture);
                    }
                }
            }
            // The surface styles, with and without shadows, around a pre-integrated or point-sampled volume.
            for (style, shadows) in [
                (RenderStyle::Isosurface, false),
                (RenderStyle::Isosurface, true),
                (RenderStyle::Mixed, false),
                (RenderStyle::Mixed, true),
            ] {
                for sampling in [KmSampling::Point, KmSampling::Preintegrated] {
                    let mut b = fixture.styled_builder(24, 13, style, shadows);
                    b.km_sampling = sampling;
                    packed(&mut b);
                    let case = format!("{fixture:?} {style:?} shadows {shadows} {sampling:?}");
                    check(&case, b, fixture);
                }
            }
        }
    }

    /// What both fused-pass tests compose: water, red and blue on the paper's 31 bands, a light spectrum per band
    /// padded with zeros to 32, and a lit sample with a highlight.
    fn fused_pass_setup() -> (MaterialMap, [f32; 32], Lit) {
        fused_pass_setup_on(&WavelengthGrid::paper())
    }

    /// [`fused_pass_setup`] on `grid` (at most 32 bands; the spectral lanes' tests take other grids too).
    pub(in crate::render) fn fused_pass_setup_on(grid: &WavelengthGrid) -> (MaterialMap, [f32; 32], Lit) {
        let (water, red, blue) = (
            by_name("water").unwrap(),
            by_name("cc-red").unwrap(),
            by_name("cc-blue").unwrap(),
        );
        let map = MaterialMap::from_materials(grid, &[(0.0, &water), (0.4, &red), (1.0, &blue)]).unwrap();
        let mut light = [0f32; 32];
        for (b, e) in light[..map.bands()].iter_mut().enumerate() {
            *e = 0.5 + b as f32 / 40.0;
        }
        let lit = Lit::at(
            Vec3::new(0.3, -2.0, 0.5),
            Vec3::new(0.0, 0.0, -1.0),
            None,
            0.8,
            &Shading::default(),
            false,
        );
        (map, light, lit)
    }

    #[test]
    fn the_fused_table_layer_is_lookup_light_and_add_bit_for_bit() {
        // Over a stack already holding layers, both compositions, lit and unlit, at values that hit entries, fall
        // between them and clamp: one pass equals the three passes it fuses, in every band's bits.
        let (map, light, lit) = fused_pass_setup();
        let km = KmTable::build(&map, |v| v, 64, 0.7).unwrap();
        let bands = km.bands;
        for composition in [KmComposition::Exact, KmComposition::Paper] {
            for lit in [None, Some(&lit)] {
                let (mut fused, mut passes) = (Stack::<32>::clear(composition), Stack::<32>::clear(composition));
                for v in [0.3f32, 0.0, 1.0, 0.55, 0.4, -2.0, 7.0, 0.123_456, f32::NAN] {
                    fused.add_table_layer(&km, v, lit.map(|l| (l, &light)));
                    let (mut r_l, mut t_l) = ([0f32; 32], [0f32; 32]);
                    km.lookup(v, &mut r_l[..bands], &mut t_l[..bands]);
                    if let Some(lit) = lit {
                        for b in 0..bands {
                            r_l[b] = lit_reflectance(lit, r_l[b], t_l[b], light[b], 1.0);
                        }
                    }
                    passes.add_layer(0, bands, &r_l, &t_l);
                    for (x, y) in [(&fused.r, &passes.r), (&fused.rb, &passes.rb), (&fused.t, &passes.t)] {
                        assert_eq!(x.map(f32::to_bits), y.map(f32::to_bits), "{composition:?} {v}");
                    }
                }
                assert!(
                    fused.t[0] < 1.0 && fused.r.iter().any(|&r| r > 0.0),
                    "the layers did something"
                );
            }
        }
    }

    /// The unfused passes after a segment's look-up (`[rf_l, rb_l, t_l]`): each side lit by `lit` where given,
    /// then the composition, over bands `0..bands`.
    fn add_lit_segment(stack: &mut Stack<32>, lit: Option<(&Lit, &[f32; 32])>, bands: usize, seg: [[f32; 32]; 3]) {
        let [mut rf_l, mut rb_l, t_l] = seg;
        if let Some((lit, light)) = lit {
            for b in 0..bands {
                rf_l[b] = lit_reflectance(lit, rf_l[b], t_l[b], light[b], 1.0);
                rb_l[b] = lit_reflectance(lit, rb_l[b], t_l[b], light[b], 1.0);
            }
        }
        stack.add_segment(0, bands, &rf_l, &rb_l, &t_l);
    }

    fn assert_same_bits(a: &Stack<32>, b: &Stack<32>, case: &str) {
        for (x, y) in [(&a.r, &b.r), (&a.rb, &b.rb), (&a.t, &b.t)] {
            assert_eq!(x.map(f32::to_bits), y.map(f32::to_bits), "{case}");
        }
    }

    #[test]
    fn the_fused_table_segment_is_lookup_light_and_add_bit_for_bit() {
        // As above for pre-integrated segments: one pass over the padded bands equals look-up, lighting of both
        // sides and composition, in every band's bits, the padding band included (it stays clear).
        let (map, light, lit) = fused_pass_setup();
        let table = KmSegmentTable::build(&map, |v| v, 48, 0.7).unwrap();
        let bands = table.bands;
        assert_eq!((bands, table.stride), (31, 32));
        let ends = [
            (0.3f32, 0.31f32),
            (0.0, 1.0),
            (1.0, 0.0),
            (0.55, 0.55),
            (0.4, 0.123_456),
            (-2.0, 7.0),
            (f32::NAN, 0.5),
            (0.9, f32::NAN),
        ];
        for composition in [KmComposition::Exact, KmComposition::Paper] {
            for lit in [None, Some(&lit)] {
                let (mut fused, mut passes) = (Stack::<32>::clear(composition), Stack::<32>::clear(composition));
                for (front, back) in ends {
                    fused.add_table_segment(&table, front, back, lit.map(|l| (l, &light)));
                    let (mut rf_l, mut rb_l, mut t_l) = ([0f32; 32], [0f32; 32], [0f32; 32]);
                    table.lookup_into(front, back, &mut rf_l[..bands], &mut rb_l[..bands], &mut t_l[..bands]);
                    add_lit_segment(&mut passes, lit.map(|l| (l, &light)), bands, [rf_l, rb_l, t_l]);
                    assert_same_bits(&fused, &passes, &format!("{composition:?} {front} {back}"));
                }
                assert_eq!(
                    (fused.r[31], fused.rb[31], fused.t[31]),
                    (0.0, 0.0, 1.0),
                    "padding stays clear"
                );
                assert!(
                    fused.t[0] < 1.0 && fused.r.iter().any(|&r| r > 0.0),
                    "the segments did something"
                );
                // Only the exact composition keeps a back reflectance of its own.
                assert_eq!(fused.rb == fused.r, composition == KmComposition::Paper);
            }
        }
    }

    #[test]
    fn a_clear_layer_inverts_to_exactly_one_behind_every_back_reflectance() {
        // What skipping a clear layer rests on: `(1 - Rb) + Rb (1 - 0)` is exactly 1 for every f32 Rb in [0, 1]
        // (from 0.5 up 1 - Rb is exact, by Sterbenz's lemma; below, it rounds by at most 2^-25, which the sum
        // rounds away), so its inverse is 1 and the composition gives R, Rb and T back unchanged. Every one of
        // them: 1.07 G values.
        let wrong = (0..=1.0f32.to_bits())
            .filter(|&bits| layer_inverse(f32::from_bits(bits), 0.0, 0.5, 1.0) != 1.0)
            .count();
        assert_eq!(wrong, 0);
    }

    #[test]
    fn clear_layers_and_segments_are_skipped_as_the_composition_would_leave_them() {
        // The fused passes skip a look-up whose table entries are all exactly clear (R = 0, T = 1): over stacks
        // holding anything, that must be what composing the clear layer or segment gives, bit for bit (it is,
        // because `(1 - Rb) + Rb` is exactly 1 for every f32 Rb in [0, 1] and T never exceeds 1). Random stacks
        // from layers and segments of air, red, blue and their mixtures; both compositions, lit and unlit.
        let grid = WavelengthGrid::paper();
        let (air, red, blue) = (
            by_name("air").unwrap(),
            by_name("cc-red").unwrap(),
            by_name("cc-blue").unwrap(),
        );
        let map = MaterialMap::from_materials(&grid, &[(0.0, &air), (0.3, &air), (0.6, &red), (1.0, &blue)]).unwrap();
        let (_, light, lit) = fused_pass_setup();
        let km = KmTable::build(&map, |v| v, 64, 0.7).unwrap();
        let segments = KmSegmentTable::build(&map, |v| v, 48, 0.7).unwrap();
        let bands = km.bands;
        let mut rng = crate::test_rng::XorShift(0x9e37_79b9_7f4a_7c15);
        let (mut clear_layers, mut clear_segments) = (0, 0);
        for composition in [KmComposition::Exact, KmComposition::Paper] {
            for lit in [None, Some(&lit)] {
                let (mut fused, mut passes) = (Stack::<32>::clear(composition), Stack::<32>::clear(composition));
                for step in 0..400 {
                    // Values in the air below 0.3 a third of the time (clear), else anywhere.
                    let mut value = || {
                        let x = rng.next_f32();
                        if step % 3 == 0 {
                            x * 0.28
                        } else {
                            x
                        }
                    };
                    let (front, back) = (value(), value());
                    let (mut rf_l, mut rb_l, mut t_l) = ([0f32; 32], [0f32; 32], [0f32; 32]);
                    if step % 2 == 0 {
                        clear_layers += usize::from(km.rows(front, 32).3);
                        fused.add_table_layer(&km, front, lit.map(|l| (l, &light)));
                        km.lookup(front, &mut rf_l[..bands], &mut t_l[..bands]);
                        rb_l = rf_l;
                    } else {
                        clear_segments += usize::from(segments.corners(front, back).clear);
                        fused.add_table_segment(&segments, front, back, lit.map(|l| (l, &light)));
                        segments.lookup_into(front, back, &mut rf_l[..bands], &mut rb_l[..bands], &mut t_l[..bands]);
                    }
                    add_lit_segment(&mut passes, lit.map(|l| (l, &light)), bands, [rf_l, rb_l, t_l]);
                    assert_same_bits(&fused, &passes, &format!("{composition:?} step {step}"));
                    assert!(fused.t.iter().all(|&t| (0.0..=1.0).contains(&t)), "T within [0, 1]");
                    if fused.is_opaque(0, bands) {
                        (fused, passes) = (Stack::<32>::clear(composition), Stack::<32>::clear(composition));
                    }
                }
            }
        }
        assert!(
            clear_layers > 50 && clear_segments > 20,
            "{clear_layers} clear layers, {clear_segments} clear segments"
        );
    }
}
