//! The CPU reference renderer: the ground truth of every GPU image, and the fallback where no GPU exists.
//!
//! Stages: a [`scene::Scene`] (validated parameters plus the baked tables of its mode) -> per-pixel rays from the
//! camera -> front-to-back marching through the volume -> a [`Frame`] (linear RGB and 8-bit sRGB).
//!
//! Sampling convention, shared with the GPU shaders: a ray enters the volume box at `t0` and leaves at `t1`; it is
//! cut into `ceil((t1 - t0) / step)` segments ([`Scene::segments`]), segment i spanning [t0 + i step,
//! t0 + (i+1) step] except the last, which ends at `t1` and has its true length ([`Scene::last_segment_mm`]). The RGBA
//! mode looks up its pre-integration table with the scalar values at the two ends of each segment, and corrects the
//! last segment's opacity for its length. The spectral mode makes each segment a layer: pre-integrated between the
//! values at its two ends ([`scene::KmSampling::Preintegrated`]) or homogeneous with the value at its midpoint
//! ([`scene::KmSampling::Point`]); the last, partial segment is the homogeneous layer of its midpoint value at its
//! true length, evaluated from K and S. The refractive mode samples midpoints along each straight leg of its path,
//! treats the volume's faces as interfaces with the air outside, and ends each leg at the face it leaves by in the
//! same way. All stop at `max_steps`.

/// Runs a band-generic kernel with the smallest fixed array capacity that holds `bands`, so that a 4-band scene
/// does not pay for 64-element arrays and the 1 nm reference grid still fits.
macro_rules! with_capacity {
    ($bands:expr, $kernel:ident :: $f:ident ($($arg:expr),*)) => {
        match $bands {
            0..=4 => $kernel::$f::<4>($($arg),*),
            5..=8 => $kernel::$f::<8>($($arg),*),
            9..=16 => $kernel::$f::<16>($($arg),*),
            17..=32 => $kernel::$f::<32>($($arg),*),
            33..=64 => $kernel::$f::<64>($($arg),*),
            _ => $kernel::$f::<{ crate::spectrum::FINE_BANDS }>($($arg),*),
        }
    };
}

/// Evaluates `$body` with `$t` bound to `$volume`'s voxels at their concrete type ([`crate::volume::Texels`]): the
/// one match on the voxel type per ray.
macro_rules! with_texels {
    ($volume:expr, $t:ident => $body:expr) => {
        match $volume.data() {
            crate::volume::VoxelData::U8(v) => {
                let $t = crate::volume::Texels::new($volume.dims(), v);
                $body
            }
            crate::volume::VoxelData::U16(v) => {
                let $t = crate::volume::Texels::new($volume.dims(), v);
                $body
            }
        }
    };
}

#[macro_use]
mod field;
pub mod background;
pub mod empty_space;
pub mod fixtures;
mod frame;
pub mod refractive;
mod rgba;
#[cfg(target_arch = "x86_64")]
mod rgba_lanes;
#[cfg(target_arch = "x86_64")]
mod rgba_lanes16;
#[cfg(target_arch = "x86_64")]
mod rgba_lanes_pair;
pub mod scene;
mod segments;
pub mod shading;
pub mod simd;
mod spectral;
#[cfg(target_arch = "x86_64")]
mod spectral_lanes;
pub mod surface;

pub use frame::Frame;
pub use scene::{
    Classification, Filtering, KmSampling, ModeTables, RenderMode, Scene, SceneBuilder, SceneError,
    MAX_DISPERSION_TOLERANCE,
};

use rayon::prelude::*;

use crate::color::{GamutMapping, Rgb};

/// Early ray termination in RGBA mode: stop when the accumulated opacity reaches this.
pub const RGBA_OPAQUE_ALPHA: f32 = 0.995;
/// Early ray termination in the Kubelka-Munk modes: stop when, in every band, whatever lies deeper can change the
/// reflectance by at most this: `T^2 / (1 - Rb) <= KM_TERMINATION_INFLUENCE` (the exact bound,
/// [`crate::optics::km::Stack::remaining_influence`]; `T` alone is no bound, since `1 / (1 - Rb)` is unbounded).
pub const KM_TERMINATION_INFLUENCE: f32 = 1e-4;

