//! Peer benchmark: our renderers against VTK's CPU ray caster (`vtkFixedPointVolumeRayCastMapper`, VTK from PyPI)
//! in one run, on the same volume, transfer function, step, size, view and shading.
//!
//! `cargo run --release -p spectravol-server --bin peer [-- OUT_DIR]` (the build the service ships as; it refuses a
//! build with debug assertions) runs `scripts/peer-setup` (a venv with VTK under target/peer-venv), renders each case
//! with our CPU renderer, our GPU path (the adapter wgpu finds; lavapipe on machines without a GPU) and VTK
//! (`bench/peer/vtk_render.py --serve`, one process per case, whose frames alternate with ours so that both are
//! timed at the same moment of a shared machine; [`alternate`]), prints a markdown table headed by the devices and
//! writes it to OUT_DIR/peer.md (default docs/) with side-by-side pictures in OUT_DIR/images/.
//!
//! `peer --cpu-frames N` renders only our CPU renderer's API-default row (RGBA shaded, packed gradients) N times per
//! case and prints each frame's time and a digest of its bits: no VTK, no GPU, for profiling (`perf record`) and for
//! checking that an optimisation keeps the images bit for bit. `peer --cpu-only [OUT_DIR]` is the full run without
//! the GPU path's rows. `peer --gpu-frames N` times only the GPU path's API-default row and its fast choices
//! (hardware filtering, with precomputed gradients or lit at the sample points), N frames per case after one
//! warm-up, for trying driver settings such as llvmpipe's.
//!
//! Matching: VTK gets our volume as raw voxels with our spacing and voxel-centre placement, our transfer function
//! in stored units (through `--value-range`), opacity per unit length min(spacing) (our alpha is per step of one
//! smallest spacing, and both correct for the step the same way), sample distance = our step in mm, our camera
//! (eye, target, up, vertical field of view), one ray per pixel, no auto-adjustment, and shading with our default
//! ambient, diffuse, specular and shininess (VTK's own defaults) from a headlight. The rules and their known
//! differences are spelled out at the top of bench/peer/vtk_render.py.

use std::fmt::Write as _;
use std::io::{BufRead, BufReader, Write as _};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::Arc;
use std::time::Instant;

use spectravol_server::bench_support::{cpu_model, median, require_release_build};
use spectravol_server::formats::nifti::read_nifti;
use spectravol_server::formats::ReadLimits;
use spectravol_server::gpu::{variant_for, GpuConfig, GpuRenderer};
use spectravol_shared::camera::{Camera, Projection};
use spectravol_shared::color::Rgb;
use spectravol_shared::metric::{diff_images, ImageDiff};
use spectravol_shared::presets::Builtin;
use spectravol_shared::render::background::BackgroundImage;
use spectravol_shared::render::scene::Gradients;
use spectravol_shared::render::shading::{ShadeAt, Shading};
use spectravol_shared::render::{render, Classification, Filtering, KmSampling, Scene, SceneBuilder};
use spectravol_shared::spectrum::WavelengthGrid;
use spectravol_shared::transfer::{RgbaTransferFunction, TransferPoint};
use spectravol_shared::volume::gradient::{GradientOperator, GradientVolume, Smoothing};
use spectravol_shared::volume::{Volume, VoxelData};

type Res<T> = Result<T, Box<dyn std::error::Error>>;

const FRAMES: usize = 3;
const SIZE: u32 = 512;
const STEP: f32 = 0.5;
const CH2: &str = "/usr/share/mricron/templates/ch2.nii.gz";

/// Our frames' times (ms) and VTK's, alternated with them (none where no VTK session was given).
struct Timing {
    ours: Vec<f64>,
    vtk: Vec<f64>,
}

impl Timing {
    fn ours(&self) -> f64 {
        median(self.ours.clone())
    }

    /// The medians' ratio and the fastest frames' ratio, ours / VTK's (none without VTK's frames).
    fn ratios(&self) -> Option<(f64, f64)> {
        let fastest = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
        (!self.vtk.is_empty()).then(|| {
            (
                self.ours() / median(self.vtk.clone()),
                fastest(&self.ours) / fastest(&self.vtk),
            )
        })
    }
}

