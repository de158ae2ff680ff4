//! Regular scalar volumes and their geometry (the paper's eq. 3).
//!
//! **Layout.** Voxel `(i, j, k)` is stored at `i + dims[0] * (j + dims[1] * k)` (x fastest), matching the row order
//! of a 3D texture upload.
//!
//! **Geometry (cell-centred).** The volume fills the axis-aligned box `[-extent/2, extent/2]` in world space (mm),
//! centred at the origin, with `extent = dims * spacing`. Voxel `(i, j, k)` is the centre of its cell:
//! world `((i + 0.5) * spacing - extent / 2, ...)`, texture `((i + 0.5) / dims, ...)`. World axes map to texture axes
//! directly (x -> i, y -> j, z -> k; world y is up). This is the convention of GPU texture sampling with normalised
//! coordinates, so [`Volume::sample`] (trilinear, clamp-to-edge) gives what `textureSampleLevel` with linear filtering
//! and clamp-to-edge addressing gives, up to the hardware's reduced-precision filter weights (8 fractional bits on
//! current GPUs, so expect differences up to about 1/256 of the local voxel difference).

pub mod gradient;
pub mod phantom;

use std::sync::Arc;

use glam::{UVec3, Vec3, Vec3A};

use crate::camera::Ray;

/// Voxel storage. Values are normalised to [0, 1] by the type's maximum (255 or 65535).
#[derive(Debug, Clone, PartialEq)]
pub enum VoxelData {
    U8(Vec<u8>),
    U16(Vec<u16>),
}

impl VoxelData {
    pub fn len(&self) -> usize {
        match self {
            VoxelData::U8(v) => v.len(),
            VoxelData::U16(v) => v.len(),
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Bytes the voxels occupy.
    pub fn byte_size(&self) -> u64 {
        match self {
            VoxelData::U8(v) => v.len() as u64,
            VoxelData::U16(v) => v.len() as u64 * 2,
        }
    }
    /// Normalised value of the voxel at linear index `idx` (panics when out of range, like slice indexing).
    #[inline]
    pub fn normalised(&self, idx: usize) -> f32 {
        match self {
            VoxelData::U8(v) => v[idx].normalised(),
            VoxelData::U16(v) => v[idx].normalised(),
        }
    }
    /// The factor that normalises a stored value: `normalised(i) == stored(i) as f32 * normalising_scale()` bit for
    /// bit (renderers that unpack raw values multiply by it).
    pub fn normalising_scale(&self) -> f32 {
        match self {
            VoxelData::U8(_) => u8::SCALE,
            VoxelData::U16(_) => u16::SCALE,
        }
    }
}

/// Errors building a volume or its derived structures.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VolumeError {
    #[error("volume dims must each be >= 1, got {0:?}")]
    Dims([u32; 3]),
    #[error("volume dims {0:?} overflow the voxel count")]
    DimsOverflow([u32; 3]),
    #[error("volume data length {got} does not match dims (expected {expected})")]
    DataLength { expected: usize, got: usize },
    #[error("volume spacing must be finite and > 0 (mm), got {0:?}")]
    Spacing([f32; 3]),
    #[error("volume value_range must be finite with lo < hi, got {0:?}")]
    ValueRange((f64, f64)),
    #[error("brick size must be >= 1, got {0}")]
    BrickSize(u32),
}

/// A regular scalar volume.
#[derive(Debug, Clone, PartialEq)]
pub struct Volume {
    dims: [u32; 3],
    /// Voxel size in mm along x, y, z.
    spacing: [f32; 3],
    /// Shared, so that a service's dataset store and its renderers hold one copy of the voxels.
    data: Arc<VoxelData>,
    /// Data units (e.g. Hounsfield units for CT) of normalised values 0 and 1.
    value_range: (f64, f64),
}

impl Volume {
    pub fn new(
        dims: [u32; 3],
        spacing: [f32; 3],
        data: impl Into<Arc<VoxelData>>,
        value_range: (f64, f64),
    ) -> Result<Self, VolumeError> {
        let data = data.into();
        if dims.contains(&0) {
            return Err(VolumeError::Dims(dims));
        }
        let expected = voxel_count(dims).ok_or(VolumeError::DimsOverflow(dims))?;
        if data.len() != expected {
            return Err(VolumeError::DataLength {
                expected,
                got: data.len(),
            });
        }
        if !spacing.iter().all(|s| s.is_finite() && *s > 0.0) {
            return Err(VolumeError::Spacing(spacing));
        }
        let (lo, hi) = value_range;
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(VolumeError::ValueRange(value_range));
        }
        Ok(Volume {
            dims,
            spacing,
            data,
            value_range,
        })
    }