/// How often (in pixels of a row) a cancellable render asks whether to stop.
pub const STOP_CHECK_PIXELS: u32 = 16;

/// Renders `scene` on all cores.
pub fn render(scene: &Scene) -> Frame {
    render_with_progress(scene, |_| {})
}

/// Renders `scene`, calling `progress(rows_done)` as rows finish (from worker threads).
pub fn render_with_progress(scene: &Scene, progress: impl Fn(u32) + Sync) -> Frame {
    render_until(scene, progress, || false).unwrap_or_else(|| unreachable!("never asked to stop"))
}

/// Renders `scene` unless `stop()` turns true (asked every [`STOP_CHECK_PIXELS`] pixels, from worker threads):
/// then it returns `None` within about that many pixels' time per thread, so a frame nobody waits for any more
/// stops.
pub fn render_until(scene: &Scene, progress: impl Fn(u32) + Sync, stop: impl Fn() -> bool + Sync) -> Option<Frame> {
    let (w, h) = (scene.width, scene.height);
    let done = std::sync::atomic::AtomicU32::new(0);
    let stopped = std::sync::atomic::AtomicBool::new(false);
    let lanes = lanes_for(scene);
    let blocks = blocks_for(scene, lanes);
    // Bands of TILE rows, each walked in TILE x TILE tiles: neighbouring rays run one after another, so the
    // voxels one ray brought into the cache serve the next (rows alone lose them by the row's end).
    let bands: Vec<Vec<Rgb>> = (0..h.div_ceil(TILE))
        .into_par_iter()
        .map(|band| {
            let y0 = band * TILE;
            let rows = TILE.min(h - y0);
            if stopped.load(std::sync::atomic::Ordering::Relaxed) || stop() {
                stopped.store(true, std::sync::atomic::Ordering::Relaxed);
                return Vec::new();
            }
            let mut pixels = vec![Rgb::default(); (w * rows) as usize];
            let mut since_check = 0;
            for x0 in (0..w).step_by(TILE as usize) {
                let end = (x0 + TILE).min(w);
                let mut y = y0;
                while y < y0 + rows {
                    // Four rows of a whole tile as two 4x4 blocks of sixteen lanes, where the CPU has them (square
                    // blocks keep a register's rays closer together than 8x2 ones: 2-4% faster frames at 512^2,
                    // docs/benchmarks.md).
                    let whole = blocks.filter(|_| end - x0 == TILE && y + 3 < y0 + rows);
                    if let Some(lanes) = whole {
                        if since_check >= STOP_CHECK_PIXELS {
                            since_check = 0;
                            if stop() {
                                stopped.store(true, std::sync::atomic::Ordering::Relaxed);
                                return Vec::new();
                            }
                        }
                        for bx in [0, 4] {
                            let at = |k: usize| (x0 + bx + (k % 4) as u32, y + (k / 4) as u32);
                            let rays = std::array::from_fn(|k| {
                                let (x, y) = at(k);
                                scene.camera.ray(x as f32, y as f32, scene.width, scene.height)
                            });
                            for (k, c) in lanes.trace(&rays).into_iter().enumerate() {
                                let (x, y) = at(k);
                                pixels[((y - y0) * w + x) as usize] = sanitize(c);
                            }
                        }
                        since_check += 32;
                        y += 4;
                        continue;
                    }
                    let mut x = x0;
                    while x < end {
                        if since_check >= STOP_CHECK_PIXELS {
                            since_check = 0;
                            if stop() {
                                stopped.store(true, std::sync::atomic::Ordering::Relaxed);
                                return Vec::new();
                            }
                        }
                        let row = ((y - y0) * w) as usize;
                        let done = render_run(
                            scene,
                            lanes,
                            x,
                            end,
                            y,
                            &mut pixels[row + x as usize..row + end as usize],
                        );
                        since_check += done;
                        x += done;
                    }
                    y += 1;
                }
            }
            let n = done.fetch_add(rows, std::sync::atomic::Ordering::Relaxed) + rows;
            progress(n);
            pixels
        })
        .collect();
    if stopped.into_inner() {
        return None;
    }
    Some(Frame::from_linear(
        w,
        h,
        bands.into_iter().flatten().collect(),
        GamutMapping::Clip,
    ))
}

