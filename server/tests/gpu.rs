//! GPU ray caster tests on a real adapter (lavapipe by default: WGPU_BACKEND=vulkan, adapter name "llvmpipe",
//! both overridable through the environment). They skip only when no adapter exists at all.

use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::Instant;

use spectravol_server::gpu::device::list_adapters;
use spectravol_server::gpu::*;

fn config() -> GpuConfig {
    GpuConfig {
        backends: wgpu::Backends::from_env().unwrap_or(wgpu::Backends::VULKAN),
        adapter_name: Some(std::env::var("WGPU_ADAPTER_NAME").unwrap_or_else(|_| "llvmpipe".into())),
        ..GpuConfig::default()
    }
}

/// One shared renderer: device creation is slow on lavapipe and the machine has few cores.
fn renderer() -> Option<MutexGuard<'static, GpuRenderer>> {
    static R: OnceLock<Option<Mutex<GpuRenderer>>> = OnceLock::new();
    let slot = R.get_or_init(|| {
        if list_adapters(wgpu::Backends::all()).is_empty() {
            eprintln!("SKIP: no GPU adapter at all on this machine");
            return None;
        }
        match GpuRenderer::new(&config()) {
            Ok(r) => Some(Mutex::new(r)),
            Err(e) => panic!("adapters exist but the configured one failed: {e}"),
        }
    });
    slot.as_ref().map(|m| m.lock().unwrap_or_else(|e| e.into_inner()))
}

const N: u32 = 32;

/// Smooth sphere of radius 10 voxels: 255 at the centre side, 0 outside, a 4-voxel ramp around r = 10.
fn sphere() -> Vec<u8> {
    let mut v = Vec::with_capacity((N * N * N) as usize);
    let c = N as f32 / 2.0;
    for z in 0..N {
        for y in 0..N {
            for x in 0..N {
                let p = [x as f32 + 0.5 - c, y as f32 + 0.5 - c, z as f32 + 0.5 - c];
                let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                v.push(((10.0 - r) * 64.0 + 128.0).clamp(0.0, 255.0) as u8);
            }
        }
    }
    v
}

fn camera() -> CameraBasis {
    CameraBasis {
        eye: [0.0, 0.0, -60.0],
        forward: [0.0, 0.0, 1.0],
        right: [0.35, 0.0, 0.0],
        up: [0.0, 0.35, 0.0],
        orthographic: false,
    }
}

fn volume<'a>(id: u64, voxels: &'a [u8]) -> VolumeDesc<'a> {
    VolumeDesc {
        dataset_id: id,
        dims: [N, N, N],
        spacing_mm: [1.0, 1.0, 1.0],
        voxels: Voxels::U8(voxels),
    }
}

fn scene<'a>(vol: VolumeDesc<'a>, optics: Optics<'a>) -> GpuScene<'a> {
    GpuScene {
        volume: vol,
        camera: camera(),
        step_mm: 0.5,
        max_steps: 1000,
        termination_epsilon: GpuScene::DEFAULT_TERMINATION_EPSILON,
        shading: None,
        transparent_entries: None,
        optics,
    }
}

/// Simple pre-integration: the TF at the segment's mean scalar (opaque orange above 0.5).
fn rgba_table(size: usize) -> Vec<[f32; 4]> {
    let tf = |s: f32| if s > 0.5 { [0.3, 0.15, 0.06, 0.3] } else { [0.0; 4] };
    let mut t = Vec::with_capacity(size * size);
    for back in 0..size {
        for front in 0..size {
            t.push(tf(0.5 * (front + back) as f32 / (size - 1) as f32));
        }
    }
    t
}

fn srgb8(c: f64) -> u8 {
    spectravol_server::shared::color::Rgb::new(c, c, c)
        .to_srgb8(Default::default())
        .0[0]
}

/// The stable KM layer (notes/optics-numerics.md), f64.
fn km_layer(k: f64, s: f64, d: f64) -> (f32, f32) {
    let beta = (k * (k + 2.0 * s)).sqrt();
    let x = beta * d;
    let t = if x < 1e-3 {
        1.0 - x * x / 3.0 + 2.0 * x.powi(4) / 15.0
    } else {
        x.tanh() / x
    };
    let sech = 2.0 * (-x).exp() / (1.0 + (-2.0 * x).exp());
    let den = 1.0 + (k + s) * d * t;
    ((s * d * t / den) as f32, (sech / den) as f32)
}

