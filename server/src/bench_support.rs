//! What the benchmark binaries (`bench`, `peer`) share: the device heading and the timing conventions (median of a
//! few frames after one warm-up).

use std::time::Instant;

use spectravol_shared::render::{render, Frame, Scene};

/// Benchmarks measure the service as it ships (`cargo build --release`). A build with debug assertions (the dev and
/// test profiles, at opt-level 2 here) renders the CPU path about 1.4x slower, so its figures would mislead: refused.
pub fn require_release_build() -> Result<(), String> {
    if cfg!(debug_assertions) {
        Err("benchmarks measure the release build: run them with `cargo run --release`".into())
    } else {
        Ok(())
    }
}

/// The CPU's model name, for the table headings (`unknown` where /proc/cpuinfo does not say).
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

/// The median of `v` (the upper one of an even count); 0 for none.
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

/// The CPU reference's frame: the warm-up frame and the median time (ms) of `frames` more.
pub fn time_cpu(scene: &Scene, frames: usize) -> (f64, Frame) {
    let first = render(scene);
    let ms = median(
        (0..frames)
            .map(|_| {
                let t0 = Instant::now();
                let _ = render(scene);
                t0.elapsed().as_secs_f64() * 1e3
            })
            .collect(),
    );
    (ms, first)
}