/// `frames` rounds of two VTK frames (where `vtk` is given) and then two of ours (`ours`), each pair timed by its
/// second frame: both see the same moment of a shared, noisy machine, and both with their data in the caches as
/// when they render alone (a frame right after the other renderer's runs from cold caches: on the ch2 MRI, VTK
/// took 1.7x as long). The ratio of the two medians is what a row reports.
fn alternate(mut vtk: Option<&mut Vtk>, frames: usize, mut ours: impl FnMut() -> Res<()>) -> Res<Timing> {
    let (mut mine, mut theirs) = (Vec::new(), Vec::new());
    for _ in 0..frames {
        if let Some(vtk) = vtk.as_deref_mut() {
            vtk.frame()?;
            let ms = vtk.frame()?;
            vtk.frames_ms.push(ms);
            theirs.push(ms);
        }
        ours()?;
        let t0 = Instant::now();
        ours()?;
        mine.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    Ok(Timing {
        ours: mine,
        vtk: theirs,
    })
}

/// Our CPU frame: the warm-up's image, then [`FRAMES`] frames alternated with VTK's.
fn time_cpu(scene: &Scene, vtk: &mut Vtk) -> Res<(Timing, image::RgbImage)> {
    let first = render(scene);
    let timing = alternate(Some(vtk), FRAMES, || {
        render(scene);
        Ok(())
    })?;
    Ok((timing, first.srgb8))
}

/// Our GPU frame: the warm-up's image, then `frames` frames (alternated with VTK's where `vtk` is given).
fn time_gpu(
    r: &mut GpuRenderer,
    scene: &Scene,
    id: u64,
    frames: usize,
    vtk: Option<&mut Vtk>,
) -> Res<(Timing, image::RgbImage)> {
    let img = r.render_scene(scene, id)?.to_rgb_image()?;
    let timing = alternate(vtk, frames, || {
        r.render_scene(scene, id)?;
        Ok(())
    })?;
    Ok((timing, img))
}

/// What the service serves on-the-fly gradients from: packed per-voxel central differences (the same gradients up
/// to rounding).
fn packed_gradients(case: &Case) -> Gradients {
    Gradients::CentralPacked(Arc::new(GradientVolume::central_differences(&case.volume)))
}

/// The `precomputed_gradients` rows' gradients: smoothed central differences.
fn precomputed_gradients(case: &Case) -> Gradients {
    Gradients::Precomputed(Arc::new(GradientVolume::compute(
        &case.volume,
        GradientOperator::CentralDifference,
        Smoothing::Binomial,
    )))
}

/// One dataset of the comparison.
struct Case {
    name: &'static str,
    volume: Arc<Volume>,
    tf: RgbaTransferFunction,
    camera: Camera,
    background: Rgb,
    /// The spectral rows' classification, when the dataset has materials.
    spectral: Option<Classification>,
}

fn cases() -> Res<Vec<Case>> {
    let mut out = Vec::new();
    let head = Builtin::Head;
    let volume = Arc::new(head.generate()?);
    let grid = Arc::new(WavelengthGrid::paper());
    out.push(Case {
        name: "head phantom 256x256x225 u16",
        tf: head.transfer_function(&volume),
        camera: head.camera(&volume),
        background: Rgb::new(0.02, 0.02, 0.02),
        spectral: Some(Classification::Spectral {
            map: head.material_map(&volume, &grid, false)?,
            grid,
        }),
        volume,
    });
    match std::fs::read(CH2) {
        Ok(bytes) => {
            let file = read_nifti(&bytes, &ReadLimits::default())?;
            let [lo, hi] = file.value_range;
            let volume = Arc::new(Volume::new(file.dims, file.spacing, file.voxels, (lo, hi))?);
            // A T1 head: background clear, skin faint, brain and white matter brighter.
            let d = |f: f64| lo + f * (hi - lo);
            let p = |v: f64, rgb: [f64; 3], alpha: f64| TransferPoint {
                value: v,
                rgb: Rgb::new(rgb[0], rgb[1], rgb[2]),
                alpha,
            };
            let tf = RgbaTransferFunction::new(vec![
                p(d(0.0), [0.0, 0.0, 0.0], 0.0),
                p(d(0.15), [0.0, 0.0, 0.0], 0.0),
                p(d(0.3), [0.8, 0.5, 0.4], 0.03),
                p(d(0.6), [0.95, 0.85, 0.75], 0.08),
                p(d(1.0), [1.0, 1.0, 0.95], 0.15),
            ])?;
            let side = volume.extent().max_element();
            let camera = Camera::orbit(
                35.0,
                20.0,
                2.2 * side,
                glam::Vec3::ZERO,
                Projection::Perspective { fov_y_deg: 30.0 },
            )?;
            out.push(Case {
                name: "ch2 T1 MRI 181x217x181 u8 (mricron-data)",
                volume,
                tf,
                camera,
                background: Rgb::new(0.02, 0.02, 0.02),
                spectral: None,
            });
        }
        Err(e) => eprintln!("peer: {CH2} not readable ({e}); install mricron-data for the real scan"),
    }
    Ok(out)
}

/// The shading both renderers get: our defaults, which are VTK's own (ambient 0.1, diffuse 0.7, specular 0.2, power
/// 10), from a headlight.
fn peer_shading() -> Shading {
    Shading::default()
}

/// A case's scene, its volume segments lit `at` their midpoints or their sample points.
fn scene(
    case: &Case,
    classification: &Classification,
    gradients: &Gradients,
    (sampling, at): (KmSampling, ShadeAt),
) -> Res<Scene> {
    let mut b = SceneBuilder::new(case.volume.clone(), case.camera, SIZE, SIZE);
    b.step = STEP;
    b.background = Arc::new(BackgroundImage::solid(case.background));
    b.shading = Some(Shading { at, ..peer_shading() });
    b.gradients = gradients.clone();
    b.km_sampling = sampling;
    Ok(b.build(classification)?)
}

/// The venv's python, from `scripts/peer-setup` (which creates it on first use).
fn peer_python(repo: &Path) -> Res<PathBuf> {
    let out = Command::new(repo.join("scripts/peer-setup"))
        .current_dir(repo)
        .output()?;
    if !out.status.success() {
        return Err(format!("scripts/peer-setup failed: {}", String::from_utf8_lossy(&out.stderr)).into());
    }
    let stdout = String::from_utf8(out.stdout)?;
    let last = stdout.lines().last().ok_or("scripts/peer-setup printed nothing")?;
    Ok(PathBuf::from(last.trim()))
}

/// VTK rendering one case, kept running (`vtk_render.py --serve`) so that its frames alternate with ours
/// ([`alternate`]); every frame [`alternate`] timed is kept for the case's VTK row.
struct Vtk {
    child: Child,
    input: ChildStdin,
    output: BufReader<ChildStdout>,
    log: PathBuf,
    version: String,
    threads: u64,
    frames_ms: Vec<f64>,
}

impl Vtk {
    /// Starts VTK on `case` (its warm-up frame included); `png` is where [`Vtk::save`] writes its image.
    fn start(python: &Path, repo: &Path, case: &Case, work: &Path, png: &Path) -> Res<Self> {
        let raw = work.join("volume.raw");
        let dtype = match case.volume.data() {
            VoxelData::U8(v) => {
                std::fs::write(&raw, v.as_slice())?;
                "u8"
            }
            VoxelData::U16(v) => {
                let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
                std::fs::write(&raw, bytes)?;
                "u16"
            }
        };
        let tf: Vec<serde_json::Value> = case
            .tf
            .points()
            .iter()
            .map(|p| serde_json::json!({"value": p.value, "rgb": [p.rgb.r, p.rgb.g, p.rgb.b], "alpha": p.alpha}))
            .collect();
        let tf_path = work.join("tf.json");
        std::fs::write(&tf_path, serde_json::to_string(&tf)?)?;
        let [dx, dy, dz] = case.volume.dims();
        let [sx, sy, sz] = case.volume.spacing();
        let (lo, hi) = case.volume.value_range();
        let eye = case.camera.eye() - case.camera.target();
        let distance = eye.length();
        let elevation = (eye.y / distance).asin().to_degrees();
        let azimuth = eye.x.atan2(eye.z).to_degrees();
        let fov = match case.camera.projection() {
            Projection::Perspective { fov_y_deg } => fov_y_deg,
            Projection::Orthographic { .. } => return Err("the peer bench uses perspective cameras".into()),
        };
        let shading = peer_shading();
        let bg = case.background;

        let log = work.join("vtk-stderr.txt");
        let mut child = Command::new(python)
            .arg(repo.join("bench/peer/vtk_render.py"))
            .args(["--raw", &raw.to_string_lossy()])
            .args(["--dims", &format!("{dx},{dy},{dz}")])
            .args(["--dtype", dtype])
            .args(["--spacing", &format!("{sx},{sy},{sz}")])
            .args(["--value-range", &format!("{lo},{hi}")])
            .args(["--tf", &tf_path.to_string_lossy()])
            .args(["--step", &STEP.to_string()])
            .args(["--width", &SIZE.to_string(), "--height", &SIZE.to_string()])
            .args(["--azimuth", &azimuth.to_string(), "--elevation", &elevation.to_string()])
            .args(["--distance", &distance.to_string(), "--fov", &fov.to_string()])
            .args(["--shade", "on"])
            .args([
                "--ambient",
                &shading.ambient.to_string(),
                "--diffuse",
                &shading.diffuse.to_string(),
                "--specular",
                &shading.specular.to_string(),
                "--specular-power",
                &shading.shininess.to_string(),
            ])
            .args(["--background", &format!("{},{},{}", bg.r, bg.g, bg.b)])
            .arg("--serve")
            .args(["--out", &png.to_string_lossy(), "--encode-srgb"])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(std::fs::File::create(&log)?))
            .spawn()?;
        let (Some(input), Some(output)) = (child.stdin.take(), child.stdout.take()) else {
            return Err("vtk_render.py: no pipes".into());
        };
        let mut vtk = Self {
            child,
            input,
            output: BufReader::new(output),
            log,
            version: String::new(),
            threads: 0,
            frames_ms: Vec::new(),
        };
        let ready = vtk.answer()?;
        vtk.version = ready["vtk_version"].as_str().unwrap_or("?").to_string();
        vtk.threads = ready["threads"].as_u64().unwrap_or(0);
        Ok(vtk)
    }

    /// The next JSON line VTK answers, or its error output when it stopped.
    fn answer(&mut self) -> Res<serde_json::Value> {
        let mut line = String::new();
        if self.output.read_line(&mut line)? == 0 {
            let _ = self.child.wait();
            let log = std::fs::read_to_string(&self.log).unwrap_or_default();
            return Err(format!("vtk_render.py stopped: {log}").into());
        }
        Ok(serde_json::from_str(&line)?)
    }

    fn command(&mut self, command: &str) -> Res<serde_json::Value> {
        writeln!(self.input, "{command}")?;
        self.input.flush()?;
        self.answer()
    }

    /// One timed VTK frame (ms).
    fn frame(&mut self) -> Res<f64> {
        Ok(self.command("frame")?["ms"]
            .as_f64()
            .ok_or("vtk_render.py: a frame without ms")?)
    }

    /// Writes VTK's last frame to the `png` given to [`Vtk::start`].
    fn save(&mut self) -> Res<()> {
        self.command("save").map(|_| ())
    }
}

