//! Spectral Kubelka-Munk compositing with refraction and dispersion (the paper's third mode).
//!
//! All bands march together as one bundle while they share a path. Where the index of refraction changes between
//! two samples, the ray refracts (eq. 8) or is totally reflected (eq. 9) about the gradient; if the bands would
//! leave the interface in different directions (dispersion), the bundle splits and every band follows its own path
//! from there on. A non-dispersive scene therefore never pays for per-band paths, and a scene whose index is the
//! same everywhere never refracts. Total internal reflections are capped per path (`max_reflections`); beyond the
//! cap a would-be reflection lets the ray continue straight. Outside the volume is air (n = 1).

use glam::Vec3;

use super::scene::{RefractiveTables, Scene};
use super::shading::shading_factor;
use super::spectral::Stack;
use crate::camera::Ray;
use crate::color::Rgb;
use crate::optics::refraction::{refract, Interaction};
use crate::volume::intersect_box;

/// Two indices closer than this are the same medium.
const SAME_INDEX: f32 = 1e-6;
/// Directions closer than this (component-wise) are one path.
const SAME_DIRECTION: f32 = 1e-6;

#[derive(Clone, Copy)]
struct Path<const N: usize> {
    /// Start of the current straight piece of the path; positions are `origin + dir * (along * step)`, computed
    /// afresh rather than accumulated, so that skipping k steps lands exactly where k single steps would.
    origin: Vec3,
    dir: Vec3,
    along: u32,
    n_prev: [f32; N],
    reflections: u32,
    steps: u32,
    stack: Stack<N>,
}

pub(super) fn trace<const N: usize>(scene: &Scene, tables: &RefractiveTables, ray: Ray) -> Rgb {
    let bands = tables.spectral.km.bands;
    let mut out = [0f32; N];
    match intersect_box(&ray, scene.volume.bounds()) {
        Some((t0, _)) => {
            let path = Path {
                origin: ray.origin + ray.dir * t0,
                dir: ray.dir,
                along: 0,
                n_prev: [1.0; N],
                reflections: 0,
                steps: 0,
                stack: Stack::clear(),
            };
            march(scene, tables, path, 0, bands, &mut out);
        }
        None => background(
            scene,
            tables,
            &Stack::<N>::clear(),
            ray.origin,
            ray.dir,
            0,
            bands,
            &mut out,
        ),
    }
    tables.spectral.to_rgb(out[..bands].iter().copied())
}

/// Marches `path` for bands `lo..hi`, writing their final reflectance into `out`.
#[allow(clippy::needless_range_loop)] // bands index several parallel arrays
fn march<const N: usize>(
    scene: &Scene,
    tables: &RefractiveTables,
    mut path: Path<N>,
    lo: usize,
    hi: usize,
    out: &mut [f32; N],
) {
    let volume = &scene.volume;
    let dt = scene.step_mm;
    let (mut r_l, mut t_l, mut n_cur) = ([0f32; N], [0f32; N], [0f32; N]);
    while path.steps < scene.max_steps {
        let p = volume.world_to_texture(path.at(dt, 0.5));
        if !inside_unit_cube(p) {
            break;
        }
        // Empty bricks are clear air: skip them, unless this sample is where the ray leaves a denser medium.
        if path.n_prev[lo..hi].iter().all(|&n| (n - 1.0).abs() <= SAME_INDEX) {
            if let Some(brick) = scene.empty_space.empty_brick_at(p) {
                let a = volume.world_to_texture(path.at(dt, 0.0));
                let exit =
                    scene
                        .empty_space
                        .brick_exit(brick, a, volume.world_to_texture(path.at(dt, 0.0) + path.dir) - a);
                let skip = ((exit / dt - 0.5).ceil().max(0.0) as u32).min(scene.max_steps - path.steps);
                if skip > 0 {
                    path.along += skip;
                    path.steps += skip;
                    continue;
                }
            }
        }
        let v = volume.sample(p);
        tables.ior.lookup_ior_bands(v, lo..hi, &mut n_cur);
        if (lo..hi).any(|b| (n_cur[b] - path.n_prev[b]).abs() > SAME_INDEX) {
            let gradient = scene.gradient(p);
            // Refract every band of the bundle; if they disagree, split.
            let first = refract(path.dir, gradient, path.n_prev[lo], n_cur[lo]);
            let shared = (lo + 1..hi).all(|b| same(first, refract(path.dir, gradient, path.n_prev[b], n_cur[b])));
            if !shared {
                for b in lo..hi {
                    let mut single = path;
                    if bend(
                        &mut single,
                        refract(path.dir, gradient, path.n_prev[b], n_cur[b]),
                        scene,
                    ) {
                        single.steps += 1;
                    } else {
                        single.n_prev[b] = n_cur[b];
                        finish_step(scene, tables, &mut single, v, p, b, b + 1, &mut r_l, &mut t_l);
                    }
                    march(scene, tables, single, b, b + 1, out);
                }
                return;
            }
            if bend(&mut path, first, scene) {
                // Totally reflected: the ray stays in its medium and never enters the sampled one.
                path.steps += 1;
                continue;
            }
        }
        path.n_prev[lo..hi].copy_from_slice(&n_cur[lo..hi]);
        finish_step(scene, tables, &mut path, v, p, lo, hi, &mut r_l, &mut t_l);
        if path.stack.is_opaque(lo, hi) {
            out[lo..hi].copy_from_slice(&path.stack.r[lo..hi]);
            return;
        }
    }
    background(scene, tables, &path.stack, path.at(dt, 0.0), path.dir, lo, hi, out);
}

