//! Encoding of frames for the response: PNG (lossless, [`crate::api::png`]), JPEG (lossy, the `image` crate's
//! baseline encoder) and WebP (lossless VP8L through `image-webp`). All three are pure Rust.
//!
//! WebP is lossless only: `image` 0.25 encodes VP8L and nothing else, and the pure-Rust lossy VP8 encoders on
//! crates.io are either young single-author crates or AGPL-licensed; the `webp` crate needs libwebp (C). So
//! `quality` applies to JPEG only. Sizes and times on a rendered frame: `encoding_report`, printed by
//! `encode::tests::frame_encoding_report` and kept in `docs/benchmarks.md`.

use crate::api::png::encode_png;
use crate::service::backend::RgbImageBytes;
use crate::service::request::{FrameEncoding, OutputFormat, DEFAULT_JPEG_QUALITY};
use image::codecs::jpeg::JpegEncoder;
use image::codecs::webp::WebPEncoder;
use image::{ExtendedColorType, ImageEncoder};
use std::fmt::Write as _;
use std::time::Instant;

/// Encodes an sRGB frame as `encoding` asks.
pub fn encode_frame(img: &RgbImageBytes, encoding: FrameEncoding) -> Result<Vec<u8>, String> {
    img.check_consistent()?;
    match encoding.format {
        OutputFormat::Png => encode_png(img),
        OutputFormat::Jpeg => {
            let quality = encoding.quality.unwrap_or(DEFAULT_JPEG_QUALITY).clamp(1, 100);
            let mut out = Vec::with_capacity(img.data.len() / 8 + 1024);
            JpegEncoder::new_with_quality(&mut out, quality)
                .write_image(&img.data, img.width, img.height, ExtendedColorType::Rgb8)
                .map_err(|e| e.to_string())?;
            Ok(out)
        }
        OutputFormat::Webp => {
            let mut out = Vec::with_capacity(img.data.len() / 2 + 1024);
            WebPEncoder::new_lossless(&mut out)
                .write_image(&img.data, img.width, img.height, ExtendedColorType::Rgb8)
                .map_err(|e| e.to_string())?;
            Ok(out)
        }
    }
}

/// One row of [`encoding_report`].
#[derive(Debug, Clone, PartialEq)]
pub struct EncodeMeasurement {
    pub label: String,
    /// Mean over the timed repetitions (one untimed warm-up before them).
    pub ms: f64,
    pub bytes: usize,
}

/// The encodings the report compares: what the service offers, JPEG at two qualities and its default.
pub fn report_encodings() -> Vec<(String, FrameEncoding)> {
    let jpeg = |q: u8| FrameEncoding {
        format: OutputFormat::Jpeg,
        quality: Some(q),
    };
    let plain = |format| FrameEncoding { format, quality: None };
    vec![
        ("png (lossless, the default)".into(), plain(OutputFormat::Png)),
        ("jpeg, quality 50".into(), jpeg(50)),
        (
            format!("jpeg, quality {DEFAULT_JPEG_QUALITY} (the default)"),
            jpeg(DEFAULT_JPEG_QUALITY),
        ),
        ("jpeg, quality 90".into(), jpeg(90)),
        ("webp (lossless)".into(), plain(OutputFormat::Webp)),
    ]
}

/// Encodes `img` in every [`report_encodings`] entry, `reps` timed times each after a warm-up.
pub fn measure_encodings(img: &RgbImageBytes, reps: usize) -> Result<Vec<EncodeMeasurement>, String> {
    let reps = reps.max(1);
    report_encodings()
        .into_iter()
        .map(|(label, encoding)| {
            let bytes = encode_frame(img, encoding)?.len();
            let t = Instant::now();
            for _ in 0..reps {
                encode_frame(img, encoding)?;
            }
            Ok(EncodeMeasurement {
                label,
                ms: t.elapsed().as_secs_f64() * 1e3 / reps as f64,
                bytes,
            })
        })
        .collect()
}

