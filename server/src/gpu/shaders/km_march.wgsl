// Spectral mode (render::spectral): one straight ray; every segment a layer, composed front to back in all bands
// with the two-sided composition, then over the background plane. Without SEGMENTS each segment is the layer of
// the value at its midpoint (KmSampling::Point); with SEGMENTS it is pre-integrated between the values at its two
// ends (KmSampling::Preintegrated). The last segment, cut by the far face, is the layer of its midpoint value at its
// true length, from K and S.

//#if ISO
// spectral::trace_surfaces_in: the isosurface and mixed styles.
@compute @workgroup_size(WORKGROUP_SIZE, WORKGROUP_SIZE, 1)
fn main(@builtin(global_invocation_id) invocation: vec3<u32>) {
    let gid = vec2<u32>(invocation.x + P.col_offset, invocation.y + P.row_offset);
    if (gid.x >= P.width || gid.y >= P.height) {
        return;
    }
    let ray = ray_for_pixel(gid.x, gid.y);
    var acc: array<Layer4, BANDS4>;
    for (var j = 0u; j < BANDS4; j += 1u) {
        acc[j] = clear_stack4();
    }
    let hit = box_hit(ray.o, ray.d);
    if (hit.x <= hit.y) {
        let t0 = hit.x;
        let dt = P.step_mm;
        let segments = segment_count(t0, hit.y);
        let last_len = last_segment(t0, hit.y, segments);
        let a = to_tex(ray.o);
        let b = to_tex(ray.o + ray.d) - a;
        var hits = 0u;
        var i = 0u;
        var s_front = sample_volume(a + b * t0);
        var done = false;
        loop {
            if (i >= segments || done) {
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
            let t_back = t_front + len;
            let s_back = sample_volume(a + b * t_back);
            var t_lo = t_front;
            var s_lo = s_front;
            loop {
                var c: Crossing;
                c.found = false;
                if (hits < MAX_SURFACE_HITS) {
                    c = first_crossing(a, b, t_lo, s_lo, t_back, s_back);
                }
                var t_hi = t_back;
                var s_hi = s_back;
                if (c.found) {
                    t_hi = c.t;
                    s_hi = P.iso_values[c.k];
                }
//#if MIXED
                if (t_hi > t_lo) {
//#if SHADING
                    let piece = t_hi - t_lo;
                    // spectral::volume_piece: a whole step's point sample is lit where it is sampled, its midpoint.
//#if SEGMENTS
                    let lit_at = P.shade_fraction;
//#else
                    let lit_at = select(P.shade_fraction, 0.5, piece == P.step_mm);
//#endif
                    let vlit = scene_lit(gradient(a + b * (t_lo + lit_at * piece)), ray.d, false);
//#endif
                    var opaque = true;
                    for (var j = 0u; j < BANDS4; j += 1u) {
                        var l = piece4(a, b, t_lo, s_lo, t_hi, s_hi, j);
//#if SHADING
                        l = lit4(l, vlit, j, vec4<f32>(1.0));
//#endif
                        acc[j] = compose4(acc[j], l);
                        opaque = opaque && opaque4(acc[j], j);
                    }
                    if (opaque) {
                        done = true;
                        break;
                    }
                }
//#endif
                if (!c.found) {
                    break;
                }
                hits += 1u;
                let p = a + b * c.t;
                let sa = P.iso_opacity[c.k];
//#if SHADING
                let lit = scene_lit(gradient(p), ray.d, true);
//#if SHADOWS
                var l_dir = -ray.d;
                if (P.headlight == 0u) {
                    l_dir = P.light_dir;
                }
                let shadow = shadow_km(ray.o + ray.d * c.t, l_dir);
//#endif
//#endif
                var opaque = true;
                for (var j = 0u; j < BANDS4; j += 1u) {
                    var l = layer4(sa * surface_r4(c.k, j), vec4<f32>(1.0 - sa));
//#if SHADING
//#if SHADOWS
                    l = lit4(l, lit, j, shadow[j]);
//#else
                    l = lit4(l, lit, j, vec4<f32>(1.0));
//#endif
//#endif
                    acc[j] = compose4(acc[j], l);
                    opaque = opaque && opaque4(acc[j], j);
                }
                if (opaque) {
                    done = true;
                    break;
                }
                t_lo = c.t;
                s_lo = P.iso_values[c.k];
            }
            s_front = s_back;
            i += 1u;
        }
    }
    let bt = background_taps(ray.o, ray.d);
    var rgb = vec3<f32>(0.0);
    for (var j = 0u; j < BANDS4; j += 1u) {
        rgb += to_rgb4(over_background4(acc[j], background4(bt, j)), j);
    }
    store_rgb(gid.x, gid.y, rgb);
}
//#else
@compute @workgroup_size(WORKGROUP_SIZE, WORKGROUP_SIZE, 1)
fn main(@builtin(global_invocation_id) invocation: vec3<u32>) {
    // The frame is cast in chunks of rows and columns (FrameParams::row_offset, col_offset).
    let gid = vec2<u32>(invocation.x + P.col_offset, invocation.y + P.row_offset);
    if (gid.x >= P.width || gid.y >= P.height) {
        return;
    }
    let ray = ray_for_pixel(gid.x, gid.y);
    var acc: array<Layer4, BANDS4>;
    for (var j = 0u; j < BANDS4; j += 1u) {
        acc[j] = clear_stack4();
    }
    let hit = box_hit(ray.o, ray.d);
    if (hit.x <= hit.y) {
        let t0 = hit.x;
        let dt = P.step_mm;
        let segments = segment_count(t0, hit.y);
        let last_len = last_segment(t0, hit.y, segments);
        let a = to_tex(ray.o);
        let b = to_tex(ray.o + ray.d) - a;
        var i = 0u;
//#if SEGMENTS
        var s_front = sample_volume(a + b * t0);
//#endif
        loop {
            if (i >= segments) {
                break;
            }
            let t_front = t0 + f32(i) * dt;
            var len = dt;
            if (i + 1u == segments) {
                len = last_len;
            }
//#if ESS
//#if SEGMENTS
            // Pre-integrated segments test the brick at their front; the first whose back end leaves it is next.
            let brick = empty_brick_at(a + b * t_front);
//#else
            // Point samples test it at their midpoint; the first whose midpoint lies beyond it is next.
            let brick = empty_brick_at(a + b * (t_front + 0.5 * len));
//#endif
            if (brick.w != 0u) {
                let exit = brick_exit(brick.xyz, a, b);
//#if SEGMENTS
                let next = clamp_steps(floor((exit - t0) / dt), segments);
//#else
                let next = clamp_steps(ceil((exit - t0) / dt - 0.5), segments);
//#endif
                if (next > i) {
                    i = next;
//#if SEGMENTS
                    if (i < segments) {
                        s_front = sample_volume(a + b * (t0 + f32(i) * dt));
                    }
//#endif
                    continue;
                }
            }
//#endif
            let mid = a + b * (t_front + 0.5 * len);
            let whole = len == dt;
//#if SEGMENTS
            let s_back = sample_volume(a + b * (t_front + len));
            let front = locate_in(s_front, P.seg_entries);
            let back = locate_in(s_back, P.seg_entries);
            s_front = s_back;
            var tp: Tpos;
            if (!whole) {
                tp = locate(sample_volume(mid));
            }
//#else
            let tp = locate(sample_volume(mid));
//#endif
//#if SHADING
//#if SEGMENTS
            let lit = scene_lit(gradient(a + b * (t_front + P.shade_fraction * len)), ray.d, false);
//#else
            let lit = scene_lit(gradient(mid), ray.d, false);
//#endif
//#endif
            var opaque = true;
            for (var j = 0u; j < BANDS4; j += 1u) {
                var l: Layer4;
                if (whole) {
//#if SEGMENTS
                    l = seg_lookup(front, back, j);
//#else
                    l = km_lookup(tp, j);
//#endif
                } else {
                    l = partial_layer4(tp, j, len);
                }
//#if SHADING
                l = lit4(l, lit, j, vec4<f32>(1.0));
//#endif
                acc[j] = compose4(acc[j], l);
                opaque = opaque && opaque4(acc[j], j);
            }
            if (opaque) {
                break;
            }
            i += 1u;
        }
    }
    let bt = background_taps(ray.o, ray.d);
    var rgb = vec3<f32>(0.0);
    for (var j = 0u; j < BANDS4; j += 1u) {
        rgb += to_rgb4(over_background4(acc[j], background4(bt, j)), j);
    }
    store_rgb(gid.x, gid.y, rgb);
}
//#endif
