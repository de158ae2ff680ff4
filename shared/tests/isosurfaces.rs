//! Isosurfaces, the mixed style and shadows against closed forms: two parallel planes seen face-on, the front one
//! semi-transparent, lit by the headlight, where each pixel has an exact value in RGBA and in the KM modes, with
//! and without the front plane's shadow on the back one; surfaces that do not move with the step; and the
//! identities between styles (a clear volume in `mixed` is the `isosurface` style; a fully transparent surface in
//! `mixed` is the volume style).

use std::sync::Arc;

use glam::Vec3;
use spectravol_shared::camera::{Camera, Projection};
use spectravol_shared::color::Rgb;
use spectravol_shared::material::map::MaterialMap;
use spectravol_shared::material::{IndexOfRefraction, Material, SpectralCurve};
use spectravol_shared::metric::diff_images;
use spectravol_shared::optics::km::{KmComposition, Layer, Stack};
use spectravol_shared::render::background::BackgroundImage;
use spectravol_shared::render::fixtures::Fixture;
use spectravol_shared::render::shading::{LightDirection, Shading};
use spectravol_shared::render::surface::{Isosurface, RenderStyle};
use spectravol_shared::render::{render, render_pixel, Classification, RenderMode, SceneBuilder};
use spectravol_shared::spectrum::WavelengthGrid;
use spectravol_shared::transfer::{RgbaTransferFunction, TransferPoint};
use spectravol_shared::volume::{Volume, VoxelData};

/// 16^3 voxels of 1 mm: 0 for z < 6, 128 for 6 <= z < 11, 255 beyond. Along z the field rises through 64 between
/// the voxel centres 5 and 6 and through 192 between 10 and 11: two planes facing the camera.
fn two_planes() -> Arc<Volume> {
    let n = 16u32;
    let mut v = Vec::new();
    for z in 0..n {
        for _ in 0..n * n {
            v.push(match z {
                0..=5 => 0u8,
                6..=10 => 128,
                _ => 255,
            });
        }
    }
    Arc::new(Volume::new([n; 3], [1.0; 3], VoxelData::U8(v), (0.0, 255.0)).unwrap())
}

/// Looking along +z, orthographic, at the centre of the x-y section.
fn along_z() -> Camera {
    Camera::look_at(
        Vec3::new(0.0, 0.0, -100.0),
        Vec3::ZERO,
        Vec3::Y,
        Projection::Orthographic { height: 1.0 },
    )
    .unwrap()
}

const FRONT: [f64; 3] = [0.9, 0.2, 0.1];
const BACK: [f64; 3] = [0.2, 0.5, 0.9];
const FRONT_OPACITY: f32 = 0.4;

fn planes_builder(shadows: bool) -> SceneBuilder {
    let mut b = SceneBuilder::new(two_planes(), along_z(), 3, 3);
    b.background = Arc::new(BackgroundImage::solid(Rgb::BLACK));
    b.style = RenderStyle::Isosurface;
    b.isosurfaces = vec![
        Isosurface::coloured(64.0, FRONT, FRONT_OPACITY),
        Isosurface::coloured(192.0, BACK, 1.0),
    ];
    b.shading = Some(Shading {
        shadows,
        ..Shading::default()
    });
    b
}

fn clear_tf() -> RgbaTransferFunction {
    RgbaTransferFunction::new(vec![
        TransferPoint {
            value: 0.0,
            rgb: Rgb::BLACK,
            alpha: 0.0,
        },
        TransferPoint {
            value: 255.0,
            rgb: Rgb::BLACK,
            alpha: 0.0,
        },
    ])
    .unwrap()
}

#[test]
fn two_planes_match_the_closed_form_in_rgba_with_and_without_shadows() {
    let s = Shading::default();
    // Face-on under the headlight: n . l = n . h = 1, so f = ambient + S diffuse and spec = S specular.
    let lit = |c: f64, shadow: f64| (s.ambient as f64 + shadow * s.diffuse as f64) * c + shadow * s.specular as f64;
    for shadows in [false, true] {
        let scene = planes_builder(shadows)
            .build(&Classification::Rgba(clear_tf()))
            .unwrap();
        let got = render_pixel(&scene, 1, 1);
        let a1 = FRONT_OPACITY as f64;
        // The back plane is lit through the front one when shadows are on.
        let s_back = if shadows { 1.0 - a1 } else { 1.0 };
        let expect = |ch: usize| a1 * lit(FRONT[ch], 1.0) + (1.0 - a1) * lit(BACK[ch], s_back);
        for (ch, v) in [got.r, got.g, got.b].into_iter().enumerate() {
            assert!(
                (v - expect(ch)).abs() < 1e-4,
                "shadows {shadows}, channel {ch}: {v} vs {}",
                expect(ch)
            );
        }
    }
}

