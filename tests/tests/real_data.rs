//! Real volume data from a Debian package: `mricron-data`'s `templates/ch2.nii.gz` (the Colin27 "ch2" T1 MRI,
//! 181x217x181 at 1 mm), installed by `scripts/test`. It is read through the NIfTI reader, stored like an upload and
//! rendered with the CPU reference backend through the service; the image must show the head.

use spectravol_server::config::Limits;
use spectravol_server::formats::nifti::read_nifti;
use spectravol_server::formats::ReadLimits;
use spectravol_server::service::backend::RenderBackends;
use spectravol_server::service::cpu::CpuBackend;
use spectravol_server::service::datasets::{DatasetStore, NewDataset};
use spectravol_server::service::materials::OpticsLibrary;
use spectravol_server::service::request::{Background, RenderRequest, TfPoint, TransferFunctionSpec};
use spectravol_server::AppState;
use std::sync::Arc;

const CH2: &str = "/usr/share/mricron/templates/ch2.nii.gz";

#[test]
fn ch2_mri_loads_and_renders_a_head() {
    let Ok(bytes) = std::fs::read(CH2) else {
        eprintln!("\n*** SKIP: {CH2} is missing; install the Debian package `mricron-data` (scripts/test does) ***\n");
        return;
    };
    let file = read_nifti(&bytes, &ReadLimits::default()).expect("ch2.nii.gz reads");
    assert_eq!(file.dims, [181, 217, 181]);
    assert!(
        file.spacing.iter().all(|s| (s - 1.0).abs() < 1e-3),
        "spacing {:?}",
        file.spacing
    );
    // ch2's sform is an axis-aligned RAS+ grid: nothing to reorder.
    assert_eq!(file.orientation.describe(), "RAS");
    let [lo, hi] = file.value_range;
    assert!(hi > lo, "value range {lo}..{hi}");

    let limits = Limits::default();
    let store = Arc::new(DatasetStore::new(limits.memory_budget_bytes));
    let meta = store.insert(NewDataset::from_file(file, "ch2".into())).expect("insert");
    assert!(meta.data_range[1] > meta.data_range[0]);
    let library = Arc::new(OpticsLibrary::default());
    let backends = RenderBackends::cpu_only(Box::new(CpuBackend::new(library.clone())));
    let state = AppState::new(limits, store, backends, library).expect("worker");

    let mut req = RenderRequest::new(&meta.id, 96, 96);
    // Background (air, low values) transparent; tissue bright and fairly opaque, in data units.
    let v = |f: f64| (lo + (hi - lo) * f) as f32;
    req.transfer_function = Some(TransferFunctionSpec {
        points: vec![
            TfPoint {
                value: v(0.0),
                rgb: [0.0; 3],
                alpha: 0.0,
            },
            TfPoint {
                value: v(0.15),
                rgb: [1.0, 0.9, 0.8],
                alpha: 0.0,
            },
            TfPoint {
                value: v(0.5),
                rgb: [1.0, 0.9, 0.8],
                alpha: 0.3,
            },
            TfPoint {
                value: v(1.0),
                rgb: [1.0, 1.0, 1.0],
                alpha: 0.6,
            },
        ],
    });
    req.background = Some(Background::Color([0.0, 0.0, 0.0]));
    req.step = 1.0;
    let job = state.prepare(req).expect("valid request");
    let out = state.render_blocking(job).expect("render");
    let img = out.image;
    assert_eq!((img.width, img.height), (96, 96));
    let px = |x: u32, y: u32| {
        let i = ((y * img.width + x) * 3) as usize;
        u32::from(img.data[i]) + u32::from(img.data[i + 1]) + u32::from(img.data[i + 2])
    };
    let background = px(0, 0);
    let centre = (44..52)
        .flat_map(|y| (44..52).map(move |x| (x, y)))
        .map(|(x, y)| px(x, y))
        .max()
        .unwrap_or(0);
    assert!(
        centre > background + 60,
        "centre {centre} vs background {background}: the head does not show"
    );
    let lit = (0..img.height)
        .flat_map(|y| (0..img.width).map(move |x| (x, y)))
        .filter(|&(x, y)| px(x, y) > background + 30)
        .count();
    let fraction = lit as f64 / f64::from(img.width * img.height);
    eprintln!(
        "ch2: range {lo}..{hi}, centre {centre}, background {background}, {:.0}% lit",
        fraction * 100.0
    );
    assert!(
        (0.15..0.95).contains(&fraction),
        "{:.0}% of pixels show the head",
        fraction * 100.0
    );
}