/// Side of the square tiles the CPU renderer walks (pixels).
const TILE: u32 = 8;

/// Renders pixels `x..` of row `y` (up to `end`) into `out` from its start, and says how many: eight at once in
/// SIMD lanes where the frame has `lanes` and eight remain, else one.
#[inline]
fn render_run(scene: &Scene, lanes: Option<Lanes<'_>>, x: u32, end: u32, y: u32, out: &mut [Rgb]) -> u32 {
    if let Some(lanes) = lanes.filter(|_| end - x >= Lanes::LANES) {
        let rays = std::array::from_fn(|k| {
            scene
                .camera
                .ray((x + k as u32) as f32, y as f32, scene.width, scene.height)
        });
        for (px, c) in out.iter_mut().zip(lanes.trace(&rays)) {
            *px = sanitize(c);
        }
        return Lanes::LANES;
    }
    out[0] = sanitize(render_pixel(scene, x, y));
    1
}

#[cfg(target_arch = "x86_64")]
use rgba_lanes::{Lanes, PairedLanes, WideLanes};

/// Off x86-64 there are no SIMD lanes: this is never made.
#[cfg(not(target_arch = "x86_64"))]
#[derive(Clone, Copy)]
struct Lanes<'a>(std::convert::Infallible, std::marker::PhantomData<&'a Scene>);

#[cfg(not(target_arch = "x86_64"))]
impl Lanes<'_> {
    const LANES: u32 = 8;
    fn of(_: &Scene) -> Option<Lanes<'_>> {
        None
    }
    fn trace(&self, _: &[crate::camera::Ray; 8]) -> [Rgb; 8] {
        match self.0 {}
    }
    fn wide(self) -> Option<WideLanes<'static>> {
        match self.0 {}
    }
    fn paired(self) -> Option<PairedLanes<'static>> {
        match self.0 {}
    }
}

/// Off x86-64 there are no SIMD lanes: this is never made.
#[cfg(not(target_arch = "x86_64"))]
#[derive(Clone, Copy)]
struct PairedLanes<'a>(std::convert::Infallible, std::marker::PhantomData<&'a Scene>);

#[cfg(not(target_arch = "x86_64"))]
impl PairedLanes<'_> {
    fn trace(&self, _: &[crate::camera::Ray; 16]) -> [Rgb; 16] {
        match self.0 {}
    }
}

/// Off x86-64 there are no SIMD lanes: this is never made.
#[cfg(not(target_arch = "x86_64"))]
#[derive(Clone, Copy)]
struct WideLanes<'a>(std::convert::Infallible, std::marker::PhantomData<&'a Scene>);

#[cfg(not(target_arch = "x86_64"))]
impl WideLanes<'_> {
    fn trace(&self, _: &[crate::camera::Ray; 16]) -> [Rgb; 16] {
        match self.0 {}
    }
}

