// Kubelka-Munk layers and stacks (render::spectral::Stack), BANDS bands as BANDS4 vec4 lanes. Padding lanes read
// R = 0, T = 1 from the packed table and have zero colour weight and background; they are masked out of the
// opacity test.

// A layer or segment: reflectance seen from the front (r) and from behind (rb), transmittance (t).
struct Layer4 {
    r: vec4<f32>,
    rb: vec4<f32>,
    t: vec4<f32>,
}

// A homogeneous layer, the same from both sides.
fn layer4(r: vec4<f32>, t: vec4<f32>) -> Layer4 {
    var l: Layer4;
    l.r = r;
    l.rb = r;
    l.t = t;
    return l;
}

fn clear_stack4() -> Layer4 {
    return layer4(vec4<f32>(0.0), vec4<f32>(1.0));
}

// Stack::add_segment: the segment l behind the stack acc, exactly (P.km_exact = 1: the stack's back reflectance
// meets what l reflects) or as the paper's eq. (1) (the stack treated as symmetric). The denominator is floored at
// max(T, T_l), as on the CPU.
fn compose4(acc: Layer4, l: Layer4) -> Layer4 {
    let den = max(max((1.0 - acc.rb) + acc.rb * (1.0 - l.r), max(acc.t, l.t)), vec4<f32>(MIN_POSITIVE));
    let inv = 1.0 / den;
    var out: Layer4;
    out.r = min(acc.r + acc.t * acc.t * l.r * inv, vec4<f32>(1.0));
    out.rb = select(out.r, min(l.rb + l.t * l.t * acc.rb * inv, vec4<f32>(1.0)), P.km_exact != 0u);
    out.t = acc.t * l.t * inv;
    return out;
}

// Stack::over_background.
fn over_background4(acc: Layer4, rg: vec4<f32>) -> vec4<f32> {
    let g = clamp(rg, vec4<f32>(0.0), vec4<f32>(1.0));
    let den = max(max((1.0 - acc.rb) + acc.rb * (1.0 - g), acc.t), vec4<f32>(MIN_POSITIVE));
    return clamp(acc.r + acc.t * acc.t * g / den, vec4<f32>(0.0), vec4<f32>(1.0));
}

// Stack::is_opaque for the real bands of group j: nothing behind can change them by more than the bound.
fn opaque4(acc: Layer4, j: u32) -> bool {
    let done = acc.t * acc.t <= KM_TERMINATION_INFLUENCE * (1.0 - acc.rb);
    return all(done | !lane_valid(j));
}

//#if SHADING
// shading::lit_reflectance in lanes, from both sides: R' = min(f R + spec (1 - T), 1 - T), never below 0, with
// f = ambient + E S direct and spec = E S specular per lane (E: the light's spectrum, light_tab[j]; S: `shadow`).
fn lit_layer4(l: Layer4, amb: vec4<f32>, direct: vec4<f32>, spec: vec4<f32>, j: u32, shadow: vec4<f32>) -> Layer4 {
    let es = light_tab[j] * shadow;
    let f = amb + es * direct;
    let hl = es * spec;
    let opacity = max(1.0 - l.t, vec4<f32>(0.0));
    var out = l;
    out.r = max(min(f * l.r + hl * opacity, opacity), vec4<f32>(0.0));
    out.rb = max(min(f * l.rb + hl * opacity, opacity), vec4<f32>(0.0));
    return out;
}

// lit_layer4 with one lighting (ambient, direct, specular) for every lane.
fn lit4(l: Layer4, lit: vec3<f32>, j: u32, shadow: vec4<f32>) -> Layer4 {
    return lit_layer4(l, vec4<f32>(lit.x), vec4<f32>(lit.y), vec4<f32>(lit.z), j, shadow);
}
//#endif

// optics::km::layer, the stable form, in vec4 lanes (K, S in 1/mm, d in mm; inputs are table values, finite and
// non-negative).
fn km_layer4(k: vec4<f32>, s: vec4<f32>, d: f32) -> Layer4 {
    let x = sqrt(k) * sqrt(k + s + s) * d;
    let x2 = x * x;
    let series = 1.0 - x2 / 3.0 + x2 * x2 * (2.0 / 15.0);
    let t = select(tanh(x) / x, series, x < vec4<f32>(1e-3));
    let e = exp(-x);
    let sech = (e + e) / (1.0 + e * e);
    let dt = d * t;
    let den = 1.0 + (k + s) * dt;
    var r = clamp(s * dt / den, vec4<f32>(0.0), vec4<f32>(1.0));
    var tr = clamp(sech / den, vec4<f32>(0.0), vec4<f32>(1.0));
    // The exact limits, as the CPU takes them: pure absorber (Beer-Lambert), pure scatterer, nothing.
    let absorber = s == vec4<f32>(0.0);
    let scatterer = k == vec4<f32>(0.0);
    r = select(r, vec4<f32>(0.0), absorber);
    tr = select(tr, clamp(exp(-k * d), vec4<f32>(0.0), vec4<f32>(1.0)), absorber);
    let sd = s * d;
    r = select(r, clamp(sd / (1.0 + sd), vec4<f32>(0.0), vec4<f32>(1.0)), scatterer & !absorber);
    tr = select(tr, clamp(1.0 / (1.0 + sd), vec4<f32>(0.0), vec4<f32>(1.0)), scatterer & !absorber);
    return layer4(r, tr);
}

