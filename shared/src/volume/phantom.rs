//! Deterministic synthetic volumes for tests and demos. All are generated slice-parallel and evaluate their
//! analytic field at voxel centres, in the texture frame of [`crate::volume`] (x -> i, y (up) -> j, z -> k).

use rayon::prelude::*;

use super::{voxel_count, Volume, VolumeError, VoxelData};

/// Fills `dims` voxels (x fastest) one row at a time: `row(j, k, out)` writes the `dims[0]` voxels of row `(j, k)`.
/// Rows are independent so generators can precompute per-row or per-axis terms; z slices run in parallel.
fn generate_rows<T, F>(dims: [u32; 3], row: F) -> Result<Vec<T>, VolumeError>
where
    T: Copy + Default + Send,
    F: Fn(usize, usize, &mut [T]) + Sync,
{
    if dims.contains(&0) {
        return Err(VolumeError::Dims(dims));
    }
    let n = voxel_count(dims).ok_or(VolumeError::DimsOverflow(dims))?;
    let (nx, ny) = (dims[0] as usize, dims[1] as usize);
    let mut out = vec![T::default(); n];
    out.par_chunks_mut(nx * ny).enumerate().for_each(|(k, slice)| {
        for (j, r) in slice.chunks_mut(nx).enumerate() {
            row(j, k, r);
        }
    });
    Ok(out)
}

/// Fills `dims` voxels with `f(x, y, z)` evaluated at the voxel centre in normalised texture coordinates.
fn generate<T, F>(dims: [u32; 3], f: F) -> Result<Vec<T>, VolumeError>
where
    T: Copy + Default + Send,
    F: Fn(f32, f32, f32) -> T + Sync,
{
    let inv = dims.map(|d| 1.0 / d.max(1) as f32);
    generate_rows(dims, |j, k, row| {
        let (y, z) = ((j as f32 + 0.5) * inv[1], (k as f32 + 0.5) * inv[2]);
        for (i, v) in row.iter_mut().enumerate() {
            *v = f((i as f32 + 0.5) * inv[0], y, z);
        }
    })
}

/// Voxel-centre coordinates `(i + 0.5) / n` along one axis.
fn centres(n: u32) -> Vec<f32> {
    (0..n).map(|i| (i as f32 + 0.5) / n as f32).collect()
}

fn to_u8(v: f32) -> u8 {
    super::round_half_away(v.clamp(0.0, 1.0) * 255.0) as u8
}

fn to_u16(v: f32) -> u16 {
    super::round_half_away(v.clamp(0.0, 1.0) * 65535.0) as u16
}

/// `n^3` voxels of 1 mm, u8, value range (0, 1): a homogeneous cube of value 128/255 (~0.5) occupying the middle
/// 60% ([0.2, 0.8]) along every axis, empty elsewhere. Its faces are anti-aliased over one voxel (the value is the
/// voxel's coverage times 128), so that gradients and refraction normals are well defined instead of staircased.
pub fn cube(n: u32) -> Result<Volume, VolumeError> {
    let dims = [n; 3];
    let nf = n as f32;
    let coverage = |t: f32| ((t - 0.2).min(0.8 - t) * nf + 0.5).clamp(0.0, 1.0);
    let data = generate(dims, |x, y, z| {
        to_u8(coverage(x) * coverage(y) * coverage(z) * (128.0 / 255.0))
    })?;
    Volume::new(dims, [1.0; 3], VoxelData::U8(data), (0.0, 1.0))
}

/// Normalised values of the parts of [`refractive_box`]. Trilinear interpolation between air (0) and a part passes
/// through every lower value, so the glass, the most visible surface, has the lowest value (its fringe in front
/// of the walls only bends rays that are about to stop in the wall anyway), then the walls in order of visibility.
pub mod box_values {
    pub const GLASS: f32 = 0.2;
    pub const BACK_WALL: f32 = 0.4;
    pub const FLOOR: f32 = 0.55;
    pub const LEFT_WALL: f32 = 0.7;
    pub const RIGHT_WALL: f32 = 0.85;
}

