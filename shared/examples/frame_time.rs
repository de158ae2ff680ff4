//! CPU frame time of the built-in head phantom (256x256x225) for profiling:
//! `cargo run --release -p spectravol-shared --example frame_time -- [rgba|spectral|point] [SIZE] [FRAMES]
//! [precomputed|packed] [volume|isosurface|shadows|mixed] [midpoint|samples]`
//! (`packed`: on-the-fly central differences read from packed per-voxel ones, as the service's CPU renderer does;
//! the surface styles draw the head's isosurfaces, `shadows` the isosurfaces with self-shadowing under a light from
//! above left; `samples` lights volume segments at their sample points, `ShadeAt::SamplePoints`).
//! Prints one line per frame; run it under `perf record` or `valgrind --tool=callgrind` to see where time goes.
//! With `FRAME_TIME_DUMP=PREFIX` it also writes the last frame as `PREFIX.rgb8` (sRGB, 8 bits, raw) and
//! `PREFIX.f64` (linear RGB, little-endian f64), to compare two builds' images.

use std::sync::Arc;
use std::time::Instant;

use glam::Vec3;

use spectravol_shared::presets::Builtin;
use spectravol_shared::render::background::BackgroundImage;
use spectravol_shared::render::scene::Gradients;
use spectravol_shared::render::shading::{LightDirection, ShadeAt};
use spectravol_shared::render::surface::RenderStyle;
use spectravol_shared::render::{render, Classification, KmSampling, SceneBuilder};
use spectravol_shared::spectrum::WavelengthGrid;
use spectravol_shared::volume::gradient::{GradientOperator, GradientVolume, Smoothing};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let mode = args.next().unwrap_or_else(|| "rgba".into());
    let size: u32 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(512);
    let frames: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(3);
    let gradients = args.next().unwrap_or_default();
    let style = args.next().unwrap_or_else(|| "volume".into());
    let shade_at = match args.next().as_deref() {
        None | Some("midpoint") => ShadeAt::SegmentMidpoint,
        Some("samples") => ShadeAt::SamplePoints,
        Some(other) => return Err(format!("unknown shading point {other:?} (midpoint, samples)").into()),
    };
    let preset = Builtin::Head;
    let volume = Arc::new(preset.generate()?);
    let grid = Arc::new(WavelengthGrid::paper());
    let classification = match mode.as_str() {
        "rgba" => Classification::Rgba(preset.transfer_function(&volume)),
        _ => Classification::Spectral {
            map: preset.material_map(&volume, &grid, false)?,
            grid,
        },
    };
    let mut b = SceneBuilder::new(volume.clone(), preset.camera(&volume), size, size);
    b.background = Arc::new(BackgroundImage::from_pattern(preset.background()));
    b.km_sampling = if mode == "point" {
        KmSampling::Point
    } else {
        KmSampling::Preintegrated
    };
    (b.style, b.isosurfaces) = match style.as_str() {
        "volume" => (RenderStyle::Volume, Default::default()),
        "isosurface" | "shadows" => (RenderStyle::Isosurface, preset.isosurfaces(&volume)),
        "mixed" => (RenderStyle::Mixed, preset.isosurfaces(&volume)),
        other => return Err(format!("unknown style {other:?} (volume, isosurface, shadows, mixed)").into()),
    };
    if let Some(sh) = &mut b.shading {
        sh.shadows = style == "shadows";
        if sh.shadows {
            // A headlight casts every shadow straight behind what casts it, out of sight: light from above left, as
            // the fixtures and the styles bench do.
            sh.light = LightDirection::View(Vec3::new(-0.5, 0.6, 0.65));
        }
        sh.at = shade_at;
    }
    match gradients.as_str() {
        "precomputed" => {
            let g = GradientVolume::compute(&volume, GradientOperator::CentralDifference, Smoothing::Binomial);
            b.gradients = Gradients::Precomputed(Arc::new(g));
        }
        "packed" => {
            let t = Instant::now();
            let g = GradientVolume::central_differences(&volume);
            println!("packed central differences: {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
            b.gradients = Gradients::CentralPacked(Arc::new(g));
        }
        _ => {}
    }
    let scene = b.build(&classification)?;
    for i in 0..frames {
        let t = Instant::now();
        let f = render(&scene);
        let elapsed = t.elapsed();
        let digest = f.bit_digest();
        println!(
            "frame {i}: {:.1} ms ({} px, digest {digest:016x})",
            elapsed.as_secs_f64() * 1e3,
            f.linear.len()
        );
    }
    if let Some(prefix) = std::env::var_os("FRAME_TIME_DUMP") {
        let f = render(&scene);
        let prefix = std::path::PathBuf::from(prefix);
        std::fs::write(prefix.with_extension("rgb8"), f.srgb8.as_raw())?;
        let linear: Vec<u8> = f
            .linear
            .iter()
            .flat_map(|c| [c.r, c.g, c.b])
            .flat_map(f64::to_le_bytes)
            .collect();
        std::fs::write(prefix.with_extension("f64"), linear)?;
    }
    Ok(())
}
