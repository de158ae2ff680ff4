// Refractive mode (render::refractive): the bands march as one bundle; where the index changes the ray refracts or
// is totally reflected about the gradient. The DISPERSIVE variant keeps an index per band and, where the bands
// leave an interface in different directions, turns the bundle into a packet (render::refractive::Packet): every
// band keeps its own leg, and the packet samples the volume at its middle band's point while every band's point
// lies within P.share_radius_mm of it; a packet that spreads further is halved. The CPU's recursion over the
// halves becomes a loop without a stack (see the packet loop in main). Without DISPERSIVE the index is the same in
// every band, so the bundle never splits and one index per entry suffices. With ISO (refractive::surface_step)
// every step of a leg is searched for surface crossings between its two ends; there the bands of a bundle that
// disperses march one by one (pk_singles), each finding its own crossings, and no packet is ever formed.
// SAME_INDEX and SAME_DIRECTION come from the generated header (render::refractive's constants).

const REFRACTED: u32 = 0u;
const REFLECTED: u32 = 1u;
const NO_INTERFACE: u32 = 2u;

// refractive::Leg: one straight piece of a light path, and how many total internal reflections led to it.
// Positions are `origin + dir * ((along + skip + fraction) * step)`, computed afresh rather than accumulated.
// `exit` is the distance from `origin` to the face the leg leaves the volume by, `normal` that face's outward normal.
struct Leg {
    origin: vec3<f32>,
    dir: vec3<f32>,
    along: u32,
    reflections: u32,
    exit: f32,
    normal: vec3<f32>,
}

// refractive::Path, less its n_prev and stack, which main keeps in lane arrays (n_prev, acc).
struct Path {
    leg: Leg,
    steps: u32,
}

// refractive::box_exit: how far from `origin` (inside the box or on it) along `dir` the box is left, and the
// outward normal of that face.
struct Exit {
    t: f32,
    normal: vec3<f32>,
}

fn box_exit(origin: vec3<f32>, dir: vec3<f32>) -> Exit {
    let hi = 0.5 * P.extent;
    let lo = -hi;
    var best: Exit;
    best.t = BIG;
    best.normal = vec3<f32>(0.0);
    for (var a = 0u; a < 3u; a += 1u) {
        var t = BIG;
        var sign = 0.0;
        if (dir[a] > 0.0) {
            t = (hi[a] - origin[a]) / dir[a];
            sign = 1.0;
        } else if (dir[a] < 0.0) {
            t = (lo[a] - origin[a]) / dir[a];
            sign = -1.0;
        } else {
            continue;
        }
        if (t < best.t) {
            var n = vec3<f32>(0.0);
            n[a] = sign;
            best.t = max(t, 0.0);
            best.normal = n;
        }
    }
    if (!(best.t < BIG)) {
        best.t = 0.0;
        best.normal = vec3<f32>(0.0);
    }
    return best;
}

// Leg::new.
fn new_leg(origin: vec3<f32>, dir: vec3<f32>, reflections: u32) -> Leg {
    let e = box_exit(origin, dir);
    var leg: Leg;
    leg.origin = origin;
    leg.dir = dir;
    leg.along = 0u;
    leg.reflections = reflections;
    leg.exit = e.t;
    leg.normal = e.normal;
    return leg;
}

// Leg::at: the position `fraction` of a step past the current step's start, `skip` steps ahead.
fn leg_at(leg: Leg, skip: u32, fraction: f32) -> vec3<f32> {
    return leg.origin + leg.dir * ((f32(leg.along + skip) + fraction) * P.step_mm);
}

// Leg::step_len: a whole step, what is left before the face, or 0 at the face.
fn step_len(leg: Leg) -> f32 {
    let left = leg.exit - f32(leg.along) * P.step_mm;
    if (!(left > 0.0)) {
        return 0.0;
    }
    if (left >= P.step_mm * (1.0 - PARTIAL_SEGMENT_TOLERANCE)) {
        return P.step_mm;
    }
    return left;
}

// Leg::exit_point.
fn exit_point(leg: Leg) -> vec3<f32> {
    return leg.origin + leg.dir * leg.exit;
}

