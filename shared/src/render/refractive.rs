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
//! cap a would-be reflection lets the ray continue straight. Outside the volume is air (n = 1), and the volume's faces
//! are interfaces with it: a ray entering through material with an index other than 1 refracts about the face's
//! normal (the volume's gradient is no guide there, since sampling clamps at the faces), and a leg that reaches the
//! face it leaves by ends with a partial step of its true length, then refracts out about the face's normal or is
//! totally reflected back inside. Near a face a packet dissolves into single bands, so each meets its face exactly.
//!
//! **Surfaces along bent paths** (the `isosurface` and `mixed` styles, [`super::surface`]). Every step of a leg is
//! searched for crossings between its two ends, along the leg's own direction (after any bend at the step's
//! sample), and refined there as on a straight ray; `mixed` composites the volume before, between and after them as
//! pieces of their true length. Surfaces are layers, not interfaces: only the material map's index bends a path,
//! so `isosurface` still refracts through the volume it does not show. A surface is lit, as the volume is here, by
//! a headlight along its leg, and its shadow ray goes straight toward that light: it does not refract, since
//! finding the light's bent way in is caustics, which a ray caster does not model. Where a bundle disperses, its
//! bands march one by one (no packets): each finds its own crossings on its own path, with no sharing radius.

use glam::Vec3;

use super::field::{Field, SceneField};
use super::scene::{RefractiveTables, Scene, PARTIAL_SEGMENT_TOLERANCE};
use super::shading::{lit_reflectance, Lit};
use super::spectral::{partial_layer, surface_segment, Stack, StraightPiece};
use crate::camera::Ray;
use crate::color::Rgb;
use crate::optics::refraction::{refract, Interaction};
use crate::volume::intersect_box;

/// Two indices closer than this are the same medium.
pub const SAME_INDEX: f32 = 1e-6;
/// Directions closer than this (component-wise) are one path.
pub const SAME_DIRECTION: f32 = 1e-6;

/// One straight piece of a light path, and how many total internal reflections led to it. Positions are
/// `origin + dir * (along * step)`, computed afresh rather than accumulated, so that skipping k steps lands exactly
/// where k single steps would. `exit` is the distance from `origin` to the face of the volume the leg leaves by.
#[derive(Clone, Copy, Debug)]
struct Leg {
    origin: Vec3,
    dir: Vec3,
    along: u32,
    reflections: u32,
    exit: f32,
    /// Outward unit normal of that face.
    exit_normal: Vec3,
}

impl Leg {
    /// A leg from `origin` (inside the volume or on its surface) along `dir`.
    fn new(origin: Vec3, dir: Vec3, reflections: u32, bounds: (Vec3, Vec3)) -> Self {
        let (exit, exit_normal) = box_exit(origin, dir, bounds);
        Leg {
            origin,
            dir,
            along: 0,
            reflections,
            exit,
            exit_normal,
        }
    }

    /// Position `fraction` of a step past the current step's start, `skip` steps ahead.
    #[inline]
    fn at(&self, step_mm: f32, skip: u32, fraction: f32) -> Vec3 {
        self.origin + self.dir * (((self.along + skip) as f32 + fraction) * step_mm)
    }

    /// Length of the current step: a whole step, what is left before the face (the last, partial step), or 0 at
    /// the face.
    #[inline]
    fn step_len(&self, step_mm: f32) -> f32 {
        let left = self.exit - self.along as f32 * step_mm;
        if left.is_nan() || left <= 0.0 {
            0.0
        } else if left >= step_mm * (1.0 - PARTIAL_SEGMENT_TOLERANCE) {
            step_mm
        } else {
            left
        }
    }

    /// Where the leg meets its exit face.
    fn exit_point(&self) -> Vec3 {
        self.origin + self.dir * self.exit
    }

