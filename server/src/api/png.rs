//! PNG encoding of frames, with an `sRGB` chunk so viewers do not re-interpret the colours.
//!
//! Compression choice, measured by `png::tests::encode_timing` (512x512 render-like RGB frame, test profile,
//! 2 shared cores; `cargo test -p spectravol-server encode_timing -- --nocapture`):
//!
//! | compression / filter | time     | size     |
//! |----------------------|----------|----------|
//! | Fast / Sub           |  1.9 ms  | 247 KB   |
//! | Fast / NoFilter      |  3.4 ms  | 787 KB   |
//! | Fast / Adaptive      |  4.4 ms  | 220 KB   |
//! | Default / Adaptive   | 33-48 ms | 158 KB   |
//!
//! `Default` would cost more than many renders; `Fast` with the `Sub` filter is the quickest and within ~12 % of
//! the smallest fast option, so encoding stays a few percent of a frame.

use crate::service::backend::RgbImageBytes;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};

pub const COMPRESSION: CompressionType = CompressionType::Fast;
pub const FILTER: FilterType = FilterType::Sub;

/// Encodes an sRGB frame as PNG with the given settings and an `sRGB` chunk (rendering intent: perceptual).
pub fn encode_png_with(
    img: &RgbImageBytes,
    compression: CompressionType,
    filter: FilterType,
) -> Result<Vec<u8>, String> {
    img.check_consistent()?;
    let mut out = Vec::with_capacity(img.data.len() / 2 + 1024);
    PngEncoder::new_with_quality(&mut out, compression, filter)
        .write_image(&img.data, img.width, img.height, ExtendedColorType::Rgb8)
        .map_err(|e| e.to_string())?;
    insert_srgb_chunk(out)
}

pub fn encode_png(img: &RgbImageBytes) -> Result<Vec<u8>, String> {
    encode_png_with(img, COMPRESSION, FILTER)
}

const SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
/// Signature (8) + IHDR chunk (length 4, type 4, data 13, CRC 4).
const AFTER_IHDR: usize = 8 + 4 + 4 + 13 + 4;

/// The `sRGB` chunk: length 1, type, intent 0 (perceptual), CRC-32 over type and data.
pub fn srgb_chunk() -> [u8; 13] {
    let mut chunk = [0u8; 13];
    chunk[..4].copy_from_slice(&1u32.to_be_bytes());
    chunk[4..8].copy_from_slice(b"sRGB");
    chunk[8] = 0;
    let crc = crc32fast::hash(&chunk[4..9]);
    chunk[9..].copy_from_slice(&crc.to_be_bytes());
    chunk
}

/// The image crate's PNG encoder does not expose the `sRGB` chunk, so it is spliced in right after IHDR (where the
/// PNG spec wants it: before PLTE and IDAT).
fn insert_srgb_chunk(png: Vec<u8>) -> Result<Vec<u8>, String> {
    if png.len() < AFTER_IHDR || png[..8] != SIGNATURE || &png[12..16] != b"IHDR" {
        return Err("encoder produced an unexpected PNG layout".into());
    }
    let mut out = Vec::with_capacity(png.len() + 13);
    out.extend_from_slice(&png[..AFTER_IHDR]);
    out.extend_from_slice(&srgb_chunk());
    out.extend_from_slice(&png[AFTER_IHDR..]);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    /// A smooth shaded disc on a checker background with mild noise: roughly what a volume render looks like.
    pub fn render_like(w: u32, h: u32) -> RgbImageBytes {
        let mut data = Vec::with_capacity((w * h * 3) as usize);
        let mut seed = 12345u32;
        for y in 0..h {
            for x in 0..w {
                let (u, v) = (x as f32 / w as f32 - 0.5, y as f32 / h as f32 - 0.5);
                let r2 = u * u + v * v;
                seed = seed.wrapping_mul(1664525).wrapping_add(1013904223);
                let noise = (seed >> 29) as f32;
                let px = if r2 < 0.16 {
                    let s = (1.0 - r2 / 0.16).sqrt();
                    [200.0 * s + noise, 120.0 * s + noise, 60.0 * s + noise]
                } else {
                    let c = if ((x / 32) + (y / 32)) % 2 == 0 { 40.0 } else { 90.0 };
                    [c, c, c]
                };
                data.extend(px.iter().map(|c| c.clamp(0.0, 255.0) as u8));
            }
        }
        RgbImageBytes {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn srgb_chunk_bytes() {
        // The sRGB chunk every PNG tool writes for perceptual intent: CRC AE CE 1C E9.
        assert_eq!(
            srgb_chunk(),
            [0, 0, 0, 1, b's', b'R', b'G', b'B', 0, 0xae, 0xce, 0x1c, 0xe9]
        );
    }

    #[test]
    fn png_has_srgb_and_decodes() {
        let img = render_like(64, 48);
        let bytes = encode_png(&img).unwrap();
        assert_eq!(&bytes[AFTER_IHDR + 4..AFTER_IHDR + 8], b"sRGB");
        // A strict decoder (CRC checks on) reads it and sees the sRGB intent.
        let decoder = png::Decoder::new(std::io::Cursor::new(&bytes));
        let mut reader = decoder.read_info().unwrap();
        assert!(reader.info().srgb.is_some());
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let frame = reader.next_frame(&mut buf).unwrap();
        assert_eq!((frame.width, frame.height), (64, 48));
        assert_eq!(&buf[..frame.buffer_size()], &img.data[..]);
        // And the image crate too.
        let decoded = image::load_from_memory(&bytes).unwrap().to_rgb8();
        assert_eq!(decoded.as_raw(), &img.data);
    }

    #[test]
    fn inconsistent_buffer_is_an_error() {
        let img = RgbImageBytes {
            width: 4,
            height: 4,
            data: vec![0; 5],
        };
        assert!(encode_png(&img).is_err());
    }

    /// Prints encode times and sizes (`cargo test -p spectravol-server encode_timing -- --nocapture`).
    #[test]
    fn encode_timing() {
        let img = render_like(512, 512);
        for (name, c, f) in [
            ("fast/adaptive", CompressionType::Fast, FilterType::Adaptive),
            ("fast/nofilter", CompressionType::Fast, FilterType::NoFilter),
            ("fast/sub", CompressionType::Fast, FilterType::Sub),
            ("default/adaptive", CompressionType::Default, FilterType::Adaptive),
        ] {
            let _ = encode_png_with(&img, c, f).unwrap(); // warm-up
            let n = 5;
            let t = Instant::now();
            let mut size = 0;
            for _ in 0..n {
                size = encode_png_with(&img, c, f).unwrap().len();
            }
            let ms = t.elapsed().as_secs_f64() * 1e3 / n as f64;
            println!("png 512x512 {name:>16}: {ms:7.2} ms, {size:7} bytes");
        }
    }
}
