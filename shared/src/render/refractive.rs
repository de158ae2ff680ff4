//! Spectral Kubelka-Munk compositing with refraction and dispersion (the paper's third mode).
//!
//! All bands march together as one bundle while they share a path. Where the index of refraction changes between
//! two samples, the ray refracts (eq. 8) or is totally reflected (eq. 9) about the gradient; if the bands would
//! leave the interface in different directions (dispersion), the bundle becomes a [`Packet`]: every band follows its
//! own path from there on (its own direction, reflections and background point), but the bands share the volume
//! samples of their middle band while each band's own sample point lies within the scene's share radius
//! ([`Scene::share_radius_mm`], the user's `dispersion_tolerance` in voxels) of the middle band's. A packet whose
//! bands spread further is halved, down to single bands. A radius of zero is the exact model (only bands on
//! identical points share samples); a positive radius bounds the distance between any band's true sample point
//! and the point where it was sampled, and buys a cost close to one path until the bands spread. A
//! non-dispersive scene therefore never pays for per-band paths, and a scene whose index is the same everywhere
//! never refracts. Total internal reflections are capped per path (`max_reflections`); beyond the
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

/// One straight piece of a light path, and how many total internal reflections led to it. Positions are
/// `origin + dir * (along * step)`, computed afresh rather than accumulated, so that skipping k steps lands exactly
/// where k single steps would.
#[derive(Clone, Copy)]
struct Leg {
    origin: Vec3,
    dir: Vec3,
    along: u32,
    reflections: u32,
}

impl Leg {
    /// Position `fraction` of a step past the current step's start, `skip` steps ahead.
    #[inline]
    fn at(&self, step_mm: f32, skip: u32, fraction: f32) -> Vec3 {
        self.origin + self.dir * (((self.along + skip) as f32 + fraction) * step_mm)
    }

    /// Turns the leg at an interface; returns true when it was totally reflected (and so stays in its medium).
    /// Past the reflection cap a would-be reflection lets the ray go straight on into the new medium.
    fn bend(&mut self, interaction: Interaction, scene: &Scene) -> bool {
        let (new_dir, reflected) = match interaction {
            Interaction::Refracted(d) => (d, false),
            Interaction::TotalInternalReflection(d) if self.reflections < scene.max_reflections => {
                self.reflections += 1;
                (d, true)
            }
            _ => return false,
        };
        // The new straight piece starts where the bend happens.
        self.origin = self.at(scene.step_mm, 0, 0.0);
        self.along = 0;
        self.dir = new_dir;
        reflected
    }

    /// Steps to skip when the sample at texture coordinate `p` lies in an empty brick (clear air): up to the first
    /// whose midpoint leaves the brick, at most what is left of `max_steps` after `steps`; 0 outside empty bricks.
    fn empty_skip(&self, scene: &Scene, p: Vec3, steps: u32) -> u32 {
        let Some(brick) = scene.empty_space.empty_brick_at(p) else {
            return 0;
        };
        let volume = &scene.volume;
        let start = self.at(scene.step_mm, 0, 0.0);
        let a = volume.world_to_texture(start);
        let exit = scene
            .empty_space
            .brick_exit(brick, a, volume.world_to_texture(start + self.dir) - a);
        ((exit / scene.step_mm - 0.5).ceil().max(0.0) as u32).min(scene.max_steps - steps)
    }
}

#[derive(Clone, Copy)]
struct Path<const N: usize> {
    leg: Leg,
    n_prev: [f32; N],
    steps: u32,
    stack: Stack<N>,
}

