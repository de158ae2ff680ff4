//! GPU renderer mechanics on a real adapter (lavapipe by default: WGPU_BACKEND=vulkan, adapter name "llvmpipe",
//! both overridable through the environment): adapter choice, odd image sizes, residency and table caches, errors.
//! Image agreement with the CPU reference lives in tests/tests/gpu_vs_cpu.rs.

use spectravol_server::gpu::device::list_adapters;
use spectravol_server::gpu::test_support::{pinned_config as config, shared_renderer as renderer};
use spectravol_server::gpu::wgpu;
use spectravol_server::gpu::*;
use spectravol_shared::render::fixtures::Fixture;
use spectravol_shared::render::RenderMode;

#[test]
fn adapter_selection_finds_llvmpipe() {
    let Some(r) = renderer() else { return };
    let info = r.context().adapter_info();
    println!("adapter: {info:?}");
    if std::env::var("WGPU_ADAPTER_NAME").is_err() {
        assert!(info.name.to_lowercase().contains("llvmpipe"), "{info:?}");
    }
}

#[test]
fn odd_sizes_residency_and_caches() {
    let Some(mut r) = renderer() else { return };
    // 37 x 37: rows are padded to 256 bytes in the readback and the last workgroups are partial.
    let scene = Fixture::BlueCube
        .scene(RenderMode::Spectral, 24, 37, 1.0, 8)
        .unwrap_or_else(|e| panic!("{e}"));
    let a = r.render_scene(&scene, 7).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((a.width, a.height, a.rgba.len()), (37, 37, 37 * 37 * 4));
    let used = r.memory_used_bytes();
    // Same scene again: nothing new uploaded, same image.
    let b = r.render_scene(&scene, 7).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(a, b);
    assert_eq!(r.memory_used_bytes(), used);
    assert!(r.resident_volumes().contains(&7));
    assert!(r.evict_volume(7));
    assert!(!r.resident_volumes().contains(&7));
    // The centre differs from the corner: the cube is visible.
    assert_ne!(a.pixel(18, 18), a.pixel(0, 0));
}

#[test]
fn unsupported_band_counts_are_errors_not_panics() {
    let Some(mut r) = renderer() else { return };
    let mut scene = Fixture::BlueCube
        .scene(RenderMode::Spectral, 16, 8, 1.0, 8)
        .unwrap_or_else(|e| panic!("{e}"));
    if let spectravol_shared::render::ModeTables::Spectral(t) = &mut scene.mode {
        let mut km = (*t.km).clone();
        km.r.truncate(3);
        t.km = std::sync::Arc::new(km);
    }
    assert!(matches!(r.render_scene(&scene, 8), Err(GpuError::InvalidScene(_))));
}

#[test]
fn a_lost_device_is_an_error_and_a_new_renderer_works() {
    if list_adapters(wgpu::Backends::all()).is_empty() {
        eprintln!("SKIP: no GPU adapter at all on this machine");
        return;
    }
    // A renderer of its own: losing the device must not disturb the other tests' renderer.
    let mut r = GpuRenderer::new(&config()).unwrap_or_else(|e| panic!("{e}"));
    let scene = Fixture::BlueCube
        .scene(RenderMode::Rgba, 24, 16, 1.0, 8)
        .unwrap_or_else(|e| panic!("{e}"));
    let before = r.render_scene(&scene, 1).unwrap_or_else(|e| panic!("{e}"));
    r.context().device.destroy();
    let after = r.render_scene(&scene, 1);
    assert!(
        after.is_err(),
        "rendering on a destroyed device must fail, not panic or hang"
    );
    if let Err(e) = &after {
        println!("after destroy: {e}");
        assert!(
            e.is_fatal(),
            "{e}: a lost device must make the service rebuild its renderer"
        );
    }
    // Rebuilding (what the service's GPU backend does after a fatal error) renders the same image again.
    drop(r);
    let mut fresh = GpuRenderer::new(&config()).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(fresh.render_scene(&scene, 1).unwrap_or_else(|e| panic!("{e}")), before);
}
