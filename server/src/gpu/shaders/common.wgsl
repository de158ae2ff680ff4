// Ray set-up, box intersection, volume sampling, background, shading and output: shared by every variant.
// Each function mirrors its CPU counterpart in spectravol_shared (named in the comment) operation by operation,
// so that both round alike. The generated header (shaders/mod.rs) declares the constants the Rust side owns:
// WORKGROUP_SIZE, BIG (the stand-in for f32::INFINITY), and where used MIN_POSITIVE, SAME_INDEX, SAME_DIRECTION.

struct Ray {
    o: vec3<f32>,
    d: vec3<f32>,
}

fn is_finite(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}

fn is_nan(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7fffffffu) > 0x7f800000u;
}

fn is_finite3(v: vec3<f32>) -> bool {
    return is_finite(v.x) && is_finite(v.y) && is_finite(v.z);
}

// glam's normalize: v * (1 / |v|).
fn unit(v: vec3<f32>) -> vec3<f32> {
    return v * (1.0 / sqrt(dot(v, v)));
}

// CameraBasis::ray.
fn ray_for_pixel(px: u32, py: u32) -> Ray {
    let sx = 2.0 * (f32(px) + 0.5) / f32(P.width) - 1.0;
    let sy = 1.0 - 2.0 * (f32(py) + 0.5) / f32(P.height);
    let offset = P.right * sx + P.up * sy;
    var r: Ray;
    if (P.ortho != 0u) {
        r.o = P.eye + offset;
        r.d = P.forward;
    } else {
        r.o = P.eye;
        r.d = unit(P.forward + offset);
    }
    return r;
}

// volume::intersect_box: (t_near, t_far), t_near >= 0; x > y means a miss.
fn box_hit(o: vec3<f32>, d: vec3<f32>) -> vec2<f32> {
    let hi = 0.5 * P.extent;
    let lo = -hi;
    var t_near = 0.0;
    var t_far = BIG;
    for (var a = 0u; a < 3u; a += 1u) {
        if (d[a] == 0.0) {
            if (o[a] < lo[a] || o[a] > hi[a]) {
                return vec2<f32>(1.0, 0.0);
            }
            continue;
        }
        let inv = 1.0 / d[a];
        let t0 = (lo[a] - o[a]) * inv;
        let t1 = (hi[a] - o[a]) * inv;
        t_near = max(t_near, min(t0, t1));
        t_far = min(t_far, max(t0, t1));
    }
    if (t_near <= t_far && t_far < BIG) {
        return vec2<f32>(t_near, t_far);
    }
    return vec2<f32>(1.0, 0.0);
}

// Scene::segments.
fn segment_count(t0: f32, t1: f32) -> u32 {
    return segment_count_of(t0, t1, P.step_mm);
}

// Scene::segments_of: segments of dt mm.
fn segment_count_of(t0: f32, t1: f32, dt: f32) -> u32 {
    let n = ceil((t1 - t0) / dt);
    if (is_finite(n) && n > 0.0) {
        return u32(min(n, f32(P.max_steps)));
    }
    return 0u;
}

// Scene::last_segment_mm: the length of the last of n segments, in (0, step]; a whole step within the tolerance.
fn last_segment(t0: f32, t1: f32, n: u32) -> f32 {
    return last_segment_of(t0, t1, n, P.step_mm);
}

// Scene::last_segment_of: the same for segments of dt mm.
fn last_segment_of(t0: f32, t1: f32, n: u32, dt: f32) -> f32 {
    if (n == 0u) {
        return dt;
    }
    let len = (t1 - t0) - f32(n - 1u) * dt;
    if (!is_finite(len) || len >= dt * (1.0 - PARTIAL_SEGMENT_TOLERANCE)) {
        return dt;
    }
    return max(len, 0.0);
}

// The largest whole number index_of takes: 2^23 - 1.
const INDEX_MAX: f32 = 8388607.0;

// u32(x) for a whole number x in [0, INDEX_MAX] (floored and clamped, not NaN): 2^23 + x is exact in f32, and its
// bits are 0x4b000000 + x. Three vector instructions on llvmpipe, whose f32 -> integer conversions (WGSL's, which
// saturate) take five scalar instructions per invocation: a 64-bit conversion and a clamp of each lane.
fn index_of(x: f32) -> u32 {
    return bitcast<u32>(x + 8388608.0) - 0x4b000000u;
}

fn index3_of(x: vec3<f32>) -> vec3<u32> {
    return bitcast<vec3<u32>>(x + vec3<f32>(8388608.0)) - vec3<u32>(0x4b000000u);
}

