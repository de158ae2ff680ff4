//! Perceptual image comparison, with the one tolerance every image test in the project uses (CPU images against
//! committed references, GPU images against CPU reference images).
//!
//! Two 8-bit sRGB images are compared pixel by pixel in CIEDE2000 (CIELAB relative to the sRGB D65 white); the
//! mean, 99th percentile and maximum summarise the difference. [`TOLERANCE`] bounds the mean and the 99th
//! percentile, so a few outlier pixels (an edge that falls on the other side of a sample) do not fail a test while
//! a visible shift of the whole image does.
//!
//! Reference images: [`assert_matches_reference`] compares an image with a PNG on disk. A missing reference fails
//! the test unless `SPECTRAVOL_BLESS=1` is set, in which case the reference is written (or overwritten). On failure
//! the actual image and a heat map of the difference are written under the cargo target directory and named in the
//! panic message.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use image::RgbImage;

use crate::color::lab::{ciede2000, Lab};
use crate::color::Srgb8;

/// Summary of the per-pixel CIEDE2000 difference between two images.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImageDiff {
    pub mean: f64,
    /// 99th percentile (nearest rank).
    pub p99: f64,
    pub max: f64,
}

/// Bounds on an [`ImageDiff`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerance {
    pub mean: f64,
    pub p99: f64,
}

/// The project's image tolerance: mean CIEDE2000 up to 1 (about a just noticeable difference), 99th percentile up to
/// 5.
pub const TOLERANCE: Tolerance = Tolerance { mean: 1.0, p99: 5.0 };

impl Tolerance {
    /// `Ok` when `diff` is within both bounds; otherwise a message with the numbers.
    pub fn check(&self, diff: &ImageDiff) -> Result<(), String> {
        if diff.mean <= self.mean && diff.p99 <= self.p99 {
            Ok(())
        } else {
            Err(format!(
                "image difference (CIEDE2000) mean {:.4}, p99 {:.4}, max {:.4} exceeds tolerance mean {}, p99 {}",
                diff.mean, diff.p99, diff.max, self.mean, self.p99
            ))
        }
    }
}

/// Errors comparing images.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricError {
    #[error("image sizes differ: {a_width}x{a_height} vs {b_width}x{b_height}")]
    SizeMismatch {
        a_width: u32,
        a_height: u32,
        b_width: u32,
        b_height: u32,
    },
    #[error("RGB8 buffer of {len} bytes does not hold a {width}x{height} image ({expected} bytes)")]
    BufferLength {
        len: usize,
        width: u32,
        height: u32,
        expected: usize,
    },
}

/// Per-pixel CIEDE2000 between two RGB8 buffers (row-major, 3 bytes a pixel) of `width` x `height`.
pub fn delta_e_map(a: &[u8], b: &[u8], width: u32, height: u32) -> Result<Vec<f64>, MetricError> {
    let expected = width as usize * height as usize * 3;
    for buf in [a, b] {
        if buf.len() != expected {
            return Err(MetricError::BufferLength {
                len: buf.len(),
                width,
                height,
                expected,
            });
        }
    }
    let lut = decode_lut();
    let lab = |p: &[u8]| {
        let lin = crate::color::Rgb::new(lut[p[0] as usize], lut[p[1] as usize], lut[p[2] as usize]);
        Lab::from_linear_rgb(lin)
    };
    Ok(a.chunks_exact(3)
        .zip(b.chunks_exact(3))
        .map(|(p, q)| if p == q { 0.0 } else { ciede2000(lab(p), lab(q)) })
        .collect())
}

/// sRGB 8-bit decode table: image comparison decodes millions of pixels.
fn decode_lut() -> &'static [f64; 256] {
    static LUT: OnceLock<[f64; 256]> = OnceLock::new();
    LUT.get_or_init(|| std::array::from_fn(|v| Srgb8([v as u8, 0, 0]).to_linear().r))
}

/// Summary of a per-pixel difference map (all zeros for an empty image).
pub fn summarize(map: &[f64]) -> ImageDiff {
    if map.is_empty() {
        return ImageDiff::default();
    }
    let mut sorted = map.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    let rank = ((0.99 * n as f64).ceil() as usize).clamp(1, n);
    ImageDiff {
        mean: sorted.iter().sum::<f64>() / n as f64,
        p99: sorted[rank - 1],
        max: sorted[n - 1],
    }
}