const BANDS: u32 = 8;
const ENTRIES: usize = 64;

struct Material {
    k: Vec<f32>,
    s: Vec<f32>,
    r: Vec<f32>,
    t: Vec<f32>,
    ior: Vec<f32>,
    transparent: Vec<bool>,
}

/// Material above scalar 0.5: K, S per band from `ks(band)`, IOR from `ior(band)` (1 below 0.5).
fn material(ks: impl Fn(usize) -> (f64, f64), ior: impl Fn(usize) -> f32, step: f64) -> Material {
    let b = BANDS as usize;
    let mut m = Material {
        k: vec![],
        s: vec![],
        r: vec![],
        t: vec![],
        ior: vec![],
        transparent: vec![],
    };
    for e in 0..ENTRIES {
        let inside = e as f32 / (ENTRIES - 1) as f32 > 0.5;
        for band in 0..b {
            let (k, s) = if inside { ks(band) } else { (0.0, 0.0) };
            let (r, t) = km_layer(k, s, step);
            m.k.push(k as f32);
            m.s.push(s as f32);
            m.r.push(r);
            m.t.push(t);
            m.ior.push(if inside { ior(band) } else { 1.0 });
        }
        m.transparent.push(!inside);
    }
    m
}

fn weights() -> Vec<[f32; 3]> {
    vec![[1.0 / BANDS as f32; 3]; BANDS as usize]
}

fn max_diff(a: &GpuImage, b: &GpuImage) -> u8 {
    a.rgba
        .iter()
        .zip(&b.rgba)
        .map(|(x, y)| x.abs_diff(*y))
        .max()
        .unwrap_or(0)
}

fn timed(r: &mut GpuRenderer, s: &GpuScene<'_>, w: u32, h: u32, what: &str) -> GpuImage {
    // Warm-up frame: pipeline creation and the driver's lazy compilation.
    let img = r.render(s, w, h).unwrap_or_else(|e| panic!("{what}: {e}"));
    let t = Instant::now();
    let img2 = r.render(s, w, h).unwrap_or_else(|e| panic!("{what}: {e}"));
    eprintln!(
        "TIMING {what} {w}x{h}: {:.1} ms per frame ({:?})",
        t.elapsed().as_secs_f64() * 1e3,
        r.last_stats()
    );
    assert_eq!(img, img2, "{what}: frames differ");
    // Optional visual check: SPECTRAVOL_GPU_DUMP=dir writes each timed image as PNG.
    if let Ok(dir) = std::env::var("SPECTRAVOL_GPU_DUMP") {
        let name: String = what
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
            .collect();
        let path = std::path::Path::new(&dir).join(format!("{name}_{w}x{h}.png"));
        if let Err(e) = image::save_buffer(&path, &img.rgba, w, h, image::ColorType::Rgba8) {
            eprintln!("dump {path:?}: {e}");
        }
    }
    img
}

#[test]
fn adapter_selection_finds_llvmpipe() {
    let Some(r) = renderer() else { return };
    let info = r.context().adapter_info();
    eprintln!("adapter: {info:?}");
    let wanted = config().adapter_name.unwrap_or_default().to_lowercase();
    assert!(info.name.to_lowercase().contains(&wanted), "{info:?}");
    let bogus = GpuConfig {
        adapter_name: Some("no-such-adapter-xyz".into()),
        ..config()
    };
    assert!(matches!(GpuContext::new(&bogus), Err(GpuError::NoAdapter { .. })));
}