// Leg::whole_steps_left.
fn whole_steps_left(leg: Leg) -> u32 {
    return clamp_steps(floor((leg.exit - f32(leg.along) * P.step_mm) / P.step_mm), P.max_steps);
}

// refractive::entry_face: the outward normal of the face a ray from outside enters by at t0 (zero from inside).
fn entry_face(o: vec3<f32>, d: vec3<f32>, t0: f32) -> vec3<f32> {
    if (!(t0 > 0.0)) {
        return vec3<f32>(0.0);
    }
    let hi = 0.5 * P.extent;
    let p = o + d * t0;
    var best = BIG;
    var normal = vec3<f32>(0.0);
    for (var a = 0u; a < 3u; a += 1u) {
        if (d[a] == 0.0) {
            continue;
        }
        var plane = hi[a];
        var sign = 1.0;
        if (d[a] > 0.0) {
            plane = -hi[a];
            sign = -1.0;
        }
        let off = abs(p[a] - plane);
        if (off < best) {
            best = off;
            normal = vec3<f32>(0.0);
            normal[a] = sign;
        }
    }
    return normal;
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
    var reflections = leg.reflections;
    if (it.kind == REFLECTED && leg.reflections < P.max_reflections) {
        reflections += 1u;
        out.reflected = true;
    } else if (it.kind != REFRACTED) {
        return out;
    }
    // The new straight piece starts where the bend happens.
    out.leg = new_leg(leg_at(leg, 0u, 0.0), it.d, reflections);
    return out;
}

// What a leg does at the face it leaves by: out into the air (`leaves`, along `dir`), or totally reflected back
// inside as `leg` (refractive::march's face step).
struct FaceStep {
    leg: Leg,
    leaves: bool,
    dir: vec3<f32>,
}

fn face_step(leg: Leg, it: Interaction) -> FaceStep {
    var out: FaceStep;
    out.leg = leg;
    out.leaves = true;
    out.dir = leg.dir;
    if (it.kind == REFLECTED && leg.reflections < P.max_reflections) {
        out.leg = new_leg(exit_point(leg), it.d, leg.reflections + 1u);
        out.leaves = false;
    } else if (it.kind == REFRACTED) {
        out.dir = it.d;
    }
    return out;
}

//#if ESS
// Leg::empty_skip: steps to skip when the sample at texture coordinate p lies in an empty brick (clear air): up to
// the first whose midpoint leaves the brick, no further than the last whole step before the face, at most what is
// left of max_steps after `steps`; 0 outside empty bricks.
fn empty_skip(leg: Leg, p: vec3<f32>, steps: u32) -> u32 {
    let brick = empty_brick_at(p);
    if (brick.w == 0u) {
        return 0u;
    }
    let start = leg_at(leg, 0u, 0.0);
    let a = to_tex(start);
    let exit = brick_exit(brick.xyz, a, to_tex(start + leg.dir) - a);
    return min(min(clamp_steps(ceil(exit / P.step_mm - 0.5), P.max_steps), whole_steps_left(leg)), P.max_steps - steps);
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
var<private> pk_exit: array<f32, BANDS>;
var<private> pk_normal: array<vec3<f32>, BANDS>;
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
    leg.exit = pk_exit[b];
    leg.normal = pk_normal[b];
    return leg;
}

