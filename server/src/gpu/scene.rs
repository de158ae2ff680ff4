//! Drives the GPU from a `shared::render::Scene`: picks the shader variant the scene needs, uploads the scene's own
//! tables (pre-integration, packed KM pairs, index of refraction, background texels, band weights, empty bricks)
//! and fills the uniform from the scene and the `shared` constants, so that the GPU image follows the CPU
//! reference's conventions exactly.

use std::time::Instant;

use spectravol_shared::optics::km::KmComposition;
use spectravol_shared::render::scene::{Gradients, ModeTables, Scene};
use spectravol_shared::render::shading::SURFACE_GRADIENT;
use spectravol_shared::render::surface::RenderStyle;
use spectravol_shared::render::{Filtering, KmSampling, RGBA_OPAQUE_ALPHA};
use spectravol_shared::volume::gradient::GradientOperator;

use super::readback::GpuImage;
use super::renderer::{GpuRenderer, Key, Slot};
use super::resources::{self, content_key};
use super::shaders::{
    band_groups, FrameParams, GradientMode, ShaderMode, ShaderStyle, ShaderVariant, MAX_BANDS, MAX_ISOSURFACES,
};
use super::GpuError;

/// The shader variant `scene` needs: only what it models (no refraction code where the index is 1 everywhere, no
/// split code where the index is the same in every band, no skipping code where no brick is empty).
pub fn variant_for(scene: &Scene) -> ShaderVariant {
    let mode = match &scene.mode {
        ModeTables::Rgba(_) => ShaderMode::Rgba,
        ModeTables::Spectral(t) => match (&t.segments, t.sampling) {
            (Some(_), KmSampling::Preintegrated) => ShaderMode::KmSegments {
                bands: t.km.bands as u32,
            },
            _ => ShaderMode::Km {
                bands: t.km.bands as u32,
            },
        },
        ModeTables::Refractive(t) => {
            // (A scene where nothing bends light is built as the spectral mode: `SceneBuilder::build`.)
            let bands = t.spectral.km.bands as u32;
            if t.spectral.ks.is_dispersive() {
                ShaderMode::KmDispersive { bands }
            } else {
                ShaderMode::KmRefract { bands }
            }
        }
    };
    let gradients = match &scene.gradients {
        Gradients::OnTheFly(GradientOperator::CentralDifference) => GradientMode::CentralDifference,
        Gradients::CentralPacked(_) => GradientMode::CentralPacked,
        Gradients::OnTheFly(GradientOperator::Sobel) => GradientMode::Sobel,
        Gradients::Precomputed(_) => GradientMode::Precomputed,
    };
    let es = &scene.empty_space;
    let skipping = es.brick != u32::MAX && es.empty().iter().any(|&e| e != 0);
    let style = match scene.style {
        RenderStyle::Volume => ShaderStyle::Volume,
        RenderStyle::Isosurface => ShaderStyle::Isosurface,
        RenderStyle::Mixed => ShaderStyle::Mixed,
    };
    ShaderVariant::new(mode, scene.shading.is_some(), gradients, skipping)
        .with_hardware_filtering(scene.filtering == Filtering::Hardware)
        .with_style(style, scene.shading.is_some_and(|s| s.shadows))
        .with_filtered_table(scene.filtering == Filtering::Hardware)
}