// A float step count (whole) clamped to [0, cap] before the conversion, so inf and NaN cannot overflow it; past
// INDEX_MAX steps it is cut there (the ray then jumps less far, and looks again).
fn clamp_steps(x: f32, cap: u32) -> u32 {
    return index_of(clamp(x, 0.0, min(f32(cap), INDEX_MAX)));
}

// Volume::world_to_texture.
fn to_tex(p: vec3<f32>) -> vec3<f32> {
    return p / P.extent + 0.5;
}

// volume::axis_taps: (i0, i1, weight of i1) along one axis of n texels, clamp to edge, NaN -> 0.
fn axis_taps(t: f32, n: u32) -> vec3<f32> {
    var u = t * f32(n) - 0.5;
    if (is_nan(u)) {
        u = 0.0;
    }
    let f = floor(u);
    let last = f32(n - 1u);
    return vec3<f32>(clamp(f, 0.0, last), clamp(f + 1.0, 0.0, last), u - f);
}

// The CPU's a (1 - w) + b w; where a == b exactly a, as the CPU gets it, even when the compiler fuses the
// multiply-adds: a constant region then has an exactly zero gradient on both, so refraction never bends about
// rounding noise. (a + (b - a) w would be exact there too but rounds differently from the CPU at sharp edges.)
fn lerp_taps(a: f32, b: f32, w: f32) -> f32 {
    return select(a * (1.0 - w) + b * w, a, a == b);
}

fn lerp_taps3(a: vec3<f32>, b: vec3<f32>, w: f32) -> vec3<f32> {
    return select(a * (1.0 - w) + b * w, a, a == b);
}

//#if HW_FILTER
fn voxel(x: f32, y: f32, z: f32) -> f32 {
    // Unfiltered loads of the R8Unorm / R16Unorm (or normalised R32Float) texel: exactly the CPU's value.
    return textureLoad(volume_tex, vec3<u32>(index_of(x), index_of(y), index_of(z)), 0).x;
}

// Filtering::Hardware: the linear sampler, clamp-to-edge, one fetch; its weights have the hardware's sub-texel
// precision (8 bits on most GPUs and on lavapipe), not the CPU's f32. Coordinates as Volume::sample (texel centres at
// (i + 0.5) / n).
fn sample_volume(p: vec3<f32>) -> f32 {
    return textureSampleLevel(volume_tex, volume_sampler, p, 0.0).x;
}
//#else
// Texel (x, y, z) of the R32Uint pairs (resources::volume_pairs): the raw values of voxel (x, y, z) (low half) and
// of its +x neighbour (high half; the voxel itself on the last column), normalised as the CPU does
// (f32(raw) * VoxelData::normalising_scale, exactly).
fn voxel_pair(x: f32, y: f32, z: f32) -> vec2<f32> {
    let w = textureLoad(volume_tex, vec3<u32>(index_of(x), index_of(y), index_of(z))).x;
    return vec2<f32>(f32(w & 0xffffu), f32(w >> 16u)) * P.value_scale;
}

fn voxel(x: f32, y: f32, z: f32) -> f32 {
    return voxel_pair(x, y, z).x;
}

// Volume::sample: trilinear by hand (full f32 weights, unlike fixed-point texture filtering), from four pairs in
// place of eight texels. Where both x taps are one texel (clamped at a face) the pair's second value is a
// neighbour's: the first is taken twice, as the CPU does.
fn sample_volume(p: vec3<f32>) -> f32 {
    let tx = axis_taps(p.x, P.dims.x);
    let ty = axis_taps(p.y, P.dims.y);
    let tz = axis_taps(p.z, P.dims.z);
    let one = tx.x == tx.y;
    let q00 = voxel_pair(tx.x, ty.x, tz.x);
    let q10 = voxel_pair(tx.x, ty.y, tz.x);
    let q01 = voxel_pair(tx.x, ty.x, tz.y);
    let q11 = voxel_pair(tx.x, ty.y, tz.y);
    let c00 = lerp_taps(q00.x, select(q00.y, q00.x, one), tx.z);
    let c10 = lerp_taps(q10.x, select(q10.y, q10.x, one), tx.z);
    let c01 = lerp_taps(q01.x, select(q01.y, q01.x, one), tx.z);
    let c11 = lerp_taps(q11.x, select(q11.y, q11.x, one), tx.z);
    let c0 = lerp_taps(c00, c10, ty.z);
    let c1 = lerp_taps(c01, c11, ty.z);
    return lerp_taps(c0, c1, tz.z);
}
//#endif

