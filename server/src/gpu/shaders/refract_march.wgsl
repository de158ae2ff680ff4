// Refractive mode (render::refractive): the bands march as one bundle; where the index changes the ray refracts or
// is totally reflected about the gradient. The DISPERSIVE variant keeps an index per band and, where the bands
// leave an interface in different directions, turns the bundle into a packet (render::refractive::Packet): every
// band keeps its own leg, and the packet samples the volume at its middle band's point while every band's point
// lies within P.share_radius_mm of it; a packet that spreads further is halved. The CPU's recursion over the
// halves becomes a loop without a stack (see the packet loop in main). Without DISPERSIVE the index is the same in
// every band, so the bundle never splits and one index per entry suffices.
// SAME_INDEX and SAME_DIRECTION come from the generated header (render::refractive's constants).

const REFRACTED: u32 = 0u;
const REFLECTED: u32 = 1u;
const NO_INTERFACE: u32 = 2u;

// refractive::Leg: one straight piece of a light path, and how many total internal reflections led to it.
// Positions are `origin + dir * ((along + skip + fraction) * step)`, computed afresh rather than accumulated.
// The CPU's Leg also carries the face it leaves the volume by (exit, exit_normal); this march does not model the
// faces as interfaces (nor the CPU's partial last step) yet.
struct Leg {
    origin: vec3<f32>,
    dir: vec3<f32>,
    along: u32,
    reflections: u32,
}

// refractive::Path, less its n_prev and stack, which main keeps in lane arrays (n_prev, acc).
struct Path {
    leg: Leg,
    steps: u32,
}

// Leg::at: the position `fraction` of a step past the current step's start, `skip` steps ahead.
fn leg_at(leg: Leg, skip: u32, fraction: f32) -> vec3<f32> {
    return leg.origin + leg.dir * ((f32(leg.along + skip) + fraction) * P.step_mm);
}

fn inside_unit_cube(p: vec3<f32>) -> bool {
    return all(p >= vec3<f32>(0.0)) && all(p <= vec3<f32>(1.0));
}

// glam's normalize_or_zero.
fn normalize_or_zero(v: vec3<f32>) -> vec3<f32> {
    let rcp = 1.0 / sqrt(dot(v, v));
    if (is_finite(rcp) && rcp > 0.0) {
        return v * rcp;
    }
    return vec3<f32>(0.0);
}

struct Interaction {
    d: vec3<f32>,
    kind: u32,
}

fn valid_index(n: f32) -> bool {
    return is_finite(n) && n > 0.0;
}

// optics::refraction::refract (eq. 8 and 9).
fn refract(dir: vec3<f32>, gradient: vec3<f32>, n_from: f32, n_to: f32) -> Interaction {
    var out: Interaction;
    out.d = dir;
    out.kind = NO_INTERFACE;
    if (!valid_index(n_from) || !valid_index(n_to) || n_from == n_to || !is_finite3(dir) || !is_finite3(gradient)) {
        return out;
    }
    let d = normalize_or_zero(dir);
    let g = normalize_or_zero(gradient);
    if (all(d == vec3<f32>(0.0)) || all(g == vec3<f32>(0.0))) {
        return out;
    }
    let n = select(g, -g, dot(d, g) > 0.0);
    let cos_i = dot(d, n);
    let eta = n_from / n_to;
    let k = 1.0 - eta * eta * (1.0 - cos_i * cos_i);
    if (k <= 0.0) {
        out.d = unit(d - 2.0 * cos_i * n);
        out.kind = REFLECTED;
    } else {
        out.d = unit(eta * d - (eta * cos_i + sqrt(k)) * n);
        out.kind = REFRACTED;
    }
    return out;
}

struct Bent {
    leg: Leg,
    reflected: bool,
}