/// The uniform block of `scene`.
pub fn frame_params(scene: &Scene) -> FrameParams {
    let basis = scene.camera.basis(scene.width, scene.height);
    let plane = &scene.background_plane;
    let volume = &scene.volume;
    let es = &scene.empty_space;
    let (entries, bg) = match &scene.mode {
        ModeTables::Rgba(t) => (t.preintegration.size, (t.background.width, t.background.height)),
        ModeTables::Spectral(t) => (t.km.entries, (t.background.width, t.background.height)),
        ModeTables::Refractive(t) => (
            t.spectral.km.entries,
            (t.spectral.background.width, t.spectral.background.height),
        ),
    };
    let shading = scene.shading.unwrap_or_default();
    let surfaces = &scene.surfaces;
    FrameParams {
        eye: basis.eye,
        ortho: basis.orthographic,
        forward: basis.forward,
        step_mm: scene.step_mm,
        right: basis.right,
        max_steps: scene.max_steps,
        up: basis.up,
        width: scene.width,
        extent: volume.extent().to_array(),
        height: scene.height,
        spacing: volume.spacing(),
        entries: entries as u32,
        bg_eye: plane.eye.to_array(),
        bg_distance: plane.distance,
        bg_forward: plane.forward.to_array(),
        bg_width: bg.0,
        bg_right_half: plane.right_half.to_array(),
        bg_height: bg.1,
        bg_up_half: plane.up_half.to_array(),
        max_reflections: scene.max_reflections,
        dims: volume.dims(),
        brick_size: es.brick,
        bricks: es.bricks,
        share_radius_mm: scene.share_radius_mm,
        ambient: shading.ambient,
        diffuse: shading.diffuse,
        min_spacing: volume.min_spacing(),
        surface_gradient: SURFACE_GRADIENT,
        opaque_alpha: RGBA_OPAQUE_ALPHA,
        km_exact: u32::from(
            scene
                .spectral_tables()
                .is_none_or(|t| t.composition == KmComposition::Exact),
        ),
        seg_entries: scene
            .spectral_tables()
            .and_then(|t| t.segments.as_ref())
            .map_or(0, |s| s.entries as u32),
        row_offset: 0,
        gradient_unit: match &scene.gradients {
            Gradients::Precomputed(g) | Gradients::CentralPacked(g) => g.unit(),
            Gradients::OnTheFly(_) => 0.0,
        },
        col_offset: 0,
        specular: shading.specular,
        shininess: shading.shininess,
        light_dir: scene.light_dir.unwrap_or_default().to_array(),
        headlight: u32::from(scene.light_dir.is_none()),
        light_colour: shading.light_colour,
        iso_count: surfaces.len() as u32,
        iso_values: lanes4(&surfaces.values),
        iso_opacity: lanes4(&surfaces.opacity),
        iso_colour: std::array::from_fn(|k| surfaces.colour.get(k).map_or([0.0; 4], |c| [c[0], c[1], c[2], 1.0])),
        shade_fraction: scene.shade_at_fraction(),
        value_scale: scene.volume.data().normalising_scale(),
        _pad: [0.0; 2],
    }
}

/// The first four values, zero-padded.
fn lanes4(v: &[f32]) -> [f32; 4] {
    std::array::from_fn(|i| v.get(i).copied().unwrap_or(0.0))
}

/// Checks what the shaders index with, so that a malformed table is an error rather than an out-of-bounds read.
fn validate(scene: &Scene) -> Result<(), GpuError> {
    let bad = |m: String| Err(GpuError::InvalidScene(m));
    let voxels = scene.volume.voxel_count();
    if voxels > u32::MAX as usize {
        return Err(GpuError::TooLarge(format!("{voxels} voxels")));
    }
    let surfaces = &scene.surfaces;
    if surfaces.len() > MAX_ISOSURFACES
        || surfaces.opacity.len() != surfaces.len()
        || surfaces.colour.len() != surfaces.len()
    {
        return bad(format!("{} isosurfaces", surfaces.len()));
    }
    let es = &scene.empty_space;
    if es.brick != u32::MAX {
        let n: usize = es.bricks.iter().map(|&b| b as usize).product();
        if es.brick == 0 || es.empty().len() != n || es.dims != scene.volume.dims() {
            return bad("empty-space grid does not fit the volume".into());
        }
    }
    let check_bg = |w: u32, h: u32, len: usize, per: usize| {
        if w == 0 || h == 0 || len != w as usize * h as usize * per {
            return Err(GpuError::InvalidScene(format!("background {w}x{h} with {len} values")));
        }
        Ok(())
    };
    let spectral = match &scene.mode {
        ModeTables::Rgba(t) => {
            let p = &t.preintegration;
            if p.size < 2 || p.rgba.len() != p.size * p.size {
                return bad(format!("pre-integration table of side {}", p.size));
            }
            check_bg(t.background.width, t.background.height, t.background.texels.len(), 1)?;
            return Ok(());
        }
        ModeTables::Spectral(t) => t,
        ModeTables::Refractive(t) => &t.spectral,
    };
    let (ks, km) = (&spectral.ks, &spectral.km);
    let rows = ks.entries * ks.bands;
    if ks.entries != km.entries || ks.bands != km.bands || [ks.k.len(), ks.s.len(), ks.ior.len()] != [rows; 3] {
        return bad("K, S and index table does not match the KM table".into());
    }
    if let Some(seg) = &spectral.segments {
        if seg.entries < 2
            || seg.bands != km.bands
            || seg.stride < seg.bands
            || seg.values.len() != seg.entries * seg.entries * seg.stride * 3
        {
            return bad(format!("segment table of side {}", seg.entries));
        }
    }
    let km = &spectral.km;
    if km.bands == 0 || km.bands > MAX_BANDS as usize {
        return Err(GpuError::Unsupported(format!(
            "{} bands (the GPU takes 1..={MAX_BANDS})",
            km.bands
        )));
    }
    if km.entries < 2 || km.stride < km.bands || km.r.len() != km.entries * km.stride || km.t.len() != km.r.len() {
        return bad(format!("KM table of {} entries", km.entries));
    }
    if km.words_per_entry() != 4 * band_groups(km.bands as u32) as usize {
        return bad("KM table packing".into());
    }
    if spectral.light.len() != km.bands
        || surfaces.reflectance.len() != surfaces.len()
        || surfaces.reflectance.iter().any(|r| r.len() != km.bands)
    {
        return bad("light spectrum or surface reflectances have another band count".into());
    }
    let bg = &spectral.background;
    if bg.bands != km.bands || spectral.rgb_weights.len() != km.bands || bg.mean.len() != km.bands {
        return bad("background or colour weights have another band count".into());
    }
    check_bg(bg.width, bg.height, bg.reflectance.len(), bg.bands)
}

