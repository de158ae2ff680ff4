// RGBA mode (render::rgba): pre-integrated segments between the values at a segment's two ends, shading with the
// gradient at the segment's midpoint (or its back end: P.shade_fraction, ShadeAt), front-to-back compositing, then
// the background plane.

//#if VOLUME
//#if TABLE_FILTER
// PreIntegrationTable::lookup through the linear sampler: one fetch, the sampler's bilinear weights (f32 on
// lavapipe, fixed point on most GPUs), entry x at texel centre (x + 0.5) / n; clamp-to-edge keeps the ends.
fn preint(front: f32, back: f32) -> vec4<f32> {
    let n = f32(P.entries);
    let top = n - 1.0;
    let xf = select(0.0, clamp(front, 0.0, 1.0) * top, !is_nan(front));
    let xb = select(0.0, clamp(back, 0.0, 1.0) * top, !is_nan(back));
    return textureSampleLevel(pre_table, volume_sampler, vec2<f32>((xf + 0.5) / n, (xb + 0.5) / n), 0.0);
}
//#else
// PreIntegrationTable::lookup: bilinear in (front, back) by hand.
fn preint(front: f32, back: f32) -> vec4<f32> {
    let n = P.entries;
    let top = f32(n - 1u);
    let xf = select(0.0, clamp(front, 0.0, 1.0) * top, !is_nan(front));
    let xb = select(0.0, clamp(back, 0.0, 1.0) * top, !is_nan(back));
    let f0 = min(index_of(floor(xf)), n - 2u);
    let b0 = min(index_of(floor(xb)), n - 2u);
    let wf = xf - f32(f0);
    let wb = xb - f32(b0);
    // Texel (front, back) is entry back * n + front of the table.
    let a00 = textureLoad(pre_table, vec2<u32>(f0, b0));
    let a10 = textureLoad(pre_table, vec2<u32>(f0 + 1u, b0));
    let a01 = textureLoad(pre_table, vec2<u32>(f0, b0 + 1u));
    let a11 = textureLoad(pre_table, vec2<u32>(f0 + 1u, b0 + 1u));
    let lo = a00 + (a10 - a00) * wf;
    let hi = a01 + (a11 - a01) * wf;
    return lo + (hi - lo) * wb;
}
//#endif

// rgba::partial_segment: opacity corrected for a fraction of a step, associated colour scaled with it.
fn partial_segment(seg: vec4<f32>, fraction: f32) -> vec4<f32> {
    var corrected = 1.0;
    if (seg.a < 1.0) {
        corrected = 1.0 - exp(fraction * log(1.0 - seg.a));
    }
    var scale = fraction;
    if (seg.a > 1e-6) {
        scale = corrected / seg.a;
    }
    return vec4<f32>(seg.rgb * scale, corrected);
}

//#endif

// rgba::lit_colour: f_c c + spec_c alpha per channel, with the light's colour reaching the sample by `shadow`.
fn lit_colour(lit: vec3<f32>, c: vec3<f32>, alpha: f32, shadow: f32) -> vec3<f32> {
    let es = P.light_colour * shadow;
    return (vec3<f32>(lit.x) + es * lit.y) * c + es * lit.z * alpha;
}

fn background_rgb(origin: vec3<f32>, dir: vec3<f32>) -> vec3<f32> {
    let hit = plane_hit(origin, dir);
    if (hit.z == 0.0) {
        return bg_rgb[P.bg_width * P.bg_height].rgb;
    }
    let t = bilinear(hit.x, hit.y);
    var acc = vec3<f32>(0.0);
    for (var k = 0u; k < 4u; k += 1u) {
        acc += bg_rgb[t.idx[k]].rgb * t.w[k];
    }
    return acc;
}

//#if ISO
//#if SHADOWS
// surface::march_shadow in RGBA mode: the fraction of the light that reaches the world point `from` along unit l,
// past the surfaces (and in MIXED the volume's opacity).
fn shadow_rgba(origin: vec3<f32>, l: vec3<f32>) -> f32 {
    let o = origin + l * (SHADOW_OFFSET_VOXELS * P.min_spacing);
    let hit = box_hit(o, l);
    var passed = 1.0;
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
//#if MIXED
        var seg = preint(s_front, s_back);
        // The tables are of the view step: a shadow segment is that many of them.
        let fraction = len / P.step_mm;
        if (fraction != 1.0) {
            seg = partial_segment(seg, fraction);
        }
        passed *= 1.0 - clamp(seg.a, 0.0, 1.0);
//#endif
        for (var k = 0u; k < P.iso_count; k += 1u) {
            let v = P.iso_values[k];
            if (crosses(s_front - v, s_back - v)) {
                passed *= 1.0 - P.iso_opacity[k];
            }
        }
        if (passed <= SHADOW_OPAQUE) {
            return passed;
        }
        s_front = s_back;
        i += 1u;
    }
    return passed;
}
//#endif

