// Gradient of the normalised scalar, per mm, and the diffuse shading factor.

//#if GRAD_TEX
// Precomputed on upload (central differences at voxel centres), trilinearly filtered here.
fn gradient(p: vec3<f32>) -> vec3<f32> {
    return textureSampleLevel(grad_tex, vol_samp, to_tex(p), 0.0).xyz;
}
//#else
// Central differences of the filtered scalar, one voxel either side.
fn gradient(p: vec3<f32>) -> vec3<f32> {
    let tc = to_tex(p);
    let h = 1.0 / vec3<f32>(P.dims);
    let gx = sample_tc(tc + vec3<f32>(h.x, 0.0, 0.0)) - sample_tc(tc - vec3<f32>(h.x, 0.0, 0.0));
    let gy = sample_tc(tc + vec3<f32>(0.0, h.y, 0.0)) - sample_tc(tc - vec3<f32>(0.0, h.y, 0.0));
    let gz = sample_tc(tc + vec3<f32>(0.0, 0.0, h.z)) - sample_tc(tc - vec3<f32>(0.0, 0.0, h.z));
    return vec3<f32>(gx, gy, gz) / (2.0 * P.voxel_mm);
}
//#endif

//#if SHADING
// The one shading formula (see gpu::frame docs): clamp(ambient + diffuse * |n.l|, 0, 1); a gradient shorter than
// GRAD_EPS has no direction, so it is treated as facing the light (|n.l| = 1).
const GRAD_EPS: f32 = 1e-6;
fn shade_factor(g: vec3<f32>) -> f32 {
    let len = length(g);
    let ndl = select(1.0, abs(dot(g, P.light_dir)) / max(len, 1e-30), len > GRAD_EPS);
    return clamp(P.ambient + P.diffuse * ndl, 0.0, 1.0);
}
//#endif