    pub fn dims(&self) -> [u32; 3] {
        self.dims
    }
    pub fn spacing(&self) -> [f32; 3] {
        self.spacing
    }
    pub fn data(&self) -> &VoxelData {
        &self.data
    }
    /// The voxel buffer itself, shared with whoever built the volume from an `Arc`.
    pub fn shared_data(&self) -> &Arc<VoxelData> {
        &self.data
    }
    pub fn value_range(&self) -> (f64, f64) {
        self.value_range
    }
    pub fn voxel_count(&self) -> usize {
        self.data.len()
    }
    /// The smallest voxel spacing (mm): the unit of ray step lengths and of transfer-function opacities.
    pub fn min_spacing(&self) -> f32 {
        self.spacing[0].min(self.spacing[1]).min(self.spacing[2])
    }
    /// Box size in mm.
    pub fn extent(&self) -> Vec3 {
        UVec3::from_array(self.dims).as_vec3() * Vec3::from_array(self.spacing)
    }
    /// World-space (mm) bounding box `(min, max)`, centred at the origin.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        let half = 0.5 * self.extent();
        (-half, half)
    }
    /// World (mm) to normalised texture coordinates (the box maps to [0, 1]^3; outside points map outside).
    pub fn world_to_texture(&self, p: Vec3) -> Vec3 {
        p / self.extent() + 0.5
    }
    pub fn texture_to_world(&self, t: Vec3) -> Vec3 {
        (t - 0.5) * self.extent()
    }
    /// World position (mm) of the centre of voxel `(i, j, k)`.
    pub fn voxel_center(&self, i: u32, j: u32, k: u32) -> Vec3 {
        (UVec3::new(i, j, k).as_vec3() + 0.5) * Vec3::from_array(self.spacing) - 0.5 * self.extent()
    }

    #[inline]
    fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] as usize * (j + self.dims[1] as usize * k)
    }

    /// The central difference of trilinear samples one texel either side along each axis, `sample(p + e_a / n_a) -
    /// sample(p - e_a / n_a)` per axis (unscaled): what six [`Volume::sample`] calls give, up to float rounding
    /// (the samples' shared weights are factored out), with the voxel type matched once.
    pub(crate) fn central_differences(&self, p: Vec3) -> [f32; 3] {
        match &*self.data {
            VoxelData::U8(v) => Texels::new(self.dims, v).central_differences(p),
            VoxelData::U16(v) => Texels::new(self.dims, v).central_differences(p),
        }
    }

    /// Normalised value of voxel `(i, j, k)`; indices beyond the volume clamp to the edge.
    pub fn normalised_at(&self, i: u32, j: u32, k: u32) -> f32 {
        let i = i.min(self.dims[0] - 1) as usize;
        let j = j.min(self.dims[1] - 1) as usize;
        let k = k.min(self.dims[2] - 1) as usize;
        self.data.normalised(self.index(i, j, k))
    }

    /// Clamp-to-edge fetch with signed indices (for stencils that step outside).
    #[inline]
    pub(crate) fn fetch_clamped(&self, i: i64, j: i64, k: i64) -> f32 {
        let c = |v: i64, n: u32| v.clamp(0, i64::from(n) - 1) as usize;
        self.data
            .normalised(self.index(c(i, self.dims[0]), c(j, self.dims[1]), c(k, self.dims[2])))
    }

    /// Normalised value to data units.
    pub fn to_data_units(&self, v_norm: f64) -> f64 {
        let (lo, hi) = self.value_range;
        lo + v_norm * (hi - lo)
    }
    /// Data units to normalised value (not clamped).
    pub fn to_normalised(&self, v_data: f64) -> f64 {
        let (lo, hi) = self.value_range;
        (v_data - lo) / (hi - lo)
    }

    /// Trilinear sample at normalised texture coordinates with clamp-to-edge, as GPU linear filtering does.
    #[inline]
    pub fn sample(&self, p_texture: Vec3) -> f32 {
        // One match per sample, not per texel.
        match &*self.data {
            VoxelData::U8(v) => Texels::new(self.dims, v).sample(p_texture),
            VoxelData::U16(v) => Texels::new(self.dims, v).sample(p_texture),
        }
    }
}