impl Drop for Vtk {
    fn drop(&mut self) {
        let _ = writeln!(self.input, "quit");
        let _ = self.input.flush();
        let _ = self.child.wait();
    }
}

fn side_by_side(images: &[&image::RgbImage]) -> image::RgbImage {
    let w: u32 = images.iter().map(|i| i.width()).sum();
    let h = images.iter().map(|i| i.height()).max().unwrap_or(0);
    let mut out = image::RgbImage::new(w, h);
    let mut x = 0;
    for img in images {
        image::imageops::replace(&mut out, *img, i64::from(x), 0);
        x += img.width();
    }
    out
}

/// `--cpu-frames N`: the CPU row of every case, N frames each, with its time and bit digest.
fn cpu_frames(frames: usize) -> Res<()> {
    for case in cases()? {
        let s = scene(
            &case,
            &Classification::Rgba(case.tf.clone()),
            &packed_gradients(&case),
            (KmSampling::default(), ShadeAt::default()),
        )?;
        for i in 0..frames {
            let t0 = Instant::now();
            let frame = spectravol_shared::render::render(&s);
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            let digest = frame.bit_digest();
            println!("{}: frame {i}: {ms:.1} ms (digest {digest:016x})", case.name);
        }
    }
    Ok(())
}

/// `--gpu-frames N`: the GPU rows of every case that lavapipe is judged by (the API default, and its fast choices:
/// hardware filtering with precomputed gradients, or lit at the sample points), N frames each after one warm-up,
/// with their median times.
fn gpu_frames(frames: usize) -> Res<()> {
    let mut r = GpuRenderer::new(&GpuConfig::from_env())?;
    println!("GPU: {}", r.context().adapter_info().name);
    for (id, case) in cases()?.iter().enumerate() {
        let rgba = Classification::Rgba(case.tf.clone());
        for (label, gradients, filtering, at) in [
            (
                "API default",
                packed_gradients(case),
                Filtering::default(),
                ShadeAt::SegmentMidpoint,
            ),
            (
                "precomputed, hardware filtering",
                precomputed_gradients(case),
                Filtering::Hardware,
                ShadeAt::SegmentMidpoint,
            ),
            (
                "packed, hardware filtering, lit at the sample points",
                packed_gradients(case),
                Filtering::Hardware,
                ShadeAt::SamplePoints,
            ),
        ] {
            let mut s = scene(case, &rgba, &gradients, (KmSampling::default(), at))?;
            s.filtering = filtering;
            let (t, _) = time_gpu(&mut r, &s, id as u64, frames, None)?;
            println!("{}: {label}: median {:.1} ms of {frames}", case.name, t.ours());
        }
    }
    Ok(())
}