// Leg::bend: turns the leg at an interface; `reflected` when it was totally reflected (and so stays in its medium).
// Past the reflection cap a would-be reflection lets the ray go straight on into the new medium.
fn bend(leg: Leg, it: Interaction) -> Bent {
    var out: Bent;
    out.leg = leg;
    out.reflected = false;
    if (it.kind == REFLECTED && leg.reflections < P.max_reflections) {
        out.leg.reflections += 1u;
        out.reflected = true;
    } else if (it.kind != REFRACTED) {
        return out;
    }
    // The new straight piece starts where the bend happens.
    out.leg.origin = leg_at(leg, 0u, 0.0);
    out.leg.along = 0u;
    out.leg.dir = it.d;
    return out;
}

//#if ESS
// Leg::empty_skip: steps to skip when the sample at texture coordinate p lies in an empty brick (clear air): up to
// the first whose midpoint leaves the brick, at most what is left of max_steps after `steps`; 0 outside empty bricks.
fn empty_skip(leg: Leg, p: vec3<f32>, steps: u32) -> u32 {
    let brick = empty_brick_at(p);
    if (brick.w == 0u) {
        return 0u;
    }
    let start = leg_at(leg, 0u, 0.0);
    let a = to_tex(start);
    let exit = brick_exit(brick.xyz, a, to_tex(start + leg.dir) - a);
    return clamp_steps(ceil(exit / P.step_mm - 0.5), P.max_steps - steps);
}
//#endif

fn weight_rgb(band: u32) -> vec3<f32> {
    let j = band / 4u;
    let c = band % 4u;
    return vec3<f32>(weights[j][c], weights[BANDS4 + j][c], weights[2u * BANDS4 + j][c]);
}

//#if DISPERSIVE
// KsTable::lookup_ior_bands for lane group j (padding lanes hold 1).
fn ior4(tp: Tpos, j: u32) -> vec4<f32> {
    let a = ior[tp.i * BANDS4 + j];
    let b = ior[(tp.i + 1u) * BANDS4 + j];
    return a + (b - a) * tp.w;
}

fn same(a: Interaction, b: Interaction) -> bool {
    if (a.kind != b.kind) {
        return false;
    }
    return a.kind == NO_INTERFACE || all(abs(a.d - b.d) <= vec3<f32>(SAME_DIRECTION));
}

// Packet state: Packet::legs, one leg per band, as one array per Leg field; the bands' indices (Packet::n_prev)
// and stacks are the main function's lane arrays.
var<private> pk_origin: array<vec3<f32>, BANDS>;
var<private> pk_dir: array<vec3<f32>, BANDS>;
var<private> pk_along: array<u32, BANDS>;
var<private> pk_reflections: array<u32, BANDS>;
// Pending packets: the one starting at band b ends before pk_end[b] and has taken pk_steps[b] steps.
var<private> pk_end: array<u32, BANDS>;
var<private> pk_steps: array<u32, BANDS>;

// Packet::legs[b].
fn pk_leg(b: u32) -> Leg {
    var leg: Leg;
    leg.origin = pk_origin[b];
    leg.dir = pk_dir[b];
    leg.along = pk_along[b];
    leg.reflections = pk_reflections[b];
    return leg;
}

// Packet::legs[b] = leg.
fn pk_set_leg(b: u32, leg: Leg) {
    pk_origin[b] = leg.origin;
    pk_dir[b] = leg.dir;
    pk_along[b] = leg.along;
    pk_reflections[b] = leg.reflections;
}

// Packet::legs[b].at.
fn pk_at(b: u32, skip: u32, fraction: f32) -> vec3<f32> {
    return leg_at(pk_leg(b), skip, fraction);
}

// Packet::shares_samples.
fn shares_samples(lo: u32, hi: u32, leader: u32, skip: u32) -> bool {
    let centre = pk_at(leader, skip, 0.5);
    let r2 = P.share_radius_mm * P.share_radius_mm;
    for (var b = lo; b < hi; b += 1u) {
        let d = pk_at(b, skip, 0.5) - centre;
        if (dot(d, d) > r2) {
            return false;
        }
    }
    return true;
}

