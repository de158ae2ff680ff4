//! The paper's Fig. 1 on the built-in head, and what each render style costs.
//!
//! `cargo run --release -p spectravol-server --bin styles [-- OUT_DIR]` renders the 256x256x225 head phantom in the
//! four arrangements of Fig. 1 (shaded direct volume rendering, isosurfaces, isosurfaces with self-shadowing,
//! isosurfaces inside a volume rendering) in RGBA and 31-band spectral mode, and the built-in refractive cube (whose
//! glass refracts: surfaces along bent paths) in the 31-band refractive mode, on the CPU reference and on the GPU
//! adapter it finds (WGPU_BACKEND / WGPU_ADAPTER_NAME), and
//! - writes `OUT_DIR/images/fig1-head.png` (RGBA row above the spectral row, GPU frames),
//!   `OUT_DIR/images/fig1-refractive-cube.png` (the refractive row) and the single frames;
//! - prints a markdown table of frame times (median of 3 after one warm-up) with each style's cost relative to the
//!   volume style on the same backend and mode, and the CIEDE2000 between GPU and CPU frames;
//! - puts that table into `OUT_DIR/benchmarks.md` between its `styles` markers (appended when they are missing).

use std::fmt::Write as _;
use std::sync::Arc;
use std::time::Instant;

use image::RgbImage;
use spectravol_server::bench_support::{cpu_model, median, require_release_build, time_cpu};
use spectravol_server::gpu::{variant_for, GpuConfig, GpuRenderer};
use spectravol_shared::metric::diff_images;
use spectravol_shared::presets::Builtin;
use spectravol_shared::render::background::BackgroundImage;
use spectravol_shared::render::shading::LightDirection;
use spectravol_shared::render::surface::RenderStyle;
use spectravol_shared::render::{Classification, RenderMode, Scene, SceneBuilder};
use spectravol_shared::spectrum::WavelengthGrid;
use spectravol_shared::volume::Volume;

type Res<T> = Result<T, Box<dyn std::error::Error>>;
/// One timed row: style, shadows, GPU ms, CPU ms.
type Timing = (RenderStyle, bool, f64, f64);

const FRAMES: usize = 3;
const SIZE: u32 = 320;
/// The refractive row's frames: its paths cost tens of times the head's straight rays (and dispersed bands march
/// one by one in the surface styles), so it is rendered at a quarter of the pixels.
const REFRACTIVE_SIZE: u32 = 160;

/// The side of `preset`'s frames.
fn size_of(preset: Builtin) -> u32 {
    if preset == Builtin::RefractiveCube {
        REFRACTIVE_SIZE
    } else {
        SIZE
    }
}
const BEGIN: &str = "<!-- styles: begin (written by `cargo run --release -p spectravol-server --bin styles`) -->";
const END: &str = "<!-- styles: end -->";

/// The four panels of Fig. 1: name, style, shadows.
const PANELS: [(&str, RenderStyle, bool); 4] = [
    ("volume (shaded DVR)", RenderStyle::Volume, false),
    ("isosurfaces", RenderStyle::Isosurface, false),
    ("isosurfaces + shadows", RenderStyle::Isosurface, true),
    ("mixed (isosurfaces in the volume)", RenderStyle::Mixed, false),
];
/// Timed besides the panels (shadows against the same scene without them, in both surface styles).
const EXTRA: (&str, RenderStyle, bool) = ("mixed + shadows", RenderStyle::Mixed, true);

/// The rows: dataset, mode, its name in the table.
const ROWS: [(Builtin, RenderMode, &str); 3] = [
    (Builtin::Head, RenderMode::Rgba, "RGBA"),
    (Builtin::Head, RenderMode::Spectral, "spectral, 31 bands"),
    (
        Builtin::RefractiveCube,
        RenderMode::SpectralRefractive,
        "refractive, 31 bands (refractive-cube)",
    ),
];