pub(super) fn trace<const N: usize>(scene: &Scene, tables: &RefractiveTables, ray: Ray) -> Rgb {
    let bands = tables.spectral.km.bands;
    let mut out = [0f32; N];
    match intersect_box(&ray, scene.volume.bounds()) {
        Some((t0, _)) => {
            let path = Path {
                leg: Leg {
                    origin: ray.origin + ray.dir * t0,
                    dir: ray.dir,
                    along: 0,
                    reflections: 0,
                },
                n_prev: [1.0; N],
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
        let p = volume.world_to_texture(path.leg.at(dt, 0, 0.5));
        if !inside_unit_cube(p) {
            break;
        }
        // Empty bricks are clear air: skip them, unless this sample is where the ray leaves a denser medium.
        if in_air(&path.n_prev[lo..hi]) {
            let skip = path.leg.empty_skip(scene, p, path.steps);
            if skip > 0 {
                path.leg.along += skip;
                path.steps += skip;
                continue;
            }
        }
        let v = volume.sample(p);
        tables.ior.lookup_ior_bands(v, lo..hi, &mut n_cur);
        if (lo..hi).any(|b| (n_cur[b] - path.n_prev[b]).abs() > SAME_INDEX) {
            let gradient = scene.gradient(p);
            // Refract every band of the bundle; if they disagree, split.
            let dir = path.leg.dir;
            let first = refract(dir, gradient, path.n_prev[lo], n_cur[lo]);
            let shared = (lo + 1..hi).all(|b| same(first, refract(dir, gradient, path.n_prev[b], n_cur[b])));
            if !shared {
                // The packet takes this sample again, now band by band.
                march_packet(scene, tables, Packet::from_path(&path), lo, hi, out);
                return;
            }
            if path.leg.bend(first, scene) {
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
    background(
        scene,
        tables,
        &path.stack,
        path.leg.at(dt, 0, 0.0),
        path.leg.dir,
        lo,
        hi,
        out,
    );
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
        let f = shading_factor(scene.gradient(p), path.leg.dir, scene.volume.min_spacing(), sh);
        r_l[lo..hi].iter_mut().for_each(|r| *r *= f);
    }
    path.stack.add_layer(lo, hi, r_l, t_l);
    path.leg.along += 1;
    path.steps += 1;
}

/// Bands that have dispersed: each keeps its own leg; the packet samples the volume at its middle band's point
/// (see the module comment).
#[derive(Clone, Copy)]
struct Packet<const N: usize> {
    legs: [Leg; N],
    n_prev: [f32; N],
    /// Samples taken or skipped, the same for every band of the packet.
    steps: u32,
    stack: Stack<N>,
}

impl<const N: usize> Packet<N> {
    fn from_path(path: &Path<N>) -> Self {
        Packet {
            legs: [path.leg; N],
            n_prev: path.n_prev,
            steps: path.steps,
            stack: path.stack,
        }
    }

    /// True when every band's point `skip` steps ahead lies within the share radius of the leader's.
    fn shares_samples(&self, lo: usize, hi: usize, leader: usize, skip: u32, scene: &Scene) -> bool {
        let at = |b: usize| self.legs[b].at(scene.step_mm, skip, 0.5);
        let centre = at(leader);
        let r2 = scene.share_radius_mm * scene.share_radius_mm;
        (lo..hi).all(|b| at(b).distance_squared(centre) <= r2)
    }
}

/// Marches the packet of bands `lo..hi` (see the module comment), writing their final reflectance into `out`.
#[allow(clippy::needless_range_loop)] // bands index several parallel arrays
fn march_packet<const N: usize>(
    scene: &Scene,
    tables: &RefractiveTables,
    mut pk: Packet<N>,
    lo: usize,
    hi: usize,
    out: &mut [f32; N],
) {
    let volume = &scene.volume;
    let dt = scene.step_mm;
    let leader = (lo + hi - 1) / 2;
    let (mut r_l, mut t_l, mut n_cur) = ([0f32; N], [0f32; N], [0f32; N]);
    while pk.steps < scene.max_steps {
        if hi - lo > 1 && !pk.shares_samples(lo, hi, leader, 0, scene) {
            let mid = lo + (hi - lo) / 2;
            march_packet(scene, tables, pk, lo, mid, out);
            march_packet(scene, tables, pk, mid, hi, out);
            return;
        }
        let p = volume.world_to_texture(pk.legs[leader].at(dt, 0, 0.5));
        if !inside_unit_cube(p) {
            break;
        }
        // Empty bricks are clear air: skip them, unless a band is leaving a denser medium here. A packet skips only
        // as far as its bands still share samples, so that no band jumps over what it should have seen.
        if in_air(&pk.n_prev[lo..hi]) {
            let skip = pk.legs[leader].empty_skip(scene, p, pk.steps);
            if skip > 0 && (hi - lo == 1 || pk.shares_samples(lo, hi, leader, skip, scene)) {
                pk.legs[lo..hi].iter_mut().for_each(|leg| leg.along += skip);
                pk.steps += skip;
                continue;
            }
        }
        let v = volume.sample(p);
        tables.ior.lookup_ior_bands(v, lo..hi, &mut n_cur);
        let gradient = if (lo..hi).any(|b| (n_cur[b] - pk.n_prev[b]).abs() > SAME_INDEX) || scene.shading.is_some() {
            scene.gradient(p)
        } else {
            Vec3::ZERO
        };
        // The layer of value v in every band; each band adds it (shaded for its own direction) unless reflected.
        tables.spectral.km.lookup_bands(v, lo..hi, &mut r_l, &mut t_l);
        for b in lo..hi {
            let leg = &mut pk.legs[b];
            if (n_cur[b] - pk.n_prev[b]).abs() > SAME_INDEX
                && leg.bend(refract(leg.dir, gradient, pk.n_prev[b], n_cur[b]), scene)
            {
                // Totally reflected: this band stays in its medium and never enters the sampled one.
                continue;
            }
            pk.n_prev[b] = n_cur[b];
            if let Some(sh) = scene.shading {
                r_l[b] *= shading_factor(gradient, leg.dir, volume.min_spacing(), sh);
            }
            pk.stack.add_layer(b, b + 1, &r_l, &t_l);
            leg.along += 1;
        }
        pk.steps += 1;
        if pk.stack.is_opaque(lo, hi) {
            out[lo..hi].copy_from_slice(&pk.stack.r[lo..hi]);
            return;
        }
    }
    for b in lo..hi {
        let leg = &pk.legs[b];
        background(scene, tables, &pk.stack, leg.at(dt, 0, 0.0), leg.dir, b, b + 1, out);
    }
}

/// True when every index is that of air (where empty bricks may be skipped).
fn in_air(n: &[f32]) -> bool {
    n.iter().all(|&n| (n - 1.0).abs() <= SAME_INDEX)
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
