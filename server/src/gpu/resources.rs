//! Turns the `shared` scene's tables into GPU buffer contents. Nothing here computes optics: it only reorders what
//! the CPU reference uses into vec4 lanes (bands rounded up to a multiple of 4) and appends the means the shaders
//! read for rays that miss the background plane.

use spectravol_shared::color::Rgb;
use spectravol_shared::optics::km_table::KsTable;
use spectravol_shared::render::background::{BackgroundImage, SpectralBackground};
use spectravol_shared::render::surface::Surfaces;
use spectravol_shared::transfer::preintegration::PreIntegrationTable;
use spectravol_shared::volume::gradient::GradientVolume;
use spectravol_shared::volume::{Volume, VoxelData};

use super::shaders::band_groups;

/// Normalised voxel values exactly as the CPU reads them (`VoxelData::normalised`), x fastest.
pub fn volume_values(volume: &Volume) -> Vec<f32> {
    let data = volume.data();
    (0..volume.voxel_count()).map(|i| data.normalised(i)).collect()
}

/// The raw voxel values in pairs along x, x fastest: texel (x, y, z) holds voxel (x, y, z) in its low 16 bits and
/// voxel (x + 1, y, z) in its high 16 bits, or the voxel itself again on the last column (clamp to edge). 8-bit
/// values are widened, not rescaled: the shader normalises by `VoxelData::normalising_scale` as the CPU does.
pub fn volume_pairs(volume: &Volume) -> Vec<u32> {
    fn pairs<T: Copy + Into<u32>>(values: &[T], row: usize) -> Vec<u32> {
        let mut out = Vec::with_capacity(values.len());
        for r in values.chunks_exact(row) {
            let next = r.iter().skip(1).chain(r.last());
            out.extend(r.iter().zip(next).map(|(&a, &b)| a.into() | (b.into() << 16)));
        }
        out
    }
    let row = volume.dims()[0] as usize;
    match volume.data() {
        VoxelData::U8(v) => pairs(v, row),
        VoxelData::U16(v) => pairs(v, row),
    }
}

/// Precomputed gradients with their values as Rgba16Sint texels, voxel order, baked by `shared`.
pub fn gradient_texels(g: &GradientVolume) -> &[u8] {
    bytemuck::cast_slice(g.texels())
}

/// Spreads `bands` values into vec4 lanes (`band_groups(bands) * 4` floats), padding with `pad`.
fn lanes(values: &[f32], bands: usize, pad: f32, out: &mut Vec<f32>) {
    let width = band_groups(bands as u32) as usize * 4;
    out.extend((0..width).map(|k| {
        if k < bands {
            values.get(k).copied().unwrap_or(pad)
        } else {
            pad
        }
    }));
}

/// Colour weights as three lane blocks: all R weights, then G, then B (padding lanes weigh 0).
pub fn pack_weights(weights: &[Rgb]) -> Vec<f32> {
    let b = weights.len();
    let mut out = Vec::new();
    for c in 0..3 {
        let ch: Vec<f32> = weights.iter().map(|w| w.to_array()[c] as f32).collect();
        lanes(&ch, b, 0.0, &mut out);
    }
    out
}

/// The light table of spectral variants: the light's spectrum in band lanes, then each surface's reflectance.
pub fn pack_light(light: &[f32], surfaces: &Surfaces) -> Vec<f32> {
    let b = light.len();
    let mut out = Vec::new();
    lanes(light, b, 1.0, &mut out);
    for r in &surfaces.reflectance {
        lanes(r, b, 0.0, &mut out);
    }
    out
}

/// Reflectance lanes per texel, then the mean.
pub fn pack_spectral_background(bg: &SpectralBackground) -> Vec<f32> {
    let b = bg.bands;
    let mut out = Vec::with_capacity((bg.reflectance.len() / b.max(1) + 1) * band_groups(b as u32) as usize * 4);
    for px in bg.reflectance.chunks(b.max(1)) {
        lanes(px, b, 0.0, &mut out);
    }
    lanes(&bg.mean, b, 0.0, &mut out);
    out
}

/// Linear sRGB texels as vec4 (w = 1), then the mean.
pub fn pack_rgb_background(bg: &BackgroundImage) -> Vec<f32> {
    let mean = bg.mean();
    bg.texels
        .iter()
        .chain(std::iter::once(&mean))
        .flat_map(|c| [c.r as f32, c.g as f32, c.b as f32, 1.0])
        .collect()
}