fn scene(
    preset: Builtin,
    volume: &Arc<Volume>,
    mode: RenderMode,
    style: RenderStyle,
    shadows: bool,
    grid: &Arc<WavelengthGrid>,
) -> Res<Scene> {
    let size = size_of(preset);
    let mut b = SceneBuilder::new(volume.clone(), preset.camera(volume), size, size);
    b.background = Arc::new(BackgroundImage::from_pattern(preset.background()));
    b.style = style;
    if style.has_surfaces() {
        b.isosurfaces = preset.isosurfaces(volume);
    }
    if let Some(sh) = &mut b.shading {
        // Above and to the left of the viewer, so that shadows fall visibly (the same light for every panel).
        sh.light = LightDirection::View(glam::Vec3::new(-0.5, 0.6, 0.65));
        sh.shadows = shadows;
    }
    let classification = match mode {
        RenderMode::Rgba => Classification::Rgba(preset.transfer_function(volume)),
        RenderMode::Spectral => Classification::Spectral {
            map: preset.material_map(volume, grid, false)?,
            grid: grid.clone(),
        },
        RenderMode::SpectralRefractive => Classification::Refractive {
            map: preset.material_map(volume, grid, true)?,
            grid: grid.clone(),
        },
    };
    Ok(b.build(&classification)?)
}

