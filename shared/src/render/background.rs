//! The opaque background behind the volume.
//!
//! The background is a plane perpendicular to the camera's view axis, just behind the volume's bounding sphere, and
//! an image spans the camera's view of that plane exactly: a ray that passes the volume unbent sees the image as if
//! it were the screen, a refracted ray sees it displaced. Rays that never reach the plane (reflected back towards
//! the camera) see the image's mean colour.
//!
//! For the spectral modes each texel's linear sRGB colour is turned into a reflectance spectrum (Jakob & Hanika
//! 2019 sigmoid fit), so that the background lit by D65 shows the colour it has in RGBA mode.

use glam::Vec3;

use crate::camera::{Camera, Projection};
use crate::color::rgb_to_spectrum::{JakobHanika, JakobHanikaTable, RgbToSpectrum};
use crate::color::Rgb;
use crate::spectrum::WavelengthGrid;

/// Linear sRGB texels of the background, row-major, top row first.
#[derive(Debug, Clone, PartialEq)]
pub struct BackgroundImage {
    pub width: u32,
    pub height: u32,
    pub texels: Vec<Rgb>,
}

/// Named background patterns, for requests that do not send an image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BackgroundPattern {
    /// One colour.
    Solid(Rgb),
    /// Two-colour checkerboard with `cells` cells across.
    Checker { a: Rgb, b: Rgb, cells: u32 },
    /// The paper's Fig. 4 background: a yellow and a red square side by side on light grey.
    Squares,
}

/// Images with at most this many distinct colours are upsampled by a direct fit per colour.
const DIRECT_FIT_LIMIT: usize = 4096;

/// Texels per side of generated patterns: fine enough for the 8-bit output, small enough to upsample quickly.
const PATTERN_SIZE: u32 = 256;

impl BackgroundImage {
    pub fn solid(c: Rgb) -> Self {
        Self {
            width: 1,
            height: 1,
            texels: vec![c],
        }
    }

    pub fn from_pattern(p: BackgroundPattern) -> Self {
        match p {
            BackgroundPattern::Solid(c) => Self::solid(c),
            BackgroundPattern::Checker { a, b, cells } => {
                let cells = cells.clamp(1, PATTERN_SIZE);
                Self::generate(|u, v| {
                    let (i, j) = ((u * cells as f32) as u32, (v * cells as f32) as u32);
                    if (i + j) % 2 == 0 {
                        a
                    } else {
                        b
                    }
                })
            }
            BackgroundPattern::Squares => {
                let grey = Rgb::new(0.75, 0.75, 0.75);
                let yellow = Rgb::new(0.85, 0.75, 0.05);
                let red = Rgb::new(0.75, 0.05, 0.04);
                Self::generate(|u, v| {
                    let in_band = (0.3..0.7).contains(&v);
                    if in_band && (0.12..0.46).contains(&u) {
                        yellow
                    } else if in_band && (0.54..0.88).contains(&u) {
                        red
                    } else {
                        grey
                    }
                })
            }
        }
    }

    fn generate(f: impl Fn(f32, f32) -> Rgb) -> Self {
        let n = PATTERN_SIZE;
        let texels = (0..n * n)
            .map(|i| {
                let (x, y) = (i % n, i / n);
                f((x as f32 + 0.5) / n as f32, (y as f32 + 0.5) / n as f32)
            })
            .collect();
        Self {
            width: n,
            height: n,
            texels,
        }
    }

    pub fn mean(&self) -> Rgb {
        let n = self.texels.len().max(1) as f64;
        self.texels.iter().fold(Rgb::BLACK, |a, c| a + *c) * (1.0 / n)
    }

    /// Bilinear lookup at (u, v) in [0,1]^2 (texel centres at (i + 0.5) / w), clamped at the edges.
    pub fn sample(&self, u: f32, v: f32) -> Rgb {
        let mut acc = Rgb::BLACK;
        bilinear(self.width, self.height, u, v, |i, w| {
            acc = acc + self.texels[i] * w as f64
        });
        acc
    }

    /// Per-texel reflectance spectra on `grid`, `grid.len()` values per texel.
    pub fn to_spectral(&self, grid: &WavelengthGrid) -> SpectralBackground {
        let bands = grid.len();
        // A direct fit per distinct colour is the most accurate; photographs with many colours use the
        // precomputed coefficient table instead.
        let distinct: std::collections::HashSet<[u64; 3]> = self
            .texels
            .iter()
            .take(DIRECT_FIT_LIMIT + 1)
            .map(|c| [c.r.to_bits(), c.g.to_bits(), c.b.to_bits()])
            .collect();
        let direct = JakobHanika::new(grid);
        let upsample: Box<dyn Fn(Rgb) -> Vec<f32>> = if distinct.len() <= DIRECT_FIT_LIMIT {
            Box::new(move |c| direct.spectrum(direct.fit(c).coefficients).to_f32())
        } else {
            let table = JakobHanikaTable::shared(grid);
            Box::new(move |c| table.reflectance(c).to_f32())
        };
        let mut reflectance = Vec::with_capacity(self.texels.len() * bands);
        // Patterns and real images repeat colours: fit each distinct colour once.
        let mut fitted: std::collections::HashMap<[u64; 3], Vec<f32>> = std::collections::HashMap::new();
        for c in &self.texels {
            let key = [c.r.to_bits(), c.g.to_bits(), c.b.to_bits()];
            let spectrum = fitted.entry(key).or_insert_with(|| upsample(*c));
            reflectance.extend_from_slice(spectrum);
        }
        let mut mean = vec![0f32; bands];
        let n = self.texels.len().max(1) as f32;
        for texel in reflectance.chunks(bands) {
            for (m, r) in mean.iter_mut().zip(texel) {
                *m += r / n;
            }
        }
        SpectralBackground {
            width: self.width,
            height: self.height,
            bands,
            reflectance,
            mean,
        }
    }
}

