// Dispersion: the IOR depends on the band, so every band follows its own bent path (scalar lanes). Same sampling
// rules as the shared-path refraction variant.

fn lane(v: vec4<f32>, c: u32) -> f32 {
    return v[c];
}

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= P.width || gid.y >= P.height) {
        return;
    }
    let ray = ray_for_pixel(gid.x, gid.y);
    let hit = box_hit(ray.o, safe_inv(ray.d));
    let step = P.step_mm;
    let bgi = background_index(gid.x, gid.y) * BANDS4;
    var rgb = vec3<f32>(0.0);
    for (var band = 0u; band < BANDS; band += 1u) {
        let j = band / 4u;
        let c = band % 4u;
        var acc: Layer4;
        acc.r = vec4<f32>(0.0);
        acc.t = vec4<f32>(1.0);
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
                b = bend(b, mix(ior[tp.e0 * BANDS + band], ior[tp.e1 * BANDS + band], tp.f), g);
                let ks = ks_lerp(tp, j);
                var l = km_layer4(vec4<f32>(lane(ks[0], c)), vec4<f32>(lane(ks[1], c)), step);
//#if SHADING
                l.r *= shade_factor(g);
//#endif
                acc = compose4(acc, l);
                p += b.d * step;
                i += 1u;
                if (acc.t.x < P.term_eps) {
                    break;
                }
            }
        }
        let rb = lane(bg_spec[bgi + j], c);
        let r = over_background4(acc, vec4<f32>(rb)).x;
        rgb += r * vec3<f32>(lane(weights[j], c), lane(weights[BANDS4 + j], c), lane(weights[2u * BANDS4 + j], c));
    }
    store_rgb(gid.x, gid.y, rgb);
}
