// Refractive mode (render::refractive): the bands march as one bundle; where the index changes the ray refracts or
// is totally reflected about the gradient. The DISPERSIVE variant keeps an index per band and, where the bands
// leave an interface in different directions, splits: every band continues alone from the saved state. Without
// DISPERSIVE the index is the same in every band, so the bundle never splits and one index per entry suffices.
// Positions are `origin + dir * ((along + fraction) * step)`, computed afresh rather than accumulated.

const SAME_INDEX: f32 = 1e-6;
const SAME_DIRECTION: f32 = 1e-6;
const REFRACTED: u32 = 0u;
const REFLECTED: u32 = 1u;
const NO_INTERFACE: u32 = 2u;

struct Path {
    origin: vec3<f32>,
    dir: vec3<f32>,
    along: u32,
    reflections: u32,
    steps: u32,
}

// Path::at.
fn path_at(path: Path, fraction: f32) -> vec3<f32> {
    return path.origin + path.dir * ((f32(path.along) + fraction) * P.step_mm);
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
    path: Path,
    reflected: bool,
}

// refractive::bend: turns the path at an interface; a reflection below the cap keeps the old medium.
fn bend(path: Path, it: Interaction) -> Bent {
    var out: Bent;
    out.path = path;
    out.reflected = false;
    if (it.kind == REFLECTED && path.reflections < P.max_reflections) {
        out.path.reflections += 1u;
        out.reflected = true;
    } else if (it.kind != REFRACTED) {
        return out;
    }
    // The new straight piece starts where the bend happens.
    out.path.origin = path_at(path, 0.0);
    out.path.along = 0u;
    out.path.dir = it.d;
    return out;
}

