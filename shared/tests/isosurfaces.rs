//! Isosurfaces, the mixed style and shadows against closed forms: two parallel planes seen face-on, the front one
//! semi-transparent, lit by the headlight, where each pixel has an exact value in RGBA and in the KM modes, with
//! and without the front plane's shadow on the back one; surfaces that do not move with the step; and the
//! identities between styles (a clear volume in `mixed` is the `isosurface` style; a fully transparent surface in
//! `mixed` is the volume style).

use std::sync::Arc;

use glam::Vec3;
use spectravol_shared::camera::{Camera, Projection};
use spectravol_shared::color::Rgb;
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

#[test]
fn two_planes_match_the_closed_form_in_the_km_modes() {
    let grid = Arc::new(WavelengthGrid::visible(8).unwrap());
    let map = spectravol_shared::material::map::MaterialMap::from_materials(
        &grid,
        &[(0.0, &spectravol_shared::material::by_name("air").unwrap())],
    )
    .unwrap();
    let classification = Classification::Spectral {
        map,
        grid: grid.clone(),
    };
    let s = Shading::default();
    for shadows in [false, true] {
        let scene = planes_builder(shadows).build(&classification).unwrap();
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
            assert!((g - e).abs() < 1e-4, "shadows {shadows}: {got:?} vs {expect:?}");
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