    /// Turns the leg at an interface; returns true when it was totally reflected (and so stays in its medium).
    /// Past the reflection cap a would-be reflection lets the ray go straight on into the new medium.
    fn bend(&mut self, interaction: Interaction, scene: &Scene) -> bool {
        let (new_dir, reflected) = match interaction {
            Interaction::Refracted(d) => (d, false),
            Interaction::TotalInternalReflection(d) if self.reflections < scene.max_reflections => (d, true),
            _ => return false,
        };
        // The new straight piece starts where the bend happens.
        let start = self.at(scene.step_mm, 0, 0.0);
        *self = Leg::new(
            start,
            new_dir,
            self.reflections + reflected as u32,
            scene.volume.bounds(),
        );
        reflected
    }

    /// Steps to skip when the sample at texture coordinate `p` lies in an empty brick (clear air): up to the first
    /// whose midpoint leaves the brick, no further than the last whole step before the face, and at most what is
    /// left of `max_steps` after `steps`; 0 outside empty bricks.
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
        let skip = (exit / scene.step_mm - 0.5).ceil().max(0.0) as u32;
        skip.min(self.whole_steps_left(scene.step_mm))
            .min(scene.max_steps - steps)
    }

    /// Whole steps between the current step's start and the face.
    fn whole_steps_left(&self, step_mm: f32) -> u32 {
        ((self.exit - self.along as f32 * step_mm) / step_mm).floor().max(0.0) as u32
    }
}

/// Distance from `origin` (inside the box or on it) along `dir` to where it leaves the box, and the outward normal of
/// that face. A direction with no component leaves by no face along that axis.
fn box_exit(origin: Vec3, dir: Vec3, (lo, hi): (Vec3, Vec3)) -> (f32, Vec3) {
    let mut best = (f32::INFINITY, Vec3::ZERO);
    for axis in 0..3 {
        let d = dir[axis];
        let (t, sign) = if d > 0.0 {
            ((hi[axis] - origin[axis]) / d, 1.0)
        } else if d < 0.0 {
            ((lo[axis] - origin[axis]) / d, -1.0)
        } else {
            continue;
        };
        if t < best.0 {
            let mut n = Vec3::ZERO;
            n[axis] = sign;
            best = (t.max(0.0), n);
        }
    }
    if best.0.is_finite() {
        best
    } else {
        (0.0, Vec3::ZERO)
    }
}

/// Where a ray from outside enters the box (`intersect_box`'s `t0`) and the outward normal of the face it enters by;
/// no face when the ray starts inside.
fn entry_face(ray: &Ray, (lo, hi): (Vec3, Vec3), t0: f32) -> Option<Vec3> {
    if t0 <= 0.0 {
        return None;
    }
    let p = ray.origin + ray.dir * t0;
    let mut best = (f32::INFINITY, None);
    for axis in 0..3 {
        let d = ray.dir[axis];
        if d == 0.0 {
            continue;
        }
        // The face the ray enters by on this axis, and how far p lies from it.
        let (plane, sign) = if d > 0.0 { (lo[axis], -1.0) } else { (hi[axis], 1.0) };
        let off = (p[axis] - plane).abs();
        if off < best.0 {
            let mut n = Vec3::ZERO;
            n[axis] = sign;
            best = (off, Some(n));
        }
    }
    best.1
}

/// Where a path left the volume towards the background (or stopped): for tests of the geometry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathEnd {
    pub band: usize,
    pub position: Vec3,
    pub dir: Vec3,
    pub reflections: u32,
}

/// What the marches write: each band's final reflectance, and optionally where each path ended.
struct Sink<'a, const N: usize> {
    out: [f32; N],
    ends: Option<&'a mut Vec<PathEnd>>,
}

#[derive(Clone, Copy)]
struct Path<const N: usize> {
    leg: Leg,
    n_prev: [f32; N],
    steps: u32,
    stack: Stack<N>,
    /// Surface styles: the field's value where the current step starts, when known (the last step's back end, or
    /// the same point after a bend there); surfaces composited so far.
    front: Option<f32>,
    hits: u32,
}