/// The "Frame encoding (this machine)" section of `docs/benchmarks.md`: encode time and size per format for
/// `img`, described by `what` (the frame and where it was rendered).
pub fn encoding_report(what: &str, img: &RgbImageBytes, reps: usize) -> Result<String, String> {
    let rows = measure_encodings(img, reps)?;
    let raw = img.data.len();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut md = String::new();
    // Writing to a String cannot fail.
    let _ = writeln!(md, "## Frame encoding (this machine)\n");
    let _ = writeln!(
        md,
        "{what}. A {}x{} sRGB frame, {raw} bytes raw, through each encoder as the service runs it (one blocking \
         thread; mean of {reps} after a warm-up; {cores} cores; `X-Encode-Time-Ms` reports the same per frame).\n",
        img.width, img.height
    );
    let _ = writeln!(md, "| format | encode ms | bytes | of raw |");
    let _ = writeln!(md, "|---|---:|---:|---:|");
    for r in &rows {
        let _ = writeln!(
            md,
            "| {} | {:.1} | {} | {:.1} % |",
            r.label,
            r.ms,
            r.bytes,
            100.0 * r.bytes as f64 / raw.max(1) as f64
        );
    }
    Ok(md)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Limits;
    use crate::service::backend::RenderBackend;
    use crate::service::builtins::{builtin_datasets_sized, register_builtins};
    use crate::service::cpu::CpuBackend;
    use crate::service::datasets::DatasetStore;
    use crate::service::job::{Availability, RenderJob};
    use crate::service::materials::OpticsLibrary;
    use crate::service::request::RenderRequest;
    use std::sync::Arc;

    fn gradient(w: u32, h: u32) -> RgbImageBytes {
        let data = (0..w * h)
            .flat_map(|i| [(i % w * 255 / w) as u8, (i / w * 255 / h) as u8, 128])
            .collect();
        RgbImageBytes {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn every_format_decodes_to_the_frame() {
        let img = gradient(40, 24);
        for (label, encoding) in report_encodings() {
            let bytes = encode_frame(&img, encoding).unwrap();
            let format = image::guess_format(&bytes).unwrap();
            let expected = match encoding.format {
                OutputFormat::Png => image::ImageFormat::Png,
                OutputFormat::Jpeg => image::ImageFormat::Jpeg,
                OutputFormat::Webp => image::ImageFormat::WebP,
            };
            assert_eq!(format, expected, "{label}");
            let decoded = image::load_from_memory(&bytes).unwrap().to_rgb8();
            assert_eq!(decoded.dimensions(), (40, 24), "{label}");
            let worst = decoded
                .as_raw()
                .iter()
                .zip(&img.data)
                .map(|(a, b)| a.abs_diff(*b))
                .max()
                .unwrap_or(0);
            match encoding.format {
                OutputFormat::Png | OutputFormat::Webp => assert_eq!(worst, 0, "{label} is lossless"),
                OutputFormat::Jpeg => assert!(worst < 64, "{label}: off by {worst}"),
            }
        }
        // Higher quality, more bytes.
        let q = |q| FrameEncoding {
            format: OutputFormat::Jpeg,
            quality: Some(q),
        };
        assert!(encode_frame(&img, q(10)).unwrap().len() < encode_frame(&img, q(95)).unwrap().len());
    }

    #[test]
    fn inconsistent_buffer_is_an_error() {
        let img = RgbImageBytes {
            width: 4,
            height: 4,
            data: vec![0; 5],
        };
        for (_, encoding) in report_encodings() {
            assert!(encode_frame(&img, encoding).is_err());
        }
    }

    /// Prints encode times and sizes of a 512x512 frame of the built-in head phantom (at 128^3, rendered by the
    /// CPU reference as the service renders it):
    /// `cargo test -p spectravol-server --lib frame_encoding_report -- --nocapture`. No timing is asserted.
    #[test]
    fn frame_encoding_report() {
        let store = DatasetStore::new(1 << 30);
        assert_eq!(register_builtins(&store, builtin_datasets_sized(Some(128))), 4);
        let dataset = store.get("head").unwrap();
        let library = Arc::new(OpticsLibrary::default());
        let available = Availability { gpu: false, cpu: true };
        let req = RenderRequest::new("head", 512, 512);
        let job = RenderJob::prepare(req, &dataset.meta, library.as_ref(), &Limits::default(), available).unwrap();
        let img = CpuBackend::new(library).render(&job, &dataset).unwrap();
        let what = format!(
            "The built-in `head` (Shepp-Logan phantom at {:?} voxels) in its default view and settings (RGBA), \
             rendered by the CPU reference, encoded in the test profile",
            dataset.meta.dims
        );
        let report = encoding_report(&what, &img, 5).unwrap();
        println!("{report}");
        assert!(report.contains("| webp (lossless) |"));
    }
}
