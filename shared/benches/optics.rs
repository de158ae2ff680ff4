//! CPU reference benchmark: nanoseconds per sample for each mode, and Kubelka-Munk formula evaluation versus
//! table look-up. Prints markdown tables headed by the CPU's name.
//!
//! `cargo bench -p spectravol-shared --bench optics [-- --quick]`

use std::hint::black_box;
use std::time::Instant;

use spectravol_shared::optics::km;
use spectravol_shared::render::fixtures::Fixture;
use spectravol_shared::render::{render, RenderMode, Scene};
use spectravol_shared::volume::intersect_box;

fn cpu_name() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}

/// Samples a frame marches along unbent rays, without empty-space skipping (the work skipping saves counts as
/// done, so skipping shows up as fewer ns per sample).
fn samples(scene: &Scene, mode: RenderMode) -> u64 {
    let mut n = 0u64;
    for y in 0..scene.height {
        for x in 0..scene.width {
            let ray = scene.camera.ray(x as f32, y as f32, scene.width, scene.height);
            if let Some((t0, t1)) = intersect_box(&ray, scene.volume.bounds()) {
                n += match mode {
                    RenderMode::Rgba => scene.segments(t0, t1),
                    _ => scene.segments(t0, t1),
                } as u64;
            }
        }
    }
    n.max(1)
}

fn median_seconds(runs: usize, mut f: impl FnMut()) -> f64 {
    f(); // warm-up
    let mut times: Vec<f64> = (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let (n, size, runs) = if quick { (64, 96, 1) } else { (128, 256, 3) };
    let threads = rayon::current_num_threads();
    println!("# CPU reference renderer on {} ({threads} threads)\n", cpu_name());
    println!("Volumes {n}^3, {size}x{size} pixels, step 0.5 voxel, 31 bands, median of {runs} frames.\n");
    println!("| fixture | mode | frame ms | samples (unbent, unskipped) | ns/sample | vs RGBA |");
    println!("|---|---|---:|---:|---:|---:|");
    for fixture in [Fixture::Head, Fixture::BlueCube, Fixture::GlassSphere] {
        let mut rgba_ms = f64::NAN;
        for mode in [RenderMode::Rgba, RenderMode::Spectral, RenderMode::SpectralRefractive] {
            // The dispersive glass sphere traces every band alone through the glass: keep it small.
            let size = if mode == RenderMode::SpectralRefractive && fixture != Fixture::Head {
                size / 2
            } else {
                size
            };
            let scene = match fixture.scene(mode, n, size, 0.5, 31) {
                Ok(s) => s,
                Err(e) => {
                    println!("| {} | {mode:?} | failed: {e} | | | |", fixture.name());
                    continue;
                }
            };
            let secs = median_seconds(runs, || {
                black_box(render(&scene));
            });
            let count = samples(&scene, mode);
            let per_pixel_ms = secs * 1e3 / (size * size) as f64;
            if mode == RenderMode::Rgba {
                rgba_ms = per_pixel_ms;
            }
            println!(
                "| {} | {mode:?} | {:.1} | {count} | {:.1} | {:.2}x |",
                fixture.name(),
                secs * 1e3,
                secs * 1e9 / count as f64,
                per_pixel_ms / rgba_ms
            );
        }
    }

    // Kubelka-Munk layer: the stable closed form per band versus the precomputed table with interpolation.
    let bands = 31;
    let scene = Fixture::Head
        .scene(RenderMode::Spectral, 32, 8, 0.5, bands)
        .unwrap_or_else(|e| panic!("{e}"));
    let table = &scene.spectral_tables().unwrap_or_else(|| unreachable!()).km;
    let evaluations = if quick { 200_000 } else { 2_000_000 };
    let k: Vec<f32> = (0..bands).map(|b| 0.01 + 0.002 * b as f32).collect();
    let s: Vec<f32> = (0..bands).map(|b| 0.05 + 0.001 * b as f32).collect();
    let (mut r, mut t) = (vec![0f32; bands], vec![0f32; bands]);
    let formula = median_seconds(runs, || {
        for i in 0..evaluations / bands {
            let d = 0.5 + (i % 7) as f32 * 0.01;
            for b in 0..bands {
                let l = km::layer(black_box(k[b]), black_box(s[b]), d);
                r[b] = l.r;
                t[b] = l.t;
            }
            black_box((&r, &t));
        }
    });
    let lookup = median_seconds(runs, || {
        for i in 0..evaluations / bands {
            table.lookup(black_box((i % 1000) as f32 / 1000.0), &mut r, &mut t);
            black_box((&r, &t));
        }
    });
    let per = |secs: f64| secs * 1e9 / ((evaluations / bands) * bands) as f64;
    println!("\n| Kubelka-Munk layer, {bands} bands | ns per band |");
    println!("|---|---:|");
    println!("| closed form (f32, stable) | {:.2} |", per(formula));
    println!(
        "| table look-up ({} entries, linear) | {:.2} |",
        table.entries,
        per(lookup)
    );
    println!("| formula / look-up | {:.1}x |", formula / lookup);
}
