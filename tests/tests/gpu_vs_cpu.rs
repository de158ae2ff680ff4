//! The GPU ray caster against the CPU reference (the ground truth), on lavapipe by default: every mode on every
//! fixture, plus degenerate materials, compared with the project's one tolerance (`shared::metric::TOLERANCE`).
//! The adapter is pinned to Vulkan + "llvmpipe" unless WGPU_BACKEND / WGPU_ADAPTER_NAME say otherwise.

use std::sync::Arc;

use spectravol_server::gpu::test_support::shared_renderer as renderer;
use spectravol_server::gpu::{variant_for, GpuRenderer};
use spectravol_shared::material::map::MaterialMap;
use spectravol_shared::material::{IndexOfRefraction, Material, SpectralCurve};
use spectravol_shared::metric::{diff_images, TOLERANCE};
use spectravol_shared::optics::km::KmComposition;
use spectravol_shared::presets::Builtin;
use spectravol_shared::render::background::BackgroundImage;
use spectravol_shared::render::fixtures::Fixture;
use spectravol_shared::render::{render, Classification, KmSampling, RenderMode, Scene, SceneBuilder};
use spectravol_shared::spectrum::WavelengthGrid;

const N: u32 = 48;
const SIZE: u32 = 64;
const BANDS: usize = 16;
const MODES: [RenderMode; 3] = [RenderMode::Rgba, RenderMode::Spectral, RenderMode::SpectralRefractive];

/// Renders `scene` on both, checks the GPU output is finite-derived (alpha 255) and returns the CIEDE2000 summary.
fn compare(r: &mut GpuRenderer, scene: &Scene, id: u64, what: &str) -> spectravol_shared::metric::ImageDiff {
    let cpu = render(scene);
    assert!(
        cpu.linear.iter().all(|c| c.is_finite()),
        "{what}: CPU produced non-finite values"
    );
    let gpu = r
        .render_scene(scene, id)
        .unwrap_or_else(|e| panic!("{what}: GPU render failed: {e}"));
    assert!(gpu.rgba.chunks(4).all(|p| p[3] == 255));
    let img = gpu.to_rgb_image().unwrap_or_else(|e| panic!("{what}: {e}"));
    let d = diff_images(&cpu.srgb8, &img).unwrap_or_else(|e| panic!("{what}: {e}"));
    println!(
        "{what:<40} variant {:<32} CIEDE2000 mean {:.4} p99 {:.4} max {:.4}",
        variant_for(scene).label(),
        d.mean,
        d.p99,
        d.max
    );
    if TOLERANCE.check(&d).is_err() {
        let dir = spectravol_shared::metric::artifacts_dir();
        let _ = std::fs::create_dir_all(&dir);
        let stem = what.replace([' ', '/'], "_");
        let _ = cpu.srgb8.save(dir.join(format!("{stem}-cpu.png")));
        let _ = img.save(dir.join(format!("{stem}-gpu.png")));
    }
    d
}

/// [`compare`], with a failure of the central tolerance recorded in `failures` under `what`.
fn check(r: &mut GpuRenderer, scene: &Scene, id: u64, what: &str, failures: &mut Vec<String>) {
    let d = compare(r, scene, id, what);
    if let Err(e) = TOLERANCE.check(&d) {
        failures.push(format!("{what}: {e}"));
    }
}