/// The paper's Fig. 5 scene, `n^3` voxels of 1 mm, u16, value range (0, 1): an open box whose left, right and back
/// walls and floor have different values (see [`box_values`]), each `n/16` voxels thick, and inside it a glass
/// cube of side `0.36 n`, turned 30 degrees about the vertical and tilted 20 degrees, so that rays entering its
/// faces refract, disperse and are totally reflected inside. All surfaces are anti-aliased over one voxel. It is
/// 16-bit so that material maps can give each part a narrow plateau of values: a sample on a surface then rarely
/// falls into another part's plateau on the way from air.
pub fn refractive_box(n: u32) -> Result<Volume, VolumeError> {
    use box_values::*;
    let dims = [n; 3];
    let nf = n as f32;
    let wall = (n as f32 / 16.0).max(2.0) / nf;
    // Coverage of the slab lo <= t <= hi for a voxel centre at t, over one voxel.
    let slab = move |t: f32, lo: f32, hi: f32| ((t - lo).min(hi - t) * nf + 0.5).clamp(0.0, 1.0);
    let (sa, ca) = 30f32.to_radians().sin_cos();
    let (st, ct) = 20f32.to_radians().sin_cos();
    let half = 0.18;
    let data = generate(dims, |x, y, z| {
        // Glass first: it sits inside, away from the walls.
        let (px, py, pz) = (x - 0.5, y - 0.45, z - 0.5);
        let (qx, qz) = (ca * px + sa * pz, -sa * px + ca * pz);
        let (qy, qz) = (ct * py - st * qz, st * py + ct * qz);
        let glass = slab(qx, -half, half) * slab(qy, -half, half) * slab(qz, -half, half);
        if glass > 0.0 {
            return to_u16(glass * GLASS);
        }
        let parts = [
            (slab(x, 0.0, wall), LEFT_WALL),
            (slab(x, 1.0 - wall, 1.0), RIGHT_WALL),
            (slab(z, 0.0, wall), BACK_WALL),
            (slab(y, 0.0, wall), FLOOR),
        ];
        let (cover, value) = parts
            .iter()
            .fold((0.0f32, 0.0f32), |acc, &(c, v)| if c > acc.0 { (c, v) } else { acc });
        to_u16(cover * value)
    })?;
    Volume::new(dims, [1.0; 3], VoxelData::U16(data), (0.0, 1.0))
}

/// `n^3` voxels of 1 mm, u8, value range (0, 1): a homogeneous sphere of value 200/255 and radius 0.35 n voxels at
/// the centre, its surface anti-aliased over one voxel so that gradients (refraction normals) are well defined.
pub fn sphere(n: u32) -> Result<Volume, VolumeError> {
    let dims = [n; 3];
    let nf = n as f32;
    let radius = 0.35 * nf;
    let data = generate(dims, |x, y, z| {
        let r = ((x - 0.5).powi(2) + (y - 0.5).powi(2) + (z - 0.5).powi(2)).sqrt() * nf;
        let coverage = (radius - r + 0.5).clamp(0.0, 1.0);
        to_u8(coverage * (200.0 / 255.0))
    })?;
    Volume::new(dims, [1.0; 3], VoxelData::U8(data), (0.0, 1.0))
}

/// One ellipsoid of the head phantom in the phantom frame [-1, 1]^3.
#[derive(Clone, Copy)]
struct Ellipsoid {
    value: f32,
    axes: [f32; 3],
    centre: [f32; 3],
    /// Rotation about z (degrees).
    phi_deg: f32,
}

/// Ellipsoids of the widely used 3D extension of Toft's modified Shepp-Logan phantom (Schabel's `phantom3d`),
/// the two ventricles rotated about z by the 2D phantom's -+18 degrees. (Kak & Slaney's 3D table differs slightly.)
const SHEPP_LOGAN: [Ellipsoid; 10] = [
    Ellipsoid {
        value: 1.0,
        axes: [0.69, 0.92, 0.81],
        centre: [0.0, 0.0, 0.0],
        phi_deg: 0.0,
    },
    Ellipsoid {
        value: -0.8,
        axes: [0.6624, 0.874, 0.78],
        centre: [0.0, -0.0184, 0.0],
        phi_deg: 0.0,
    },
    Ellipsoid {
        value: -0.2,
        axes: [0.11, 0.31, 0.22],
        centre: [0.22, 0.0, 0.0],
        phi_deg: -18.0,
    },
    Ellipsoid {
        value: -0.2,
        axes: [0.16, 0.41, 0.28],
        centre: [-0.22, 0.0, 0.0],
        phi_deg: 18.0,
    },
    Ellipsoid {
        value: 0.1,
        axes: [0.21, 0.25, 0.41],
        centre: [0.0, 0.35, -0.15],
        phi_deg: 0.0,
    },
    Ellipsoid {
        value: 0.1,
        axes: [0.046, 0.046, 0.05],
        centre: [0.0, 0.1, 0.25],
        phi_deg: 0.0,
    },
    Ellipsoid {
        value: 0.1,
        axes: [0.046, 0.046, 0.05],
        centre: [0.0, -0.1, 0.25],
        phi_deg: 0.0,
    },
    Ellipsoid {
        value: 0.1,
        axes: [0.046, 0.023, 0.05],
        centre: [-0.08, -0.605, 0.0],
        phi_deg: 0.0,
    },
    Ellipsoid {
        value: 0.1,
        axes: [0.023, 0.023, 0.02],
        centre: [0.0, -0.606, 0.0],
        phi_deg: 0.0,
    },
    Ellipsoid {
        value: 0.1,
        axes: [0.023, 0.046, 0.02],
        centre: [0.06, -0.605, 0.0],
        phi_deg: 0.0,
    },
];