/// CIEDE2000 difference of two RGB8 buffers of `width` x `height`.
pub fn diff_rgb8(a: &[u8], b: &[u8], width: u32, height: u32) -> Result<ImageDiff, MetricError> {
    delta_e_map(a, b, width, height).map(|m| summarize(&m))
}

/// CIEDE2000 difference of two images; an error when their sizes differ.
pub fn diff_images(a: &RgbImage, b: &RgbImage) -> Result<ImageDiff, MetricError> {
    check_same_size(a, b)?;
    diff_rgb8(a.as_raw(), b.as_raw(), a.width(), a.height())
}

fn check_same_size(a: &RgbImage, b: &RgbImage) -> Result<(), MetricError> {
    if a.dimensions() != b.dimensions() {
        return Err(MetricError::SizeMismatch {
            a_width: a.width(),
            a_height: a.height(),
            b_width: b.width(),
            b_height: b.height(),
        });
    }
    Ok(())
}

/// A heat map of the difference: black where equal, through red (at the p99 tolerance) to yellow at twice it.
pub fn heatmap(a: &RgbImage, b: &RgbImage) -> Result<RgbImage, MetricError> {
    check_same_size(a, b)?;
    let map = delta_e_map(a.as_raw(), b.as_raw(), a.width(), a.height())?;
    let mut out = RgbImage::new(a.width(), a.height());
    for (px, d) in out.pixels_mut().zip(map) {
        let v = (d / (2.0 * TOLERANCE.p99)).clamp(0.0, 1.0);
        let r = (2.0 * v).min(1.0);
        let g = (2.0 * v - 1.0).max(0.0);
        *px = image::Rgb([(r * 255.0).round() as u8, (g * 255.0).round() as u8, 0]);
    }
    Ok(out)
}

/// What [`compare_with_reference`] did when it succeeded.
#[derive(Debug, Clone, PartialEq)]
pub enum ReferenceOutcome {
    /// The image matched the reference within [`TOLERANCE`].
    Matched(ImageDiff),
    /// Blessing was on: the reference was written (`replaced`: a reference existed before).
    Blessed { path: PathBuf, replaced: bool },
}

/// True when `SPECTRAVOL_BLESS=1` asks tests to write their reference images.
pub fn bless_requested() -> bool {
    std::env::var("SPECTRAVOL_BLESS").is_ok_and(|v| v == "1")
}

/// Where failing comparisons leave their actual image and heat map: `$CARGO_TARGET_DIR/image-diffs`, else the
/// `target` directory above the running test binary (`target/<profile>/deps/<binary>`), else the system temp dir.
pub fn artifacts_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("CARGO_TARGET_DIR") {
        return PathBuf::from(dir).join("image-diffs");
    }
    let from_exe = std::env::current_exe().ok().and_then(|exe| {
        let deps = exe.parent()?;
        if deps.file_name()? != "deps" {
            return None;
        }
        deps.parent()?.parent().map(Path::to_path_buf)
    });
    from_exe.unwrap_or_else(std::env::temp_dir).join("image-diffs")
}

/// Compares `image` with the PNG at `reference_path`. With `bless`, writes `image` as the reference instead (and
/// succeeds). Without it, a missing, unreadable or differing reference is an error whose message says what to do;
/// for a differing one the actual image and a heat map are written to `artifacts` and named in the message.
pub fn compare_with_reference(
    reference_path: &Path,
    image: &RgbImage,
    bless: bool,
    artifacts: &Path,
) -> Result<ReferenceOutcome, String> {
    let shown = reference_path.display();
    if bless {
        let replaced = reference_path.exists();
        if let Some(parent) = reference_path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(|e| format!("cannot create {}: {e}", parent.display()))?;
        }
        image
            .save(reference_path)
            .map_err(|e| format!("cannot write reference {shown}: {e}"))?;
        return Ok(ReferenceOutcome::Blessed {
            path: reference_path.to_path_buf(),
            replaced,
        });
    }
    if !reference_path.exists() {
        let actual = write_artifact(artifacts, reference_path, "actual", image);
        return Err(format!(
            "reference image {shown} does not exist. Run the test with SPECTRAVOL_BLESS=1 to create it from the \
             current output, check it, and commit it.{actual}"
        ));
    }
    let reference = image::open(reference_path)
        .map_err(|e| format!("cannot read reference {shown}: {e}"))?
        .to_rgb8();
    let diff = match diff_images(&reference, image) {
        Ok(d) => d,
        Err(e) => {
            let actual = write_artifact(artifacts, reference_path, "actual", image);
            return Err(format!("{shown}: {e}.{actual}"));
        }
    };
    match TOLERANCE.check(&diff) {
        Ok(()) => Ok(ReferenceOutcome::Matched(diff)),
        Err(msg) => {
            let actual = write_artifact(artifacts, reference_path, "actual", image);
            let heat = match heatmap(&reference, image) {
                Ok(h) => write_artifact(artifacts, reference_path, "diff", &h),
                Err(e) => format!(" (no heat map: {e})"),
            };
            Err(format!(
                "{shown}: {msg}.{actual}{heat} Rerun with SPECTRAVOL_BLESS=1 if the change is intended."
            ))
        }
    }
}

