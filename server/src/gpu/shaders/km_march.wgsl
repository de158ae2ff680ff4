// Spectral mode (render::spectral): one straight ray, every segment a layer with the R and T of the value at its
// midpoint, composed front to back in all bands, then over the background plane.

@compute @workgroup_size(WORKGROUP_SIZE, WORKGROUP_SIZE, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= P.width || gid.y >= P.height) {
        return;
    }
    let ray = ray_for_pixel(gid.x, gid.y);
    var acc: array<Layer4, BANDS4>;
    for (var j = 0u; j < BANDS4; j += 1u) {
        acc[j].r = vec4<f32>(0.0);
        acc[j].t = vec4<f32>(1.0);
    }
    let hit = box_hit(ray.o, ray.d);
    if (hit.x <= hit.y) {
        let t0 = hit.x;
        let dt = P.step_mm;
        let segments = segment_count(t0, hit.y);
        let a = to_tex(ray.o);
        let b = to_tex(ray.o + ray.d) - a;
        var i = 0u;
        loop {
            if (i >= segments) {
                break;
            }
            let p = a + b * (t0 + (f32(i) + 0.5) * dt);
//#if ESS
            let brick = empty_brick_at(p);
            if (brick.w != 0u) {
                // Jump to the first segment whose midpoint lies beyond the brick.
                let exit = brick_exit(brick.xyz, a, b);
                let next = clamp_steps(ceil((exit - t0) / dt - 0.5), segments);
                if (next > i) {
                    i = next;
                    continue;
                }
            }
//#endif
            let tp = locate(sample_volume(p));
//#if SHADING
            let f = shading_factor(gradient(p), ray.d);
//#endif
            var tmax = 0.0;
            for (var j = 0u; j < BANDS4; j += 1u) {
                var l = km_lookup(tp, j);
//#if SHADING
                l.r *= f;
//#endif
                acc[j] = compose4(acc[j], l);
                tmax = max(tmax, max_t4(acc[j].t, j));
            }
            if (tmax < P.min_transmittance) {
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