// One band's part of a packet step: bends it at an interface; `take` is false when the band is outside the packet
// or totally reflected (it then stays in its medium and never enters the sampled one); `f` is its shading.
// The lanes are assembled with vector constructors on purpose: the same logic written as a loop over the lanes
// with writes to `take[c]` / `f[c]` came out wrong on lavapipe (Mesa 22.3) for whole 8-pixel SIMD rows.
struct BandStep {
    take: bool,
    f: f32,
}

fn band_step(b: u32, in_range: bool, n_from: f32, n_to: f32, g: vec3<f32>) -> BandStep {
    var out: BandStep;
    out.take = false;
    out.f = 1.0;
    if (!in_range) {
        return out;
    }
    if (abs(n_to - n_from) > SAME_INDEX) {
        let bent = bend(pk_leg(b), refract(pk_dir[b], g, n_from, n_to));
        pk_set_leg(b, bent.leg);
        if (bent.reflected) {
            return out;
        }
    }
    out.take = true;
//#if SHADING
    out.f = shading_factor(g, pk_dir[b]);
//#endif
    pk_along[b] += 1u;
    return out;
}

// Lanes of group j inside the band range lo..hi.
fn lane_in(j: u32, lo: u32, hi: u32) -> vec4<bool> {
    let b = vec4<u32>(4u * j) + vec4<u32>(0u, 1u, 2u, 3u);
    return b >= vec4<u32>(lo) & b < vec4<u32>(hi);
}
//#endif

@compute @workgroup_size(WORKGROUP_SIZE, WORKGROUP_SIZE, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= P.width || gid.y >= P.height) {
        return;
    }
    let ray = ray_for_pixel(gid.x, gid.y);
    var acc: array<Layer4, BANDS4>;
//#if DISPERSIVE
    var n_prev: array<vec4<f32>, BANDS4>;
//#else
    var n_prev = 1.0;
//#endif
    for (var j = 0u; j < BANDS4; j += 1u) {
        acc[j].r = vec4<f32>(0.0);
        acc[j].t = vec4<f32>(1.0);
//#if DISPERSIVE
        n_prev[j] = vec4<f32>(1.0);
//#endif
    }
    var path: Path;
    path.leg.origin = ray.o;
    path.leg.dir = ray.d;
    path.leg.along = 0u;
    path.leg.reflections = 0u;
    path.steps = 0u;
    var is_opaque = false;
//#if DISPERSIVE
    var packet = false;