#[test]
fn rgba_sphere_is_sane_and_padding_is_stripped() {
    let Some(mut r) = renderer() else { return };
    let vox = sphere();
    let table = rgba_table(64);
    let bg = [0.1f32, 0.2, 0.4];
    let s = scene(
        volume(1, &vox),
        Optics::Rgba {
            table: PreIntegrationTable { size: 64, rgba: &table },
            background: RgbBackground::Color(bg),
        },
    );
    let bg8 = [srgb8(0.1), srgb8(0.2), srgb8(0.4), 255];
    // 70 is not a multiple of 64 pixels: rows are padded to 512 bytes in the copy.
    for (w, h) in [(64u32, 64u32), (70, 37)] {
        let img = timed(&mut r, &s, w, h, "rgba");
        assert_eq!(img.rgba.len(), (w * h * 4) as usize);
        for (x, y) in [(0, 0), (w - 1, 0), (0, h - 1), (w - 1, h - 1)] {
            assert_eq!(img.pixel(x, y), bg8, "corner {x},{y}");
        }
        let c = img.pixel(w / 2, h / 2);
        assert_ne!(c, bg8, "centre shows the sphere");
        assert!(c[0] > c[2], "orange sphere: {c:?}");
        // Mirror symmetry about the vertical axis (wrong row stride would break it).
        for y in 0..h {
            for x in 0..w {
                let (a, b) = (img.pixel(x, y), img.pixel(w - 1 - x, y));
                assert!(
                    a.iter().zip(&b).all(|(p, q)| p.abs_diff(*q) <= 1),
                    "({x},{y}) {a:?} vs {b:?}"
                );
            }
        }
    }
    // Shading and empty-space skipping variants render and stay close to / equal to the plain one.
    let plain = r.render(&s, 64, 64).expect("plain");
    let mut t = s;
    let transparent: Vec<bool> = (0..64).map(|e| e as f32 / 63.0 <= 0.5).collect();
    t.transparent_entries = Some(&transparent);
    let ess = timed(&mut r, &t, 64, 64, "rgba+ess");
    assert!(
        max_diff(&plain, &ess) <= 1,
        "ESS changed the image by {}",
        max_diff(&plain, &ess)
    );
    for gradients in [GradientMode::OnTheFly, GradientMode::Precomputed] {
        t.shading = Some(Shading {
            ambient: 0.3,
            diffuse: 0.7,
            light_dir: None,
            gradients,
        });
        let shaded = timed(&mut r, &t, 64, 64, &format!("rgba+ess+shaded({gradients:?})"));
        assert_eq!(shaded.pixel(0, 0), bg8);
        assert_ne!(shaded.pixel(32, 32), bg8);
    }
    assert!(r.memory_used_bytes() > (N * N * N) as u64);
}

fn spectral<'a>(vol: VolumeDesc<'a>, material: SpectralMaterial<'a>, w: &'a [[f32; 3]], bg: &'a [f32]) -> GpuScene<'a> {
    scene(
        vol,
        Optics::Spectral {
            bands: BANDS,
            material,
            weights: w,
            background: SpectralBackground::Constant(bg),
        },
    )
}

#[test]
fn spectral_clear_material_gives_exactly_the_background() {
    let Some(mut r) = renderer() else { return };
    let vox = sphere();
    let m = material(|_| (0.0, 0.0), |_| 1.0, 0.5);
    let w = weights();
    let bg = vec![0.5f32; BANDS as usize];
    let s = spectral(
        volume(1, &vox),
        SpectralMaterial::Km(KmTable {
            entries: ENTRIES as u32,
            r: &m.r,
            t: &m.t,
        }),
        &w,
        &bg,
    );
    let img = timed(&mut r, &s, 64, 64, "km8 clear");
    let want = srgb8(0.5);
    assert!(
        img.rgba.chunks(4).all(|p| p == [want, want, want, 255]),
        "not all background"
    );
}

#[test]
fn spectral_huge_absorption_is_black() {
    let Some(mut r) = renderer() else { return };
    let vox = sphere();
    let m = material(|_| (1e6, 0.0), |_| 1.0, 0.5);
    let w = weights();
    let bg = vec![0.5f32; BANDS as usize];
    let want = srgb8(0.5);
    let km = spectral(
        volume(1, &vox),
        SpectralMaterial::Km(KmTable {
            entries: ENTRIES as u32,
            r: &m.r,
            t: &m.t,
        }),
        &w,
        &bg,
    );
    let refr = spectral(
        volume(1, &vox),
        SpectralMaterial::Refractive(RefractiveMaterial {
            entries: ENTRIES as u32,
            ior: &m.ior,
            k: &m.k,
            s: &m.s,
            max_reflections: 5,
        }),
        &w,
        &bg,
    );
    for (s, what) in [(km, "km8 opaque"), (refr, "km8-refract opaque")] {
        let img = timed(&mut r, &s, 64, 64, what);
        assert_eq!(img.pixel(32, 32), [0, 0, 0, 255], "{what}");
        assert_eq!(img.pixel(0, 0), [want, want, want, 255], "{what}");
    }
}

