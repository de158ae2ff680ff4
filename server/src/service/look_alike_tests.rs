//! RGBA and spectral renders of one scene look alike when the spectral materials are derived from the RGBA
//! transfer function: the mean CIEDE2000 between the two frames, on the built-ins and on an uploaded CT, rendered
//! by the CPU reference renderer through the service's own job and scene path.

use std::sync::Arc;

use spectravol_shared::material::from_rgba::LayerOpacity;
use spectravol_shared::metric::{diff_images, ImageDiff};

use crate::config::Limits;
use crate::formats::raw::decode_raw;
use crate::service::builtins::builtin_datasets_sized;
use crate::service::datasets::{DatasetStore, Endian, NewDataset, SourceDtype};
use crate::service::derived::materials_with_opacity;
use crate::service::job::{fallback_transfer_function, Availability, RenderJob};
use crate::service::materials::OpticsLibrary;
use crate::service::request::{RenderMode, RenderRequest, TransferFunctionSpec};
use crate::service::scene::SceneFactory;

/// Mean CIEDE2000 allowed between an RGBA frame and the spectral frame of materials derived from its transfer
/// function, per dataset. Measured (64x64 frames, datasets at 48 voxels a side, 31 bands, CPU renderer), with the
/// default round-trip opacity (one-way in brackets):
///
/// | dataset         | mean        | p99          |
/// |-----------------|-------------|--------------|
/// | cube            | 2.43 (2.50) | 19.3 (11.0)  |
/// | refractive-cube | 3.27 (5.68) | 7.8 (12.0)   |
/// | head            | 3.78 (1.99) | 12.5 (6.6)   |
/// | convection      | 4.29 (4.19) | 7.9 (7.8)    |
/// | uploaded CT     | 2.14 (1.44) | 10.7 (6.8)   |
///
/// (The uploaded CT under its default `ct-skin` preset; under the opaque grey ramp it had before presets, 0.46.)
/// Opaque surfaces agree to half a unit; translucent regions come out darker
/// and a little less saturated in the spectral frame, because a scattering layer that hides `1 - alpha` of what lies
/// behind it reflects at most `1 - sqrt(1 - alpha)` (white, round trip), while RGBA's emission adds `alpha` times
/// the colour. The cube's p99 is its edges against the squares. The bound is the largest mean (4.3) with a margin.
pub const LOOK_ALIKE_MEAN: f64 = 5.0;

/// Voxel `v`'s centre in [-1/2, 1/2]^3 and its radius in the head-shaped ellipsoid of both synthetic scans (1 on its
/// surface).
fn head_radius(dims: [u32; 3], v: [u32; 3]) -> ([f32; 3], f32) {
    let p = [0, 1, 2].map(|a| (v[a] as f32 + 0.5) / dims[a] as f32 - 0.5);
    let r = ((p[0] / 0.42).powi(2) + (p[1] / 0.38).powi(2) + (p[2] / 0.45).powi(2)).sqrt();
    (p, r)
}

/// A 48x48x40 CT-like volume in Hounsfield units, uploaded as raw little-endian i16 with `units=HU`: air, a head
/// of fat-covered soft tissue with a skull and a contrast-filled vessel, and a little deterministic noise.
pub fn synthetic_ct() -> NewDataset {
    let dims = [48u32, 48, 40];
    let mut bytes = Vec::new();
    let mut seed = 12345u32;
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            for x in 0..dims[0] {
                let (p, r) = head_radius(dims, [x, y, z]);
                let mut hu = if r > 1.0 {
                    -1000.0
                } else if r > 0.93 {
                    -90.0
                } else if r > 0.8 {
                    1000.0
                } else {
                    35.0
                };
                if r < 0.8 && (p[0] - 0.1).powi(2) + (p[1] + 0.05).powi(2) < 0.004 {
                    hu = 300.0;
                }
                seed = seed.wrapping_mul(1_103_515_245).wrapping_add(12345);
                let noise = ((seed >> 16) % 41) as f32 - 20.0;
                bytes.extend_from_slice(&((hu + noise) as i16).to_le_bytes());
            }
        }
    }
    let count = u64::from(dims[0] * dims[1] * dims[2]);
    let (voxels, value_range) = decode_raw(bytes, SourceDtype::I16, Endian::Little, count).expect("decodes");
    NewDataset {
        name: "synthetic CT".into(),
        dims,
        spacing: [1.0, 1.0, 1.2],
        dtype: SourceDtype::I16,
        value_range,
        voxels,
        default_transfer_function: None,
        default_materials: None,
        default_background: None,
        default_camera: None,
        orientation: None,
        units: Some("HU".into()),
    }
}