/// A clear, non-dispersive glass of index `n` (K = S = 0).
fn clear_glass(n: f64) -> Material {
    Material {
        name: "clear-glass".into(),
        source: "test".into(),
        k: SpectralCurve::Constant(0.0),
        s: SpectralCurve::Constant(0.0),
        ior: IndexOfRefraction::Constant(n),
    }
}

/// The KM modes: the spectral mode in air, and the refractive mode with clear glass (n = 1.5) from the front plane
/// on, crossed face-on, so that the paths stay straight and the same closed form holds along them.
#[test]
fn two_planes_match_the_closed_form_in_the_km_modes() {
    let grid = Arc::new(WavelengthGrid::visible(8).unwrap());
    let air = spectravol_shared::material::by_name("air").unwrap();
    let map = MaterialMap::from_materials(&grid, &[(0.0, &air)]).unwrap();
    let glass = MaterialMap::from_materials(&grid, &[(0.0, &air), (32.0, &air), (48.0, &clear_glass(1.5))]).unwrap();
    let classifications = [
        Classification::Spectral {
            map,
            grid: grid.clone(),
        },
        Classification::Refractive {
            map: glass,
            grid: grid.clone(),
        },
    ];
    let s = Shading::default();
    for (classification, shadows) in classifications.iter().flat_map(|c| [(c, false), (c, true)]) {
        let scene = planes_builder(shadows).build(classification).unwrap();
        let refractive = matches!(classification, Classification::Refractive { .. });
        assert_eq!(scene.is_refractive(), refractive, "glass keeps the refractive march");
        let tables = scene.spectral_tables().unwrap();
        let (r_front, r_back) = (&scene.surfaces.reflectance[0], &scene.surfaces.reflectance[1]);
        let a1 = FRONT_OPACITY as f64;
        let lit = |r: f64, opacity: f64, shadow: f64| {
            ((s.ambient as f64 + shadow * s.diffuse as f64) * r + shadow * s.specular as f64 * opacity).min(opacity)
        };
        let reflectance: Vec<f64> = (0..grid.len())
            .map(|b| {
                let front = Layer {
                    r: lit(a1 * r_front[b] as f64, a1, 1.0),
                    t: 1.0 - a1,
                };
                let shadow = if shadows { 1.0 - a1 } else { 1.0 };
                let back = Layer {
                    r: lit(r_back[b] as f64, 1.0, shadow),
                    t: 0.0,
                };
                Stack::of(front)
                    .then(Stack::of(back), KmComposition::Exact)
                    .over_background(0.0, KmComposition::Exact)
            })
            .collect();
        let expect = tables.to_rgb(reflectance.iter().map(|&r| r as f32));
        let got = render_pixel(&scene, 1, 1);
        for (g, e) in [(got.r, expect.r), (got.g, expect.g), (got.b, expect.b)] {
            assert!(
                (g - e).abs() < 1e-4,
                "refractive {refractive}, shadows {shadows}: {got:?} vs {expect:?}"
            );
        }
    }
}

#[test]
fn surfaces_do_not_move_with_the_step() {
    for mode in [RenderMode::Rgba, RenderMode::Spectral] {
        let render_at = |step: f32| {
            let mut b = Fixture::Head.styled_builder(48, 40, RenderStyle::Isosurface, false);
            b.step = step;
            let c = Fixture::Head.classification(mode, &b.volume, 8);
            render(&b.build(&c).unwrap())
        };
        let fine = render_at(0.25);
        for step in [0.5, 1.0] {
            let d = diff_images(&render_at(step).srgb8, &fine.srgb8).unwrap();
            // The refined crossings agree to a fraction of a grey level; what differs is the rare thin feature one
            // step size resolves and the other misses.
            assert!(d.mean < 0.3, "{mode:?} step {step}: {d:?}");
        }
    }
}

