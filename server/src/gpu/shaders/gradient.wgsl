// Gradient of the normalised scalar per mm at texture coordinate p (Scene::gradient).

//#if GRAD_TEX
//#if HW_FILTER
// Filtering::Hardware: the stored steps as f16 (GradientVolume::filterable_f16_texels) through the linear sampler,
// one fetch in place of eight loads, then scaled to mm^-1.
fn gradient(p: vec3<f32>) -> vec3<f32> {
    let g = textureSampleLevel(grad_tex, volume_sampler, p, 0.0).xyz;
//#if GRAD_FACES
    return g * P.gradient_unit * face_attenuation(p);
//#else
    return g * P.gradient_unit;
//#endif
}
//#else
// One stored gradient, in steps of P.gradient_unit (GradientVolume::texels; exact as f32).
fn grad_texel(x: f32, y: f32, z: f32) -> vec3<f32> {
    return vec3<f32>(textureLoad(grad_tex, vec3<u32>(index_of(x), index_of(y), index_of(z))).xyz);
}

// GradientVolume::sample: trilinear by hand over the stored steps, then scaled to mm^-1.
fn gradient(p: vec3<f32>) -> vec3<f32> {
    let tx = axis_taps(p.x, P.dims.x);
    let ty = axis_taps(p.y, P.dims.y);
    let tz = axis_taps(p.z, P.dims.z);
    let c00 = lerp_taps3(grad_texel(tx.x, ty.x, tz.x), grad_texel(tx.y, ty.x, tz.x), tx.z);
    let c10 = lerp_taps3(grad_texel(tx.x, ty.y, tz.x), grad_texel(tx.y, ty.y, tz.x), tx.z);
    let c01 = lerp_taps3(grad_texel(tx.x, ty.x, tz.y), grad_texel(tx.y, ty.x, tz.y), tx.z);
    let c11 = lerp_taps3(grad_texel(tx.x, ty.y, tz.y), grad_texel(tx.y, ty.y, tz.y), tx.z);
    let c0 = lerp_taps3(c00, c10, ty.z);
    let c1 = lerp_taps3(c01, c11, ty.z);
//#if GRAD_FACES
    return lerp_taps3(c0, c1, tz.z) * P.gradient_unit * face_attenuation(p);
//#else
    return lerp_taps3(c0, c1, tz.z) * P.gradient_unit;
//#endif
}
//#endif

//#if GRAD_FACES
// GradientVolume::face_attenuation: how much of a texel-wide central difference the on-the-fly stencil spans,
// 1 from half a texel inside the faces on, falling to 1/2 at the faces and 0 half a texel outside (NaN -> u = 0).
fn face_attenuation(p: vec3<f32>) -> vec3<f32> {
    let n = vec3<f32>(P.dims);
    var u = p * n - 0.5;
    u = select(u, vec3<f32>(0.0), u != u);
    return clamp(min(u + 1.0, n - u), vec3<f32>(0.0), vec3<f32>(1.0));
}
//#endif
//#endif

//#if GRAD_CD
// volume::difference_taps: texels f - 1, f, f + 1, f + 2 (clamped to the edge) around t on n texels, f = floor(u),
// and the weight of f + 1 (NaN -> 0, as axis_taps).
struct DiffTaps {
    i: vec4<f32>,
    w: f32,
}

fn difference_taps(t: f32, n: u32) -> DiffTaps {
    var u = t * f32(n) - 0.5;
    if (is_nan(u)) {
        u = 0.0;
    }
    let f = floor(u);
    let last = f32(n - 1u);
    return DiffTaps(clamp(vec4<f32>(f - 1.0, f, f + 1.0, f + 2.0), vec4<f32>(0.0), vec4<f32>(last)), u - f);
}

// The difference of the samples one texel either side along the axis whose four texel values are a.
fn diff_along(a: vec4<f32>, w: f32) -> f32 {
    return lerp_taps(a.z - a.x, a.w - a.y, w);
}

// gradient::gradient_at (Volume::central_differences): per axis, the trilinear filter of the per-row differences
// sample(p + e/n) - sample(p - e/n), exactly one texel either side; 32 texels in all.
fn gradient(p: vec3<f32>) -> vec3<f32> {
    let sx = difference_taps(p.x, P.dims.x);
    let sy = difference_taps(p.y, P.dims.y);
    let sz = difference_taps(p.z, P.dims.z);
    var d = array<f32, 4>(0.0, 0.0, 0.0, 0.0);
    // Along x on the core's rows (y, z) in {1, 2}^2, then bilinear in y and z.
    for (var r = 0u; r < 4u; r += 1u) {
        let y = select(sy.i.y, sy.i.z, (r & 1u) == 1u);
        let z = select(sz.i.y, sz.i.z, r >= 2u);
        d[r] = diff_along(vec4<f32>(voxel(sx.i.x, y, z), voxel(sx.i.y, y, z), voxel(sx.i.z, y, z), voxel(sx.i.w, y, z)), sx.w);
    }
    let dx = lerp_taps(lerp_taps(d[0], d[1], sy.w), lerp_taps(d[2], d[3], sy.w), sz.w);
    for (var r = 0u; r < 4u; r += 1u) {
        let x = select(sx.i.y, sx.i.z, (r & 1u) == 1u);
        let z = select(sz.i.y, sz.i.z, r >= 2u);
        d[r] = diff_along(vec4<f32>(voxel(x, sy.i.x, z), voxel(x, sy.i.y, z), voxel(x, sy.i.z, z), voxel(x, sy.i.w, z)), sy.w);
    }
    let dy = lerp_taps(lerp_taps(d[0], d[1], sx.w), lerp_taps(d[2], d[3], sx.w), sz.w);
    for (var r = 0u; r < 4u; r += 1u) {
        let x = select(sx.i.y, sx.i.z, (r & 1u) == 1u);
        let y = select(sy.i.y, sy.i.z, r >= 2u);
        d[r] = diff_along(vec4<f32>(voxel(x, y, sz.i.x), voxel(x, y, sz.i.y), voxel(x, y, sz.i.z), voxel(x, y, sz.i.w)), sz.w);
    }
    let dz = lerp_taps(lerp_taps(d[0], d[1], sx.w), lerp_taps(d[2], d[3], sx.w), sy.w);
    return vec3<f32>(dx, dy, dz) / (2.0 * P.spacing);
}
//#endif

//#if GRAD_SOBEL
// gradient::gradient_at with the Sobel stencil: [1, 2, 1] weighted differences across each axis.
fn gradient(p: vec3<f32>) -> vec3<f32> {
    let h = 1.0 / vec3<f32>(P.dims);
    let axes = array<vec3<f32>, 3>(vec3<f32>(h.x, 0.0, 0.0), vec3<f32>(0.0, h.y, 0.0), vec3<f32>(0.0, 0.0, h.z));
    let offs = array<f32, 3>(-1.0, 0.0, 1.0);
    let wts = array<f32, 3>(1.0, 2.0, 1.0);
    var g = vec3<f32>(0.0);
    for (var a = 0u; a < 3u; a += 1u) {
        let ea = axes[a];
        let eb = axes[(a + 1u) % 3u];
        let ec = axes[(a + 2u) % 3u];
        var acc = 0.0;
        for (var i = 0u; i < 3u; i += 1u) {
            for (var k = 0u; k < 3u; k += 1u) {
                let q = p + eb * offs[i] + ec * offs[k];
                acc += wts[i] * wts[k] * (sample_volume(q + ea) - sample_volume(q - ea));
            }
        }
        g[a] = acc / 16.0 / (2.0 * P.spacing[a]);
    }
    return g;
}
//#endif
