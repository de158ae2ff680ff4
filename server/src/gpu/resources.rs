//! CPU-side preparation of GPU data: table packing, volume formats, gradients, empty-space grids.

use super::frame::{
    Optics, PreIntegrationTable, RefractiveMaterial, RgbBackground, SpectralBackground, SpectralMaterial, Voxels,
};
use super::shaders::band_groups;

/// f32 -> IEEE binary16 bits, round to nearest even (what `unpack2x16float` reads back).
pub fn f32_to_f16(x: f32) -> u16 {
    let b = x.to_bits();
    let sign = ((b >> 16) & 0x8000) as u16;
    let exp = ((b >> 23) & 0xff) as i32;
    let man = b & 0x7f_ffff;
    if exp == 0xff {
        return sign | 0x7c00 | if man != 0 { 0x200 } else { 0 };
    }
    let e = exp - 127 + 15;
    if e >= 0x1f {
        return sign | 0x7c00;
    }
    if e <= 0 {
        if e < -10 {
            return sign;
        }
        // Subnormal half: shift the full mantissa (with its implicit bit) into the 10-bit field.
        let m = man | 0x80_0000;
        let shift = (14 - e) as u32;
        let half = 1u32 << (shift - 1);
        let rem = m & ((1u32 << shift) - 1);
        let mut r = m >> shift;
        if rem > half || (rem == half && (r & 1) == 1) {
            r += 1;
        }
        return sign | r as u16;
    }
    let mut r = ((e as u32) << 10) | (man >> 13);
    let rem = man & 0x1fff;
    // A carry out of the mantissa correctly bumps the exponent (up to infinity).
    if rem > 0x1000 || (rem == 0x1000 && (r & 1) == 1) {
        r += 1;
    }
    sign | r as u16
}

/// IEEE binary16 bits -> f32 (for tests and CPU references that want the GPU's quantised values).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h as u32) & 0x8000) << 16;
    let exp = ((h >> 10) & 0x1f) as u32;
    let man = (h & 0x3ff) as u32;
    let bits = match (exp, man) {
        (0, 0) => sign,
        (0, m) => {
            // Subnormal: value = m * 2^-24.
            return f32::from_bits(sign) + (m as f32) * 2f32.powi(-24) * if sign != 0 { -1.0 } else { 1.0 };
        }
        (0x1f, 0) => sign | 0x7f80_0000,
        (0x1f, m) => sign | 0x7f80_0000 | (m << 13),
        (e, m) => sign | ((e + 127 - 15) << 23) | (m << 13),
    };
    f32::from_bits(bits)
}

/// u32 words per KM table entry: bands rounded up to a multiple of 4, so entries are vec4<u32>-aligned.
pub fn km_words_per_entry(bands: u32) -> u32 {
    4 * band_groups(bands)
}

/// Packs R/T (`[entry * bands + band]`) into the shader's table: word b of an entry holds f16(R) in the low and
/// f16(T) in the high 16 bits. Padding words are R = 0, T = 0 so they never delay early termination.
pub fn pack_km_table(entries: u32, bands: u32, r: &[f32], t: &[f32]) -> Vec<u32> {
    let wpe = km_words_per_entry(bands) as usize;
    let b = bands as usize;
    let mut out = vec![0u32; entries as usize * wpe];
    for e in 0..entries as usize {
        for k in 0..b {
            let i = e * b + k;
            let (rv, tv) = (r.get(i).copied().unwrap_or(0.0), t.get(i).copied().unwrap_or(0.0));
            out[e * wpe + k] = f32_to_f16(rv) as u32 | ((f32_to_f16(tv) as u32) << 16);
        }
    }
    out
}

/// Spreads `bands` values into vec4 lanes (`band_groups(bands) * 4` floats), padding with `pad`.
fn lanes(values: &[f32], bands: usize, pad: f32, out: &mut Vec<f32>) {
    let width = band_groups(bands as u32) as usize * 4;
    for k in 0..width {
        out.push(if k < bands {
            values.get(k).copied().unwrap_or(pad)
        } else {
            pad
        });
    }
}