#[test]
fn a_clear_volume_in_mixed_is_the_isosurface_style() {
    for shadows in [false, true] {
        let iso = planes_builder(shadows)
            .build(&Classification::Rgba(clear_tf()))
            .unwrap();
        let mut b = planes_builder(shadows);
        b.style = RenderStyle::Mixed;
        let mixed = b.build(&Classification::Rgba(clear_tf())).unwrap();
        assert_eq!(render(&iso).linear, render(&mixed).linear);
    }
    for fixture in [Fixture::Head, Fixture::BlueCube] {
        for mode in [RenderMode::Rgba, RenderMode::Spectral] {
            let b = fixture.styled_builder(32, 24, RenderStyle::Isosurface, true);
            let c = fixture.classification(mode, &b.volume, 8);
            let frame = render(&b.build(&c).unwrap());
            assert!(frame.linear.iter().all(|c| c.is_finite()), "{fixture:?} {mode:?}");
        }
    }
}

#[test]
fn a_transparent_surface_in_mixed_leaves_the_volume_style() {
    for mode in [RenderMode::Rgba, RenderMode::Spectral] {
        let fixture = Fixture::Head;
        let volume_style = fixture.styled_builder(48, 40, RenderStyle::Volume, false);
        let c = fixture.classification(mode, &volume_style.volume, 8);
        let reference = render(&volume_style.clone().build(&c).unwrap());
        let mut b = fixture.styled_builder(48, 40, RenderStyle::Mixed, false);
        for iso in &mut b.isosurfaces {
            iso.opacity = 0.0;
        }
        let mixed = render(&b.build(&c).unwrap());
        // The volume is cut at each crossing into two pieces of their true lengths: the same light, up to how a
        // piece is integrated. RGBA pieces are pre-integrated like whole segments; KM pieces are PIECE_SUBLAYERS
        // sub-layers between their end values, close to the pre-integrated segment but not the same (one layer of
        // the midpoint value instead gave mean 2.7, p99 20 on this head, whose skin crossing lies on the thin
        // shells of material in its edges).
        let d = diff_images(&mixed.srgb8, &reference.srgb8).unwrap();
        let (mean, p99) = if mode == RenderMode::Rgba {
            (0.5, 3.0)
        } else {
            (1.0, 8.0)
        };
        assert!(d.mean < mean && d.p99 < p99, "{mode:?}: {d:?}");
    }
}

#[test]
fn shadows_darken_only_what_the_light_cannot_reach() {
    // Light from the side (+x in view space): the back plane is lit through the front plane's edge-on section, so
    // face-on pixels see the same shadow factor as under the headlight.
    let c = Classification::Rgba(clear_tf());
    let mut lit = planes_builder(false);
    let mut shadowed = planes_builder(true);
    for b in [&mut lit, &mut shadowed] {
        if let Some(sh) = &mut b.shading {
            sh.light = LightDirection::View(Vec3::new(0.3, 0.0, 1.0));
        }
    }
    let (lit, shadowed) = (lit.build(&c).unwrap(), shadowed.build(&c).unwrap());
    let (a, b) = (render_pixel(&lit, 1, 1), render_pixel(&shadowed, 1, 1));
    // Only the back plane's direct light changes: by (1 - S) (1 - a1) (diffuse cos + spec) in each channel.
    assert!(b.r < a.r && b.g < a.g && b.b < a.b, "{a:?} {b:?}");
    // No light from behind the camera's side: a light behind the planes shadows the front plane by the back one
    // (opaque): only ambient remains on it.
    let mut behind = planes_builder(true);
    if let Some(sh) = &mut behind.shading {
        sh.light = LightDirection::View(Vec3::new(0.0, 0.0, -1.0));
        sh.specular = 0.0;
    }
    let scene = behind.build(&c).unwrap();
    let got = render_pixel(&scene, 1, 1);
    let s = Shading::default();
    let a1 = FRONT_OPACITY as f64;
    // Front plane: lit from behind through nothing but the back plane (opaque): shadowed; the back plane's face is
    // lit directly (it faces the light on its far side; two-sided lighting).
    let front = a1 * s.ambient as f64 * FRONT[0];
    assert!(got.r >= front - 1e-4, "{got:?}");
    assert!(
        got.r < a1 * (s.ambient + s.diffuse) as f64 * FRONT[0] + (1.0 - a1),
        "{got:?}"
    );
}