fn time_gpu(r: &mut GpuRenderer, scene: &Scene) -> Res<(f64, RgbImage)> {
    let first = r.render_scene(scene, 1)?.to_rgb_image()?;
    let mut t = Vec::new();
    for _ in 0..FRAMES {
        let t0 = Instant::now();
        r.render_scene(scene, 1)?;
        t.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    Ok((median(t), first))
}

fn main() -> Res<()> {
    require_release_build()?;
    let out_dir = std::path::PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| "docs".into()));
    let started = Instant::now();
    let mut config = GpuConfig::from_env();
    config.poll_timeout = std::time::Duration::from_secs(600);
    let mut r = GpuRenderer::new(&config)?;
    let info = r.context().adapter_info().clone();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let head = Arc::new(Builtin::Head.generate()?);
    let cube = Arc::new(Builtin::RefractiveCube.generate()?);
    let grid = Arc::new(WavelengthGrid::visible(31)?);
    let mut md = String::new();
    writeln!(
        md,
        "### Render styles (Fig. 1): {} ({}, {}) and CPU {} ({cores} threads)\n",
        info.name,
        info.backend,
        info.driver_info,
        cpu_model()
    )?;
    writeln!(
        md,
        "Built-in head (256x256x225), {SIZE}x{SIZE}, step 0.5, the head's isosurfaces (skin 0.1 at opacity 0.4 over opaque bone 0.7), \
         a view-space light above left (the refractive mode lights each leg of a path by a headlight along it); \
         the refractive row is the built-in refractive cube (128^3, SF11 glass in a box, its isosurface 0.5 at opacity 0.6 \
         on the walls, seen through the glass along bent paths) at {REFRACTIVE_SIZE}x{REFRACTIVE_SIZE}. Median of {FRAMES} frames after a warm-up. \
         \"x volume\" is the frame time over the volume style's in the same mode on the same backend; CIEDE2000 \
         compares the GPU frame with the CPU's.\n"
    )?;
    writeln!(
        md,
        "| mode | style | GPU ms | x volume | CPU ms | x volume | GPU vs CPU mean / max |"
    )?;
    writeln!(md, "| --- | --- | ---: | ---: | ---: | ---: | --- |")?;
    let mut rows: Vec<Vec<RgbImage>> = Vec::new();
    // Per mode: (style, shadows, GPU ms, CPU ms), for the shadows' cost against the same style without them.
    let mut shadow_costs: Vec<(&str, Vec<Timing>)> = Vec::new();
    for (preset, mode, mode_name) in ROWS {
        let volume = if preset == Builtin::Head { &head } else { &cube };
        let mut row = Vec::new();
        let mut times = Vec::new();
        let (mut gpu_volume, mut cpu_volume) = (0.0, 0.0);
        for (name, style, shadows) in PANELS.into_iter().chain([EXTRA]) {
            let s = scene(preset, volume, mode, style, shadows, &grid)?;
            let (gpu_ms, gpu_img) = time_gpu(&mut r, &s)?;
            let (cpu_ms, cpu_frame) = time_cpu(&s, FRAMES);
            if style == RenderStyle::Volume {
                (gpu_volume, cpu_volume) = (gpu_ms, cpu_ms);
            }
            let d = diff_images(&cpu_frame.srgb8, &gpu_img)?;
            writeln!(
                md,
                "| {mode_name} | {name} (`{}`) | {gpu_ms:.0} | {:.2} | {cpu_ms:.0} | {:.2} | {:.3} / {:.2} |",
                variant_for(&s).label(),
                gpu_ms / gpu_volume,
                cpu_ms / cpu_volume,
                d.mean,
                d.max
            )?;
            let file = format!(
                "fig1-{}-{}-{}{}.png",
                preset.name(),
                match mode {
                    RenderMode::Rgba => "rgba",
                    RenderMode::Spectral => "spectral",
                    RenderMode::SpectralRefractive => "refractive",
                },
                match style {
                    RenderStyle::Volume => "volume",
                    RenderStyle::Isosurface => "isosurface",
                    RenderStyle::Mixed => "mixed",
                },
                if shadows { "-shadows" } else { "" }
            );
            times.push((style, shadows, gpu_ms, cpu_ms));
            eprintln!("{mode_name} {name}: GPU {gpu_ms:.0} ms, CPU {cpu_ms:.0} ms");
            if (name, style, shadows) == EXTRA {
                continue;
            }
            std::fs::create_dir_all(out_dir.join("images"))?;
            gpu_img.save(out_dir.join("images").join(file))?;
            row.push(gpu_img);
        }
        rows.push(row);
        shadow_costs.push((mode_name, times));
    }
    // Shadows against the same style without them.
    writeln!(
        md,
        "\nShadow rays (one per surface a ray composites, through the surfaces and, in `mixed`, the volume's \
         opacity) against the same scene without them (the issue's bound is 3x):\n"
    )?;
    writeln!(
        md,
        "| mode | style | GPU: with / without shadows | CPU: with / without shadows |"
    )?;
    writeln!(md, "| --- | --- | ---: | ---: |")?;
    for (mode_name, times) in &shadow_costs {
        for style in [RenderStyle::Isosurface, RenderStyle::Mixed] {
            let find = |shadows: bool| times.iter().find(|t| t.0 == style && t.1 == shadows);
            if let (Some(with), Some(without)) = (find(true), find(false)) {
                writeln!(
                    md,
                    "| {mode_name} | {} | {:.2}x | {:.2}x |",
                    if style == RenderStyle::Mixed {
                        "mixed"
                    } else {
                        "isosurfaces"
                    },
                    with.2 / without.2,
                    with.3 / without.3
                )?;
            }
        }
    }
    writeln!(md)?;
    let mut grid_img = RgbImage::new(SIZE * 4, SIZE * 2);
    for (y, row) in rows.iter().take(2).enumerate() {
        for (x, img) in row.iter().enumerate() {
            image::imageops::replace(&mut grid_img, img, (x as u32 * SIZE) as i64, (y as u32 * SIZE) as i64);
        }
    }
    grid_img.save(out_dir.join("images/fig1-head.png"))?;
    let r = REFRACTIVE_SIZE;
    let mut refractive_img = RgbImage::new(r * 4, r);
    for (x, img) in rows[2].iter().enumerate() {
        image::imageops::replace(&mut refractive_img, img, (x as u32 * r) as i64, 0);
    }
    refractive_img.save(out_dir.join("images/fig1-refractive-cube.png"))?;
    writeln!(
        md,
        "![Fig. 1 on the head: volume, isosurfaces, isosurfaces with shadows, mixed; RGBA above, spectral below](images/fig1-head.png)\n"
    )?;
    writeln!(
        md,
        "![The same four styles on the refractive cube in the refractive mode: surfaces seen along bent paths](images/fig1-refractive-cube.png)\n"
    )?;
    writeln!(md, "({:.0} s for this section.)", started.elapsed().as_secs_f64())?;
    print!("{md}");
    let path = out_dir.join("benchmarks.md");
    let doc = std::fs::read_to_string(&path).unwrap_or_default();
    let section = format!("{BEGIN}\n{md}{END}");
    let doc = match (doc.find(BEGIN), doc.find(END)) {
        (Some(a), Some(b)) if b > a => format!("{}{section}{}", &doc[..a], &doc[b + END.len()..]),
        _ => format!("{}\n{section}\n", doc.trim_end()),
    };
    std::fs::write(&path, doc)?;
    Ok(())
}
