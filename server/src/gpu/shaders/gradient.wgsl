// Gradient of the normalised scalar per mm at texture coordinate p (Scene::gradient).

//#if GRAD_TEX
// One stored gradient: f16 of gradient x smallest spacing (GradientVolume::f16_texels), back in mm^-1.
fn grad_texel(x: f32, y: f32, z: f32) -> vec3<f32> {
    return textureLoad(grad_tex, vec3<i32>(i32(x), i32(y), i32(z)), 0).xyz / P.min_spacing;
}

// GradientVolume::sample: trilinear by hand over the precomputed gradients.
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
    return lerp_taps3(c0, c1, tz.z);
}
//#endif

//#if GRAD_CD
// gradient::gradient_at, central differences of trilinear samples one voxel either side.
fn gradient(p: vec3<f32>) -> vec3<f32> {
    let h = 1.0 / vec3<f32>(P.dims);
    let ex = vec3<f32>(h.x, 0.0, 0.0);
    let ey = vec3<f32>(0.0, h.y, 0.0);
    let ez = vec3<f32>(0.0, 0.0, h.z);
    let gx = (sample_volume(p + ex) - sample_volume(p - ex)) / (2.0 * P.spacing.x);
    let gy = (sample_volume(p + ey) - sample_volume(p - ey)) / (2.0 * P.spacing.y);
    let gz = (sample_volume(p + ez) - sample_volume(p - ez)) / (2.0 * P.spacing.z);
    return vec3<f32>(gx, gy, gz);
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
