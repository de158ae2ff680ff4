//! Closed forms the renderers must reproduce: the exact two-sided Kubelka-Munk composition of different materials
//! (against the paper's eq. (1)), images that do not depend on the step where material touches the volume's faces,
//! and the faces of a refracting volume acting as interfaces with the air outside (lateral shift through a slab,
//! total internal reflection at the exit face).

use std::sync::Arc;

use glam::Vec3;
use spectravol_shared::camera::{Camera, Projection, Ray};
use spectravol_shared::color::lab::{ciede2000, Lab};
use spectravol_shared::color::Rgb;
use spectravol_shared::material::map::MaterialMap;
use spectravol_shared::material::{by_name, IndexOfRefraction, Material, SpectralCurve};
use spectravol_shared::metric::diff_images;
use spectravol_shared::optics::km::{self, KmComposition, Stack};
use spectravol_shared::render::background::BackgroundImage;
use spectravol_shared::render::refractive::path_ends;
use spectravol_shared::render::{render, render_pixel, Classification, KmSampling, Scene, SceneBuilder};
use spectravol_shared::spectrum::WavelengthGrid;
use spectravol_shared::transfer::{RgbaTransferFunction, TransferPoint};
use spectravol_shared::volume::{Volume, VoxelData};

fn material(name: &str, k: SpectralCurve, s: SpectralCurve, ior: f64) -> Material {
    Material {
        name: name.into(),
        source: "test".into(),
        k,
        s,
        ior: IndexOfRefraction::Constant(ior),
    }
}

/// A coloured absorber (K rising towards the red: a blue filter) and a weak white scatterer.
fn absorber() -> Material {
    let k = SpectralCurve::Points {
        nm: vec![400.0, 550.0, 700.0],
        values: vec![0.01, 0.04, 0.12],
    };
    material("test-absorber", k, SpectralCurve::Constant(0.0), 1.0)
}

fn scatterer() -> Material {
    material(
        "test-scatterer",
        SpectralCurve::Constant(0.001),
        SpectralCurve::Constant(0.05),
        1.0,
    )
}

fn volume(dims: [u32; 3], value: impl Fn(u32, u32, u32) -> u8) -> Arc<Volume> {
    let mut v = Vec::with_capacity((dims[0] * dims[1] * dims[2]) as usize);
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            for x in 0..dims[0] {
                v.push(value(x, y, z));
            }
        }
    }
    Arc::new(Volume::new(dims, [1.0; 3], VoxelData::U8(v), (0.0, 1.0)).unwrap())
}

/// Looking along +z, orthographic, at the centre of the volume's x-y section.
fn along_z() -> Camera {
    Camera::look_at(
        Vec3::new(0.0, 0.0, -100.0),
        Vec3::ZERO,
        Vec3::Y,
        Projection::Orthographic { height: 1.0 },
    )
    .unwrap()
}

fn lab_distance(a: Rgb, b: Rgb) -> f64 {
    ciede2000(Lab::from_linear_rgb(a), Lab::from_linear_rgb(b))
}

/// 20 mm of a coloured absorber in front of 20 mm of a weak scatterer over white (the voxels switch material at
/// z = 20, and the map switches at the value 0.75, which trilinear interpolation reaches 2/3 of a voxel past the
/// centre of voxel 19, so the absorber is 20 + 1/6 mm thick).
#[test]
fn absorber_in_front_of_a_scatterer_matches_the_closed_form() {
    let vol = volume([4, 4, 40], |_, _, z| if z < 20 { 64 } else { 255 });
    let grid = Arc::new(WavelengthGrid::paper());
    let (a, s) = (absorber(), scatterer());
    let map = MaterialMap::from_materials(&grid, &[(0.0, &a), (0.74, &a), (0.76, &s), (1.0, &s)]).unwrap();
    let bands = grid.len();
    let (mut ka, mut sa, mut ks, mut ss, mut n) = (
        vec![0.0; bands],
        vec![0.0; bands],
        vec![0.0; bands],
        vec![0.0; bands],
        vec![0.0; bands],
    );
    map.eval_into_f64(0.25, &mut ka, &mut sa, &mut n).unwrap();
    map.eval_into_f64(1.0, &mut ks, &mut ss, &mut n).unwrap();
    let v_a = 64.0 / 255.0;
    let d_a = 19.5 + (0.75 - v_a) / (1.0 - v_a);
    let d_s = 40.0 - d_a;
    let scene_with = |sampling: KmSampling, composition: KmComposition, step: f32| -> Scene {
        let mut b = SceneBuilder::new(vol.clone(), along_z(), 4, 4);
        b.shading = None;
        b.step = step;
        b.km_sampling = sampling;
        b.km_composition = composition;
        b.background = Arc::new(BackgroundImage::solid(Rgb::WHITE));
        b.build(&Classification::Spectral {
            map: map.clone(),
            grid: grid.clone(),
        })
        .unwrap()
    };
    let reference = scene_with(KmSampling::Preintegrated, KmComposition::Exact, 0.5);
    let tables = reference.spectral_tables().unwrap();
    let closed = tables.to_rgb((0..bands).map(|b| {
        let stack =
            Stack::of(km::layer(ka[b], sa[b], d_a)).then(Stack::of(km::layer(ks[b], ss[b], d_s)), KmComposition::Exact);
        stack.over_background(1.0, KmComposition::Exact) as f32
    }));
    // Pre-integrated segments at any step, point samples where the material boundary falls between them.
    for (sampling, steps) in [
        (KmSampling::Preintegrated, &[0.3f32, 0.5, 0.77, 1.0, 1.9][..]),
        (KmSampling::Point, &[0.5, 1.0][..]),
    ] {
        for &step in steps {
            let got = render_pixel(&scene_with(sampling, KmComposition::Exact, step), 2, 2);
            let e = lab_distance(got, closed);
            println!("{sampling:?} step {step}: CIEDE2000 {e:.3} to the closed form");
            assert!(e < 0.3, "{sampling:?} at step {step}: {got:?} vs {closed:?} ({e})");
        }
    }
    // The paper's eq. (1) is several units off on this asymmetric stack.
    let paper = render_pixel(&scene_with(KmSampling::Preintegrated, KmComposition::Paper, 0.5), 2, 2);
    let e = lab_distance(paper, closed);
    println!("paper's eq. (1): CIEDE2000 {e:.2} to the closed form");
    assert!(e > 3.0, "{paper:?} vs {closed:?} ({e})");
}

