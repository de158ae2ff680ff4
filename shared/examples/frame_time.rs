//! CPU frame time of the built-in head phantom (256x256x225) for profiling:
//! `cargo run --release -p spectravol-shared --example frame_time -- [rgba|spectral|point] [SIZE] [FRAMES]
//! [on-the-fly|precomputed|packed] [volume|isosurface|shadows|mixed] [midpoint|samples]` (the scene and the
//! arguments are `spectravol_shared::profiling`'s, which the GPU twin `gpu_frame_time` shares; gradients on the fly
//! where none are named)
//! (`packed`: on-the-fly central differences read from packed per-voxel ones, as the service's CPU renderer does;
//! the surface styles draw the head's isosurfaces, `shadows` the isosurfaces with self-shadowing under a light from
//! above left; `samples` lights volume segments at their sample points, `ShadeAt::SamplePoints`).
//! Prints one line per frame; run it under `perf record` or `valgrind --tool=callgrind` to see where time goes.
//! With `FRAME_TIME_DUMP=PREFIX` it also writes the last frame as `PREFIX.rgb8` (sRGB, 8 bits, raw) and
//! `PREFIX.f64` (linear RGB, little-endian f64), to compare two builds' images.

use std::time::Instant;

use glam::Vec3;

use spectravol_shared::profiling::{ProfileArgs, ProfileGradients, PRESET};
use spectravol_shared::render::render;
use spectravol_shared::render::shading::LightDirection;
use spectravol_shared::render::surface::RenderStyle;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = ProfileArgs::parse(std::env::args().skip(1), ProfileGradients::OnTheFly)?;
    let frames = args.frames;
    let (mut b, classification) = args.head()?;
    let style = args.variant.as_deref().unwrap_or("volume");
    (b.style, b.isosurfaces) = match style {
        "volume" => (RenderStyle::Volume, Default::default()),
        "isosurface" | "shadows" => (RenderStyle::Isosurface, PRESET.isosurfaces(&b.volume)),
        "mixed" => (RenderStyle::Mixed, PRESET.isosurfaces(&b.volume)),
        other => return Err(format!("unknown style {other:?} (volume, isosurface, shadows, mixed)").into()),
    };
    if let Some(sh) = &mut b.shading {
        sh.shadows = style == "shadows";
        if sh.shadows {
            // A headlight casts every shadow straight behind what casts it, out of sight: light from above left, as
            // the fixtures and the styles bench do.
            sh.light = LightDirection::View(Vec3::new(-0.5, 0.6, 0.65));
        }
    }
    let t = Instant::now();
    if let Some(g) = args.gradients_of(&b.volume) {
        if args.gradients == ProfileGradients::Packed {
            println!("packed central differences: {:.1} ms", t.elapsed().as_secs_f64() * 1e3);
        }
        b.gradients = g;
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
