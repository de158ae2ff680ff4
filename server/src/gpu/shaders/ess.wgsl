// Empty-space skipping over the scene's EmptySpaceGrid (1 = empty brick), mirroring its CPU methods.

// EmptySpaceGrid::empty_brick_at: the brick at texture coordinate p as (x, y, z, 1) if it is empty, else w = 0.
fn empty_brick_at(p: vec3<f32>) -> vec4<u32> {
    let vox = max(floor(p * vec3<f32>(P.dims)), vec3<f32>(0.0));
    // Truncation is the floor here (vox >= 0); NaN (a ray that never reaches the march) takes brick 0.
    let q = min(floor(vox / f32(P.brick_size)), vec3<f32>(P.bricks - vec3<u32>(1u)));
    let b = index3_of(select(q, vec3<f32>(0.0), q != q));
    let idx = (b.z * P.bricks.y + b.y) * P.bricks.x + b.x;
    return vec4<u32>(b, select(0u, 1u, empty_bricks[idx] != 0u));
}

// EmptySpaceGrid::brick_exit: ray parameter where the texture-space ray o + d t leaves brick b.
fn brick_exit(b: vec3<u32>, o: vec3<f32>, d: vec3<f32>) -> f32 {
    let dims = vec3<f32>(P.dims);
    let bs = f32(P.brick_size);
    let lo = vec3<f32>(b) * bs / dims;
    let hi = min(vec3<f32>(b + vec3<u32>(1u)) * bs / dims, vec3<f32>(1.0));
    var t_exit = BIG;
    for (var a = 0u; a < 3u; a += 1u) {
        if (d[a] > 0.0) {
            t_exit = min(t_exit, (hi[a] - o[a]) / d[a]);
        } else if (d[a] < 0.0) {
            t_exit = min(t_exit, (lo[a] - o[a]) / d[a]);
        }
    }
    return t_exit;
}
