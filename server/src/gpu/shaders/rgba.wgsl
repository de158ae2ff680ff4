// RGBA mode: pre-integrated segments, front-to-back premultiplied compositing.
// Segment i spans [t_enter + i step, t_enter + (i + 1) step]; only whole segments inside the box are taken.

// Bilinear lookup of the pre-integration table: entry (front, back) at back * size + front.
fn preint(sf: f32, sb: f32) -> vec4<f32> {
    let size = P.entries;
    let f = table_pos(sf, size);
    let b = table_pos(sb, size);
    let c00 = pre_table[b.e0 * size + f.e0];
    let c01 = pre_table[b.e0 * size + f.e1];
    let c10 = pre_table[b.e1 * size + f.e0];
    let c11 = pre_table[b.e1 * size + f.e1];
    return mix(mix(c00, c01, f.f), mix(c10, c11, f.f), b.f);
}

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= P.width || gid.y >= P.height) {
        return;
    }
    let ray = ray_for_pixel(gid.x, gid.y);
    let inv_d = safe_inv(ray.d);
    let hit = box_hit(ray.o, inv_d);
    let step = P.step_mm;
    var acc = vec4<f32>(0.0);
    if (hit.x < hit.y) {
        let n = u32(min(floor((hit.y - hit.x) / step), f32(P.max_steps)));
        var i = 0u;
        var sf = sample_scalar(ray.o + ray.d * hit.x);
        loop {
            if (i >= n) {
                break;
            }
//#if ESS
            // Skip whole segments whose start lies in an empty brick, stopping at the last start inside it so the
            // segment that crosses into the next brick is still integrated.
            let i_before = i;
            loop {
                if (i >= n) {
                    break;
                }
                let ps = ray.o + ray.d * (hit.x + f32(i) * step);
                if (brick_occupied(ps)) {
                    break;
                }
                let k = steps_to_exit(ps, inv_d, step, n);
                if (k == 0u) {
                    break;
                }
                i += k;
            }
            if (i >= n) {
                break;
            }
            if (i != i_before) {
                sf = sample_scalar(ray.o + ray.d * (hit.x + f32(i) * step));
            }
//#endif
            let p1 = ray.o + ray.d * (hit.x + f32(i + 1u) * step);
            let sb = sample_scalar(p1);
            var c = preint(sf, sb);
//#if SHADING
            c = vec4<f32>(c.rgb * shade_factor(gradient(p1)), c.a);
//#endif
            acc += (1.0 - acc.a) * c;
            sf = sb;
            i += 1u;
            if (acc.a > 1.0 - P.term_eps) {
                break;
            }
        }
    }
    let bg = bg_rgb[background_index(gid.x, gid.y)].rgb;
    store_rgb(gid.x, gid.y, acc.rgb + (1.0 - acc.a) * bg);
}