/// A voxel type the hot loops read directly, normalised to [0, 1] by the type's maximum.
pub trait Texel: Copy + Send + Sync + 'static {
    /// 1 / the type's maximum, as f32.
    const SCALE: f32;
    fn normalised(self) -> f32;
}

impl Texel for u8 {
    const SCALE: f32 = 1.0 / 255.0;
    #[inline(always)]
    fn normalised(self) -> f32 {
        f32::from(self) * Self::SCALE
    }
}

impl Texel for u16 {
    const SCALE: f32 = 1.0 / 65535.0;
    #[inline(always)]
    fn normalised(self) -> f32 {
        f32::from(self) * Self::SCALE
    }
}

/// A volume's voxels at their concrete type, so that a ray marcher matches the voxel type once per ray, not once
/// per sample or per fetch.
#[derive(Debug, Clone, Copy)]
pub struct Texels<'a, T> {
    dims: [u32; 3],
    data: &'a [T],
}

impl<'a, T: Texel> Texels<'a, T> {
    /// `data` is `dims`' voxels, x fastest (as a [`Volume`] holds them).
    ///
    /// Panics when `data` does not hold exactly that many voxels: the unchecked reads below rely on it.
    pub fn new(dims: [u32; 3], data: &'a [T]) -> Self {
        assert_eq!(
            voxel_count(dims),
            Some(data.len()),
            "texels must match their dimensions"
        );
        Self { dims, data }
    }

    /// The voxel at linear index `i`, which comes from clamped taps ([`taps3`], [`difference_taps3`]).
    #[inline(always)]
    fn fetch(&self, i: usize) -> f32 {
        debug_assert!(i < self.data.len());
        // SAFETY: taps clamp every axis index to `0..dims[a]`, so the linear index is below the product of the
        // dimensions, which `new` checked to be the data's length.
        unsafe { self.data.get_unchecked(i) }.normalised()
    }

    /// [`Volume::sample`].
    #[inline(always)]
    pub fn sample(&self, p_texture: Vec3) -> f32 {
        trilinear(self.dims, p_texture, |i| self.fetch(i))
    }

    /// [`Volume::central_differences`].
    #[inline(always)]
    pub fn central_differences(&self, p_texture: Vec3) -> [f32; 3] {
        central_differences(self.dims, p_texture, |i| self.fetch(i))
    }
}

/// `v.round() as i32` (half away from zero) for `|v| < 2^31`, NaN as 0, without the libm call `f32::round` makes
/// on x86-64's baseline (no SSE4.1 `roundss`): the truncation is one instruction, and the fraction `v - trunc(v)`
/// is exact. The per-voxel packing of gradients ([`gradient::GradientVolume::central_differences`]) and the
/// phantoms' voxels round three and one values per voxel: with the call, the rounds took a quarter of the packing.
#[inline]
pub(crate) fn round_half_away(v: f32) -> i32 {
    let t = v as i32;
    let frac = v - t as f32;
    t + i32::from(frac >= 0.5) - i32::from(frac <= -0.5)
}

/// `dims[0] * dims[1] * dims[2]` without overflow.
pub(crate) fn voxel_count(dims: [u32; 3]) -> Option<usize> {
    (dims[0] as usize)
        .checked_mul(dims[1] as usize)?
        .checked_mul(dims[2] as usize)
}

/// Texture coordinate `p` on `dims` texels, per axis: `f = floor(u)` of `u = t n - 1/2` (NaN coordinates read as
/// 0, so that they sample texel 0 rather than propagate through the index arithmetic), the weight `u - f` of texel
/// `f + 1`, and the last texel `n - 1`, all three axes at once in SIMD lanes (`floor` has no baseline x86-64
/// instruction, and a scalar floor per axis dominated profiles).
#[inline(always)]
fn texel_floor3(dims: [u32; 3], p: Vec3) -> (Vec3A, Vec3A, Vec3A) {
    let n = Vec3A::new(dims[0] as f32, dims[1] as f32, dims[2] as f32);
    let u = Vec3A::from(p) * n - 0.5;
    let u = Vec3A::select(u.is_nan_mask(), Vec3A::ZERO, u);
    let f = u.floor();
    // n >= 1 texels (a volume has no empty axis); n - 1 is exact below 2^24.
    (f, u - f, (n - 1.0).max(Vec3A::ZERO))
}

