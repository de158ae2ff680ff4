//! Hard cases of the CPU reference renderer: degenerate materials, zero gradients, the refractive mode without
//! refraction, and band count against the 1 nm reference grid. No NaN or inf may reach a pixel.

use std::sync::Arc;

use glam::Vec3;
use spectravol_shared::camera::{Camera, Projection};
use spectravol_shared::material::map::MaterialMap;
use spectravol_shared::material::{by_name, IndexOfRefraction, Material, SpectralCurve};
use spectravol_shared::metric::{diff_images, TOLERANCE};
use spectravol_shared::render::fixtures::Fixture;
use spectravol_shared::render::{
    render, Classification, Frame, KmSampling, ModeTables, RenderMode, Scene, SceneBuilder, MAX_DISPERSION_TOLERANCE,
};
use spectravol_shared::spectrum::WavelengthGrid;
use spectravol_shared::volume::{Volume, VoxelData};

fn uniform(k: f64, s: f64, ior: f64) -> Material {
    Material {
        name: "test-uniform".into(),
        source: "test".into(),
        k: SpectralCurve::Constant(k),
        s: SpectralCurve::Constant(s),
        ior: IndexOfRefraction::Constant(ior),
    }
}

fn blue_cube_with(material: &Material, refractive: bool, bands: usize) -> Scene {
    blue_cube_sampled(material, refractive, bands, KmSampling::default())
}

fn blue_cube_sampled(material: &Material, refractive: bool, bands: usize, sampling: KmSampling) -> Scene {
    blue_cube_lit(material, refractive, bands, sampling, true)
}

/// `specular: false` leaves the highlight out: a glossy black surface still shows it.
fn blue_cube_lit(material: &Material, refractive: bool, bands: usize, sampling: KmSampling, specular: bool) -> Scene {
    let fixture = Fixture::BlueCube;
    let mut b = fixture.builder(32, 32);
    b.km_sampling = sampling;
    if let (false, Some(sh)) = (specular, &mut b.shading) {
        sh.specular = 0.0;
    }
    let grid = Arc::new(WavelengthGrid::visible(bands).unwrap());
    let air = by_name("air").unwrap();
    let map = MaterialMap::from_materials(&grid, &[(0.0, &air), (0.4, &air), (0.45, material)]).unwrap();
    let c = if refractive {
        Classification::Refractive { map, grid }
    } else {
        Classification::Spectral { map, grid }
    };
    b.build(&c).unwrap()
}

fn assert_finite(frame: &Frame) {
    assert!(frame.linear.iter().all(|c| c.is_finite()), "a pixel is NaN or inf");
}

/// The background each pixel sees when nothing is in front of it.
fn background_only(scene: &Scene) -> Vec<[f64; 3]> {
    let t = scene.spectral_tables().expect("a spectral scene");
    let mut out = Vec::new();
    let mut r = vec![0f32; t.km.bands];
    for y in 0..scene.height {
        for x in 0..scene.width {
            let ray = scene.camera.ray(x as f32, y as f32, scene.width, scene.height);
            match scene.background_plane.hit(ray.origin, ray.dir) {
                Some((u, v)) => t.background.sample_into(u, v, &mut r),
                None => r.copy_from_slice(&t.background.mean),
            }
            out.push(t.to_rgb(r.iter().copied()).to_array());
        }
    }
    out
}

#[test]
fn clear_media_show_exactly_the_background() {
    for refractive in [false, true] {
        let scene = blue_cube_with(&uniform(0.0, 0.0, 1.0), refractive, 16);
        let frame = render(&scene);
        assert_finite(&frame);
        for (got, want) in frame.linear.iter().zip(background_only(&scene)) {
            for c in 0..3 {
                assert!(
                    (got.to_array()[c] - want[c]).abs() < 1e-6,
                    "refractive {refractive}: {got:?} vs {want:?}"
                );
            }
        }
    }
}

#[test]
fn huge_absorption_is_black_and_finite() {
    for refractive in [false, true] {
        // A hint of refraction keeps the refractive march (an index of 1 everywhere renders as the spectral mode).
        let ior = if refractive { 1.001 } else { 1.0 };
        let scene = blue_cube_lit(&uniform(1e6, 0.0, ior), refractive, 8, KmSampling::default(), false);
        let frame = render(&scene);
        assert_finite(&frame);
        // The centre of the image looks straight into the cube (matte: no highlight on its face).
        let c = frame.linear[(16 * 32 + 16) as usize];
        assert!(
            c.r.abs() < 1e-6 && c.g.abs() < 1e-6 && c.b.abs() < 1e-6,
            "refractive {refractive}: {c:?}"
        );
        // Huge scattering instead: a white, finite reflector.
        let frame = render(&blue_cube_with(&uniform(0.0, 1e6, ior), refractive, 8));
        assert_finite(&frame);
        let c = frame.linear[(16 * 32 + 16) as usize];
        assert!(c.g > 0.2, "refractive {refractive}: {c:?}");
    }
}