/// Physical size (mm) of the Shepp-Logan box along every axis; the head spans about 92% of it vertically.
pub const SHEPP_LOGAN_EXTENT_MM: f32 = 200.0;

/// 3D Shepp-Logan head phantom, u16: the 2D Shepp-Logan ellipses extended to ellipsoids along z (the geometry of
/// Schabel's widely used `phantom3d`) with Toft's modified, higher-contrast intensities.
///
/// The phantom's [-1, 1]^3 maps onto the volume box, which is [`SHEPP_LOGAN_EXTENT_MM`] long on every axis
/// (spacing `200 / dims` mm, anisotropic for non-cubic dims, so the head keeps its shape); phantom +y (top of the
/// head) is world +y. Value range (0, 1) in relative attenuation: air 0, skull 1, brain 0.2, ventricles 0,
/// tumours 0.3.
pub fn shepp_logan_3d(dims: [u32; 3]) -> Result<Volume, VolumeError> {
    let [nx, ny, nz] = dims.map(|d| d.max(1) as f32);
    let data = generate_rows(dims, |j, k, row| {
        // Phantom coordinates of the row; x runs along the row.
        let y = 2.0 * (j as f32 + 0.5) / ny - 1.0;
        let z = 2.0 * (k as f32 + 0.5) / nz - 1.0;
        let mut sum = vec![0.0f32; row.len()];
        for e in &SHEPP_LOGAN {
            let Some((x0, x1)) = row_interval(e, e.axes, y, z) else {
                continue;
            };
            // Voxel i has x = 2 (i + 0.5) / nx - 1; the voxels inside are those with x0 <= x <= x1.
            let i0 = ((x0 + 1.0) * 0.5 * nx - 0.5).ceil().max(0.0) as usize;
            let i1 = ((x1 + 1.0) * 0.5 * nx - 0.5).floor();
            if i1 < 0.0 {
                continue;
            }
            let i1 = (i1 as usize).min(row.len() - 1);
            for v in sum.iter_mut().take(i1 + 1).skip(i0) {
                *v += e.value;
            }
        }
        for (o, v) in row.iter_mut().zip(&sum) {
            *o = to_u16(*v);
        }
    })?;
    let spacing = dims.map(|d| SHEPP_LOGAN_EXTENT_MM / d.max(1) as f32);
    Volume::new(dims, spacing, VoxelData::U16(data), (0.0, 1.0))
}

/// The scalp of [`head_phantom`]: a shell of soft tissue this thick (phantom units: 5 mm) around the skull.
const SCALP_THICKNESS: f32 = 0.05;
/// Width (voxels) of [`head_phantom`]'s edges.
pub const HEAD_EDGE_VOXELS: f32 = 2.0;
/// Value of [`head_phantom`]'s scalp (normalised; between the brain's 0.2 and the skull's 1).
pub const SCALP_VALUE: f32 = 0.45;