/// Integer texel indices of the lanes of `f` (exact integers) clamped to `0..=last`, clamped as floats, so that
/// huge and infinite coordinates land on the edge like small ones.
#[inline(always)]
fn clamped_texels(f: Vec3A, last: Vec3A) -> [usize; 3] {
    let c = f.max(Vec3A::ZERO).min(last);
    // In range after the clamp, so truncation is exact and cannot saturate: one conversion for the three lanes.
    #[cfg(target_arch = "x86_64")]
    // SAFETY: SSE2 is part of the x86-64 baseline, so the instruction always exists.
    let i: [i32; 4] = bytemuck::cast(unsafe { std::arch::x86_64::_mm_cvttps_epi32(c.into()) });
    #[cfg(not(target_arch = "x86_64"))]
    let i = [c.x as i32, c.y as i32, c.z as i32];
    [i[0] as usize, i[1] as usize, i[2] as usize]
}

/// The taps of texture coordinate `p` on every axis: the two clamped texel indices and the weight of the second.
#[inline(always)]
pub(crate) fn taps3(dims: [u32; 3], p: Vec3) -> [(usize, usize, f32); 3] {
    let (f, w, last) = texel_floor3(dims, p);
    let (i0, i1) = (clamped_texels(f, last), clamped_texels(f + 1.0, last));
    [(i0[0], i1[0], w.x), (i0[1], i1[1], w.y), (i0[2], i1[2], w.z)]
}

/// See [`Volume::central_differences`]. Per axis `a`, the two samples one texel apart share their weights, so
/// their difference is the trilinear filter of per-row differences: along `a`, `(c - a0) (1 - w) + (d - b) w` over the
/// texels `f - 1, f, f + 1, f + 2` (clamped) of the base position's `f = floor(u)`, then bilinear across. That reads
/// the 2x2x2 core once and 8 texels beyond it per axis: 32 fetches instead of 48, 21 lerps instead of 42.
#[inline(always)]
fn central_differences(dims: [u32; 3], p: Vec3, fetch: impl Fn(usize) -> f32 + Copy) -> [f32; 3] {
    let ([sx, sy, sz], w) = difference_taps3(dims, p);
    let (wx, wy, wz) = (w.x, w.y, w.z);
    let (nx, nxy) = (dims[0] as usize, dims[0] as usize * dims[1] as usize);
    let (oy, oz) = (sy.map(|y| y * nx), sz.map(|z| z * nxy));
    // The difference of the two samples along an axis on one row of the core: texels `base + o[0..4]`.
    macro_rules! along {
        ($base:expr, $o:expr, $w:expr) => {{
            let base = $base;
            lerp(
                fetch(base + $o[2]) - fetch(base + $o[0]),
                fetch(base + $o[3]) - fetch(base + $o[1]),
                $w,
            )
        }};
    }
    // Along x on the core's rows (y, z) in {1, 2}^2, then bilinear in y and z; likewise for y and z.
    let dx = lerp(
        lerp(along!(oy[1] + oz[1], sx, wx), along!(oy[2] + oz[1], sx, wx), wy),
        lerp(along!(oy[1] + oz[2], sx, wx), along!(oy[2] + oz[2], sx, wx), wy),
        wz,
    );
    let dy = lerp(
        lerp(along!(sx[1] + oz[1], oy, wy), along!(sx[2] + oz[1], oy, wy), wx),
        lerp(along!(sx[1] + oz[2], oy, wy), along!(sx[2] + oz[2], oy, wy), wx),
        wz,
    );
    let dz = lerp(
        lerp(along!(sx[1] + oy[1], oz, wz), along!(sx[2] + oy[1], oz, wz), wx),
        lerp(along!(sx[1] + oy[2], oz, wz), along!(sx[2] + oy[2], oz, wz), wx),
        wy,
    );
    [dx, dy, dz]
}

#[inline(always)]
fn lerp(a: f32, b: f32, w: f32) -> f32 {
    a * (1.0 - w) + b * w
}

/// Per axis, texels `f - 1, f, f + 1, f + 2` (clamped to the volume) around texture coordinate `p`,
/// `f = floor(t n - 1/2)`, and the weight of `f + 1`: a sample one texel either side filters `f + 1, f + 2` or
/// `f - 1, f` with that same weight.
#[inline(always)]
fn difference_taps3(dims: [u32; 3], p: Vec3) -> ([[usize; 4]; 3], Vec3A) {
    let (f, w, last) = texel_floor3(dims, p);
    let at = |k: f32| clamped_texels(f + k, last);
    let (m, z, o, t) = (at(-1.0), at(0.0), at(1.0), at(2.0));
    ([0, 1, 2].map(|a| [m[a], z[a], o[a], t[a]]), w)
}