pub(super) fn trace<const N: usize>(scene: &Scene, tables: &RefractiveTables, ray: Ray) -> Rgb {
    let mut sink = Sink::<N> {
        out: [0f32; N],
        ends: None,
    };
    trace_into(scene, tables, ray, &mut sink);
    let bands = tables.spectral.km.bands;
    tables.spectral.to_rgb(sink.out[..bands].iter().copied())
}

/// Where every band's path through `scene` (a refractive scene) leaves towards the background, for the pixel ray
/// `ray`; empty for other modes. Paths that end opaque inside the volume are not listed.
pub fn path_ends(scene: &Scene, ray: Ray) -> Vec<PathEnd> {
    let super::ModeTables::Refractive(tables) = &scene.mode else {
        return Vec::new();
    };
    if tables.spectral.km.bands > crate::spectrum::MAX_BANDS {
        return Vec::new();
    }
    let mut ends = Vec::new();
    let mut sink = Sink::<{ crate::spectrum::MAX_BANDS }> {
        out: [0f32; crate::spectrum::MAX_BANDS],
        ends: Some(&mut ends),
    };
    trace_into(scene, tables, ray, &mut sink);
    ends
}

fn trace_into<const N: usize>(scene: &Scene, tables: &RefractiveTables, ray: Ray, sink: &mut Sink<N>) {
    let bands = tables.spectral.km.bands;
    let bounds = scene.volume.bounds();
    let composition = tables.spectral.composition;
    let Some((t0, _)) = intersect_box(&ray, bounds) else {
        let leg = Leg::new(ray.origin, ray.dir, 0, bounds);
        background(
            scene,
            tables,
            &Stack::<N>::clear(composition),
            &leg,
            ray.origin,
            ray.dir,
            0,
            bands,
            sink,
        );
        return;
    };
    let entry = ray.origin + ray.dir * t0;
    let mut path = Path {
        leg: Leg::new(entry, ray.dir, 0, bounds),
        n_prev: [1.0; N],
        steps: 0,
        stack: Stack::clear(composition),
        front: None,
        hits: 0,
    };
    // The face the ray enters by is an interface with the air outside.
    if let Some(normal) = entry_face(&ray, bounds, t0) {
        let mut n_face = [1f32; N];
        let v = scene.volume.sample(scene.volume.world_to_texture(entry));
        tables.spectral.ks.lookup_ior_bands(v, 0..bands, &mut n_face);
        if (0..bands).any(|b| (n_face[b] - 1.0).abs() > SAME_INDEX) {
            let first = refract(ray.dir, normal, 1.0, n_face[0]);
            let shared = (1..bands).all(|b| same(first, refract(ray.dir, normal, 1.0, n_face[b])));
            path.n_prev = n_face;
            if shared {
                if let Interaction::Refracted(d) = first {
                    path.leg = Leg::new(entry, d, 0, bounds);
                }
            } else {
                let mut pk = Packet::from_path(&path);
                for (leg, &n) in pk.legs.iter_mut().zip(&n_face).take(bands) {
                    if let Interaction::Refracted(d) = refract(ray.dir, normal, 1.0, n) {
                        *leg = Leg::new(entry, d, 0, bounds);
                    }
                }
                if scene.style.has_surfaces() {
                    singles(scene, tables, &pk, 0, bands, sink);
                } else {
                    march_packet(scene, tables, pk, 0, bands, sink);
                }
                return;
            }
        }
    }
    march(scene, tables, path, 0, bands, sink);
}

