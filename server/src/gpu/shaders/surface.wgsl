// Isosurfaces (render::surface): where a segment crosses one of the scene's iso values (P.iso_values, P.iso_count
// of them), refined by BISECTION_STEPS bisections and a secant step in the last bracket.

// surface::crosses: the ends lie on different sides, or the back end lies on the surface (and the front does not).
fn crosses(f_lo: f32, f_hi: f32) -> bool {
    return f_lo != 0.0 && (f_hi == 0.0 || (f_lo > 0.0) != (f_hi > 0.0));
}

// surface::refine: the crossing of v between t_lo and t_hi, where the field minus v is f_lo and f_hi.
fn refine(a: vec3<f32>, b: vec3<f32>, v: f32, t_lo: f32, t_hi: f32, f_lo0: f32, f_hi0: f32) -> f32 {
    var lo = t_lo;
    var hi = t_hi;
    var f_lo = f_lo0;
    var f_hi = f_hi0;
    for (var i = 0u; i < BISECTION_STEPS; i += 1u) {
        let mid = 0.5 * (lo + hi);
        let f_mid = sample_volume(a + b * mid) - v;
        if (f_mid == 0.0) {
            return mid;
        }
        if ((f_mid > 0.0) == (f_lo > 0.0)) {
            lo = mid;
            f_lo = f_mid;
        } else {
            hi = mid;
            f_hi = f_mid;
        }
    }
    let den = f_lo - f_hi;
    if (den != 0.0) {
        return lo + (hi - lo) * clamp(f_lo / den, 0.0, 1.0);
    }
    return 0.5 * (lo + hi);
}

struct Crossing {
    t: f32,
    k: u32,
    found: bool,
}

// surface::first_crossing: the earliest crossing of any iso value between (t_lo, s_lo) and (t_hi, s_hi).
fn first_crossing(a: vec3<f32>, b: vec3<f32>, t_lo: f32, s_lo: f32, t_hi: f32, s_hi: f32) -> Crossing {
    var best: Crossing;
    best.t = 0.0;
    best.k = 0u;
    best.found = false;
    for (var k = 0u; k < P.iso_count; k += 1u) {
        let v = P.iso_values[k];
        let f_lo = s_lo - v;
        let f_hi = s_hi - v;
        if (!crosses(f_lo, f_hi)) {
            continue;
        }
        let t = refine(a, b, v, t_lo, t_hi, f_lo, f_hi);
        if (!best.found || t < best.t) {
            best.t = t;
            best.k = k;
            best.found = true;
        }
    }
    return best;
}
