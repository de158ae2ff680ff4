//! Classic RGBA compositing with a pre-integrated transfer function and diffuse shading.

use glam::Vec3;

use super::empty_space::RaySkipper;
use super::field::Field;
use super::scene::{RgbaTables, Scene};
use super::segments::{first_segment_after, Segments};
use super::shading::Lit;
use super::surface::{first_crossing, march_shadow, Occlusion, RenderStyle, MAX_SURFACE_HITS, SHADOW_OPAQUE};
use super::RGBA_OPAQUE_ALPHA;
use crate::camera::Ray;
use crate::color::Rgb;
use crate::volume::intersect_box;

pub(super) fn trace(scene: &Scene, tables: &RgbaTables, ray: Ray) -> Rgb {
    match scene.style {
        RenderStyle::Volume => with_field!(scene, field => trace_in(scene, tables, ray, field)),
        RenderStyle::Isosurface | RenderStyle::Mixed => {
            with_field!(scene, field => trace_surfaces_in(scene, tables, ray, field))
        }
    }
}

/// The lit colour of a sample (premultiplied `colour`, opacity `alpha`) under `lit`, whose light reaches it with
/// fraction `shadow`: `f_c c + spec_c alpha` per channel (`render::shading`).
#[inline(always)]
fn lit_colour(scene: &Scene, lit: &Lit, colour: Vec3, alpha: f32, shadow: f32) -> Vec3 {
    let e = scene.shading.map_or([1.0; 3], |s| s.light_colour);
    Vec3::new(
        lit.factor(e[0], shadow) * colour.x + lit.highlight(e[0], shadow) * alpha,
        lit.factor(e[1], shadow) * colour.y + lit.highlight(e[1], shadow) * alpha,
        lit.factor(e[2], shadow) * colour.z + lit.highlight(e[2], shadow) * alpha,
    )
}

/// The lighting of a volume sample at texture point `p` (unlit without shading), read through a ray's `cache`.
#[inline(always)]
fn volume_lit<F: Field>(scene: &Scene, field: &F, p: Vec3, dir: Vec3, cache: &mut F::Cache) -> Lit {
    match &scene.shading {
        Some(sh) => Lit::at(
            field.gradient_cached(p, cache),
            dir,
            scene.light_dir,
            scene.volume.min_spacing(),
            sh,
            false,
        ),
        None => Lit::UNLIT,
    }
}

fn trace_in<F: Field>(scene: &Scene, tables: &RgbaTables, ray: Ray, field: F) -> Rgb {
    let volume = &scene.volume;
    let mut colour = Vec3::ZERO;
    let mut alpha = 0.0f32;
    if let Some((t0, t1)) = intersect_box(&ray, volume.bounds()) {
        let dt = scene.step_mm;
        let segments = scene.segments(t0, t1);
        let last_len = scene.last_segment_mm(t0, t1, segments);
        // The ray in texture space is affine in t: p(t) = a + b t.
        let a = volume.world_to_texture(ray.origin);
        let b = volume.world_to_texture(ray.origin + ray.dir) - a;
        let table = &tables.preintegration;
        let lit_at = scene.shade_at_fraction();
        let mut i = 0u32;
        let mut cache = F::Cache::default();
        let mut s_front = field.value_cached(a + b * t0, &mut cache);
        let mut skipper = RaySkipper::new(&scene.empty_space, a, b);
        while i < segments {
            let t_front = t0 + i as f32 * dt;
            if let Some(exit) = skipper.empty_until(t_front) {
                let next = first_segment_after(exit, t0, dt, segments);
                if next > i {
                    i = next;
                    s_front = field.value_cached(a + b * (t0 + i as f32 * dt), &mut cache);
                    continue;
                }
            }
            let len = if i + 1 == segments { last_len } else { dt };
            let s_back = field.value_cached(a + b * (t_front + len), &mut cache);
            let mut seg = table.lookup(s_front, s_back);
            if len != dt {
                partial_segment(&mut seg, len / dt);
            }
            if seg[3] > 0.0 || seg[0] > 0.0 || seg[1] > 0.0 || seg[2] > 0.0 {
                let lit = volume_lit(scene, &field, a + b * (t_front + lit_at * len), ray.dir, &mut cache);
                let weight = 1.0 - alpha;
                colour += weight * lit_colour(scene, &lit, Vec3::new(seg[0], seg[1], seg[2]), seg[3], 1.0);
                alpha += weight * seg[3];
                if alpha >= RGBA_OPAQUE_ALPHA {
                    break;
                }
            }
            s_front = s_back;
            i += 1;
        }
    }
    background_behind(scene, tables, ray, colour, alpha)
}