#[test]
fn bad_isosurfaces_and_lighting_are_refused_by_name() {
    let c = Classification::Rgba(clear_tf());
    let mut b = planes_builder(false);
    b.isosurfaces.clear();
    assert!(b.build(&c).unwrap_err().to_string().contains("isosurfaces"));
    let mut b = planes_builder(false);
    b.isosurfaces[0].opacity = f32::NAN;
    assert!(b
        .build(&c)
        .unwrap_err()
        .to_string()
        .contains("isosurfaces: [0].opacity"));
    let mut b = planes_builder(false);
    b.isosurfaces = (0..5)
        .map(|i| Isosurface::coloured(i as f64 * 10.0, FRONT, 1.0))
        .collect();
    assert!(b.build(&c).unwrap_err().to_string().contains("at most 4"));
    let mut b = planes_builder(false);
    b.isosurfaces[1].value = f64::INFINITY;
    assert!(b.build(&c).unwrap_err().to_string().contains("[1].value"));
    let mut b = planes_builder(true);
    b.style = RenderStyle::Volume;
    assert!(b.build(&c).unwrap_err().to_string().contains("shadows"));
    let mut b = planes_builder(false);
    if let Some(sh) = &mut b.shading {
        sh.shininess = -1.0;
    }
    assert!(b.build(&c).unwrap_err().to_string().contains("shininess"));
}

#[test]
fn extreme_lighting_never_gives_nan() {
    for (shininess, dir) in [
        (0.0, Vec3::new(0.0, 0.0, 1.0)),
        (1000.0, Vec3::new(1.0, 0.0, 0.0)),
        (1.0, Vec3::new(0.0, 1e-6, -1.0)),
    ] {
        for style in [RenderStyle::Isosurface, RenderStyle::Mixed] {
            let mut b = Fixture::Head.styled_builder(24, 16, style, true);
            if let Some(sh) = &mut b.shading {
                sh.shininess = shininess;
                sh.light = LightDirection::World(dir);
                sh.ambient = 0.0;
                sh.diffuse = 1.0;
                sh.specular = 1.0;
            }
            for mode in [RenderMode::Rgba, RenderMode::Spectral] {
                let c = Fixture::Head.classification(mode, &b.volume, 4);
                let frame = render(&b.clone().build(&c).unwrap());
                assert!(
                    frame.linear.iter().all(|c| c.is_finite()),
                    "{style:?} {mode:?} {shininess}"
                );
            }
        }
    }
}

/// 64 x 8 x 48 voxels of 1 mm: air for z < 12, clear glass (n = 1.5, from value 64 on) beyond, and for z >= 30 on
/// the x < 32 side (x < 0 mm) a denser part whose face at z = 6 mm (world) carries an opaque isosurface (value 192); the
/// interface with air lies at z = -12 mm.
fn slab_before_a_step() -> Arc<Volume> {
    let (nx, ny, nz) = (64u32, 8u32, 48u32);
    let mut v = Vec::new();
    for z in 0..nz {
        for _ in 0..ny {
            for x in 0..nx {
                v.push(match (z, x) {
                    (0..=11, _) => 0u8,
                    (30.., 0..=31) => 255,
                    _ => 128,
                });
            }
        }
    }
    Arc::new(Volume::new([nx, ny, nz], [1.0; 3], VoxelData::U8(v), (0.0, 255.0)).unwrap())
}