impl GpuRenderer {
    /// Renders `scene` on the GPU. `dataset_id` keys the resident volume (and its gradient texture): the same id
    /// must mean the same voxels; tables are re-uploaded only when the scene carries a different `Arc`.
    pub fn render_scene(&mut self, scene: &Scene, dataset_id: u64) -> Result<GpuImage, GpuError> {
        self.render_scene_until(scene, dataset_id, &|| false)
    }

    /// As [`Self::render_scene`], asking `stop()` between chunks of the frame: `Err(GpuError::Stopped)` once it says
    /// true (a frame nobody waits for any more).
    pub fn render_scene_until(
        &mut self,
        scene: &Scene,
        dataset_id: u64,
        stop: &dyn Fn() -> bool,
    ) -> Result<GpuImage, GpuError> {
        let started = Instant::now();
        self.context().check_health()?;
        validate(scene)?;
        let variant = variant_for(scene);
        let gradient = match (&scene.gradients, variant.uses_gradient_texture()) {
            (Gradients::Precomputed(g) | Gradients::CentralPacked(g), true) => Some(g),
            _ => None,
        };
        // A volume kept as R32Float (no 16-bit norm formats) cannot be linearly filtered on every adapter: it is
        // sampled exactly instead. Likewise the RGBA table, an Rgba32Float texture, goes through the sampler only
        // where the adapter filters 32-bit floats (else four loads weighted in f32).
        let variant = variant
            .with_hardware_filtering(variant.hardware_filtering && self.volume_filterable(&scene.volume))
            .with_filtered_table(variant.filtered_table && self.filters_tables());
        self.ensure_volume(dataset_id, &scene.volume, variant.hardware_filtering)?;
        if let Some(g) = gradient {
            self.ensure_gradient(dataset_id, g, variant.hardware_filtering)?;
        }
        match &scene.mode {
            ModeTables::Rgba(t) => {
                let n = t.preintegration.size as u32;
                self.upload_texels(Slot::Table, Key::of(&t.preintegration, 0), [n, n], || {
                    resources::pack_preintegration(&t.preintegration)
                })?;
                self.upload(Slot::Background, Key::of(&t.background, 0), || {
                    resources::pack_rgb_background(&t.background)
                })?;
            }
            ModeTables::Spectral(_) | ModeTables::Refractive(_) => {}
        }
        let spectral = match &scene.mode {
            ModeTables::Rgba(_) => None,
            ModeTables::Spectral(s) => Some(s),
            ModeTables::Refractive(r) => Some(&r.spectral),
        };
        if let Some(s) = spectral {
            match (&s.segments, variant.mode) {
                (Some(seg), ShaderMode::KmSegments { .. }) => {
                    self.upload(Slot::Table, Key::of(seg, 2), || seg.packed_f16())?;
                }
                _ => self.upload(Slot::Table, Key::of(&s.km, 1), || s.km.packed_f16_pairs())?,
            }
            self.upload(Slot::Ks, Key::of(&s.ks, 3), || resources::pack_ks(&s.ks))?;
            self.upload(Slot::Background, Key::of(&s.background, 1), || {
                resources::pack_spectral_background(&s.background)
            })?;
            if variant.uses_light_table() {
                let light = resources::pack_light(&s.light, &scene.surfaces);
                let key = content_key(&[b"light", bytemuck::cast_slice(&light)]);
                self.upload(Slot::Light, Key::content(key), || light)?;
            }
            let weights = resources::pack_weights(&s.rgb_weights);
            let key = content_key(&[b"weights", bytemuck::cast_slice(&weights)]);
            self.upload(Slot::Weights, Key::content(key), || weights)?;
        }
        if let (ModeTables::Refractive(r), true) = (&scene.mode, variant.mode.refracts()) {
            let dispersive = matches!(variant.mode, ShaderMode::KmDispersive { .. });
            self.upload(Slot::Ior, Key::of(&r.spectral.ks, dispersive as u64), || {
                resources::pack_ior(&r.spectral.ks, dispersive)
            })?;
        }
        if variant.empty_space_skipping {
            let es = &scene.empty_space;
            self.upload(Slot::EmptyBricks, Key::of(es, 0), || es.empty().to_vec())?;
        }
        let costs = CostMap::new(scene);
        let cost = |row: u32, rows: u32, col: u32, cols: u32| costs.chunk(row, rows, col, cols);
        self.dispatch(dataset_id, &variant, &frame_params(scene), started, stop, &cost)
    }
}

