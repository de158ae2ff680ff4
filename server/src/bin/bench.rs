//! Frame-time and speed-versus-error benchmark of the GPU path against the CPU reference.
//!
//! `cargo run --release -p spectravol-server --bin bench [-- OUT_DIR]` (it refuses a build with debug assertions)
//! prints one markdown report for the adapter it finds (WGPU_BACKEND / WGPU_ADAPTER_NAME pick one) and writes it to
//! OUT_DIR/benchmarks.md (default docs/) with the plot OUT_DIR/speed-vs-error.png. Sizes are chosen so that a run stays
//! under ~10 minutes on a 2-core machine with lavapipe.

use std::fmt::Write as _;
use std::sync::Arc;
use std::time::Instant;

use image::{Rgb, RgbImage};
use spectravol_server::bench_support::{cpu_model, median, require_release_build};
use spectravol_server::gpu::{variant_for, GpuConfig, GpuRenderer};
use spectravol_server::service::request::DEFAULT_DISPERSION_TOLERANCE;
use spectravol_shared::camera::Camera;
use spectravol_shared::material::by_name;
use spectravol_shared::material::map::MaterialMap;
use spectravol_shared::metric::{diff_images, ImageDiff};
use spectravol_shared::presets::Builtin;
use spectravol_shared::render::background::BackgroundImage;
use spectravol_shared::render::fixtures::Fixture;
use spectravol_shared::render::scene::Gradients;
use spectravol_shared::render::{render, Classification, KmSampling, RenderMode, Scene, SceneBuilder};
use spectravol_shared::spectrum::WavelengthGrid;
use spectravol_shared::volume::gradient::{GradientOperator, GradientVolume, Smoothing};
use spectravol_shared::volume::{phantom, Volume};

type Res<T> = Result<T, Box<dyn std::error::Error>>;

const FRAMES: usize = 3;

