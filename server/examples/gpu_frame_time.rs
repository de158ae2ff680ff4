//! GPU-path frame time of the built-in head phantom (256x256x225) for profiling the shaders:
//! `cargo run --release -p spectravol-server --example gpu_frame_time -- [rgba|spectral|point] [SIZE] [FRAMES]
//! [on-the-fly|precomputed|packed] [exact|hardware|hardware-loads] [midpoint|samples]`
//! (the GPU twin of spectravol-shared's `frame_time`: the same scene and arguments, `spectravol_shared::profiling`,
//! gradients packed where none are named; rendered by the adapter `GpuConfig::from_env`
//! picks, lavapipe where there is no GPU; `hardware` is `filtering: "hardware"`, `hardware-loads` the same with
//! the RGBA table read by four loads, as where the adapter cannot filter Rgba32Float).
//! Prints one line per frame with its time and a digest of its 8-bit pixels. On lavapipe the shader runs on the CPU,
//! so `valgrind --tool=callgrind` counts its instructions repeatably where wall times are noisy: run it for two
//! frame counts and take the difference, which leaves out the shader's compilation (set
//! `GALLIUM_OVERRIDE_CPU_CAPS=avx` where the CPU has AVX-512, which valgrind cannot decode).

use std::hash::{DefaultHasher, Hash, Hasher};
use std::time::{Duration, Instant};

use spectravol_server::gpu::{GpuConfig, GpuRenderer};
use spectravol_shared::profiling::{ProfileArgs, ProfileGradients};
use spectravol_shared::render::Filtering;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = ProfileArgs::parse(std::env::args().skip(1), ProfileGradients::Packed)?;
    let (filtering, table_filtering) = match args.variant.as_deref() {
        None | Some("exact") => (Filtering::Exact, false),
        Some("hardware") => (Filtering::Hardware, true),
        Some("hardware-loads") => (Filtering::Hardware, false),
        Some(other) => return Err(format!("unknown filtering {other:?} (exact, hardware, hardware-loads)").into()),
    };
    let (mut b, classification) = args.head()?;
    if let Some(g) = args.gradients_of(&b.volume) {
        b.gradients = g;
    }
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
    for i in 0..args.frames {
        let t = Instant::now();
        let image = renderer.render_scene(&scene, 1)?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let mut h = DefaultHasher::new();
        image.to_rgb8().hash(&mut h);
        println!("frame {i}: {ms:.1} ms (digest {:016x})", h.finish());
    }
    Ok(())
}