/// Material that fills the box up to its faces looks the same at every step, seen at an angle through several
/// faces, in every mode: the last segment of every ray has its true length.
#[test]
fn material_touching_the_faces_does_not_depend_on_the_step() {
    let vol = volume([12, 10, 14], |_, _, _| 128);
    let camera = Camera::orbit(
        37.0,
        24.0,
        45.0,
        Vec3::ZERO,
        Projection::Perspective { fov_y_deg: 35.0 },
    )
    .unwrap();
    let grid = Arc::new(WavelengthGrid::visible(16).unwrap());
    let red = by_name("cc-red").unwrap();
    let dye = Material {
        k: red.k.scaled(0.02),
        s: red.s.scaled(0.02),
        ..red
    };
    let map = MaterialMap::from_materials(&grid, &[(0.0, &dye)]).unwrap();
    let tf = RgbaTransferFunction::new(vec![TransferPoint {
        value: 0.5,
        rgb: Rgb::new(0.9, 0.3, 0.1),
        alpha: 0.04,
    }])
    .unwrap();
    let classifications = [
        ("rgba", Classification::Rgba(tf), KmSampling::Point),
        (
            "spectral point",
            Classification::Spectral {
                map: map.clone(),
                grid: grid.clone(),
            },
            KmSampling::Point,
        ),
        (
            "spectral pre-integrated",
            Classification::Spectral {
                map: map.clone(),
                grid: grid.clone(),
            },
            KmSampling::Preintegrated,
        ),
        (
            "refractive",
            Classification::Refractive {
                map,
                grid: grid.clone(),
            },
            KmSampling::Point,
        ),
    ];
    for (name, classification, sampling) in &classifications {
        let frame = |step: f32| {
            let mut b = SceneBuilder::new(vol.clone(), camera, 32, 32);
            b.step = step;
            b.km_sampling = *sampling;
            render(&b.build(classification).unwrap())
        };
        let base = frame(0.5);
        for step in [0.3, 0.77, 1.0, 1.7] {
            let d = diff_images(&frame(step).srgb8, &base.srgb8).unwrap();
            println!("{name}: step {step} vs 0.5: {d:?}");
            assert!(d.max < 0.6, "{name}: step {step} vs 0.5: {d:?}");
        }
    }
}

fn glass_box(ior: IndexOfRefraction, max_reflections: Option<u32>) -> Scene {
    let vol = volume([16, 16, 16], |_, _, _| 200);
    let grid = Arc::new(WavelengthGrid::visible(8).unwrap());
    let glass = Material {
        name: "test-glass".into(),
        source: "test".into(),
        k: SpectralCurve::Constant(0.0),
        s: SpectralCurve::Constant(0.0),
        ior,
    };
    let map = MaterialMap::from_materials(&grid, &[(0.0, &glass)]).unwrap();
    let mut b = SceneBuilder::new(vol, along_z(), 4, 4);
    if let Some(m) = max_reflections {
        b.max_reflections = m;
    }
    b.build(&Classification::Refractive { map, grid }).unwrap()
}

/// A ray that meets the front face z = -8 at `entry` at `angle_deg` from the normal, tilted towards +x.
fn ray_into_front_face(entry: Vec3, angle_deg: f32) -> (Ray, Vec3) {
    let (s, c) = angle_deg.to_radians().sin_cos();
    let dir = Vec3::new(s, 0.0, c);
    (
        Ray {
            origin: entry - dir * 40.0,
            dir,
        },
        dir,
    )
}

