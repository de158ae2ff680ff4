//! Built-in datasets, generated at start-up from the shared crate's presets (`cube`, `refractive-cube`, `head`,
//! `convection`), with their default transfer functions, material maps and backgrounds.

use std::sync::Arc;

use spectravol_shared::presets::Builtin;
use spectravol_shared::render::background::BackgroundPattern as SharedPattern;

use crate::formats::datadir::DataDir;
use crate::formats::ReadLimits;
use crate::service::datasets::{DatasetStore, Generator, NewDataset, SourceDtype, VoxelData};
use crate::service::request::{
    Background, BackgroundPattern, CameraSpec, MaterialPoint, MaterialRef, MaterialsSpec, OrbitCamera,
};

/// A built-in dataset: its id and the generator that (re)creates it.
pub struct BuiltinSpec {
    pub id: &'static str,
    pub generator: Generator,
}

/// The built-in datasets at full size.
pub fn builtin_datasets() -> Vec<BuiltinSpec> {
    builtin_datasets_sized(None)
}

/// The built-in datasets, at about `small` voxels per side when given (tests), else at full size.
pub fn builtin_datasets_sized(small: Option<u32>) -> Vec<BuiltinSpec> {
    Builtin::ALL
        .into_iter()
        .map(|preset| {
            let generator: Generator = Arc::new(move || generate(preset, small));
            BuiltinSpec {
                id: preset.name(),
                generator,
            }
        })
        .collect()
}

fn generate(preset: Builtin, small: Option<u32>) -> Result<NewDataset, String> {
    let volume = match small {
        Some(n) => preset.generate_small(n),
        None => preset.generate(),
    }
    .map_err(|e| e.to_string())?;
    let tf = preset.transfer_function(&volume);
    let default_transfer_function = crate::service::presets::tf_spec(&tf);
    // Library names, so that the defaults work at every band count; the default mode decides refraction.
    let refractive = preset.default_mode() == spectravol_shared::render::RenderMode::SpectralRefractive;
    let default_materials = MaterialsSpec {
        points: preset
            .material_points(&volume, refractive)
            .into_iter()
            .map(|(value, m)| MaterialPoint {
                value: value as f32,
                material: MaterialRef::Library(m.name),
            })
            .collect(),
    };
    let default_background = Some(match preset.background() {
        SharedPattern::Solid(c) => Background::Color([c.r as f32, c.g as f32, c.b as f32]),
        SharedPattern::Squares => Background::Pattern(BackgroundPattern::Squares),
        SharedPattern::Checker { .. } => Background::Pattern(BackgroundPattern::Checker),
    });
    let (lo, hi) = volume.value_range();
    let dtype = match volume.data() {
        VoxelData::U8(_) => SourceDtype::U8,
        VoxelData::U16(_) => SourceDtype::U16,
    };
    let voxels = volume.data().clone();
    let (azimuth_deg, elevation_deg, distance) = preset.default_orbit();
    let default_camera = Some(CameraSpec::Orbit(OrbitCamera {
        azimuth_deg,
        elevation_deg,
        distance,
        target: None,
        fov_deg: None,
        orthographic: false,
    }));
    Ok(NewDataset {
        name: preset.description().to_string(),
        dims: volume.dims(),
        spacing: volume.spacing(),
        dtype,
        value_range: [lo, hi],
        voxels,
        default_transfer_function: Some(default_transfer_function),
        default_materials: Some(default_materials),
        default_background,
        units: None,
        default_camera,
        orientation: None,
    })
}

/// Registers each built-in; one failing generator is logged and skipped so the service still starts.
pub fn register_builtins(store: &DatasetStore, specs: Vec<BuiltinSpec>) -> usize {
    let mut ok = 0;
    for spec in specs {
        let started = std::time::Instant::now();
        match store.register_builtin(spec.id, spec.generator) {
            Ok(meta) => {
                ok += 1;
                tracing::info!(dataset = spec.id, dims = ?meta.dims, ms = started.elapsed().as_millis() as u64,
                    "generated built-in dataset");
            }
            Err(e) => tracing::error!(dataset = spec.id, "built-in dataset unavailable: {e}"),
        }
    }
    ok
}

/// Registers every volume file of the data directory as a dataset `file:<relative path>`. Like a built-in it keeps a
/// generator (re-reading the file), so its voxels may be evicted and reloaded, and it cannot be deleted. Files that
/// fail to read are logged and skipped. Returns the number registered.
pub fn register_data_dir(store: &DatasetStore, dir: Arc<DataDir>, limits: ReadLimits) -> usize {
    let mut ok = 0;
    for rel in dir.list() {
        let id = format!("file:{rel}");
        let (d, name) = (dir.clone(), rel.clone());
        let generator: Generator = Arc::new(move || {
            d.read(&name, &limits)
                .map(|f| NewDataset::from_file(f, name.clone()))
                .map_err(|e| e.to_string())
        });
        match store.register_file(&id, generator) {
            Ok(meta) => {
                ok += 1;
                tracing::info!(dataset = %id, dims = ?meta.dims, "loaded data-directory file");
            }
            Err(e) => tracing::warn!(dataset = %id, "skipping data-directory file: {e}"),
        }
    }
    ok
}

#[cfg(test)]
mod data_dir_tests {
    use super::*;
    use crate::formats::dicom::{write_dicom, SliceSpec};
    use crate::formats::nrrd::write_nrrd;

    #[test]
    fn data_dir_files_become_datasets() {
        let root = std::env::temp_dir().join(format!("spectravol-datadir-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).unwrap();
        std::fs::write(
            root.join("a.nrrd"),
            write_nrrd("uchar", [2, 1, 1], [1.0, 2.0, 3.0], &[1, 2], true),
        )
        .unwrap();
        std::fs::write(root.join("broken.nii"), b"nope").unwrap();
        // A DICOM series in a subdirectory becomes one dataset named by the directory.
        std::fs::create_dir_all(root.join("ct")).unwrap();
        for k in 0..2 {
            let s = SliceSpec {
                position: Some([0.0, 0.0, 3.0 * f64::from(k)]),
                rescale: Some((1.0, -1024.0)),
                ..SliceSpec::ct(2, 3, &[k as i16; 6])
            };
            std::fs::write(root.join(format!("ct/{k}.dcm")), write_dicom(&s).unwrap()).unwrap();
        }
        let store = DatasetStore::new(1 << 20);
        let dir = Arc::new(DataDir::open(&root).unwrap());
        assert_eq!(register_data_dir(&store, dir, ReadLimits::default()), 2);
        let ct = store.meta("file:ct").unwrap();
        assert_eq!(
            (ct.dims, ct.spacing, ct.units.as_deref()),
            ([3, 2, 2], [1.0, 1.0, 3.0], Some("HU"))
        );
        let meta = store.meta("file:a.nrrd").unwrap();
        assert_eq!((meta.dims, meta.spacing), ([2, 1, 1], [1.0, 2.0, 3.0]));
        assert!(store.meta("file:broken.nii").is_none());
        let _ = std::fs::remove_dir_all(&root);
    }
}