/// The isosurface and mixed styles (`render::surface`): segments as in [`trace_in`], each searched for the first
/// crossing of a surface; in `mixed` the volume is composited up to each crossing and after it.
fn trace_surfaces_in(scene: &Scene, tables: &RgbaTables, ray: Ray, field: impl Field) -> Rgb {
    let volume = &scene.volume;
    let surfaces = &*scene.surfaces;
    let mixed = scene.style == RenderStyle::Mixed;
    let mut colour = Vec3::ZERO;
    let mut alpha = 0.0f32;
    'march: {
        let Some((t0, t1)) = intersect_box(&ray, volume.bounds()) else {
            break 'march;
        };
        let dt = scene.step_mm;
        let a = volume.world_to_texture(ray.origin);
        let b = volume.world_to_texture(ray.origin + ray.dir) - a;
        let table = &tables.preintegration;
        let mut hits = 0u32;
        let lit_at = scene.shade_at_fraction();
        let mut cache = Default::default();
        for seg in Segments::new(scene, field, (a, b), (t0, t1), dt) {
            let (t_front, s_front, s_back) = (seg.t_front, seg.s_front, seg.s_back);
            let t_back = t_front + seg.len;
            // The piece of the segment not yet composited: from (t_lo, s_lo) to the next crossing or the back end.
            let (mut t_lo, mut s_lo) = (t_front, s_front);
            loop {
                let crossing = if hits < MAX_SURFACE_HITS {
                    first_crossing(&field, a, b, &surfaces.values, (t_lo, s_lo), (t_back, s_back))
                } else {
                    None
                };
                let (t_hi, s_hi) = match crossing {
                    Some((t, k)) => (t, surfaces.values[k]),
                    None => (t_back, s_back),
                };
                if mixed && t_hi > t_lo {
                    let mut seg = table.lookup(s_lo, s_hi);
                    let piece = t_hi - t_lo;
                    if piece != dt {
                        partial_segment(&mut seg, piece / dt);
                    }
                    if seg[3] > 0.0 || seg[0] > 0.0 || seg[1] > 0.0 || seg[2] > 0.0 {
                        let lit = volume_lit(scene, &field, a + b * (t_lo + lit_at * piece), ray.dir, &mut cache);
                        let weight = 1.0 - alpha;
                        colour += weight * lit_colour(scene, &lit, Vec3::new(seg[0], seg[1], seg[2]), seg[3], 1.0);
                        alpha += weight * seg[3];
                        if alpha >= RGBA_OPAQUE_ALPHA {
                            break 'march;
                        }
                    }
                }
                let Some((t_hit, k)) = crossing else {
                    break;
                };
                hits += 1;
                let p = a + b * t_hit;
                let surface_alpha = surfaces.opacity[k];
                let c = Vec3::from_array(surfaces.colour[k]) * surface_alpha;
                let lit = match &scene.shading {
                    Some(sh) => Lit::at(
                        field.gradient(p),
                        ray.dir,
                        scene.light_dir,
                        volume.min_spacing(),
                        sh,
                        true,
                    ),
                    None => Lit::UNLIT,
                };
                let shadow = match &scene.shading {
                    Some(sh) if sh.shadows => {
                        let l = scene.light_dir.unwrap_or(-ray.dir);
                        let mut light = ShadowRgba { tables, passed: 1.0 };
                        march_shadow(
                            scene,
                            &field,
                            surfaces,
                            mixed,
                            ray.origin + ray.dir * t_hit,
                            l,
                            &mut light,
                        );
                        light.passed
                    }
                    _ => 1.0,
                };
                let weight = 1.0 - alpha;
                colour += weight * lit_colour(scene, &lit, c, surface_alpha, shadow);
                alpha += weight * surface_alpha;
                if alpha >= RGBA_OPAQUE_ALPHA {
                    break 'march;
                }
                (t_lo, s_lo) = (t_hit, surfaces.values[k]);
            }
        }
    }
    background_behind(scene, tables, ray, colour, alpha)
}

/// A shadow ray's light in RGBA mode: one fraction for all channels (opacity is one number).
struct ShadowRgba<'a> {
    tables: &'a RgbaTables,
    passed: f32,
}

impl Occlusion for ShadowRgba<'_> {
    #[inline]
    fn volume(&mut self, s_front: f32, s_back: f32, fraction: f32) {
        let mut seg = self.tables.preintegration.lookup(s_front, s_back);
        if fraction != 1.0 {
            partial_segment(&mut seg, fraction);
        }
        self.passed *= 1.0 - seg[3].clamp(0.0, 1.0);
    }
    #[inline]
    fn surface(&mut self, opacity: f32) {
        self.passed *= 1.0 - opacity;
    }
    #[inline]
    fn is_dark(&self) -> bool {
        self.passed <= SHADOW_OPAQUE
    }
}

/// A ray's composited `colour` and `alpha` over the background it sees.
#[inline]
pub(super) fn background_behind(scene: &Scene, tables: &RgbaTables, ray: Ray, colour: Vec3, alpha: f32) -> Rgb {
    let background = match scene.background_plane.hit(ray.origin, ray.dir) {
        Some((u, v)) => tables.background.sample(u, v),
        None => tables.background.mean(),
    };
    let rest = (1.0 - alpha).max(0.0) as f64;
    Rgb::new(colour.x as f64, colour.y as f64, colour.z as f64) + background * rest
}

/// A pre-integrated segment cut to `fraction` of a step: opacity corrected for the length,
/// `1 - (1 - alpha)^fraction`, and the associated colour scaled with it (exact for a segment of constant colour and
/// extinction; a clear segment stays clear).
#[inline]
pub(super) fn partial_segment(seg: &mut [f32; 4], fraction: f32) {
    let alpha = seg[3];
    let corrected = if alpha >= 1.0 {
        1.0
    } else {
        -((fraction * (-alpha).ln_1p()).exp_m1())
    };
    let scale = if alpha > 1e-6 { corrected / alpha } else { fraction };
    for c in &mut seg[..3] {
        *c *= scale;
    }
    seg[3] = corrected;
}