//#endif
    let hit = box_hit(ray.o, ray.d);
    if (hit.x <= hit.y) {
        path.leg.origin = ray.o + ray.d * hit.x;
        loop {
            if (path.steps >= P.max_steps) {
                break;
            }
            let p = to_tex(leg_at(path.leg, 0u, 0.5));
            if (!inside_unit_cube(p)) {
                break;
            }
//#if ESS
            // Empty bricks are clear air: skip them, unless this sample is where the ray leaves a denser medium.
//#if DISPERSIVE
            var air = true;
            for (var j = 0u; j < BANDS4; j += 1u) {
                air = air && all(abs(n_prev[j] - 1.0) <= vec4<f32>(SAME_INDEX));
            }
//#else
            let air = abs(n_prev - 1.0) <= SAME_INDEX;
//#endif
            if (air) {
                let skip = empty_skip(path.leg, p, path.steps);
                if (skip > 0u) {
                    path.leg.along += skip;
                    path.steps += skip;
                    continue;
                }
            }
//#endif
            let tp = locate(sample_volume(p));
//#if DISPERSIVE
            var n_cur: array<vec4<f32>, BANDS4>;
            var at_interface = false;
            for (var j = 0u; j < BANDS4; j += 1u) {
                n_cur[j] = ior4(tp, j);
                at_interface = at_interface || any(abs(n_cur[j] - n_prev[j]) > vec4<f32>(SAME_INDEX));
            }
//#else
            let n_cur = ior[tp.i].x + (ior[tp.i + 1u].x - ior[tp.i].x) * tp.w;
            let at_interface = abs(n_cur - n_prev) > SAME_INDEX;
//#endif
            var g = vec3<f32>(0.0);
            var have_g = false;
            if (at_interface) {
                g = gradient(p);
                have_g = true;
//#if DISPERSIVE
                // Refract every band of the bundle; if they disagree, split.
                let first = refract(path.leg.dir, g, n_prev[0].x, n_cur[0].x);
                var shared_path = true;
                for (var band = 1u; band < BANDS; band += 1u) {
                    let other = refract(path.leg.dir, g, n_prev[band / 4u][band % 4u], n_cur[band / 4u][band % 4u]);
                    if (!same(first, other)) {
                        shared_path = false;
                        break;
                    }
                }
                if (!shared_path) {
                    // The packet takes this sample again, band by band (Packet::from_path).
                    for (var b = 0u; b < BANDS; b += 1u) {
                        pk_set_leg(b, path.leg);
                    }
                    packet = true;
                    break;
                }
                let bent = bend(path.leg, first);
//#else
                let bent = bend(path.leg, refract(path.leg.dir, g, n_prev, n_cur));
//#endif
                path.leg = bent.leg;
                if (bent.reflected) {
                    // Totally reflected: the ray stays in its medium and never enters the sampled one.
                    path.steps += 1u;
                    continue;
                }
            }
            n_prev = n_cur;
            // refractive::finish_step: the layer of this step along the possibly new direction.
            var f = 1.0;
//#if SHADING
            if (!have_g) {
                g = gradient(p);
            }
            f = shading_factor(g, path.leg.dir);
//#endif
            var tmax = 0.0;
            for (var j = 0u; j < BANDS4; j += 1u) {
                var l = km_lookup(tp, j);
                l.r *= f;
                acc[j] = compose4(acc[j], l);
                tmax = max(tmax, max_t4(acc[j].t, j));
            }
            path.leg.along += 1u;
            path.steps += 1u;
            if (tmax < P.min_transmittance) {
                is_opaque = true;
                break;
            }
        }
    }