/// Cells a [`CostMap`] divides a frame into, at most (fewer for frames under this many cells of the smallest size).
const COST_CELLS: u32 = 4096;
/// The smallest cell edge of a [`CostMap`], in pixels.
const COST_CELL_MIN: u32 = 16;

/// The relative work of a frame's pixels, for sizing its chunks ([`GpuRenderer::dispatch`]): per cell of a grid of
/// at most [`COST_CELLS`], 1 plus the steps the ray through the cell's centre takes through bricks that are not
/// empty. What a chunk of empty rows took says little about one through the volume's content; this lets the
/// renderer size the next chunk by the work in it, so that no chunk runs for seconds past a deadline (refracted
/// paths bend, but spend their time in the same bricks). Each cell's ray is walked once per frame, when a chunk
/// first covers it: a frame's chunks ask for their cost two or three times each, and sampling rays per question
/// cost lavapipe frames 25-40 ms of a second, with the GPU idle meanwhile.
struct CostMap<'a> {
    scene: &'a Scene,
    /// Cell edge in pixels.
    cell: u32,
    /// Cells per row.
    columns: u32,
    /// Per cell, row-major: the steps of its ray (NaN until walked).
    steps: Vec<std::cell::Cell<f64>>,
}

impl<'a> CostMap<'a> {
    fn new(scene: &'a Scene) -> Self {
        let cells = |cell: u32| u64::from(scene.width.div_ceil(cell)) * u64::from(scene.height.div_ceil(cell));
        let mut cell = COST_CELL_MIN;
        while cells(cell) > u64::from(COST_CELLS) {
            cell += cell / 4;
        }
        let (columns, rows) = (scene.width.div_ceil(cell), scene.height.div_ceil(cell));
        CostMap {
            scene,
            cell,
            columns,
            steps: (0..columns as usize * rows as usize)
                .map(|_| std::cell::Cell::new(f64::NAN))
                .collect(),
        }
    }

    /// The relative cost of rows `row..row + rows`, columns `col..col + cols`: per cell they overlap, the pixels
    /// they share times the cell's steps.
    fn chunk(&self, row: u32, rows: u32, col: u32, cols: u32) -> f64 {
        let (width, height) = (self.scene.width, self.scene.height);
        let (row_end, col_end) = ((row + rows).min(height), (col + cols).min(width));
        let mut sum = 0.0;
        for cy in row / self.cell..row_end.div_ceil(self.cell) {
            let (y0, y1) = (cy * self.cell, ((cy + 1) * self.cell).min(height));
            let overlap_y = y1.min(row_end).saturating_sub(y0.max(row));
            for cx in col / self.cell..col_end.div_ceil(self.cell) {
                let (x0, x1) = (cx * self.cell, ((cx + 1) * self.cell).min(width));
                let overlap_x = x1.min(col_end).saturating_sub(x0.max(col));
                let Some(known) = self.steps.get((cy * self.columns + cx) as usize) else {
                    continue;
                };
                if known.get().is_nan() {
                    known.set(self.steps_through(0.5 * (x0 + x1) as f32, 0.5 * (y0 + y1) as f32));
                }
                sum += f64::from(overlap_x) * f64::from(overlap_y) * known.get();
            }
        }
        sum
    }

