// Kubelka-Munk layers and stacks (render::spectral::Stack), BANDS bands as BANDS4 vec4 lanes. Padding lanes read
// R = 0, T = 1 from the packed table and have zero colour weight and background; they are masked out of the
// opacity test.

struct Layer4 {
    r: vec4<f32>,
    t: vec4<f32>,
}

// Stack::add_layer.
fn compose4(acc: Layer4, l: Layer4) -> Layer4 {
    let den = max((1.0 - acc.r) + acc.r * (1.0 - l.r), vec4<f32>(MIN_POSITIVE));
    var out: Layer4;
    out.r = min(acc.r + acc.t * acc.t * l.r / den, vec4<f32>(1.0));
    out.t = acc.t * l.t / den;
    return out;
}

// Stack::over_background.
fn over_background4(acc: Layer4, rb: vec4<f32>) -> vec4<f32> {
    let den = max((1.0 - acc.r) + acc.r * (1.0 - rb), vec4<f32>(MIN_POSITIVE));
    return clamp(acc.r + acc.t * acc.t * rb / den, vec4<f32>(0.0), vec4<f32>(1.0));
}

// Lanes of group j that hold a real band.
fn lane_valid(j: u32) -> vec4<bool> {
    return vec4<u32>(4u * j) + vec4<u32>(0u, 1u, 2u, 3u) < vec4<u32>(BANDS);
}

// Largest transmittance over the real bands of group j (Stack::is_opaque compares it with the threshold).
fn max_t4(t: vec4<f32>, j: u32) -> f32 {
    let m = select(vec4<f32>(0.0), t, lane_valid(j));
    return max(max(m.x, m.y), max(m.z, m.w));
}

fn to_rgb4(r: vec4<f32>, j: u32) -> vec3<f32> {
    return vec3<f32>(dot(r, weights[j]), dot(r, weights[BANDS4 + j]), dot(r, weights[2u * BANDS4 + j]));
}

// KmTable::lookup's `locate`: lower entry and weight of the upper one.
struct Tpos {
    i: u32,
    w: f32,
}

fn locate(v: f32) -> Tpos {
    let last = P.entries - 1u;
    var pos = 0.0;
    if (v > 0.0) {
        pos = min(v, 1.0) * f32(last);
    }
    var tp: Tpos;
    tp.i = min(u32(floor(pos)), last - 1u);
    tp.w = clamp(pos - f32(tp.i), 0.0, 1.0);
    return tp;
}

// Entry e, lane group j of the packed table: unpack2x16float gives (R, 1 - T).
fn km_entry(e: u32, j: u32) -> Layer4 {
    let w = km_table[e * BANDS4 + j];
    let a = unpack2x16float(w.x);
    let b = unpack2x16float(w.y);
    let c = unpack2x16float(w.z);
    let d = unpack2x16float(w.w);
    var l: Layer4;
    l.r = vec4<f32>(a.x, b.x, c.x, d.x);
    l.t = 1.0 - vec4<f32>(a.y, b.y, c.y, d.y);
    return l;
}

// KmTable::lookup for lane group j.
fn km_lookup(tp: Tpos, j: u32) -> Layer4 {
    let l0 = km_entry(tp.i, j);
    let l1 = km_entry(tp.i + 1u, j);
    var l: Layer4;
    l.r = l0.r + (l1.r - l0.r) * tp.w;
    l.t = l0.t + (l1.t - l0.t) * tp.w;
    return l;
}

// Background reflectance of lane group j where the ray (origin, dir) meets the background plane.
struct BgTaps {
    t: Taps,
    hit: bool,
}

fn background_taps(origin: vec3<f32>, dir: vec3<f32>) -> BgTaps {
    let h = plane_hit(origin, dir);
    var out: BgTaps;
    out.hit = h.z != 0.0;
    if (out.hit) {
        out.t = bilinear(h.x, h.y);
    }
    return out;
}

// SpectralBackground::sample_into (or the mean, stored after the texels) for lane group j.
fn background4(bt: BgTaps, j: u32) -> vec4<f32> {
    if (!bt.hit) {
        return bg_spec[P.bg_width * P.bg_height * BANDS4 + j];
    }
    var acc = vec4<f32>(0.0);
    for (var k = 0u; k < 4u; k += 1u) {
        acc += bg_spec[bt.t.idx[k] * BANDS4 + j] * bt.t.w[k];
    }
    return acc;
}