/// Marches `path` for bands `lo..hi`, writing their final reflectance into the sink.
#[allow(clippy::needless_range_loop)] // bands index several parallel arrays
fn march<const N: usize>(
    scene: &Scene,
    tables: &RefractiveTables,
    mut path: Path<N>,
    lo: usize,
    hi: usize,
    sink: &mut Sink<N>,
) {
    let volume = &scene.volume;
    let dt = scene.step_mm;
    let (mut r_l, mut t_l, mut n_cur) = ([0f32; N], [0f32; N], [0f32; N]);
    while path.steps < scene.max_steps {
        let len = path.leg.step_len(dt);
        if len == 0.0 {
            // At the face the leg leaves by: out into the air, or totally reflected back inside.
            let normal = path.leg.exit_normal;
            let first = refract(path.leg.dir, normal, path.n_prev[lo], 1.0);
            if !(lo + 1..hi).all(|b| same(first, refract(path.leg.dir, normal, path.n_prev[b], 1.0))) {
                // The bands part here: each meets the face on its own.
                for b in lo..hi {
                    march(scene, tables, path, b, b + 1, sink);
                }
                return;
            }
            let at_face = path.leg.exit_point();
            match first {
                Interaction::TotalInternalReflection(d) if path.leg.reflections < scene.max_reflections => {
                    path.leg = Leg::new(at_face, d, path.leg.reflections + 1, volume.bounds());
                    path.steps += 1;
                    path.front = None;
                    continue;
                }
                Interaction::Refracted(d) => {
                    return background(scene, tables, &path.stack, &path.leg, at_face, d, lo, hi, sink);
                }
                _ => {
                    let dir = path.leg.dir;
                    return background(scene, tables, &path.stack, &path.leg, at_face, dir, lo, hi, sink);
                }
            }
        }
        let mut p = volume.world_to_texture(path.leg.at(dt, 0, 0.5 * len / dt));
        // Empty bricks are clear air: skip them, unless this sample is where the ray leaves a denser medium.
        if len == dt && in_air(&path.n_prev[lo..hi]) {
            let skip = path.leg.empty_skip(scene, p, path.steps);
            if skip > 0 {
                path.leg.along += skip;
                path.steps += skip;
                path.front = None;
                continue;
            }
        }
        let v = volume.sample(p);
        tables.spectral.ks.lookup_ior_bands(v, lo..hi, &mut n_cur);
        let mut len = len;
        if (lo..hi).any(|b| (n_cur[b] - path.n_prev[b]).abs() > SAME_INDEX) {
            let gradient = scene.gradient(p);
            // Refract every band of the bundle; if they disagree, split.
            let dir = path.leg.dir;
            let first = refract(dir, gradient, path.n_prev[lo], n_cur[lo]);
            let shared = (lo + 1..hi).all(|b| same(first, refract(dir, gradient, path.n_prev[b], n_cur[b])));
            if !shared {
                // The packet takes this sample again, now band by band; in the surface styles every band finds its
                // own crossings on its own path.
                if scene.style.has_surfaces() {
                    singles(scene, tables, &Packet::from_path(&path), lo, hi, sink);
                } else {
                    march_packet(scene, tables, Packet::from_path(&path), lo, hi, sink);
                }
                return;
            }
            if path.leg.bend(first, scene) {
                // Totally reflected: the ray stays in its medium and never enters the sampled one.
                path.steps += 1;
                continue;
            }
            // The step goes on along the new direction, as far as the volume reaches.
            len = path.leg.step_len(dt);
            p = volume.world_to_texture(path.leg.at(dt, 0, 0.5 * len / dt));
        }
        path.n_prev[lo..hi].copy_from_slice(&n_cur[lo..hi]);
        if scene.style.has_surfaces() {
            surface_step(scene, tables, &mut path, len, lo, hi);
        } else {
            finish_step(scene, tables, &mut path, v, p, len, lo, hi, &mut r_l, &mut t_l);
        }
        if path.stack.is_opaque(lo, hi) {
            sink.out[lo..hi].copy_from_slice(&path.stack.r[lo..hi]);
            return;
        }
    }
    let (position, dir) = (path.leg.at(dt, 0, 0.0), path.leg.dir);
    background(scene, tables, &path.stack, &path.leg, position, dir, lo, hi, sink);
}