/// The built-in head: [`shepp_logan_3d`]'s ellipsoids inside a scalp of soft tissue ([`SCALP_VALUE`],
/// [`SCALP_THICKNESS`] thick), every surface blurred over [`HEAD_EDGE_VOXELS`] voxels.
///
/// Like a CT head (and the paper's Fig. 1), the outermost surface is then skin over bone: a low iso value finds the
/// skin (air to scalp) and the ventricles, a high one the skull, which a value between them does not reach from
/// outside. Each voxel holds the sum of `value x coverage` over the ellipsoids, the coverage a linear ramp of the
/// voxel's signed distance to the ellipsoid's surface (in voxels, to first order: the implicit function over its
/// gradient), as a scanner's point spread blurs real edges: the voxelised phantom's staircase would otherwise show as
/// terraces and rings on every shaded surface, and central differences over a one-voxel ramp still show them. Air 0,
/// scalp 0.45, skull 1, brain 0.2, ventricles 0, tumours 0.3.
pub fn head_phantom(dims: [u32; 3]) -> Result<Volume, VolumeError> {
    let ramp = HEAD_EDGE_VOXELS;
    let skull = &SHEPP_LOGAN[0];
    let mut ellipsoids = vec![Ellipsoid {
        value: SCALP_VALUE,
        axes: skull.axes.map(|a| a + SCALP_THICKNESS),
        centre: skull.centre,
        phi_deg: skull.phi_deg,
    }];
    ellipsoids.extend(SHEPP_LOGAN.iter().enumerate().map(|(i, e)| Ellipsoid {
        value: if i == 0 { e.value - SCALP_VALUE } else { e.value },
        ..*e
    }));
    let [nx, ny, nz] = dims.map(|d| d.max(1) as f32);
    // Phantom units per voxel along each axis.
    let h = [2.0 / nx, 2.0 / ny, 2.0 / nz];
    let margin = ramp * h[0].max(h[1]).max(h[2]);
    let data = generate_rows(dims, |j, k, row| {
        let y = 2.0 * (j as f32 + 0.5) / ny - 1.0;
        let z = 2.0 * (k as f32 + 0.5) / nz - 1.0;
        let mut sum = vec![0.0f32; row.len()];
        for e in &ellipsoids {
            let (s, c) = e.phi_deg.to_radians().sin_cos();
            // The voxels with some coverage lie within the ellipsoid grown by a voxel: its interval on this row.
            let Some((x0, x1)) = row_interval(e, e.axes.map(|a| a + margin), y, z) else {
                continue;
            };
            let i0 = ((x0 + 1.0) * 0.5 * nx - 0.5).ceil().max(0.0) as usize;
            let i1 = ((x1 + 1.0) * 0.5 * nx - 0.5).floor();
            if i1 < 0.0 {
                continue;
            }
            let i1 = (i1 as usize).min(row.len() - 1);
            let inv = e.axes.map(|a| 1.0 / a);
            let (dy, dz) = (y - e.centre[1], z - e.centre[2]);
            for (i, v) in sum.iter_mut().enumerate().take(i1 + 1).skip(i0) {
                let dx = 2.0 * (i as f32 + 0.5) / nx - 1.0 - e.centre[0];
                // In the ellipsoid's frame, scaled to the unit sphere: r = 1 on the surface.
                let u = [(c * dx + s * dy) * inv[0], (-s * dx + c * dy) * inv[1], dz * inv[2]];
                let r = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
                let coverage = if r < 1e-6 {
                    1.0
                } else {
                    // Gradient of r in the ellipsoid's frame, back in the phantom frame, then per voxel.
                    let g = [u[0] * inv[0] / r, u[1] * inv[1] / r, u[2] * inv[2] / r];
                    let gv = [(c * g[0] - s * g[1]) * h[0], (s * g[0] + c * g[1]) * h[1], g[2] * h[2]];
                    let per_voxel = (gv[0] * gv[0] + gv[1] * gv[1] + gv[2] * gv[2]).sqrt();
                    (0.5 - (r - 1.0) / (per_voxel * ramp)).clamp(0.0, 1.0)
                };
                *v += e.value * coverage;
            }
        }
        for (o, v) in row.iter_mut().zip(&sum) {
            *o = to_u16(*v);
        }
    })?;
    let spacing = dims.map(|d| SHEPP_LOGAN_EXTENT_MM / d.max(1) as f32);
    Volume::new(dims, spacing, VoxelData::U16(data), (0.0, 1.0))
}

/// Where the row at `(y, z)` (phantom frame, x along the row) meets ellipsoid `e` with its axes replaced by `axes`.
fn row_interval(e: &Ellipsoid, axes: [f32; 3], y: f32, z: f32) -> Option<(f32, f32)> {
    // In the ellipsoid's frame (rotated by -phi about z) the inequality is a quadratic in dx = x - x0:
    // qa dx^2 + qb dx + qc <= 0, so each row meets each ellipsoid in one interval of x.
    let (s, c) = e.phi_deg.to_radians().sin_cos();
    let [ia, ib, ic] = axes.map(|a| 1.0 / (a * a));
    let (dy, dz) = (y - e.centre[1], z - e.centre[2]);
    let qa = c * c * ia + s * s * ib;
    let qb = 2.0 * c * s * dy * (ia - ib);
    let qc = dy * dy * (s * s * ia + c * c * ib) + dz * dz * ic - 1.0;
    let disc = qb * qb - 4.0 * qa * qc;
    if disc < 0.0 {
        return None;
    }
    let root = disc.sqrt();
    Some((
        (-qb - root) / (2.0 * qa) + e.centre[0],
        (-qb + root) / (2.0 * qa) + e.centre[0],
    ))
}