/// Writes `img` as `<artifacts>/<parent>-<stem>.<kind>.png` and returns a sentence naming it (or why it failed).
fn write_artifact(artifacts: &Path, reference_path: &Path, kind: &str, img: &RgbImage) -> String {
    let stem = reference_path
        .file_stem()
        .map(|s| s.to_string_lossy())
        .unwrap_or_default();
    // The parent directory's name keeps references of the same name in different folders apart.
    let parent = reference_path
        .parent()
        .and_then(Path::file_name)
        .map(|s| s.to_string_lossy())
        .unwrap_or_default();
    let path = artifacts.join(format!("{parent}-{stem}.{kind}.png"));
    let written = std::fs::create_dir_all(artifacts)
        .map_err(|e| e.to_string())
        .and_then(|()| img.save(&path).map_err(|e| e.to_string()));
    match written {
        Ok(()) => format!(" {kind} image: {}.", path.display()),
        Err(e) => format!(" (could not write the {kind} image to {}: {e})", path.display()),
    }
}

/// Test helper: panics unless `image` matches the reference PNG at `reference_path` within [`TOLERANCE`]. With
/// `SPECTRAVOL_BLESS=1` it writes the reference instead and says so.
pub fn assert_matches_reference(reference_path: &Path, image: &RgbImage) {
    match compare_with_reference(reference_path, image, bless_requested(), &artifacts_dir()) {
        Ok(ReferenceOutcome::Matched(_)) => {}
        Ok(ReferenceOutcome::Blessed { path, replaced }) => {
            let verb = if replaced { "overwrote" } else { "created" };
            eprintln!("SPECTRAVOL_BLESS=1: {verb} reference image {}", path.display());
        }
        Err(msg) => panic!("{msg}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn uniform(w: u32, h: u32, c: [u8; 3]) -> RgbImage {
        RgbImage::from_pixel(w, h, image::Rgb(c))
    }

    /// A fresh, empty directory under the system temp dir for one test.
    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("spectravol-metric-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn gradient(w: u32, h: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 255 / w) as u8, (y * 255 / h) as u8, 128]))
    }

    #[test]
    fn identical_images_differ_by_zero() {
        let a = gradient(32, 16);
        let d = diff_images(&a, &a.clone()).unwrap();
        assert_eq!(d, ImageDiff::default());
        assert!(TOLERANCE.check(&d).is_ok());
    }

    #[test]
    fn one_channel_shift_gives_the_expected_small_difference() {
        let a = uniform(10, 10, [128, 128, 128]);
        let b = uniform(10, 10, [129, 128, 128]);
        let expected = ciede2000(
            Lab::from_srgb8(Srgb8([128, 128, 128])),
            Lab::from_srgb8(Srgb8([129, 128, 128])),
        );
        // One code value of red on mid grey is well below a just noticeable difference.
        assert!(expected > 0.1 && expected < 1.0, "{expected}");
        let d = diff_images(&a, &b).unwrap();
        for v in [d.mean, d.p99, d.max] {
            assert!((v - expected).abs() < 1e-12, "{d:?} vs {expected}");
        }
        assert!(TOLERANCE.check(&d).is_ok());
    }

    #[test]
    fn outliers_pass_but_a_global_shift_fails() {
        let a = uniform(100, 100, [100, 150, 200]);
        // Half a percent of the pixels completely wrong: mean and p99 stay low, max is large.
        let mut b = a.clone();
        for i in 0..50 {
            b.put_pixel(i, 0, image::Rgb([255, 0, 0]));
        }
        let d = diff_images(&a, &b).unwrap();
        assert_eq!(d.p99, 0.0);
        assert!(d.max > 40.0 && d.mean < 1.0, "{d:?}");
        assert!(TOLERANCE.check(&d).is_ok());
        // Every pixel shifted by 10 code values of green: visible, fails with the numbers in the message.
        let c = uniform(100, 100, [100, 160, 200]);
        let d = diff_images(&a, &c).unwrap();
        let msg = TOLERANCE.check(&d).unwrap_err();
        assert!(msg.contains(&format!("{:.4}", d.mean)), "{msg}");
    }

    #[test]
    fn sizes_and_buffers_are_validated() {
        let e = diff_images(&uniform(4, 4, [0; 3]), &uniform(4, 5, [0; 3])).unwrap_err();
        assert!(matches!(e, MetricError::SizeMismatch { b_height: 5, .. }), "{e}");
        let e = diff_rgb8(&[0; 12], &[0; 11], 2, 2).unwrap_err();
        assert!(
            matches!(
                e,
                MetricError::BufferLength {
                    len: 11,
                    expected: 12,
                    ..
                }
            ),
            "{e}"
        );
        assert_eq!(diff_rgb8(&[], &[], 0, 0).unwrap(), ImageDiff::default());
    }

    #[test]
    fn p99_uses_the_nearest_rank() {
        let map: Vec<f64> = (1..=200).map(f64::from).collect();
        let d = summarize(&map);
        assert_eq!(d.p99, 198.0);
        assert_eq!(d.max, 200.0);
        assert!((d.mean - 100.5).abs() < 1e-12);
    }

    #[test]
    fn missing_reference_fails_and_says_how_to_bless() {
        let dir = scratch("missing");
        let reference = dir.join("refs").join("missing.png");
        let img = gradient(8, 8);
        let err = compare_with_reference(&reference, &img, false, &dir.join("artifacts")).unwrap_err();
        assert!(
            err.contains("SPECTRAVOL_BLESS=1") && err.contains("does not exist"),
            "{err}"
        );
        // Never silently written.
        assert!(!reference.exists());
        assert!(dir.join("artifacts").join("refs-missing.actual.png").exists(), "{err}");
    }

    #[test]
    fn bless_writes_then_matches_then_detects_change() {
        let dir = scratch("bless");
        let artifacts = dir.join("artifacts");
        let reference = dir.join("refs").join("scene.png");
        let img = gradient(16, 8);
        let out = compare_with_reference(&reference, &img, true, &artifacts).unwrap();
        assert_eq!(
            out,
            ReferenceOutcome::Blessed {
                path: reference.clone(),
                replaced: false
            }
        );
        assert!(reference.exists());
        assert!(matches!(
            compare_with_reference(&reference, &img, false, &artifacts).unwrap(),
            ReferenceOutcome::Matched(d) if d.max == 0.0
        ));
        // A visibly different image fails, and the message names the actual image and the heat map.
        let other = uniform(16, 8, [250, 10, 10]);
        let err = compare_with_reference(&reference, &other, false, &artifacts).unwrap_err();
        let actual = artifacts.join("refs-scene.actual.png");
        let heat = artifacts.join("refs-scene.diff.png");
        assert!(actual.exists() && heat.exists(), "{err}");
        assert!(
            err.contains(&actual.display().to_string()) && err.contains(&heat.display().to_string()),
            "{err}"
        );
        // A size change fails too.
        let err = compare_with_reference(&reference, &gradient(8, 8), false, &artifacts).unwrap_err();
        assert!(err.contains("sizes differ"), "{err}");
        // Blessing again overwrites.
        let out = compare_with_reference(&reference, &other, true, &artifacts).unwrap();
        assert!(matches!(out, ReferenceOutcome::Blessed { replaced: true, .. }));
        assert!(compare_with_reference(&reference, &other, false, &artifacts).is_ok());
    }

    #[test]
    fn heatmap_is_black_where_equal() {
        let a = gradient(4, 4);
        let mut b = a.clone();
        b.put_pixel(0, 0, image::Rgb([0, 255, 0]));
        let h = heatmap(&a, &b).unwrap();
        assert_eq!(h.get_pixel(1, 1).0, [0, 0, 0]);
        assert_ne!(h.get_pixel(0, 0).0, [0, 0, 0]);
    }

    #[test]
    fn artifacts_dir_is_absolute_or_under_target() {
        let d = artifacts_dir();
        assert!(d.ends_with("image-diffs"), "{}", d.display());
    }
}