// BackgroundPlane::hit: (u, v, 1) where the ray meets the plane, (0, 0, 0) when it never does.
fn plane_hit(origin: vec3<f32>, dir: vec3<f32>) -> vec3<f32> {
    let along = dot(dir, P.bg_forward);
    if (along <= 1e-6) {
        return vec3<f32>(0.0);
    }
    let t = (P.bg_distance - dot(origin - P.bg_eye, P.bg_forward)) / along;
    let p = origin + dir * max(t, 0.0) - (P.bg_eye + P.bg_forward * P.bg_distance);
    let u = dot(p, P.bg_right_half) / max(dot(P.bg_right_half, P.bg_right_half), 1e-30);
    let v = dot(p, P.bg_up_half) / max(dot(P.bg_up_half, P.bg_up_half), 1e-30);
    let uv = vec2<f32>(0.5 * (u + 1.0), 0.5 * (1.0 - v));
    if (is_finite(uv.x) && is_finite(uv.y)) {
        return vec3<f32>(uv, 1.0);
    }
    return vec3<f32>(0.0);
}

// background::bilinear: the four texel indices and their weights.
struct Taps {
    idx: vec4<u32>,
    w: vec4<f32>,
}

fn bilinear(u: f32, v: f32) -> Taps {
    let w = f32(P.bg_width);
    let h = f32(P.bg_height);
    let x = clamp(u * w - 0.5, 0.0, w - 1.0);
    let y = clamp(v * h - 0.5, 0.0, h - 1.0);
    let x0 = u32(floor(x));
    let y0 = u32(floor(y));
    let x1 = min(x0 + 1u, P.bg_width - 1u);
    let y1 = min(y0 + 1u, P.bg_height - 1u);
    let fx = x - f32(x0);
    let fy = y - f32(y0);
    var t: Taps;
    t.idx = vec4<u32>(y0 * P.bg_width + x0, y0 * P.bg_width + x1, y1 * P.bg_width + x0, y1 * P.bg_width + x1);
    t.w = vec4<f32>((1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy);
    return t;
}

//#if SHADING
// shading::phong: x^p, 0 at x = 0 whatever p.
fn phong(x: f32, p: f32) -> f32 {
    if (x > 0.0) {
        return exp2(p * log2(x));
    }
    return 0.0;
}

// shading::Lit::at: (ambient, direct, specular) of a sample with gradient g on a ray along unit dir, lit from unit
// l when `directional` (else the headlight, -dir); `surface` forces full shading (isosurfaces).
fn lit_at(g: vec3<f32>, dir: vec3<f32>, l_dir: vec3<f32>, directional: bool, surface: bool) -> vec3<f32> {
    let len = sqrt(dot(g, g));
    if (!is_finite(len) || !(len > 0.0)) {
        return vec3<f32>(P.ambient, 1.0 - P.ambient, 0.0);
    }
    var w = 1.0;
    if (!surface) {
        w = clamp(len * P.min_spacing / P.surface_gradient, 0.0, 1.0);
    }
    let n = g / len;
    var l = -dir;
    if (directional) {
        l = l_dir;
    }
    let c = min(abs(dot(n, l)), 1.0);
    var ch = c;
    if (directional) {
        let h = l - dir;
        let hl = sqrt(dot(h, h));
        ch = 0.0;
        if (hl > 1e-6) {
            ch = min(abs(dot(n, h) / hl), 1.0);
        }
    }
    return vec3<f32>(
        P.ambient,
        (1.0 - w) * (1.0 - P.ambient) + w * P.diffuse * c,
        w * P.specular * phong(ch, P.shininess)
    );
}

// The scene's light at a sample on a ray along dir (volume samples; surface = true for isosurfaces).
fn scene_lit(g: vec3<f32>, dir: vec3<f32>, surface: bool) -> vec3<f32> {
    return lit_at(g, dir, P.light_dir, P.headlight == 0u, surface);
}
//#endif

// Color::to_srgb8 with GamutMapping::Clip after render::sanitize: non-finite -> 0, clamp, sRGB curve,
// round half up.
fn encode8(c: f32) -> u32 {
    let v = select(0.0, clamp(c, 0.0, 1.0), is_finite(c));
    let e = select(1.055 * pow(v, 1.0 / 2.4) - 0.055, 12.92 * v, v <= 0.0031308);
    return u32(clamp(floor(e * 255.0 + 0.5), 0.0, 255.0));
}

// Output texel: R | G << 8 | B << 16 | A << 24, i.e. RGBA8 bytes in little-endian memory order.
fn store_rgb(px: u32, py: u32, rgb: vec3<f32>) {
    let packed = encode8(rgb.r) | (encode8(rgb.g) << 8u) | (encode8(rgb.b) << 16u) | 0xff000000u;
    textureStore(out_img, vec2<i32>(i32(px), i32(py)), vec4<u32>(packed, 0u, 0u, 0u));
}