/// The marches of 4x4 blocks of rays: RGBA in sixteen lanes on a CPU with AVX-512 or in two registers of eight
/// where AVX2 is the widest level, KM in sixteen with AVX-512 or in two registers of eight with AVX2.
#[derive(Clone, Copy)]
enum Blocks<'a> {
    Rgba(WideLanes<'a>),
    RgbaPaired(PairedLanes<'a>),
    Spectral(SpectralLanes<'a>),
}

impl Blocks<'_> {
    fn trace(&self, rays: &[crate::camera::Ray; 16]) -> [Rgb; 16] {
        match self {
            Blocks::Rgba(lanes) => lanes.trace(rays),
            Blocks::RgbaPaired(lanes) => lanes.trace(rays),
            Blocks::Spectral(lanes) => lanes.trace(rays),
        }
    }
}

/// This frame's sixteen-lane marches, where they apply and are not switched off ([`CPU_LANES_ENV`]).
fn blocks_for<'a>(scene: &'a Scene, lanes: Option<Lanes<'a>>) -> Option<Blocks<'a>> {
    match lanes {
        Some(lanes) => lanes
            .wide()
            .map(Blocks::Rgba)
            .or_else(|| lanes.paired().map(Blocks::RgbaPaired)),
        None if lanes_enabled() => SpectralLanes::of(scene).map(Blocks::Spectral),
        None => None,
    }
}

#[cfg(target_arch = "x86_64")]
use spectral_lanes::SpectralLanes;

/// Off x86-64 there are no SIMD lanes: this is never made.
#[cfg(not(target_arch = "x86_64"))]
#[derive(Clone, Copy)]
struct SpectralLanes<'a>(std::convert::Infallible, std::marker::PhantomData<&'a Scene>);

#[cfg(not(target_arch = "x86_64"))]
impl SpectralLanes<'_> {
    fn of(_: &Scene) -> Option<SpectralLanes<'_>> {
        None
    }
    fn trace(&self, _: &[crate::camera::Ray; 16]) -> [Rgb; 16] {
        match self.0 {}
    }
}

/// Environment variable that, set to `0`, makes the CPU renderer trace one ray at a time where it would trace eight
/// or sixteen in SIMD lanes, RGBA or spectral (the images are the same bit for bit; benchmarks compare the two).
pub const CPU_LANES_ENV: &str = "SPECTRAVOL_CPU_LANES";

/// This frame's SIMD lanes, where they apply and are not switched off (asked once per frame).
fn lanes_for(scene: &Scene) -> Option<Lanes<'_>> {
    if lanes_enabled() {
        Lanes::of(scene)
    } else {
        None
    }
}

/// False where [`CPU_LANES_ENV`] is `0` (asked once per process).
fn lanes_enabled() -> bool {
    static ENABLED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ENABLED.get_or_init(|| std::env::var(CPU_LANES_ENV).map_or(true, |v| v != "0"))
}

/// Linear sRGB of one pixel.
pub fn render_pixel(scene: &Scene, x: u32, y: u32) -> Rgb {
    let ray = scene.camera.ray(x as f32, y as f32, scene.width, scene.height);
    match &scene.mode {
        ModeTables::Rgba(tables) => rgba::trace(scene, tables, ray),
        ModeTables::Spectral(tables) => with_capacity!(tables.km.bands, spectral::trace(scene, tables, ray)),
        ModeTables::Refractive(tables) => {
            with_capacity!(tables.spectral.km.bands, refractive::trace(scene, tables, ray))
        }
    }
}

/// No NaN or inf reaches a pixel.
fn sanitize(c: Rgb) -> Rgb {
    let f = |v: f64| if v.is_finite() { v } else { 0.0 };
    Rgb::new(f(c.r), f(c.g), f(c.b))
}

#[cfg(test)]
mod tests {
    use super::fixtures::Fixture;
    use super::*;
    use crate::metric::diff_images;

    const MODES: [RenderMode; 3] = [RenderMode::Rgba, RenderMode::Spectral, RenderMode::SpectralRefractive];