#[test]
fn refractive_mode_without_refraction_equals_spectral_mode() {
    let tint = by_name("blue-tint").unwrap();
    // Nothing bends (index 1 everywhere, as the air outside): the scene is the spectral mode's, with its sampling.
    let refractive_scene = blue_cube_with(&tint, true, 16);
    assert!(matches!(refractive_scene.mode, ModeTables::Spectral(_)));
    let straight = render(&blue_cube_sampled(&tint, false, 16, KmSampling::default()));
    assert_eq!(straight.linear, render(&refractive_scene).linear);
    // The refractive march itself agrees with the spectral mode's point samples where nothing bends.
    let point = render(&blue_cube_sampled(&tint, false, 16, KmSampling::Point));
    let d = diff_images(&point.srgb8, &straight.srgb8).unwrap();
    assert!(d.mean < 1.0, "{d:?}");
    // A uniform glass bends rays at the volume's faces: the refractive march.
    let glass = blue_cube_with(&uniform(0.01, 0.0, 1.5), true, 16);
    assert!(matches!(glass.mode, ModeTables::Refractive(_)));
}

#[test]
fn zero_gradients_with_shading_and_refraction_stay_finite() {
    // A constant volume has a zero gradient everywhere: no interface to refract at, nothing to shade.
    let n = 24;
    let volume = Arc::new(
        Volume::new(
            [n; 3],
            [1.0; 3],
            VoxelData::U8(vec![128; (n * n * n) as usize]),
            (0.0, 1.0),
        )
        .unwrap(),
    );
    let camera = Camera::orbit(
        30.0,
        20.0,
        60.0,
        glam::Vec3::ZERO,
        Projection::Perspective { fov_y_deg: 40.0 },
    )
    .unwrap();
    let grid = Arc::new(WavelengthGrid::visible(8).unwrap());
    let glass = by_name("bk7").unwrap();
    let tint = by_name("blue-tint").unwrap();
    for material in [&glass, &tint] {
        let map = MaterialMap::from_materials(&grid, &[(0.0, material)]).unwrap();
        let refractive = |shading: bool| {
            let mut b = SceneBuilder::new(volume.clone(), camera, 24, 24);
            if !shading {
                b.shading = None;
            }
            b.build(&Classification::Refractive {
                map: map.clone(),
                grid: grid.clone(),
            })
            .unwrap()
        };
        let (shaded, unshaded) = (render(&refractive(true)), render(&refractive(false)));
        assert_finite(&shaded);
        assert!(diff_images(&shaded.srgb8, &unshaded.srgb8).unwrap().max < 0.5);
        if material.name == "blue-tint" {
            // Without refraction the refractive mode is the point-sampled spectral mode.
            let mut spectral = SceneBuilder::new(volume.clone(), camera, 24, 24);
            spectral.shading = None;
            spectral.km_sampling = KmSampling::Point;
            let spectral = spectral
                .build(&Classification::Spectral {
                    map: map.clone(),
                    grid: grid.clone(),
                })
                .unwrap();
            assert!(diff_images(&shaded.srgb8, &render(&spectral).srgb8).unwrap().max < 0.5);
        }
    }
}

#[test]
fn every_mode_is_finite_on_every_fixture_at_coarse_and_fine_steps() {
    for fixture in Fixture::ALL {
        for mode in [RenderMode::Rgba, RenderMode::Spectral, RenderMode::SpectralRefractive] {
            for step in [0.1, 3.0] {
                assert_finite(&render(&fixture.scene(mode, 24, 16, step, 4).unwrap()));
            }
        }
    }
}

#[test]
fn thirty_one_bands_match_the_1nm_grid() {
    let fixture = Fixture::BlueCube;
    let frame = |grid: WavelengthGrid| {
        let mut b = fixture.builder(32, 32);
        b.background = Arc::new(fixture.background());
        let map = fixture.material_map(&b.volume, &grid, false);
        render(
            &b.build(&Classification::Spectral {
                map,
                grid: Arc::new(grid),
            })
            .unwrap(),
        )
    };
    let d = diff_images(
        &frame(WavelengthGrid::paper()).srgb8,
        &frame(WavelengthGrid::fine()).srgb8,
    )
    .unwrap();
    println!("31 bands vs 1 nm: {d:?}");
    assert!(d.mean < 0.5 && d.max < 2.0, "{d:?}");
}