/// Trilinear filter over texels addressed by linear index (x fastest), clamp-to-edge: the eight indices come from
/// four row bases, and the arithmetic is `a (1 - w) + b w` in x, then y, then z (what the GPU mirrors).
#[inline(always)]
pub(crate) fn trilinear<T, F>(dims: [u32; 3], p: Vec3, fetch: F) -> T
where
    T: Copy + std::ops::Mul<f32, Output = T> + std::ops::Add<Output = T>,
    F: Fn(usize) -> T,
{
    trilinear_taps(dims, taps3(dims, p), fetch)
}

/// [`trilinear`] with the taps given (samples that share an axis's coordinate share its taps, bit for bit).
#[inline(always)]
pub(crate) fn trilinear_taps<T, F>(dims: [u32; 3], taps: [(usize, usize, f32); 3], fetch: F) -> T
where
    T: Copy + std::ops::Mul<f32, Output = T> + std::ops::Add<Output = T>,
    F: Fn(usize) -> T,
{
    let [(x0, x1, wx), (y0, y1, wy), (z0, z1, wz)] = taps;
    let (nx, ny) = (dims[0] as usize, dims[1] as usize);
    let (r00, r10) = (nx * (y0 + ny * z0), nx * (y1 + ny * z0));
    let (r01, r11) = (nx * (y0 + ny * z1), nx * (y1 + ny * z1));
    let lerp = |a: T, b: T, w: f32| a * (1.0 - w) + b * w;
    let c00 = lerp(fetch(r00 + x0), fetch(r00 + x1), wx);
    let c10 = lerp(fetch(r10 + x0), fetch(r10 + x1), wx);
    let c01 = lerp(fetch(r01 + x0), fetch(r01 + x1), wx);
    let c11 = lerp(fetch(r11 + x0), fetch(r11 + x1), wx);
    lerp(lerp(c00, c10, wy), lerp(c01, c11, wy), wz)
}

/// Ray / axis-aligned box intersection (slab method). Returns `(t_near, t_far)` with `t_near` clamped to >= 0 (a ray
/// starting inside the box enters at 0), or `None` when the ray misses the box or the box lies behind it. Axis-parallel
/// rays are handled explicitly (no 0 * inf), so rays in a face plane count as hitting.
pub fn intersect_box(ray: &Ray, bounds: (Vec3, Vec3)) -> Option<(f32, f32)> {
    let (lo, hi) = bounds;
    let mut t_near = 0.0f32;
    let mut t_far = f32::INFINITY;
    for a in 0..3 {
        let (o, d) = (ray.origin[a], ray.dir[a]);
        if d == 0.0 {
            if o < lo[a] || o > hi[a] {
                return None;
            }
            continue;
        }
        let inv = 1.0 / d;
        let (t0, t1) = ((lo[a] - o) * inv, (hi[a] - o) * inv);
        let (t0, t1) = if t0 <= t1 { (t0, t1) } else { (t1, t0) };
        // max/min ignore NaN (from a non-finite ray), which then falls through to the final check.
        t_near = t_near.max(t0);
        t_far = t_far.min(t1);
    }
    (t_near <= t_far && t_far.is_finite()).then_some((t_near, t_far))
}

/// Per-brick min/max of normalised values for empty-space skipping.
#[derive(Debug, Clone, PartialEq)]
pub struct MinMaxGrid {
    /// Brick edge length in voxels.
    pub brick: u32,
    /// Number of bricks along each axis (`ceil(dims / brick)`).
    pub bricks: [u32; 3],
    /// `[min, max]` per brick, brick `(bx, by, bz)` at `bx + bricks[0] * (by + bricks[1] * bz)`.
    pub ranges: Vec<[f32; 2]>,
}