/// Calls `f(texel_index, weight)` for the four bilinear taps at (u, v).
fn bilinear(width: u32, height: u32, u: f32, v: f32, mut f: impl FnMut(usize, f32)) {
    let (w, h) = (width.max(1) as f32, height.max(1) as f32);
    let x = (u * w - 0.5).clamp(0.0, w - 1.0);
    let y = (v * h - 0.5).clamp(0.0, h - 1.0);
    let (x0, y0) = (x.floor() as u32, y.floor() as u32);
    let (x1, y1) = ((x0 + 1).min(width - 1), (y0 + 1).min(height - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let idx = |xx: u32, yy: u32| (yy * width + xx) as usize;
    f(idx(x0, y0), (1.0 - fx) * (1.0 - fy));
    f(idx(x1, y0), fx * (1.0 - fy));
    f(idx(x0, y1), (1.0 - fx) * fy);
    f(idx(x1, y1), fx * fy);
}

/// Reflectance spectra of the background texels (`bands` values per texel).
#[derive(Debug, Clone, PartialEq)]
pub struct SpectralBackground {
    pub width: u32,
    pub height: u32,
    pub bands: usize,
    pub reflectance: Vec<f32>,
    /// Seen by rays that never reach the background plane.
    pub mean: Vec<f32>,
}

impl SpectralBackground {
    /// Bilinear reflectance of one band at (u, v).
    pub fn sample_band(&self, u: f32, v: f32, band: usize) -> f32 {
        let mut acc = 0.0;
        bilinear(self.width, self.height, u, v, |i, w| {
            acc += self.reflectance[i * self.bands + band] * w
        });
        acc
    }

    /// Bilinear reflectance of all bands at (u, v) into `out`.
    pub fn sample_into(&self, u: f32, v: f32, out: &mut [f32]) {
        out.iter_mut().for_each(|o| *o = 0.0);
        bilinear(self.width, self.height, u, v, |i, w| {
            let texel = &self.reflectance[i * self.bands..(i + 1) * self.bands];
            for (o, r) in out.iter_mut().zip(texel) {
                *o += r * w;
            }
        });
    }
}

/// Where the background plane lies for one camera and volume, and how it maps to image coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackgroundPlane {
    pub eye: Vec3,
    pub forward: Vec3,
    /// Right and up scaled by the half width / half height of the image on the plane.
    pub right_half: Vec3,
    pub up_half: Vec3,
    /// Distance of the plane from the eye along `forward`.
    pub distance: f32,
    pub orthographic: bool,
}

impl BackgroundPlane {
    /// The plane just behind the bounding sphere of the box `bounds`, seen by `camera` at `width` x `height`.
    pub fn new(camera: &Camera, width: u32, height: u32, bounds: (Vec3, Vec3)) -> Self {
        let basis = camera.basis(width, height);
        let eye = Vec3::from(basis.eye);
        let forward = Vec3::from(basis.forward);
        let centre = 0.5 * (bounds.0 + bounds.1);
        let radius = 0.5 * (bounds.1 - bounds.0).length();
        // Just behind the volume, and never behind the eye.
        let distance = ((centre - eye).dot(forward) + radius * 1.01).max(1e-3);
        let orthographic = matches!(camera.projection(), Projection::Orthographic { .. });
        // For perspective the basis vectors span the view at unit distance; scale them to the plane.
        let scale = if orthographic { 1.0 } else { distance };
        Self {
            eye,
            forward,
            right_half: Vec3::from(basis.right) * scale,
            up_half: Vec3::from(basis.up) * scale,
            distance,
            orthographic,
        }
    }

    /// Image coordinates (u, v) in [0,1]^2 (v down) where a ray leaving the volume meets the plane, or None when it
    /// never does.
    pub fn hit(&self, origin: Vec3, dir: Vec3) -> Option<(f32, f32)> {
        let along = dir.dot(self.forward);
        if along <= 1e-6 {
            return None;
        }
        let t = (self.distance - (origin - self.eye).dot(self.forward)) / along;
        let p = origin + dir * t.max(0.0) - (self.eye + self.forward * self.distance);
        let u = p.dot(self.right_half) / self.right_half.length_squared().max(1e-30);
        let v = p.dot(self.up_half) / self.up_half.length_squared().max(1e-30);
        let (u, v) = (0.5 * (u + 1.0), 0.5 * (1.0 - v));
        (u.is_finite() && v.is_finite()).then_some((u, v))
    }
}