pub fn pack_preintegration(t: &PreIntegrationTable) -> Vec<f32> {
    t.rgba.iter().flatten().copied().collect()
}

/// Index of refraction per entry: all bands in lanes (padding 1, never an interface) when dispersive, else the
/// first band's in lane 0 of one vec4 per entry.
pub fn pack_ior(t: &KsTable, dispersive: bool) -> Vec<f32> {
    let b = t.bands.max(1);
    let mut out = Vec::new();
    for entry in t.ior.chunks(b) {
        if dispersive {
            lanes(entry, b, 1.0, &mut out);
        } else {
            out.extend([entry[0], 0.0, 0.0, 0.0]);
        }
    }
    out
}

/// K then S per entry and lane group of four bands (padding lanes 0: a clear medium), for partial segments.
pub fn pack_ks(t: &KsTable) -> Vec<f32> {
    let b = t.bands.max(1);
    let mut out = Vec::new();
    for (k, s) in t.k.chunks(b).zip(t.s.chunks(b)) {
        for group in 0..b.div_ceil(4) {
            let lane = |v: &[f32], c: usize| v.get(group * 4 + c).copied().unwrap_or(0.0);
            out.extend((0..4).map(|c| lane(k, c)));
            out.extend((0..4).map(|c| lane(s, c)));
        }
    }
    out
}

/// A 64-bit content key for cache invalidation of small buffers (std's SipHash over the bytes).
pub fn content_key(parts: &[&[u8]]) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    for p in parts {
        p.len().hash(&mut h);
        h.write(p);
    }
    h.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lanes_pad_to_groups_of_four() {
        let w = [Rgb::new(1.0, 2.0, 3.0), Rgb::new(4.0, 5.0, 6.0)];
        assert_eq!(
            pack_weights(&w),
            vec![1.0, 4.0, 0.0, 0.0, 2.0, 5.0, 0.0, 0.0, 3.0, 6.0, 0.0, 0.0]
        );
        let bg = SpectralBackground {
            width: 1,
            height: 1,
            bands: 5,
            reflectance: vec![0.1, 0.2, 0.3, 0.4, 0.5],
            mean: vec![0.1, 0.2, 0.3, 0.4, 0.5],
        };
        let p = pack_spectral_background(&bg);
        assert_eq!(p.len(), 16);
        assert_eq!(&p[4..8], &[0.5, 0.0, 0.0, 0.0]);
    }

    /// The pairs hold each voxel and its +x neighbour (the voxel itself on the last column), and unpacked as the
    /// shader does (`f32(half) * normalising_scale`) give the CPU's normalised values bit for bit; also on volumes
    /// one voxel wide, and for both voxel types at their extremes.
    #[test]
    fn volume_pairs_unpack_to_the_cpus_values() {
        let u16s: Vec<u16> = (0..3 * 2 * 2)
            .map(|i| [0, 1, 65535, 32768, 12345, 65534][i % 6])
            .collect();
        let u8s: Vec<u8> = (0..3 * 2 * 2).map(|i| [0, 255, 1, 128, 254, 77][i % 6]).collect();
        let one_wide: Vec<u16> = vec![65535, 0, 7];
        for (dims, data) in [
            ([3, 2, 2], VoxelData::U16(u16s)),
            ([3, 2, 2], VoxelData::U8(u8s)),
            ([1, 3, 1], VoxelData::U16(one_wide)),
        ] {
            let volume = Volume::new(dims, [1.0; 3], data, (0.0, 1.0)).unwrap_or_else(|e| panic!("{e}"));
            let pairs = volume_pairs(&volume);
            let scale = volume.data().normalising_scale();
            assert_eq!(pairs.len(), volume.voxel_count());
            let nx = dims[0] as usize;
            for (i, &w) in pairs.iter().enumerate() {
                let next = if i % nx == nx - 1 { i } else { i + 1 };
                let (lo, hi) = ((w & 0xffff) as f32 * scale, (w >> 16) as f32 * scale);
                assert_eq!(
                    lo.to_bits(),
                    volume.data().normalised(i).to_bits(),
                    "{dims:?} voxel {i}"
                );
                assert_eq!(
                    hi.to_bits(),
                    volume.data().normalised(next).to_bits(),
                    "{dims:?} voxel {i}"
                );
            }
        }
    }
}
