//! Renders every fixture in every mode with the CPU reference renderer and writes PNGs:
//! `cargo run --release -p spectravol-shared --example fixtures -- OUT_DIR [SIZE] [N]`.

use spectravol_shared::render::fixtures::Fixture;
use spectravol_shared::render::{render, RenderMode};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = std::path::PathBuf::from(args.next().unwrap_or_else(|| "fixtures".into()));
    let size: u32 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(256);
    let n: u32 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(96);
    std::fs::create_dir_all(&out)?;
    for fixture in Fixture::ALL {
        for mode in [RenderMode::Rgba, RenderMode::Spectral, RenderMode::SpectralRefractive] {
            let scene = fixture.scene(mode, n, size, 0.5, 31)?;
            let start = std::time::Instant::now();
            let frame = render(&scene);
            let path = out.join(format!("{}-{mode:?}.png", fixture.name()).to_lowercase());
            frame.srgb8.save(&path)?;
            println!("{} ({:.0} ms)", path.display(), start.elapsed().as_secs_f64() * 1e3);
        }
    }
    Ok(())
}