/// Adds the layer of this step (along the possibly new direction) and moves on.
#[allow(clippy::too_many_arguments)]
fn finish_step<const N: usize>(
    scene: &Scene,
    tables: &RefractiveTables,
    path: &mut Path<N>,
    v: f32,
    p: Vec3,
    lo: usize,
    hi: usize,
    r_l: &mut [f32; N],
    t_l: &mut [f32; N],
) {
    tables.spectral.km.lookup_bands(v, lo..hi, r_l, t_l);
    if let Some(sh) = scene.shading {
        let f = shading_factor(scene.gradient(p), path.dir, scene.volume.min_spacing(), sh);
        r_l[lo..hi].iter_mut().for_each(|r| *r *= f);
    }
    path.stack.add_layer(lo, hi, r_l, t_l);
    path.along += 1;
    path.steps += 1;
}

/// Turns the path at an interface; returns true when it was totally reflected (and so stays in its medium).
/// Past the reflection cap a would-be reflection lets the ray go straight on into the new medium.
fn bend<const N: usize>(path: &mut Path<N>, interaction: Interaction, scene: &Scene) -> bool {
    let (new_dir, reflected) = match interaction {
        Interaction::Refracted(d) => (d, false),
        Interaction::TotalInternalReflection(d) if path.reflections < scene.max_reflections => {
            path.reflections += 1;
            (d, true)
        }
        _ => return false,
    };
    // The new straight piece starts where the bend happens.
    path.origin = path.at(scene.step_mm, 0.0);
    path.along = 0;
    path.dir = new_dir;
    reflected
}

impl<const N: usize> Path<N> {
    /// Position `fraction` of a step past the current step's start.
    #[inline]
    fn at(&self, step_mm: f32, fraction: f32) -> Vec3 {
        self.origin + self.dir * ((self.along as f32 + fraction) * step_mm)
    }
}

fn same(a: Interaction, b: Interaction) -> bool {
    let close = |x: Vec3, y: Vec3| (x - y).abs().max_element() <= SAME_DIRECTION;
    match (a, b) {
        (Interaction::Refracted(x), Interaction::Refracted(y)) => close(x, y),
        (Interaction::TotalInternalReflection(x), Interaction::TotalInternalReflection(y)) => close(x, y),
        (Interaction::NoInterface, Interaction::NoInterface) => true,
        _ => false,
    }
}

fn inside_unit_cube(p: Vec3) -> bool {
    p.cmpge(Vec3::ZERO).all() && p.cmple(Vec3::ONE).all()
}

#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
fn background<const N: usize>(
    scene: &Scene,
    tables: &RefractiveTables,
    stack: &Stack<N>,
    position: Vec3,
    dir: Vec3,
    lo: usize,
    hi: usize,
    out: &mut [f32; N],
) {
    let bg = &tables.spectral.background;
    let hit = scene.background_plane.hit(position, dir);
    for b in lo..hi {
        let r_b = match hit {
            Some((u, v)) => bg.sample_band(u, v, b),
            None => bg.mean[b],
        };
        out[b] = stack.over_background(b, r_b);
    }
}