/// RGBA frame against the spectral frame with materials derived (under `opacity`) from the same transfer
/// function; the store's dataset `id` with its default (or fallback) transfer function.
fn compare(store: &DatasetStore, id: &str, opacity: LayerOpacity) -> ImageDiff {
    let handle = store.get(id).expect("dataset");
    let meta = &handle.meta;
    let library = Arc::new(OpticsLibrary::default());
    let available = Availability { gpu: false, cpu: true };
    let tf: TransferFunctionSpec = meta
        .default_transfer_function
        .clone()
        .unwrap_or_else(|| fallback_transfer_function(meta));
    let job = |mode: RenderMode| {
        let mut req = RenderRequest::new(id, 64, 64);
        req.mode = mode;
        req.transfer_function = Some(tf.clone());
        RenderJob::prepare(req, meta, library.as_ref(), &Limits::default(), available).expect("job")
    };
    let rgba = job(RenderMode::Rgba);
    let mut spectral = job(RenderMode::Spectral);
    let min_spacing = meta.spacing.iter().copied().fold(f32::INFINITY, f32::min);
    spectral.materials = Some(
        materials_with_opacity(
            &tf,
            "transfer_function",
            spectral.bands,
            f64::from(min_spacing),
            opacity,
        )
        .expect("derived"),
    );
    let mut factory = SceneFactory::new(library.clone());
    let render = |factory: &mut SceneFactory, job: &RenderJob| {
        let scene = factory.build(job, &handle).expect("scene");
        spectravol_shared::render::render(&scene).srgb8
    };
    let a = render(&mut factory, &rgba);
    let b = render(&mut factory, &spectral);
    if std::env::var_os("SPECTRAVOL_SAVE_LOOK_ALIKE").is_some() {
        let dir = spectravol_shared::metric::artifacts_dir();
        let _ = std::fs::create_dir_all(&dir);
        let _ = a.save(dir.join(format!("look-alike-{id}-rgba.png")));
        let _ = b.save(dir.join(format!("look-alike-{id}-spectral-{opacity:?}.png")));
    }
    diff_images(&a, &b).expect("same size")
}

fn store_with_everything() -> (DatasetStore, Vec<String>) {
    let store = DatasetStore::new(1 << 30);
    let mut ids = Vec::new();
    for spec in builtin_datasets_sized(Some(48)) {
        store.register_builtin(spec.id, spec.generator).expect("built-in");
        ids.push(spec.id.to_string());
    }
    let meta = store.insert(synthetic_ct()).expect("upload");
    ids.push(meta.id.clone());
    (store, ids)
}

#[test]
fn rgba_and_spectral_look_alike() {
    let (store, ids) = store_with_everything();
    let mut worst: f64 = 0.0;
    let mut failures = Vec::new();
    for id in &ids {
        let round = compare(&store, id, LayerOpacity::RoundTrip);
        let one_way = compare(&store, id, LayerOpacity::OneWay);
        eprintln!(
            "{id}: RGBA vs spectral CIEDE2000 mean {:.2} p99 {:.2} max {:.2} (round trip); mean {:.2} p99 {:.2} (one way)",
            round.mean, round.p99, round.max, one_way.mean, one_way.p99
        );
        worst = worst.max(round.mean);
        failures.extend((round.mean > LOOK_ALIKE_MEAN).then(|| format!("{id}: mean {:.2}", round.mean)));
    }
    eprintln!("largest mean: {worst:.2}");
    assert!(failures.is_empty(), "over {LOOK_ALIKE_MEAN}: {failures:?}");
}

/// A 48x48x40 MRI-like volume as a scaled or float NIfTI gives it (no units, an orientation, u16 between the data's
/// min and max): a noisy background, bright scalp fat, a dark skull, CSF, grey and white matter. (Unscaled u16 data
/// keeps its full-scale range, and a scan that uses a few hundred of its 65536 values falls within a few entries of
/// the renderers' 256-entry tables: the default transfer function cannot clear its background there.)
pub fn synthetic_mri() -> NewDataset {
    let dims = [48u32, 48, 40];
    let mut voxels = Vec::new();
    let mut seed = 777u32;
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            for x in 0..dims[0] {
                let (_, r) = head_radius(dims, [x, y, z]);
                let v: f32 = match r {
                    r if r > 1.0 => 10.0,
                    r if r > 0.92 => 800.0,
                    r if r > 0.82 => 60.0,
                    r if r > 0.76 => 150.0,
                    r if r > 0.55 => 420.0,
                    _ => 600.0,
                };
                seed = seed.wrapping_mul(1_103_515_245).wrapping_add(12345);
                let noise = ((seed >> 16) % 21) as f32;
                voxels.push(((v + noise - 10.0) / 820.0 * 65535.0).round() as u16);
            }
        }
    }
    NewDataset {
        name: "synthetic MRI".into(),
        dims,
        spacing: [1.0, 1.0, 1.2],
        dtype: SourceDtype::F32,
        value_range: [10.0, 830.0],
        voxels: crate::service::datasets::VoxelData::U16(voxels),
        default_transfer_function: None,
        default_materials: None,
        default_background: None,
        default_camera: None,
        orientation: Some("RAS".into()),
        units: None,
    }
}

