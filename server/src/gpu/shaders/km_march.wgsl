// Straight rays, one shared path for all bands. Layer i has thickness step and is centred at
// t_enter + (i + 0.5) step; every centre strictly inside the box is taken.

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= P.width || gid.y >= P.height) {
        return;
    }
    let ray = ray_for_pixel(gid.x, gid.y);
    let inv_d = safe_inv(ray.d);
    let hit = box_hit(ray.o, inv_d);
    let step = P.step_mm;
    var acc: array<Layer4, BANDS4>;
    for (var j = 0u; j < BANDS4; j += 1u) {
        acc[j].r = vec4<f32>(0.0);
        acc[j].t = vec4<f32>(1.0);
    }
    if (hit.x < hit.y) {
        let n = u32(clamp(ceil((hit.y - hit.x) / step - 0.5), 0.0, f32(P.max_steps)));
        var i = 0u;
        loop {
            if (i >= n) {
                break;
            }
//#if ESS
            // Layers are point-sampled at their centre, so a centre in an empty brick is an identity layer.
            loop {
                if (i >= n) {
                    break;
                }
                let pc = ray.o + ray.d * (hit.x + (f32(i) + 0.5) * step);
                if (brick_occupied(pc)) {
                    break;
                }
                i += steps_to_exit(pc, inv_d, step, n) + 1u;
            }
            if (i >= n) {
                break;
            }
//#endif
            let p = ray.o + ray.d * (hit.x + (f32(i) + 0.5) * step);
            let tp = table_pos(sample_scalar(p), P.entries);
//#if SHADING
            let sf = shade_factor(gradient(p));
//#endif
            var tmax = 0.0;
            for (var j = 0u; j < BANDS4; j += 1u) {
//#if KM_TABLE
                let l0 = km_entry(tp.e0, j);
                let l1 = km_entry(tp.e1, j);
                var l: Layer4;
                l.r = mix(l0.r, l1.r, tp.f);
                l.t = mix(l0.t, l1.t, tp.f);
//#else
                let ks = ks_lerp(tp, j);
                var l = km_layer4(ks[0], ks[1], step);
//#endif
//#if SHADING
                l.r *= sf;
//#endif
                acc[j] = compose4(acc[j], l);
                tmax = max(tmax, max4(acc[j].t));
            }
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