// Packet::legs[b] = leg.
fn pk_set_leg(b: u32, leg: Leg) {
    pk_origin[b] = leg.origin;
    pk_dir[b] = leg.dir;
    pk_along[b] = leg.along;
    pk_reflections[b] = leg.reflections;
    pk_exit[b] = leg.exit;
    pk_normal[b] = leg.normal;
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

// Packet::near_a_face: some band's current step is not a whole step inside the volume.
fn near_a_face(lo: u32, hi: u32) -> bool {
    for (var b = lo; b < hi; b += 1u) {
        if (step_len(pk_leg(b)) != P.step_mm) {
            return true;
        }
    }
    return false;
}

// Every band of lo..hi becomes a packet of its own, with `steps` taken.
fn pk_singles(lo: u32, hi: u32, steps: u32) {
    for (var b = lo; b < hi; b += 1u) {
        pk_end[b] = b + 1u;
        pk_steps[b] = steps;
    }
}

// One band's part of a packet step: bends it at an interface; `take` is false when the band is outside the packet
// or totally reflected (it then stays in its medium and never enters the sampled one); `f` is its shading.
// The lanes are assembled with vector constructors on purpose: the same logic written as a loop over the lanes
// with writes to `take[c]` / `f[c]` came out wrong on lavapipe (Mesa 22.3) for whole 8-pixel SIMD rows.
struct BandStep {
    take: bool,
    lit: vec3<f32>,
}

fn band_step(b: u32, in_range: bool, n_from: f32, n_to: f32, g: vec3<f32>) -> BandStep {
    var out: BandStep;
    out.take = false;
    out.lit = vec3<f32>(1.0, 0.0, 0.0);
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
    // The light travels along the path: a headlight for every leg.
    out.lit = lit_at(g, pk_dir[b], vec3<f32>(0.0), false, false);
//#endif
    pk_along[b] += 1u;
    return out;
}

// Lanes of group j inside the band range lo..hi.
fn lane_in(j: u32, lo: u32, hi: u32) -> vec4<bool> {
    let b = vec4<u32>(4u * j) + vec4<u32>(0u, 1u, 2u, 3u);
    return b >= vec4<u32>(lo) & b < vec4<u32>(hi);
}

// Lane c of a group as a mask (select, not a dynamic component write: see band_step).
fn lane_mask(c: u32) -> vec4<bool> {
    return vec4<u32>(0u, 1u, 2u, 3u) == vec4<u32>(c);
}
//#endif

//#if ISO
// Composes layer l onto acc[j] in `lanes` only.
fn compose_lanes(acc: ptr<function, array<Layer4, BANDS4>>, j: u32, l: Layer4, lanes: vec4<bool>) {
    let c = compose4((*acc)[j], l);
    (*acc)[j].r = select((*acc)[j].r, c.r, lanes);
    (*acc)[j].rb = select((*acc)[j].rb, c.rb, lanes);
    (*acc)[j].t = select((*acc)[j].t, c.t, lanes);
}

// Whether every lane of `lanes` (that holds a band) in group j is opaque.
fn opaque_lanes(l: Layer4, j: u32, lanes: vec4<bool>) -> bool {
    let done = l.t * l.t <= KM_TERMINATION_INFLUENCE * (1.0 - l.rb);
    return all(done | !(lanes & lane_valid(j)));
}

struct SurfaceStep {
    // The field's value at the step's back end (the next step's front), and the surfaces composited so far.
    s_back: f32,
    hits: u32,
}

// refractive::surface_step: the step of len mm from the world point `front` along unit `dir` (the field's value
// there s_front), in lane groups j0..j1 and there in `lanes`: every surface it crosses, lit by the headlight along
// dir (shadow rays go straight toward it), and in MIXED the volume before, between and after them as pieces.
fn surface_step(
    acc: ptr<function, array<Layer4, BANDS4>>,
    j0: u32,
    j1: u32,
    lanes: vec4<bool>,
    front: vec3<f32>,
    dir: vec3<f32>,
    len: f32,
    s_front: f32,
    hits: u32,
) -> SurfaceStep {
    let a = to_tex(front);
    let b = to_tex(front + dir) - a;
    var out: SurfaceStep;
    out.s_back = sample_volume(a + b * len);
    out.hits = hits;
    var t_lo = 0.0;
    var s_lo = s_front;
    loop {
        var c: Crossing;
        c.found = false;
        if (out.hits < MAX_SURFACE_HITS) {
            c = first_crossing(a, b, t_lo, s_lo, len, out.s_back);
        }
        var t_hi = len;
        var s_hi = out.s_back;
        if (c.found) {
            t_hi = c.t;
            s_hi = P.iso_values[c.k];
        }
//#if MIXED
        if (t_hi > t_lo) {
//#if SHADING
            let vlit = lit_at(gradient(a + b * (t_lo + 0.5 * (t_hi - t_lo))), dir, vec3<f32>(0.0), false, false);
//#endif
            var opaque = true;
            for (var j = j0; j < j1; j += 1u) {
                var l = piece4(a, b, t_lo, s_lo, t_hi, s_hi, j);
//#if SHADING
                l = lit4(l, vlit, j, vec4<f32>(1.0));
//#endif
                compose_lanes(acc, j, l, lanes);
                opaque = opaque && opaque_lanes((*acc)[j], j, lanes);
            }
            if (opaque) {
                return out;
            }
        }
//#endif
        if (!c.found) {
            break;
        }
        out.hits += 1u;
        let sa = P.iso_opacity[c.k];
//#if SHADING
        let lit = lit_at(gradient(a + b * c.t), dir, vec3<f32>(0.0), false, true);
//#if SHADOWS
        let shadow = shadow_km(front + dir * c.t, -dir);
//#endif
//#endif
        var opaque = true;
        for (var j = j0; j < j1; j += 1u) {
            var l = layer4(sa * surface_r4(c.k, j), vec4<f32>(1.0 - sa));
//#if SHADING
//#if SHADOWS
            l = lit4(l, lit, j, shadow[j]);
//#else
            l = lit4(l, lit, j, vec4<f32>(1.0));
//#endif
//#endif
            compose_lanes(acc, j, l, lanes);
            opaque = opaque && opaque_lanes((*acc)[j], j, lanes);
        }
        if (opaque) {
            return out;
        }
        t_lo = c.t;
        s_lo = P.iso_values[c.k];
    }
    return out;
}
//#endif

@compute @workgroup_size(WORKGROUP_SIZE, WORKGROUP_SIZE, 1)
fn main(@builtin(global_invocation_id) invocation: vec3<u32>) {
    // The frame is cast in chunks of rows and columns (FrameParams::row_offset, col_offset).
    let gid = vec2<u32>(invocation.x + P.col_offset, invocation.y + P.row_offset);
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
        acc[j] = clear_stack4();
//#if DISPERSIVE
        n_prev[j] = vec4<f32>(1.0);
//#endif
    }
    var path: Path;
    path.leg = new_leg(ray.o, ray.d, 0u);
    path.steps = 0u;
    // Where the path meets the background, unless it ends opaque.
    var bg_pos = ray.o;
    var bg_dir = ray.d;
    var is_opaque = false;
//#if DISPERSIVE
    var packet = false;
//#endif
//#if ISO
    // The field's value at the current step's front, when known (refractive::Path::front), and surfaces so far.
    var s_front = 0.0;
    var front_known = false;
    var hits = 0u;
//#endif
    let hit = box_hit(ray.o, ray.d);
    if (hit.x <= hit.y) {
        let entry = ray.o + ray.d * hit.x;
        path.leg = new_leg(entry, ray.d, 0u);
        // The face the ray enters by is an interface with the air outside.
        let normal = entry_face(ray.o, ray.d, hit.x);
        if (any(normal != vec3<f32>(0.0))) {
            let tp0 = locate(sample_volume(to_tex(entry)));
//#if DISPERSIVE
            var glass = false;
            var n_face: array<vec4<f32>, BANDS4>;
            for (var j = 0u; j < BANDS4; j += 1u) {
                n_face[j] = ior4(tp0, j);
                glass = glass || any(abs(n_face[j] - 1.0) > vec4<f32>(SAME_INDEX));
            }
            if (glass) {
                let first = refract(ray.d, normal, 1.0, n_face[0].x);
                var shared_path = true;
                for (var band = 1u; band < BANDS; band += 1u) {
                    if (!same(first, refract(ray.d, normal, 1.0, n_face[band / 4u][band % 4u]))) {
                        shared_path = false;
                        break;
                    }
                }
                n_prev = n_face;
                if (shared_path) {
                    if (first.kind == REFRACTED) {
                        path.leg = new_leg(entry, first.d, 0u);
                    }
                } else {
                    for (var b = 0u; b < BANDS; b += 1u) {
                        let it = refract(ray.d, normal, 1.0, n_face[b / 4u][b % 4u]);
                        var leg = path.leg;
                        if (it.kind == REFRACTED) {
                            leg = new_leg(entry, it.d, 0u);
                        }
                        pk_set_leg(b, leg);
                    }
//#if ISO
                    pk_singles(0u, BANDS, 0u);
//#else
                    pk_end[0] = BANDS;
                    pk_steps[0] = 0u;
//#endif
                    packet = true;
                }
            }
//#else
            let n_face = ior[tp0.i].x + (ior[tp0.i + 1u].x - ior[tp0.i].x) * tp0.w;
            if (abs(n_face - 1.0) > SAME_INDEX) {
                let it = refract(ray.d, normal, 1.0, n_face);
                n_prev = n_face;
                if (it.kind == REFRACTED) {
                    path.leg = new_leg(entry, it.d, 0u);
                }
            }
//#endif
        }
        loop {
//#if DISPERSIVE
            if (packet) {
                break;
            }
//#endif
            if (path.steps >= P.max_steps) {
                bg_pos = leg_at(path.leg, 0u, 0.0);
                bg_dir = path.leg.dir;
                break;
            }
            var len = step_len(path.leg);
            if (len == 0.0) {
                // At the face the leg leaves by: out into the air, or totally reflected back inside.
//#if DISPERSIVE
                let first = refract(path.leg.dir, path.leg.normal, n_prev[0].x, 1.0);
                var shared_face = true;
                for (var band = 1u; band < BANDS; band += 1u) {
                    let other = refract(path.leg.dir, path.leg.normal, n_prev[band / 4u][band % 4u], 1.0);
                    if (!same(first, other)) {
                        shared_face = false;
                        break;
                    }
                }
                if (!shared_face) {
                    // The bands part here: each meets the face on its own.
                    for (var b = 0u; b < BANDS; b += 1u) {
                        pk_set_leg(b, path.leg);
                    }
                    pk_singles(0u, BANDS, path.steps);
                    packet = true;
                    break;
                }
//#else
                let first = refract(path.leg.dir, path.leg.normal, n_prev, 1.0);
//#endif
                let fs = face_step(path.leg, first);
                if (!fs.leaves) {
                    path.leg = fs.leg;
                    path.steps += 1u;
//#if ISO
                    front_known = false;
//#endif
                    continue;
                }
                bg_pos = exit_point(path.leg);
                bg_dir = fs.dir;
                break;
            }
            var p = to_tex(leg_at(path.leg, 0u, 0.5 * len / P.step_mm));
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
            if (len == P.step_mm && air) {
                let skip = empty_skip(path.leg, p, path.steps);
                if (skip > 0u) {
                    path.leg.along += skip;
                    path.steps += skip;
//#if ISO
                    front_known = false;
//#endif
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
            if (at_interface) {
                let g = gradient(p);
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
//#if ISO
                    pk_singles(0u, BANDS, path.steps);
//#else
                    pk_end[0] = BANDS;
                    pk_steps[0] = path.steps;
//#endif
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
                // The step goes on along the new direction, as far as the volume reaches.
                len = step_len(path.leg);
                p = to_tex(leg_at(path.leg, 0u, 0.5 * len / P.step_mm));
            }
            n_prev = n_cur;
//#if ISO
            let front = leg_at(path.leg, 0u, 0.0);
            if (!front_known) {
                s_front = sample_volume(to_tex(front));
            }
            let ss = surface_step(&acc, 0u, BANDS4, vec4<bool>(true), front, path.leg.dir, len, s_front, hits);
            s_front = ss.s_back;
            front_known = true;
            hits = ss.hits;
            var opaque = true;
            for (var j = 0u; j < BANDS4; j += 1u) {
                opaque = opaque && opaque4(acc[j], j);
            }
//#else
            // refractive::finish_step: the layer of this step (of len mm) along the possibly new direction.
//#if SHADING
            let lit = lit_at(gradient(p), path.leg.dir, vec3<f32>(0.0), false, false);
//#endif
            var opaque = true;
            for (var j = 0u; j < BANDS4; j += 1u) {
                var l: Layer4;
                if (len == P.step_mm) {
                    l = km_lookup(tp, j);
                } else {
                    l = partial_layer4(tp, j, len);
                }
//#if SHADING
                l = lit4(l, lit, j, vec4<f32>(1.0));
//#endif
                acc[j] = compose4(acc[j], l);
                opaque = opaque && opaque4(acc[j], j);
            }
//#endif
            path.leg.along += 1u;
            path.steps += 1u;
            if (opaque) {
                is_opaque = true;
                break;
            }
        }
    }
//#if DISPERSIVE
    if (packet) {
        // refractive::march_packet, depth first without a stack: packets are taken from the lowest band up; a
        // packet that halves goes on as its lower half, and its upper half waits as pk_end / pk_steps at its first
        // band until every band below it is done. A single band (and every band near a face) marches on its own,
        // as refractive::march does for one band, faces included.
        var lo = 0u;
        var rgb_p = vec3<f32>(0.0);
        loop {
            if (lo >= BANDS) {
                break;
            }
            let hi = pk_end[lo];
            var steps = pk_steps[lo];
            if (hi - lo == 1u) {
                let j = lo / 4u;
                let c = lo % 4u;
                let mask = lane_mask(c);
                var leg = pk_leg(lo);
                var n_b = n_prev[j][c];
                var end_pos = vec3<f32>(0.0);
                var end_dir = leg.dir;
                var opaque = false;
//#if ISO
                var s_b = 0.0;
                var known_b = false;
                var hits_b = hits;
//#endif
                loop {
                    if (steps >= P.max_steps) {
                        end_pos = leg_at(leg, 0u, 0.0);
                        end_dir = leg.dir;
                        break;
                    }
                    var len = step_len(leg);
                    if (len == 0.0) {
                        let fs = face_step(leg, refract(leg.dir, leg.normal, n_b, 1.0));
                        if (!fs.leaves) {
                            leg = fs.leg;
                            steps += 1u;
//#if ISO
                            known_b = false;
//#endif
                            continue;
                        }
                        end_pos = exit_point(leg);
                        end_dir = fs.dir;
                        break;
                    }
                    var p = to_tex(leg_at(leg, 0u, 0.5 * len / P.step_mm));
//#if ESS
                    if (len == P.step_mm && abs(n_b - 1.0) <= SAME_INDEX) {
                        let skip = empty_skip(leg, p, steps);
                        if (skip > 0u) {
                            leg.along += skip;
                            steps += skip;
//#if ISO
                            known_b = false;
//#endif
                            continue;
                        }
                    }
//#endif
                    let tp = locate(sample_volume(p));
                    let n_cur = ior4(tp, j)[c];
                    if (abs(n_cur - n_b) > SAME_INDEX) {
                        let bent = bend(leg, refract(leg.dir, gradient(p), n_b, n_cur));
                        leg = bent.leg;
                        if (bent.reflected) {
                            steps += 1u;
                            continue;
                        }
                        len = step_len(leg);
                        p = to_tex(leg_at(leg, 0u, 0.5 * len / P.step_mm));
                    }
                    n_b = n_cur;
//#if ISO
                    let front = leg_at(leg, 0u, 0.0);
                    if (!known_b) {
                        s_b = sample_volume(to_tex(front));
                    }
                    let ss = surface_step(&acc, j, j + 1u, mask, front, leg.dir, len, s_b, hits_b);
                    s_b = ss.s_back;
                    known_b = true;
                    hits_b = ss.hits;
//#else
//#if SHADING
                    let lit = lit_at(gradient(p), leg.dir, vec3<f32>(0.0), false, false);
//#endif
                    var l: Layer4;
                    if (len == P.step_mm) {
                        l = km_lookup(tp, j);
                    } else {
                        l = partial_layer4(tp, j, len);
                    }
//#if SHADING
                    l = lit4(l, lit, j, vec4<f32>(1.0));
//#endif
                    let composed = compose4(acc[j], l);
                    acc[j].r = select(acc[j].r, composed.r, mask);
                    acc[j].rb = select(acc[j].rb, composed.rb, mask);
                    acc[j].t = select(acc[j].t, composed.t, mask);
//#endif
                    leg.along += 1u;
                    steps += 1u;
                    let done = acc[j].t * acc[j].t <= KM_TERMINATION_INFLUENCE * (1.0 - acc[j].rb);
                    if (any(done & mask)) {
                        opaque = true;
                        break;
                    }
                }
                n_prev[j] = select(n_prev[j], vec4<f32>(n_b), mask);
                pk_set_leg(lo, leg);
                if (opaque) {
                    rgb_p += acc[j].r[c] * weight_rgb(lo);
                } else {
                    let r_g = background4(background_taps(end_pos, end_dir), j);
                    rgb_p += over_background4(acc[j], r_g)[c] * weight_rgb(lo);
                }
                lo = hi;
                continue;
            }
//#if ISO
            // Never reached: with surfaces every band marches on its own (pk_singles).
            lo = hi;
//#else
            let leader = (lo + hi - 1u) / 2u;
            let j0 = lo / 4u;
            let j1 = (hi + 3u) / 4u;
            var halved = false;
            var opaque = false;
            loop {
                if (steps >= P.max_steps) {
                    break;
                }
                if (near_a_face(lo, hi)) {
                    pk_singles(lo, hi, steps);
                    halved = true;
                    break;
                }
                if (!shares_samples(lo, hi, leader, 0u)) {
                    let mid = lo + (hi - lo) / 2u;
                    pk_end[lo] = mid;
                    pk_steps[lo] = steps;
                    pk_end[mid] = hi;
                    pk_steps[mid] = steps;
                    halved = true;
                    break;
                }
                let p = to_tex(pk_at(leader, 0u, 0.5));
//#if ESS
                // Skip empty bricks only as far as the bands still share samples, and no band passes its face.
                var air = true;
                for (var j = j0; j < j1; j += 1u) {
                    let clear = abs(n_prev[j] - 1.0) <= vec4<f32>(SAME_INDEX);
                    air = air && all(select(vec4<bool>(true), clear, lane_in(j, lo, hi)));
                }
                if (air) {
                    var skip = empty_skip(pk_leg(leader), p, steps);
                    for (var b = lo; b < hi; b += 1u) {
                        skip = min(skip, whole_steps_left(pk_leg(b)));
                    }
                    if (skip > 0u && shares_samples(lo, hi, leader, skip)) {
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
                var all_opaque = true;
                for (var j = j0; j < j1; j += 1u) {
                    let in_range = lane_in(j, lo, hi);
                    let s0 = band_step(4u * j, in_range.x, n_prev[j].x, n_cur[j].x, g);
                    let s1 = band_step(4u * j + 1u, in_range.y, n_prev[j].y, n_cur[j].y, g);
                    let s2 = band_step(4u * j + 2u, in_range.z, n_prev[j].z, n_cur[j].z, g);
                    let s3 = band_step(4u * j + 3u, in_range.w, n_prev[j].w, n_cur[j].w, g);
                    let take = vec4<bool>(s0.take, s1.take, s2.take, s3.take);
                    var l = km_lookup(tp, j);
//#if SHADING
                    l = lit_layer4(
                        l,
                        vec4<f32>(s0.lit.x, s1.lit.x, s2.lit.x, s3.lit.x),
                        vec4<f32>(s0.lit.y, s1.lit.y, s2.lit.y, s3.lit.y),
                        vec4<f32>(s0.lit.z, s1.lit.z, s2.lit.z, s3.lit.z),
                        j,
                        vec4<f32>(1.0)
                    );
//#endif
                    let composed = compose4(acc[j], l);
                    acc[j].r = select(acc[j].r, composed.r, take);
                    acc[j].rb = select(acc[j].rb, composed.rb, take);
                    acc[j].t = select(acc[j].t, composed.t, take);
                    n_prev[j] = select(n_prev[j], n_cur[j], take);
                    let done = acc[j].t * acc[j].t <= KM_TERMINATION_INFLUENCE * (1.0 - acc[j].rb);
                    all_opaque = all_opaque && all(done | !in_range);
                }
                steps += 1u;
                if (all_opaque) {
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
                    let r_g = background4(background_taps(pk_at(b, 0u, 0.0), pk_dir[b]), j);
                    rgb_p += over_background4(acc[j], r_g)[c] * weight_rgb(b);
                }
            }
            lo = hi;
//#endif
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
        let bt = background_taps(bg_pos, bg_dir);
        for (var j = 0u; j < BANDS4; j += 1u) {
            rgb += to_rgb4(over_background4(acc[j], background4(bt, j)), j);
        }
    }
    store_rgb(gid.x, gid.y, rgb);
}
