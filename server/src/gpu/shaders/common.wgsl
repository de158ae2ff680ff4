// Ray set-up, box intersection, volume sampling, shading and output: shared by every variant.

struct Ray {
    o: vec3<f32>,
    d: vec3<f32>,
}

// Pixel centre mapped to [-1, 1]; y grows downwards in the image, so `up` is subtracted.
fn ray_for_pixel(px: u32, py: u32) -> Ray {
    let u = 2.0 * (f32(px) + 0.5) / f32(P.width) - 1.0;
    let v = 2.0 * (f32(py) + 0.5) / f32(P.height) - 1.0;
    let offset = u * P.right - v * P.up;
    var r: Ray;
    if (P.ortho != 0u) {
        r.o = P.eye + offset;
        r.d = normalize(P.forward);
    } else {
        r.o = P.eye;
        r.d = normalize(P.forward + offset);
    }
    return r;
}

// 1/d without infinities: zero components become +-1e20 so slab tests stay finite.
fn safe_inv(d: vec3<f32>) -> vec3<f32> {
    let tiny = vec3<f32>(1e-20);
    let signed_tiny = select(-tiny, tiny, d >= vec3<f32>(0.0));
    return 1.0 / select(d, signed_tiny, abs(d) < tiny);
}

// (t_enter, t_exit) of the volume box; t_enter is clamped to 0 (eye inside the box).
fn box_hit(o: vec3<f32>, inv_d: vec3<f32>) -> vec2<f32> {
    let t0 = (P.box_min - o) * inv_d;
    let t1 = (P.box_min + P.box_extent - o) * inv_d;
    let tn = min(t0, t1);
    let tf = max(t0, t1);
    return vec2<f32>(max(max(tn.x, tn.y), max(tn.z, 0.0)), min(tf.x, min(tf.y, tf.z)));
}

fn to_tex(p: vec3<f32>) -> vec3<f32> {
    return (p - P.box_min) / P.box_extent;
}

fn sample_tc(tc: vec3<f32>) -> f32 {
    return textureSampleLevel(vol_tex, vol_samp, tc, 0.0).r;
}

fn sample_scalar(p: vec3<f32>) -> f32 {
    return sample_tc(to_tex(p));
}

// Table position of a normalised scalar: entries e0, e1 and the weight of e1.
struct TablePos {
    e0: u32,
    e1: u32,
    f: f32,
}

fn table_pos(s: f32, entries: u32) -> TablePos {
    let x = clamp(s, 0.0, 1.0) * f32(entries - 1u);
    var tp: TablePos;
    tp.e0 = min(u32(x), entries - 1u);
    tp.e1 = min(tp.e0 + 1u, entries - 1u);
    tp.f = x - f32(tp.e0);
    return tp;
}

// NaN -> 0 by bit pattern (a `x != x` test may be folded away), then clamp to [0, 1] (inf saturates).
fn sanitize(x: f32) -> f32 {
    let is_nan = (bitcast<u32>(x) & 0x7fffffffu) > 0x7f800000u;
    return select(clamp(x, 0.0, 1.0), 0.0, is_nan);
}

// IEC 61966-2-1 transfer curve.
fn srgb_encode(c: f32) -> f32 {
    return select(1.055 * pow(max(c, 1e-10), 1.0 / 2.4) - 0.055, 12.92 * c, c <= 0.0031308);
}

fn quantize8(c: f32) -> u32 {
    return min(u32(srgb_encode(sanitize(c)) * 255.0 + 0.5), 255u);
}

// Output texel: R | G << 8 | B << 16 | A << 24, i.e. RGBA8 bytes in little-endian memory order.
fn store_rgb(px: u32, py: u32, rgb: vec3<f32>) {
    let packed = quantize8(rgb.r) | (quantize8(rgb.g) << 8u) | (quantize8(rgb.b) << 16u) | 0xff000000u;
    textureStore(out_img, vec2<i32>(i32(px), i32(py)), vec4<u32>(packed, 0u, 0u, 0u));
}

fn background_index(px: u32, py: u32) -> u32 {
    return select(0u, py * P.width + px, P.bg_is_image != 0u);
}