//#if DISPERSIVE
    if (packet) {
        // refractive::march_packet, depth first without a stack: packets are taken from the lowest band up; a
        // packet that halves goes on as its lower half, and its upper half waits as pk_end / pk_steps at its first
        // band until every band below it is done.
        for (var b = 0u; b < BANDS; b += 1u) {
            pk_end[b] = BANDS;
            pk_steps[b] = path.steps;
        }
        var lo = 0u;
        var rgb_p = vec3<f32>(0.0);
        loop {
            if (lo >= BANDS) {
                break;
            }
            let hi = pk_end[lo];
            var steps = pk_steps[lo];
            let leader = (lo + hi - 1u) / 2u;
            let j0 = lo / 4u;
            let j1 = (hi + 3u) / 4u;
            var halved = false;
            var opaque = false;
            loop {
                if (steps >= P.max_steps) {
                    break;
                }
                if (hi - lo > 1u && !shares_samples(lo, hi, leader, 0u)) {
                    let mid = lo + (hi - lo) / 2u;
                    pk_end[lo] = mid;
                    pk_steps[lo] = steps;
                    pk_end[mid] = hi;
                    pk_steps[mid] = steps;
                    halved = true;
                    break;
                }
                let p = to_tex(pk_at(leader, 0u, 0.5));
                if (!inside_unit_cube(p)) {
                    break;
                }
//#if ESS
                // Skip empty bricks only as far as the bands still share samples.
                var air = true;
                for (var j = j0; j < j1; j += 1u) {
                    let clear = abs(n_prev[j] - 1.0) <= vec4<f32>(SAME_INDEX);
                    air = air && all(select(vec4<bool>(true), clear, lane_in(j, lo, hi)));
                }
                if (air) {
                    let skip = empty_skip(pk_leg(leader), p, steps);
                    if (skip > 0u && (hi - lo == 1u || shares_samples(lo, hi, leader, skip))) {
                        for (var b = lo; b < hi; b += 1u) {
                            pk_along[b] += skip;
                        }
                        steps += skip;
                        continue;
                    }
                }
//#endif
                let tp = locate(sample_volume(p));
                var n_cur: array<vec4<f32>, BANDS4>;
                var at_interface = false;
                for (var j = j0; j < j1; j += 1u) {
                    n_cur[j] = ior4(tp, j);
                    let moved = abs(n_cur[j] - n_prev[j]) > vec4<f32>(SAME_INDEX);
                    at_interface = at_interface || any(moved & lane_in(j, lo, hi));
                }
                var g = vec3<f32>(0.0);
//#if SHADING
                g = gradient(p);
//#else
                if (at_interface) {
                    g = gradient(p);
                }
//#endif
                var tmax = 0.0;
                for (var j = j0; j < j1; j += 1u) {
                    let in_range = lane_in(j, lo, hi);
                    let s0 = band_step(4u * j, in_range.x, n_prev[j].x, n_cur[j].x, g);
                    let s1 = band_step(4u * j + 1u, in_range.y, n_prev[j].y, n_cur[j].y, g);
                    let s2 = band_step(4u * j + 2u, in_range.z, n_prev[j].z, n_cur[j].z, g);
                    let s3 = band_step(4u * j + 3u, in_range.w, n_prev[j].w, n_cur[j].w, g);
                    let take = vec4<bool>(s0.take, s1.take, s2.take, s3.take);
                    let f = vec4<f32>(s0.f, s1.f, s2.f, s3.f);
                    var l = km_lookup(tp, j);
                    l.r *= f;
                    let composed = compose4(acc[j], l);
                    acc[j].r = select(acc[j].r, composed.r, take);
                    acc[j].t = select(acc[j].t, composed.t, take);
                    n_prev[j] = select(n_prev[j], n_cur[j], take);
                    tmax = max(tmax, max_t4(select(vec4<f32>(0.0), acc[j].t, lane_in(j, lo, hi)), j));
                }
                steps += 1u;
                if (tmax < P.min_transmittance) {
                    opaque = true;
                    break;
                }
            }
            if (halved) {
                continue;
            }
            if (opaque) {
                for (var j = j0; j < j1; j += 1u) {
                    rgb_p += to_rgb4(select(vec4<f32>(0.0), acc[j].r, lane_in(j, lo, hi)), j);
                }
            } else {
                // refractive::background, band by band from each band's own end point.
                for (var b = lo; b < hi; b += 1u) {
                    let j = b / 4u;
                    let c = b % 4u;
                    let r_b = background4(background_taps(pk_at(b, 0u, 0.0), pk_dir[b]), j)[c];
                    let r = acc[j].r[c];
                    let t = acc[j].t[c];
                    let den = max((1.0 - r) + r * (1.0 - r_b), MIN_POSITIVE);
                    rgb_p += clamp(r + t * t * r_b / den, 0.0, 1.0) * weight_rgb(b);
                }
            }
            lo = hi;
        }
        store_rgb(gid.x, gid.y, rgb_p);
        return;
    }
//#endif
    var rgb = vec3<f32>(0.0);
    if (is_opaque) {
        for (var j = 0u; j < BANDS4; j += 1u) {
            rgb += to_rgb4(acc[j].r, j);
        }
    } else {
        let bt = background_taps(leg_at(path.leg, 0u, 0.0), path.leg.dir);
        for (var j = 0u; j < BANDS4; j += 1u) {
            rgb += to_rgb4(over_background4(acc[j], background4(bt, j)), j);
        }
    }
    store_rgb(gid.x, gid.y, rgb);
}