/// Adds the layer of this step (of `len` mm, along the possibly new direction) and moves on.
#[allow(clippy::too_many_arguments)]
fn finish_step<const N: usize>(
    scene: &Scene,
    tables: &RefractiveTables,
    path: &mut Path<N>,
    v: f32,
    p: Vec3,
    len: f32,
    lo: usize,
    hi: usize,
    r_l: &mut [f32; N],
    t_l: &mut [f32; N],
) {
    if len == scene.step_mm {
        tables.spectral.km.lookup_bands(v, lo..hi, r_l, t_l);
    } else {
        partial_layer(&tables.spectral, v, len, lo, hi, r_l, t_l);
    }
    if let Some(sh) = &scene.shading {
        // The light travels along the path: a headlight for every leg.
        let lit = Lit::at(
            scene.gradient(p),
            path.leg.dir,
            None,
            scene.volume.min_spacing(),
            sh,
            false,
        );
        let light = &tables.spectral.light;
        for b in lo..hi {
            r_l[b] = lit_reflectance(&lit, r_l[b], t_l[b], light[b], 1.0);
        }
    }
    path.stack.add_layer(lo, hi, r_l, t_l);
    path.leg.along += 1;
    path.steps += 1;
}

/// The step of `len` mm along the path's leg in the surface styles (`render::surface`): every surface the leg
/// crosses between the step's two ends, refined along the leg and lit by the headlight along it (shadow rays go
/// straight toward that light: they do not refract), and in `mixed` the volume before, between and after them as
/// pieces of their true length. Surfaces are layers, not interfaces: only the material map's index bends a path.
fn surface_step<const N: usize>(
    scene: &Scene,
    tables: &RefractiveTables,
    path: &mut Path<N>,
    len: f32,
    lo: usize,
    hi: usize,
) {
    let field = SceneField(scene);
    let volume = &scene.volume;
    let (front, dir) = (path.leg.at(scene.step_mm, 0, 0.0), path.leg.dir);
    let a = volume.world_to_texture(front);
    let b = volume.world_to_texture(front + dir) - a;
    let s_front = path.front.unwrap_or_else(|| field.value(a));
    let s_back = field.value(a + b * len);
    let piece = StraightPiece {
        tex: (a, b),
        world: (front, dir),
        light: None,
    };
    let ends = ((0.0, s_front), (len, s_back));
    let stack = &mut path.stack;
    surface_segment(
        scene,
        &tables.spectral,
        &field,
        &piece,
        ends.0,
        ends.1,
        (lo, hi),
        stack,
        &mut path.hits,
    );
    path.front = Some(s_back);
    path.leg.along += 1;
    path.steps += 1;
}

/// Every band of `lo..hi` of the packet `pk` marched on its own path.
fn singles<const N: usize>(
    scene: &Scene,
    tables: &RefractiveTables,
    pk: &Packet<N>,
    lo: usize,
    hi: usize,
    sink: &mut Sink<N>,
) {
    for b in lo..hi {
        march(scene, tables, pk.path(b), b, b + 1, sink);
    }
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
    /// Surfaces composited before the bands dispersed (surface styles, whose bands then march one by one).
    hits: u32,
}

impl<const N: usize> Packet<N> {
    fn from_path(path: &Path<N>) -> Self {
        Packet {
            legs: [path.leg; N],
            n_prev: path.n_prev,
            steps: path.steps,
            stack: path.stack,
            hits: path.hits,
        }
    }

    /// Band `b` on its own, as a path.
    fn path(&self, b: usize) -> Path<N> {
        Path {
            leg: self.legs[b],
            n_prev: self.n_prev,
            steps: self.steps,
            stack: self.stack,
            front: None,
            hits: self.hits,
        }
    }

    /// True when every band's point `skip` steps ahead lies within the share radius of the leader's.
    fn shares_samples(&self, lo: usize, hi: usize, leader: usize, skip: u32, scene: &Scene) -> bool {
        let at = |b: usize| self.legs[b].at(scene.step_mm, skip, 0.5);
        let centre = at(leader);
        let r2 = scene.share_radius_mm * scene.share_radius_mm;
        (lo..hi).all(|b| at(b).distance_squared(centre) <= r2)
    }

