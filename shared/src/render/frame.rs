//! A rendered frame: linear sRGB floats and the 8-bit sRGB image made from them.

use image::RgbImage;
use rayon::prelude::*;

use crate::color::{GamutMapping, Rgb};

#[derive(Debug, Clone)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    /// Linear sRGB, row-major, top row first; finite, possibly out of gamut.
    pub linear: Vec<Rgb>,
    /// 8-bit sRGB (IEC 61966-2-1 transfer curve) after gamut mapping.
    pub srgb8: RgbImage,
}

impl Frame {
    pub fn from_linear(width: u32, height: u32, linear: Vec<Rgb>, mapping: GamutMapping) -> Self {
        // Encoded in parallel chunks of pixels: at 512x512 the encode is 0.8 M channels.
        const CHUNK: usize = 4096;
        let mut srgb8 = RgbImage::new(width, height);
        srgb8
            .par_chunks_mut(3 * CHUNK)
            .zip(linear.par_chunks(CHUNK))
            .for_each(|(bytes, pixels)| {
                for (px, c) in bytes.chunks_exact_mut(3).zip(pixels) {
                    px.copy_from_slice(&c.to_srgb8(mapping).0);
                }
            });
        Self {
            width,
            height,
            linear,
            srgb8,
        }
    }

    /// An FNV-1a digest of the linear pixels' exact bits: an optimisation that claims to keep images bit for bit
    /// shows it by an unchanged digest (the profiling tools print it).
    pub fn bit_digest(&self) -> u64 {
        self.linear.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, px| {
            px.to_array()
                .iter()
                .fold(h, |h, c| (h ^ c.to_bits()).wrapping_mul(0x0100_0000_01b3))
        })
    }
}
