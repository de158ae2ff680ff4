//! Spectral compositing with the Kubelka-Munk two-flux model (the paper's second mode): every segment is a layer
//! with the R and T of its material mixture for the step length, layers are composed front to back (eq. 1) in all
//! bands at once, and the stack is put over the opaque background (eq. 4).

use super::scene::{Scene, SpectralTables};
use super::shading::shading_factor;
use super::KM_MIN_TRANSMITTANCE;
use crate::camera::Ray;
use crate::color::Rgb;
use crate::volume::intersect_box;

/// Reflectance and transmittance of the layers composed so far, per band.
#[derive(Clone, Copy)]
pub(super) struct Stack<const N: usize> {
    pub r: [f32; N],
    pub t: [f32; N],
}

impl<const N: usize> Stack<N> {
    pub fn clear() -> Self {
        Self {
            r: [0.0; N],
            t: [1.0; N],
        }
    }

    /// Puts a layer (r_l, t_l) under the stack for bands `lo..hi` (eq. 1, with 1 - R1 R2 from complements).
    #[inline]
    pub fn add_layer(&mut self, lo: usize, hi: usize, r_l: &[f32], t_l: &[f32]) {
        for b in lo..hi {
            let (r1, t1, r2, t2) = (self.r[b], self.t[b], r_l[b], t_l[b]);
            let den = ((1.0 - r1) + r1 * (1.0 - r2)).max(f32::MIN_POSITIVE);
            self.r[b] = (r1 + t1 * t1 * r2 / den).min(1.0);
            self.t[b] = t1 * t2 / den;
        }
    }

    /// True when no band lets enough light through for deeper layers to matter.
    #[inline]
    pub fn is_opaque(&self, lo: usize, hi: usize) -> bool {
        self.t[lo..hi].iter().all(|&t| t < KM_MIN_TRANSMITTANCE)
    }

    /// Reflectance of the stack over an opaque background of reflectance `r_b` (eq. 4) for band `b`.
    #[inline]
    pub fn over_background(&self, b: usize, r_b: f32) -> f32 {
        let (r, t) = (self.r[b], self.t[b]);
        let den = ((1.0 - r) + r * (1.0 - r_b)).max(f32::MIN_POSITIVE);
        (r + t * t * r_b / den).clamp(0.0, 1.0)
    }
}

pub(super) fn trace<const N: usize>(scene: &Scene, tables: &SpectralTables, ray: Ray) -> Rgb {
    let volume = &scene.volume;
    let bands = tables.km.bands;
    let mut stack = Stack::<N>::clear();
    if let Some((t0, t1)) = intersect_box(&ray, volume.bounds()) {
        let dt = scene.step_mm;
        let segments = scene.layers(t0, t1);
        let a = volume.world_to_texture(ray.origin);
        let b = volume.world_to_texture(ray.origin + ray.dir) - a;
        let (mut r_l, mut t_l) = ([0f32; N], [0f32; N]);
        let mut i = 0u32;
        while i < segments {
            let t_mid = t0 + (i as f32 + 0.5) * dt;
            let p = a + b * t_mid;
            if let Some(brick) = scene.empty_space.empty_brick_at(p) {
                // Jump to the first segment whose midpoint lies beyond the brick.
                let exit = scene.empty_space.brick_exit(brick, a, b);
                let next = (((exit - t0) / dt - 0.5).ceil().max(0.0) as u32).min(segments);
                if next > i {
                    i = next;
                    continue;
                }
            }
            let v = volume.sample(p);
            tables.km.lookup(v, &mut r_l[..bands], &mut t_l[..bands]);
            if let Some(sh) = scene.shading {
                let f = shading_factor(scene.gradient(p), ray.dir, volume.min_spacing(), sh);
                r_l[..bands].iter_mut().for_each(|r| *r *= f);
            }
            stack.add_layer(0, bands, &r_l, &t_l);
            if stack.is_opaque(0, bands) {
                break;
            }
            i += 1;
        }
    }
    let mut r_b = [0f32; N];
    match scene.background_plane.hit(ray.origin, ray.dir) {
        Some((u, v)) => tables.background.sample_into(u, v, &mut r_b[..bands]),
        None => r_b[..bands].copy_from_slice(&tables.background.mean),
    }
    tables.to_rgb((0..bands).map(|b| stack.over_background(b, r_b[b])))
}
