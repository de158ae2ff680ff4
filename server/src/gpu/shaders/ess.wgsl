// Empty-space skipping over an occupancy grid of bricks (brick_size^3 voxels, classified on the CPU).

fn brick_of(tc: vec3<f32>) -> vec3<f32> {
    let v = clamp(tc, vec3<f32>(0.0), vec3<f32>(1.0)) * vec3<f32>(P.dims);
    return min(floor(v / f32(P.brick_size)), vec3<f32>(P.bricks - vec3<u32>(1u)));
}

fn brick_occupied(p: vec3<f32>) -> bool {
    let b = vec3<u32>(brick_of(to_tex(p)));
    return occupancy[(b.z * P.bricks.y + b.y) * P.bricks.x + b.x] != 0u;
}

// Ray parameter distance from p to the exit of p's brick along a ray with inverse direction inv_d.
fn brick_exit(p: vec3<f32>, inv_d: vec3<f32>) -> f32 {
    let tc = to_tex(p);
    let b = brick_of(tc);
    let dims = vec3<f32>(P.dims);
    let bs = f32(P.brick_size);
    let lo = b * bs / dims;
    let hi = min((b + 1.0) * bs, dims) / dims;
    // In texture space the direction is d / extent, so its inverse is inv_d * extent.
    let inv_tc = inv_d * P.box_extent;
    let tf = max((lo - tc) * inv_tc, (hi - tc) * inv_tc);
    return max(min(tf.x, min(tf.y, tf.z)), 0.0);
}

// Whole steps (of length step) that fit before the brick exit, as a u32 capped at `cap`.
fn steps_to_exit(p: vec3<f32>, inv_d: vec3<f32>, step: f32, cap: u32) -> u32 {
    return u32(min(floor(brick_exit(p, inv_d) / step), f32(cap)));
}