fn time_gpu(r: &mut GpuRenderer, scene: &Scene, id: u64) -> Res<f64> {
    r.render_scene(scene, id)?; // warm-up: pipeline creation, lazy shader compilation, uploads
    let mut t = Vec::new();
    for _ in 0..FRAMES {
        let t0 = Instant::now();
        r.render_scene(scene, id)?;
        t.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    Ok(median(t))
}

fn time_cpu(scene: &Scene, frames: usize) -> f64 {
    spectravol_server::bench_support::time_cpu(scene, frames).0
}

/// The head phantom's materials; the refractive mode turns the skull into BK7 so that rays refract and disperse,
/// or (`dispersive` false) into a glass of BK7's absorption with a constant index of 1.5, which refracts without
/// dispersing, so that the cost of refraction and the cost of dispersion show apart.
fn head_classification(
    volume: &Volume,
    mode: RenderMode,
    grid: Arc<WavelengthGrid>,
    dispersive: bool,
) -> Res<Classification> {
    let d = |v: f64| volume.to_data_units(v);
    let m = |n: &str| by_name(n).ok_or_else(|| format!("material {n}"));
    let (air, soft, hb, bone, bk7) = (m("air")?, m("soft-tissue")?, m("haemoglobin")?, m("bone")?, m("bk7")?);
    Ok(match mode {
        RenderMode::Rgba => Classification::Rgba(Fixture::Head.transfer_function(volume)),
        RenderMode::Spectral => {
            let pts = [
                (d(0.0), &air),
                (d(0.1), &air),
                (d(0.2), &soft),
                (d(0.5), &hb),
                (d(1.0), &bone),
            ];
            Classification::Spectral {
                map: MaterialMap::from_materials(&grid, &pts)?,
                grid,
            }
        }
        RenderMode::SpectralRefractive => {
            let glass = if dispersive {
                bk7.clone()
            } else {
                spectravol_shared::material::Material {
                    name: "bk7-constant-index".into(),
                    ior: spectravol_shared::material::IndexOfRefraction::Constant(1.5),
                    ..bk7.clone()
                }
            };
            let pts = [(d(0.0), &air), (d(0.1), &air), (d(0.2), &soft), (d(0.9), &glass)];
            Classification::Refractive {
                map: MaterialMap::from_materials(&grid, &pts)?,
                grid,
            }
        }
    })
}

struct Head {
    volume: Arc<Volume>,
    gradients: Gradients,
}

impl Head {
    fn new(dims: [u32; 3]) -> Res<Self> {
        let volume = Arc::new(phantom::shepp_logan_3d(dims)?);
        let g = GradientVolume::compute(&volume, GradientOperator::Sobel, Smoothing::Binomial);
        Ok(Self {
            volume,
            gradients: Gradients::Precomputed(Arc::new(g)),
        })
    }

    fn scene(&self, mode: RenderMode, size: u32, step: f32, grid: Arc<WavelengthGrid>, bg: Rgb<f32>) -> Res<Scene> {
        self.scene_with(mode, size, step, grid, bg, true, 0.0, KmSampling::default())
    }

    #[allow(clippy::too_many_arguments)]
    fn scene_with(
        &self,
        mode: RenderMode,
        size: u32,
        step: f32,
        grid: Arc<WavelengthGrid>,
        bg: Rgb<f32>,
        dispersive: bool,
        dispersion_tolerance: f32,
        sampling: KmSampling,
    ) -> Res<Scene> {
        let camera = Fixture::Head.camera(&self.volume);
        let mut b = SceneBuilder::new(self.volume.clone(), camera, size, size);
        b.step = step;
        b.km_sampling = sampling;
        b.dispersion_tolerance = dispersion_tolerance;
        b.gradients = self.gradients.clone();
        b.background = Arc::new(BackgroundImage::solid(spectravol_shared::color::Rgb::new(
            bg.0[0] as f64,
            bg.0[1] as f64,
            bg.0[2] as f64,
        )));
        Ok(b.build(&head_classification(&self.volume, mode, grid, dispersive)?)?)
    }
}

struct Point {
    label: String,
    series: usize,
    ms: f64,
    diff: ImageDiff,
}

fn main() -> Res<()> {
    require_release_build()?;
    let out_dir = std::env::args().nth(1).unwrap_or_else(|| "docs".into());
    let t_start = Instant::now();
    let mut config = GpuConfig::from_env();
    // Refractive frames with dispersion take minutes on lavapipe.
    config.poll_timeout = std::time::Duration::from_secs(600);
    let mut r = GpuRenderer::new(&config)?;
    let info = r.context().adapter_info().clone();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut md = String::new();
    writeln!(md, "# Benchmarks\n")?;
    writeln!(
        md,
        "Generated by `cargo run --release -p spectravol-server --bin bench` (median of {FRAMES} frames after \
         one warm-up; GPU times include upload checks, dispatch and readback). The comparison with VTK's CPU ray \
         caster is `docs/peer.md` (`cargo run --release -p spectravol-server --bin peer`).\n"
    )?;
    writeln!(
        md,
        "## {} ({}, {}), CPU {} ({cores} threads)\n",
        info.name,
        info.backend,
        info.driver_info,
        cpu_model()
    )?;

    // Frame times on the 256x256x225 head phantom.
    let dims = [256, 256, 225];
    let head = Head::new(dims)?;
    let grid31 = Arc::new(WavelengthGrid::visible(31)?);
    let (gpu_size, cpu_size) = (512u32, 128u32);
    let bg = Rgb([0.02f32, 0.02, 0.02]);
    // (mode, name, dispersive, dispersion tolerance in voxels, timed at a quarter of the pixels).
    let pre = KmSampling::Preintegrated;
    let modes = [
        (RenderMode::Rgba, "RGBA".to_string(), false, 0.0, false, pre),
        (
            RenderMode::Spectral,
            "spectral, 31 bands (pre-integrated segments, the default)".to_string(),
            false,
            0.0,
            false,
            pre,
        ),
        (
            RenderMode::Spectral,
            "spectral, 31 bands, km_sampling point".to_string(),
            false,
            0.0,
            false,
            KmSampling::Point,
        ),
        (
            RenderMode::SpectralRefractive,
            "spectral + refraction (glass skull, n = 1.5, no dispersion), 31 bands".to_string(),
            false,
            0.0,
            false,
            pre,
        ),
        (
            RenderMode::SpectralRefractive,
            format!(
                "spectral + refraction + dispersion (BK7 skull), 31 bands, dispersion_tolerance \
                 {DEFAULT_DISPERSION_TOLERANCE} (the API default)"
            ),
            true,
            DEFAULT_DISPERSION_TOLERANCE,
            false,
            pre,
        ),
        (
            RenderMode::SpectralRefractive,
            "spectral + refraction + dispersion (BK7 skull), 31 bands, exact (dispersion_tolerance 0)".to_string(),
            true,
            0.0,
            true,
            pre,
        ),
    ];
    writeln!(
        md,
        "Volume: Shepp-Logan head phantom {}x{}x{}, step 0.5 voxel, shading with precomputed Sobel gradients, \
         empty-space skipping. GPU at {gpu_size}x{gpu_size}; the CPU reference at {cpu_size}x{cpu_size}, scaled to \
         {gpu_size}x{gpu_size} by the pixel count (x{}) to keep the run short.\n",
        dims[0],
        dims[1],
        dims[2],
        (gpu_size / cpu_size).pow(2)
    )?;
    writeln!(
        md,
        "| mode | variant | GPU ms | CPU ms (scaled) | GPU / CPU | GPU / GPU RGBA | CPU / CPU RGBA |"
    )?;
    writeln!(md, "|---|---|---:|---:|---:|---:|---:|")?;
    let mut base: Option<(f64, f64)> = None;
    for (i, (mode, name, dispersive, tolerance, quarter, sampling)) in modes.iter().enumerate() {
        // The exact dispersive mode is timed at a quarter of the pixels and scaled, to keep the run short.
        let refr = *quarter;
        let (size, scale) = if refr { (gpu_size / 2, 4.0) } else { (gpu_size, 1.0) };
        let scene = head.scene_with(*mode, size, 0.5, grid31.clone(), bg, *dispersive, *tolerance, *sampling)?;
        let gpu = time_gpu(&mut r, &scene, 1)? * scale;
        let small = head.scene_with(
            *mode,
            cpu_size,
            0.5,
            grid31.clone(),
            bg,
            *dispersive,
            *tolerance,
            *sampling,
        )?;
        let cpu = time_cpu(&small, 1) * f64::from((gpu_size / cpu_size).pow(2));
        let (bg_gpu, bg_cpu) = *base.get_or_insert((gpu, cpu));
        let name = if refr {
            format!("{name} (GPU at {size}x{size}, x4)")
        } else {
            name.clone()
        };
        writeln!(
            md,
            "| {name} | `{}` | {gpu:.0} | {cpu:.0} | {:.2} | {:.2} | {:.2} |",
            variant_for(&scene).label(),
            gpu / cpu,
            gpu / bg_gpu,
            cpu / bg_cpu
        )?;
        eprintln!(
            "mode {i} done at {:.0} s: gpu {gpu:.0} ms cpu {cpu:.0} ms",
            t_start.elapsed().as_secs_f64()
        );
    }
    writeln!(
        md,
        "\nPaper (Strengert et al.): spectral / RGBA 39x, refraction / RGBA 60x.\n"
    )?;

    // What a transfer-function (or material, or step) edit costs before the first pixel: the scene's tables.
    writeln!(
        md,
        "### Transfer-function edits: scene build on the CPU\n\nThe {}x{}x{} head phantom: `SceneBuilder::build` \
         after a change of transfer function, materials or step (every table of the mode: pre-integration, KM \
         segments, K/S, empty-space classification; the gradients are the volume's and stay), median of {FRAMES}. \
         Every preview of a transfer-function drag in the web client pays this once.\n",
        dims[0], dims[1], dims[2]
    )?;
    writeln!(md, "| mode | build ms |")?;
    writeln!(md, "|---|---:|")?;
    let builds = [
        (RenderMode::Rgba, "RGBA (256x256 pre-integration table)", 31usize, pre),
        (
            RenderMode::Spectral,
            "spectral, 31 bands, pre-integrated segments",
            31,
            pre,
        ),
        (
            RenderMode::Spectral,
            "spectral, 8 bands (the web client's previews), pre-integrated segments",
            8,
            pre,
        ),
        (
            RenderMode::Spectral,
            "spectral, 31 bands, km_sampling point",
            31,
            KmSampling::Point,
        ),
    ];
    for (mode, name, bands, sampling) in builds {
        let grid = Arc::new(WavelengthGrid::visible(bands)?);
        let mut t = Vec::new();
        for _ in 0..FRAMES {
            let t0 = Instant::now();
            let scene = head.scene_with(mode, 64, 0.5, grid.clone(), bg, false, 0.0, sampling)?;
            t.push(t0.elapsed().as_secs_f64() * 1e3);
            drop(scene);
        }
        writeln!(md, "| {name} | {:.1} |", median(t))?;
    }
    writeln!(md)?;

    // Speed against error, spectral mode, against a fine CPU reference.
    let n = 128u32;
    let size = 128u32;
    let small_head = Head::new([n, n, n])?;
    let white = Rgb([1.0f32, 1.0, 1.0]);
    let fine_grid = Arc::new(WavelengthGrid::fine());
    let t0 = Instant::now();
    let reference = render(&small_head.scene(RenderMode::Spectral, size, 0.125, fine_grid, white)?);
    let ref_ms = t0.elapsed().as_secs_f64() * 1e3;
    eprintln!("fine reference done at {:.0} s", t_start.elapsed().as_secs_f64());
    let mut points = Vec::new();
    for step in [2.0f32, 1.0, 0.5, 0.25] {
        let s = small_head.scene(RenderMode::Spectral, size, step, grid31.clone(), white)?;
        let img = r.render_scene(&s, 2)?.to_rgb_image()?;
        let diff = diff_images(&reference.srgb8, &img)?;
        let ms = time_gpu(&mut r, &s, 2)?;
        points.push(Point {
            label: format!("step {step}, 31 bands"),
            series: 0,
            ms,
            diff,
        });
    }
    for bands in [4usize, 8, 16, 31] {
        let s = small_head.scene(
            RenderMode::Spectral,
            size,
            0.5,
            Arc::new(WavelengthGrid::visible(bands)?),
            white,
        )?;
        let img = r.render_scene(&s, 2)?.to_rgb_image()?;
        let diff = diff_images(&reference.srgb8, &img)?;
        let ms = time_gpu(&mut r, &s, 2)?;
        points.push(Point {
            label: format!("step 0.5, {bands} bands"),
            series: 1,
            ms,
            diff,
        });
    }
    writeln!(
        md,
        "### Speed against error (spectral mode)\n\nHead phantom {n}^3 at {size}x{size} on a white background; \
         error = CIEDE2000 of the GPU image against the CPU reference at step 0.125 on the 1 nm grid \
         (`WavelengthGrid::fine()`, {} bands; took {ref_ms:.0} ms). Plot: `speed-vs-error.png` (x: GPU ms, \
         log scale 1..10000; y: mean CIEDE2000, 0..{}; blue: step series, red: band series, green: dispersion tolerance series below).\n",
        WavelengthGrid::fine().len(),
        PLOT_MAX_ERR
    )?;
    writeln!(md, "| setting | GPU ms | mean | p99 | max |")?;
    writeln!(md, "|---|---:|---:|---:|---:|")?;
    for p in &points {
        writeln!(
            md,
            "| {} | {:.1} | {:.3} | {:.3} | {:.3} |",
            p.label, p.ms, p.diff.mean, p.diff.p99, p.diff.max
        )?;
    }
    km_sampling_speed_vs_error(&mut r, &mut md)?;
    eprintln!("KM sampling series done at {:.0} s", t_start.elapsed().as_secs_f64());
    dispersion_speed_vs_error(&mut r, &mut md, &mut points)?;
    eprintln!("dispersion series done at {:.0} s", t_start.elapsed().as_secs_f64());
    // Frame encoding: the 512x512 RGBA head frame through the service's encoders (spectravol_server::api::encode).
    let g = r.render_scene(&head.scene(RenderMode::Rgba, gpu_size, 0.5, grid31.clone(), bg)?, 1)?;
    let frame = spectravol_server::service::backend::RgbImageBytes {
        width: g.width,
        height: g.height,
        data: g.to_rgb8(),
    };
    let what = format!("The {dims:?} head phantom, RGBA, rendered by {}", info.name);
    let report = spectravol_server::api::encode::encoding_report(&what, &frame, 5)?;
    writeln!(md, "\n{report}")?;
    writeln!(md, "\nTotal bench time {:.0} s.", t_start.elapsed().as_secs_f64())?;
    std::fs::create_dir_all(&out_dir)?;
    // Sections after the marker are measured elsewhere (the browser test's preview rate) and kept as they are.
    let path = format!("{out_dir}/benchmarks.md");
    if let Some(kept) = std::fs::read_to_string(&path)
        .ok()
        .and_then(|old| old.find(KEPT_MARKER).map(|i| old[i..].to_string()))
    {
        md.push('\n');
        md.push_str(&kept);
    }
    std::fs::write(&path, &md)?;
    plot(&points).save(format!("{out_dir}/speed-vs-error.png"))?;
    println!("{md}");
    Ok(())
}

/// Point-sampled against pre-integrated Kubelka-Munk layers at the usual steps, against a fine point-sampled CPU
/// reference (step 1/32): on the refractive cube, whose walls are materials 0.008 wide in value (thin shells that
/// point samples hit or miss: speckle and rings), and on the head phantom, whose material map is smooth.
fn km_sampling_speed_vs_error(r: &mut GpuRenderer, md: &mut String) -> Res<()> {
    let (n, size) = (128u32, 128u32);
    let grid = Arc::new(WavelengthGrid::visible(31)?);
    writeln!(
        md,
        "\n### Speed against error (Kubelka-Munk sampling)\n\n{n}^3 copies of the built-ins at {size}x{size}, 31 \
         bands, spectral mode with the built-in's materials, shading, background and camera; error = CIEDE2000 \
         against the CPU reference with point samples at step 1/32. `km_sampling` `preintegrated` (the default) \
         against `point`; `paper` composition costs the same as `exact`. Before/after pictures: \
         `docs/images/km-sampling-*.png`.\n"
    )?;
    writeln!(
        md,
        "| dataset | step | km_sampling | GPU ms | CPU ms | mean | p99 | max |"
    )?;
    writeln!(md, "|---|---:|---|---:|---:|---:|---:|---:|")?;
    for (id, preset) in [(4u64, Builtin::RefractiveCube), (5, Builtin::Head)] {
        let volume = Arc::new(preset.generate_small(n)?);
        let classification = Classification::Spectral {
            map: preset.material_map(&volume, &grid, false)?,
            grid: grid.clone(),
        };
        let scene = |step: f32, sampling: KmSampling| -> Res<Scene> {
            let mut b = SceneBuilder::new(volume.clone(), preset.camera(&volume), size, size);
            b.background = Arc::new(BackgroundImage::from_pattern(preset.background()));
            b.step = step;
            b.km_sampling = sampling;
            b.max_steps = 16384;
            Ok(b.build(&classification)?)
        };
        let reference = render(&scene(1.0 / 32.0, KmSampling::Point)?);
        for step in [0.5f32, 1.0] {
            for sampling in [KmSampling::Point, KmSampling::Preintegrated] {
                let s = scene(step, sampling)?;
                let img = r.render_scene(&s, id)?.to_rgb_image()?;
                let diff = diff_images(&reference.srgb8, &img)?;
                let gpu = time_gpu(r, &s, id)?;
                let cpu = time_cpu(&s, 1);
                writeln!(
                    md,
                    "| {} | {step} | {} | {gpu:.1} | {cpu:.1} | {:.3} | {:.3} | {:.3} |",
                    preset.name(),
                    match sampling {
                        KmSampling::Point => "point",
                        KmSampling::Preintegrated => "preintegrated",
                    },
                    diff.mean,
                    diff.p99,
                    diff.max
                )?;
            }
        }
    }
    Ok(())
}

/// Dispersion tolerance against error and time: the BK7 head, every tolerance against the exact model (tolerance 0)
/// rendered by the CPU reference at the same step. Refracting scenes are sensitive to sub-voxel changes (rays near
/// the critical angle flip between reflection and refraction), so the table also gives that floor: the exact model
/// against itself with the camera moved sideways by a tenth of a voxel.
fn dispersion_speed_vs_error(r: &mut GpuRenderer, md: &mut String, points: &mut Vec<Point>) -> Res<()> {
    let (n, size) = (128u32, 128u32);
    let head = Head::new([n, n, n])?;
    let grid = Arc::new(WavelengthGrid::visible(31)?);
    let white = Rgb([1.0f32, 1.0, 1.0]);
    let scene = |tolerance: f32| {
        head.scene_with(
            RenderMode::SpectralRefractive,
            size,
            0.5,
            grid.clone(),
            white,
            true,
            tolerance,
            KmSampling::Point,
        )
    };
    let exact_scene = scene(0.0)?;
    let t0 = Instant::now();
    let exact = render(&exact_scene);
    let ref_ms = t0.elapsed().as_secs_f64() * 1e3;
    let c = &exact_scene.camera;
    let shift = c.right() * (0.1 * head.volume.min_spacing());
    let moved = Camera::look_at(c.eye() + shift, c.target() + shift, c.up(), c.projection())?;
    let floor = diff_images(&exact.srgb8, &render(&exact_scene.reframed(moved, size, size)?).srgb8)?;
    writeln!(
        md,
        "\n### Speed against error (refraction with dispersion)\n\nHead phantom {n}^3 with a BK7 skull at \
         {size}x{size}, 31 bands, step 0.5, white background; error = CIEDE2000 of the GPU image against the CPU \
         reference of the exact model (dispersion_tolerance 0, took {ref_ms:.0} ms on the CPU). Sensitivity floor: \
         the exact model against itself with the camera moved sideways by 0.1 voxel gives mean {:.3}, p99 {:.3}, \
         max {:.3}. Plotted in green.\n",
        floor.mean, floor.p99, floor.max
    )?;
    writeln!(
        md,
        "| dispersion_tolerance (voxels) | GPU ms | GPU / exact GPU | mean | p99 | max |"
    )?;
    writeln!(md, "|---|---:|---:|---:|---:|---:|")?;
    let mut exact_ms = None;
    for tolerance in [0.0f32, 0.125, 0.25, 0.5, 1.0, 2.0, 4.0] {
        let s = scene(tolerance)?;
        let img = r.render_scene(&s, 3)?.to_rgb_image()?;
        let diff = diff_images(&exact.srgb8, &img)?;
        let ms = time_gpu(r, &s, 3)?;
        let base = *exact_ms.get_or_insert(ms);
        writeln!(
            md,
            "| {tolerance} | {ms:.1} | {:.3} | {:.3} | {:.3} | {:.3} |",
            ms / base,
            diff.mean,
            diff.p99,
            diff.max
        )?;
        points.push(Point {
            label: format!("dispersion_tolerance {tolerance}"),
            series: 2,
            ms,
            diff,
        });
    }
    Ok(())
}

const PLOT_MAX_ERR: f64 = 10.0;

/// Where the part of docs/benchmarks.md that other measurements write begins; the bench keeps it.
const KEPT_MARKER: &str = "<!-- kept by the bench:";

/// A minimal scatter plot: axes with decade / unit ticks, one dot per point.
fn plot(points: &[Point]) -> RgbImage {
    let (w, h, m) = (640u32, 400u32, 40u32);
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let black = Rgb([0, 0, 0]);
    let x_of = |ms: f64| m as f64 + (ms.max(1.0).log10() / 4.0).min(1.0) * (w - 2 * m) as f64;
    let y_of = |e: f64| (h - m) as f64 - (e / PLOT_MAX_ERR).clamp(0.0, 1.0) * (h - 2 * m) as f64;
    for x in m..w - m {
        img.put_pixel(x, h - m, black);
    }
    for y in m..=h - m {
        img.put_pixel(m, y, black);
    }
    for decade in 0..=4 {
        let x = x_of(10f64.powi(decade)) as u32;
        for y in h - m..h - m + 6 {
            img.put_pixel(x.min(w - 1), y, black);
        }
    }
    for e in 0..=PLOT_MAX_ERR as u32 {
        let y = y_of(e as f64) as u32;
        for x in m - 6..m {
            img.put_pixel(x, y, black);
        }
    }
    for p in points {
        let colour = match p.series {
            0 => Rgb([20, 60, 220]),
            1 => Rgb([220, 30, 30]),
            _ => Rgb([20, 160, 60]),
        };
        let (cx, cy) = (x_of(p.ms) as i64, y_of(p.diff.mean) as i64);
        for dy in -4..=4i64 {
            for dx in -4..=4i64 {
                let (x, y) = (cx + dx, cy + dy);
                if dx * dx + dy * dy <= 16 && x >= 0 && y >= 0 && (x as u32) < w && (y as u32) < h {
                    img.put_pixel(x as u32, y as u32, colour);
                }
            }
        }
    }
    img
}