    /// True when some band's current step is not a whole step inside the volume (it reaches its face).
    fn near_a_face(&self, lo: usize, hi: usize, step_mm: f32) -> bool {
        (lo..hi).any(|b| self.legs[b].step_len(step_mm) != step_mm)
    }
}

/// Marches the packet of bands `lo..hi` (see the module comment), writing their final reflectance into the sink.
/// A single band, and every band near a face, goes on as a path of its own.
#[allow(clippy::needless_range_loop)] // bands index several parallel arrays
fn march_packet<const N: usize>(
    scene: &Scene,
    tables: &RefractiveTables,
    mut pk: Packet<N>,
    lo: usize,
    hi: usize,
    sink: &mut Sink<N>,
) {
    let volume = &scene.volume;
    let dt = scene.step_mm;
    let leader = (lo + hi - 1) / 2;
    let (mut r_l, mut t_l, mut n_cur) = ([0f32; N], [0f32; N], [0f32; N]);
    while pk.steps < scene.max_steps {
        if hi - lo == 1 || pk.near_a_face(lo, hi, dt) {
            singles(scene, tables, &pk, lo, hi, sink);
            return;
        }
        if !pk.shares_samples(lo, hi, leader, 0, scene) {
            let mid = lo + (hi - lo) / 2;
            march_packet(scene, tables, pk, lo, mid, sink);
            march_packet(scene, tables, pk, mid, hi, sink);
            return;
        }
        let p = volume.world_to_texture(pk.legs[leader].at(dt, 0, 0.5));
        // Empty bricks are clear air: skip them, unless a band is leaving a denser medium here. A packet skips only
        // as far as its bands still share samples, so that no band jumps over what it should have seen.
        if in_air(&pk.n_prev[lo..hi]) {
            let skip = (lo..hi)
                .map(|b| pk.legs[b].whole_steps_left(dt))
                .fold(pk.legs[leader].empty_skip(scene, p, pk.steps), u32::min);
            if skip > 0 && pk.shares_samples(lo, hi, leader, skip, scene) {
                pk.legs[lo..hi].iter_mut().for_each(|leg| leg.along += skip);
                pk.steps += skip;
                continue;
            }
        }
        let v = volume.sample(p);
        tables.spectral.ks.lookup_ior_bands(v, lo..hi, &mut n_cur);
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
            if let Some(sh) = &scene.shading {
                let lit = Lit::at(gradient, leg.dir, None, volume.min_spacing(), sh, false);
                r_l[b] = lit_reflectance(&lit, r_l[b], t_l[b], tables.spectral.light[b], 1.0);
            }
            pk.stack.add_layer(b, b + 1, &r_l, &t_l);
            leg.along += 1;
        }
        pk.steps += 1;
        if pk.stack.is_opaque(lo, hi) {
            sink.out[lo..hi].copy_from_slice(&pk.stack.r[lo..hi]);
            return;
        }
    }
    for b in lo..hi {
        let leg = pk.legs[b];
        background(
            scene,
            tables,
            &pk.stack,
            &leg,
            leg.at(dt, 0, 0.0),
            leg.dir,
            b,
            b + 1,
            sink,
        );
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

/// The stack of bands `lo..hi` over the background where the ray from `position` along `dir` meets it.
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
fn background<const N: usize>(
    scene: &Scene,
    tables: &RefractiveTables,
    stack: &Stack<N>,
    leg: &Leg,
    position: Vec3,
    dir: Vec3,
    lo: usize,
    hi: usize,
    sink: &mut Sink<N>,
) {
    let bg = &tables.spectral.background;
    let hit = scene.background_plane.hit(position, dir);
    for b in lo..hi {
        let r_b = match hit {
            Some((u, v)) => bg.sample_band(u, v, b),
            None => bg.mean[b],
        };
        sink.out[b] = stack.over_background(b, r_b);
        if let Some(ends) = sink.ends.as_deref_mut() {
            ends.push(PathEnd {
                band: b,
                position,
                dir,
                reflections: leg.reflections,
            });
        }
    }
}
