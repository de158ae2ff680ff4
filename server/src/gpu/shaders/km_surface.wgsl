// The KM modes' isosurface pieces (render::spectral's surface_layer, volume_piece and ShadowKm), shared by the
// straight march (km_march.wgsl) and the refractive one (refract_march.wgsl).

// A surface's reflectance in lane group j (light_tab after the light's spectrum).
fn surface_r4(k: u32, j: u32) -> vec4<f32> {
    return light_tab[BANDS4 * (1u + k) + j];
}

//#if MIXED
// The volume between (t_lo, s_lo) and (t_hi, s_hi) as a layer in lane group j (spectral::trace_surfaces_in): a
// whole segment as in the volume style, a piece as PIECE_SUBLAYERS layers of the values between its ends
// (spectral::piece_layer).
fn piece4(a: vec3<f32>, b: vec3<f32>, t_lo: f32, s_lo: f32, t_hi: f32, s_hi: f32, j: u32) -> Layer4 {
    let piece = t_hi - t_lo;
    let mid = a + b * (t_lo + 0.5 * piece);
    if (piece == P.step_mm) {
//#if SEGMENTS
        return seg_lookup(locate_in(s_lo, P.seg_entries), locate_in(s_hi, P.seg_entries), j);
//#else
        return km_lookup(locate(sample_volume(mid)), j);
//#endif
    }
    let n = f32(PIECE_SUBLAYERS);
    var l = layer4(vec4<f32>(0.0), vec4<f32>(1.0));
    for (var m = 0u; m < PIECE_SUBLAYERS; m += 1u) {
        let v = s_lo + (s_hi - s_lo) * ((f32(m) + 0.5) / n);
        l = compose4(l, partial_layer4(locate(v), j, piece / n));
    }
    return l;
}
//#endif

//#if SHADOWS
// spectral::ShadowKm: the light per band that reaches the world point `from` along unit l, past the surfaces
// (and in MIXED the layers of the volume, each once: T of the layer of the value halfway between a segment's ends).
fn shadow_km(origin: vec3<f32>, l: vec3<f32>) -> array<vec4<f32>, BANDS4> {
    var passed: array<vec4<f32>, BANDS4>;
    for (var j = 0u; j < BANDS4; j += 1u) {
        passed[j] = vec4<f32>(1.0);
    }
    let o = origin + l * (SHADOW_OFFSET_VOXELS * P.min_spacing);
    let hit = box_hit(o, l);
    if (!(hit.x <= hit.y)) {
        return passed;
    }
    let t0 = hit.x;
    let dt = P.step_mm * SHADOW_STEP_FACTOR;
    let segments = segment_count_of(t0, hit.y, dt);
    let last_len = last_segment_of(t0, hit.y, segments, dt);
    let a = to_tex(o);
    let b = to_tex(o + l) - a;
    var i = 0u;
    var s_front = sample_volume(a + b * t0);
    loop {
        if (i >= segments) {
            break;
        }
        let t_front = t0 + f32(i) * dt;
//#if ESS
        let brick = empty_brick_at(a + b * t_front);
        if (brick.w != 0u) {
            let exit = brick_exit(brick.xyz, a, b);
            let next = clamp_steps(floor((exit - t0) / dt), segments);
            if (next > i) {
                i = next;
                s_front = sample_volume(a + b * (t0 + f32(i) * dt));
                continue;
            }
        }
//#endif
        var len = dt;
        if (i + 1u == segments) {
            len = last_len;
        }
        let s_back = sample_volume(a + b * (t_front + len));
        var through = 1.0;
        for (var k = 0u; k < P.iso_count; k += 1u) {
            let v = P.iso_values[k];
            if (crosses(s_front - v, s_back - v)) {
                through *= 1.0 - P.iso_opacity[k];
            }
        }
        var dark = true;
//#if MIXED
        let tp = locate(0.5 * (s_front + s_back));
        // The tables are of the view step: a shadow segment is that many of them.
        let fraction = len / P.step_mm;
//#endif
        for (var j = 0u; j < BANDS4; j += 1u) {
//#if MIXED
            passed[j] *= partial_layer4(tp, j, fraction * P.step_mm).t;
//#endif
            passed[j] *= through;
            dark = dark && all(passed[j] <= vec4<f32>(SHADOW_OPAQUE) | !lane_valid(j));
        }
        if (dark) {
            return passed;
        }
        s_front = s_back;
        i += 1u;
    }
    return passed;
}
//#endif