    #[test]
    fn empty_space_skipping_changes_nothing() {
        for fixture in Fixture::ALL {
            for mode in MODES {
                let mut b = fixture.builder(48, 40);
                let c = fixture.classification(mode, &b.volume, 8);
                let skipped = b.clone().build(&c).unwrap();
                assert!(
                    skipped.empty_space.empty_fraction() > 0.1,
                    "{fixture:?} {mode:?} skips nothing"
                );
                b.empty_space_skipping = false;
                let full = b.build(&c).unwrap();
                let (a, f) = (render(&skipped), render(&full));
                let d = diff_images(&a.srgb8, &f.srgb8).unwrap();
                assert!(d.max < 0.5, "{fixture:?} {mode:?}: {d:?}");
            }
        }
    }

    #[test]
    fn empty_space_skipping_changes_nothing_for_surfaces() {
        use super::surface::RenderStyle;
        // The cube's plateau sits right at its iso value, so every brick holds a crossing; the sphere and head skip.
        for fixture in [Fixture::Head, Fixture::GlassSphere] {
            for mode in [RenderMode::Rgba, RenderMode::Spectral] {
                for style in [RenderStyle::Isosurface, RenderStyle::Mixed] {
                    let mut b = fixture.styled_builder(40, 32, style, true);
                    let c = fixture.classification(mode, &b.volume, 8);
                    let skipped = b.clone().build(&c).unwrap();
                    assert!(
                        skipped.empty_space.empty_fraction() > 0.1,
                        "{fixture:?} {mode:?} {style:?} skips nothing"
                    );
                    b.empty_space_skipping = false;
                    let full = b.build(&c).unwrap();
                    let d = diff_images(&render(&skipped).srgb8, &render(&full).srgb8).unwrap();
                    assert!(d.max < 0.5, "{fixture:?} {mode:?} {style:?}: {d:?}");
                }
            }
        }
    }

    #[test]
    fn a_render_asked_to_stop_stops() {
        let scene = Fixture::Head.scene(RenderMode::Spectral, 24, 64, 0.5, 8).unwrap();
        assert!(render_until(&scene, |_| {}, || true).is_none());
        // Asked to stop after a few rows: it stops, having rendered far from all of them.
        let rows = std::sync::atomic::AtomicU32::new(0);
        let stopped = render_until(
            &scene,
            |n| rows.store(n, std::sync::atomic::Ordering::Relaxed),
            || rows.load(std::sync::atomic::Ordering::Relaxed) >= 4,
        );
        assert!(stopped.is_none());
        assert!(rows.load(std::sync::atomic::Ordering::Relaxed) < 64);
        let full = render_until(&scene, |_| {}, || false).unwrap();
        assert_eq!(full.srgb8, render(&scene).srgb8);
    }

    #[test]
    fn a_reframed_scene_renders_like_a_fresh_one() {
        let fixture = Fixture::BlueCube;
        let b = fixture.builder(24, 20);
        let c = fixture.classification(RenderMode::Spectral, &b.volume, 4);
        let scene = b.clone().build(&c).unwrap();
        let camera = crate::camera::Camera::orbit(
            70.0,
            -10.0,
            60.0,
            glam::Vec3::ZERO,
            crate::camera::Projection::Perspective { fov_y_deg: 40.0 },
        )
        .unwrap();
        let reframed = scene.reframed(camera, 16, 12).unwrap();
        let mut fresh = b;
        fresh.camera = camera;
        fresh.width = 16;
        fresh.height = 12;
        let fresh = fresh.build(&c).unwrap();
        assert_eq!(render(&reframed).srgb8, render(&fresh).srgb8);
        assert!(scene.reframed(camera, 0, 12).is_err());
    }

    #[test]
    fn frames_are_finite_and_show_the_object() {
        for fixture in Fixture::ALL {
            for mode in MODES {
                let scene = fixture.scene(mode, 32, 32, 1.0, 8).unwrap();
                let frame = render(&scene);
                assert!(frame.linear.iter().all(|c| c.is_finite()));
                // The object changes the centre pixel relative to a frame without it.
                let centre = frame.srgb8.get_pixel(16, 16).0;
                let corner = frame.srgb8.get_pixel(0, 0).0;
                assert_ne!(centre, corner, "{fixture:?} {mode:?}");
            }
        }
    }
}