fn main() -> Res<()> {
    require_release_build()?;
    let mut args = std::env::args().skip(1);
    let first = args.next();
    if first.as_deref() == Some("--cpu-frames") {
        let frames = args.next().ok_or("--cpu-frames needs a frame count")?.parse()?;
        return cpu_frames(frames);
    }
    if first.as_deref() == Some("--gpu-frames") {
        let frames = args.next().ok_or("--gpu-frames needs a frame count")?.parse()?;
        return gpu_frames(frames);
    }
    // `--cpu-only`: VTK and our CPU rows, no GPU path (where the GPU path is not the question, or too slow to wait
    // for).
    let cpu_only = first.as_deref() == Some("--cpu-only");
    let first = if cpu_only { args.next() } else { first };
    let shading = peer_shading();
    let out_dir = PathBuf::from(first.unwrap_or_else(|| "docs".into()));
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let work = repo.join("target/peer");
    std::fs::create_dir_all(&work)?;
    std::fs::create_dir_all(out_dir.join("images"))?;
    let python = peer_python(&repo)?;
    let mut gpu = match cpu_only {
        true => None,
        false => {
            let r = GpuRenderer::new(&GpuConfig::from_env())?;
            let info = r.context().adapter_info().clone();
            Some((r, info))
        }
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut md = String::new();
    let mut vtk_version = String::new();
    let mut rows = String::new();
    for (id, case) in cases()?.iter().enumerate() {
        let id = id as u64 + 10;
        let rgba = Classification::Rgba(case.tf.clone());
        let on_the_fly = Gradients::OnTheFly(GradientOperator::CentralDifference);
        let (packed, precomputed) = (packed_gradients(case), precomputed_gradients(case));
        let stem = case.name.split_whitespace().next().unwrap_or("case").to_string();
        let vtk_png = work.join(format!("{stem}-vtk.png"));
        let mut vtk = Vtk::start(&python, &repo, case, &work, &vtk_png)?;
        vtk_version = format!("VTK {} ({} threads)", vtk.version, vtk.threads);
        // The case's rows, after its VTK row (written last: the median of all VTK's frames of the case).
        let mut case_rows = String::new();
        // `error`: CIEDE2000 against our exact image of the same mode (the API default's, CPU).
        let mut row = |what: String, variant: String, t: &Timing, error: Option<&ImageDiff>| -> Res<String> {
            let error = error.map_or("-".to_string(), |d| format!("{:.3} / {:.2}", d.mean, d.p99));
            let (ratio, fastest) = t.ratios().ok_or("a row without VTK's frames")?;
            let (ms, vtk_ms) = (t.ours(), median(t.vtk.clone()));
            writeln!(
                case_rows,
                "| {} | {what} | `{variant}` | {ms:.0} | {vtk_ms:.0} | {ratio:.2} | {fastest:.2} | {error} |",
                case.name,
            )?;
            Ok(format!(
                "{ms:.0} ms ({ratio:.2}x VTK's {vtk_ms:.0} ms alongside, fastest frames {fastest:.2}x; ours {:.0?}, \
                 VTK's {:.0?})",
                t.ours, t.vtk
            ))
        };
        let mut reference: Option<image::RgbImage> = None;
        let (midpoint, samples) = (ShadeAt::SegmentMidpoint, ShadeAt::SamplePoints);
        for (label, gradients, at) in [
            ("on-the-fly gradients computed from 32 texels", &on_the_fly, midpoint),
            (
                "on-the-fly gradients read packed (API default: what the service serves them with)",
                &packed,
                midpoint,
            ),
            (
                "on-the-fly gradients read packed, lit at the sample points (`lighting.shade_at: sample_points`)",
                &packed,
                samples,
            ),
            ("precomputed gradients", &precomputed, midpoint),
        ] {
            let mut s = scene(case, &rgba, gradients, (KmSampling::default(), at))?;
            let (cpu, cpu_img) = time_cpu(&s, &mut vtk)?;
            let exact = reference.get_or_insert_with(|| cpu_img.clone()).clone();
            let err = |img: &image::RgbImage| diff_images(&exact, img).ok();
            let cpu = row(
                format!("ours, CPU, RGBA shaded, {label}"),
                "cpu".into(),
                &cpu,
                err(&cpu_img).as_ref(),
            )?;
            let Some((r, info)) = gpu.as_mut() else {
                eprintln!("{} {label}: CPU {cpu}", case.name);
                continue;
            };
            let (gpu_t, gpu_img) = time_gpu(r, &s, id, FRAMES, Some(&mut vtk))?;
            let gpu_ms = row(
                format!("ours, GPU ({}), RGBA shaded, {label}", info.name),
                variant_for(&s).label(),
                &gpu_t,
                err(&gpu_img).as_ref(),
            )?;
            s.filtering = Filtering::Hardware;
            let (hw_t, hw_img) = time_gpu(r, &s, id, FRAMES, Some(&mut vtk))?;
            let hw_ms = row(
                format!("ours, GPU ({}), RGBA shaded, {label}, hardware filtering", info.name),
                variant_for(&s).label(),
                &hw_t,
                err(&hw_img).as_ref(),
            )?;
            eprintln!(
                "{} {label}: CPU {cpu}, GPU {gpu_ms}, GPU hardware filtering {hw_ms}",
                case.name
            );
        }
        let ours_png = reference;
        if let Some(spectral) = &case.spectral {
            // The pre-integrated frame lit at the midpoints (the default), which the one lit at the sample points is
            // measured against.
            let mut preintegrated: Option<image::RgbImage> = None;
            for (sampling, at) in [
                (KmSampling::Point, midpoint),
                (KmSampling::Preintegrated, midpoint),
                (KmSampling::Preintegrated, samples),
            ] {
                let s = scene(case, spectral, &packed, (sampling, at))?;
                let (cpu, cpu_img) = time_cpu(&s, &mut vtk)?;
                if sampling == KmSampling::Preintegrated && at == midpoint {
                    preintegrated = Some(cpu_img.clone());
                }
                let err = |img: &image::RgbImage| match (at, &preintegrated) {
                    (ShadeAt::SamplePoints, Some(exact)) => diff_images(exact, img).ok(),
                    _ => None,
                };
                let name = match at {
                    ShadeAt::SegmentMidpoint => format!("{sampling:?}").to_lowercase(),
                    ShadeAt::SamplePoints => format!("{sampling:?}, lit at the sample points").to_lowercase(),
                };
                let cpu = row(
                    format!("ours, CPU, spectral 31 bands, km_sampling {name}"),
                    "cpu".into(),
                    &cpu,
                    err(&cpu_img).as_ref(),
                )?;
                let Some((r, info)) = gpu.as_mut() else {
                    eprintln!("{} spectral {name}: CPU {cpu}", case.name);
                    continue;
                };
                let (gpu_t, gpu_img) = time_gpu(r, &s, id, FRAMES, Some(&mut vtk))?;
                let gpu_ms = row(
                    format!("ours, GPU ({}), spectral 31 bands, km_sampling {name}", info.name),
                    variant_for(&s).label(),
                    &gpu_t,
                    err(&gpu_img).as_ref(),
                )?;
                eprintln!("{} spectral {name}: CPU {cpu}, GPU {gpu_ms}", case.name);
            }
        }
        vtk.save()?;
        let all = &vtk.frames_ms;
        let (fastest, slowest) = all
            .iter()
            .fold((f64::INFINITY, 0f64), |(lo, hi), &ms| (lo.min(ms), hi.max(ms)));
        let vtk_ms = median(all.clone());
        eprintln!(
            "{}: VTK median {vtk_ms:.0} ms of {} frames ({fastest:.0}-{slowest:.0})",
            case.name,
            all.len()
        );
        writeln!(
            rows,
            "| {} | VTK vtkFixedPointVolumeRayCastMapper, RGBA shaded (all its {} frames: {fastest:.0}-{slowest:.0} \
             ms) | `-` | {vtk_ms:.0} | {vtk_ms:.0} | 1.00 | 1.00 | - |",
            case.name,
            all.len()
        )?;
        rows.push_str(&case_rows);
        drop(vtk);
        if let (Some(ours), Ok(theirs)) = (ours_png, image::open(&vtk_png)) {
            let pair = side_by_side(&[&ours, &theirs.to_rgb8()]);
            pair.save(out_dir.join("images").join(format!("peer-{stem}.png")))?;
        }
    }
    writeln!(md, "# Peer benchmark: spectravol against VTK's CPU ray caster\n")?;
    writeln!(
        md,
        "Generated by `cargo run --release -p spectravol-server --bin peer` ({SIZE}x{SIZE}, step {STEP} of the \
         smallest spacing, shading ambient {} / diffuse {} / specular {} / specular power {} (our defaults, which \
         are VTK's) from a headlight, same transfer function, view and opacity units; how they are matched: the \
         top of `bench/peer/vtk_render.py`). Timing: VTK runs beside us as one process per dataset, and every row \
         is {FRAMES} rounds of two VTK frames, then two of ours, each pair timed by its second frame (the first \
         brings the renderer's data back into the caches, which the other renderer's frame evicted). This machine \
         is shared and its speed drifts over minutes, and VTK's frame varies more than ours (its threads take fixed \
         shares of the image's rows, so a stalled core stalls the frame): alternated frames see the same moment of the \
         machine. `ms` is our median, `VTK ms alongside` the median of VTK's frames alternated with that row; \
         `/ VTK` is the ratio of the two medians and `/ VTK, fastest frames` that of each side's fastest frame. \
         Below 1 is faster than VTK. A VTK row gives the median and the range of all VTK frames of its dataset.\n",
        shading.ambient, shading.diffuse, shading.specular, shading.shininess,
    )?;
    let gpu_path = match &gpu {
        Some((_, info)) => format!("GPU path on {} ({}, {})", info.name, info.backend, info.driver_info),
        None => "GPU path not run (`--cpu-only`)".to_string(),
    };
    writeln!(
        md,
        "## CPU {} ({cores} threads); {gpu_path}; {vtk_version}\n",
        cpu_model()
    )?;
    writeln!(
        md,
        "The last column is the CIEDE2000 mean / 99th percentile of an RGBA row's image against ours on the CPU with \
         the API defaults (exact filtering, on-the-fly gradients computed from 32 texels), and of a spectral row lit \
         at the sample points against the CPU's pre-integrated frame lit at the midpoints: what a speed choice \
         costs in accuracy. Where the API asks for on-the-fly gradients, the service reads them from packed \
         per-voxel central differences on the CPU and the GPU alike (the `packed` rows; the spectral rows too).\n"
    )?;
    writeln!(
        md,
        "| dataset | renderer | variant | ms | VTK ms alongside | / VTK | / VTK, fastest frames | CIEDE2000 vs exact |"
    )?;
    writeln!(md, "|---|---|---|---:|---:|---:|---:|---:|")?;
    md.push_str(&rows);
    writeln!(
        md,
        "\nPictures (ours on the CPU with on-the-fly gradients, left; VTK, right, its linear output sRGB-encoded): \
         `images/peer-head.png`, `images/peer-ch2.png`.\n"
    )?;
    std::fs::write(out_dir.join("peer.md"), &md)?;
    println!("{md}");
    Ok(())
}