/// K then S lanes per entry. Padding lanes get K = 1e15, S = 0 (an opaque black layer: R = 0, T = 0).
pub fn pack_ks_table(m: &RefractiveMaterial<'_>, bands: u32) -> Vec<f32> {
    let b = bands as usize;
    let mut out = Vec::new();
    for e in 0..m.entries as usize {
        let r = e * b..(e + 1) * b;
        let (k, s) = (m.k.get(r.clone()).unwrap_or(&[]), m.s.get(r).unwrap_or(&[]));
        let w = band_groups(bands) as usize * 4;
        for i in 0..w {
            out.push(if i < b { k.get(i).copied().unwrap_or(0.0) } else { 1e15 });
        }
        lanes(s, b, 0.0, &mut out);
    }
    out
}

/// IOR buffer: one value per entry when the path is shared, `[entry * bands + band]` when dispersive.
pub fn pack_ior(m: &RefractiveMaterial<'_>, bands: u32, dispersive: bool) -> Vec<f32> {
    if dispersive {
        m.ior.to_vec()
    } else {
        m.ior.iter().step_by(bands.max(1) as usize).copied().collect()
    }
}

/// Colour weights as three lane blocks: all R weights, then G, then B.
pub fn pack_weights(weights: &[[f32; 3]], bands: u32) -> Vec<f32> {
    let b = bands as usize;
    let mut out = Vec::new();
    for c in 0..3 {
        let ch: Vec<f32> = weights.iter().map(|w| w[c]).collect();
        lanes(&ch, b, 0.0, &mut out);
    }
    out
}

pub fn pack_spectral_background(bg: &SpectralBackground<'_>, bands: u32) -> Vec<f32> {
    let b = bands as usize;
    let mut out = Vec::new();
    match bg {
        SpectralBackground::Constant(v) => lanes(v, b, 0.0, &mut out),
        SpectralBackground::Image(v) => {
            for px in v.chunks(b.max(1)) {
                lanes(px, b, 0.0, &mut out);
            }
        }
    }
    out
}

pub fn pack_rgb_background(bg: &RgbBackground<'_>) -> Vec<f32> {
    match bg {
        RgbBackground::Color(c) => vec![c[0], c[1], c[2], 1.0],
        RgbBackground::Image(img) => img.iter().flat_map(|c| [c[0], c[1], c[2], 1.0]).collect(),
    }
}

pub fn pack_preintegration(t: &PreIntegrationTable<'_>) -> Vec<f32> {
    t.rgba.iter().flatten().copied().collect()
}

/// A 64-bit content key for cache invalidation (std's SipHash over the bytes).
pub fn content_key(parts: &[&[u8]]) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    for p in parts {
        p.len().hash(&mut h);
        h.write(p);
    }
    h.finish()
}

/// Content key of the optics tables (not the background).
pub fn optics_key(optics: &Optics<'_>) -> u64 {
    match optics {
        Optics::Rgba { table, .. } => content_key(&[bytemuck::cast_slice(table.rgba), &table.size.to_le_bytes()]),
        Optics::Spectral { bands, material, .. } => match material {
            SpectralMaterial::Km(t) => content_key(&[
                b"km",
                &bands.to_le_bytes(),
                &t.entries.to_le_bytes(),
                bytemuck::cast_slice(t.r),
                bytemuck::cast_slice(t.t),
            ]),
            SpectralMaterial::Refractive(m) => content_key(&[
                b"ks",
                &bands.to_le_bytes(),
                &m.entries.to_le_bytes(),
                bytemuck::cast_slice(m.ior),
                bytemuck::cast_slice(m.k),
                bytemuck::cast_slice(m.s),
            ]),
        },
    }
}

/// Per-brick scalar range of a dataset (built once), classified per transfer function into occupancy.
#[derive(Debug, Clone, PartialEq)]
pub struct EmptySpace {
    pub brick_size: u32,
    pub bricks: [u32; 3],
    /// Normalised min / max per brick over the brick's voxels plus a one-voxel apron (what trilinear filtering
    /// inside the brick can reach), x fastest.
    pub min: Vec<f32>,
    pub max: Vec<f32>,
}