/// The head phantom with a BK7 skull: refraction with weak dispersion, seen slightly from the side.
fn bk7_head(tolerance: f32, shift_voxels: f32) -> Scene {
    let fixture = Fixture::Head;
    let mut b = fixture.builder(64, 64);
    b.dispersion_tolerance = tolerance;
    let size = b.volume.extent().max_element();
    let camera = Camera::orbit(
        0.3,
        0.2,
        2.6 * size,
        Vec3::ZERO,
        Projection::Perspective { fov_y_deg: 30.0 },
    )
    .unwrap();
    let shift = camera.right() * (shift_voxels * b.volume.min_spacing());
    b.camera = Camera::look_at(
        camera.eye() + shift,
        camera.target() + shift,
        camera.up(),
        camera.projection(),
    )
    .unwrap();
    let grid = Arc::new(WavelengthGrid::visible(31).unwrap());
    let d = |v: f64| b.volume.to_data_units(v);
    let (air, soft, bk7) = (
        by_name("air").unwrap(),
        by_name("soft-tissue").unwrap(),
        by_name("bk7").unwrap(),
    );
    let points = [(d(0.0), &air), (d(0.1), &air), (d(0.2), &soft), (d(0.9), &bk7)];
    let map = MaterialMap::from_materials(&grid, &points).unwrap();
    b.build(&Classification::Refractive { map, grid }).unwrap()
}

/// The dispersion tolerance is a speed/accuracy lever: packets of bands that share samples within half a voxel
/// stay close to the exact model (every dispersed band sampled on its own path), closer than the exact model is to
/// itself when the camera moves by a tenth of a voxel (refracting images are that sensitive, docs/numerics.md);
/// every tolerance stays finite.
#[test]
fn dispersion_tolerance_trades_fringe_accuracy_gradually() {
    let exact = render(&bk7_head(0.0, 0.0));
    let floor = diff_images(&exact.srgb8, &render(&bk7_head(0.0, 0.1)).srgb8).unwrap();
    let half = diff_images(&exact.srgb8, &render(&bk7_head(0.5, 0.0)).srgb8).unwrap();
    eprintln!("exact model, camera moved 0.1 voxel: {floor:?}; tolerance 0.5 voxel: {half:?}");
    assert!(
        half.max > 0.0,
        "the packets must sample dispersed bands somewhere else than the exact model"
    );
    assert!(half.mean <= TOLERANCE.mean, "{half:?}");
    assert!(
        half.mean <= floor.mean && half.p99 <= floor.p99,
        "{half:?} against the floor {floor:?}"
    );
    let widest = render(&bk7_head(MAX_DISPERSION_TOLERANCE, 0.0));
    assert_finite(&widest);
}

#[test]
fn the_dispersion_tolerance_is_validated() {
    for bad in [-0.1f32, f32::NAN, f32::INFINITY, 1000.0] {
        let fixture = Fixture::GlassSphere;
        let mut b = fixture.builder(16, 16);
        b.dispersion_tolerance = bad;
        let c = fixture.classification(RenderMode::SpectralRefractive, &b.volume, 8);
        assert!(b.build(&c).is_err(), "tolerance {bad} must be refused");
    }
}

/// The CPU renderer's way of serving on-the-fly central differences (packed per-voxel differences, one fetch of
/// eight texels) renders what computing them from 32 texels renders, in the RGBA and spectral modes and every
/// style, shadows included, on every fixture (material touching the faces too): any difference is the lanes'
/// rounding, which may flip a pixel's 8-bit code. (The refractive mode keeps computing them: a path that bends and
/// reflects many times amplifies the last bit of a normal, up to other pixels of the glass sphere.)
#[test]
fn packed_central_differences_render_as_computed_on_the_fly() {
    use spectravol_shared::render::scene::Gradients;
    use spectravol_shared::render::surface::RenderStyle;
    use spectravol_shared::volume::gradient::{GradientOperator, GradientVolume};
    let mut worst = 0.0f64;
    for fixture in Fixture::ALL {
        for mode in [RenderMode::Rgba, RenderMode::Spectral] {
            for style in [RenderStyle::Volume, RenderStyle::Isosurface, RenderStyle::Mixed] {
                let render_with = |packed: bool| {
                    let mut b = fixture.styled_builder(40, 40, style, style.has_surfaces());
                    b.gradients = if packed {
                        Gradients::CentralPacked(Arc::new(GradientVolume::central_differences(&b.volume)))
                    } else {
                        Gradients::OnTheFly(GradientOperator::CentralDifference)
                    };
                    let c = fixture.classification(mode, &b.volume, 8);
                    let frame = render(&b.build(&c).unwrap());
                    assert_finite(&frame);
                    frame.srgb8
                };
                let d = diff_images(&render_with(false), &render_with(true)).unwrap();
                let case = format!("{} {mode:?} {style:?}", fixture.name());
                println!("{case}: CIEDE2000 mean {:.4} p99 {:.4} max {:.4}", d.mean, d.p99, d.max);
                // Rounding: at most a pixel's 8-bit code flipping here and there.
                assert!(d.mean <= 0.01 && d.p99 <= 0.1 && d.max <= 1.0, "{case}: {d:?}");
                worst = worst.max(d.max);
            }
        }
    }
    println!("worst CIEDE2000: {worst:.4}");
}
