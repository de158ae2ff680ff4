//! RGBA and spectral renders of one scene look alike when the spectral materials are derived from the RGBA
//! transfer function: the mean CIEDE2000 between the two frames, on the built-ins and on an uploaded CT, rendered
//! by the CPU reference renderer through the service's own job and scene path.

use std::sync::Arc;

use spectravol_shared::material::from_rgba::LayerOpacity;
use spectravol_shared::metric::{diff_images, ImageDiff};

use crate::api::types::{RenderMode, RenderRequest, TransferFunctionSpec};
use crate::config::Limits;
use crate::service::builtins::builtin_datasets_sized;
use crate::service::datasets::{decode_raw, DatasetStore, Endian, NewDataset, SourceDtype};
use crate::service::derived::materials_with_opacity;
use crate::service::job::{fallback_transfer_function, Availability, RenderJob};
use crate::service::materials::OpticsLibrary;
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
/// | uploaded CT     | 0.46 (0.60) | 2.1 (5.8)    |
///
/// Opaque surfaces (the uploaded CT under its grey ramp) agree to half a unit; translucent regions come out darker
/// and a little less saturated in the spectral frame, because a scattering layer that hides `1 - alpha` of what lies
/// behind it reflects at most `1 - sqrt(1 - alpha)` (white, round trip), while RGBA's emission adds `alpha` times
/// the colour. The cube's p99 is its edges against the squares. The bound is the largest mean with a margin.
pub const LOOK_ALIKE_MEAN: f64 = 5.0;

/// A 48x48x40 CT-like volume in Hounsfield units, uploaded as raw little-endian i16 with `units=HU`: air, a head
/// of fat-covered soft tissue with a skull and a contrast-filled vessel, and a little deterministic noise.
pub fn synthetic_ct() -> NewDataset {
    let dims = [48u32, 48, 40];
    let mut bytes = Vec::new();
    let mut seed = 12345u32;
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            for x in 0..dims[0] {
                let p = [
                    (x as f32 + 0.5) / dims[0] as f32 - 0.5,
                    (y as f32 + 0.5) / dims[1] as f32 - 0.5,
                    (z as f32 + 0.5) / dims[2] as f32 - 0.5,
                ];
                let r = ((p[0] / 0.42).powi(2) + (p[1] / 0.38).powi(2) + (p[2] / 0.45).powi(2)).sqrt();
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