#[test]
fn unit_ior_equals_the_straight_result_and_ess_is_exact() {
    let Some(mut r) = renderer() else { return };
    let vox = sphere();
    let m = material(|b| (0.02 + 0.01 * b as f64, 0.15 - 0.01 * b as f64), |_| 1.0, 0.5);
    let w = weights();
    let bg: Vec<f32> = (0..BANDS).map(|b| 0.2 + 0.05 * b as f32).collect();
    let km = spectral(
        volume(1, &vox),
        SpectralMaterial::Km(KmTable {
            entries: ENTRIES as u32,
            r: &m.r,
            t: &m.t,
        }),
        &w,
        &bg,
    );
    let refr = spectral(
        volume(1, &vox),
        SpectralMaterial::Refractive(RefractiveMaterial {
            entries: ENTRIES as u32,
            ior: &m.ior,
            k: &m.k,
            s: &m.s,
            max_reflections: 5,
        }),
        &w,
        &bg,
    );
    let a = timed(&mut r, &km, 64, 64, "km8");
    let b = timed(&mut r, &refr, 64, 64, "km8-refract n=1");
    assert_ne!(a.pixel(32, 32), a.pixel(0, 0));
    // Differences come only from the f16 table against in-shader f32 layers.
    assert!(max_diff(&a, &b) <= 2, "n = 1 differs by {}", max_diff(&a, &b));
    let mut km_ess = km;
    km_ess.transparent_entries = Some(&m.transparent);
    let c = timed(&mut r, &km_ess, 64, 64, "km8+ess");
    assert!(max_diff(&a, &c) <= 1, "ESS differs by {}", max_diff(&a, &c));
    let mut refr_ess = refr;
    refr_ess.transparent_entries = Some(&m.transparent);
    let d = timed(&mut r, &refr_ess, 64, 64, "km8-refract+ess");
    assert!(max_diff(&b, &d) <= 1, "refract ESS differs by {}", max_diff(&b, &d));

    // Real refraction and dispersion render and bend the image (the sphere acts as a lens).
    let glass = material(|_| (0.01, 0.05), |b| 1.3 + 0.01 * b as f32, 0.5);
    let lens = spectral(
        volume(1, &vox),
        SpectralMaterial::Refractive(RefractiveMaterial {
            entries: ENTRIES as u32,
            ior: &glass.ior,
            k: &glass.k,
            s: &glass.s,
            max_reflections: 5,
        }),
        &w,
        &bg,
    );
    assert!(matches!(lens.variant().mode, ShaderMode::KmDispersive { .. }));
    let e = timed(&mut r, &lens, 64, 64, "km8-dispersive");
    assert_eq!(e.pixel(0, 0), a.pixel(0, 0));
}

#[test]
fn zero_gradients_never_produce_nan() {
    let Some(mut r) = renderer() else { return };
    // Constant volume: every gradient is exactly zero, so shading falls back to ambient + diffuse (= 1 here) and
    // the IOR step at the entry has no normal: the ray must go straight, giving the unshaded straight result.
    let vox = vec![200u8; (N * N * N) as usize];
    let m = material(|_| (0.01, 0.02), |_| 1.5, 0.5);
    let w = weights();
    let bg = vec![0.6f32; BANDS as usize];
    let reference = spectral(
        volume(2, &vox),
        SpectralMaterial::Km(KmTable {
            entries: ENTRIES as u32,
            r: &m.r,
            t: &m.t,
        }),
        &w,
        &bg,
    );
    let want = r.render(&reference, 48, 48).expect("reference");
    assert!(
        want.rgba.chunks(4).all(|p| p[0] > 0),
        "reference should have no black (NaN) pixels"
    );
    for gradients in [GradientMode::OnTheFly, GradientMode::Precomputed] {
        let shading = Some(Shading {
            ambient: 0.25,
            diffuse: 0.75,
            light_dir: Some([0.3, 0.4, -1.0]),
            gradients,
        });
        let mut km = reference;
        km.shading = shading;
        let mut refr = spectral(
            volume(2, &vox),
            SpectralMaterial::Refractive(RefractiveMaterial {
                entries: ENTRIES as u32,
                ior: &m.ior,
                k: &m.k,
                s: &m.s,
                max_reflections: 5,
            }),
            &w,
            &bg,
        );
        refr.shading = shading;
        let a = r.render(&km, 48, 48).expect("km shaded");
        let b = r.render(&refr, 48, 48).expect("refract shaded");
        assert_eq!(max_diff(&a, &want), 0, "{gradients:?}: shading with zero gradients");
        assert!(
            max_diff(&b, &want) <= 2,
            "{gradients:?}: refraction with zero gradients"
        );
    }
}