#[test]
fn a_glass_slab_shifts_a_ray_by_the_analytic_amount() {
    for n in [1.5f32, 1.2] {
        let scene = glass_box(IndexOfRefraction::Constant(n as f64), None);
        let (ray, dir) = ray_into_front_face(Vec3::new(-3.0, 0.0, -8.0), 30.0);
        let ends = path_ends(&scene, ray);
        assert_eq!(ends.len(), 8, "{ends:?}");
        let theta_t = (30f32.to_radians().sin() / n).asin();
        let want_x = -3.0 + 16.0 * theta_t.tan();
        for end in &ends {
            assert!(
                (end.position - Vec3::new(want_x, 0.0, 8.0)).length() < 1e-3,
                "n {n}: {end:?} vs x {want_x}"
            );
            // Out of the parallel back face the ray travels on as it came in, shifted sideways by
            // t sin(theta_i - theta_t) / cos(theta_t).
            assert!((end.dir - dir).length() < 1e-5, "{end:?}");
            assert_eq!(end.reflections, 0);
        }
        let shift = (want_x - (-3.0 + 16.0 * 30f32.to_radians().tan())) * 30f32.to_radians().cos();
        let analytic = 16.0 * (30f32.to_radians() - theta_t).sin() / theta_t.cos();
        assert!((shift.abs() - analytic).abs() < 1e-4, "{shift} vs {analytic}");
    }
}

#[test]
fn dispersive_glass_parts_the_bands_by_their_index() {
    let scene = glass_box(by_name("sf11").unwrap().ior, None);
    let (ray, dir) = ray_into_front_face(Vec3::new(-3.0, 0.0, -8.0), 45.0);
    let mut n = vec![0f32; 8];
    scene.spectral_tables().unwrap().ks.lookup_ior(200.0 / 255.0, &mut n);
    let mut ends = path_ends(&scene, ray);
    ends.sort_by_key(|e| e.band);
    assert_eq!(ends.len(), 8);
    for (end, &n_b) in ends.iter().zip(&n) {
        let theta_t = (45f32.to_radians().sin() / n_b).asin();
        let want = Vec3::new(-3.0 + 16.0 * theta_t.tan(), 0.0, 8.0);
        assert!(
            (end.position - want).length() < 1e-3,
            "band {}: {end:?} vs {want}",
            end.band
        );
        assert!((end.dir - dir).length() < 1e-5, "{end:?}");
    }
    // Blue bends more than red, so it leaves nearer the entry point.
    assert!(ends[0].position.x < ends[7].position.x - 0.05, "{ends:?}");
}

#[test]
fn total_internal_reflection_at_the_exit_face_beyond_the_critical_angle() {
    let entry = Vec3::new(0.0, 0.0, -8.0);
    let (ray, dir) = ray_into_front_face(entry, 80.0);
    // n = 1.5: inside, the ray meets the side face x = 8 at 49 degrees, beyond the critical 41.8: reflected, then
    // out of the back face at the entry angle, mirrored.
    let scene = glass_box(IndexOfRefraction::Constant(1.5), None);
    let theta_t = (80f32.to_radians().sin() / 1.5).asin();
    let side_z = -8.0 + 8.0 / theta_t.tan();
    let back_x = 8.0 - (8.0 - side_z) * theta_t.tan();
    for end in path_ends(&scene, ray) {
        assert_eq!(end.reflections, 1, "{end:?}");
        assert!(
            (end.position - Vec3::new(back_x, 0.0, 8.0)).length() < 1e-3,
            "{end:?} vs x {back_x}"
        );
        assert!((end.dir - Vec3::new(-dir.x, 0.0, dir.z)).length() < 1e-5, "{end:?}");
    }
    // n = 1.2: the side face is met at 34.9 degrees, below the critical 56.4: the ray refracts out of it.
    let scene = glass_box(IndexOfRefraction::Constant(1.2), None);
    let theta_t = (80f32.to_radians().sin() / 1.2).asin();
    let side_z = -8.0 + 8.0 / theta_t.tan();
    for end in path_ends(&scene, ray) {
        assert_eq!(end.reflections, 0, "{end:?}");
        assert!((end.position - Vec3::new(8.0, 0.0, side_z)).length() < 1e-3, "{end:?}");
        // Out of the face x = 8, at the angle from its normal (the x axis) that Snell's law gives.
        let out = (1.2 * (90f32.to_radians() - theta_t).sin()).asin();
        assert!(
            (end.dir - Vec3::new(out.cos(), 0.0, out.sin())).length() < 1e-4,
            "{end:?}"
        );
    }
    // Past the reflection cap the would-be reflection lets the ray leave straight on through the side face.
    let scene = glass_box(IndexOfRefraction::Constant(1.5), Some(0));
    let theta_t = (80f32.to_radians().sin() / 1.5).asin();
    let side_z = -8.0 + 8.0 / theta_t.tan();
    for end in path_ends(&scene, ray) {
        assert_eq!(end.reflections, 0, "{end:?}");
        assert!((end.position - Vec3::new(8.0, 0.0, side_z)).length() < 1e-3, "{end:?}");
        assert!(
            (end.dir - Vec3::new(theta_t.sin(), 0.0, theta_t.cos())).length() < 1e-5,
            "{end:?}"
        );
    }
}