// Lanes of group j that hold a real band.
fn lane_valid(j: u32) -> vec4<bool> {
    return vec4<u32>(4u * j) + vec4<u32>(0u, 1u, 2u, 3u) < vec4<u32>(BANDS);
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
    return locate_in(v, P.entries);
}

fn locate_in(v: f32, entries: u32) -> Tpos {
    let last = entries - 1u;
    var pos = 0.0;
    if (v > 0.0) {
        pos = min(v, 1.0) * f32(last);
    }
    var tp: Tpos;
    tp.i = min(index_of(floor(pos)), last - 1u);
    tp.w = clamp(pos - f32(tp.i), 0.0, 1.0);
    return tp;
}

// The tables of volume samples (not in the isosurface style, which reads none of them).
//#if VOLUME
//#if SEGMENTS
//#else
// Entry e, lane group j of the packed table: unpack2x16float gives (R, 1 - T).
fn km_entry(e: u32, j: u32) -> Layer4 {
    let w = km_table[e * BANDS4 + j];
    let a = unpack2x16float(w.x);
    let b = unpack2x16float(w.y);
    let c = unpack2x16float(w.z);
    let d = unpack2x16float(w.w);
    return layer4(vec4<f32>(a.x, b.x, c.x, d.x), 1.0 - vec4<f32>(a.y, b.y, c.y, d.y));
}

// KmTable::lookup for lane group j.
fn km_lookup(tp: Tpos, j: u32) -> Layer4 {
    let l0 = km_entry(tp.i, j);
    let l1 = km_entry(tp.i + 1u, j);
    return layer4(l0.r + (l1.r - l0.r) * tp.w, l0.t + (l1.t - l0.t) * tp.w);
}
//#endif

// render::spectral::partial_layer for lane group j: the layer of `len_mm` at the located value, from K and S
// (KsTable::lookup_ks_bands; ks_table holds K then S lanes per entry and group).
fn partial_layer4(tp: Tpos, j: u32, len_mm: f32) -> Layer4 {
    let a = (tp.i * BANDS4 + j) * 2u;
    let b = ((tp.i + 1u) * BANDS4 + j) * 2u;
    let k = ks_table[a] + (ks_table[b] - ks_table[a]) * tp.w;
    let s = ks_table[a + 1u] + (ks_table[b + 1u] - ks_table[a + 1u]) * tp.w;
    return km_layer4(k, s, len_mm);
}

//#if SEGMENTS
// KmSegmentTable::lookup's corner: pair (front f, back b), lane group j: (R front, 1 - T) then R back, as f16.
fn seg_entry(b: u32, f: u32, j: u32) -> Layer4 {
    let base = ((b * P.seg_entries + f) * BANDS4 + j) * 2u;
    let w = seg_table[base];
    let v = seg_table[base + 1u];
    let p0 = unpack2x16float(w.x);
    let p1 = unpack2x16float(w.y);
    let p2 = unpack2x16float(w.z);
    let p3 = unpack2x16float(w.w);
    var l: Layer4;
    l.r = vec4<f32>(p0.x, p1.x, p2.x, p3.x);
    l.t = 1.0 - vec4<f32>(p0.y, p1.y, p2.y, p3.y);
    l.rb = vec4<f32>(unpack2x16float(v.x).x, unpack2x16float(v.y).x, unpack2x16float(v.z).x, unpack2x16float(v.w).x);
    return l;
}

fn lerp_layer4(a: Layer4, b: Layer4, w: f32) -> Layer4 {
    var l: Layer4;
    l.r = a.r + (b.r - a.r) * w;
    l.rb = a.rb + (b.rb - a.rb) * w;
    l.t = a.t + (b.t - a.t) * w;
    return l;
}

// KmSegmentTable::lookup for lane group j: bilinear in (front, back), nested so that equal corners stay exact.
fn seg_lookup(front: Tpos, back: Tpos, j: u32) -> Layer4 {
    let lo = lerp_layer4(seg_entry(back.i, front.i, j), seg_entry(back.i, front.i + 1u, j), front.w);
    let hi = lerp_layer4(seg_entry(back.i + 1u, front.i, j), seg_entry(back.i + 1u, front.i + 1u, j), front.w);
    return lerp_layer4(lo, hi, back.w);
}
//#endif
//#endif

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