/// A raw u8 upload: a zero background around a sphere of 120 with a denser core of 220.
pub fn synthetic_raw() -> NewDataset {
    let n = 40u32;
    let c = (n as f32 - 1.0) / 2.0;
    let mut voxels = Vec::new();
    for z in 0..n {
        for y in 0..n {
            for x in 0..n {
                let d = ((x as f32 - c).powi(2) + (y as f32 - c).powi(2) + (z as f32 - c).powi(2)).sqrt() / c;
                voxels.push(if d > 0.9 {
                    0
                } else if d > 0.45 {
                    120
                } else {
                    220
                });
            }
        }
    }
    NewDataset {
        name: "synthetic raw".into(),
        dims: [n; 3],
        spacing: [1.0; 3],
        dtype: SourceDtype::U8,
        value_range: [0.0, 255.0],
        voxels: crate::service::datasets::VoxelData::U8(voxels),
        default_transfer_function: None,
        default_materials: None,
        default_background: None,
        default_camera: None,
        orientation: None,
        units: None,
    }
}

/// Fraction of pixels that are not the (black) background, and the standard deviation of L* over them.
fn coverage_and_contrast(image: &image::RgbImage) -> (f64, f64) {
    use spectravol_shared::color::lab::Lab;
    use spectravol_shared::color::Srgb8;
    let ls: Vec<f64> = image
        .pixels()
        .filter(|p| p.0.iter().any(|&c| c > 2))
        .map(|p| Lab::from_linear_rgb(Srgb8(p.0).to_linear()).l)
        .collect();
    let n = ls.len().max(1) as f64;
    let mean = ls.iter().sum::<f64>() / n;
    let var = ls.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / n;
    (ls.len() as f64 / f64::from(image.width() * image.height()), var.sqrt())
}

/// A CT, an MRI and a raw upload render with defaults only, in all three modes, an image that shows their
/// structure: the background around the object stays clear (clearly less of the frame is covered than by the
/// volume's box, which an uploaded CT's grey ramp used to fill), and the object is not one flat colour.
#[test]
fn uploads_show_their_structure_with_defaults_only() {
    let store = DatasetStore::new(1 << 30);
    let library = Arc::new(OpticsLibrary::default());
    let available = Availability { gpu: false, cpu: true };
    let mut factory = SceneFactory::new(library.clone());
    for (new, preset) in [
        (synthetic_ct(), "ct-skin"),
        (synthetic_mri(), "mri-brain"),
        (synthetic_raw(), "auto"),
    ] {
        let name = new.name.clone();
        let meta = store.insert(new).expect("upload");
        assert_eq!(meta.default_preset.as_deref(), Some(preset), "{name}");
        let handle = store.get(&meta.id).expect("dataset");
        let mut frame = |mode: RenderMode, tf: Option<TransferFunctionSpec>| {
            let mut req = RenderRequest::new(meta.id.clone(), 64, 64);
            req.mode = mode;
            req.transfer_function = tf;
            let job = RenderJob::prepare(req, &meta, library.as_ref(), &Limits::default(), available).expect("job");
            let scene = factory.build(&job, &handle).expect("scene");
            spectravol_shared::render::render(&scene).srgb8
        };
        // The whole box, as an opaque block (what an uploaded CT's grey ramp used to look like).
        let block = TransferFunctionSpec {
            points: vec![crate::service::request::TfPoint {
                value: 0.0,
                rgb: [0.5; 3],
                alpha: 1.0,
            }],
        };
        let (box_coverage, _) = coverage_and_contrast(&frame(RenderMode::Rgba, Some(block)));
        for mode in [RenderMode::Rgba, RenderMode::Spectral, RenderMode::SpectralRefractive] {
            let image = frame(mode, None);
            let (coverage, contrast) = coverage_and_contrast(&image);
            eprintln!(
                "{name} {mode:?}: covers {coverage:.2} of the frame (the box {box_coverage:.2}), L* sd {contrast:.1}"
            );
            if std::env::var_os("SPECTRAVOL_SAVE_LOOK_ALIKE").is_some() {
                let dir = spectravol_shared::metric::artifacts_dir();
                let _ = std::fs::create_dir_all(&dir);
                let _ = image.save(dir.join(format!("defaults-{}-{mode:?}.png", meta.id)));
            }
            assert!(coverage > 0.1, "{name} {mode:?}: nothing shows ({coverage})");
            assert!(
                coverage < 0.8 * box_coverage,
                "{name} {mode:?}: the background is not clear"
            );
            assert!(contrast > 3.0, "{name} {mode:?}: one flat colour (L* sd {contrast})");
        }
    }
}