//#if ESS
// Steps to skip when the sample p lies in an empty brick (clear air): to the first whose midpoint leaves it.
fn ess_skip(path: Path, p: vec3<f32>) -> u32 {
    let brick = empty_brick_at(p);
    if (brick.w == 0u) {
        return 0u;
    }
    let start = path_at(path, 0.0);
    let a = to_tex(start);
    let exit = brick_exit(brick.xyz, a, to_tex(start + path.dir) - a);
    return clamp_steps(ceil(exit / P.step_mm - 0.5), P.max_steps - path.steps);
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

// One band's path after a split.
struct One {
    path: Path,
    n_prev: f32,
    r: f32,
    t: f32,
}

// refractive::finish_step for one band.
fn finish_one(one_in: One, tp: Tpos, p: vec3<f32>, band: u32, g: vec3<f32>) -> One {
    var one = one_in;
    let l = km_lookup(tp, band / 4u);
    var r_l = l.r[band % 4u];
    let t_l = l.t[band % 4u];
//#if SHADING
    r_l *= shading_factor(g, one.path.dir);
//#endif
    let den = max((1.0 - one.r) + one.r * (1.0 - r_l), MIN_POSITIVE);
    one.r = min(one.r + one.t * one.t * r_l / den, 1.0);
    one.t = one.t * t_l / den;
    one.path.along += 1u;
    one.path.steps += 1u;
    return one;
}

// refractive::march for the single band `band`, to its final reflectance (it never splits again).
fn march_one(one_in: One, band: u32) -> f32 {
    var one = one_in;
    let j = band / 4u;
    let c = band % 4u;
    loop {
        if (one.path.steps >= P.max_steps) {
            break;
        }
        let p = to_tex(path_at(one.path, 0.5));
        if (!inside_unit_cube(p)) {
            break;
        }
//#if ESS
        if (abs(one.n_prev - 1.0) <= SAME_INDEX) {
            let skip = ess_skip(one.path, p);
            if (skip > 0u) {
                one.path.along += skip;
                one.path.steps += skip;
                continue;
            }
        }
//#endif
        let tp = locate(sample_volume(p));
        let n_cur = ior4(tp, j)[c];
        var g = vec3<f32>(0.0);
        var have_g = false;
        if (abs(n_cur - one.n_prev) > SAME_INDEX) {
            g = gradient(p);
            have_g = true;
            let bent = bend(one.path, refract(one.path.dir, g, one.n_prev, n_cur));
            one.path = bent.path;
            if (bent.reflected) {
                // Totally reflected: the ray stays in its medium and never enters the sampled one.
                one.path.steps += 1u;
                continue;
            }
        }
        one.n_prev = n_cur;
//#if SHADING
        if (!have_g) {
            g = gradient(p);
        }
//#endif
        one = finish_one(one, tp, p, band, g);
        if (one.t < P.min_transmittance) {
            return one.r;
        }
    }
    // refractive::background for this band.
    let bt = background_taps(path_at(one.path, 0.0), one.path.dir);
    let r_b = background4(bt, j)[c];
    let den = max((1.0 - one.r) + one.r * (1.0 - r_b), MIN_POSITIVE);
    return clamp(one.r + one.t * one.t * r_b / den, 0.0, 1.0);
}
//#endif

@compute @workgroup_size(8, 8, 1)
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
    path.origin = ray.o;
    path.dir = ray.d;
    path.along = 0u;
    path.reflections = 0u;
    path.steps = 0u;
    var is_opaque = false;
    let hit = box_hit(ray.o, ray.d);
    if (hit.x <= hit.y) {
        path.origin = ray.o + ray.d * hit.x;
        loop {
            if (path.steps >= P.max_steps) {
                break;
            }
            let p = to_tex(path_at(path, 0.5));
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
                let skip = ess_skip(path, p);
                if (skip > 0u) {
                    path.along += skip;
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
                let first = refract(path.dir, g, n_prev[0].x, n_cur[0].x);
                var shared_path = true;
                for (var band = 1u; band < BANDS; band += 1u) {
                    let other = refract(path.dir, g, n_prev[band / 4u][band % 4u], n_cur[band / 4u][band % 4u]);
                    if (!same(first, other)) {
                        shared_path = false;
                        break;
                    }
                }
                if (!shared_path) {
                    var rgb = vec3<f32>(0.0);
                    for (var band = 0u; band < BANDS; band += 1u) {
                        let j = band / 4u;
                        let c = band % 4u;
                        var one: One;
                        one.n_prev = n_prev[j][c];
                        one.r = acc[j].r[c];
                        one.t = acc[j].t[c];
                        let bent = bend(path, refract(path.dir, g, one.n_prev, n_cur[j][c]));
                        one.path = bent.path;
                        if (bent.reflected) {
                            one.path.steps += 1u;
                        } else {
                            one.n_prev = n_cur[j][c];
                            one = finish_one(one, tp, p, band, g);
                        }
                        rgb += march_one(one, band) * weight_rgb(band);
                    }
                    store_rgb(gid.x, gid.y, rgb);
                    return;
                }
                let bent = bend(path, first);
//#else
                let bent = bend(path, refract(path.dir, g, n_prev, n_cur));
//#endif
                path = bent.path;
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
            f = shading_factor(g, path.dir);
//#endif
            var tmax = 0.0;
            for (var j = 0u; j < BANDS4; j += 1u) {
                var l = km_lookup(tp, j);
                l.r *= f;
                acc[j] = compose4(acc[j], l);
                tmax = max(tmax, max_t4(acc[j].t, j));
            }
            path.along += 1u;
            path.steps += 1u;
            if (tmax < P.min_transmittance) {
                is_opaque = true;
                break;
            }
        }
    }
    var rgb = vec3<f32>(0.0);
    if (is_opaque) {
        for (var j = 0u; j < BANDS4; j += 1u) {
            rgb += to_rgb4(acc[j].r, j);
        }
    } else {
        let bt = background_taps(path_at(path, 0.0), path.dir);
        for (var j = 0u; j < BANDS4; j += 1u) {
            rgb += to_rgb4(over_background4(acc[j], background4(bt, j)), j);
        }
    }
    store_rgb(gid.x, gid.y, rgb);
}
