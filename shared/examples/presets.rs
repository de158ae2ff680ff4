//! Renders every built-in dataset in every mode with its defaults on the CPU reference renderer:
//! `cargo run --release -p spectravol-shared --example presets -- OUT_DIR [SIZE] [N]` (N: voxels per side, small
//! copies; 0 for the full-size datasets). Also writes `OUT_DIR/sheet.png`: a row per dataset, a column per mode.

use std::sync::Arc;

use spectravol_shared::presets::Builtin;
use spectravol_shared::render::background::BackgroundImage;
use spectravol_shared::render::{render, Classification, RenderMode, SceneBuilder};
use spectravol_shared::spectrum::WavelengthGrid;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = std::path::PathBuf::from(args.next().unwrap_or_else(|| "presets".into()));
    let size: u32 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(256);
    let n: u32 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(96);
    std::fs::create_dir_all(&out)?;
    let grid = Arc::new(WavelengthGrid::paper());
    let mut sheet = image::RgbImage::new(size * 3, size * Builtin::ALL.len() as u32);
    for (row, preset) in Builtin::ALL.into_iter().enumerate() {
        let volume = Arc::new(if n == 0 {
            preset.generate()?
        } else {
            preset.generate_small(n)?
        });
        for (col, mode) in [RenderMode::Rgba, RenderMode::Spectral, RenderMode::SpectralRefractive]
            .into_iter()
            .enumerate()
        {
            let mut b = SceneBuilder::new(volume.clone(), preset.camera(&volume), size, size);
            b.background = Arc::new(BackgroundImage::from_pattern(preset.background()));
            let c = match mode {
                RenderMode::Rgba => Classification::Rgba(preset.transfer_function(&volume)),
                RenderMode::Spectral => Classification::Spectral {
                    map: preset.material_map(&volume, &grid, false)?,
                    grid: grid.clone(),
                },
                RenderMode::SpectralRefractive => Classification::Refractive {
                    map: preset.material_map(&volume, &grid, true)?,
                    grid: grid.clone(),
                },
            };
            let scene = b.build(&c)?;
            let start = std::time::Instant::now();
            let frame = render(&scene);
            let path = out.join(format!("{}-{mode:?}.png", preset.name()).to_lowercase());
            frame.srgb8.save(&path)?;
            image::imageops::replace(
                &mut sheet,
                &frame.srgb8,
                (col as u32 * size).into(),
                (row as u32 * size).into(),
            );
            println!("{} ({:.0} ms)", path.display(), start.elapsed().as_secs_f64() * 1e3);
        }
    }
    sheet.save(out.join("sheet.png"))?;
    Ok(())
}