impl MinMaxGrid {
    /// The `[min, max]` of brick `(bx, by, bz)` (clamped to the grid).
    pub fn range(&self, bx: u32, by: u32, bz: u32) -> [f32; 2] {
        let b = self.bricks;
        let idx = bx.min(b[0] - 1) as usize
            + b[0] as usize * (by.min(b[1] - 1) as usize + b[1] as usize * bz.min(b[2] - 1) as usize);
        self.ranges[idx]
    }
    /// The brick containing normalised texture coordinate `p` (clamped into the volume).
    pub fn brick_of(&self, p_texture: Vec3, dims: [u32; 3]) -> [u32; 3] {
        let mut out = [0u32; 3];
        for a in 0..3 {
            let v = (p_texture[a] * dims[a] as f32).floor();
            let v = if v.is_nan() {
                0.0
            } else {
                v.clamp(0.0, (dims[a] - 1) as f32)
            } as u32;
            out[a] = (v / self.brick).min(self.bricks[a] - 1);
        }
        out
    }
}

/// Min/max per brick of `brick^3` voxels. Brick `b` along an axis owns voxels `[b*brick, (b+1)*brick)`, i.e. texture
/// coordinates `[b*brick/dims, (b+1)*brick/dims]`; a trilinear sample anywhere in that range reads voxels one beyond
/// on each side, so the range includes a one-voxel apron (clamped at the volume's edges).
pub fn brick_min_max(volume: &Volume, brick: u32) -> Result<MinMaxGrid, VolumeError> {
    use rayon::prelude::*;
    if brick == 0 {
        return Err(VolumeError::BrickSize(brick));
    }
    let dims = volume.dims();
    let bricks = dims.map(|d| d.div_ceil(brick));
    let n = voxel_count(bricks).ok_or(VolumeError::DimsOverflow(bricks))?;
    let ranges = (0..n)
        .into_par_iter()
        .map(|idx| {
            let bx = (idx % bricks[0] as usize) as u32;
            let by = ((idx / bricks[0] as usize) % bricks[1] as usize) as u32;
            let bz = (idx / (bricks[0] as usize * bricks[1] as usize)) as u32;
            let span = |b: u32, d: u32| {
                let lo = (b * brick).saturating_sub(1);
                let hi = ((b + 1).saturating_mul(brick)).min(d - 1);
                (lo as usize, hi as usize)
            };
            let (x0, x1) = span(bx, dims[0]);
            let (y0, y1) = span(by, dims[1]);
            let (z0, z1) = span(bz, dims[2]);
            let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
            for k in z0..=z1 {
                for j in y0..=y1 {
                    let row = volume.index(0, j, k);
                    for i in x0..=x1 {
                        let v = volume.data.normalised(row + i);
                        lo = lo.min(v);
                        hi = hi.max(v);
                    }
                }
            }
            [lo, hi]
        })
        .collect();
    Ok(MinMaxGrid { brick, bricks, ranges })
}

#[cfg(test)]
mod tests {
    /// Every stored value of both types times the normalising scale is its normalised value, bit for bit.
    #[test]
    fn the_normalising_scale_is_the_normalisation_for_every_value() {
        use super::VoxelData;
        let u8s = VoxelData::U8((0..=255).collect());
        let u16s = VoxelData::U16((0..=65535).collect());
        for data in [u8s, u16s] {
            let scale = data.normalising_scale();
            for i in 0..data.len() {
                assert_eq!((i as f32 * scale).to_bits(), data.normalised(i).to_bits(), "{i}");
            }
            assert_eq!(data.normalised(data.len() - 1), 1.0);
        }
    }

    #[test]
    fn rounding_half_away_is_f32_round() {
        let check = |v: f32| assert_eq!(round_half_away(v), v.round() as i32, "{v}");
        // Every f32 of magnitude up to 2^17 in strides of its bit pattern, both signs, and the halves around them.
        for bits in (0..0x4800_0000u32).step_by(97) {
            let v = f32::from_bits(bits);
            for v in [v, -v, v.floor() + 0.5, -(v.floor() + 0.5)] {
                check(v);
            }
        }
        for v in [
            0.5,
            1.5,
            2.5,
            -0.5,
            -1.5,
            0.499_999_97,
            -0.499_999_97,
            32767.5,
            -32767.5,
            8_388_607.5,
            1e9,
            -1e9,
        ] {
            check(v);
        }
        assert_eq!(round_half_away(-0.0), 0);
        assert_eq!(round_half_away(f32::NAN), 0);
    }