#[test]
fn invalid_scenes_are_errors_not_panics() {
    let Some(mut r) = renderer() else { return };
    let vox = sphere();
    let table = rgba_table(8);
    let s = scene(
        volume(1, &vox[..100]),
        Optics::Rgba {
            table: PreIntegrationTable { size: 8, rgba: &table },
            background: RgbBackground::Color([0.0; 3]),
        },
    );
    assert!(matches!(r.render(&s, 16, 16), Err(GpuError::InvalidScene(_))));
    let mut s2 = scene(volume(1, &vox), s.optics);
    s2.step_mm = 0.0;
    assert!(matches!(r.render(&s2, 16, 16), Err(GpuError::InvalidScene(_))));
    assert!(matches!(
        r.render(&scene(volume(1, &vox), s.optics), 0, 16),
        Err(GpuError::InvalidScene(_))
    ));
}

/// Frame times at 128x128 on a 64^3 sphere (run with `--ignored --nocapture`).
#[test]
#[ignore]
fn timing_128_on_64_cubed() {
    let Some(mut r) = renderer() else { return };
    let n = 64u32;
    let c = n as f32 / 2.0;
    let vox: Vec<u8> = (0..n * n * n)
        .map(|i| {
            let (x, y, z) = (i % n, (i / n) % n, i / (n * n));
            let p = [x as f32 + 0.5 - c, y as f32 + 0.5 - c, z as f32 + 0.5 - c];
            let rr = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            ((20.0 - rr) * 64.0 + 128.0).clamp(0.0, 255.0) as u8
        })
        .collect();
    let vol = VolumeDesc {
        dataset_id: 64,
        dims: [n, n, n],
        spacing_mm: [1.0; 3],
        voxels: Voxels::U8(&vox),
    };
    let cam = CameraBasis {
        eye: [0.0, 0.0, -120.0],
        ..camera()
    };
    let table = rgba_table(64);
    let mut s = scene(
        vol,
        Optics::Rgba {
            table: PreIntegrationTable { size: 64, rgba: &table },
            background: RgbBackground::Color([0.1, 0.2, 0.4]),
        },
    );
    s.camera = cam;
    timed(&mut r, &s, 128, 128, "128 rgba");
    for bands in [8u32, 31] {
        let b = bands as usize;
        let (mut rr, mut tt) = (vec![], vec![]);
        for e in 0..ENTRIES {
            for k in 0..b {
                let inside = e as f32 / (ENTRIES - 1) as f32 > 0.5;
                let (x, y) = if inside {
                    km_layer(0.02 + 0.001 * k as f64, 0.1, 0.5)
                } else {
                    (0.0, 1.0)
                };
                rr.push(x);
                tt.push(y);
            }
        }
        let w = vec![[1.0 / bands as f32; 3]; b];
        let bg = vec![0.5f32; b];
        let mut k = scene(
            vol,
            Optics::Spectral {
                bands,
                material: SpectralMaterial::Km(KmTable {
                    entries: ENTRIES as u32,
                    r: &rr,
                    t: &tt,
                }),
                weights: &w,
                background: SpectralBackground::Constant(&bg),
            },
        );
        k.camera = cam;
        timed(&mut r, &k, 128, 128, &format!("128 km{bands}"));
        let transparent: Vec<bool> = (0..ENTRIES).map(|e| e as f32 / (ENTRIES - 1) as f32 <= 0.5).collect();
        k.transparent_entries = Some(&transparent);
        k.shading = Some(Shading {
            ambient: 0.3,
            diffuse: 0.7,
            light_dir: None,
            gradients: GradientMode::Precomputed,
        });
        timed(&mut r, &k, 128, 128, &format!("128 km{bands}+ess+shaded"));
    }
}
