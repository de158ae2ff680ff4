// Spectral Kubelka-Munk compositing, BANDS bands processed together as BANDS4 vec4 lanes.
// Padding lanes carry R = 0, T = 0 in the tables and zero colour weights, so they never delay termination.

struct Layer4 {
    r: vec4<f32>,
    t: vec4<f32>,
}

// Adds a layer below the accumulated stack (front to back), per lane; 1 - R1 R2 from complements.
fn compose4(acc: Layer4, l: Layer4) -> Layer4 {
    let inv = 1.0 / max((1.0 - acc.r) + acc.r * (1.0 - l.r), vec4<f32>(1e-12));
    var out: Layer4;
    out.r = acc.r + acc.t * acc.t * l.r * inv;
    out.t = acc.t * l.t * inv;
    return out;
}

// Opaque background below the stack (eq. 4).
fn over_background4(acc: Layer4, rb: vec4<f32>) -> vec4<f32> {
    let den = max((1.0 - acc.r) + acc.r * (1.0 - rb), vec4<f32>(1e-12));
    return acc.r + acc.t * acc.t * rb / den;
}

fn max4(v: vec4<f32>) -> f32 {
    return max(max(v.x, v.y), max(v.z, v.w));
}

fn to_rgb4(r: vec4<f32>, j: u32) -> vec3<f32> {
    return vec3<f32>(dot(r, weights[j]), dot(r, weights[BANDS4 + j]), dot(r, weights[2u * BANDS4 + j]));
}

//#if KM_TABLE
// Lane group j of entry e: four packed (R low, T high) f16 pairs.
fn km_entry(e: u32, j: u32) -> Layer4 {
    let w = km_table[e * BANDS4 + j];
    let a = unpack2x16float(w.x);
    let b = unpack2x16float(w.y);
    let c = unpack2x16float(w.z);
    let d = unpack2x16float(w.w);
    var l: Layer4;
    l.r = vec4<f32>(a.x, b.x, c.x, d.x);
    l.t = vec4<f32>(a.y, b.y, c.y, d.y);
    return l;
}
//#endif

//#if KS_TABLE
// Stable KM layer of thickness d from K, S (1/mm); see notes/optics-numerics.md. K, S are capped at 1e15 so that
// beta stays finite in f32.
fn km_layer4(k_in: vec4<f32>, s_in: vec4<f32>, d: f32) -> Layer4 {
    let k = clamp(k_in, vec4<f32>(0.0), vec4<f32>(1e15));
    let s = clamp(s_in, vec4<f32>(0.0), vec4<f32>(1e15));
    let beta = sqrt(k * (k + 2.0 * s));
    let x = beta * d;
    let e2 = exp(-2.0 * x);
    let x2 = x * x;
    let t = select((1.0 - e2) / ((1.0 + e2) * max(x, vec4<f32>(1e-30))), 1.0 - x2 / 3.0 + 2.0 * x2 * x2 / 15.0,
        x < vec4<f32>(1e-3));
    let sech = 2.0 * exp(-x) / (1.0 + e2);
    let den = 1.0 + (k + s) * d * t;
    var l: Layer4;
    l.r = s * d * t / den;
    l.t = sech / den;
    return l;
}

// K and S of lane group j, linearly interpolated between the two nearest entries.
fn ks_lerp(tp: TablePos, j: u32) -> array<vec4<f32>, 2> {
    let k = mix(ks_table[(tp.e0 * 2u) * BANDS4 + j], ks_table[(tp.e1 * 2u) * BANDS4 + j], tp.f);
    let s = mix(ks_table[(tp.e0 * 2u + 1u) * BANDS4 + j], ks_table[(tp.e1 * 2u + 1u) * BANDS4 + j], tp.f);
    return array<vec4<f32>, 2>(k, s);
}
//#endif

//#if REFRACT
struct Bend {
    d: vec3<f32>,
    n_prev: f32,
    reflections: u32,
}

// Refraction / total internal reflection where the IOR changes from b.n_prev to n_cur (eq. 8, 9), with the
// gradient oriented against the ray. No gradient: no interface, keep the direction. Past the TIR cap the ray
// continues straight into the new medium.
fn bend(b_in: Bend, n_cur: f32, g: vec3<f32>) -> Bend {
    var b = b_in;
    if (abs(n_cur - b.n_prev) <= 1e-6) {
        return b;
    }
    let gl = length(g);
    if (gl <= 1e-6) {
        b.n_prev = n_cur;
        return b;
    }
    var nn = g / gl;
    if (dot(nn, b.d) > 0.0) {
        nn = -nn;
    }
    let eta = b.n_prev / n_cur;
    let cosi = -dot(nn, b.d);
    let k = 1.0 - eta * eta * (1.0 - cosi * cosi);
    if (k < 0.0) {
        if (b.reflections < P.max_reflections) {
            b.d = normalize(b.d + 2.0 * cosi * nn);
            b.reflections += 1u;
        } else {
            b.n_prev = n_cur;
        }
    } else {
        b.d = normalize(eta * b.d + (eta * cosi - sqrt(k)) * nn);
        b.n_prev = n_cur;
    }
    return b;
}

fn inside_volume(p: vec3<f32>) -> bool {
    let tc = to_tex(p);
    return all(tc >= vec3<f32>(0.0)) && all(tc <= vec3<f32>(1.0));
}
//#endif