// rgba::trace_surfaces_in: the isosurface and mixed styles.
@compute @workgroup_size(WORKGROUP_SIZE, WORKGROUP_SIZE, 1)
fn main(@builtin(global_invocation_id) invocation: vec3<u32>) {
    let gid = vec2<u32>(invocation.x + P.col_offset, invocation.y + P.row_offset);
    if (gid.x >= P.width || gid.y >= P.height) {
        return;
    }
    let ray = ray_for_pixel(gid.x, gid.y);
    var colour = vec3<f32>(0.0);
    var alpha = 0.0;
    let hit = box_hit(ray.o, ray.d);
    if (hit.x <= hit.y) {
        let t0 = hit.x;
        let dt = P.step_mm;
        let segments = segment_count(t0, hit.y);
        let last_len = last_segment(t0, hit.y, segments);
        let a = to_tex(ray.o);
        let b = to_tex(ray.o + ray.d) - a;
        var hits = 0u;
//#if SHADOWS
        // Shadow rays wait until the march is done and then run together: a lane that meets a surface a step
        // before its neighbours does not make them idle through its shadow ray (SIMD lanes on lavapipe). What a
        // surface's direct light adds is linear in its shadow factor, so it is kept and scaled afterwards.
        var shadow_from: array<vec3<f32>, MAX_SURFACE_HITS>;
        var shadowed: array<vec3<f32>, MAX_SURFACE_HITS>;
        var light = -ray.d;
        if (P.headlight == 0u) {
            light = P.light_dir;
        }
//#endif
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
            // The piece of the segment not yet composited: from (t_lo, s_lo) to the next crossing or the back end.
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
                    var seg = preint(s_lo, s_hi);
                    let piece = t_hi - t_lo;
                    if (piece != dt) {
                        seg = partial_segment(seg, piece / dt);
                    }
                    if (any(seg > vec4<f32>(0.0))) {
                        var lit = vec3<f32>(1.0, 0.0, 0.0);
//#if SHADING
                        lit = scene_lit(gradient(a + b * (t_lo + P.shade_fraction * piece)), ray.d, false);
//#endif
                        let weight = 1.0 - alpha;
                        colour += weight * lit_colour(lit, seg.rgb, seg.a, 1.0);
                        alpha += weight * seg.a;
                        if (alpha >= P.opaque_alpha) {
                            done = true;
                            break;
                        }
                    }
                }
//#endif
                if (!c.found) {
                    break;
                }
                let p = a + b * c.t;
                let sa = P.iso_opacity[c.k];
                let col = P.iso_colour[c.k].rgb * sa;
                var lit = vec3<f32>(1.0, 0.0, 0.0);
//#if SHADING
                lit = scene_lit(gradient(p), ray.d, true);
//#endif
                let weight = 1.0 - alpha;
//#if SHADOWS
                // lit_colour(lit, col, sa, shadow) = lit_colour(lit, col, sa, 0) + shadow * (its direct part).
                let unshadowed = lit_colour(lit, col, sa, 0.0);
                colour += weight * unshadowed;
                shadow_from[hits] = ray.o + ray.d * c.t;
                shadowed[hits] = weight * (lit_colour(lit, col, sa, 1.0) - unshadowed);
//#else
                colour += weight * lit_colour(lit, col, sa, 1.0);
//#endif
                hits += 1u;
                alpha += weight * sa;
                if (alpha >= P.opaque_alpha) {
                    done = true;
                    break;
                }
                t_lo = c.t;
                s_lo = P.iso_values[c.k];
            }
            s_front = s_back;
            i += 1u;
        }
//#if SHADOWS
        for (var k = 0u; k < hits; k += 1u) {
            colour += shadow_rgba(shadow_from[k], light) * shadowed[k];
        }
//#endif
    }
    let rest = max(1.0 - alpha, 0.0);
    store_rgb(gid.x, gid.y, colour + background_rgb(ray.o, ray.d) * rest);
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
    var colour = vec3<f32>(0.0);
    var alpha = 0.0;
    let hit = box_hit(ray.o, ray.d);
    if (hit.x <= hit.y) {
        let t0 = hit.x;
        let dt = P.step_mm;
        let segments = segment_count(t0, hit.y);
        let last_len = last_segment(t0, hit.y, segments);
        // The ray in texture space is affine in t: p(t) = a + b t.
        let a = to_tex(ray.o);
        let b = to_tex(ray.o + ray.d) - a;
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
                // Jump to the first segment whose back end leaves the brick.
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
            var seg = preint(s_front, s_back);
            if (len != dt) {
                seg = partial_segment(seg, len / dt);
            }
            if (any(seg > vec4<f32>(0.0))) {
                var lit = vec3<f32>(1.0, 0.0, 0.0);
//#if SHADING
                lit = scene_lit(gradient(a + b * (t_front + P.shade_fraction * len)), ray.d, false);
//#endif
                let weight = 1.0 - alpha;
                colour += weight * lit_colour(lit, seg.rgb, seg.a, 1.0);
                alpha += weight * seg.a;
                if (alpha >= P.opaque_alpha) {
                    break;
                }
            }
            s_front = s_back;
            i += 1u;
        }
    }
    let rest = max(1.0 - alpha, 0.0);
    store_rgb(gid.x, gid.y, colour + background_rgb(ray.o, ray.d) * rest);
}
//#endif