    #[test]
    fn simd_floor_is_floor() {
        // The samplers and the empty-space grid floor three lanes at once with glam's SSE2 floor.
        let floor = |v: f32| glam::Vec3A::splat(v).floor().x;
        let mut x = 0x1234_5678u32;
        let specials = [
            0.0f32,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            0.999_999_9,
            -0.999_999_9,
            8_388_607.5,
            -8_388_607.5,
            8_388_608.0,
            1e9,
            -1e9,
            3e38,
            -3e38,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MIN_POSITIVE,
            -f32::MIN_POSITIVE,
        ];
        for v in specials {
            // Equal as numbers (-0 may come out as +0, which indexes and weighs alike).
            assert_eq!(floor(v), v.floor(), "{v}");
        }
        for _ in 0..200_000 {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            let v = f32::from_bits(x);
            if v.is_finite() {
                assert_eq!(floor(v), v.floor(), "{v}");
            }
        }
    }

    use super::*;

    fn ramp(dims: [u32; 3], spacing: [f32; 3]) -> Volume {
        let n = voxel_count(dims).unwrap();
        let data = (0..n)
            .map(|idx| {
                let i = idx % dims[0] as usize;
                let j = (idx / dims[0] as usize) % dims[1] as usize;
                let k = idx / (dims[0] * dims[1]) as usize;
                (i * 100 + j * 30 + k * 7) as u16
            })
            .collect();
        Volume::new(dims, spacing, VoxelData::U16(data), (-1000.0, 3000.0)).unwrap()
    }

    #[test]
    fn validation() {
        let ok = || VoxelData::U8(vec![0; 8]);
        assert!(Volume::new([2, 2, 2], [1.0; 3], ok(), (0.0, 1.0)).is_ok());
        assert_eq!(
            Volume::new([0, 2, 2], [1.0; 3], ok(), (0.0, 1.0)),
            Err(VolumeError::Dims([0, 2, 2]))
        );
        assert!(matches!(
            Volume::new([2, 2, 3], [1.0; 3], ok(), (0.0, 1.0)),
            Err(VolumeError::DataLength { expected: 12, got: 8 })
        ));
        assert!(matches!(
            Volume::new([u32::MAX; 3], [1.0; 3], ok(), (0.0, 1.0)),
            Err(VolumeError::DimsOverflow(_) | VolumeError::DataLength { .. })
        ));
        for s in [
            [0.0, 1.0, 1.0],
            [1.0, -1.0, 1.0],
            [1.0, 1.0, f32::NAN],
            [f32::INFINITY, 1.0, 1.0],
        ] {
            assert!(matches!(
                Volume::new([2, 2, 2], s, ok(), (0.0, 1.0)),
                Err(VolumeError::Spacing(_))
            ));
        }
        for r in [(1.0, 1.0), (2.0, 1.0), (f64::NAN, 1.0), (0.0, f64::INFINITY)] {
            assert!(matches!(
                Volume::new([2, 2, 2], [1.0; 3], ok(), r),
                Err(VolumeError::ValueRange(_))
            ));
        }
        assert!(VolumeError::Spacing([0.0; 3]).to_string().contains("spacing"));
    }

    #[test]
    fn geometry_and_units() {
        let v = ramp([4, 5, 6], [0.5, 1.0, 2.0]);
        let (lo, hi) = v.bounds();
        assert_eq!(hi, Vec3::new(1.0, 2.5, 6.0));
        assert_eq!(lo, -hi);
        assert_eq!(v.min_spacing(), 0.5);
        assert_eq!(v.world_to_texture(lo), Vec3::ZERO);
        assert_eq!(v.world_to_texture(hi), Vec3::ONE);
        // Voxel centres map to texel centres (i + 0.5) / dims.
        let c = v.world_to_texture(v.voxel_center(1, 2, 3));
        assert!((c - Vec3::new(1.5 / 4.0, 2.5 / 5.0, 3.5 / 6.0)).abs().max_element() < 1e-6);
        assert!((v.texture_to_world(c) - v.voxel_center(1, 2, 3)).abs().max_element() < 1e-6);
        assert_eq!(v.to_data_units(0.25), 0.0);
        assert!((v.to_normalised(v.to_data_units(0.7)) - 0.7).abs() < 1e-12);
        let u8v = Volume::new([1, 1, 2], [1.0; 3], VoxelData::U8(vec![255, 51]), (0.0, 1.0)).unwrap();
        assert_eq!(u8v.normalised_at(0, 0, 0), 1.0);
        assert!((u8v.normalised_at(0, 0, 1) - 0.2).abs() < 1e-7);
        assert_eq!(u8v.normalised_at(5, 5, 5), u8v.normalised_at(0, 0, 1));
    }

