//! Classic RGBA compositing with a pre-integrated transfer function and diffuse shading.

use glam::Vec3;

use super::empty_space::RaySkipper;
use super::field::Field;
use super::scene::{RgbaTables, Scene};
use super::shading::shading_factor;
use super::RGBA_OPAQUE_ALPHA;
use crate::camera::Ray;
use crate::color::Rgb;
use crate::volume::intersect_box;

pub(super) fn trace(scene: &Scene, tables: &RgbaTables, ray: Ray) -> Rgb {
    with_field!(scene, field => trace_in(scene, tables, ray, field))
}

fn trace_in(scene: &Scene, tables: &RgbaTables, ray: Ray, field: impl Field) -> Rgb {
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
        let mut i = 0u32;
        let mut s_front = field.value(a + b * t0);
        let mut skipper = RaySkipper::new(&scene.empty_space, a, b);
        while i < segments {
            let t_front = t0 + i as f32 * dt;
            if let Some(exit) = skipper.empty_until(t_front) {
                // Jump to the first segment whose back end leaves the brick.
                let next = (((exit - t0) / dt).floor().max(0.0) as u32).min(segments);
                if next > i {
                    i = next;
                    s_front = field.value(a + b * (t0 + i as f32 * dt));
                    continue;
                }
            }
            let len = if i + 1 == segments { last_len } else { dt };
            let s_back = field.value(a + b * (t_front + len));
            let mut seg = table.lookup(s_front, s_back);
            if len != dt {
                partial_segment(&mut seg, len / dt);
            }
            if seg[3] > 0.0 || seg[0] > 0.0 || seg[1] > 0.0 || seg[2] > 0.0 {
                let f = match scene.shading {
                    Some(sh) => {
                        let g = field.gradient(a + b * (t_front + 0.5 * len));
                        shading_factor(g, ray.dir, volume.min_spacing(), sh)
                    }
                    None => 1.0,
                };
                let weight = 1.0 - alpha;
                colour += weight * f * Vec3::new(seg[0], seg[1], seg[2]);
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
