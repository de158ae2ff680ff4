// Refraction with a wavelength-independent IOR: one bent path shared by all bands. Samples sit at
// entry + (i + 0.5) step along the current direction, layers are evaluated in-shader from K and S; the ray ends
// when a sample leaves the volume and then sees the background.

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= P.width || gid.y >= P.height) {
        return;
    }
    let ray = ray_for_pixel(gid.x, gid.y);
    let hit = box_hit(ray.o, safe_inv(ray.d));
    let step = P.step_mm;
    var acc: array<Layer4, BANDS4>;
    for (var j = 0u; j < BANDS4; j += 1u) {
        acc[j].r = vec4<f32>(0.0);
        acc[j].t = vec4<f32>(1.0);
    }
    if (hit.x < hit.y) {
        var b: Bend;
        b.d = ray.d;
        b.n_prev = 1.0;
        b.reflections = 0u;
        var p = ray.o + ray.d * (hit.x + 0.5 * step);
        var i = 0u;
        loop {
            if (i >= P.max_steps) {
                break;
            }
//#if ESS
            loop {
                if (i >= P.max_steps || !inside_volume(p) || brick_occupied(p)) {
                    break;
                }
                let k = steps_to_exit(p, safe_inv(b.d), step, P.max_steps) + 1u;
                p += b.d * (f32(k) * step);
                i += k;
            }
//#endif
            if (i >= P.max_steps || !inside_volume(p)) {
                break;
            }
            let tp = table_pos(sample_scalar(p), P.entries);
            let g = gradient(p);
            b = bend(b, mix(ior[tp.e0], ior[tp.e1], tp.f), g);
//#if SHADING
            let sf = shade_factor(g);
//#endif
            var tmax = 0.0;
            for (var j = 0u; j < BANDS4; j += 1u) {
                let ks = ks_lerp(tp, j);
                var l = km_layer4(ks[0], ks[1], step);
//#if SHADING
                l.r *= sf;
//#endif
                acc[j] = compose4(acc[j], l);
                tmax = max(tmax, max4(acc[j].t));
            }
            p += b.d * step;
            i += 1u;
            if (tmax < P.term_eps) {
                break;
            }
        }
    }
    let bgi = background_index(gid.x, gid.y) * BANDS4;
    var rgb = vec3<f32>(0.0);
    for (var j = 0u; j < BANDS4; j += 1u) {
        rgb += to_rgb4(over_background4(acc[j], bg_spec[bgi + j]), j);
    }
    store_rgb(gid.x, gid.y, rgb);
}