    #[test]
    fn sample_hits_texel_centres_and_interpolates() {
        let v = ramp([4, 5, 6], [1.0; 3]);
        let d = Vec3::new(4.0, 5.0, 6.0);
        for (i, j, k) in [(0, 0, 0), (3, 4, 5), (1, 2, 3)] {
            let t = (Vec3::new(i as f32, j as f32, k as f32) + 0.5) / d;
            assert!((v.sample(t) - v.normalised_at(i, j, k)).abs() < 1e-6);
        }
        // Halfway between texels along x is the mean.
        let t = Vec3::new(2.0, 2.5, 3.5) / d;
        let expect = 0.5 * (v.normalised_at(1, 2, 3) + v.normalised_at(2, 2, 3));
        assert!((v.sample(t) - expect).abs() < 1e-6);
        // Clamp-to-edge outside the texel-centre range and outside [0, 1].
        assert_eq!(v.sample(Vec3::new(-3.0, 0.0, 0.0)), v.normalised_at(0, 0, 0));
        assert_eq!(v.sample(Vec3::splat(0.01)), v.normalised_at(0, 0, 0));
        assert_eq!(v.sample(Vec3::splat(7.0)), v.normalised_at(3, 4, 5));
        assert!(v.sample(Vec3::NAN).is_finite());
    }

    #[test]
    fn box_intersection() {
        let b = (Vec3::splat(-1.0), Vec3::splat(1.0));
        let r = Ray {
            origin: Vec3::new(0.0, 0.0, 5.0),
            dir: -Vec3::Z,
        };
        assert_eq!(intersect_box(&r, b), Some((4.0, 6.0)));
        // Inside: t_near clamps to 0.
        let r = Ray {
            origin: Vec3::ZERO,
            dir: Vec3::X,
        };
        assert_eq!(intersect_box(&r, b), Some((0.0, 1.0)));
        // Behind.
        let r = Ray {
            origin: Vec3::new(0.0, 0.0, 5.0),
            dir: Vec3::Z,
        };
        assert_eq!(intersect_box(&r, b), None);
        // Axis-parallel, outside the slab.
        let r = Ray {
            origin: Vec3::new(2.0, 0.0, 5.0),
            dir: -Vec3::Z,
        };
        assert_eq!(intersect_box(&r, b), None);
        // Axis-parallel exactly in a face plane (0 * inf would give NaN).
        let r = Ray {
            origin: Vec3::new(1.0, 0.0, 5.0),
            dir: -Vec3::Z,
        };
        assert_eq!(intersect_box(&r, b), Some((4.0, 6.0)));
        // Diagonal miss.
        let r = Ray {
            origin: Vec3::new(3.0, 0.0, 0.0),
            dir: Vec3::new(1.0, 1.0, 0.0).normalize(),
        };
        assert_eq!(intersect_box(&r, b), None);
        let r = Ray {
            origin: Vec3::NAN,
            dir: Vec3::X,
        };
        assert_eq!(intersect_box(&r, b), None);
    }

    #[test]
    fn bricks_bound_trilinear_samples() {
        let v = phantom::shepp_logan_3d([37, 29, 23]).unwrap();
        let dims = v.dims();
        let grid = brick_min_max(&v, 8).unwrap();
        assert_eq!(grid.bricks, [5, 4, 3]);
        assert_eq!(brick_min_max(&v, 0), Err(VolumeError::BrickSize(0)));
        let mut rng = crate::test_rng::XorShift(0x1234_5678_9abc_def0);
        let mut rnd = || rng.next_f32();
        for _ in 0..20000 {
            let p = Vec3::new(rnd(), rnd(), rnd());
            let s = v.sample(p);
            let [bx, by, bz] = grid.brick_of(p, dims);
            let [lo, hi] = grid.range(bx, by, bz);
            assert!(s >= lo - 1e-6 && s <= hi + 1e-6, "{p} {s} not in [{lo}, {hi}]");
        }
        // Samples exactly on brick faces belong to both neighbours.
        for bx in 1..grid.bricks[0] {
            let x = (bx * 8) as f32 / dims[0] as f32;
            for t in [0.1f32, 0.5, 0.9] {
                let p = Vec3::new(x, t, t);
                let s = v.sample(p);
                for b in [bx - 1, bx] {
                    let [by, bz] = [grid.brick_of(p, dims)[1], grid.brick_of(p, dims)[2]];
                    let [lo, hi] = grid.range(b, by, bz);
                    assert!(s >= lo - 1e-6 && s <= hi + 1e-6);
                }
            }
        }
    }
}
