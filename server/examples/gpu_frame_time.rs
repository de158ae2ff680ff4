//! GPU-path frame time of the built-in head phantom (256x256x225) for profiling the shaders:
//! `cargo run --release -p spectravol-server --example gpu_frame_time -- [rgba|spectral|point] [SIZE] [FRAMES]
//! [precomputed|packed] [exact|hardware|hardware-loads] [midpoint|samples]`
//! (the GPU twin of spectravol-shared's `frame_time`: the same scene, rendered by the adapter `GpuConfig::from_env`
//! picks, lavapipe where there is no GPU; `hardware` is `filtering: "hardware"`, `hardware-loads` the same with
//! the RGBA table read by four loads, as where the adapter cannot filter Rgba32Float).
//! Prints one line per frame with its time and a digest of its 8-bit pixels. On lavapipe the shader runs on the CPU,
//! so `valgrind --tool=callgrind` counts its instructions repeatably where wall times are noisy: run it for two
//! frame counts and take the difference, which leaves out the shader's compilation (set
//! `GALLIUM_OVERRIDE_CPU_CAPS=avx` where the CPU has AVX-512, which valgrind cannot decode).

use std::hash::{DefaultHasher, Hash, Hasher};
use std::sync::Arc;
use std::time::{Duration, Instant};

use spectravol_server::gpu::{GpuConfig, GpuRenderer};
use spectravol_shared::presets::Builtin;
use spectravol_shared::render::background::BackgroundImage;
use spectravol_shared::render::scene::Gradients;
use spectravol_shared::render::shading::ShadeAt;
use spectravol_shared::render::{Classification, Filtering, KmSampling, SceneBuilder};
use spectravol_shared::spectrum::WavelengthGrid;
use spectravol_shared::volume::gradient::{GradientOperator, GradientVolume, Smoothing};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let mode = args.next().unwrap_or_else(|| "rgba".into());
    let size: u32 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(512);
    let frames: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(3);
    let gradients = args.next().unwrap_or_else(|| "packed".into());
    let (filtering, table_filtering) = match args.next().as_deref() {
        None | Some("exact") => (Filtering::Exact, false),
        Some("hardware") => (Filtering::Hardware, true),
        Some("hardware-loads") => (Filtering::Hardware, false),
        Some(other) => return Err(format!("unknown filtering {other:?} (exact, hardware, hardware-loads)").into()),
    };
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
        "spectral" | "point" => Classification::Spectral {
            map: preset.material_map(&volume, &grid, false)?,
            grid,
        },
        other => return Err(format!("unknown mode {other:?} (rgba, spectral, point)").into()),
    };
    let mut b = SceneBuilder::new(volume.clone(), preset.camera(&volume), size, size);
    b.background = Arc::new(BackgroundImage::from_pattern(preset.background()));
    b.km_sampling = if mode == "point" {
        KmSampling::Point
    } else {
        KmSampling::Preintegrated
    };
    if let Some(sh) = &mut b.shading {
        sh.at = shade_at;
    }
    b.gradients = match gradients.as_str() {
        "precomputed" => Gradients::Precomputed(Arc::new(GradientVolume::compute(
            &volume,
            GradientOperator::CentralDifference,
            Smoothing::Binomial,
        ))),
        "packed" => Gradients::CentralPacked(Arc::new(GradientVolume::central_differences(&volume))),
        other => return Err(format!("unknown gradients {other:?} (precomputed, packed)").into()),
    };
    let mut scene = b.build(&classification)?;
    scene.filtering = filtering;
    // Under valgrind a frame (the first one compiles the shader) takes minutes, not the service's seconds.
    let config = GpuConfig {
        poll_timeout: Duration::from_secs(1800),
        ..GpuConfig::from_env()
    };
    let mut renderer = GpuRenderer::new(&config)?;
    renderer.set_table_filtering(table_filtering);
    println!("GPU: {}", renderer.context().adapter_info().name);
    for i in 0..frames {
        let t = Instant::now();
        let image = renderer.render_scene(&scene, 1)?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let mut h = DefaultHasher::new();
        image.to_rgb8().hash(&mut h);
        println!("frame {i}: {ms:.1} ms (digest {:016x})", h.finish());
    }
    Ok(())
}
