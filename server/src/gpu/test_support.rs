//! One pinned renderer per test process, for the GPU test suites of this workspace (server/tests/gpu.rs,
//! tests/tests/gpu_vs_cpu.rs): Vulkan and the adapter named "llvmpipe" (lavapipe) unless WGPU_BACKEND /
//! WGPU_ADAPTER_NAME say otherwise, so that results do not depend on which adapter a machine lists first.
//!
//! `SPECTRAVOL_REQUIRE_MESA_MAJOR=N` (set by scripts/test) turns a missing adapter into a failure and requires the
//! pinned adapter's driver to be Mesa N or newer: bookworm's Mesa 22.3 leaks memory on every frame and is slower.

use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::Duration;

use super::device::{list_adapters, mesa_major};
use super::{GpuConfig, GpuRenderer};

/// The pinned configuration, with a poll timeout generous enough for lavapipe on a small machine.
pub fn pinned_config() -> GpuConfig {
    GpuConfig {
        backends: wgpu::Backends::from_env().unwrap_or(wgpu::Backends::VULKAN),
        adapter_name: Some(std::env::var("WGPU_ADAPTER_NAME").unwrap_or_else(|_| "llvmpipe".into())),
        poll_timeout: Duration::from_secs(120),
        ..GpuConfig::default()
    }
}

/// The process's shared renderer (device creation is slow on lavapipe and the machine has few cores), or `None`
/// with a printed SKIP when the machine has no adapter at all. An adapter that exists but cannot be opened with
/// the pinned configuration is a test failure, not a skip.
pub fn shared_renderer() -> Option<MutexGuard<'static, GpuRenderer>> {
    static R: OnceLock<Option<Mutex<GpuRenderer>>> = OnceLock::new();
    let slot = R.get_or_init(|| {
        let required_mesa = required_mesa_major();
        if list_adapters(wgpu::Backends::all()).is_empty() {
            if let Some(major) = required_mesa {
                panic!("SPECTRAVOL_REQUIRE_MESA_MAJOR={major} but this machine has no GPU adapter at all");
            }
            eprintln!("SKIP: no GPU adapter at all on this machine");
            return None;
        }
        let renderer = match GpuRenderer::new(&pinned_config()) {
            Ok(r) => r,
            Err(e) => panic!("adapters exist but the configured one failed: {e}"),
        };
        if let Some(major) = required_mesa {
            let info = &renderer.context().adapter_info().driver_info;
            match mesa_major(info) {
                Some(found) if found >= major => {}
                _ => panic!(
                    "the pinned adapter's driver is {info:?}; SPECTRAVOL_REQUIRE_MESA_MAJOR asks for Mesa >= {major}"
                ),
            }
        }
        Some(Mutex::new(renderer))
    });
    slot.as_ref().map(|m| m.lock().unwrap_or_else(|e| e.into_inner()))
}

fn required_mesa_major() -> Option<u32> {
    std::env::var("SPECTRAVOL_REQUIRE_MESA_MAJOR")
        .ok()
        .and_then(|v| v.trim().parse().ok())
}