impl EmptySpace {
    pub fn build(dims: [u32; 3], voxels: &Voxels<'_>, brick_size: u32) -> Self {
        let bs = brick_size.max(1);
        let bricks = dims.map(|d| d.div_ceil(bs).max(1));
        let n = bricks.iter().map(|&b| b as usize).product();
        let mut min = vec![f32::INFINITY; n];
        let mut max = vec![f32::NEG_INFINITY; n];
        let [dx, dy, dz] = dims.map(|d| d as usize);
        let [bx, by, _] = bricks.map(|b| b as usize);
        let bsz = bs as usize;
        // Each voxel contributes to its own brick and to neighbours whose apron it lies in.
        let reach = |i: usize, nb: usize| {
            let lo = i.saturating_sub(1) / bsz;
            let hi = ((i + 1) / bsz).min(nb - 1);
            lo..=hi
        };
        for z in 0..dz {
            for y in 0..dy {
                for x in 0..dx {
                    let v = voxels.normalised((z * dy + y) * dx + x);
                    for kz in reach(z, bricks[2] as usize) {
                        for ky in reach(y, by) {
                            for kx in reach(x, bx) {
                                let b = (kz * by + ky) * bx + kx;
                                min[b] = min[b].min(v);
                                max[b] = max[b].max(v);
                            }
                        }
                    }
                }
            }
        }
        Self {
            brick_size: bs,
            bricks,
            min,
            max,
        }
    }

    /// Occupancy per brick (1 = must be marched) for a per-entry transparency array: a brick is empty when every
    /// entry the interpolation can touch over its [min, max] range is transparent.
    pub fn classify(&self, transparent: &[bool]) -> Vec<u32> {
        let e = transparent.len();
        if e == 0 {
            return vec![1; self.min.len()];
        }
        // prefix[i] = opaque entries among the first i.
        let mut prefix = Vec::with_capacity(e + 1);
        prefix.push(0u32);
        for &t in transparent {
            let last = prefix.last().copied().unwrap_or(0);
            prefix.push(last + (!t) as u32);
        }
        let scale = (e - 1) as f32;
        self.min
            .iter()
            .zip(&self.max)
            .map(|(&lo, &hi)| {
                // An empty brick range (or NaN) is never skipped.
                if lo.partial_cmp(&hi).is_none_or(|o| o == std::cmp::Ordering::Greater) {
                    return 1;
                }
                // Widened by a relative 1e-3: stored textures (f16) may round values across an entry boundary.
                let a = ((lo * (1.0 - 1e-3) * scale).floor().max(0.0) as usize).min(e - 1);
                let b = ((hi * (1.0 + 1e-3) * scale).ceil().max(0.0) as usize).min(e - 1);
                (prefix[b + 1] - prefix[a] > 0) as u32
            })
            .collect()
    }
}

/// Gradient per voxel centre (per mm of normalised scalar), central differences with one-sided ones at the border,
/// as RGBA16F texels (w = 0).
pub fn gradient_texels(dims: [u32; 3], spacing_mm: [f32; 3], voxels: &Voxels<'_>) -> Vec<u16> {
    let [dx, dy, dz] = dims.map(|d| d as usize);
    let idx = |x: usize, y: usize, z: usize| (z * dy + y) * dx + x;
    let mut out = Vec::with_capacity(dx * dy * dz * 4);
    let diff = |a: f32, b: f32, n: usize, sp: f32| if n == 0 { 0.0 } else { (b - a) / (n as f32 * sp) };
    for z in 0..dz {
        for y in 0..dy {
            for x in 0..dx {
                let (x0, x1) = (x.saturating_sub(1), (x + 1).min(dx - 1));
                let (y0, y1) = (y.saturating_sub(1), (y + 1).min(dy - 1));
                let (z0, z1) = (z.saturating_sub(1), (z + 1).min(dz - 1));
                let gx = diff(
                    voxels.normalised(idx(x0, y, z)),
                    voxels.normalised(idx(x1, y, z)),
                    x1 - x0,
                    spacing_mm[0],
                );
                let gy = diff(
                    voxels.normalised(idx(x, y0, z)),
                    voxels.normalised(idx(x, y1, z)),
                    y1 - y0,
                    spacing_mm[1],
                );
                let gz = diff(
                    voxels.normalised(idx(x, y, z0)),
                    voxels.normalised(idx(x, y, z1)),
                    z1 - z0,
                    spacing_mm[2],
                );
                out.extend([f32_to_f16(gx), f32_to_f16(gy), f32_to_f16(gz), 0]);
            }
        }
    }
    out
}