    /// 1 plus the steps the ray through frame point (`x`, `y`) takes through bricks that are not empty.
    fn steps_through(&self, x: f32, y: f32) -> f64 {
        let scene = self.scene;
        let (volume, grid) = (&scene.volume, &scene.empty_space);
        let ray = scene.camera.ray(x - 0.5, y - 0.5, scene.width, scene.height);
        let mut steps = 1.0f64;
        if let Some((t0, t1)) = spectravol_shared::volume::intersect_box(&ray, volume.bounds()) {
            let a = volume.world_to_texture(ray.origin);
            let b = volume.world_to_texture(ray.origin + ray.dir) - a;
            let mut t = t0;
            // One look-up per brick the ray crosses (at most the grid's diagonal in bricks, and a guard).
            for _ in 0..4096 {
                if t.is_nan() || t >= t1 {
                    break;
                }
                let Some((brick, empty)) = grid.brick_at(a + b * t) else {
                    steps += f64::from((t1 - t) / scene.step_mm);
                    break;
                };
                let exit = grid.brick_exit(brick, a, b).min(t1).max(t);
                if !empty {
                    steps += f64::from((exit - t) / scene.step_mm);
                }
                // Past the face, by a hair more than rounding.
                t = exit + 1e-4 * scene.step_mm;
            }
        }
        steps
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use spectravol_shared::render::fixtures::Fixture;
    use spectravol_shared::render::RenderMode;

    #[test]
    fn a_chunks_cost_is_the_sum_of_its_parts_and_follows_the_volume() {
        // 100 x 100 pixels: cells of 16, the last row and column of cells partial.
        let scene = Fixture::BlueCube.scene(RenderMode::Rgba, 24, 100, 1.0, 4).unwrap();
        let costs = CostMap::new(&scene);
        assert_eq!((costs.cell, costs.columns), (COST_CELL_MIN, 7));
        let whole = costs.chunk(0, 100, 0, 100);
        // Split anywhere, on cell edges or not (chunks are whole workgroups), the parts add up to the whole.
        for split in [8, 16, 40, 96] {
            let rows = costs.chunk(0, split, 0, 100) + costs.chunk(split, 100 - split, 0, 100);
            let cols = costs.chunk(0, 100, 0, split) + costs.chunk(0, 100, split, 100 - split);
            for parts in [rows, cols] {
                assert!(
                    (parts - whole).abs() <= 1e-9 * whole,
                    "split {split}: {parts} against {whole}"
                );
            }
        }
        // A chunk past the frame's edge counts only the frame's pixels.
        assert_eq!(costs.chunk(96, 64, 0, 100), costs.chunk(96, 4, 0, 100));
        // A chunk inside one cell costs its pixels times that cell's steps; every pixel costs at least 1, and the
        // rays through the cube in the frame's centre take more steps than those past its corners.
        assert_eq!(costs.chunk(0, 8, 0, 8), 64.0 * costs.steps[0].get());
        assert!(whole > 100.0 * 100.0);
        let (corner, centre) = (costs.steps[0].get(), costs.steps[3 * 7 + 3].get());
        assert!(centre > corner, "centre {centre}, corner {corner}");
        // Each cell's ray is walked once: asking again gives the same answer from the map.
        assert_eq!(costs.chunk(0, 100, 0, 100), whole);
        assert!(costs.steps.iter().all(|s| s.get() >= 1.0));
    }

    #[test]
    fn large_frames_keep_the_map_at_its_cell_budget() {
        let mut b = Fixture::BlueCube.builder(8, 16);
        (b.width, b.height) = (4096, 3000);
        let c = Fixture::BlueCube.classification(RenderMode::Rgba, &b.volume, 4);
        let scene = b.build(&c).unwrap();
        let costs = CostMap::new(&scene);
        assert!(costs.steps.len() <= COST_CELLS as usize, "{} cells", costs.steps.len());
        assert!(costs.cell > COST_CELL_MIN);
    }
}