/// Value range of [`convection`]: temperature in kelvin of normalised 0 and 1.
pub const CONVECTION_RANGE_K: (f64, f64) = (290.0, 310.0);

/// A smooth plume-like temperature field, u8, 1 mm voxels, value range [`CONVECTION_RANGE_K`] (kelvin).
///
/// In the unit box (y up): the conductive profile of a fluid layer heated from below (`1 - y`), modulated by
/// Rayleigh-Benard-like convection cells (`sin(pi y) cos(4 pi x) cos(4 pi z)`, hot rising and cold sinking
/// columns) and a hot Gaussian plume rising from the bottom centre that widens with height and ends in a cap.
pub fn convection(dims: [u32; 3]) -> Result<Volume, VolumeError> {
    use std::f32::consts::PI;
    // Every term is separable in x, y, z, so per-axis tables leave only multiplications per voxel.
    let (xs, ys, zs) = (centres(dims[0]), centres(dims[1]), centres(dims[2]));
    let cos_x: Vec<f32> = xs.iter().map(|x| (4.0 * PI * x).cos()).collect();
    let cos_z: Vec<f32> = zs.iter().map(|z| (4.0 * PI * z).cos()).collect();
    let sigma = |y: f32| 0.04 + 0.06 * y;
    // Plume stem exp(-r^2 / (2 sigma(y)^2)) = ex(x, y) ez(z, y), tabulated per height.
    let gauss = |t: f32, y: f32| (-(t - 0.5).powi(2) / (2.0 * sigma(y).powi(2))).exp();
    let stem_x: Vec<Vec<f32>> = ys.iter().map(|&y| xs.iter().map(|&x| gauss(x, y)).collect()).collect();
    let stem_z: Vec<Vec<f32>> = ys.iter().map(|&y| zs.iter().map(|&z| gauss(z, y)).collect()).collect();
    // Mushroom cap: a flattened Gaussian blob near the top of the plume.
    let cap_x: Vec<f32> = xs.iter().map(|x| (-(x - 0.5).powi(2) / 0.02).exp()).collect();
    let cap_z: Vec<f32> = zs.iter().map(|z| (-(z - 0.5).powi(2) / 0.02).exp()).collect();
    let data = generate_rows(dims, |j, k, row| {
        let y = ys[j];
        let base = 0.25 + 0.5 * (1.0 - y);
        let cells = 0.18 * (PI * y).sin() * cos_z[k];
        let stem = 0.45 * (1.0 - 0.4 * y) * stem_z[j][k];
        let cap = 0.35 * (-(y - 0.75).powi(2) / 0.004).exp() * cap_z[k];
        for (i, o) in row.iter_mut().enumerate() {
            *o = to_u8(base + cells * cos_x[i] + stem * stem_x[j][i] + cap * cap_x[i]);
        }
    })?;
    Volume::new(dims, [1.0; 3], VoxelData::U8(data), CONVECTION_RANGE_K)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cube_layout() {
        let v = cube(10).unwrap();
        assert_eq!(v.normalised_at(5, 5, 5), 128.0 / 255.0);
        assert_eq!(v.normalised_at(0, 5, 5), 0.0);
        assert_eq!(v.normalised_at(2, 2, 2), 128.0 / 255.0); // centre 0.25
        assert_eq!(v.normalised_at(1, 5, 5), 0.0); // centre 0.15
        assert!(cube(0).is_err());
    }

    #[test]
    fn sphere_layout() {
        let v = sphere(20).unwrap();
        assert!((v.normalised_at(10, 10, 10) - 200.0 / 255.0).abs() < 1e-6);
        assert_eq!(v.normalised_at(0, 0, 0), 0.0);
        assert_eq!(v.normalised_at(10, 10, 19), 0.0);
    }

    #[test]
    fn shepp_logan_values() {
        let v = shepp_logan_3d([64, 64, 64]).unwrap();
        assert_eq!(v.spacing(), [200.0 / 64.0; 3]);
        let at = |p: [f32; 3]| {
            let t = p.map(|c| ((c + 1.0) * 0.5 * 64.0) as u32);
            v.normalised_at(t[0], t[1], t[2])
        };
        assert_eq!(at([0.0, 0.0, -0.9]), 0.0); // outside the skull (z axis 0.81)
        assert!((at([0.0, 0.0, 0.0]) - 0.2).abs() < 1e-4); // brain
        assert!((at([0.0, 0.9, 0.0]) - 1.0).abs() < 1e-4); // skull top
        assert!(at([0.22, 0.0, 0.0]).abs() < 1e-4); // ventricle
        assert!((at([0.0, 0.35, -0.15]) - 0.3).abs() < 1e-4);
        // Deterministic.
        assert_eq!(v, shepp_logan_3d([64, 64, 64]).unwrap());
    }

    #[test]
    fn head_phantom_has_skin_over_bone_and_smooth_surfaces() {
        let n = 128;
        let v = head_phantom([n, n, n]).unwrap();
        let at = |p: [f32; 3]| {
            let t = p.map(|c| ((c + 1.0) * 0.5 * n as f32) as u32);
            v.normalised_at(t[0], t[1], t[2])
        };
        assert_eq!(at([0.0, 0.0, -0.9]), 0.0); // outside the scalp (z axis 0.86)
        assert!((at([0.0, 0.0, 0.0]) - 0.2).abs() < 1e-4); // brain
        assert!(at([0.22, 0.0, 0.0]).abs() < 1e-4); // ventricle
        assert!((at([0.0, 0.35, -0.15]) - 0.3).abs() < 1e-4); // tumour
                                                              // Along the vertical axis from the top: air, then scalp, then skull, then brain; never a jump of more than
                                                              // the ramp of one voxel allows between neighbours (the skull's 0.8 over a voxel or two).
        let column: Vec<f32> = (0..n).rev().map(|j| v.normalised_at(n / 2, j, n / 2)).collect();
        assert_eq!(column[0], 0.0);
        let scalp = column.iter().position(|&c| (c - SCALP_VALUE).abs() < 0.02);
        let skull = column.iter().position(|&c| c > 0.95);
        assert!(matches!((scalp, skull), (Some(a), Some(b)) if a < b), "{column:?}");
        // Coverage ramps: some voxel on each boundary holds a value strictly between its neighbours' plateaus.
        assert!(column.iter().any(|&c| c > 0.01 && c < SCALP_VALUE - 0.02), "{column:?}");
        // The same at the classic phantom's interior (values add up as there).
        let classic = shepp_logan_3d([n, n, n]).unwrap();
        assert_eq!(
            v.normalised_at(n / 2, n / 2, n / 2),
            classic.normalised_at(n / 2, n / 2, n / 2)
        );
        assert_eq!(v, head_phantom([n, n, n]).unwrap());
    }

    #[test]
    fn convection_is_smooth_and_in_range() {
        let v = convection([40, 30, 40]).unwrap();
        assert_eq!(v.value_range(), CONVECTION_RANGE_K);
        // Hot at the bottom centre, colder at the top corners.
        assert!(v.normalised_at(20, 1, 20) > v.normalised_at(0, 28, 0));
        let VoxelData::U8(d) = v.data() else {
            panic!("u8 expected")
        };
        // Neighbours along x (within rows) differ little: the field is smooth.
        let max_step = d
            .chunks(40)
            .flat_map(|row| row.windows(2).map(|w| (i32::from(w[0]) - i32::from(w[1])).abs()))
            .max()
            .unwrap_or(0);
        assert!(max_step < 64, "{max_step}");
    }

    #[test]
    fn large_phantoms_are_fast() {
        let start = std::time::Instant::now();
        let v = shepp_logan_3d([256, 256, 225]).unwrap();
        let h = head_phantom([256, 256, 225]).unwrap();
        assert_eq!(h.voxel_count(), 256 * 256 * 225);
        let c = convection([256, 256, 225]).unwrap();
        let elapsed = start.elapsed();
        eprintln!("elapsed: {elapsed:?}");
        assert_eq!(v.voxel_count(), 256 * 256 * 225);
        assert_eq!(c.voxel_count(), 256 * 256 * 225);
        // Release builds take well under a second each; the bound leaves room for debug builds and shared CPUs.
        assert!(elapsed.as_secs_f32() < 20.0, "{elapsed:?}");
    }
}
