//! Before/after pictures of the built-in head in spectral mode: point-sampled Kubelka-Munk layers against
//! pre-integrated segments, at the default step and at step 1, with their CIEDE2000 error against a fine
//! point-sampled reference: `cargo run --release -p spectravol-shared --example km_sampling -- OUT_DIR [SIZE] [N]`
//! (N: voxels per side of a small copy, 0 for the full 256x256x225 dataset).

use std::sync::Arc;
use std::time::Instant;

use spectravol_shared::metric::diff_images;
use spectravol_shared::presets::Builtin;
use spectravol_shared::render::background::BackgroundImage;
use spectravol_shared::render::{render, Classification, KmSampling, SceneBuilder};
use spectravol_shared::spectrum::WavelengthGrid;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = std::path::PathBuf::from(args.next().unwrap_or_else(|| "km-sampling".into()));
    let size: u32 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(256);
    let n: u32 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(0);
    std::fs::create_dir_all(&out)?;
    let name = std::env::var("PRESET").unwrap_or_else(|_| "head".into());
    let preset = Builtin::ALL
        .into_iter()
        .find(|b| b.name() == name)
        .ok_or("PRESET: unknown built-in")?;
    let volume = Arc::new(if n == 0 {
        preset.generate()?
    } else {
        preset.generate_small(n)?
    });
    let grid = Arc::new(WavelengthGrid::paper());
    let classification = Classification::Spectral {
        map: preset.material_map(&volume, &grid, false)?,
        grid,
    };
    let frame = |step: f32, sampling: KmSampling| -> Result<_, Box<dyn std::error::Error>> {
        let mut b = SceneBuilder::new(volume.clone(), preset.camera(&volume), size, size);
        b.background = Arc::new(BackgroundImage::from_pattern(preset.background()));
        b.step = step;
        b.km_sampling = sampling;
        b.max_steps = 16384;
        if std::env::var("NOSHADE").is_ok() {
            b.shading = None;
        }
        let scene = b.build(&classification)?;
        let t = Instant::now();
        let f = render(&scene);
        Ok((f, t.elapsed().as_secs_f64() * 1e3))
    };
    let ref_step: f32 = std::env::var("REF_STEP")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.125);
    let (fine, _) = frame(ref_step, KmSampling::Point)?;
    fine.srgb8.save(out.join(format!("{name}-spectral-reference.png")))?;
    println!("| step | sampling | mean CIEDE2000 | p99 | max | CPU ms |");
    println!("|---:|---|---:|---:|---:|---:|");
    for step in [0.125f32, 0.5, 1.0] {
        for (name, sampling) in [
            ("point", KmSampling::Point),
            ("preintegrated", KmSampling::Preintegrated),
        ] {
            let (f, ms) = frame(step, sampling)?;
            let d = diff_images(&f.srgb8, &fine.srgb8)?;
            println!(
                "| {step} | {name} | {:.3} | {:.2} | {:.2} | {ms:.0} |",
                d.mean, d.p99, d.max
            );
            f.srgb8
                .save(out.join(format!("{}-spectral-{name}-step{step}.png", preset.name())))?;
        }
    }
    Ok(())
}