#[test]
fn every_mode_on_every_fixture_matches_the_cpu_reference() {
    let Some(mut r) = renderer() else { return };
    let mut failures = Vec::new();
    for (fi, fixture) in Fixture::ALL.into_iter().enumerate() {
        for mode in MODES {
            let scene = fixture
                .scene(mode, N, SIZE, 0.5, BANDS)
                .unwrap_or_else(|e| panic!("{fixture:?} {mode:?}: {e}"));
            let what = format!("{} {mode:?}", fixture.name());
            check(&mut r, &scene, fi as u64, &what, &mut failures);
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// The isosurface and mixed styles (the paper's Fig. 1 b-d), with and without shadows, lit by a view-space light
/// (and by the headlight), in RGBA, both KM samplings and along the bent (and, in the blue glass, dispersed) paths
/// of the refractive mode, against the CPU.
#[test]
fn surface_styles_and_shadows_match_the_cpu_reference() {
    use spectravol_shared::render::shading::LightDirection;
    use spectravol_shared::render::surface::RenderStyle;
    let Some(mut r) = renderer() else { return };
    let mut failures = Vec::new();
    let mut id = 900;
    let straight = [
        (RenderMode::Rgba, KmSampling::Preintegrated),
        (RenderMode::Spectral, KmSampling::Preintegrated),
        (RenderMode::Spectral, KmSampling::Point),
    ];
    // The refractive mode where the fixture refracts: SF11, and BK7 in the blue glass (the head's index is 1).
    let bent = [(RenderMode::SpectralRefractive, KmSampling::Point)];
    for (fixture, modes) in [
        (Fixture::Head, &straight[..]),
        (Fixture::BlueCube, &[&straight[..], &bent[..]].concat()[..]),
        (Fixture::GlassSphere, &bent[..]),
    ] {
        for style in [RenderStyle::Isosurface, RenderStyle::Mixed] {
            for shadows in [false, true] {
                for &(mode, sampling) in modes {
                    let mut b = fixture.styled_builder(N, SIZE, style, shadows);
                    b.km_sampling = sampling;
                    if !shadows {
                        // The headlight, with a coloured light in RGBA.
                        if let Some(sh) = &mut b.shading {
                            sh.light = LightDirection::Headlight;
                            sh.light_colour = [1.0, 0.9, 0.7];
                        }
                    }
                    let c = fixture.classification(mode, &b.volume, BANDS);
                    let scene = b.build(&c).unwrap_or_else(|e| panic!("{e}"));
                    assert_eq!(scene.is_refractive(), mode == RenderMode::SpectralRefractive);
                    let what = format!("{} {mode:?} {sampling:?} {style:?} shadows {shadows}", fixture.name());
                    check(&mut r, &scene, id, &what, &mut failures);
                    id += 1;
                }
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// The API default's gradients as the service serves them (packed per-voxel central differences, attenuated at the
/// faces) on the GPU's gradient texture against the CPU reading the same packed volume: RGBA and both KM samplings,
/// exact and hardware filtering, the surface styles too.
#[test]
fn packed_central_differences_match_the_cpu_reference() {
    use spectravol_shared::render::scene::{Filtering, Gradients};
    use spectravol_shared::render::surface::RenderStyle;
    use spectravol_shared::volume::gradient::GradientVolume;
    let Some(mut r) = renderer() else { return };
    let mut failures = Vec::new();
    let mut id = 970;
    for fixture in [Fixture::Head, Fixture::BlueCube] {
        for (mode, sampling, style) in [
            (RenderMode::Rgba, KmSampling::Preintegrated, RenderStyle::Volume),
            (RenderMode::Spectral, KmSampling::Preintegrated, RenderStyle::Volume),
            (RenderMode::Spectral, KmSampling::Point, RenderStyle::Volume),
            (RenderMode::Spectral, KmSampling::Point, RenderStyle::Mixed),
        ] {
            for filtering in [Filtering::Exact, Filtering::Hardware] {
                let mut b = fixture.styled_builder(N, SIZE, style, false);
                b.gradients = Gradients::CentralPacked(Arc::new(GradientVolume::central_differences(&b.volume)));
                b.km_sampling = sampling;
                b.filtering = filtering;
                let c = fixture.classification(mode, &b.volume, BANDS);
                let scene = b.build(&c).unwrap_or_else(|e| panic!("{e}"));
                assert!(variant_for(&scene).label().contains("-gradpacked"));
                let what = format!(
                    "{} packed {mode:?} {sampling:?} {style:?} {filtering:?}",
                    fixture.name()
                );
                check(&mut r, &scene, id, &what, &mut failures);
                id += 1;
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// Lighting at the sample points (`ShadeAt::SamplePoints`, a speed choice) on the GPU against the CPU doing the same:
/// within the one tolerance, and nearer the CPU's frame lit at the sample points than its frame lit at the
/// midpoints (so the GPU takes the choice rather than ignoring it).
#[test]
fn shading_at_the_sample_points_matches_the_cpu_reference() {
    use spectravol_shared::render::scene::{Filtering, Gradients};
    use spectravol_shared::render::shading::{ShadeAt, Shading};
    use spectravol_shared::render::surface::RenderStyle;
    use spectravol_shared::volume::gradient::GradientVolume;
    let Some(mut r) = renderer() else { return };
    let mut failures = Vec::new();
    for (case, (mode, sampling, style, filtering)) in [
        (
            RenderMode::Rgba,
            KmSampling::Preintegrated,
            RenderStyle::Volume,
            Filtering::Exact,
        ),
        (
            RenderMode::Rgba,
            KmSampling::Preintegrated,
            RenderStyle::Volume,
            Filtering::Hardware,
        ),
        (
            RenderMode::Rgba,
            KmSampling::Preintegrated,
            RenderStyle::Mixed,
            Filtering::Exact,
        ),
        (
            RenderMode::Spectral,
            KmSampling::Preintegrated,
            RenderStyle::Volume,
            Filtering::Exact,
        ),
        (
            RenderMode::Spectral,
            KmSampling::Preintegrated,
            RenderStyle::Mixed,
            Filtering::Exact,
        ),
        (
            RenderMode::Spectral,
            KmSampling::Point,
            RenderStyle::Mixed,
            Filtering::Exact,
        ),
    ]
    .into_iter()
    .enumerate()
    {
        let id = 1100 + case as u64;
        let fixture = Fixture::Head;
        let scene = |at| {
            let mut b = fixture.styled_builder(N, SIZE, style, false);
            b.gradients = Gradients::CentralPacked(Arc::new(GradientVolume::central_differences(&b.volume)));
            b.km_sampling = sampling;
            b.filtering = filtering;
            b.shading = Some(Shading {
                at,
                ..Shading::default()
            });
            let c = fixture.classification(mode, &b.volume, BANDS);
            b.build(&c).unwrap_or_else(|e| panic!("{e}"))
        };
        let (samples, midpoint) = (scene(ShadeAt::SamplePoints), scene(ShadeAt::SegmentMidpoint));
        let what = format!(
            "{} {mode:?} {sampling:?} {style:?} {filtering:?} at sample points",
            fixture.name()
        );
        let same = compare(&mut r, &samples, id, &what);
        if let Err(e) = TOLERANCE.check(&same) {
            failures.push(format!("{what}: {e}"));
        }
        let gpu = r.render_scene(&samples, id).unwrap_or_else(|e| panic!("{what}: {e}"));
        let gpu = gpu.to_rgb_image().unwrap_or_else(|e| panic!("{what}: {e}"));
        let other = diff_images(&render(&midpoint).srgb8, &gpu).unwrap_or_else(|e| panic!("{what}: {e}"));
        // (Point samples change only where a surface cuts a piece: too few pixels to tell apart.)
        if sampling == KmSampling::Preintegrated && same.mean >= other.mean {
            failures.push(format!(
                "{what}: as near the midpoints' frame (mean {:.4}) as the sample points' ({:.4})",
                other.mean, same.mean
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// Surfaces along paths bent by one index in every band (the non-dispersive refracting variants): the head's
/// shape in a weakly absorbing material of n = 1.33, its fixture isosurfaces, with and without shadows.
#[test]
fn surfaces_along_non_dispersive_paths_match_the_cpu_reference() {
    use spectravol_shared::render::surface::RenderStyle;
    let Some(mut r) = renderer() else { return };
    let m = material("water-like", 0.002, 0.01, 1.33);
    let mut failures = Vec::new();
    for (i, (style, shadows)) in [
        (RenderStyle::Isosurface, false),
        (RenderStyle::Isosurface, true),
        (RenderStyle::Mixed, false),
        (RenderStyle::Mixed, true),
    ]
    .into_iter()
    .enumerate()
    {
        let scene = uniform_scene_styled(RenderMode::SpectralRefractive, &m, style, shadows);
        assert!(scene.is_refractive());
        let what = format!("non-dispersive {style:?} shadows {shadows}");
        check(&mut r, &scene, 950 + i as u64, &what, &mut failures);
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

fn material(name: &str, k: f64, s: f64, n: f64) -> Material {
    Material {
        name: name.into(),
        source: "test".into(),
        k: SpectralCurve::Constant(k),
        s: SpectralCurve::Constant(s),
        ior: IndexOfRefraction::Constant(n),
    }
}

/// The head fixture's geometry with one material everywhere above value 0.1 (air below).
fn uniform_scene(mode: RenderMode, m: &Material, shading: bool) -> Scene {
    uniform_scene_sampled(mode, m, shading, KmSampling::default())
}

fn uniform_scene_sampled(mode: RenderMode, m: &Material, shading: bool, sampling: KmSampling) -> Scene {
    let mut b = Fixture::Head.builder(N, SIZE);
    b.km_sampling = sampling;
    if !shading {
        b.shading = None;
    }
    uniform_scene_from(b, mode, m)
}

/// [`uniform_scene`] in a surface style with the head fixture's isosurfaces.
fn uniform_scene_styled(
    mode: RenderMode,
    m: &Material,
    style: spectravol_shared::render::surface::RenderStyle,
    shadows: bool,
) -> Scene {
    uniform_scene_from(Fixture::Head.styled_builder(N, SIZE, style, shadows), mode, m)
}

fn uniform_scene_from(b: SceneBuilder, mode: RenderMode, m: &Material) -> Scene {
    let grid = Arc::new(WavelengthGrid::visible(BANDS).unwrap_or_else(|e| panic!("{e}")));
    let air = material("air", 0.0, 0.0, 1.0);
    let d = |v: f64| b.volume.to_data_units(v);
    let map = MaterialMap::from_materials(&grid, &[(d(0.0), &air), (d(0.1), &air), (d(0.2), m)])
        .unwrap_or_else(|e| panic!("{e}"));
    let c = match mode {
        RenderMode::SpectralRefractive => Classification::Refractive { map, grid },
        _ => Classification::Spectral { map, grid },
    };
    b.build(&c).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn clear_material_gives_exactly_the_background() {
    let Some(mut r) = renderer() else { return };
    let clear = material("clear", 0.0, 0.0, 1.0);
    for mode in [RenderMode::Spectral, RenderMode::SpectralRefractive] {
        let scene = uniform_scene(mode, &clear, true);
        let gpu = r.render_scene(&scene, 100).unwrap_or_else(|e| panic!("{e}"));
        let cpu = render(&scene);
        // K = S = 0 gives R = 0, T = 1 exactly (also after f16 packing of 1 - T), so every pixel is the
        // background, which is uniform for the head fixture.
        let img = gpu.to_rgb_image().unwrap_or_else(|e| panic!("{e}"));
        let first = cpu.srgb8.get_pixel(0, 0).0;
        assert!(cpu.srgb8.pixels().all(|p| p.0 == first), "{mode:?}: CPU not uniform");
        assert!(
            img.pixels().all(|p| p.0 == first),
            "{mode:?}: GPU not the background {first:?}"
        );
    }
}

#[test]
fn degenerate_materials_are_finite_and_match() {
    let Some(mut r) = renderer() else { return };
    let cases = [
        ("huge K", material("black", 1e12, 0.0, 1.0), RenderMode::Spectral, true),
        (
            "huge K and S",
            material("white", 1e12, 1e12, 1.0),
            RenderMode::Spectral,
            true,
        ),
        (
            "huge K refractive",
            material("black-glass", 1e12, 0.0, 1.5),
            RenderMode::SpectralRefractive,
            true,
        ),
        (
            "zero gradients shaded",
            material("tint", 0.05, 0.02, 1.0),
            RenderMode::Spectral,
            true,
        ),
    ];
    let mut failures = Vec::new();
    for (i, (what, m, mode, shading)) in cases.into_iter().enumerate() {
        let scene = uniform_scene(mode, &m, shading);
        let d = compare(&mut r, &scene, 200 + i as u64, what);
        if let Err(e) = TOLERANCE.check(&d) {
            failures.push(format!("{what}: {e}"));
        }
    }
    // A constant volume has exactly zero gradients everywhere: shading must give f = 1, never NaN.
    let fixture = Fixture::BlueCube;
    let mut b = fixture.builder(N, SIZE);
    let v = b.volume.clone();
    let flat = spectravol_shared::volume::Volume::new(
        v.dims(),
        v.spacing(),
        spectravol_shared::volume::VoxelData::U8(vec![200; v.voxel_count()]),
        v.value_range(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    b.volume = Arc::new(flat);
    for mode in MODES {
        let c = fixture.classification(mode, &b.volume, BANDS);
        let scene = b.clone().build(&c).unwrap_or_else(|e| panic!("{e}"));
        let what = format!("constant volume {mode:?}");
        check(&mut r, &scene, 300 + mode as u64, &what, &mut failures);
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn unit_index_everywhere_renders_like_the_spectral_mode() {
    let Some(mut r) = renderer() else { return };
    let tint = material("tint", 0.05, 0.02, 1.0);
    let refractive = uniform_scene(RenderMode::SpectralRefractive, &tint, true);
    // Nothing bends (index 1, as the air outside): the scene is the spectral mode's, with its default sampling.
    let spectral = uniform_scene_sampled(RenderMode::Spectral, &tint, true, KmSampling::default());
    assert_eq!(variant_for(&refractive), variant_for(&spectral));
    let a = r.render_scene(&refractive, 400).unwrap_or_else(|e| panic!("{e}"));
    let b = r.render_scene(&spectral, 400).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(a, b);
    let d = compare(&mut r, &refractive, 400, "unit index vs CPU refractive");
    TOLERANCE.check(&d).unwrap_or_else(|e| panic!("{e}"));
}

/// The head fixture's geometry with a BK7 skull (weak dispersion) at `n`^3 voxels and `n` x `n` pixels.
fn bk7_head(n: u32, bands: usize, tolerance: f32) -> Scene {
    let mut b = Fixture::Head.builder(n, n);
    b.dispersion_tolerance = tolerance;
    let grid = Arc::new(WavelengthGrid::visible(bands).unwrap_or_else(|e| panic!("{e}")));
    let m = |n: &str| spectravol_shared::material::by_name(n).unwrap_or_else(|| panic!("library material {n}"));
    let d = |v: f64| b.volume.to_data_units(v);
    let (air, soft, bk7) = (m("air"), m("soft-tissue"), m("bk7"));
    let points = [(d(0.0), &air), (d(0.1), &air), (d(0.2), &soft), (d(0.9), &bk7)];
    let map = MaterialMap::from_materials(&grid, &points).unwrap_or_else(|e| panic!("{e}"));
    b.build(&Classification::Refractive { map, grid })
        .unwrap_or_else(|e| panic!("{e}"))
}

/// Dispersed bands sharing samples within a radius (`dispersion_tolerance`): the GPU's packets against the CPU's,
/// on the strongly dispersing glass sphere and on a head whose skull is BK7; and the exact model (tolerance 0,
/// every band on its own path) with 31 bands on a larger head, where lavapipe once miscompiled the per-band step
/// (see refract_march.wgsl) and whole rows of 8 pixels lost their red bands.
#[test]
fn packets_of_dispersed_bands_match_the_cpu_reference() {
    let Some(mut r) = renderer() else { return };
    let mut failures = Vec::new();
    let mut check = |scene: Scene, id: u64, what: String| {
        check(&mut r, &scene, id, &what, &mut failures);
    };
    for tolerance in [0.5f32, 4.0] {
        let fixture = Fixture::GlassSphere;
        let mut b = fixture.builder(N, SIZE);
        b.dispersion_tolerance = tolerance;
        let c = fixture.classification(RenderMode::SpectralRefractive, &b.volume, BANDS);
        let scene = b.build(&c).unwrap_or_else(|e| panic!("{e}"));
        check(scene, 40, format!("glass-sphere dispersion tolerance {tolerance}"));
        check(
            bk7_head(N, BANDS, tolerance),
            41,
            format!("bk7 head dispersion tolerance {tolerance}"),
        );
    }
    check(bk7_head(96, 31, 0.0), 42, "bk7 head 96^3 31 bands exact".into());
    assert!(failures.is_empty(), "{failures:#?}");
}

/// Both ways of sampling layers and both ways of composing them, on every fixture: the GPU follows the CPU.
#[test]
fn km_sampling_and_composition_match_the_cpu_reference() {
    let Some(mut r) = renderer() else { return };
    let mut failures = Vec::new();
    for (fi, fixture) in Fixture::ALL.into_iter().enumerate() {
        for sampling in [KmSampling::Point, KmSampling::Preintegrated] {
            // The product's 31 bands as well: the CPU's tables pad them to 32 with a clear band, which the GPU's
            // packing must read past.
            for (bands, composition) in [
                (BANDS, KmComposition::Exact),
                (BANDS, KmComposition::Paper),
                (31, KmComposition::Exact),
            ] {
                let mut b = fixture.builder(N, SIZE);
                b.km_sampling = sampling;
                b.km_composition = composition;
                let c = fixture.classification(RenderMode::Spectral, &b.volume, bands);
                let scene = b.build(&c).unwrap_or_else(|e| panic!("{e}"));
                let what = format!("{} {sampling:?} {composition:?} {bands} bands", fixture.name());
                check(&mut r, &scene, 500 + fi as u64, &what, &mut failures);
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// Material on the volume's faces: the convection built-in has dye on every face (every mode, both samplings),
/// and glass filling the whole box refracts at its faces and is totally reflected inside them (one index, and a
/// dispersing one). The GPU counts and cuts the last segment as the CPU does, and meets the faces as it does.
#[test]
fn material_on_the_faces_matches_the_cpu_reference() {
    let Some(mut r) = renderer() else { return };
    let mut failures = Vec::new();
    let mut check = |scene: Scene, id: u64, what: String| {
        check(&mut r, &scene, id, &what, &mut failures);
    };
    let preset = Builtin::Convection;
    let volume = Arc::new(preset.generate_small(N).unwrap_or_else(|e| panic!("{e}")));
    let grid = Arc::new(WavelengthGrid::visible(BANDS).unwrap_or_else(|e| panic!("{e}")));
    let builder = |step: f32, sampling: KmSampling| {
        let mut b = SceneBuilder::new(volume.clone(), preset.camera(&volume), SIZE, SIZE);
        b.background = Arc::new(BackgroundImage::from_pattern(preset.background()));
        b.step = step;
        b.km_sampling = sampling;
        b
    };
    let map = preset
        .material_map(&volume, &grid, false)
        .unwrap_or_else(|e| panic!("{e}"));
    for step in [0.5f32, 0.77] {
        let rgba = Classification::Rgba(preset.transfer_function(&volume));
        check(
            builder(step, KmSampling::Point).build(&rgba).unwrap(),
            600,
            format!("convection rgba step {step}"),
        );
        for sampling in [KmSampling::Point, KmSampling::Preintegrated] {
            let c = Classification::Spectral {
                map: map.clone(),
                grid: grid.clone(),
            };
            let scene = builder(step, sampling).build(&c).unwrap();
            check(scene, 600, format!("convection spectral {sampling:?} step {step}"));
        }
        let c = Classification::Refractive {
            map: map.clone(),
            grid: grid.clone(),
        };
        check(
            builder(step, KmSampling::Point).build(&c).unwrap(),
            600,
            format!("convection refractive step {step}"),
        );
    }
    // Glass filling the box, seen at an angle: refraction at the entry and exit faces, and total internal
    // reflection at the side faces for the rays that reach them.
    let flat = Arc::new(
        spectravol_shared::volume::Volume::new(
            [24, 20, 28],
            [1.0; 3],
            spectravol_shared::volume::VoxelData::U8(vec![200; 24 * 20 * 28]),
            (0.0, 255.0),
        )
        .unwrap_or_else(|e| panic!("{e}")),
    );
    let camera = spectravol_shared::camera::Camera::orbit(
        35.0,
        25.0,
        70.0,
        glam::Vec3::ZERO,
        spectravol_shared::camera::Projection::Perspective { fov_y_deg: 40.0 },
    )
    .unwrap_or_else(|e| panic!("{e}"));
    for (name, glass) in [
        ("n 1.5", material("glass", 0.01, 0.0, 1.5)),
        ("sf11", {
            let mut m = spectravol_shared::material::by_name("sf11").unwrap_or_else(|| panic!("sf11"));
            m.k = SpectralCurve::Constant(0.01);
            m
        }),
    ] {
        let map = MaterialMap::from_materials(&grid, &[(0.0, &glass)]).unwrap_or_else(|e| panic!("{e}"));
        let mut b = SceneBuilder::new(flat.clone(), camera, SIZE, SIZE);
        b.background = Arc::new(BackgroundImage::from_pattern(
            spectravol_shared::render::background::BackgroundPattern::Squares,
        ));
        let scene = b
            .build(&Classification::Refractive {
                map,
                grid: grid.clone(),
            })
            .unwrap_or_else(|e| panic!("{e}"));
        check(scene, 700, format!("glass box {name}"));
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// Hardware filtering (`Filtering::Hardware`), a speed choice, still meets the one tolerance against the CPU
/// reference (exact filtering) on every fixture and mode. Refracting variants filter exactly whatever is asked: there
/// a sample a hair off moves an interface, and with it the rest of the path. In RGBA the pre-integration table goes
/// through the sampler too where the adapter filters Rgba32Float (lavapipe does), and by four loads where it does
/// not: both meet the tolerance.
#[test]
fn hardware_filtering_meets_the_tolerance_where_it_applies() {
    use spectravol_shared::render::Filtering;
    let Some(mut r) = renderer() else { return };
    let adapter_filters_tables = r.filters_tables();
    if r.context().adapter_info().name.contains("llvmpipe") {
        assert!(
            adapter_filters_tables,
            "lavapipe filters Rgba32Float: the sampled table is the path to test"
        );
    }
    let mut failures = Vec::new();
    for (fi, fixture) in Fixture::ALL.into_iter().enumerate() {
        for mode in MODES {
            let mut scene = fixture
                .scene(mode, N, SIZE, 0.5, BANDS)
                .unwrap_or_else(|e| panic!("{fixture:?} {mode:?}: {e}"));
            scene.filtering = Filtering::Hardware;
            let variant = variant_for(&scene);
            assert_eq!(
                variant.hardware_filtering,
                !variant.mode.refracts(),
                "{}",
                variant.label()
            );
            let table_choices: &[bool] = match mode {
                RenderMode::Rgba => &[true, false],
                _ => &[true],
            };
            for &table in table_choices {
                r.set_table_filtering(table);
                let what = format!("{} {mode:?} hardware filtering, table sampled {table}", fixture.name());
                // Ids key resident volumes: one no other test of this file uses.
                check(&mut r, &scene, 800 + fi as u64, &what, &mut failures);
                let rendered = r.last_stats().variant.unwrap_or_else(|| panic!("{what}: no variant"));
                let sampled = mode == RenderMode::Rgba && table && adapter_filters_tables;
                assert_eq!(rendered.filtered_table, sampled, "{what}: {}", rendered.label());
            }
            r.set_table_filtering(adapter_filters_tables);
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