/// A surface seen through glass is where Snell's law puts it: looking 40 degrees off the slab's normal, each pixel
/// of a row shows the isosurface exactly when its ray, refracted at the air-glass interface (sin t' = sin t / n),
/// meets the surface's plane on the surface's side of its edge. The straight rays the other styles follow would put
/// the edge about 5 mm (20 pixels) away.
#[test]
fn a_surface_seen_through_glass_is_where_snell_puts_it() {
    let grid = Arc::new(WavelengthGrid::visible(4).unwrap());
    let air = spectravol_shared::material::by_name("air").unwrap();
    let map = MaterialMap::from_materials(&grid, &[(0.0, &air), (63.0, &air), (64.0, &clear_glass(1.5))]).unwrap();
    let theta = 40f32.to_radians();
    let d = Vec3::new(theta.sin(), 0.0, theta.cos());
    // The edge ray's line in air passes z = 0 at x = 1.5 mm (traced back from the edge by hand).
    let target = Vec3::new(1.5, 0.0, 0.0);
    // Pixels of 0.25 mm: 16 mm across the row.
    let camera = Camera::look_at(
        target - d * 100.0,
        target,
        Vec3::Y,
        Projection::Orthographic { height: 0.25 },
    )
    .unwrap();
    let width = 64;
    let mut b = SceneBuilder::new(slab_before_a_step(), camera, width, 1);
    b.background = Arc::new(BackgroundImage::solid(Rgb::BLACK));
    b.style = RenderStyle::Isosurface;
    b.isosurfaces = vec![Isosurface::coloured(192.0, [1.0, 1.0, 1.0], 1.0)];
    b.step = 0.25;
    let scene = b
        .build(&Classification::Refractive {
            map,
            grid: grid.clone(),
        })
        .unwrap();
    assert!(scene.is_refractive());
    // Interface and surface planes: where the trilinear field crosses 63.5 (the glass) and 192 (the surface).
    let (z_glass, z_surface) = (-12.5 + 63.5 / 128.0, 5.5 + 64.0 / 127.0);
    let (edge, n) = (0.0f32, 1.5f32);
    let sin_t = theta.sin() / n;
    let inside = Vec3::new(sin_t, 0.0, (1.0 - sin_t * sin_t).sqrt());
    let (mut refracted_wrong, mut straight_wrong, mut checked) = (0, 0, 0);
    for x in 0..width {
        let ray = camera.ray(x as f32, 0.0, width, 1);
        let at = |z: f32, o: Vec3, dir: Vec3| o + dir * ((z - o.z) / dir.z);
        let entry = at(-24.0, ray.origin, ray.dir);
        let on_glass = at(z_glass, ray.origin, ray.dir);
        let bent = at(z_surface, on_glass, inside).x;
        let straight = at(z_surface, ray.origin, ray.dir).x;
        // Only rays entering by the face before the slab, and not within a millimetre of the edge (the trilinear
        // corner rounds it, and the bend happens at the first sample past the interface).
        if entry.x.abs() > 31.0 || (bent - edge).abs() < 1.0 {
            continue;
        }
        checked += 1;
        let c = render_pixel(&scene, x, 0);
        let bright = c.r + c.g + c.b > 0.3;
        refracted_wrong += (bright != (bent < edge)) as u32;
        straight_wrong += (bright != (straight < edge)) as u32;
    }
    assert!(checked > 50, "{checked} pixels checked");
    assert_eq!(
        refracted_wrong, 0,
        "{refracted_wrong} of {checked} pixels disagree with Snell's law"
    );
    assert!(
        straight_wrong >= 15,
        "straight rays would disagree in {straight_wrong} pixels only"
    );
}

/// Mixed with fully transparent surfaces is the volume style in the refractive mode too (pieces of their true
/// length along the same bent paths), and the surface styles stay finite with dispersion, total internal
/// reflection and shadows.
#[test]
fn refractive_surfaces_leave_the_volume_alone_when_transparent() {
    // SF11 and BK7 (the blue glass): both refract and disperse.
    for fixture in [Fixture::GlassSphere, Fixture::BlueCube] {
        let mode = RenderMode::SpectralRefractive;
        let volume_style = fixture.styled_builder(40, 32, RenderStyle::Volume, false);
        let c = fixture.classification(mode, &volume_style.volume, 8);
        let reference_scene = volume_style.clone().build(&c).unwrap();
        assert!(reference_scene.is_refractive(), "{fixture:?} bends light");
        let reference = render(&reference_scene);
        let mut b = fixture.styled_builder(40, 32, RenderStyle::Mixed, false);
        for iso in &mut b.isosurfaces {
            iso.opacity = 0.0;
        }
        let mixed = render(&b.build(&c).unwrap());
        let d = diff_images(&mixed.srgb8, &reference.srgb8).unwrap();
        assert!(d.mean < 1.0 && d.p99 < 8.0, "{fixture:?}: {d:?}");
        for style in [RenderStyle::Isosurface, RenderStyle::Mixed] {
            let b = fixture.styled_builder(32, 24, style, true);
            let frame = render(&b.build(&c).unwrap());
            assert!(frame.linear.iter().all(|c| c.is_finite()), "{fixture:?} {style:?}");
        }
    }
}