/// Texture format for the scalar volume: R8Unorm for u8; for u16 R16Unorm where the device has it filterable,
/// else R32Float where float32 filtering exists, else R16Float (11-bit mantissa: coarser than the data).
pub fn volume_format(adapter: &wgpu::Adapter, features: wgpu::Features, voxels: &Voxels<'_>) -> wgpu::TextureFormat {
    use wgpu::TextureFormat as F;
    match voxels {
        Voxels::U8(_) => F::R8Unorm,
        Voxels::U16(_) => {
            let filterable = |f: F| {
                adapter
                    .get_texture_format_features(f)
                    .flags
                    .contains(wgpu::TextureFormatFeatureFlags::FILTERABLE)
            };
            if features.contains(wgpu::Features::TEXTURE_FORMAT_16BIT_NORM) && filterable(F::R16Unorm) {
                F::R16Unorm
            } else if features.contains(wgpu::Features::FLOAT32_FILTERABLE) && filterable(F::R32Float) {
                F::R32Float
            } else {
                F::R16Float
            }
        }
    }
}

/// Texel bytes of the volume in `format` (x fastest), and bytes per texel.
pub fn volume_texels(voxels: &Voxels<'_>, format: wgpu::TextureFormat) -> (Vec<u8>, u32) {
    use wgpu::TextureFormat as F;
    match (voxels, format) {
        (Voxels::U8(v), _) => (v.to_vec(), 1),
        (Voxels::U16(v), F::R16Unorm) => (bytemuck::cast_slice(v).to_vec(), 2),
        (Voxels::U16(v), F::R32Float) => {
            let f: Vec<f32> = v.iter().map(|&x| x as f32 / 65535.0).collect();
            (bytemuck::cast_slice(&f).to_vec(), 4)
        }
        (Voxels::U16(v), _) => {
            let h: Vec<u16> = v.iter().map(|&x| f32_to_f16(x as f32 / 65535.0)).collect();
            (bytemuck::cast_slice(&h).to_vec(), 2)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f16_round_trip_and_rounding() {
        for (x, h) in [
            (0.0f32, 0u16),
            (1.0, 0x3c00),
            (0.5, 0x3800),
            (65504.0, 0x7bff),
            (-2.0, 0xc000),
        ] {
            assert_eq!(f32_to_f16(x), h, "{x}");
            assert_eq!(f16_to_f32(h), x);
        }
        assert_eq!(f32_to_f16(1e6), 0x7c00);
        assert_eq!(f16_to_f32(f32_to_f16(2f32.powi(-24))), 2f32.powi(-24));
        for i in 0..10000 {
            let x = i as f32 / 10000.0;
            let y = f16_to_f32(f32_to_f16(x));
            assert!((x - y).abs() <= x * 2f32.powi(-11) + 2f32.powi(-25), "{x} -> {y}");
        }
    }

    #[test]
    fn km_packing_layout() {
        let r = [0.25f32, 0.5, 0.75, 0.0, 1.0];
        let t = [1.0f32, 0.5, 0.25, 0.125, 0.0];
        let p = pack_km_table(1, 5, &r, &t);
        assert_eq!(p.len(), 8);
        assert_eq!(p[0], 0x3400 | (0x3c00 << 16));
        assert_eq!(p[4], 0x3c00);
        assert_eq!(&p[5..], &[0, 0, 0]);
    }

    #[test]
    fn empty_space_classification() {
        // 16^3 volume: zero except one voxel in brick (1, 0, 0).
        let dims = [16u32, 16, 16];
        let mut v = vec![0u8; 16 * 16 * 16];
        v[9] = 255;
        let es = EmptySpace::build(dims, &Voxels::U8(&v), 8);
        assert_eq!(es.bricks, [2, 2, 2]);
        let mut transparent = vec![false; 256];
        transparent[0] = true;
        let occ = es.classify(&transparent);
        // Brick 1 holds the voxel; brick 0 sees it through its apron only if it is adjacent (x = 9 is not).
        assert_eq!(occ, vec![0, 1, 0, 0, 0, 0, 0, 0]);
        v[9] = 0;
        v[8] = 255;
        let es = EmptySpace::build(dims, &Voxels::U8(&v), 8);
        assert_eq!(es.classify(&transparent), vec![1, 1, 0, 0, 0, 0, 0, 0]);
        assert_eq!(es.classify(&[true; 256]), vec![0; 8]);
    }
}
